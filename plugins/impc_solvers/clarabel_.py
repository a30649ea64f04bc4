"""Clarabel (interior point) behind the plugin protocol, with a persistent solver.

OSQP-form rows ``l ≤ A z ≤ u`` become Clarabel's ``A_c z + s = b, s ∈ {0}^{n_eq} × R_+^{m_c}``
once at set-up: equalities ``A z + s = l``, finite upper sides ``A z + s = u``, finite lower
sides ``−A z + s = −l``. An update then gathers nonzeros and scatters bounds into fixed arrays
and hands them to Clarabel's in-place ``update`` (no new solver, no new symbolic factorization).
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import numpy as np

from impc_framework.solvers import QPData, QPSolution, QPStatus, SolverSettings, status_from_table
from impc_solvers._base import (
    PluginBase,
    RowMap,
    RowPattern,
    apply_options,
    finish,
    settings_of,
)

_STATUS = {
    "Solved": QPStatus.SOLVED,
    "AlmostSolved": QPStatus.SOLVED_INACCURATE,
    "PrimalInfeasible": QPStatus.INFEASIBLE,
    "AlmostPrimalInfeasible": QPStatus.INFEASIBLE,
    "DualInfeasible": QPStatus.DUAL_INFEASIBLE,
    "AlmostDualInfeasible": QPStatus.DUAL_INFEASIBLE,
    "MaxIterations": QPStatus.MAX_ITERATIONS,
    "MaxTime": QPStatus.TIME_LIMIT,
}


class ClarabelPlugin(PluginBase):
    """Clarabel ≥ 0.9 (interior point): presolve off, explicit zeros kept, 200 iterations.

    Otherwise Clarabel's own defaults. Tiers set ``tol_gap_abs = tol_gap_rel = tol_feas`` to
    the tier's tolerance; infeasibility tolerances stay at Clarabel's 1e-8. Clarabel refuses
    in-place data updates (``is_data_update_allowed``) once presolve has removed rows or
    structural zeros were dropped, and the CFTOC's ``A`` holds explicit zeros (entries that
    other parameter values make nonzero). With either option turned on the plugin builds a new
    solver for every QP, which costs one set-up per QP (equilibration, symbolic factorization;
    docs/choices.md, "Clarabel plugin").

    No warm start: Clarabel's interior point method starts from its own initial point; the
    persistent solver only saves the set-up. Reported time: the wall time of ``solve()``,
    because Clarabel's ``solve_time`` adds the one-time set-up timer to every solve;
    Clarabel's figure is kept as ``info["clarabel_solve_time_s"]``. Clarabel does not time
    ``update`` (rescaling the new data), so that work counts as the framework's.
    """

    name = "clarabel"
    module = "clarabel"
    distribution = "clarabel"
    cvxpy_name = "CLARABEL"
    supports_warm_start = False
    defaults: ClassVar[dict[str, Any]] = {
        "max_iter": 200,
        "presolve_enable": False,
        "input_sparse_dropzeros": False,
        "verbose": False,
    }

    def tier_options(self, tolerance: float) -> dict[str, Any]:
        return {"tol_gap_abs": tolerance, "tol_gap_rel": tolerance, "tol_feas": tolerance}

    def native_options(self) -> dict[str, Any]:
        import clarabel

        return settings_of(clarabel.DefaultSettings())

    def build(self, qp: QPData, settings: SolverSettings) -> _ClarabelSolver:
        return _ClarabelSolver(qp, settings)


class _ClarabelSolver:
    def __init__(self, qp: QPData, settings: SolverSettings) -> None:
        import clarabel

        self._clarabel = clarabel
        self.n, self.m = qp.n_var, qp.n_con
        self._pattern = RowPattern(qp.l, qp.u)
        pat = self._pattern
        rows = np.concatenate([pat.eq, pat.upper, pat.lower])
        signs = np.concatenate([np.ones(pat.eq.size + pat.upper.size), -np.ones(pat.lower.size)])
        self._rows = RowMap(qp.A, rows, signs)
        self._cones = [
            clarabel.ZeroConeT(pat.eq.size),
            clarabel.NonnegativeConeT(pat.upper.size + pat.lower.size),
        ]
        self._settings = apply_options(clarabel.DefaultSettings(), settings.options, "Clarabel")
        self._P, self._q = qp.P.copy(), qp.q.copy()
        self._l, self._u = qp.l.copy(), qp.u.copy()
        self._build()

    def _b(self) -> np.ndarray:
        pat = self._pattern
        return np.concatenate([self._l[pat.eq], self._u[pat.upper], -self._l[pat.lower]])

    def _build(self) -> None:
        self._solver = self._clarabel.DefaultSolver(
            self._P, self._q, self._rows.matrix, self._b(), self._cones, self._settings
        )
        self._updatable = self._solver.is_data_update_allowed()

    def update(self, *, q=None, l=None, u=None, Px=None, Ax=None) -> None:
        if l is not None or u is not None:
            l_new = self._l if l is None else l
            u_new = self._u if u is None else u
            self._pattern.check(l_new, u_new)
            self._l, self._u = np.array(l_new, dtype=float), np.array(u_new, dtype=float)
        if q is not None:
            self._q = np.array(q, dtype=float)
        if Px is not None:
            self._P.data[:] = Px
        if Ax is not None:
            self._rows.set_values(Ax)
        if not self._updatable:
            self._build()
            return
        # Clarabel's binding reads Python lists twice as fast as NumPy arrays (N = 24: 36 vs
        # 71 µs for q, b and A together).
        changes: dict[str, Any] = {}
        if q is not None:
            changes["q"] = self._q.tolist()
        if l is not None or u is not None:
            changes["b"] = self._b().tolist()
        if Px is not None:
            changes["P"] = self._P.data.tolist()
        if Ax is not None:
            changes["A"] = self._rows.matrix.data.tolist()
        if changes:
            self._solver.update(**changes)

    def solve(self) -> QPSolution:
        start = time.perf_counter()
        sol = self._solver.solve()
        wall = time.perf_counter() - start
        raw = str(sol.status)
        status = status_from_table(_STATUS, raw)
        y = self._rows.scatter_duals(np.asarray(sol.z), self.m)
        return finish(
            self.n,
            self.m,
            status,
            raw,
            sol.x,
            y,
            sol.obj_val,
            int(sol.iterations),
            wall,
            {"wall_time_s": wall, "clarabel_solve_time_s": float(sol.solve_time)},
        )
