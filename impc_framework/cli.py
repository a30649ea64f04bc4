"""The ``impc`` command line: its commands, built with Typer, and :func:`main`, its entry point.

Commands: ``simulate``, ``solvers``, ``bench`` (``run``, ``summary``, ``export``,
``import``), ``bench-overhead``, ``bench-speed``, ``report`` and ``study``. Each command's
docstring is its ``--help`` text; :func:`main` is the one error boundary, turning the
framework's errors into one line and an exit status.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer
from rich import box
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from typer.core import TyperCommand, TyperGroup

from impc_framework.boundary import BAD_INPUT, error_line
from impc_framework.errors import ImpcError, SpecError
from impc_framework.fileio import atomic_path, atomic_write, guard_outputs

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Iterative convex MPC with discrete-time high-order CBFs.",
)
# Off a terminal (a pipe, a file) a table keeps its natural width: no column is truncated or
# wrapped to the 80 columns rich assumes there (or to the width of a terminal on stdin).
_PIPE_WIDTH = 100_000


def _console(stderr: bool = False) -> Console:
    stream = sys.stderr if stderr else sys.stdout
    return Console(stderr=stderr, width=None if stream.isatty() else _PIPE_WIDTH)


console = _console()
err_console = _console(stderr=True)

# Options that take several numbers after one flag (``--gamma 0.4 0.4``).
_MULTI_VALUE = ("--gamma",)


class _SpecDefaultsCommand(TyperCommand):
    """Options whose default comes from the spec show it resolved for the built-in spec
    (``[default: from spec, unicycle: 24]``); the spec is loaded only when help is shown."""

    def format_help(self, ctx, formatter):
        from impc_framework.model.spec import load_spec

        spec = load_spec("unicycle")
        resolved = {
            "solver": spec.solver,
            "horizon": spec.mpc.horizon,
            "mcbf": spec.mpc.mcbf,
            "gamma": " ".join(f"{g:g}" for g in spec.mpc.gamma),
            "steps": spec.steps,
            "policy": spec.mpc.convergence.policy,
            "accuracy": spec.mpc.accuracy,
            "path": spec.mpc.path,
            "linearization": spec.mpc.linearization,
        }
        for param in self.params:
            if param.name in resolved:
                param.show_default = f"from spec, unicycle: {resolved[param.name]}"
        return super().format_help(ctx, formatter)


def _fail(message: str) -> None:
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=BAD_INPUT)


def _outputs(spec: str, **paths: Path | None) -> None:
    """Refuse, before any work, an output that is the spec itself, a store, a folder, a device
    or FIFO, or the same file as another output of the command."""
    guard_outputs(paths, inputs=[spec] if Path(spec).is_file() else [])
    plot = paths.get("plot")
    if plot is not None:
        from matplotlib.backend_bases import FigureCanvasBase

        formats = FigureCanvasBase.get_supported_filetypes()
        if plot.suffix.lstrip(".").lower() not in formats:
            raise SpecError("plot", str(plot), f"needs a suffix among {', '.join(formats)}")


def _path_here() -> str:
    """Which path ``auto`` takes on this machine, for the help (a compiler on the PATH)."""
    import os
    import shutil

    compiler = os.environ.get("CC") or next(
        (c for c in ("cc", "gcc", "clang") if shutil.which(c)), None
    )
    found = compiler is not None and shutil.which(compiler) is not None
    return f"auto is generated ({compiler} found)" if found else "auto is fast (no C compiler)"


def _method_flags(method: str, impc_only: dict, nmpc_only: dict) -> None:
    """Refuse a flag the chosen method would ignore (the JSON would record it as if used)."""
    for wanted, flags in (("impc", impc_only), ("nmpc", nmpc_only)):
        given = [flag for flag, value in flags.items() if value is not None]
        if given and (method == "impc") != (wanted == "impc"):
            raise SpecError(
                "method",
                method,
                f"{', '.join(given)} apply to --method {wanted} only; "
                f"{', '.join(flags)} are {wanted}'s",
            )


@app.command(
    cls=_SpecDefaultsCommand,
    epilog="Exit codes: 0 the run completed (and passed every --fail-on-* check); 1 it ended "
    "on an infeasible or failed step, or a --fail-on-* check found trouble; 2 bad input.",
)
def simulate(
    spec: str = typer.Argument(..., help="A .yaml/.toml spec file or a built-in name (unicycle)."),
    solver: str = typer.Option(None, help="QP solver plugin (impc) — see `impc solvers`."),
    method: str = typer.Option("impc", help="impc (iterative convex) or nmpc (CasADi + IPOPT)."),
    horizon: int = typer.Option(None, help="Prediction horizon N."),
    mcbf: int = typer.Option(None, help="DHOCBF order m_cbf."),
    gamma: list[float] = typer.Option(None, help="Decay rates, one per order: --gamma 0.4 0.4"),
    steps: int = typer.Option(None, help="Closed-loop time steps."),
    policy: str = typer.Option(None, help="Convergence policy: paper or reference."),
    accuracy: str = typer.Option(
        None, help="Solver accuracy tier low, mid or high, or the profile paper-osqp."
    ),
    path: str = typer.Option(
        None,
        help="auto (the default: generated where a C compiler is found, else fast), "
        "generated (the whole step in C), fast (persistent solver), compiled (one CasADi "
        "call to the solver's data) or cvxpy (problem.solve). Here: " + _path_here() + ".",
    ),
    linearization: str = typer.Option(None, help="previous-iterate (Eq. 16b) or sqp."),
    variant: str = typer.Option(None, help="NMPC formulation: clean or paper (nmpc only)."),
    initial_guess: str = typer.Option(None, help="NMPC initial guess: rollout or zeros (nmpc)."),
    nlp_solver: str = typer.Option(None, help="NMPC's NLP solver: ipopt or fatrop (nmpc)."),
    json_path: Path = typer.Option(None, "--json", help="Write the run as JSON here."),
    plot: Path = typer.Option(None, help="Write a PNG of the trajectory here."),
    animate: Path = typer.Option(
        None, help="Write the closed loop with every step's prediction as .gif or .mp4."
    ),
    plane: str = typer.Option(
        None, help="The two states drawn by --plot/--animate: --plane x,z (default: positions)."
    ),
    param: list[str] = typer.Option(
        None, help="A run-time parameter of the spec, NAME=VALUE (repeatable)."
    ),
    params: Path = typer.Option(
        None, help="Run-time parameters from a YAML/TOML/JSON mapping (--param overrides)."
    ),
    fail_on_unsafe: bool = typer.Option(
        False,
        "--fail-on-unsafe",
        help="Exit 1 if any plant state has h < 0 (default: report it, exit 0).",
    ),
    fail_on_jmax: bool = typer.Option(
        False, "--fail-on-jmax", help="Exit 1 if any step stopped at j_max."
    ),
    fail_on_stall: bool = typer.Option(
        False,
        "--fail-on-stall",
        help="Exit 1 if the run stalled (far from the target, inputs ≈ reference).",
    ),
) -> None:
    """Run a closed loop on the true nonlinear plant and report safety and convergence."""
    from impc_framework.closedloop.factory import make_controller
    from impc_framework.closedloop.loop import simulate as run
    from impc_framework.closedloop.summary import summarize_run, summary_table, trajectory_record
    from impc_framework.model.spec import load_spec
    from impc_framework.model.world import read_parameters
    from impc_framework.viz.plane import resolve_plane

    overrides = {
        k: v
        for k, v in {"accuracy": accuracy, "path": path, "linearization": linearization}.items()
        if v is not None
    }
    if policy is not None:
        overrides["convergence"] = {"policy": policy}
    try:
        _method_flags(
            method,
            {
                "--solver": solver,
                "--policy": policy,
                "--accuracy": accuracy,
                "--path": path,
                "--linearization": linearization,
            },
            {"--variant": variant, "--initial-guess": initial_guess, "--nlp-solver": nlp_solver},
        )
        _outputs(spec, json=json_path, plot=plot, animate=animate)
        # One --gamma value stands for every order, as a scalar in the spec does.
        gammas = (gamma[0] if len(gamma) == 1 else gamma) if gamma else None
        if animate is not None:
            from impc_framework.viz.animation import animation_writer

            animation_writer(animate)  # a wrong suffix fails before the loop runs
        loaded = load_spec(
            spec, horizon=horizon, mcbf=mcbf, gamma=gammas, solver=solver, **overrides
        )
        nmpc_options = {
            k: v
            for k, v in {
                "variant": variant,
                "initial_guess": initial_guess,
                "nlp_solver": nlp_solver,
            }.items()
            if v is not None
        }
        drawn = resolve_plane(loaded, plane.split(",")) if plane is not None else None
        world = loaded.model.world
        given = read_parameters(param or (), params)
        world.resolve(given)  # names and values checked before the loop runs
        controller = make_controller(loaded, method, solver, **nmpc_options)
        traj = run(controller, steps=steps, parameters=given or None)
    except ImpcError as exc:
        _fail(str(exc))
    summary = summarize_run(loaded, traj)
    # The verdict goes to stderr first: a failing stdout (a full disk) must not swallow it.
    for line in summary.problems:
        err_console.print(f"[bold yellow]{escape(line)}[/]", highlight=False, soft_wrap=True)
    recorded = traj.results[0].settings if traj.results else {}
    if recorded.get("path_note"):
        note = f"path: fast, not generated ({recorded['path_note']})"
        err_console.print(f"[yellow]{escape(note)}[/]", highlight=False, soft_wrap=True)
    used = f", {recorded['path']} path" if "path" in recorded else ""
    console.print(
        summary_table(
            summary,
            f"{loaded.name}: {method} ({traj.solver}{used}), N = {loaded.mpc.horizon}, "
            f"m_cbf = {loaded.mpc.mcbf}, γ = {list(loaded.mpc.gamma)}",
        )
    )
    if json_path is not None:
        record = trajectory_record(loaded, traj, summary)
        if given:
            values = world.resolve(given).tolist()
            record["parameters"] = dict(zip(world.names, values, strict=True))
        atomic_write(json_path, json.dumps(record, indent=2))
        console.print(f"wrote {json_path}")
    if plot is not None:
        from impc_framework.viz.figures import plot_trajectories

        with atomic_path(plot) as tmp:
            plot_trajectories(
                loaded,
                [(f"{method} ({traj.solver})", traj)],
                tmp,
                title=f"{loaded.name}, N = {loaded.mpc.horizon}",
                plane=drawn,
            )
        console.print(f"wrote {plot}")
    if animate is not None:
        from impc_framework.viz.animation import animate_closed_loop

        with atomic_path(animate) as tmp:
            animate_closed_loop(loaded, traj, tmp, plane=drawn)
        console.print(f"wrote {animate}")
    if (
        traj.status != "completed"
        or summary.nonfinite_steps
        or (fail_on_unsafe and not summary.safe)
        or (fail_on_jmax and summary.max_iterations_steps)
        or (fail_on_stall and summary.stalled)
    ):
        raise typer.Exit(code=1)


@app.command()
def codegen(
    spec: str = typer.Argument(..., help="A .yaml/.toml spec file or a built-in name (unicycle)."),
    out: Path = typer.Option(..., help="The folder to write the C library into."),
    horizon: int = typer.Option(None, help="Prediction horizon N."),
    mcbf: int = typer.Option(None, help="DHOCBF order m_cbf."),
    gamma: list[float] = typer.Option(None, help="Decay rates, one per order: --gamma 0.4 0.4"),
    solver: str = typer.Option("daqp", help="The QP solver in C (daqp)."),
) -> None:
    """Write the spec's controller as a self-contained C library: make builds it, no Python."""
    from impc_framework.control.generated import write_controller
    from impc_framework.model.spec import load_spec

    try:
        if solver != "daqp":
            message = "the exported controller solves with daqp (linked statically)"
            raise SpecError("solver", solver, message)
        gammas = (gamma[0] if len(gamma) == 1 else gamma) if gamma else None
        loaded = load_spec(spec, horizon=horizon, mcbf=mcbf, gamma=gammas, path="generated")
        written = write_controller(loaded, out)
    except ImpcError as exc:
        _fail(str(exc))
    console.print(
        f"wrote {len(written)} files to {escape(str(out))}: cd there and run `make` "
        "(then ./example, or `make check` to count allocations while stepping)",
        highlight=False,
    )


