"""The QP solver and the per-iteration path per horizon: PIQP and DAQP, each on the ``fast``
path (Python writes theta, one sparse product, the plugin converts the rows) and on the
``compiled`` path (one CasADi call from (x(t), X̄, Ū) to the data; PIQP's own arrays), and
DAQP with its ω slacks kept as variables (``soft_slacks: false``) beside its default, which
makes them soft rows.

Each variant runs the paper's closed loop (unicycle, m_cbf = 2, γ = 0.4, default trust region,
``mid``) for ``--steps`` steps, the variants interleaved, ``--repeats`` times. Per variant and
N: the process's CPU time (``time.process_time``) per QP and per step, the fastest repeat, and
the final state (the loops must agree). CPU time rather than wall time because on a shared,
overloaded machine the wall clock measures the other processes; only ratios carry over.

Usage::

    python benchmarks/qp_path.py [--horizons 8,12,24,48,96] [--steps 40] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from impc_framework.closedloop.loop import simulate
from impc_framework.control.controller import IterativeMPC
from impc_framework.model.spec import load_spec
from impc_framework.provenance import machine, now, versions

# (label, solver, path, solver options)
VARIANTS = [
    *((solver, solver, path, {}) for solver in ("piqp", "daqp") for path in ("fast", "compiled")),
    ("daqp-hard", "daqp", "fast", {"soft_slacks": False}),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", default="8,12,24,48")
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"{machine()['cpu']}, {machine()['cores']} cores; {now()}")
    print(", ".join(f"{k} {v}" for k, v in versions().items()))
    print(f"{'N':>3} {'solver':<9} {'path':<9} {'ms/QP':>7} {'ms/step':>8} {'QPs':>4}  final state")
    for N in (int(h) for h in args.horizons.split(",")):
        ctrls = {
            (label, path): IterativeMPC(
                load_spec("unicycle", horizon=N, solver=solver, path=path), solver_options=options
            )
            for label, solver, path, options in VARIANTS
        }
        best: dict[tuple[str, str], tuple] = {}
        for _ in range(args.repeats):
            for key, controller in ctrls.items():
                controller.reset()
                start = time.process_time()
                traj = simulate(controller, steps=args.steps)
                cpu = time.process_time() - start
                qps = sum(r.iterations for r in traj.results)
                row = (cpu / qps * 1e3, cpu / len(traj.results) * 1e3, qps, traj.states[-1])
                if key not in best or row[0] < best[key][0]:
                    best[key] = row
        for (solver, path), (per_qp, per_step, qps, final) in best.items():
            print(
                f"{N:>3} {solver:<9} {path:<9} {per_qp:7.3f} {per_step:8.3f} {qps:4d}  "
                f"{np.array2string(final, precision=4)}"
            )


if __name__ == "__main__":
    main()
