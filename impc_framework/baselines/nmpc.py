"""NMPC-DHOCBF, the paper's baseline: Eq. (8), relaxed DHOCBF rows, CasADi + IPOPT or FATROP.

:class:`NMPC` is built from the same :class:`~impc_framework.model.spec.Spec` as
:class:`IterativeMPC` (nonlinear dynamics and barriers, the same costs and bounds) and
compiled once into one CasADi ``nlpsol`` whose parameter is ``(x(t), t, run-time
parameters)``; a step only assembles numbers and calls it. :func:`cbf_steps` says where each
order's rows sit in the two formulations (``clean``, ``paper``); :data:`IPOPT_DEFAULTS` are
the pinned IPOPT options. The formulations, statuses and the acceptance check are described
on :class:`NMPC`; their history in docs/choices.md ("The NMPC baseline").
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

import casadi as ca
import numpy as np

from impc_framework import validate
from impc_framework.baselines.fatrop import (
    FALLBACK_FLAGS,
    FATROP_DEFAULTS,
    JIT_OPTIONS,
    check_fatrop_options,
    fatrop_outcome,
    jit_build,
)
from impc_framework.baselines.stagewise import StagewiseNLP, build_stagewise, lifted_states
from impc_framework.control.escape import Escape
from impc_framework.control.results import (
    StepResult,
    StepStatus,
    Timings,
    project_input,
    shift_guess,
)
from impc_framework.errors import SpecError
from impc_framework.model.finite import check_numbers
from impc_framework.model.spec import Spec
from impc_framework.model.world import check_time

VARIANTS = ("clean", "paper")
INITIAL_GUESSES = ("rollout", "zeros")
NLP_SOLVERS = ("ipopt", "fatrop")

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

_DEFAULTS = {"ipopt": IPOPT_DEFAULTS, "fatrop": FATROP_DEFAULTS}
# Where each solver keeps the constraint tolerance a point is accepted with.
_TOLERANCE = {"ipopt": "ipopt.constr_viol_tol", "fatrop": "fatrop.constr_viol_tol"}

_IPOPT_STATUS = {
    "Solve_Succeeded": StepStatus.CONVERGED,
    "Solved_To_Acceptable_Level": StepStatus.CONVERGED,
    "Infeasible_Problem_Detected": StepStatus.INFEASIBLE,
    "Restoration_Failed": StepStatus.INFEASIBLE,
    "Maximum_Iterations_Exceeded": StepStatus.MAX_ITERATIONS,
}


@dataclass(frozen=True)
class _Solve:
    """One NLP solve: decision ``w``, mapped status, the solver's word, times (s)."""

    w: np.ndarray
    status: StepStatus
    raw: str
    message: str
    iterations: int
    update_s: float
    solve_s: float
    solver_s: float


def cbf_steps(variant: str, horizon: int, order: int) -> range:
    """Steps ``k`` at which the order-``i`` relaxed condition is imposed.

    ``clean``: ``k = 0..N−i`` (every step whose terms lie inside the horizon); ``paper``:
    ``k = 0..N−2``, clipped to ``N−i`` for ``m_cbf ≥ 3``.

    Parameters
    ----------
    variant : str
        ``clean`` or ``paper``.
    horizon : int
        The horizon ``N``.
    order : int
        The order ``i ≥ 1``.

    Returns
    -------
    range
        The steps ``k``, one slack ``ω_{k,i}`` each.
    """
    last = horizon - order if variant == "clean" else min(horizon - 2, horizon - order)
    return range(0, last + 1)


