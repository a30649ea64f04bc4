"""OSQP's polish-first ladder against plain OSQP, on the paper's closed loop, for both schemes.

Per scheme (the default trust region on the consistent linearization, and Eq. (16b) as
printed) the paper's closed loop (the shipped ``unicycle`` spec, 45 steps) runs with OSQP at
the ``mid`` tier with the plugin's default ``polish_first`` (1e-4), without it
(``polish_first: null``, OSQP at eps 1e-6 alone) and at 1e-3, and with PIQP at ``mid``; each
trajectory is compared with PIQP at 1e-9 (the reference). Printed: status, steps, QPs, ADMM (or
PIQP) iterations in total, wall time, and the largest state difference to the reference along
the trajectory and at its end.

Usage::

    python benchmarks/osqp_polish.py
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from impc_framework import IterativeMPC, load_spec, simulate
from impc_framework.provenance import machine, now, versions

TIGHT = {k: 1e-9 for k in ("eps_abs", "eps_rel", "eps_duality_gap_abs", "eps_duality_gap_rel")}
CONTENDERS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("piqp mid", "piqp", {}),
    ("osqp mid, polish first 1e-4 (default)", "osqp", {}),
    ("osqp mid, polish first 1e-3", "osqp", {"polish_first": 1e-3}),
    ("osqp mid, no polish (eps 1e-6 only)", "osqp", {"polish_first": None}),
)


def main() -> None:
    info = machine()
    print(f"OSQP polish-first benchmark, {now()}; {info['cpu']}, {info['cores']} cores")
    print("versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()))
    for linearization in ("sqp", "previous-iterate"):
        spec = load_spec("unicycle", linearization=linearization)
        reference = simulate(IterativeMPC(spec, "piqp", solver_options=TIGHT))
        print(f"\nlinearization {linearization}: reference PIQP at 1e-9, {reference.status}")
        print(
            f"{'contender':40s} {'status':>12s} {'steps':>5s} {'QPs':>5s} {'solver it':>9s} "
            f"{'wall s':>6s} {'path dev':>10s} {'final dev':>10s}"
        )
        for label, solver, options in CONTENDERS:
            start = time.perf_counter()
            traj = simulate(IterativeMPC(spec, solver, solver_options=options))
            wall = time.perf_counter() - start
            qps = sum(r.iterations for r in traj.results)
            inner = sum(int(r.qp_iterations.sum()) for r in traj.results)
            same = traj.states.shape == reference.states.shape
            path = float(np.abs(traj.states - reference.states).max()) if same else np.inf
            final = float(np.abs(traj.states[-1] - reference.states[-1]).max()) if same else np.inf
            print(
                f"{label:40s} {traj.status:>12s} {len(traj.results):5d} {qps:5d} {inner:9d} "
                f"{wall:6.2f} {path:10.2e} {final:10.2e}"
            )


if __name__ == "__main__":
    main()
