"""PIQP (proximal interior point) behind the plugin protocol, with a persistent solver.

OSQP-form rows ``l ≤ A z ≤ u`` become PIQP's ``A_e z = b`` (rows with ``l = u``) and
``h_l ≤ G z ≤ h_u`` (the others, infinite sides kept as ±inf, which PIQP ≥ 0.6 accepts)
once at set-up; an update gathers nonzeros into the two fixed CSC matrices in place and calls
PIQP's ``update``, which keeps the symbolic factorization.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import numpy as np

from impc_framework.solvers import QPData, QPSolution, QPStatus, SolverSettings, status_from_table
from impc_solvers._base import PluginBase, RowMap, RowPattern, apply_options, finish

_STATUS = {
    "PIQP_SOLVED": QPStatus.SOLVED,
    "PIQP_MAX_ITER_REACHED": QPStatus.MAX_ITERATIONS,
    "PIQP_PRIMAL_INFEASIBLE": QPStatus.INFEASIBLE,
    "PIQP_DUAL_INFEASIBLE": QPStatus.DUAL_INFEASIBLE,
}


class PIQPPlugin(PluginBase):
    """PIQP ≥ 0.6 (sparse backend). Defaults: 250 iterations, timings on, the preconditioner
    kept across updates, otherwise PIQP's own.

    Tiers set ``eps_abs = eps_rel = eps_duality_gap_abs = eps_duality_gap_rel`` to the tier's
    tolerance. ``compute_timings`` is on because without it PIQP reports 0.0 s (which is what
    CVXPY's ``solver_stats.solve_time`` then shows). ``preconditioner_reuse_on_update`` keeps
    the Ruiz scaling of the QP the solver was set up with: recomputing it made PIQP's update of
    ``A``, ``G`` cost 87 µs at N = 24 instead of 26 µs, for the same closed loop at the mid
    tier. No warm start: PIQP's Python API takes no initial iterate; the persistent solver
    saves the set-up. Reported time: PIQP's ``update_time + solve_time``.
    """

    name = "piqp"
    module = "piqp"
    distribution = "piqp"
    cvxpy_name = "PIQP"
    supports_warm_start = False
    defaults: ClassVar[dict[str, Any]] = {
        "max_iter": 250,
        "compute_timings": True,
        "preconditioner_reuse_on_update": True,
        "verbose": False,
    }

    def tier_options(self, tolerance: float) -> dict[str, Any]:
        return {
            "eps_abs": tolerance,
            "eps_rel": tolerance,
            "eps_duality_gap_abs": tolerance,
            "eps_duality_gap_rel": tolerance,
        }

    def build(self, qp: QPData, settings: SolverSettings) -> _PIQPSolver:
        return _PIQPSolver(qp, settings)


class _PIQPSolver:
    def __init__(self, qp: QPData, settings: SolverSettings) -> None:
        import piqp

        self.n, self.m = qp.n_var, qp.n_con
        self._pattern = RowPattern(qp.l, qp.u)
        pat = self._pattern
        self._eq = RowMap(qp.A, pat.eq, np.ones(pat.eq.size))
        self._ineq = RowMap(qp.A, pat.ineq, np.ones(pat.ineq.size))
        self._P = qp.P.copy()
        self._l, self._u = qp.l.copy(), qp.u.copy()
        self._solver = piqp.SparseSolver()
        apply_options(self._solver.settings, settings.options, "PIQP")
        self._solver.setup(
            self._P,
            qp.q,
            self._eq.matrix,
            qp.l[pat.eq],
            self._ineq.matrix,
            qp.l[pat.ineq],
            qp.u[pat.ineq],
        )

    def update(self, *, q=None, l=None, u=None, Px=None, Ax=None) -> None:
        changes: dict[str, Any] = {}
        if q is not None:
            changes["c"] = q
        if l is not None or u is not None:
            l_new = self._l if l is None else l
            u_new = self._u if u is None else u
            self._pattern.check(l_new, u_new)
            self._l, self._u = np.array(l_new, dtype=float), np.array(u_new, dtype=float)
            ineq = self._pattern.ineq
            changes.update(b=self._l[self._pattern.eq], h_l=self._l[ineq], h_u=self._u[ineq])
        if Px is not None:
            self._P.data[:] = Px
            changes["P"] = self._P
        if Ax is not None:
            self._eq.matrix.data[:] = self._eq.values(Ax)
            self._ineq.matrix.data[:] = self._ineq.values(Ax)
            changes.update(A=self._eq.matrix, G=self._ineq.matrix)
        if changes:
            self._solver.update(**changes)

    def solve(self) -> QPSolution:
        start = time.perf_counter()
        raw = self._solver.solve().name
        wall = time.perf_counter() - start
        res = self._solver.result
        info = res.info
        y = self._eq.scatter_duals(res.y, self.m) + self._ineq.scatter_duals(
            res.z_u - res.z_l, self.m
        )
        reported = float(info.update_time + info.solve_time)
        return finish(
            self.n,
            self.m,
            status_from_table(_STATUS, raw),
            raw,
            res.x,
            y,
            info.primal_obj,
            int(info.iter),
            reported,
            {"wall_time_s": wall, "update_time_s": float(info.update_time)},
        )
