"""Reports: the notebooks of ``studies/`` run with papermill into one folder (``reports/``).

Layout of a report folder::

    README.md                 every figure and table embedded, provenance, the reproduction notes
    provenance.json           seed, versions, machine, date, the command, per-study status
    notebooks/<study>.ipynb   the executed notebooks
    figures/<name>.png|.svg   written by :func:`save_figure`
    tables/<name>.csv|.md     written by :func:`save_table`
    notes/<study>.md          prose with numbers, written by :func:`save_note`

The notebooks use the public API only; this module gives them the few helpers that keep them
short (figure style, saving, closed-loop plots) and declares what each study must produce, so a
report with a missing figure or table is an error, not a silent gap.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from impc_framework.errors import SpecError
from impc_framework.fileio import atomic_write

FIGURES, TABLES, NOTES, NOTEBOOKS = "figures", "tables", "notes", "notebooks"
KERNEL = "python3"


@dataclass(frozen=True)
class Study:
    """One notebook of ``studies/`` and the files it must write into the report."""

    name: str
    title: str
    figures: tuple[str, ...]
    tables: tuple[str, ...]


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
)

# What the reproduction section always says: how the paper's numbers were made (from the
# authors' released code, see shared/paper/README.md and impc_framework/data/PROVENANCE.md).
REPRODUCTION_PREAMBLE = """\
Our numbers and the paper's are set side by side; they are not expected to agree to the digit.
What differs, and why:

- **Convergence test.** The paper's text stops when `e_abs < ε_abs` *or* `e_rel < ε_rel`; the
  authors' code (which made the figures and tables) requires *both*, with `e_abs` an RMS change.
  Every figure here uses the code's test, `convergence={"policy": "reference"}`; the policy of
  the benchmark rows is stated with Tables I and II. With the text's test the closed loop needs
  far fewer QPs per step (Fig. 4 shows both).
- **The paper's "iMPC-DHOCBF (m_cbf = 1)" rows** of Tables I and II were produced by its
  m_cbf = 2 code (hence their infeasibility rates identical to the m_cbf = 2 rows). Our m_cbf = 1
  rows are true m_cbf = 1; compare the paper's m_cbf = 1 rows with our m_cbf = 2 rows as well.
- **The paper's NMPC baseline timed YALMIP model building** inside every time step (a new model
  per call, MATLAB on an i7-8700). Ours builds the CasADi/IPOPT problem once and times the
  solve; its build time is reported separately. The NMPC/iMPC ratio therefore shrinks by orders
  of magnitude, and that is the honest comparison of the two methods.
- **OSQP settings**: eps 1e-3 (accuracy tier `low`) as in the authors' code, but one persistent,
  warm-started solver per time step instead of a new one per iteration.
- **Infeasible** means: the solver named in the row said so (or returned another non-solved
  status). A solver's infeasibility is a claim, not a fact about the problem (see the solver
  comparison).
"""


# --------------------------------------------------------------------------- helpers for notebooks


def figure_style() -> None:
    """The one look of every report figure (seaborn, readable at a glance)."""
    import matplotlib

    matplotlib.use("Agg")
    import seaborn as sns

    sns.set_theme(style="whitegrid", context="notebook", palette="colorblind")


def plain_log_axis(ax, axis: str = "y") -> None:
    """Log scale labelled with plain numbers at 1, 2, 5 × 10^k (0.02, 0.5, 10, …)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    getattr(ax, f"set_{axis}scale")("log")
    target = ax.yaxis if axis == "y" else ax.xaxis
    target.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    target.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    target.set_minor_formatter(NullFormatter())


def save_figure(fig, out_dir: str | Path, name: str) -> tuple[Path, Path]:
    """Write a matplotlib figure as ``figures/<name>.png`` and ``.svg``; return both paths."""
    folder = Path(out_dir) / FIGURES
    folder.mkdir(parents=True, exist_ok=True)
    paths = (folder / f"{name}.png", folder / f"{name}.svg")
    fig.savefig(paths[0], dpi=150, bbox_inches="tight")
    fig.savefig(paths[1], bbox_inches="tight")
    return paths


def _cell(value: Any) -> str:
    if isinstance(value, float | np.floating):
        if np.isnan(value):
            return "–"
        return f"{value:.4g}"
    return str(value).replace("|", "\\|").replace("\n", " ")


