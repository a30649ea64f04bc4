"""Reports: the notebooks of ``studies/`` run with papermill into one folder (``reports/``).

Layout of a report folder::

    README.md                 findings, every figure, short tables, links to the long ones
    report.html               the README as one self-contained page (figures as data URIs)
    provenance.json           seed, versions, machine, date, the command, per-study status
    notebooks/<study>.ipynb   the executed notebooks
    figures/<name>.png|.svg   written by :func:`save_figure`
    tables/<name>.csv|.md     written by :func:`save_table`
    notes/<study>.md          prose with numbers, written by :func:`save_note`

Also here: the notebooks' helpers, the files each :class:`Study` must write, and the
:class:`ReportDefinition` of the paper's report, :data:`PAPER_REPORT` (docs/choices.md,
"Reports from notebooks").
"""

from __future__ import annotations

import base64
import html
import json
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from impc_framework.errors import SpecError
from impc_framework.fileio import atomic_path, atomic_write

FIGURES, TABLES, NOTES, NOTEBOOKS = "figures", "tables", "notes", "notebooks"
KERNEL = "python3"


@dataclass(frozen=True)
class Study:
    """One notebook of ``studies/``: the files it must write into the report, its parameters.

    Parameters
    ----------
    name : str
        The notebook's name without ``.ipynb``; also its note's.
    title : str
        Its section title in the README; the part before its first em dash heads its findings.
    figures : tuple of str
        Figures it must write (``figures/<name>.png`` and ``.svg``).
    tables : tuple of str
        Tables it must write (``tables/<name>.csv`` and ``.md``).
    parameters : tuple of str
        The parameters ``impc report`` gives it (papermill warns of any its parameters cell
        lacks); a study that takes ``store`` reads the benchmark store.
    """

    name: str
    title: str
    figures: tuple[str, ...]
    tables: tuple[str, ...]
    parameters: tuple[str, ...] = ("out_dir", "quick", "store", "seed")


STUDIES: tuple[Study, ...] = (
    Study(
        "fig2_trajectories",
        "Fig. 2 — open-loop and closed-loop trajectories",
        ("fig2a_open_loop_iterations", "fig2b_impc_mcbf2", "fig2c_nmpc_mcbf2", "fig2d_mcbf1"),
        ("fig2_closed_loops",),
    ),
    Study(
        "fig3_convergence",
        "Fig. 3 — convergence of every state across iterations at t = 6",
        ("fig3_state_convergence",),
        ("fig3_iterations_t6",),
    ),
    Study(
        "fig4_iterations",
        "Fig. 4 — iterations to converge per time step",
        ("fig4_iterations_per_step",),
        ("fig4_iterations",),
    ),
    Study(
        "tables_benchmark",
        "Tables I and II — one time step from random states",
        ("tables_time_per_step",),
        ("table1_gamma04", "table2_gamma06", "table_ratio_nmpc_impc", "benchmark_summary"),
    ),
    Study(
        "solver_comparison",
        "QP solvers compared: OSQP, Clarabel, PIQP (and IPOPT's NMPC)",
        ("solvers_time_per_step", "solvers_agreement"),
        ("solvers_summary", "solvers_agreement"),
    ),
    # Reads the record of `impc bench-speed --json` (benchmarks/results/speed.json), not the
    # store; with --quick it runs the benchmark's quick mode itself.
    Study(
        "speed_benchmark",
        "Speed — iMPC against the NMPC baselines (impc bench-speed)",
        ("speed_speedups", "speed_qp_split", "speed_cost_ratio"),
        ("speed_cold", "speed_loop", "speed_targets"),
        ("out_dir", "quick", "seed"),
    ),
    # Reads benchmarks/results/agents.json (python benchmarks/agents.py --json), quick or not.
    Study(
        "agents",
        "Many agents — time per step against the number of agents",
        ("agents_time_vs_agents",),
        ("agents_scaling", "agents_fit"),
        ("out_dir", "quick", "seed"),
    ),
    # Reads the record of benchmarks/deadlock.py (benchmarks/results/deadlock.json) in either
    # mode: the suite takes half an hour, and the study never re-runs it.
    Study(
        "deadlock",
        "Deadlocks — stopping in front of an obstacle, and the escape",
        ("deadlock_gallery", "deadlock_reach"),
        ("deadlock_summary", "deadlock_scenes"),
        ("out_dir", "quick", "seed"),
    ),
)

