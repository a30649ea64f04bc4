"""MkDocs hooks: pages generated at build time from the code itself.

- ``cli.md``: the help of every ``impc`` command, rendered by the CLI (so it cannot drift).
- ``gallery.md`` and ``gallery/*.png``: every spec in ``examples/`` run in closed loop, with
  its summary, its plot and its source (those in ``ANIMATED`` also get an animation,
  ``gallery/*.gif``). The examples are globbed, so a new file there appears here without an
  edit.
- ``deadlocks/escape.png``: ``examples/deadlock_escape.yaml`` run with the escape off and on.
"""

from __future__ import annotations

import io
import re
from pathlib import Path

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
SPEC_SUFFIXES = (".yaml", ".yml", ".toml")
# The paper's case study opens the gallery; the rest follow by name.
FIRST = ("unicycle",)
# Examples shown as an animation too (a GIF of every step costs a minute on a loaded machine).
ANIMATED = ("agents_swap",)

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def cli_commands() -> list[tuple[str, ...]]:
    """Every command and group of ``impc``, as argument paths (``()`` is ``impc`` itself),
    walked from the Typer app so a new command appears on the page without an edit here."""
    import typer

    from impc_framework.cli import app

    def walk(command, path: tuple[str, ...]) -> list[tuple[str, ...]]:
        children = getattr(command, "commands", {})
        return [path] + [p for name in children for p in walk(children[name], (*path, name))]

    return walk(typer.main.get_command(app), ())


def _cli_help(args: tuple[str, ...]) -> str:
    from typer.testing import CliRunner

    from impc_framework.cli import app

    result = CliRunner().invoke(
        app, [*args, "--help"], prog_name="impc", env={"COLUMNS": "100", "NO_COLOR": "1"}
    )
    if result.exit_code != 0:
        raise RuntimeError(f"impc {' '.join(args)} --help failed: {result.output}")
    return _ANSI.sub("", result.output).rstrip()


def cli_page() -> str:
    """Markdown of every command's ``--help``, as the CLI prints it, and the exit codes."""
    from impc_framework.closedloop.summary import StallTest

    stall = StallTest()
    parts = [
        "# Command line",
        "",
        "Generated at build time from `impc … --help` itself. Options of `impc simulate`"
        " whose default comes from the spec show the value the built-in `unicycle` spec"
        " resolves to.",
        "",
        "## Exit codes",
        "",
        "| code | meaning |",
        "|---|---|",
        "| 0 | the run completed; with `--fail-on-unsafe`, `--fail-on-jmax` or"
        " `--fail-on-stall`, also none of that trouble was found |",
        "| 1 | the closed loop ended on an infeasible or failed step; or a `--fail-on-*`"
        " check found unsafe steps (true `h < 0` on the plant), steps at `j_max`, or a stall;"
        " or a study of `impc report` failed |",
        "| 2 | bad input: one line naming the field and the value |",
        "| 130 | `impc bench` interrupted; every finished block is stored |",
        "",
        "Without a `--fail-on-*` flag an unsafe or stalled run still exits 0, but its summary"
        " says UNSAFE / STALLED with the step counts, and the JSON has the same fields"
        " (`unsafe_steps`, `max_iterations_steps`, `infeasible_steps`, `solver_errors`,"
        " `stalled`, `problems`).",
        "",
        f"**Stalled** means: over the last {stall.window} applied steps every input stays"
        f" within {100 * stall.input_tol:g} % of its bound (the larger of `|lower|`,"
        " `|upper|`) of `mpc.input_ref`, while the final distance to the target (over"
        f" `mpc.distance_states`) is at least {100 * stall.far:g} % of the initial one and at"
        f" least {stall.far_abs:g}: the robot stopped short, e.g. in front of an obstacle"
        " ([`StallTest`][impc_framework.StallTest]).",
    ]
    for args in cli_commands():
        heading = " ".join(("impc", *args))
        parts += ["", f"## `{heading}`", "", "```text", _cli_help(args), "```"]
    return "\n".join(parts) + "\n"


def example_paths() -> list[Path]:
    """Every spec file in ``examples/``, the paper's first."""
    paths = [p for p in EXAMPLES.glob("*") if p.suffix in SPEC_SUFFIXES]
    return sorted(paths, key=lambda p: (p.stem not in FIRST, p.name))


def _description(text: str) -> str:
    lines = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        lines.append(line.lstrip("#").strip())
    return " ".join(lines)


def _animation(spec, traj) -> bytes:
    """The closed loop as a GIF, one frame per step."""
    import tempfile

    from impc_framework.viz.animation import animate_closed_loop

    with tempfile.TemporaryDirectory() as folder:
        return animate_closed_loop(spec, traj, Path(folder) / "run.gif", dpi=60).read_bytes()