def markdown_table(df: pd.DataFrame, *, index: bool = False) -> str:
    """A GitHub-flavoured Markdown table of ``df`` (NaN shown as ``–``)."""
    frame = df.reset_index() if index else df
    header = [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    for row in frame.itertuples(index=False):
        lines.append("| " + " | ".join(_cell(v) for v in row) + " |")
    return "\n".join(lines) + "\n"


def save_table(
    df: pd.DataFrame, out_dir: str | Path, name: str, *, index: bool = False
) -> tuple[Path, Path]:
    """Write ``tables/<name>.csv`` and ``tables/<name>.md``; return both paths."""
    folder = Path(out_dir) / TABLES
    folder.mkdir(parents=True, exist_ok=True)
    paths = (folder / f"{name}.csv", folder / f"{name}.md")
    df.to_csv(paths[0], index=index)
    atomic_write(paths[1], markdown_table(df, index=index))
    return paths


def save_note(out_dir: str | Path, study: str, text: str) -> Path:
    """Write ``notes/<study>.md``: prose with measured numbers, shown under the study's section.

    A note's paragraphs that start with ``Paper:`` are also collected into the README's
    reproduction section, so every comparison with the paper is stated once.
    """
    folder = Path(out_dir) / NOTES
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{study}.md"
    atomic_write(path, text.strip() + "\n")
    return path


def closed_loop_row(label: str, spec, traj) -> dict[str, Any]:
    """One row of a closed-loop summary table (safety measured on the plant)."""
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
    """``studies/`` of the source tree this package is installed from (editable install)."""
    folder = Path(__file__).resolve().parent.parent / "studies"
    if not folder.is_dir():
        raise SpecError(
            "studies",
            str(folder),
            "not found: `impc report` runs from a source checkout (pip install -e .)",
        )
    return folder


def expected_files(out_dir: str | Path, studies: Iterable[Study] = STUDIES) -> list[Path]:
    """Every file a complete report holds (notebooks, figures in PNG and SVG, tables)."""
    out = Path(out_dir)
    files = []
    for study in studies:
        files.append(out / NOTEBOOKS / f"{study.name}.ipynb")
        files += [out / FIGURES / f"{f}.{ext}" for f in study.figures for ext in ("png", "svg")]
        files += [out / TABLES / f"{t}.{ext}" for t in study.tables for ext in ("csv", "md")]
    return files


QUICK_GRID = {
    "methods": ("impc", "nmpc"),
    "solvers": ("osqp",),
    "horizons": (8, 24),
    "mcbfs": (1, 2),
    "gammas": (0.4, 0.6),
    "policy": "reference",
}
QUICK_STATES = 12


def quick_store(path: str | Path, seed: int = 0, *, progress: bool = False) -> Path:
    """A small benchmark store for ``--quick``: :data:`QUICK_STATES` of the paper's 1000
    states (chosen with ``seed``), two horizons, both methods, both orders and decay rates.

    Resumes: trials already in ``path`` are not run again.
    """
    from impc_framework.bench import Grid, StateSet, run_sweep
    from impc_framework.data import data_path
    from impc_framework.model.spec import load_spec

    model = load_spec("unicycle").model
    paper = StateSet.from_csv(data_path("initial_states_1000.csv"), model)
    rows = np.sort(
        np.random.default_rng(seed).choice(len(paper.states), QUICK_STATES, replace=False)
    )
    states = StateSet(paper.states[rows], f"{paper.source} rows {rows.tolist()}", seed)
    run_sweep("unicycle", Grid(**QUICK_GRID), states, store=path, progress=progress)
    return Path(path)


@dataclass(frozen=True)
class StudyRun:
    """How one notebook ran: ``status`` is ``ok`` or ``failed`` (with the error)."""

    study: str
    status: str
    seconds: float
    error: str = ""
    missing: tuple[str, ...] = ()


@dataclass(frozen=True)
class ReportResult:
    """A finished report: its folder, README and one :class:`StudyRun` per notebook."""

    out_dir: Path
    readme: Path
    runs: tuple[StudyRun, ...] = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        return all(r.status == "ok" for r in self.runs)


def run_report(
    out_dir: str | Path = "reports",
    *,
    quick: bool = False,
    store: str | Path | None = None,
    seed: int = 0,
    only: Sequence[str] | None = None,
    log: Callable[[str], None] = print,
) -> ReportResult:
    """Run the studies with papermill and write the report folder (see the module docstring).

    ``store`` defaults to ``<out_dir>/bench.sqlite`` (made by ``impc bench``) and, with
    ``quick``, to ``<out_dir>/bench-quick.sqlite``, which is swept here first (resuming).
    Every notebook runs even when an earlier one fails; the result says which failed.
    """
    import papermill as pm

    out = Path(out_dir).resolve()
    names = [s.name for s in STUDIES]
    unknown = [n for n in (only or []) if n not in names]
    if unknown:
        raise SpecError("study", unknown, f"must be among {', '.join(names)}")
    studies = [s for s in STUDIES if not only or s.name in only]
    source = studies_dir()
    for folder in (NOTEBOOKS, FIGURES, TABLES, NOTES):
        (out / folder).mkdir(parents=True, exist_ok=True)
    if store is None:
        store = out / ("bench-quick.sqlite" if quick else "bench.sqlite")
    store = Path(store).resolve()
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
    runs = []
    for study in studies:
        log(f"running {study.name}")
        start = time.perf_counter()
        error = ""
        try:
            pm.execute_notebook(
                source / f"{study.name}.ipynb",
                out / NOTEBOOKS / f"{study.name}.ipynb",
                parameters={"out_dir": str(out), "quick": quick, "store": str(store), "seed": seed},
                kernel_name=KERNEL,
                cwd=str(out),
                progress_bar=False,
            )
        except Exception as exc:  # noqa: BLE001 - one failed study must not stop the others
            error = f"{type(exc).__name__}: {str(exc).strip().splitlines()[-1] if str(exc) else ''}"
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
    command = "impc report" + (" --quick" if quick else "") + f" --out {out_dir}"
    readme = write_readme(
        out, runs, studies=studies, quick=quick, seed=seed, store=store, command=command
    )
    return ReportResult(out, readme, tuple(runs))


# --------------------------------------------------------------------------- README


def _relative(path: Path, base: Path) -> str:
    try:
        return str(path.relative_to(base))
    except ValueError:
        return str(path)


def _paper_paragraphs(text: str) -> list[str]:
    """The paragraphs of a note that compare with the paper, each on one line."""
    return [
        " ".join(p.split()).removeprefix("Paper:").strip()
        for p in text.split("\n\n")
        if p.strip().startswith("Paper:")
    ]


def write_readme(
    out_dir: Path,
    runs: Sequence[StudyRun],
    *,
    studies: Sequence[Study],
    quick: bool,
    seed: int,
    store: Path,
    command: str,
) -> Path:
    """``README.md`` of the report: provenance, every figure and table, the reproduction notes."""
    from impc_framework.provenance import machine, now, versions

    out = Path(out_dir)
    info = {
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
    mach = info["machine"]
    lines = [
        "# impc_framework report" + (" (quick run)" if quick else ""),
        "",
        f"Regenerate with `{command}` from the repository root. Every number below comes from "
        "that run of the code.",
        "",
        "| | |",
        "| --- | --- |",
        f"| created | {info['created_at']} |",
        f"| seed | {seed} |",
        f"| benchmark store | `{info['store']}` |",
        f"| machine | {mach['cpu']}, {mach['cores']} cores, {mach['memory_gib']} GiB, "
        f"{mach['system']} ({mach['machine']}) |",
        "| versions | " + ", ".join(f"{k} {v}" for k, v in info["versions"].items()) + " |",
        "",
    ]
    if quick:
        lines += [
            "**Quick run**: small parameter sets (a few states, two horizons), for CI. "
            "Its numbers are not the paper's comparison; the full run is `impc report`.",
            "",
        ]
    lines += ["| study | status | time (s) |", "| --- | --- | --- |"]
    lines += [
        f"| [{r.study}](notebooks/{r.study}.ipynb) | {r.status}"
        + (f": {r.error}" if r.error else "")
        + (f" (missing {', '.join(r.missing)})" if r.missing else "")
        + f" | {r.seconds:.0f} |"
        for r in runs
    ]
    lines.append("")
    paper_notes = []
    for study in studies:
        lines += [f"## {study.title}", ""]
        if by_name.get(study.name) and by_name[study.name].status != "ok":
            lines += [
                f"> **This study failed**: {by_name[study.name].error or 'missing files'}",
                "",
            ]
        note = out / NOTES / f"{study.name}.md"
        if note.is_file():
            text = note.read_text(encoding="utf-8")
            lines += [text.strip(), ""]
            short = study.title.split(" — ")[0]
            paper_notes += [f"*{short}*: {p}" for p in _paper_paragraphs(text)]
        for fig in study.figures:
            if (out / FIGURES / f"{fig}.png").is_file():
                lines += [f"![{fig}](figures/{fig}.png)", "", f"[SVG](figures/{fig}.svg)", ""]
        for table in study.tables:
            md = out / TABLES / f"{table}.md"
            if md.is_file():
                lines += [
                    f"**{table}** ([CSV](tables/{table}.csv))",
                    "",
                    md.read_text(encoding="utf-8").strip(),
                    "",
                ]
    lines += [
        "## Reproduction: where our numbers differ from the paper's, and why",
        "",
        REPRODUCTION_PREAMBLE.strip(),
        "",
    ]
    if paper_notes:
        lines += ["Measured in this run:", ""]
        lines += [f"- {p}" for p in paper_notes]
        lines.append("")
    path = out / "README.md"
    atomic_write(path, "\n".join(lines))
    return path
