"""Every shipped spec and example × every solver plugin (and both NMPC baselines) at the
default tier: does each closed loop complete, stay safe and reach its target, and do the
plugins' final states agree?

Writes the table of ``docs/plugin-matrix.md`` between its markers; ``--check`` regenerates it
and exits 1 if it differs from the committed one or any cell fails (the slow test
``tests/test_plugin_matrix.py`` runs that). A cell reads ``ok`` with the run's min h on the
plant and final distance to the target, or what went wrong (status and time step, UNSAFE,
off target). "On target" is the gallery's test (``tests/test_examples.py``): a final distance
of at most 10 % of the initial one, or 0.1. The spread is the largest difference between two
iMPC plugins' final states (∞-norm), which must be at most 1e-3.

Usage::

    python benchmarks/plugin_matrix.py [--check] [--workers K] [--out docs/plugin-matrix.md]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from itertools import combinations
from pathlib import Path

import numpy as np

from impc_framework import load_spec, simulate
from impc_framework.methods import make_controller
from impc_framework.solvers import get_solver, solver_names
from impc_framework.summary import summarize_run

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "plugin-matrix.md"
BEGIN, END = "<!-- plugin-matrix:begin -->", "<!-- plugin-matrix:end -->"
ON_TARGET, ON_TARGET_ABS = 0.1, 0.1
AGREEMENT = 1e-3
NMPC = ("nmpc-ipopt", "nmpc-fatrop")
# Columns shown but not (yet) required to pass: FATROP stops with StopAtTinyStep at t = 1 on
# the three double integrators (``fatrop.tol`` 1e-6 instead of IPOPT's 1e-8 completes the
# slalom; not adopted, since its options mirror IPOPT's).
KNOWN_FAILING = ("nmpc-fatrop",)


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
    return {"ok": not trouble, "cell": cell, "final": np.array(summary.final_state)}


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
        cells = [results[name, c]["cell"] for c in columns]
        lines.append(f"| `{name}` | " + " | ".join(cells) + f" | {verdict} |")
    return "\n".join(lines)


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare with the committed doc")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path, default=DOC)
    args = parser.parse_args(argv)
    names, columns = specs(), contenders()
    jobs = [(n, c) for n in names for c in columns]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        done = pool.map(run, *zip(*jobs, strict=True))
        results = dict(zip(jobs, done, strict=True))
    text = table(results, names, columns)
    doc = args.out.read_text()
    start, stop = doc.index(BEGIN) + len(BEGIN), doc.index(END)
    committed = doc[start:stop].strip()
    bad = failures(text, KNOWN_FAILING)
    for line in bad:
        print(f"failing row: {line}", file=sys.stderr)
    if args.check:
        if text != committed:
            print(f"{args.out} is stale; regenerated table:\n{text}", file=sys.stderr)
            return 1
        return 1 if bad else 0
    args.out.write_text(f"{doc[:start]}\n{text}\n{doc[stop:]}")
    print(text)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