def _gallery_entry(path: Path) -> tuple[str, bytes, bytes | None]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from impc_framework import load_spec, simulate
    from impc_framework.closedloop.factory import make_controller
    from impc_framework.closedloop.summary import summarize_run
    from impc_framework.viz.figures import plot_trajectories

    spec = load_spec(path)
    traj = simulate(make_controller(spec, "impc", spec.solver))
    summary = summarize_run(spec, traj)
    fig = plot_trajectories(
        spec, [(f"impc ({traj.solver})", traj)], title=f"{spec.name}, N = {spec.mpc.horizon}"
    )
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    text = path.read_text(encoding="utf-8")
    system = spec.model.system
    verdict = "safe" if summary.safe else f"**UNSAFE** at {len(summary.unsafe_steps)} steps"
    lang = "toml" if path.suffix == ".toml" else "yaml"
    md = [
        f"## {spec.name}",
        "",
        _description(text),
        "",
        f"![{spec.name}: closed loop, barriers, start, target and predicted horizons]"
        f"(gallery/{path.stem}.png)",
        "",
        *(
            [
                f"![{spec.name}: every agent's path, separation disc and prediction, step by"
                f" step](gallery/{path.stem}.gif)",
                "",
            ]
            if path.stem in ANIMATED
            else []
        ),
        "| quantity | value |",
        "|---|---|",
        f"| system | {system.n} states, {system.q} inputs, `{system.integrator}`, "
        f"Δt = {system.dt:g} s |",
        "| barriers (relative degree) | "
        + ", ".join(
            f"{b.name}: {b.kind} ({d})"
            for b, d in zip(spec.model.barriers, spec.model.relative_degrees, strict=True)
        )
        + " |",
        f"| MPC | N = {spec.mpc.horizon}, m_cbf = {spec.mpc.mcbf}, "
        f"γ = {', '.join(f'{g:g}' for g in spec.mpc.gamma)}, solver {traj.solver} |",
        f"| min h on the plant | {summary.min_h:.4f} ({verdict}) |",
        f"| final distance to target | {summary.final_distance:.4f} "
        f"(from {summary.initial_distance:.3g}) after {summary.steps_run} steps |",
        *(
            [
                f"| min distance between agents | {summary.min_pairwise_distance:.4f}"
                f" (separation {spec.agents.separation:g}) |",
                "| each agent's final distance | "
                + ", ".join(f"{d:.3f}" for d in summary.agent_final_distances)
                + " |",
            ]
            if spec.agents is not None
            else []
        ),
        f"| QPs per step | mean {summary.mean_iterations:.1f}, max {summary.max_iterations} |",
        f"| trouble | {'; '.join(summary.problems) or 'none'} |",
        "",
        f"Run it: `impc simulate examples/{path.name} --plot out.png --animate out.gif`",
        "",
        f'??? note "examples/{path.name}"',
        "",
        f"    ```{lang}",
        *(f"    {line}" if line else "" for line in text.rstrip().splitlines()),
        "    ```",
        "",
    ]
    gif = _animation(spec, traj) if path.stem in ANIMATED else None
    return "\n".join(md), buffer.getvalue(), gif


def gallery_page(config) -> tuple[str, list[File]]:
    """The gallery's markdown and its generated images (one closed loop per example)."""
    parts = [
        "# Gallery",
        "",
        "Every spec in the repository's `examples/` folder, run in closed loop on the true"
        " plant when these pages were built (the test suite runs the same loops and requires"
        " each to be safe, `min h ≥ 0`, and to end within 10 % of its initial distance from"
        " the target). Shaded: the unsafe set `h < 0` of each barrier, clipped to the"
        " trajectory's extent plus a margin; dashed: the horizon the controller predicted at"
        " four steps.",
        "",
    ]
    images = []
    for path in example_paths():
        md, png, gif = _gallery_entry(path)
        parts.append(md)
        images.append(File.generated(config, f"gallery/{path.stem}.png", content=png))
        if gif is not None:
            images.append(File.generated(config, f"gallery/{path.stem}.gif", content=gif))
    return "\n".join(parts), images


def deadlock_figure(config) -> File:
    """The deadlock example without and with ``mpc.escape`` (docs/deadlocks.md)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from impc_framework import load_spec, simulate
    from impc_framework.closedloop.factory import make_controller
    from impc_framework.closedloop.summary import summarize_run
    from impc_framework.viz.figures import plot_trajectories

    runs = []
    for escape in (False, True):
        spec = load_spec(EXAMPLES / "deadlock_escape.yaml", escape=escape)
        traj = simulate(make_controller(spec, "impc", spec.solver))
        summary = summarize_run(spec, traj)
        verdict = "STALLED" if summary.stalled else f"{summary.final_distance:.2f} m"
        runs.append(
            (f"escape {'on' if escape else 'off'}: {verdict}, min h {traj.min_h:.3g}", traj)
        )
    fig = plot_trajectories(spec, runs, title="a face square to the path, N = 24", predictions=())
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return File.generated(config, "deadlocks/escape.png", content=buffer.getvalue())


def on_files(files: Files, config) -> Files:
    """Add the generated pages and images to the site."""
    gallery, images = gallery_page(config)
    files.append(File.generated(config, "gallery.md", content=gallery))
    files.append(File.generated(config, "cli.md", content=cli_page()))
    for image in images:
        files.append(image)
    files.append(deadlock_figure(config))
    return files
