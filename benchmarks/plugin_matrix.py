"""Every shipped spec and example × every solver plugin (and both NMPC baselines) at the
default tier: does each closed loop complete, stay safe and reach its target, and do the
plugins' final states agree?

Writes the table of ``docs/plugin-matrix.md`` between its markers, and from the same runs the
measured table of ``docs/changing-world.md`` (its examples with the default solver and the NMPC
on IPOPT); ``--check`` regenerates both and exits 1 if either differs from the committed one or
any cell fails (the slow test ``tests/test_plugin_matrix.py`` runs that). A cell reads ``ok``
with the run's min h on the plant and final distance to the target (and how many steps the
NMPC's fallback solved), or what went wrong (status and time step, UNSAFE, off target). "On
target" is the gallery's test (``tests/test_examples.py``): a final distance of at most 10 % of
the initial one, or 0.1. The spread is the largest difference between two
iMPC plugins' final states (∞-norm), which must be at most 1e-3.

Usage::

    python benchmarks/plugin_matrix.py [--check] [--workers K] [--only osqp,nmpc-fatrop]

``--only`` (with ``--check``) reruns the named columns alone and compares their cells: the
slow test's budget (the full check took 3 min 26 s with 2 workers on the shared 2-core
machine; OSQP's and FATROP's columns, the two that had false verdicts or stops, about a third).
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from itertools import combinations
from pathlib import Path

import numpy as np

from impc_framework import load_spec, simulate
from impc_framework.closedloop.factory import make_controller
from impc_framework.closedloop.summary import summarize_run
from impc_framework.solvers import get_solver, solver_names

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "plugin-matrix.md"
WORLD_DOC = ROOT / "docs" / "changing-world.md"
# The examples of docs/changing-world.md (one a test spec, run for that table only).
WORLD = (
    "examples/moving_obstacle.yaml",
    "examples/reference_tracking.yaml",
    "examples/polygon_room.yaml",
    "tests/specs/unicycle_polygon.yaml",
)
ON_TARGET, ON_TARGET_ABS = 0.1, 0.1
AGREEMENT = 1e-3
NMPC = ("nmpc-ipopt", "nmpc-fatrop")


def specs() -> list[str]:
    """The built-in spec and every example, by the name the CLI takes."""
    examples = sorted(p for p in (ROOT / "examples").glob("*") if p.suffix in (".yaml", ".toml"))
    return ["unicycle", *(str(p.relative_to(ROOT)) for p in examples)]


def contenders() -> list[str]:
    """Every registered plugin whose solver is installed, then the NMPC baselines."""
    plugins = []
    for name in solver_names():
        try:
            get_solver(name)
        except Exception:  # noqa: BLE001, S112 - a plugin that cannot run has no column
            continue
        plugins.append(name)
    return [*plugins, *NMPC]


def run(spec_name: str, contender: str) -> dict:
    """One closed loop at the spec's defaults: its verdict and final state."""
    spec = load_spec(ROOT / spec_name if spec_name.endswith((".yaml", ".toml")) else spec_name)
    if contender in NMPC:
        controller = make_controller(spec, contender)
    else:
        controller = make_controller(spec, "impc", contender)
    traj = simulate(controller)
    summary = summarize_run(spec, traj)
    reach = max(ON_TARGET * summary.initial_distance, ON_TARGET_ABS)
    trouble = []
    if summary.status != "completed":
        failed = next(t for t, r in enumerate(traj.results) if not r.status.applied)
        trouble.append(f"{summary.status} at t = {failed}")
    if not summary.safe:
        trouble.append(f"UNSAFE (min h {summary.min_h:.3g})")
    if summary.final_distance > reach:
        trouble.append(f"off target ({summary.final_distance:.3g})")
    if summary.stalled:
        trouble.append("stalled")
    cell = "; ".join(trouble) or f"ok {summary.min_h:.3f} / {summary.final_distance:.3f}"
    return {
        "ok": not trouble,
        "cell": cell,
        "final": np.array(summary.final_state),
        "min_h": summary.min_h,
        "distance": summary.final_distance,
        "fallbacks": len(summary.fallback_steps),
    }


