"""OSQP (ADMM) behind the plugin protocol, with a persistent solver and verified updates."""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from impc_framework.solvers import QPData, QPSolution, QPStatus, SolverSettings, status_from_table
from impc_solvers._base import PluginBase, finish, settings_of

# Options of the plugin's own scheme, never passed to OSQP.
_PLUGIN_OPTIONS = ("setup_every_iteration", "polish_first", "refine")

# A refinement adapts ρ this many times less often: at the fixed interval of 25, ADMM stalled
# at 4.6e-5 after 50 000 iterations on a QP of examples/reference_tracking.yaml and at 3.4e-5
# on examples/triple_integrator.yaml's first; every 100 iterations, warm from those iterates
# with polishing, it solved them in 1 525 and 2 200 (benchmarks/plugin_matrix.py's runs).
_REFINE_RHO_SLOWER = 4

_STATUS = {
    "solved": QPStatus.SOLVED,
    "solved inaccurate": QPStatus.SOLVED_INACCURATE,
    "primal infeasible": QPStatus.INFEASIBLE,
    "primal infeasible inaccurate": QPStatus.INFEASIBLE,
    "dual infeasible": QPStatus.DUAL_INFEASIBLE,
    "dual infeasible inaccurate": QPStatus.DUAL_INFEASIBLE,
    "maximum iterations reached": QPStatus.MAX_ITERATIONS,
    "run time limit reached": QPStatus.TIME_LIMIT,
}


class OSQPPlugin(PluginBase):
    """OSQP ≥ 1.0 (ADMM): polish first, 50 000 iterations, adaptive ρ every 25 iterations.

    The iteration limit is high because the slack weight S = 1000 makes these QPs
    ill-conditioned for ADMM (docs/choices.md, "OSQP plugin").

    ``polish_first`` (the plugin's own option, not OSQP's): solve first at this looser eps with
    polishing, which solves the KKT system of the active set the ADMM iterate guesses; keep
    that solution when polishing succeeded and its residuals (OSQP's, unscaled) and duality
    gap meet the tier's tolerance, otherwise continue warm from the iterate to the tier's eps
    (the iteration limit holds for both solves together). ``None``, or a value not looser
    than the tier's, solves at the tier's eps directly (with ``polishing`` as given).

    Tiers set ``eps_abs = eps_rel`` to the tier's tolerance. OSQP's own default adapts ρ on a
    wall-clock schedule, which makes iteration counts depend on the machine's load; a fixed
    interval keeps runs reproducible. Warm start: primal and dual iterates of the previous
    solve (``warm_starting``). Reported time: OSQP's ``update_time + solve_time +
    polish_time`` (the matrix update refactorizes the KKT system, which is solver work).

    ``refine`` (the plugin's own option): a solve that ends inaccurate, at the iteration limit
    or with rows the checks find violated is solved once more by a new OSQP on the same data,
    warm-started from its iterate, with polishing and ρ adapted every
    ``4 · adaptive_rho_interval`` iterations, under the same iteration limit; the persistent
    solver then continues warm from the refined point. Off in ``paper-osqp``.

    Profile ``paper-osqp`` (the authors' code): OSQP's defaults of the time — eps 1e-3,
    polishing off, 4000 iterations — and ``setup_every_iteration``: every ``update`` builds a
    new OSQP from the current data, so no iteration is warm-started and each pays a set-up
    (counted in the reported time). ρ adapts every 25 iterations, as in the tiers, instead of
    on OSQP's wall-clock schedule, so that iteration counts do not depend on the machine's load.
    """

    name = "osqp"
    module = "osqp"
    distribution = "osqp"
    cvxpy_name = "OSQP"
    defaults: ClassVar[dict[str, Any]] = {
        "max_iter": 50_000,
        "polishing": False,
        "polish_first": 1e-4,
        "refine": True,
        "adaptive_rho_interval": 25,
        "warm_starting": True,
        "verbose": False,
    }

    profiles: ClassVar[dict[str, dict[str, Any]]] = {
        "paper-osqp": {
            "eps_abs": 1e-3,
            "eps_rel": 1e-3,
            "max_iter": 4000,
            "polishing": False,
            "adaptive_rho_interval": 25,
            "warm_starting": False,
            "verbose": False,
            "setup_every_iteration": True,
            "polish_first": None,
            "refine": False,
        }
    }

    def tier_options(self, tolerance: float) -> dict[str, Any]:
        return {"eps_abs": tolerance, "eps_rel": tolerance}

    def native_options(self) -> dict[str, Any]:
        import osqp

        # OSQP's settings struct as its binding builds it (defaults are set at set-up).
        return settings_of(osqp.OSQP().ext.OSQPSettings())

    def cvxpy_options(self, settings: SolverSettings) -> dict[str, Any]:
        # problem.solve builds its own OSQP per call: the plugin-level options are not OSQP's.
        return {k: v for k, v in settings.options.items() if k not in _PLUGIN_OPTIONS}

    def build(self, qp: QPData, settings: SolverSettings) -> _OSQPSolver:
        refining = settings.options.get("refine", False)
        return (_RefiningOSQPSolver if refining else _OSQPSolver)(qp, settings)