@app.command()
def solvers(json_out: bool = typer.Option(False, "--json", help="Print JSON instead.")) -> None:
    """List the solver plugins found through the entry-point group impc_framework.solvers."""
    from impc_framework.config import DEFAULT_SOLVER, GENERATED_SOLVERS, MPCConfig
    from impc_framework.solvers import registry

    rows = [registry.describe(name) for name in registry.solver_names()]
    if json_out:
        console.print_json(json.dumps(rows))
        return
    table = Table(
        title=f"solver plugins ({registry.GROUP})",
        caption=f"default path {MPCConfig.default('path')}: {_path_here()}; the generated path "
        f"solves with {' or '.join(GENERATED_SOLVERS)} in C (by size), the others with "
        f"{DEFAULT_SOLVER} (docs/choices.md)",
    )
    for col in ("name", "version", "available", "warm start", "update", "options", "tiers"):
        table.add_column(col, overflow="fold")
    for row in rows:
        tiers = row.get("settings", {})
        common = {
            k: v
            for k, v in tiers.get("low", {}).items()
            if all(t.get(k) == v for t in tiers.values())
        }
        per_tier = "\n".join(
            f"{tier}: " + ", ".join(f"{k}={v}" for k, v in opts.items() if k not in common)
            for tier, opts in tiers.items()
        )
        table.add_row(
            row["name"],
            row.get("version", "?"),
            "yes" if row.get("available") else f"no: {row.get('error', row.get('install_hint'))}",
            str(row.get("supports_warm_start", "?")),
            str(row.get("supports_update", "?")),
            "\n".join(f"{k}={v}" for k, v in common.items()),
            per_tier,
        )
    console.print(table)


