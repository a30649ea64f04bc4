"""NMPC-DHOCBF, the paper's baseline: Eq. (8) with relaxed DHOCBF constraints, CasADi + IPOPT.

Built from the same :class:`~impc_framework.model.spec.Spec` as :class:`IterativeMPC`: the
nonlinear dynamics ``x_{k+1} = f(x_k, u_k)``, the nonlinear barriers, the same costs and
bounds. The nonlinear program is compiled once per configuration into one CasADi ``nlpsol``
whose parameter is the current state ``x(t)``; a time step only assembles numeric arguments
(state, initial guess, bounds) and calls it. Nothing is built inside a step, unlike the
released YALMIP baseline, whose model build sat inside the timed region.

Two formulations (``variant``):

``clean``
    Eq. (8) generalized to DHOCBFs, mirroring the CFTOC of Eq. (16) term by term. With
    ``ψ_0 = h`` and the chain of Eq. (7) ``ψ_i(x_k) = ψ_{i−1}(x_{k+1}) − (1 − γ_i) ψ_{i−1}(x_k)``,
    order ``i`` imposes ``ψ_{i−1}(x_{k+1}) ≥ ω_{k,i} (1 − γ_i) ψ_{i−1}(x_k)`` for
    ``k = 0..N−i`` (every step whose terms lie inside the horizon: ``N − i + 1`` slacks, as
    many as the CFTOC has), the state box on ``x_1..x_N``, the input box on ``u_0..u_{N−1}``.
``paper``
    The released baseline's details (``NMPCDCBF2.m``): every order on ``k = 0..N−2`` (clipped
    to ``N − i`` for ``m_cbf ≥ 3``, which that code never ran), no box on ``x_N``, and each
    ``ψ_i`` (``i ≥ 1``) divided by ``Δt``: ``(ψ_{i−1}(x_{k+1}) − ψ_{i−1}(x_k))/Δt +
    γ_i ψ_{i−1}(x_k)/Δt``. The scaling is homogeneous, so it leaves the feasible set of the
    order-``i+1`` row unchanged and only rescales that row for IPOPT. The released code also
    carries slacks ``ω_{N−1,i}`` that no constraint uses (they sit at ``ω_ref`` at zero cost);
    they are left out here. Its box on ``x_0`` constrains the data, not the decision, and
    is left out too.

Time and run-time parameters are parameters of the NLP beside ``x(t)``: step ``k`` of the
step taken at time ``t`` uses the barriers and references at ``t + k·Δt``. A polygon
obstacle enters through its smooth conservative barrier (:attr:`Polygon.nlp_expr`), the
exact signed distance being non-smooth.

Both use the cost ``Σ_{k<N} ‖x_k − x_r‖²_Q + ‖u_k − u_r‖²_R + ‖x_N − x_r‖²_P +
Σ S_i (ω_{k,i} − ω_r)²`` and free slacks.

Initial guess (``initial_guess``): ``rollout`` does what iMPC does (``Ū = 0`` rolled out from
``x(t)`` at the first step, then the previous solution shifted by one step, with the last
input and slack repeated, and rolled out again); ``zeros`` starts IPOPT at zero every time,
as the paper's baseline did (YALMIP without ``usex0``). Only the primal point is warm started.

Statuses: ``Solve_Succeeded`` and ``Solved_To_Acceptable_Level`` → converged;
``Infeasible_Problem_Detected`` (IPOPT's "converged to a point of local infeasibility") and
``Restoration_Failed`` → infeasible; ``Maximum_Iterations_Exceeded`` → max_iterations;
everything else → solver_error. An IPOPT iterate is not a solution just because it exists: a
converged or max-iterations outcome is applied only if its point satisfies every constraint
within ``ipopt.constr_viol_tol`` (the tolerance IPOPT itself uses to call a point feasible);
otherwise the step is a solver_error whose message says by how much it failed. So
max_iterations here means "feasible but not proven optimal", the counterpart of iMPC reaching
``j_max``. The paper counted every non-solved status as infeasible; ``qp_status`` keeps IPOPT's
own word for anyone who wants that count.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from impc_framework import validate
from impc_framework.controller import StepResult, StepStatus, Timings, shift_guess
from impc_framework.errors import SpecError
from impc_framework.model.spec import Spec
from impc_framework.model.world import check_time

VARIANTS = ("clean", "paper")
INITIAL_GUESSES = ("rollout", "zeros")

# IPOPT's own defaults for everything that decides the answer, written out so that a result
# records them; only output and timing options differ from a bare IPOPT.
IPOPT_DEFAULTS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    "record_time": True,
    "error_on_fail": False,
    "ipopt.tol": 1e-8,
    "ipopt.constr_viol_tol": 1e-4,
    "ipopt.acceptable_tol": 1e-6,
    "ipopt.max_iter": 3000,
    "ipopt.linear_solver": "mumps",
    "ipopt.hessian_approximation": "exact",
    "ipopt.mu_strategy": "monotone",
}

_IPOPT_STATUS = {
    "Solve_Succeeded": StepStatus.CONVERGED,
    "Solved_To_Acceptable_Level": StepStatus.CONVERGED,
    "Infeasible_Problem_Detected": StepStatus.INFEASIBLE,
    "Restoration_Failed": StepStatus.INFEASIBLE,
    "Maximum_Iterations_Exceeded": StepStatus.MAX_ITERATIONS,
}


def cbf_steps(variant: str, horizon: int, order: int) -> range:
    """Steps ``k`` at which the order-``i`` relaxed condition is imposed (see the module doc)."""
    last = horizon - order if variant == "clean" else min(horizon - 2, horizon - order)
    return range(0, last + 1)


class NMPC:
    """NMPC-DHOCBF on CasADi + IPOPT, compiled once; ``.step(x)``/``.reset()`` as iMPC.

    Parameters
    ----------
    spec
        Model and MPC configuration (:func:`load_spec`); the iteration settings of
        ``spec.mpc`` (convergence, linearization, accuracy, path) do not apply.
    variant
        ``clean`` or ``paper`` (module docstring).
    initial_guess
        ``rollout`` or ``zeros`` (module docstring).
    ipopt_options
        Overrides of :data:`IPOPT_DEFAULTS` (CasADi ``nlpsol`` option names, ``ipopt.*``).
    """

    method = "nmpc"
    solver_name = "ipopt"

    def __init__(
        self,
        spec: Spec,
        *,
        variant: str = "clean",
        initial_guess: str = "rollout",
        ipopt_options: Mapping[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        if kwargs:
            raise SpecError(
                "nmpc",
                sorted(kwargs),
                "unknown options; NMPC takes variant, initial_guess, ipopt_options",
            )
        if variant not in VARIANTS:
            raise SpecError("nmpc.variant", variant, f"must be one of {', '.join(VARIANTS)}")
        if initial_guess not in INITIAL_GUESSES:
            raise SpecError(
                "nmpc.initial_guess", initial_guess, f"must be one of {', '.join(INITIAL_GUESSES)}"
            )
        self.spec = spec
        self.model = spec.model
        self.config = spec.mpc
        self.variant = variant
        self.initial_guess_mode = initial_guess
        self._overrides = dict(ipopt_options or {})
        self.settings: dict[str, Any] = {**IPOPT_DEFAULTS, **self._overrides}
        system, cfg = self.model.system, self.config
        if cfg.mcbf > 0 and self.model.barriers and cfg.mcbf > self.model.min_relative_degree:
            raise SpecError(
                "mpc.mcbf",
                cfg.mcbf,
                "must not exceed the relative degree of every "
                f"barrier {self.model.relative_degrees}",
            )
        self.barriers = self.model.barriers if cfg.mcbf > 0 else ()
        self._n_x = cfg.horizon * system.n
        self._n_u = cfg.horizon * system.q
        self.slack: tuple[tuple[slice, ...], ...] = ()
        start = time.perf_counter()
        self._build()
        self.compile_time_s = time.perf_counter() - start
        self._prev: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ build (once)
    def _build(self) -> None:
        system, cfg = self.model.system, self.config
        n, q, N = system.n, system.q, cfg.horizon
        x0 = ca.SX.sym("x0", n)
        world = self.model.world
        t0, p = ca.SX.sym("t"), ca.SX.sym("p", world.size)
        times = [t0 + k * system.dt for k in range(N + 1)]
        X_free = ca.SX.sym("X", n, N)  # x_1..x_N, one column per step
        U = ca.SX.sym("U", q, N)
        X = ca.horzcat(x0, X_free)
        slack, offset, omegas = [], 0, []
        for _ in self.barriers:
            orders = []
            for i in range(1, cfg.mcbf + 1):
                count = len(cbf_steps(self.variant, N, i))
                orders.append(slice(offset, offset + count))
                omegas.append(ca.SX.sym(f"w{len(omegas)}", count))
                offset += count
            slack.append(tuple(orders))
        self.slack = tuple(slack)
        self._n_w = offset
        W = ca.vertcat(*omegas) if omegas else ca.SX(0, 1)

        dynamics = [X[:, k + 1] - system.f(X[:, k], U[:, k]) for k in range(N)]
        cbf_rows = []
        scale = 1.0 / system.dt if self.variant == "paper" else 1.0
        for b, barrier in enumerate(self.barriers):
            h = ca.Function("h", [system.x, barrier.world.t, barrier.world.p], [barrier.nlp_expr])
            own = p if barrier.world is world else ca.SX(0, 1)
            psi = [h(X[:, k], times[k], own) for k in range(N + 1)]  # ψ_0 = h, Eq. (7)
            for i in range(1, cfg.mcbf + 1):
                rho = 1.0 - cfg.gamma[i - 1]
                w = W[self.slack[b][i - 1]]
                for row, k in enumerate(cbf_steps(self.variant, N, i)):
                    cbf_rows.append(psi[k + 1] - w[row] * rho * psi[k])
                if i < cfg.mcbf:
                    psi = [scale * (psi[k + 1] - rho * psi[k]) for k in range(len(psi) - 1)]

        reference = self.spec.reference
        if reference is not None and reference.varies:
            refs = [reference.fn(times[k], p) for k in range(N + 1)]
        else:
            refs = [(ca.DM(cfg.target), ca.DM(cfg.input_ref))] * (N + 1)
        cost = 0
        for k in range(N):
            dx, du = X[:, k] - refs[k][0], U[:, k] - refs[k][1]
            cost += ca.bilin(ca.DM(cfg.Q), dx, dx) + ca.bilin(ca.DM(cfg.R), du, du)
        dN = X[:, N] - refs[N][0]
        cost += ca.bilin(ca.DM(cfg.P), dN, dN)
        for orders in self.slack:
            for i, sl in enumerate(orders):
                cost += cfg.S[i] * ca.sumsqr(W[sl] - cfg.omega_ref)

        decision = ca.vertcat(ca.vec(X_free), ca.vec(U), W)
        g = ca.vertcat(*dynamics, *cbf_rows)
        n_dyn = N * n
        self._lbg = np.zeros(g.numel())
        self._ubg = np.concatenate([np.zeros(n_dyn), np.full(g.numel() - n_dyn, np.inf)])
        boxed = N if self.variant == "clean" else N - 1
        x_lo = np.full((N, n), -np.inf)
        x_hi = np.full((N, n), np.inf)
        x_lo[:boxed], x_hi[:boxed] = system.x_lower, system.x_upper
        self._lbx = np.concatenate(
            [x_lo.ravel(), np.tile(system.u_lower, N), np.full(self._n_w, -np.inf)]
        )
        self._ubx = np.concatenate(
            [x_hi.ravel(), np.tile(system.u_upper, N), np.full(self._n_w, np.inf)]
        )
        try:
            self._solver = ca.nlpsol(
                "nmpc_dhocbf",
                "ipopt",
                {"x": decision, "p": ca.vertcat(x0, t0, p), "f": cost, "g": g},
                self.settings,
            )
        except RuntimeError as exc:
            raise SpecError(
                "nmpc.ipopt_options",
                self._overrides,
                f"rejected by CasADi/IPOPT: {str(exc).splitlines()[-1]}",
            ) from exc

    # ------------------------------------------------------------------ per step
    def reset(self) -> None:
        """Forget the previous solution (the next guess is the ``Ū = 0`` rollout)."""
        self._prev = None

    def _pack(self, X: np.ndarray, U: np.ndarray, omega: np.ndarray) -> np.ndarray:
        return np.concatenate([X[1:].ravel(), U.ravel(), omega])

    def _unpack(self, x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, q, N = self.model.system.n, self.model.system.q, self.config.horizon
        X = np.vstack([x, w[: self._n_x].reshape(N, n)])
        U = w[self._n_x : self._n_x + self._n_u].reshape(N, q)
        omega = np.full((len(self.barriers), self.config.mcbf, N), np.nan)
        base = self._n_x + self._n_u
        for b, orders in enumerate(self.slack):
            for i, sl in enumerate(orders):
                omega[b, i, : sl.stop - sl.start] = w[base + sl.start : base + sl.stop]
        return X, U, omega

    def initial_guess(self, x: np.ndarray) -> np.ndarray:
        """The decision vector IPOPT starts from, ``[x_1..x_N, u_0..u_{N−1}, ω]``."""
        N, q = self.config.horizon, self.model.system.q
        if self.initial_guess_mode == "zeros":
            return np.zeros(self._n_x + self._n_u + self._n_w)
        if self._prev is None:
            U, omega = np.zeros((N, q)), np.full(self._n_w, self.config.omega_ref)
        else:
            U_prev, w_prev = self._prev
            U, omega = shift_guess(U_prev), w_prev.copy()
            for orders in self.slack:
                for sl in orders:
                    omega[sl] = np.append(w_prev[sl][1:], w_prev[sl][-1:])
        return self._pack(self.model.system.rollout(x, U), U, omega)

    def violation(self, w: np.ndarray, g: np.ndarray) -> float:
        """Largest violation of the bounds and constraints at decision ``w`` with values ``g``."""
        parts = [self._lbx - w, w - self._ubx, self._lbg - g, g - self._ubg]
        worst = max(float(np.max(p, initial=0.0)) for p in parts)
        return worst if np.all(np.isfinite(w)) and np.all(np.isfinite(g)) else float("inf")

    def step(
        self,
        x: np.ndarray,
        t: float = 0.0,
        parameters: Mapping[str, float] | None = None,
    ) -> StepResult:
        """Solve Eq. (8) from state ``x: (n,)`` at time ``t`` (s), with run-time
        ``parameters``, and return the input to apply."""
        system = self.model.system
        x = validate.state(x, system.n)
        t = check_time(t)
        world_params = self.model.world.resolve(parameters)
        t0 = time.perf_counter()
        args = {
            "x0": self.initial_guess(x),
            "p": np.concatenate([x, [t], world_params]),
            "lbx": self._lbx,
            "ubx": self._ubx,
            "lbg": self._lbg,
            "ubg": self._ubg,
        }
        t1 = time.perf_counter()
        try:
            sol = self._solver(**args)
            failure = ""
        except RuntimeError as exc:  # an evaluation error (NaN, domain) inside IPOPT's calls
            sol, failure = None, str(exc).splitlines()[-1]
        t2 = time.perf_counter()
        stats = self._solver.stats()
        raw = str(stats.get("return_status", "exception")) if sol is not None else "exception"
        status = _IPOPT_STATUS.get(raw, StepStatus.SOLVER_ERROR)
        message = "" if status is StepStatus.CONVERGED else f"ipopt reported {raw}{failure}"
        n_total = self._n_x + self._n_u + self._n_w
        w = np.asarray(sol["x"]).ravel() if sol is not None else np.full(n_total, np.nan)
        if status.applied:
            worst = self.violation(w, np.asarray(sol["g"]).ravel())
            tol = float(self.settings["ipopt.constr_viol_tol"])
            if worst > tol:
                status = StepStatus.SOLVER_ERROR
                message = (
                    f"ipopt reported {raw} but its point violates the constraints by "
                    f"{worst:.3g} > constr_viol_tol {tol:g}"
                )
        X, U, omega = self._unpack(x, w)
        applied = status.applied
        self._prev = (U, w[self._n_x + self._n_u :]) if applied else None
        u = U[0].copy() if applied else np.full(system.q, np.nan)
        iterations = int(stats.get("iter_count", 0)) if sol is not None else 0
        t_end = time.perf_counter()
        timings = Timings(
            linearize=np.zeros(1),
            update=np.array([t1 - t0]),
            solve=np.array([t2 - t1]),
            solver=np.array([float(stats.get("t_wall_total", np.nan))]),
            total=np.array([t_end - t0]),
        )
        return StepResult(
            u=u,
            X=X,
            U=U,
            omega=omega,
            iterations=iterations,
            status=status,
            qp_status=raw,
            solver=self.solver_name,
            timings=timings,
            time_s=t_end - t0,
            qp_iterations=np.array([iterations]),
            errors=np.zeros(0),
            message=message,
            settings=dict(self.settings),
        )

    def describe(self) -> dict[str, Any]:
        """What was built: variant, guess, sizes, IPOPT options (JSON-ready, for reports)."""
        return {
            "method": self.method,
            "solver": self.solver_name,
            "variant": self.variant,
            "initial_guess": self.initial_guess_mode,
            "variables": int(self._n_x + self._n_u + self._n_w),
            "constraints": int(self._lbg.size),
            "compile_time_s": self.compile_time_s,
            "options": dict(self.settings),
        }