# The report's opening text and its explanations belong to the studies, not to this runner:
# ``studies/report_intro.md`` (if present) is placed under the README's title.
INTRO_FILE = "report_intro.md"


@dataclass(frozen=True)
class ReportDefinition:
    """What one report is: its studies in order, its title and opening text, its store.

    Parameters
    ----------
    name : str
        The report's name (``paper``, ``study``).
    title : str
        The README's title; may name the ``facts`` given to :func:`run_report`
        (``"Study of {spec}"``).
    studies : tuple of Study
        Its notebooks, in order.
    intro_file : str
        A Markdown file of ``studies/`` placed under the title (skipped when absent).
    provenance_first : bool
        The README's first section after the findings says what was run (``facts``, seed,
        date, machine, versions, command).
    quick_note : str
        What a quick run is, shown at the top of a quick report.
    prepare_store : callable, optional
        ``prepare_store(store, quick, seed, log)`` makes or checks the store before the
        notebooks run; ``None`` needs an existing store (made by the caller).
    """

    name: str
    title: str
    studies: tuple[Study, ...]
    intro_file: str = INTRO_FILE
    provenance_first: bool = False
    quick_note: str = (
        "a few states and two horizons, for CI. Its numbers are not the paper's comparison; "
        "the full run is `impc report` on the full sweep."
    )
    prepare_store: Callable[[Path, bool, int, Callable[[str], None]], None] | None = None


# A note's paragraphs that start with this word are collected at the top of the README.
FINDING = "Finding:"


# --------------------------------------------------------------------------- helpers for notebooks


def figure_style() -> None:
    """Set the one look of every report figure (seaborn, readable at a glance).

    Switches matplotlib to the ``Agg`` backend and sets seaborn's ``whitegrid`` style,
    ``notebook`` context and ``colorblind`` palette.
    """
    import matplotlib

    matplotlib.use("Agg")
    import seaborn as sns

    sns.set_theme(style="whitegrid", context="notebook", palette="colorblind")


def plain_log_axis(ax, axis: str = "y") -> None:
    """Put an axis on a log scale labelled with plain numbers at 1, 2, 5 × 10^k (0.02, 0.5, 10, …).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes.
    axis : str
        ``"y"`` or ``"x"``.
    """
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    getattr(ax, f"set_{axis}scale")("log")
    target = ax.yaxis if axis == "y" else ax.xaxis
    target.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    target.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    target.set_minor_formatter(NullFormatter())


def save_figure(fig, out_dir: str | Path, name: str) -> tuple[Path, Path]:
    """Write a matplotlib figure as ``figures/<name>.png`` (150 dpi) and ``.svg``, atomically.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    out_dir : str or Path
        The report folder.
    name : str
        The file name without suffix.

    Returns
    -------
    tuple of Path
        ``(png, svg)``.

    Raises
    ------
    ValueError
        When a patch of the figure is drawn outside its axes
        (:func:`~impc_framework.viz.plane.outside_axes`; an obstacle spilling over a zoomed
        panel's labels): the study fails instead of committing such a figure.
    """
    from impc_framework.viz.plane import outside_axes

    spilled = outside_axes(fig)
    if spilled:
        raise ValueError(f"figure {name}: {spilled[0]} ({len(spilled)} patches outside axes)")
    folder = Path(out_dir) / FIGURES
    png, svg = folder / f"{name}.png", folder / f"{name}.svg"
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=150, bbox_inches="tight")
    with atomic_path(svg) as tmp:
        fig.savefig(tmp, bbox_inches="tight")
    return png, svg


def _cell(value: Any) -> str:
    if isinstance(value, float | np.floating):
        if np.isnan(value):
            return "–"
        return f"{value:.4g}"
    return str(value).replace("|", "\\|").replace("\n", " ")