def table(results: dict[tuple[str, str], dict], names: list[str], columns: list[str]) -> str:
    """The Markdown table: one row per spec, one column per contender, then the spread."""
    plugins = [c for c in columns if c not in NMPC]
    lines = [
        "| spec | " + " | ".join(columns) + " | spread |",
        "|---" * (len(columns) + 2) + "|",
    ]
    for name in names:
        finals = [results[name, c]["final"] for c in plugins if results[name, c]["ok"]]
        spread = max(
            (float(np.max(np.abs(a - b))) for a, b in combinations(finals, 2)), default=0.0
        )
        verdict = "≤ 1e-3" if spread <= AGREEMENT else f"{spread:.2g} > 1e-3"
        cells = [_cell(results[name, c]) for c in columns]
        lines.append(f"| `{name}` | " + " | ".join(cells) + f" | {verdict} |")
    return "\n".join(lines)


def _cell(result: dict) -> str:
    fallbacks = result["fallbacks"]
    return result["cell"] + (f" ({fallbacks} fallback)" if fallbacks else "")


def world_table(results: dict[tuple[str, str], dict]) -> str:
    """docs/changing-world.md's measured table: min h and final distance, default solver and
    NMPC on IPOPT."""
    solver = load_spec("unicycle").solver
    lines = [
        f"| spec | min h ({solver}) | final distance ({solver}) | min h (NMPC) "
        "| final distance (NMPC) |",
        "|---|---|---|---|---|",
    ]
    for name in WORLD:
        ours, nmpc = results[name, solver], results[name, "nmpc-ipopt"]
        lines.append(
            f"| `{name}` | {ours['min_h']:.3f} | {ours['distance']:.3f} | {nmpc['min_h']:.3f} "
            f"| {nmpc['distance']:.3f} |"
        )
    return "\n".join(lines)


def _block(path: Path, name: str) -> tuple[str, int, int]:
    """The text of ``path`` and where its ``name`` block's content starts and stops."""
    doc = path.read_text()
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    return doc, doc.index(begin) + len(begin), doc.index(end)


def failures(text: str, skip: tuple[str, ...] = ()) -> list[str]:
    """The rows of a table with a cell that is not ``ok`` (outside the ``skip`` columns) or a
    spread beyond 1e-3."""
    lines = text.splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    bad = []
    for line in lines[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        judged = [c for h, c in zip(header[1:-1], cells[1:-1], strict=True) if h not in skip]
        if any(not c.startswith("ok ") for c in judged) or cells[-1] != "≤ 1e-3":
            bad.append(line)
    return bad


def _cells(text: str) -> dict[tuple[str, str], str]:
    """``(spec, column) → cell`` of a table."""
    lines = text.splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    cells = {}
    for line in lines[2:]:
        row = [c.strip() for c in line.strip("|").split("|")]
        cells.update({(row[0], h): c for h, c in zip(header[1:], row[1:], strict=True)})
    return cells


def check_columns(results: dict, names: list[str], columns: list[str]) -> list[str]:
    """The committed cells of ``columns`` that a new run does not reproduce, or that fail."""
    doc, start, stop = _block(DOC, "plugin-matrix")
    committed = _cells(doc[start:stop].strip())
    problems = []
    for name in names:
        for column in columns:
            new, old = _cell(results[name, column]), committed.get((f"`{name}`", column))
            if new != old or not new.startswith("ok "):
                problems.append(f"{name} × {column}: committed {old!r}, now {new!r}")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare with the committed doc")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument(
        "--only",
        help="with --check: regenerate and compare only these comma-separated columns",
    )
    args = parser.parse_args(argv)
    names, columns = specs(), contenders()
    if args.only:
        chosen = args.only.split(",")
        jobs = [(n, c) for n in names for c in chosen]
    else:
        solver = load_spec("unicycle").solver
        jobs = [(n, c) for n in names for c in columns]
        jobs += [(n, c) for n in WORLD if n not in names for c in (solver, "nmpc-ipopt")]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        done = pool.map(run, *zip(*jobs, strict=True))
        results = dict(zip(jobs, done, strict=True))
    if args.only:
        problems = check_columns(results, names, chosen)
        for line in problems:
            print(line, file=sys.stderr)
        return 1 if problems or not args.check else 0
    text = table(results, names, columns)
    bad = failures(text)
    for line in bad:
        print(f"failing row: {line}", file=sys.stderr)
    stale = False
    blocks = ((DOC, "plugin-matrix", text), (WORLD_DOC, "world", world_table(results)))
    for path, name, new in blocks:
        doc, start, stop = _block(path, name)
        if args.check:
            if new != doc[start:stop].strip():
                print(f"{path} is stale; regenerated table:\n{new}", file=sys.stderr)
                stale = True
        else:
            path.write_text(f"{doc[:start]}\n{new}\n{doc[stop:]}")
            print(new)
    return 1 if bad or stale else 0


if __name__ == "__main__":
    sys.exit(main())