class _BenchGroup(TyperGroup):
    """``impc bench SPEC …`` means ``impc bench run SPEC …``; ``summary``, ``export`` and
    ``import`` stay."""

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = ["run", *args]
        return super().parse_args(ctx, args)

    def get_usage(self, ctx) -> str:
        # The form the README uses first; the subcommands after it.
        path = ctx.command_path
        return (
            f"Usage: {path} SPEC [OPTIONS]   (= {path} run SPEC [OPTIONS], see {path} run --help)\n"
            f"       {path} COMMAND [ARGS]..."
        )


bench_app = typer.Typer(
    cls=_BenchGroup,
    no_args_is_help=True,
    help="Benchmark sweeps (configs × states) into a resumable SQLite store.",
)
app.add_typer(bench_app, name="bench")


def _listed(values: list[str] | None, cast: type, field: str) -> tuple | None:
    """``--horizons 4,8 --horizons 12`` → ``(4, 8, 12)``; ``None`` when the flag is absent."""
    if not values:
        return None
    try:
        return tuple(cast(v) for value in values for v in value.split(",") if v.strip())
    except ValueError:
        raise SpecError(field, values, f"must be comma-separated {cast.__name__} values") from None


def _summary_table(summary, title: str) -> Table:
    table = Table(
        title=title,
        box=box.SIMPLE_HEAD,
        padding=(0, 1, 0, 0),
        pad_edge=False,
        caption="times in ms over feasible trials; infeasible, error (the controller raised) "
        "and j_max in % of trials",
    )
    for col in (
        "method",
        "N",
        "m",
        "γ",
        "n",
        "mean",
        "std",
        "p50",
        "p90",
        "infeas",
        "error",
        "j_max",
        "iters",
    ):
        table.add_column(col, justify="left" if col == "method" else "right", no_wrap=True)
    for r in summary.itertuples():
        table.add_row(
            f"{r.method}/{r.solver}",
            str(r.horizon),
            str(r.mcbf),
            f"{r.gamma:g}",
            str(r.trials),
            *(f"{1e3 * v:.2f}" for v in (r.mean_s, r.std_s, r.median_s, r.p90_s)),
            f"{100 * r.infeasible_rate:.1f}",
            f"{100 * r.errors / r.trials:.1f}",
            f"{100 * r.max_iterations_rate:.1f}",
            f"{r.mean_iterations:.1f}",
        )
    return table