def markdown_table(df: pd.DataFrame, *, index: bool = False) -> str:
    """Format ``df`` as a GitHub-flavoured Markdown table.

    Floats are shown with 4 significant digits, NaN as ``–``; ``|`` is escaped and line
    breaks become spaces.

    Parameters
    ----------
    df : DataFrame
        The table.
    index : bool
        Include the index as the first column(s).

    Returns
    -------
    str
        The table, one line per row, ending in a newline.
    """
    frame = df.reset_index() if index else df
    header = [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    for row in frame.itertuples(index=False):
        lines.append("| " + " | ".join(_cell(v) for v in row) + " |")
    return "\n".join(lines) + "\n"


def save_table(
    df: pd.DataFrame, out_dir: str | Path, name: str, *, index: bool = False
) -> tuple[Path, Path]:
    """Write ``df`` as ``tables/<name>.csv`` and ``tables/<name>.md`` (:func:`markdown_table`).

    Parameters
    ----------
    df : DataFrame
        The table.
    out_dir : str or Path
        The report folder.
    name : str
        The file name without suffix.
    index : bool
        Write the index too.

    Returns
    -------
    tuple of Path
        ``(csv, md)``.
    """
    folder = Path(out_dir) / TABLES
    csv = folder / f"{name}.csv"
    with atomic_path(csv) as tmp:
        df.to_csv(tmp, index=index)
    return csv, atomic_write(folder / f"{name}.md", markdown_table(df, index=index))


def save_note(out_dir: str | Path, study: str, text: str) -> Path:
    """Write ``notes/<study>.md``: Markdown with measured numbers, the study's README section.

    Paragraphs that start with ``Finding:`` are also collected, in study order, into the
    README's findings at the top. Keep a note short: one small table per result (see
    :func:`markdown_table`), the explanation of a difference next to its number.

    Parameters
    ----------
    out_dir : str or Path
        The report folder.
    study : str
        The study's name.
    text : str
        The note (Markdown); stripped and ended with one newline.

    Returns
    -------
    Path
        The note's path.
    """
    return atomic_write(Path(out_dir) / NOTES / f"{study}.md", text.strip() + "\n")


def closed_loop_row(label: str, spec, traj) -> dict[str, Any]:
    """Summarize one closed loop as a row of a table (safety measured on the plant).

    Parameters
    ----------
    label : str
        The run's name in the table.
    spec : Spec
        The spec it ran with (horizon, order, decay rates, target).
    traj : Trajectory
        The closed loop.

    Returns
    -------
    dict
        ``run``, ``method``, ``solver``, ``N``, ``m_cbf``, ``gamma``, ``status``,
        ``stopped_at_t`` (the first step without an input, NaN if none), ``steps_applied``,
        ``min_h``, ``final_distance_m``, ``iterations_mean``, ``iterations_max`` and
        ``time_per_step_ms``.
    """
    iters = [r.iterations for r in traj.results]
    stop = traj.infeasible_steps
    return {
        "run": label,
        "method": traj.method,
        "solver": traj.solver,
        "N": spec.mpc.horizon,
        "m_cbf": spec.mpc.mcbf,
        "gamma": "/".join(f"{g:g}" for g in spec.mpc.gamma),
        "status": traj.status,
        "stopped_at_t": stop[0] if stop else np.nan,
        "steps_applied": len(traj.inputs),
        "min_h": traj.min_h,
        "final_distance_m": traj.distance(spec.mpc.target, spec.mpc.distance_states),
        "iterations_mean": float(np.mean(iters)) if iters else np.nan,
        "iterations_max": int(max(iters)) if iters else 0,
        "time_per_step_ms": 1e3 * float(np.mean([r.time_s for r in traj.results])),
    }


# --------------------------------------------------------------------------- running the studies


def studies_dir() -> Path:
    """Locate ``studies/`` of the source tree this package is installed from (editable install).

    Returns
    -------
    Path
        The folder of the notebooks.

    Raises
    ------
    SpecError
        Field ``studies``, when the package does not run from a source checkout.
    """
    folder = Path(__file__).resolve().parents[2] / "studies"
    if not folder.is_dir():
        raise SpecError(
            "studies",
            str(folder),
            "not found: `impc report` runs from a source checkout (pip install -e .)",
        )
    return folder


def expected_files(out_dir: str | Path, studies: Iterable[Study] = STUDIES) -> list[Path]:
    """List every file a complete report holds (notebooks, figures in PNG and SVG, tables).

    Parameters
    ----------
    out_dir : str or Path
        The report folder.
    studies : iterable of Study
        The studies of the report.

    Returns
    -------
    list of Path
        Per study: its executed notebook, its figures (``.png``, ``.svg``), its tables
        (``.csv``, ``.md``).
    """
    out = Path(out_dir)
    files = []
    for study in studies:
        files.append(out / NOTEBOOKS / f"{study.name}.ipynb")
        files += [out / FIGURES / f"{f}.{ext}" for f in study.figures for ext in ("png", "svg")]
        files += [out / TABLES / f"{t}.{ext}" for t in study.tables for ext in ("csv", "md")]
    return files


# Tables I and II three ways (studies/tables_benchmark.ipynb): the authors' protocol, the
# defaults with the NMPC baseline. ``impc report`` full runs read the same sweeps, documented in
# studies/report_intro.md; --quick runs them on two horizons and a few states.
QUICK_GRIDS = (
    {
        "methods": ("impc",),
        "solvers": ("osqp",),
        "accuracy": "paper-osqp",
        "policy": "reference",
        "linearization": "previous-iterate",
    },
    {"methods": ("impc", "nmpc")},
)
QUICK_HORIZONS = (8, 24)
QUICK_STATES = 12


def quick_store(path: str | Path, seed: int = 0, *, progress: bool = False) -> Path:
    """Sweep the small benchmark store of ``--quick`` into ``path``, resuming.

    :data:`QUICK_STATES` of the paper's 1000 states (chosen with ``seed``), at
    :data:`QUICK_HORIZONS`, both orders and decay rates, every grid of :data:`QUICK_GRIDS`
    (solver and tier default to the spec's). Trials already in ``path`` are not run again.

    Parameters
    ----------
    path : str or Path
        The store file.
    seed : int
        Chooses the states.
    progress : bool
        Show the sweep's progress bar.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    StoreError
        As :func:`~impc_framework.bench.run_sweep`, for a store it refuses.
    """
    from impc_framework.bench import Grid, StateSet, run_sweep
    from impc_framework.data import data_path
    from impc_framework.model.spec import load_spec

    spec = load_spec("unicycle")
    paper = StateSet.from_csv(data_path("initial_states_1000.csv"), spec.model)
    rows = np.sort(
        np.random.default_rng(seed).choice(len(paper.states), QUICK_STATES, replace=False)
    )
    states = StateSet(paper.states[rows], f"{paper.source} rows {rows.tolist()}", seed)
    for grid in QUICK_GRIDS:
        options = {"solvers": (spec.solver,), "horizons": QUICK_HORIZONS, **grid}
        run_sweep("unicycle", Grid(**options), states, store=path, progress=progress)
    return Path(path)


@dataclass(frozen=True)
class StudyRun:
    """How one notebook ran.

    Parameters
    ----------
    study : str
        The study's name.
    status : str
        ``ok`` or ``failed``.
    seconds : float
        Its wall time (s).
    error : str
        The exception's type and last line, when the notebook raised.
    missing : tuple of str
        Expected files it did not write (or wrote empty), relative to the report folder.
    """

    study: str
    status: str
    seconds: float
    error: str = ""
    missing: tuple[str, ...] = ()


@dataclass(frozen=True)
class ReportResult:
    """A finished report: its folder, README and one :class:`StudyRun` per notebook.

    Parameters
    ----------
    out_dir : Path
        The report folder.
    readme : Path
        Its ``README.md``.
    runs : tuple of StudyRun
        The notebooks run this time.
    """

    out_dir: Path
    readme: Path
    runs: tuple[StudyRun, ...] = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        """Whether every notebook ran and wrote every expected file."""
        return all(r.status == "ok" for r in self.runs)


def _paper_store(store: Path, quick: bool, seed: int, log: Callable[[str], None]) -> None:
    """The paper's report: ``--quick`` sweeps its own small store; a full run needs one."""
    if quick:
        log(f"quick benchmark sweep into {store}")
        quick_store(store, seed)
    elif not store.exists():
        raise SpecError(
            "store",
            str(store),
            "does not exist: run the benchmark sweep first (impc bench unicycle ...), "
            "or use --quick",
        )


PAPER_REPORT = ReportDefinition(
    name="paper",
    title="impc_framework report",
    studies=STUDIES,
    prepare_store=_paper_store,
)


def run_report(
    out_dir: str | Path = "reports",
    *,
    quick: bool = False,
    store: str | Path | None = None,
    seed: int = 0,
    only: Sequence[str] | None = None,
    log: Callable[[str], None] = print,
    definition: ReportDefinition = PAPER_REPORT,
    parameters: Mapping[str, Any] | None = None,
    command: str | None = None,
    facts: Mapping[str, str] | None = None,
) -> ReportResult:
    """Run the studies of ``definition`` with papermill and write the report folder.

    Every notebook runs even when an earlier one fails; the result says which failed. A
    notebook is executed outside the report and moved in when papermill is done. A partial
    run (``only``) keeps the README sections and recorded runs of the other studies.

    Parameters
    ----------
    out_dir : str or Path
        The report folder (the module docstring shows its layout); created as needed.
    quick : bool
        A quick run, passed to every notebook.
    store : str or Path, optional
        The benchmark store; default ``<out_dir>/bench.sqlite`` (made by ``impc bench``),
        with ``quick`` ``<out_dir>/bench-quick.sqlite``. ``definition.prepare_store`` makes or
        checks it (the paper's sweeps the quick store here first, resuming), only when a
        chosen study reads the store (:attr:`Study.parameters`).
    seed : int
        Passed to every notebook (and to ``prepare_store``).
    only : sequence of str, optional
        Names of the studies to run; all when ``None``.
    log : callable
        Called with each line of progress.
    definition : ReportDefinition
        The report; the paper's by default.
    parameters : mapping, optional
        Given to every notebook that declares them, beside ``out_dir``, ``quick``, ``store``
        and ``seed``.
    command : str, optional
        The command recorded in the README and ``provenance.json``; default the
        ``impc report`` command of these arguments.
    facts : mapping of str to str, optional
        What was studied (say the spec file and its hash): the title's fields, in the README
        and ``provenance.json``.

    Returns
    -------
    ReportResult
        The folder, its README and one :class:`StudyRun` per notebook run.

    Raises
    ------
    SpecError
        For an unknown study in ``only``, no ``studies/`` folder (not a source checkout), or
        a store that a chosen study reads and that does not exist (without ``quick`` for the
        paper's report).
    """
    import papermill as pm

    out = Path(out_dir).resolve()
    names = [s.name for s in definition.studies]
    unknown = [n for n in (only or []) if n not in names]
    if unknown:
        raise SpecError("study", unknown, f"must be among {', '.join(names)}")
    studies = [s for s in definition.studies if not only or s.name in only]
    source = studies_dir()
    for folder in (NOTEBOOKS, FIGURES, TABLES, NOTES):
        (out / folder).mkdir(parents=True, exist_ok=True)
    if store is None:
        store = out / ("bench-quick.sqlite" if quick else "bench.sqlite")
    store = Path(store).resolve()
    reads_store = any("store" in s.parameters for s in studies)
    if reads_store and definition.prepare_store is not None:
        definition.prepare_store(store, quick, seed, log)
    elif reads_store and not store.exists():
        raise SpecError("store", str(store), "does not exist")
    given = {
        **(parameters or {}),
        "out_dir": str(out),
        "quick": quick,
        "store": str(store),
        "seed": seed,
    }
    runs = []
    for study in studies:
        log(f"running {study.name}")
        start = time.perf_counter()
        error = ""
        # Executed outside the report and moved in when papermill is done (also after a failed
        # cell): a killed run must not leave a half-executed notebook in OUT.
        with tempfile.TemporaryDirectory(prefix="impc-report-") as scratch:
            executed = Path(scratch) / f"{study.name}.ipynb"
            try:
                pm.execute_notebook(
                    source / f"{study.name}.ipynb",
                    executed,
                    parameters={k: v for k, v in given.items() if k in study.parameters},
                    kernel_name=KERNEL,
                    cwd=str(out),
                    progress_bar=False,
                    # ipykernel ≥ 7 warns on every start that a local TCP kernel is unencrypted.
                    extra_arguments=["--IPKernelApp.log_level=ERROR"],
                )
            except Exception as exc:  # noqa: BLE001 - one failed study must not stop the others
                error = (
                    f"{type(exc).__name__}: {str(exc).strip().splitlines()[-1] if str(exc) else ''}"
                )
            if executed.is_file():
                with atomic_path(out / NOTEBOOKS / f"{study.name}.ipynb") as tmp:
                    shutil.copyfile(executed, tmp)
        missing = tuple(
            str(p.relative_to(out))
            for p in expected_files(out, [study])
            if not p.is_file() or p.stat().st_size == 0
        )
        status = "ok" if not error and not missing else "failed"
        runs.append(StudyRun(study.name, status, time.perf_counter() - start, error, missing))
        log(
            f"  {status} in {runs[-1].seconds:.0f} s"
            + (f": {error}" if error else "")
            + (f"; missing {', '.join(missing)}" if missing else "")
        )
    command = command or (
        "impc report"
        + (" --quick" if quick else "")
        + f" --out {out_dir}"
        + "".join(f" --study {name}" for name in only or [])
    )
    # A partial run (--study) keeps the other studies' sections and their recorded runs.
    recorded = {**(_previous_runs(out) if only else {}), **{r.study: r for r in runs}}
    readme = write_readme(
        out,
        [recorded[s.name] for s in definition.studies if s.name in recorded],
        studies=[s for s in definition.studies if s.name in recorded],
        quick=quick,
        seed=seed,
        store=store,
        command=command,
        definition=definition,
        facts=facts,
    )
    write_html(out)
    return ReportResult(out, readme, tuple(runs))


def _previous_runs(out: Path) -> dict[str, StudyRun]:
    """The study runs recorded in ``out/provenance.json`` by an earlier report, if any."""
    path = out / "provenance.json"
    if not path.is_file():
        return {}
    entries = json.loads(path.read_text(encoding="utf-8")).get("studies", [])
    return {
        e["study"]: StudyRun(e["study"], e["status"], e["seconds"], e["error"], tuple(e["missing"]))
        for e in entries
    }


# --------------------------------------------------------------------------- README


def _relative(path: Path, base: Path) -> str:
    try:
        return str(path.relative_to(base))
    except ValueError:
        return str(path)


def _findings(text: str) -> list[str]:
    """The paragraphs of a note that state a finding, each on one line, without the prefix."""
    return [
        " ".join(p.split()).removeprefix(FINDING).strip()
        for p in text.split("\n\n")
        if p.strip().startswith(FINDING)
    ]


def _without_findings(text: str) -> str:
    return "\n\n".join(p for p in text.split("\n\n") if not p.strip().startswith(FINDING))


_INLINE_ROWS = 10
"""Longest Markdown table of a note the README shows inline; longer ones are linked."""


def _short_tables(note: str, link: str) -> str:
    """``note`` with each Markdown table longer than :data:`_INLINE_ROWS` rows replaced by a
    link to ``link`` (the note itself, which keeps it): the README stays a two-minute read
    (and under 20 KB) however many sources a table grows."""
    out: list[str] = []
    block: list[str] = []
    for line in [*note.splitlines(), ""]:
        if line.lstrip().startswith("|"):
            block.append(line)
            continue
        if block:
            rows = len(block) - 2  # header and separator
            out += (
                block
                if rows <= _INLINE_ROWS
                else [f"*A table of {rows} rows: see [{link}]({link}).*"]
            )
            block = []
        out.append(line)
    return "\n".join(out[:-1])


def _table_links(out: Path, tables: Sequence[str]) -> str:
    """``tables: [a](tables/a.csv) (12 rows) · …``; short tables are also inlined by notes."""
    links = []
    for table in tables:
        csv = out / TABLES / f"{table}.csv"
        if csv.is_file():
            rows = max(sum(1 for _ in csv.open(encoding="utf-8")) - 1, 0)
            links.append(f"[{table}.csv](tables/{table}.csv) ({rows} rows)")
    return "Tables: " + " · ".join(links) if links else ""


def write_readme(
    out_dir: Path,
    runs: Sequence[StudyRun],
    *,
    studies: Sequence[Study],
    quick: bool,
    seed: int,
    store: Path,
    command: str,
    definition: ReportDefinition | None = None,
    facts: Mapping[str, str] | None = None,
) -> Path:
    """Write ``README.md`` of the report, to be read in two minutes, and ``provenance.json``.

    Order: the title, the studies' intro (the definition's ``intro_file``), the findings
    collected from the notes, what was run (with ``definition.provenance_first``), one
    section per study (its note — a short table and the explanation next to each number,
    tables longer than ten rows linked to the note —, its figures, links to its tables as
    CSV), then provenance and run status.

    Parameters
    ----------
    out_dir : Path
        The report folder.
    runs : sequence of StudyRun
        The recorded runs, in study order.
    studies : sequence of Study
        The studies with a section.
    quick : bool
        A quick run (said in the title and at the top).
    seed : int
        The report's seed.
    store : Path
        The benchmark store (recorded relative to ``out_dir`` when inside it).
    command : str
        The command that regenerates the report.
    definition : ReportDefinition, optional
        The report; the paper's when ``None``.
    facts : mapping of str to str, optional
        What was studied: the title's fields; they also go into ``provenance.json``.

    Returns
    -------
    Path
        The README's path.
    """
    from impc_framework.provenance import machine, now, versions

    definition = definition or PAPER_REPORT
    facts = dict(facts or {})
    out = Path(out_dir)
    info = {
        **facts,
        "command": command,
        "quick": quick,
        "seed": seed,
        "store": _relative(store, out),
        "created_at": now(),
        "machine": machine(),
        "versions": versions(),
        "studies": [r.__dict__ | {"missing": list(r.missing)} for r in runs],
    }
    atomic_write(out / "provenance.json", json.dumps(info, indent=2))
    by_name = {r.study: r for r in runs}
    notes = {
        study.name: (out / NOTES / f"{study.name}.md").read_text(encoding="utf-8")
        for study in studies
        if (out / NOTES / f"{study.name}.md").is_file()
    }
    title = definition.title.format(**facts)
    lines = [f"# {title}" + (" (quick run)" if quick else ""), ""]
    if quick:
        lines += [f"> **Quick run**: {definition.quick_note}", ""]
    intro = _studies_intro(definition.intro_file)
    if intro:
        lines += [intro.strip(), ""]
    findings = [
        f"- **{study.title.split(' — ')[0]}**: {finding}"
        for study in studies
        for finding in _findings(notes.get(study.name, ""))
    ]
    if findings:
        lines += ["## Findings", "", *findings, ""]
    mach = info["machine"]
    if definition.provenance_first:
        lines += [
            "## What was run",
            "",
            *(f"- {key.replace('_', ' ')}: `{value}`" for key, value in facts.items()),
            f"- seed {seed}; created {info['created_at']}; store `{info['store']}`",
            f"- machine: {mach['cpu']}, {mach['cores']} cores, {mach['memory_gib']} GiB, "
            f"{mach['system']} ({mach['machine']})",
            "- versions: " + ", ".join(f"{k} {v}" for k, v in info["versions"].items()),
            f"- regenerate (from the repository root; the sweep resumes): `{command}`",
            "",
        ]
    for study in studies:
        lines += [f"## {study.title}", ""]
        run = by_name.get(study.name)
        if run and run.status != "ok":
            lines += [f"> **This study failed**: {run.error or 'missing files'}", ""]
        if study.name in notes:
            note = _without_findings(notes[study.name]).strip()
            lines += [_short_tables(note, f"{NOTES}/{study.name}.md"), ""]
        for fig in study.figures:
            if (out / FIGURES / f"{fig}.png").is_file():
                lines += [f"![{fig}](figures/{fig}.png)", ""]
        links = _table_links(out, study.tables)
        if links:
            lines += [links, ""]
    lines += [
        "## How this report was made",
        "",
        f"`{command}` (from the repository root) on the benchmark store `{info['store']}`, "
        f"created {info['created_at']}, seed {seed}; machine: {mach['cpu']}, "
        f"{mach['cores']} cores, {mach['memory_gib']} GiB, {mach['system']} "
        f"({mach['machine']}). Versions: "
        + ", ".join(f"{k} {v}" for k, v in info["versions"].items())
        + ". Everything is also in [provenance.json](provenance.json); a single-page HTML "
        "version of this README is [report.html](report.html).",
        "",
        "| study | status | time (s) |",
        "| --- | --- | --- |",
    ]
    lines += [
        f"| [{r.study}](notebooks/{r.study}.ipynb) | {r.status}"
        + (f": {r.error}" if r.error else "")
        + (f" (missing {', '.join(r.missing)})" if r.missing else "")
        + f" | {r.seconds:.0f} |"
        for r in runs
    ]
    return atomic_write(out / "README.md", "\n".join(lines) + "\n")


def _studies_intro(name: str = INTRO_FILE) -> str:
    try:
        path = studies_dir() / name
    except SpecError:
        return ""
    return path.read_text(encoding="utf-8") if path.is_file() else ""


# --------------------------------------------------------------------------- HTML


_HTML_STYLE = """
body { font: 15px/1.5 system-ui, sans-serif; max-width: 72rem; margin: 2rem auto;
       padding: 0 1rem; color: #222; }
img { max-width: 100%; height: auto; }
table { border-collapse: collapse; margin: 0.5rem 0 1rem; font-size: 13px; }
th, td { border: 1px solid #ccc; padding: 0.2rem 0.5rem; text-align: left; }
th { background: #f2f2f2; }
code, pre { background: #f6f6f6; font-size: 13px; }
pre { padding: 0.6rem; overflow-x: auto; }
blockquote { border-left: 4px solid #d33; margin: 0; padding: 0.2rem 1rem; background: #fdf2f2; }
"""


def _inline_images(page: str, base: Path) -> str:
    """Replace ``<img src="relative.png">`` by a ``data:`` URI of the file's bytes."""

    def embed(match: re.Match) -> str:
        source = match.group(2)
        path = base / source
        if source.startswith(("data:", "http:", "https:")) or not path.is_file():
            return match.group(0)
        kind = "image/svg+xml" if path.suffix == ".svg" else f"image/{path.suffix[1:]}"
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        return f'{match.group(1)}"data:{kind};base64,{data}"'

    return re.sub(r'(<img\s[^>]*?src=)"([^"]+)"', embed, page)


def write_html(out_dir: str | Path) -> Path:
    """Write ``report.html``: the README as one self-contained page, every figure inline.

    Figures become ``data:`` URIs; links to tables, notebooks and provenance stay relative
    links into the report folder. Raw HTML in the README is not passed through.

    Parameters
    ----------
    out_dir : str or Path
        The report folder, holding ``README.md``.

    Returns
    -------
    Path
        The page's path.
    """
    from markdown_it import MarkdownIt

    out = Path(out_dir)
    text = (out / "README.md").read_text(encoding="utf-8")
    body = MarkdownIt("commonmark", {"html": False}).enable("table").render(text)
    title = next((line[2:] for line in text.splitlines() if line.startswith("# ")), "report")
    page = (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        # An empty inline icon: otherwise a browser asks the server for /favicon.ico.
        '<link rel="icon" href="data:,">\n'
        f"<title>{html.escape(title)}</title>\n<style>{_HTML_STYLE}</style>\n</head>\n<body>\n"
        f"{_inline_images(body, out)}</body>\n</html>\n"
    )
    return atomic_write(out / "report.html", page)
