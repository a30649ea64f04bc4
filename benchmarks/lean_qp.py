"""The same QPs through three forms, interleaved QP by QP: PIQP on the plain rows, PIQP with
single-entry rows as variable bounds, and DAQP on the condensed QP.

The QPs are those of the paper's closed loop (unicycle, m_cbf = 2, γ = 0.4) at each horizon,
recorded once from a PIQP controller; every variant then replays them on its own persistent
solver (update + solve, the CheckedSolver included), each QP through every variant in turn
(the order alternating), so machine load falls on all alike. Per variant and N: the median
over repeats of each QP's time, averaged over the QPs, in ms; the solver's own time; the
largest difference in states and inputs from a tight solve of the same QP (PIQP at the high
tier, untimed); and the largest relative excess of the cost over it (negative: lower cost,
which a looser tier buys with a violation within its tolerance).

Usage::

    python benchmarks/lean_qp.py [--horizons 12 24 48] [--accuracy mid] [--steps 15] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from impc_framework.closedloop.loop import simulate
from impc_framework.control.controller import IterativeMPC
from impc_framework.model.spec import load_spec
from impc_framework.solvers import get_solver

VARIANTS = {
    "piqp rows": ("piqp", {"bounds_from_rows": False}),
    "piqp bounds": ("piqp", {}),
    "daqp condensed": ("daqp", {}),
}


def record(horizon: int, accuracy: str, steps: int):
    """The CFTOC and every QP (set-up data, then the updates) of a PIQP closed loop."""
    spec = load_spec("unicycle", horizon=horizon, accuracy=accuracy)
    controller = IterativeMPC(spec, "piqp")
    cftoc = controller.cftoc
    first, updates = [], []
    qp_data, qp_updates = cftoc.qp_data, cftoc.qp_updates

    def data():
        first.append(qp_data())
        return first[-1]

    def changes():
        updates.append({k: v.copy() for k, v in qp_updates().items()})
        return updates[-1]

    cftoc.qp_data, cftoc.qp_updates = data, changes
    simulate(controller, steps=steps)
    return cftoc, first[0], updates


def _xu(cftoc, z: np.ndarray) -> np.ndarray:
    X, U, _ = cftoc.unpack(z)
    return np.concatenate([X.ravel(), U.ravel()])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="+", default=[12, 24, 48])
    parser.add_argument("--accuracy", default="mid")
    parser.add_argument("--steps", type=int, default=15)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"accuracy {args.accuracy}; ms per QP (update + solve), median of {args.repeats}")
    head = ("N", "QPs", "variant", "total", "solver", "ratio", "max|ΔXU|", "cost gap")
    print("{:>3} {:>4} {:<15} {:>7} {:>7} {:>6} {:>9} {:>9}".format(*head))
    for horizon in args.horizons:
        cftoc, qp0, updates = record(horizon, args.accuracy, args.steps)
        reference = get_solver("piqp")
        tight = reference.setup(qp0, reference.settings("high"))
        exact = []
        for changes in updates:
            tight.update(**changes)
            exact.append(tight.solve())
        solvers = {}
        for label, (name, options) in VARIANTS.items():
            plugin = get_solver(name)
            solvers[label] = plugin.setup(qp0, plugin.settings(args.accuracy, options))
        total = {k: np.zeros((args.repeats, len(updates))) for k in solvers}
        own = {k: np.zeros((args.repeats, len(updates))) for k in solvers}
        points = {k: [] for k in solvers}
        order = list(solvers)
        for rep in range(args.repeats):
            for i, changes in enumerate(updates):
                for label in order if (i + rep) % 2 else order[::-1]:
                    solver = solvers[label]
                    start = time.perf_counter()
                    solver.update(**changes)
                    sol = solver.solve()
                    total[label][rep, i] = time.perf_counter() - start
                    own[label][rep, i] = sol.solve_time_s
                    if rep == 0:
                        ref = exact[i]
                        gap = (sol.objective - ref.objective) / abs(ref.objective)
                        diff = np.abs(_xu(cftoc, sol.x) - _xu(cftoc, ref.x)).max()
                        points[label].append((diff, gap))
        base = np.median(total["piqp rows"], axis=0).mean()
        for label in solvers:
            t = np.median(total[label], axis=0).mean()
            s = np.median(own[label], axis=0).mean()
            diff, gap = np.nanmax(np.array(points[label]), axis=0)
            print(
                f"{horizon:>3} {len(updates):>4} {label:<15} {1e3 * t:>7.3f} {1e3 * s:>7.3f} "
                f"{t / base:>6.2f} {diff:>9.1e} {gap:>9.1e}"
            )


if __name__ == "__main__":
    main()
