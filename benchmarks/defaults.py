"""Which accuracy tier and which solver should be the defaults: both claims measured.

1. **Agreement.** The paper's closed loop (the shipped ``unicycle`` spec, 45 steps) with every
   installed plugin at every tier; per tier the largest difference between any two plugins of
   the final state (∞-norm), of ``min h`` on the plant, and of the whole state trajectory. A
   tier qualifies when every plugin completes and the final states and ``min h`` agree within
   ``--tolerance`` (1e-3).
2. **Speed at the qualifying tier.** One time step from a fresh controller state (as in Tables
   I and II) on the paper's benchmark states, every plugin interleaved state by state in one
   process, so the ratios to the fastest are measured side by side.

Usage::

    python benchmarks/defaults.py [--count 100] [--horizons 4 12 24] [--tolerance 1e-3]
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from impc_framework import IterativeMPC, load_spec, simulate, solver_names
from impc_framework.config import ACCURACY_TIERS
from impc_framework.data import data_path


def agreement(tier: str) -> dict[str, float | bool]:
    """Closed loops of every plugin at ``tier``; the largest pairwise differences."""
    spec = load_spec("unicycle", accuracy=tier)
    runs = {name: simulate(IterativeMPC(spec, name)) for name in solver_names()}
    completed = all(t.status == "completed" for t in runs.values())
    out: dict[str, float | bool] = {"completed": completed, "final": 0.0, "min_h": 0.0, "path": 0.0}
    for a, b in itertools.combinations(runs.values(), 2):
        out["min_h"] = max(out["min_h"], abs(a.min_h - b.min_h))
        if a.states.shape != b.states.shape:
            out["final"] = out["path"] = float("inf")
            continue
        out["final"] = max(out["final"], float(np.abs(a.states[-1] - b.states[-1]).max()))
        out["path"] = max(out["path"], float(np.abs(a.states - b.states).max()))
    return out


def speed(tier: str, horizons: list[int], count: int, seed: int) -> dict[tuple[int, str], float]:
    """Median wall time of one step (s) per (N, plugin), plugins interleaved per state."""
    states = np.loadtxt(data_path("initial_states_1000.csv"), delimiter=",", skiprows=1)
    chosen = np.random.default_rng(seed).choice(len(states), count, replace=False)
    medians = {}
    for N in horizons:
        spec = load_spec("unicycle", horizon=N, accuracy=tier, convergence={"policy": "reference"})
        controllers = {name: IterativeMPC(spec, name) for name in solver_names()}
        times: dict[str, list[float]] = {name: [] for name in controllers}
        for i in chosen:
            for name, controller in controllers.items():
                controller.reset()
                start = time.perf_counter()
                controller.step(states[i])
                times[name].append(time.perf_counter() - start)
        medians |= {(N, name): float(np.median(t)) for name, t in times.items()}
    return medians


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100, help="paper states per horizon")
    parser.add_argument("--horizons", type=int, nargs="+", default=[4, 12, 24])
    parser.add_argument("--tolerance", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    print("tier  completed  |Δ final x|∞  |Δ min h|  |Δ x_t|∞ over the loop  qualifies")
    qualifying = []
    for tier in ACCURACY_TIERS:
        a = agreement(tier)
        ok = bool(a["completed"]) and max(a["final"], a["min_h"]) <= args.tolerance
        if ok:
            qualifying.append(tier)
        print(
            f"{tier:5} {a['completed']!s:10} {a['final']:12.2e} {a['min_h']:10.2e} "
            f"{a['path']:23.2e}  {'yes' if ok else 'no'}"
        )
    if not qualifying:
        print(f"no tier agrees within {args.tolerance:g}")
        return
    tier = qualifying[0]
    medians = speed(tier, args.horizons, args.count, args.seed)
    print(f"\none step from {args.count} paper states at tier {tier!r} (reference test)")
    print("N    " + "  ".join(f"{name:>18}" for name in solver_names()))
    for N in args.horizons:
        fastest = min(medians[N, name] for name in solver_names())
        cells = [
            f"{1e3 * medians[N, name]:8.2f} ms ({medians[N, name] / fastest:4.1f}×)"
            for name in solver_names()
        ]
        print(f"{N:<4} " + "  ".join(f"{c:>18}" for c in cells))


if __name__ == "__main__":
    main()
