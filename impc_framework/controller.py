"""Algorithm 1: iterative convex MPC with linearized DHOCBF constraints (iMPC-DHOCBF)."""

from __future__ import annotations

import enum
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from impc_framework import validate
from impc_framework.cftoc import CFTOC
from impc_framework.model.spec import Spec
from impc_framework.model.world import check_time
from impc_framework.solvers import QPSolver, QPStatus, SolverPlugin, get_solver


class StepStatus(enum.Enum):
    """Outcome of one time step (all iterations)."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    INFEASIBLE = "infeasible"
    SOLVER_ERROR = "solver_error"

    @property
    def applied(self) -> bool:
        """Whether the step yields an input to apply (j_max reached still does, as in the paper)."""
        return self in (StepStatus.CONVERGED, StepStatus.MAX_ITERATIONS)


@dataclass(frozen=True)
class Timings:
    """Per-iteration times (s), each of shape ``(iterations,)``, measured with ``perf_counter``.

    ``linearize``: Jacobians, residuals and barrier half-planes into the parameters;
    ``update``: parameters → solver data; ``solve``: wall time of the solve call;
    ``solver``: the solver's own reported solve time (NaN where it reports none);
    ``total``: the whole iteration.
    """

    linearize: np.ndarray
    update: np.ndarray
    solve: np.ndarray
    solver: np.ndarray
    total: np.ndarray


@dataclass(frozen=True)
class StepResult:
    """One time step of a controller.

    ``u: (q,)`` the input to apply (NaN unless ``status.applied``); ``X: (N+1, n)``,
    ``U: (N, q)`` the last nominal trajectory; ``omega: (n_barriers, m_cbf, N)`` slacks
    (NaN where absent); ``time_s`` the wall time of the whole step.
    """

    u: np.ndarray
    X: np.ndarray
    U: np.ndarray
    omega: np.ndarray
    iterations: int
    status: StepStatus
    qp_status: str
    solver: str
    timings: Timings
    time_s: float
    qp_iterations: np.ndarray
    errors: np.ndarray
    message: str = ""
    settings: Mapping[str, Any] = field(default_factory=dict)
    iterates: tuple[np.ndarray, ...] = ()


_CVXPY_STATUS = {
    "optimal": QPStatus.SOLVED,
    "optimal_inaccurate": QPStatus.SOLVED_INACCURATE,
    "infeasible": QPStatus.INFEASIBLE,
    "infeasible_inaccurate": QPStatus.INFEASIBLE,
    "unbounded": QPStatus.DUAL_INFEASIBLE,
    "unbounded_inaccurate": QPStatus.DUAL_INFEASIBLE,
    "user_limit": QPStatus.MAX_ITERATIONS,
}


def shift_guess(U: np.ndarray) -> np.ndarray:
    """Drop the applied input and repeat the last one (warm start of the next time step)."""
    return np.vstack([U[1:], U[-1:]])


class IterativeMPC:
    """iMPC-DHOCBF (Algorithm 1) on a compiled :class:`CFTOC`.

    Parameters
    ----------
    spec
        Model and MPC configuration (:func:`load_spec`).
    solver
        Plugin name or object; defaults to the spec's solver.
    solver_options
        Overrides of the plugin's options for the configured accuracy tier.
    record_iterates
        Keep ``X`` of every iteration in :attr:`StepResult.iterates` (for convergence plots).
    """

    method = "impc"

    def __init__(
        self,
        spec: Spec,
        solver: str | SolverPlugin | None = None,
        *,
        solver_options: Mapping[str, Any] | None = None,
        record_iterates: bool = False,
    ) -> None:
        self.spec = spec
        self.model = spec.model
        self.config = spec.mpc
        self.plugin = get_solver(solver or spec.solver) if not hasattr(solver, "setup") else solver
        self.settings = self.plugin.settings(self.config.accuracy, solver_options)
        self.record_iterates = record_iterates
        start = time.perf_counter()
        self.cftoc = CFTOC(self.model, self.config, spec.reference)
        self.compile_time_s = time.perf_counter() - start
        self._solver: QPSolver | None = None
        self._U_prev: np.ndarray | None = None

    @property
    def solver_name(self) -> str:
        return self.plugin.name

    def reset(self) -> None:
        """Forget the previous solution (and the solver's warm start)."""
        self._U_prev = None
        self._solver = None

    def initial_guess(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(X̄, Ū)``: ``Ū = 0`` at the first step, else the shifted previous inputs, rolled out."""
        N, q = self.config.horizon, self.model.system.q
        U = np.zeros((N, q)) if self._U_prev is None else shift_guess(self._U_prev)
        return self.model.system.rollout(x, U), U

    def _solve_fast(self) -> tuple[np.ndarray, QPStatus, str, float, int, float]:
        start = time.perf_counter()
        if self._solver is None:
            self._solver = self.plugin.setup(self.cftoc.qp_data(), self.settings)
        else:
            self._solver.update(**self.cftoc.qp_updates())
        t_update = time.perf_counter() - start
        sol = self._solver.solve()
        return sol.x, sol.status, sol.raw_status, sol.solve_time_s, sol.iterations, t_update

    def _solve_cvxpy(self) -> tuple[np.ndarray, QPStatus, str, float, int, float]:
        start = time.perf_counter()
        self.cftoc.push_to_cvxpy()
        t_update = time.perf_counter() - start
        problem = self.cftoc.problem
        try:
            problem.solve(
                solver=self.plugin.cvxpy_name,
                warm_start=True,
                **self.plugin.cvxpy_options(self.settings),
            )
        except Exception as exc:  # noqa: BLE001 - CVXPY raises SolverError and others alike
            return (
                np.full(self.cftoc.z.size, np.nan),
                QPStatus.SOLVER_ERROR,
                str(exc),
                float("nan"),
                0,
                t_update,
            )
        status = _CVXPY_STATUS.get(problem.status, QPStatus.SOLVER_ERROR)
        iters = problem.solver_stats.num_iters or 0
        z = (
            self.cftoc.z.value
            if self.cftoc.z.value is not None
            else np.full(self.cftoc.z.size, np.nan)
        )
        return np.asarray(z), status, str(problem.status), float("nan"), int(iters), t_update

    def step(
        self,
        x: np.ndarray,
        t: float = 0.0,
        parameters: Mapping[str, float] | None = None,
    ) -> StepResult:
        """Run Algorithm 1 from state ``x: (n,)`` at time ``t`` (s) and return the input to
        apply. ``parameters`` sets run-time parameters of the spec (the rest keep their
        defaults); time and parameters only change values of the compiled CFTOC."""
        x = validate.state(x, self.model.system.n)
        self.cftoc.set_time(check_time(t), self.model.world.resolve(parameters))
        t_start = time.perf_counter()
        conv = self.config.convergence
        damping = self.config.damping
        Xbar, Ubar = self.initial_guess(x)
        solve = self._solve_fast if self.config.path == "fast" else self._solve_cvxpy
        rows: list[tuple[float, float, float, float, float]] = []
        qp_iters, errors, iterates = [], [], []
        omega = np.full((len(self.cftoc.barriers), self.config.mcbf, self.config.horizon), np.nan)
        status, raw, message = StepStatus.MAX_ITERATIONS, "", ""
        for _ in range(conv.max_iterations):
            t0 = time.perf_counter()
            self.cftoc.set_parameters(x, Xbar, Ubar)
            t1 = time.perf_counter()
            try:
                z, qp_status, raw, solver_time, n_iter, t_update = solve()
            except ValueError as exc:
                z, qp_status, raw, solver_time, n_iter, t_update = (
                    None,
                    QPStatus.SOLVER_ERROR,
                    str(exc),
                    float("nan"),
                    0,
                    0.0,
                )
            t2 = time.perf_counter()
            rows.append((t1 - t0, t_update, t2 - t1 - t_update, solver_time, t2 - t0))
            qp_iters.append(n_iter)
            if qp_status is not QPStatus.SOLVED:
                status = (
                    StepStatus.INFEASIBLE
                    if qp_status is QPStatus.INFEASIBLE
                    else StepStatus.SOLVER_ERROR
                )
                message = f"{self.plugin.name} reported {qp_status.value} ({raw})"
                self._solver = None  # a failed solver's warm start is not to be trusted
                break
            X, U, omega = self.cftoc.unpack(z)
            delta = float(np.linalg.norm(X - Xbar))
            errors.append(delta)
            done = conv.converged(delta, float(np.linalg.norm(Xbar)), Xbar.size)
            if damping < 1.0:
                X, U = Xbar + damping * (X - Xbar), Ubar + damping * (U - Ubar)
            Xbar, Ubar = X, U
            if self.record_iterates:
                iterates.append(X.copy())
            if done:
                status = StepStatus.CONVERGED
                break
        applied = status.applied
        u = Ubar[0].copy() if applied else np.full(self.model.system.q, np.nan)
        self._U_prev = Ubar if applied else None
        timings = Timings(*(np.array(col) for col in zip(*rows, strict=True)))
        return StepResult(
            u=u,
            X=Xbar,
            U=Ubar,
            omega=omega,
            iterations=len(rows),
            status=status,
            qp_status=raw,
            solver=self.plugin.name,
            timings=timings,
            time_s=time.perf_counter() - t_start,
            qp_iterations=np.array(qp_iters),
            errors=np.array(errors),
            message=message,
            settings=dict(self.settings.options),
            iterates=tuple(iterates),
        )