@bench_app.command("run")
def bench_run(
    spec: str = typer.Argument(..., help="A .yaml/.toml spec file or a built-in name (unicycle)."),
    methods: list[str] = typer.Option(
        None, help="impc,nmpc,nmpc-fatrop (nmpc = nmpc-ipopt; default impc,nmpc)."
    ),
    solvers: list[str] = typer.Option(
        None, help="QP solvers of impc: osqp,clarabel,piqp (default the spec's)."
    ),
    horizons: list[str] = typer.Option(None, help="Horizons N (default 4,8,12,16,20,24)."),
    mcbf: list[str] = typer.Option(None, help="DHOCBF orders (default 1,2)."),
    gamma: list[str] = typer.Option(
        None, help="Decay rates, each for every order (default 0.4,0.6)."
    ),
    policy: str = typer.Option(
        None, help="Convergence policy paper or reference (default the spec's)."
    ),
    accuracy: str = typer.Option(
        None, help="Solver accuracy tier low, mid or high, or the profile paper-osqp."
    ),
    linearization: str = typer.Option(
        None, help="iMPC dynamics linearization previous-iterate or sqp (default the spec's)."
    ),
    states: int = typer.Option(
        None,
        help="Sample this many states (uniform in the state box, "
        "outside every barrier; default 1000).",
    ),
    seed: int = typer.Option(0, help="Seed of the state sampler."),
    states_file: Path = typer.Option(None, help="CSV of states (as initial_states_1000.csv)."),
    workers: int = typer.Option(None, help="Processes of the local pool (default one per core)."),
    scheduler: str = typer.Option(None, help="Dask scheduler address (tcp://host:8786)."),
    store: Path = typer.Option(None, help="SQLite store (default reports/bench.sqlite)."),
    block: int = typer.Option(50, help="States per task (one task compiles once)."),
    resume: bool = typer.Option(
        True,
        "--resume/--no-resume",
        help="Skip stored trials; --no-resume refuses a non-empty store.",
    ),
    quick: bool = typer.Option(False, help="Smoke test: 20 states, N 4,12, m_cbf 2, γ 0.4."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Run one-time-step trials (the paper's Tables I and II) for every config × state."""
    from impc_framework.bench import DEFAULT_STORE, Grid, SpecSource, StateSet, run_sweep
    from impc_framework.bench import grid as g
    from impc_framework.bench.sweep import DEFAULT_STATES, QUICK_STATES

    try:
        if states is not None and states_file is not None:
            raise SpecError("states", states, "give either --states COUNT or --states-file CSV")
        base = SpecSource.read(spec).load()
        grid = Grid(
            methods=_listed(methods, str, "methods") or Grid.methods,
            solvers=_listed(solvers, str, "solvers") or (base.solver,),
            horizons=_listed(horizons, int, "horizons")
            or (g.QUICK_HORIZONS if quick else g.PAPER_HORIZONS),
            mcbfs=_listed(mcbf, int, "mcbf") or (g.QUICK_MCBF if quick else g.PAPER_MCBF),
            gammas=_listed(gamma, float, "gamma") or (g.QUICK_GAMMA if quick else g.PAPER_GAMMA),
            policy=policy,
            accuracy=accuracy,
            linearization=linearization,
        )
        state_set = (
            StateSet.from_csv(states_file, base.model)
            if states_file is not None
            else StateSet.sample(
                base.model,
                states if states is not None else (QUICK_STATES if quick else DEFAULT_STATES),
                seed,
            )
        )
        result = run_sweep(
            spec,
            grid,
            state_set,
            store=store or DEFAULT_STORE,
            workers=workers,
            scheduler=scheduler,
            block_size=block,
            resume=resume,
            progress=progress,
        )
    except ImpcError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        err_console.print(
            "interrupted: every finished block is stored; run the same command to resume"
        )
        raise typer.Exit(code=130) from None
    from impc_framework.bench import summarize

    console.print(
        _summary_table(
            summarize(result.store, config_ids=result.config_ids),
            f"{base.name}: one time step per trial, {len(state_set.states)} "
            f"states ({state_set.source})",
        )
    )
    console.print(
        f"{result.inserted} new trials, {result.skipped} already stored, in "
        f"{result.wall_time_s:.1f} s ({result.trials_per_s:.1f} trials/s, "
        f"{result.executor}); store {result.store} (run {result.run_id})"
    )


@bench_app.command("summary")
def bench_summary(store: Path = typer.Argument(..., help="A store written by `impc bench`.")):
    """Print the per-cell statistics of a store (also while a sweep is writing it)."""
    from impc_framework.bench import summarize

    try:
        summary = summarize(store)
    except ImpcError as exc:
        _fail(str(exc))
    # One table per iMPC stopping test and accuracy tier (NMPC cells have neither: "-").
    for (name, policy, accuracy), part in summary.groupby(["spec", "policy", "accuracy"]):
        what = "NMPC" if policy == "-" else f"policy {policy}, accuracy {accuracy}"
        console.print(_summary_table(part, f"{name}: {what} ({store})"))


@bench_app.command("export")
def bench_export(
    store: Path = typer.Argument(..., help="A store written by `impc bench`."),
    fmt: str = typer.Option("csv", "--format", help="csv (x0, u0 as JSON) or parquet."),
    out: Path = typer.Option(None, help="Output file (default STORE.trials.<format>)."),
    force: bool = typer.Option(
        False, "--force", help="Overwrite OUT even when it is an existing SQLite file."
    ),
) -> None:
    """Write the trials table of a store to CSV or Parquet (never over the store itself)."""
    from impc_framework.bench import export_trials

    try:
        path = export_trials(store, fmt, out, force=force)
    except ImpcError as exc:
        _fail(str(exc))
    console.print(f"wrote {path}")


@bench_app.command("import")
def bench_import(
    file: Path = typer.Argument(..., help="A .csv or .parquet file of `impc bench export`."),
    store: Path = typer.Option(None, help="SQLite store (default reports/bench.sqlite)."),
) -> None:
    """Rebuild a store from an export, or add its trials to one (the trials it lacks only).

    Compile times are not in an export: the store's compiles table gets no row for them.
    """
    from impc_framework.bench import DEFAULT_STORE, import_trials

    try:
        result = import_trials(file, store or DEFAULT_STORE)
    except ImpcError as exc:
        _fail(str(exc))
    console.print(
        f"imported {file} into {result.store} (run {result.run_id}) in "
        f"{result.wall_time_s:.1f} s: {result.trials_inserted} trials inserted, "
        f"{result.trials_skipped} already stored ({result.conflicting} of them with other "
        f"values, kept as stored); {result.configs_inserted} configs inserted, "
        f"{result.configs_skipped} already stored; {result.states_inserted} states inserted, "
        f"{result.states_skipped} already stored",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )
    console.print(
        "compiles: not in an export, so the imported configs have no build time",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )


@app.command("bench-overhead")
def bench_overhead(
    horizons: str = typer.Option("4,8,16,24,48,96", help="Horizons N, comma-separated."),
    solvers: str = typer.Option(None, help="Plugins, comma-separated (default: all installed)."),
    spec: str = typer.Option("unicycle", help="Spec file or built-in name."),
    steps: int = typer.Option(None, help="Closed-loop time steps per run (default: the spec's)."),
    repeats: int = typer.Option(3, help="Runs per cell; the minimum of each time is kept."),
    accuracy: str = typer.Option(None, help="Solver accuracy tier (default: the spec's)."),
    json_path: Path = typer.Option(None, "--json", help="Write the measurements as JSON here."),
) -> None:
    """Framework time per iteration vs the solver's own time and the cvxpy path, side by side."""
    from impc_framework.bench.overhead import measure

    try:
        values = [int(h) for h in horizons.split(",") if h.strip()]
    except ValueError:
        _fail(f"horizons: must be integers separated by commas (got {horizons!r})")
    try:
        _outputs(spec, json=json_path)
        report = measure(
            spec,
            values,
            solvers.split(",") if solvers else None,
            steps=steps,
            repeats=repeats,
            accuracy=accuracy,
        )
    except ImpcError as exc:
        _fail(str(exc))
    console.print("\n".join(report.lines()), markup=False, highlight=False, soft_wrap=True)
    if json_path is not None:
        atomic_write(json_path, json.dumps(report.to_dict(), indent=2))
        console.print(f"wrote {json_path}")


@app.command("bench-speed")
def bench_speed(
    horizons: str = typer.Option("12,24,48,96", help="Horizons N, comma-separated."),
    count: int = typer.Option(100, help="The first COUNT of the paper's 1000 states (cold step)."),
    repeats: int = typer.Option(3, help="Closed loops per contender and horizon."),
    protocols: str = typer.Option("cold,loop", help="cold (one step) and/or loop (closed loop)."),
    contenders: str = typer.Option(None, help="Contender labels, comma-separated (default: all)."),
    seed: int = typer.Option(0, help="Seed of the interleaving order."),
    spec: str = typer.Option("unicycle", help="Spec file or built-in name."),
    accuracy: str = typer.Option(None, help="Solver accuracy tier of iMPC (default: the spec's)."),
    quick: bool = typer.Option(False, "--quick", help="10 states, N = 24, one loop each."),
    json_path: Path = typer.Option(None, "--json", help="Write the measurements as JSON here."),
) -> None:
    """iMPC schemes and solvers vs the NMPC: cold step and closed loop, interleaved."""
    from impc_framework.bench.speed import (
        CONTENDERS,
        QUICK_COUNT,
        QUICK_HORIZONS,
        QUICK_REPEATS,
        run,
    )

    chosen = CONTENDERS
    if contenders:
        labels = [c.strip() for c in contenders.split(",") if c.strip()]
        known = {c.label: c for c in CONTENDERS}
        unknown = [label for label in labels if label not in known]
        if unknown:
            _fail(f"contenders: unknown {unknown}; known: {', '.join(known)}")
        chosen = tuple(known[label] for label in labels)
    try:
        values = [int(h) for h in horizons.split(",") if h.strip()]
    except ValueError:
        _fail(f"horizons: must be integers separated by commas (got {horizons!r})")
    if quick:
        values, count, repeats = list(QUICK_HORIZONS), min(count, QUICK_COUNT), QUICK_REPEATS
    try:
        _outputs(spec, json=json_path)
        record = run(
            spec,
            values,
            count=count,
            repeats=repeats,
            seed=seed,
            contenders=chosen,
            protocols=[p.strip() for p in protocols.split(",") if p.strip()],
            accuracy=accuracy,
            log=lambda line: console.print(line, markup=False, highlight=False, soft_wrap=True),
        )
    except ImpcError as exc:
        _fail(str(exc))
    if json_path is not None:
        atomic_write(json_path, json.dumps(record, indent=1, default=float))
        console.print(f"wrote {json_path}")


@app.command()
def report(
    quick: bool = typer.Option(False, "--quick", help="Small parameter sets (minutes), for CI."),
    out: Path = typer.Option(Path("reports"), "--out", help="Report folder."),
    store: Path = typer.Option(
        None,
        help="Benchmark store (default: OUT/bench.sqlite; with "
        "--quick OUT/bench-quick.sqlite, swept first).",
    ),
    seed: int = typer.Option(0, help="Seed of every sampled state set."),
    study: list[str] = typer.Option(None, help="Run only this study (repeatable)."),
) -> None:
    """Run the studies/ notebooks with papermill: figures, tables and README.md into OUT."""
    from impc_framework.reporting.report import run_report

    try:
        result = run_report(
            out,
            quick=quick,
            store=store,
            seed=seed,
            only=study or None,
            log=lambda line: console.print(line, highlight=False),
        )
    except ImpcError as exc:
        _fail(str(exc))
    console.print(f"wrote {result.readme}")
    if not result.ok:
        failed = ", ".join(r.study for r in result.runs if r.status != "ok")
        err_console.print(
            f"[bold red]failed:[/] {failed} (executed notebooks in {result.out_dir / 'notebooks'})",
            highlight=False,
        )
        raise typer.Exit(code=1)


@app.command()
def study(
    spec: str = typer.Argument(..., help="A .yaml/.toml spec file or a built-in name (unicycle)."),
    out: Path = typer.Option(Path("study"), "--out", help="Report folder."),
    solvers: list[str] = typer.Option(
        None, help="QP solver plugins osqp,clarabel,piqp (default every installed one)."
    ),
    accuracy: list[str] = typer.Option(
        None, help="Accuracy tiers low,mid,high or paper-osqp (default all; quick the spec's)."
    ),
    horizons: list[str] = typer.Option(
        None, help="Horizons N (default 4,8,…,24; quick half the spec's and the spec's)."
    ),
    methods: list[str] = typer.Option(None, help="impc,nmpc,nmpc-fatrop (default impc,nmpc)."),
    states: int = typer.Option(None, help="Sample this many safe states (default 100; quick 6)."),
    states_file: Path = typer.Option(None, help="CSV of states (as initial_states_1000.csv)."),
    seed: int = typer.Option(0, help="Seed of the state sampler."),
    quick: bool = typer.Option(False, "--quick", help="Small defaults (a minute), for CI."),
    store: Path = typer.Option(None, help="SQLite store (default OUT/bench.sqlite; resumes)."),
    plane: str = typer.Option(None, help="Two state names drawn on the axes: x,y."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """The solver comparison study of SPEC: closed loops and a sweep, as a report in OUT."""
    from impc_framework.reporting.study import plan_study, run_study

    try:
        plan = plan_study(
            spec,
            solvers=_listed(solvers, str, "solvers"),
            accuracy=_listed(accuracy, str, "accuracy"),
            horizons=_listed(horizons, int, "horizons"),
            methods=_listed(methods, str, "methods"),
            states=states,
            states_file=states_file,
            seed=seed,
            quick=quick,
            plane=plane.split(",") if plane is not None else None,
        )
        result = run_study(
            plan,
            out,
            store=store,
            log=lambda line: console.print(line, highlight=False),
            progress=progress,
        )
    except ImpcError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        err_console.print("interrupted: the stored trials stay; run the same command to resume")
        raise typer.Exit(code=130) from None
    console.print(f"wrote {result.report.readme} ({result.inserted} new trials)")
    if not result.report.ok:
        failed = ", ".join(r.study for r in result.report.runs if r.status != "ok")
        err_console.print(f"[bold red]failed:[/] {failed}", highlight=False)
        raise typer.Exit(code=1)


def _expand_multi_value(argv: list[str]) -> list[str]:
    out, i = [], 0
    while i < len(argv):
        out.append(argv[i])
        if argv[i] in _MULTI_VALUE:
            j = i + 1
            values = []
            while j < len(argv) and not argv[j].startswith("--"):
                values.append(argv[j])
                j += 1
            out[-1:] = [tok for v in values for tok in (argv[i], v)] or [argv[i]]
            i = j
            continue
        i += 1
    return out


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``impc`` script: the one error boundary of the command line.

    Bad input or environment (see :func:`impc_framework.boundary.error_line`) and usage
    errors end in one line on stderr and exit code 2; a run that did not complete exits 1.
    """
    args = _expand_multi_value(sys.argv[1:] if argv is None else list(argv))
    try:
        code = app(args=args, prog_name="impc", standalone_mode=False)
    except typer.Abort:
        err_console.print("aborted", highlight=False)
        code = 1
    except Exception as exc:
        # Usage errors are click's (vendored by recent typer): matched by what they offer.
        usage = callable(getattr(exc, "format_message", None)) and hasattr(exc, "exit_code")
        if usage and type(exc).__name__ == "NoArgsIsHelpError":
            console.print(exc.format_message(), markup=False, highlight=False)
            sys.exit(exc.exit_code)
        message = " ".join(exc.format_message().split()) if usage else error_line(exc)
        if message is None:
            raise
        err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
        code = exc.exit_code if usage else BAD_INPUT
    sys.exit(code if isinstance(code, int) else 0)