class _OSQPSolver:
    def __init__(self, qp: QPData, settings: SolverSettings) -> None:
        import osqp

        self._options = dict(settings.options)
        self._options.pop("refine", None)
        self._anew = bool(self._options.pop("setup_every_iteration", False))
        loose = self._options.pop("polish_first", None)
        self._max_iter = int(self._options.get("max_iter", 4000))  # OSQP's own default
        tier = max(self._options.get("eps_abs", 1e-3), self._options.get("eps_rel", 1e-3))
        # (eps, polishing) of the first solve and of the tier's, when the ladder applies.
        self._ladder = None
        if loose is not None and float(loose) > tier:
            self._tolerance = float(tier)
            first = {"eps_abs": float(loose), "eps_rel": float(loose), "polishing": True}
            final = {k: self._options[k] for k in ("eps_abs", "eps_rel")}
            self._ladder = (first, {**final, "polishing": self._options.get("polishing", False)})
            self._options.update(first)
        self._infinity = osqp.constant("OSQP_INFTY")
        self._l, self._u = np.empty(qp.n_con), np.empty(qp.n_con)
        self._setup(qp)
        self.n, self.m = qp.n_var, qp.n_con

    def _setup(self, qp: QPData) -> None:
        import osqp

        self._qp = qp
        self._P, self._q = qp.P.copy(), qp.q.copy()
        self._solver = osqp.OSQP()
        try:
            self._solver.setup(
                qp.P, qp.q, qp.A, self._lower(qp.l), self._upper(qp.u), **self._options
            )
        except osqp.OSQPException as exc:
            # Raised with OSQP's bare error code (4 for a failed KKT factorization, which
            # overflowing data cause); the caller maps ValueError to solver_error.
            code = exc.args[0] if exc.args else None
            name = next((e.name for e in osqp.SolverError if e.value == code), code)
            raise ValueError(f"OSQP set-up failed: {name}") from exc

    def _setup_anew(self, q, l, u, Px, Ax) -> None:
        """The authors' scheme: a new OSQP on the current data (same sparsity), no warm start."""
        qp = self._qp
        self._setup(
            replace(
                qp,
                P=qp.P
                if Px is None
                else sp.csc_matrix((Px, qp.P.indices, qp.P.indptr), qp.P.shape),
                A=qp.A
                if Ax is None
                else sp.csc_matrix((Ax, qp.A.indices, qp.A.indptr), qp.A.shape),
                q=qp.q if q is None else q,
                l=qp.l if l is None else l,
                u=qp.u if u is None else u,
            )
        )

    # OSQP takes ±OSQP_INFTY for absent sides. One-sided minimum/maximum into fixed buffers
    # instead of np.clip: this runs every iteration and np.clip costs 6× more; an l = +inf
    # still fails l ≤ u.
    def _lower(self, l: np.ndarray) -> np.ndarray:
        return np.maximum(l, -self._infinity, out=self._l)

    def _upper(self, u: np.ndarray) -> np.ndarray:
        return np.minimum(u, self._infinity, out=self._u)

    def update(self, *, q=None, l=None, u=None, Px=None, Ax=None) -> None:
        if self._anew:
            self._setup_anew(q, l, u, Px, Ax)
            return
        # osqp.OSQP.update drops the C return code, and a rejected update leaves the old
        # QP in place (cvxpy#2235): call the extension directly and check it.
        ext = self._solver._solver
        if q is not None:
            self._q[:] = q
        if Px is not None:
            self._P.data[:] = Px
        if q is not None or l is not None or u is not None:
            code = ext.update_data_vec(
                q=q,
                l=None if l is None else self._lower(l),
                u=None if u is None else self._upper(u),
            )
            if code != 0:
                raise ValueError(f"OSQP rejected the vector update (code {code}); l ≤ u violated?")
        if Px is not None or Ax is not None:
            code = ext.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)
            if code != 0:
                raise ValueError(f"OSQP rejected the matrix update (code {code})")

    def _polished(self, result: Any) -> bool:
        """Whether a polished solve meets the tier: polished, residuals and gap within tolerance.

        The gap because polishing solves the active set as equalities, whose multipliers may
        have the wrong sign (a row that should leave the set): residuals cannot see that, the
        gap ``xᵀPx + qᵀx + Σ (u·y⁺ + l·y⁻)`` (zero exactly at an optimum) does.
        """
        info, tol = result.info, self._tolerance
        if info.status_polish != 1 or info.prim_res > tol or info.dual_res > tol:
            return False
        x, y = result.x, result.y
        # P is the upper triangle: xᵀPx counts each off-diagonal entry twice.
        quad = float(2.0 * x @ (self._P @ x) - self._P.diagonal() @ (x * x))
        linear = float(self._q @ x)
        support = float(np.maximum(y, 0.0) @ self._u + np.minimum(y, 0.0) @ self._l)
        gap = quad + linear + support
        return abs(gap) <= tol * (1.0 + max(abs(quad), abs(linear), abs(support)))

    def solve(self) -> QPSolution:
        return self._run(self._solver, self._ladder)

    def _run(self, solver: Any, ladder: tuple[dict, dict] | None) -> QPSolution:
        """Solve with ``solver`` through ``ladder``, and keep the last iterate.

        ``ladder``: the loose polished solve, then the tier's, when the first does not meet
        the tier.
        """
        start = time.perf_counter()
        result = solver.solve(raise_error=False)
        info = result.info
        reported = float(info.update_time + info.solve_time + info.polish_time)
        iterations = int(info.iter)
        budget = self._max_iter - iterations
        if ladder is not None and budget > 0 and not self._polished(result):
            # The iteration limit holds for both solves together.
            first, final = ladder
            solver.update_settings(**final, max_iter=budget)
            result = solver.solve(raise_error=False)
            solver.update_settings(**first, max_iter=self._max_iter)
            info = result.info
            reported += float(info.solve_time + info.polish_time)
            iterations += int(info.iter)
        self._last = result
        wall = time.perf_counter() - start
        reported += float(info.setup_time) if self._anew else 0.0
        extra = {
            "wall_time_s": wall,
            "setup_time_s": float(info.setup_time),
            "update_time_s": float(info.update_time),
        }
        return finish(
            self.n,
            self.m,
            status_from_table(_STATUS, info.status),
            info.status,
            result.x,
            result.y,
            info.obj_val,
            iterations,
            reported,
            extra,
        )