class NMPC:
    """NMPC-DHOCBF on CasADi + IPOPT or FATROP, compiled once; ``.step(x)``/``.reset()`` as iMPC.

    The cost is ``Σ_{k<N} ‖x_k − x_r‖²_Q + ‖u_k − u_r‖²_R + ‖x_N − x_r‖²_P +
    Σ S_i (ω_{k,i} − ω_r)²`` with free slacks; step ``k`` of the step taken at time ``t`` uses
    the barriers and references at ``t + k·Δt``. A polygon enters through its smooth
    conservative barrier (:attr:`Polygon.nlp_expr`).

    Parameters
    ----------
    spec : Spec
        Model and MPC configuration (:func:`load_spec`); the iteration settings of
        ``spec.mpc`` (convergence, linearization, accuracy, path) do not apply.
    variant : str
        ``clean``: Eq. (8) generalized to DHOCBFs, term by term as the CFTOC of Eq. (16):
        order ``i`` imposes ``ψ_{i−1}(x_{k+1}) ≥ ω_{k,i} (1 − γ_i) ψ_{i−1}(x_k)`` for
        ``k = 0..N−i``, the state box on ``x_1..x_N``, the input box on ``u_0..u_{N−1}``.
        ``paper``: the released baseline's details (``NMPCDCBF2.m``): every order on
        ``k = 0..N−2`` (:func:`cbf_steps`), no box on ``x_N``, each ``ψ_i`` (``i ≥ 1``) divided
        by ``Δt``.
    initial_guess : str
        ``rollout``: as iMPC, ``Ū = 0`` rolled out from ``x(t)`` at the first step, then the
        previous solution shifted by one step (last input and slack repeated) and rolled out
        again. ``zeros``: zero every time, as the paper's baseline. Only the primal point is
        warm started.
    nlp_solver : str
        ``ipopt`` solves the NLP as written; ``fatrop`` the same NLP in the stage-wise form of
        :mod:`~impc_framework.baselines.stagewise`, its solution mapped back to
        ``[x_1..x_N, u, ω]``.
    ipopt_options : Mapping or None
        Overrides of :data:`IPOPT_DEFAULTS` (CasADi ``nlpsol`` option names, ``ipopt.*``).
    fatrop_options : Mapping or None
        Overrides of :data:`FATROP_DEFAULTS` (``fatrop.*`` and CasADi ``nlpsol`` options).
    jit : bool
        Compile the NLP's functions to C when the solver is built (:data:`JIT_OPTIONS`); the
        time counts in ``compile_time_s``, never in a step.

    Raises
    ------
    SpecError
        For an unknown keyword, variant, initial guess or NLP solver, options of the other NLP
        solver, ``mpc.mcbf`` above a barrier's relative degree, or options CasADi or the
        solver rejects.

    Notes
    -----
    Statuses: IPOPT's ``Solve_Succeeded`` and ``Solved_To_Acceptable_Level`` → converged,
    ``Infeasible_Problem_Detected`` and ``Restoration_Failed`` → infeasible,
    ``Maximum_Iterations_Exceeded`` → max_iterations; FATROP's ``Success`` and
    ``StopAtAcceptablePoint`` → converged, ``LocalInfeasibility`` → infeasible,
    ``MaxIterExceeded`` → max_iterations; anything else → solver_error. A converged or
    max-iterations point is applied only if it satisfies every original constraint within the
    solver's ``constr_viol_tol``, else the step is a solver_error saying by how much it failed:
    max_iterations means "feasible but not proven optimal". ``qp_status`` keeps the solver's
    own word. With ``mpc.escape``, a stalled plan's NLP is solved again from each seed (its
    rollout, slacks at ``ω_r``) and the feasible point of least cost is applied; every solve
    counts in the step's times and iterations.
    """

    method = "nmpc"

    def __init__(
        self,
        spec: Spec,
        *,
        variant: str = "clean",
        initial_guess: str = "rollout",
        nlp_solver: str = "ipopt",
        ipopt_options: Mapping[str, Any] | None = None,
        fatrop_options: Mapping[str, Any] | None = None,
        jit: bool = False,
        **kwargs: Any,
    ) -> None:
        if kwargs:
            raise SpecError(
                "nmpc",
                sorted(kwargs),
                "unknown options; NMPC takes variant, initial_guess, nlp_solver, "
                "ipopt_options, fatrop_options, jit",
            )
        if nlp_solver not in NLP_SOLVERS:
            raise SpecError(
                "nmpc.nlp_solver", nlp_solver, f"must be one of {', '.join(NLP_SOLVERS)}"
            )
        other, misplaced = (
            ("fatrop", fatrop_options) if nlp_solver == "ipopt" else ("ipopt", ipopt_options)
        )
        if misplaced is not None:
            raise SpecError(
                f"nmpc.{other}_options", misplaced, f"needs nlp_solver {other}, not {nlp_solver}"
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
        self.nlp_solver = self.solver_name = nlp_solver
        self.jit = bool(jit)
        self._overrides = dict((ipopt_options if nlp_solver == "ipopt" else fatrop_options) or {})
        self.settings: dict[str, Any] = {
            **_DEFAULTS[nlp_solver],
            **(JIT_OPTIONS if self.jit else {}),
            **self._overrides,
        }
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
        self.stagewise: StagewiseNLP | None = None
        start = time.perf_counter()
        self._build()
        self.compile_time_s = time.perf_counter() - start
        self._prev: tuple[np.ndarray, np.ndarray] | None = None
        # IPOPT on the same NLP, for FATROP's steps that stop without an answer (see step).
        self._fallback: NMPC | None = None
        self.escape = Escape(spec) if self.config.escape is not None else None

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
        h_stages = []  # h_stages[b](x, k): ψ_0 of barrier b at state x and step k's time
        for b, barrier in enumerate(self.barriers):
            h = ca.Function("h", [system.x, barrier.world.t, barrier.world.p], [barrier.nlp_expr])
            own = p if barrier.world is world else ca.SX(0, 1)
            h_stages.append(lambda xk, k, h=h, own=own: h(xk, times[k], own))
            psi = [h_stages[b](X[:, k], k) for k in range(N + 1)]  # ψ_0 = h, Eq. (7)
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
        # The original rows and cost, on which every solver's answer is judged; the NLP's
        # parameter is (x(t), t, run-time parameters).
        params = ca.vertcat(x0, t0, p)
        self._constraints = ca.Function("g", [decision, params], [g])
        self._cost = ca.Function("J", [decision, params], [cost])
        nlp, options = {"x": decision, "p": params, "f": cost, "g": g}, self.settings
        if self.nlp_solver == "fatrop":
            self.stagewise = build_stagewise(
                self.spec,
                h_stages,
                params,
                [cbf_steps(self.variant, N, i) for i in range(1, cfg.mcbf + 1)],
                self.slack,
                boxed,
                scale,
                self._cost,
            )
            nlp = self.stagewise.nlp
            options = {**options, "equality": list(self.stagewise.equality)}
        start = time.perf_counter()
        try:
            if self.jit:
                with jit_build(options) as jit_options:
                    self._solver = ca.nlpsol("nmpc_dhocbf", self.nlp_solver, nlp, jit_options)
            else:
                self._solver = ca.nlpsol("nmpc_dhocbf", self.nlp_solver, nlp, options)
            if self.nlp_solver == "fatrop" and self._overrides:
                check_fatrop_options(options)
        except RuntimeError as exc:
            raise SpecError(
                f"nmpc.{self.nlp_solver}_options",
                self._overrides,
                f"rejected by CasADi/{self.nlp_solver.upper()}: {str(exc).splitlines()[-1]}",
            ) from exc
        self.solver_build_time_s = time.perf_counter() - start

    # ------------------------------------------------------------------ per step
    def reset(self) -> None:
        """Forget the previous solution (the next guess is the ``Ū = 0`` rollout)."""
        self._prev = None
        if self.escape is not None:
            self.escape.reset()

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
        """The decision vector the NLP solver starts from (``initial_guess``).

        Parameters
        ----------
        x : (n,) ndarray
            The measured state ``x(t)``.

        Returns
        -------
        w : (N·n + N·q + n_ω,) ndarray
            ``[x_1..x_N, u_0..u_{N−1}, ω]`` (``ω`` by barrier, order, step).
        """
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
        """Largest violation of the original bounds and constraints at a decision vector.

        Parameters
        ----------
        w : (N·n + N·q + n_ω,) ndarray
            The decision ``[x_1..x_N, u, ω]``.
        g : (n_g,) ndarray
            The original constraints' values at ``w`` (dynamics, then DHOCBF rows).

        Returns
        -------
        float
            The worst violation (0 when feasible; ``inf`` if ``w`` or ``g`` is not finite).
        """
        parts = [self._lbx - w, w - self._ubx, self._lbg - g, g - self._ubg]
        worst = max(float(np.max(p, initial=0.0)) for p in parts)
        return worst if np.all(np.isfinite(w)) and np.all(np.isfinite(g)) else float("inf")

    def step(
        self,
        x: np.ndarray,
        t: float = 0.0,
        parameters: Mapping[str, float] | None = None,
    ) -> StepResult:
        """Solve Eq. (8) from state ``x`` at time ``t`` and return the input to apply.

        A FATROP step that ends on a flag of :data:`FALLBACK_FLAGS` is solved again by IPOPT
        on the same NLP from the same guess (built on first need, IPOPT's defaults): status
        ``fallback`` when IPOPT answers, FATROP's failure otherwise; FATROP continues warm from
        IPOPT's solution.

        Parameters
        ----------
        x : (n,) ndarray
            The measured state ``x(t)``.
        t : float
            Time of the step (s).
        parameters : Mapping of str to float, or None
            Run-time parameters of the spec; the rest keep their defaults.

        Returns
        -------
        StepResult
            The input ``u`` (NaN unless ``status.applied``), the plan and the step's record.

        Raises
        ------
        SpecError
            If ``x`` is not ``n`` finite numbers, ``t`` is not a finite number, a parameter is
            not declared by the spec, or the references or barriers are not finite there.
        """
        prev = self._prev
        result = self._step(x, t, parameters)
        if self.nlp_solver != "fatrop" or result.qp_status not in FALLBACK_FLAGS:
            return result
        if self._fallback is None:
            self._fallback = NMPC(
                self.spec, variant=self.variant, initial_guess=self.initial_guess_mode
            )
        self._fallback._prev = prev
        rescue = self._fallback._step(x, t, parameters)
        if not rescue.status.applied:
            return result
        self._prev = self._fallback._prev
        both = (result.timings, rescue.timings)
        return replace(
            rescue,
            status=StepStatus.FALLBACK,
            qp_status=f"{result.qp_status}; ipopt {rescue.qp_status}",
            solver=self.solver_name,
            message=f"fatrop reported {result.qp_status}; ipopt solved the step (fallback)",
            iterations=result.iterations + rescue.iterations,
            qp_iterations=np.concatenate([result.qp_iterations, rescue.qp_iterations]),
            time_s=result.time_s + rescue.time_s,
            timings=Timings(
                *(np.concatenate([getattr(t, f.name) for t in both]) for f in fields(Timings))
            ),
            settings=dict(self.settings),
        )

    def _step(self, x: np.ndarray, t: float, parameters: Mapping[str, float] | None) -> StepResult:
        """One solve of Eq. (8) by this controller's NLP solver (see :meth:`step`)."""
        system = self.model.system
        x = validate.state(x, system.n)
        t = check_time(t)
        world_params = self.model.world.resolve(parameters)
        check_numbers(
            self.model,
            self.spec.reference,
            np.vstack([x, x]),
            np.array([t, t + self.config.horizon * system.dt]),
            world_params,
            varying_only=True,
        )
        t0 = time.perf_counter()
        params = np.concatenate([x, [t], world_params])
        solve = self._solve(x, t, world_params, params, self.initial_guess(x))
        w, status, message = solve.w, solve.status, solve.message
        spent = [solve]
        X, U, omega = self._unpack(x, w)
        if self.escape is not None and status.applied and self.escape.wanted(X, U, t, world_params):
            # Every candidate is a feasible point of the same NLP, so its cost is the merit.
            omega_ref = np.full(self._n_w, self.config.omega_ref)

            def from_seed(U_seed: np.ndarray) -> tuple[_Solve, float]:
                guess = self._pack(system.rollout(x, U_seed), U_seed, omega_ref)
                cand = self._solve(x, t, world_params, params, guess)
                spent.append(cand)
                cost = float(self._cost(cand.w, params)) if cand.status.applied else np.inf
                return cand, cost

            choice = self.escape.choose(solve, float(self._cost(w, params)), from_seed)
            solve, message = choice.plan, choice.message
            w, status = solve.w, solve.status
            X, U, omega = self._unpack(x, w)
        applied = status.applied
        self._prev = (U, w[self._n_x + self._n_u :]) if applied else None
        u, projection = (
            project_input(U[0], system.u_lower, system.u_upper)
            if applied
            else (np.full(system.q, np.nan), 0.0)
        )
        iterations = sum(c.iterations for c in spent)
        t_end = time.perf_counter()
        timings = Timings(
            linearize=np.zeros(len(spent)),
            update=np.array([c.update_s for c in spent]),
            solve=np.array([c.solve_s for c in spent]),
            solver=np.array([c.solver_s for c in spent]),
            total=np.array([c.update_s + c.solve_s for c in spent]),
        )
        return StepResult(
            u=u,
            X=X,
            U=U,
            omega=omega,
            iterations=iterations,
            status=status,
            qp_status=solve.raw,
            solver=self.solver_name,
            timings=timings,
            time_s=t_end - t0,
            qp_iterations=np.array([c.iterations for c in spent]),
            errors=np.zeros(0),
            message=message,
            settings=dict(self.settings),
            input_projection=projection,
        )

    def _solve(
        self,
        x: np.ndarray,
        t: float,
        world_params: np.ndarray,
        params: np.ndarray,
        guess: np.ndarray,
    ) -> _Solve:
        """One NLP solve from ``guess`` (``[x_1..x_N, u, ω]``), its point checked on the
        original constraints."""
        system = self.model.system
        t0 = time.perf_counter()
        stage = self.stagewise
        if stage is None:
            bounds = (self._lbx, self._ubx, self._lbg, self._ubg)
        else:  # the stage-wise guess also carries the barrier history of the guessed states
            X_guess = np.vstack([x, guess[: self._n_x].reshape(-1, system.n)])
            times = t + system.dt * np.arange(X_guess.shape[0])
            lifted = lifted_states(self.barriers, X_guess, self.config.mcbf, times, world_params)
            guess = stage.to_stagewise(x, guess, lifted)
            bounds = (stage.lbv, stage.ubv, stage.lbg, stage.ubg)
        args = {
            "x0": guess,
            "p": params,
            **dict(zip(("lbx", "ubx", "lbg", "ubg"), bounds, strict=True)),
        }
        t1 = time.perf_counter()
        try:
            sol = self._solver(**args)
            failure = ""
        except RuntimeError as exc:  # an evaluation error (NaN, domain) inside the solver's calls
            sol, failure = None, str(exc).splitlines()[-1]
        t2 = time.perf_counter()
        stats = self._solver.stats()
        if sol is None:
            raw, status, solver_time = "exception", StepStatus.SOLVER_ERROR, float("nan")
        else:
            raw, status, solver_time = self._outcome(stats)
        name = self.nlp_solver
        message = "" if status is StepStatus.CONVERGED else f"{name} reported {raw}{failure}"
        n_total = self._n_x + self._n_u + self._n_w
        w = np.full(n_total, np.nan)
        if sol is not None:
            w = np.asarray(sol["x"]).ravel()
            w = w if stage is None else stage.to_original(w)
        if status.applied:
            worst = self.violation(w, np.asarray(self._constraints(w, params)).ravel())
            tol = float(self.settings[_TOLERANCE[name]])
            if worst > tol:
                status = StepStatus.SOLVER_ERROR
                message = (
                    f"{name} reported {raw} but its point violates the constraints by "
                    f"{worst:.3g} > constr_viol_tol {tol:g}"
                )
        iterations = int(stats.get("iter_count", 0)) if sol is not None else 0
        return _Solve(w, status, raw, message, iterations, t1 - t0, t2 - t1, solver_time)

    def _outcome(self, stats: Mapping[str, Any]) -> tuple[str, StepStatus, float]:
        """The solver's own status word, its mapped status and its own wall time (s)."""
        if self.nlp_solver == "fatrop":
            return fatrop_outcome(stats)
        raw = str(stats.get("return_status", "exception"))
        status = _IPOPT_STATUS.get(raw, StepStatus.SOLVER_ERROR)
        return raw, status, float(stats.get("t_wall_total", np.nan))

    def objective(
        self,
        result: StepResult,
        t: float = 0.0,
        parameters: Mapping[str, float] | None = None,
    ) -> float:
        """The cost of Eq. (8) at a step's plan.

        Parameters
        ----------
        result : StepResult
            A step of any controller on the same spec (its ``X``, ``U`` and ``omega``).
        t : float
            Time of the step (s).
        parameters : Mapping of str to float, or None
            Run-time parameters of the step.

        Returns
        -------
        float
            The NLP's cost at the plan (NaN where the plan is not finite).
        """
        w = self._pack(result.X, result.U, self._slack_vector(result.omega))
        if not np.all(np.isfinite(w)):
            return float("nan")
        params = np.concatenate([result.X[0], [t], self.model.world.resolve(parameters)])
        return float(self._cost(w, params))

    def _slack_vector(self, omega: np.ndarray) -> np.ndarray:
        parts = [
            omega[b, i, : sl.stop - sl.start]
            for b, orders in enumerate(self.slack)
            for i, sl in enumerate(orders)
        ]
        return np.concatenate(parts) if parts else np.zeros(0)

    def describe(self) -> dict[str, Any]:
        """What was built: variant, guess, NLP solver, sizes, options (for reports).

        Returns
        -------
        dict of str to Any
            JSON-ready: ``method``, ``solver``, ``nlp_solver``, ``jit``, ``variant``,
            ``initial_guess``, ``variables``, ``constraints``, ``compile_time_s``,
            ``solver_build_time_s``, ``options``.
        """
        return {
            "method": self.method,
            "solver": self.solver_name,
            "nlp_solver": self.nlp_solver,
            "jit": self.jit,
            "variant": self.variant,
            "initial_guess": self.initial_guess_mode,
            "variables": int(self._n_x + self._n_u + self._n_w),
            "constraints": int(self._lbg.size),
            "compile_time_s": self.compile_time_s,
            "solver_build_time_s": self.solver_build_time_s,
            "options": dict(self.settings),
        }