class _RefiningOSQPSolver(_OSQPSolver):
    """:class:`_OSQPSolver` with ``refine`` (the plugin's ``refine`` option)."""

    def refine(self, qp: QPData) -> QPSolution:
        """Solve ``qp`` (the last solve's data) again, more accurately than the last solve ended.

        A new OSQP, warm from the last iterate, polishing, ρ adapted
        :data:`_REFINE_RHO_SLOWER` times less often; the persistent solver is then
        warm-started from the refined point.

        Parameters
        ----------
        qp : QPData
            The data of the last solve.

        Returns
        -------
        QPSolution
            The refined solve's answer.
        """
        import osqp

        last = self._last
        options = dict(self._options)
        options["polishing"] = True
        interval = int(options.get("adaptive_rho_interval", 0))
        options["adaptive_rho_interval"] = _REFINE_RHO_SLOWER * interval
        solver = osqp.OSQP()
        solver.setup(qp.P, qp.q, qp.A, self._lower(qp.l), self._upper(qp.u), **options)
        if np.all(np.isfinite(last.x)) and np.all(np.isfinite(last.y)):
            solver.warm_start(x=last.x, y=last.y)
        ladder = None
        if self._ladder is not None:
            first, final = self._ladder
            ladder = (first, {**final, "polishing": True})
        sol = self._run(solver, ladder)
        if np.all(np.isfinite(self._last.x)):
            self._solver.warm_start(x=self._last.x, y=self._last.y)
        return sol
