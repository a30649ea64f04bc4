"""Iteration schemes of Algorithm 1: how one time step turns QP solutions into a plan.

A scheme is given to the controller, as a convergence policy is, and sees it only through
:class:`QPOracle`: "linearize at ``(X̄, Ū)`` with these input bounds and solve Eq. (16)".

``FullStep``
    Algorithm 1 as published: take every QP solution, optionally damped
    (``(X̄, Ū) ← (X̄, Ū) + α (X* − X̄, U* − Ū)``); with ``linearization: previous-iterate``
    the paper's scheme exactly.
``TrustRegion``
    The consistent (``sqp``) linearization globalized by an input trust region
    ``|u_k − ū_k|∞ ≤ Δ`` and a ratio test on the merit of :class:`Merit`.

Real-time iteration (``convergence.qps_per_step``) is a budget the controller passes to
either scheme: after the first step, a fixed small number of QPs per step.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from typing import Protocol

import casadi as ca
import numpy as np

from impc_framework.cftoc.problem import CFTOC, order_rows
from impc_framework.config import ElasticConfig, GlobalizationConfig, MPCConfig
from impc_framework.control.results import StepStatus
from impc_framework.solvers import QPStatus


@dataclass(frozen=True)
class QPOutcome:
    """One linearize-and-solve of Eq. (16).

    Parameters
    ----------
    X : (N+1, n) ndarray
        The QP's states ``X*`` (NaN unless solved).
    U : (N, q) ndarray
        The QP's inputs ``U*`` (NaN unless solved).
    omega : (n_barriers, m_cbf, N) ndarray
        The QP's slacks (NaN where absent or unless solved).
    elastic : (N, n_boxed) ndarray
        The elastic box slacks (no columns without the elastic box; empty unless solved).
    model_value : float
        The QP's objective at its solution (Eq. (16a) plus the elastic penalty; NaN unless
        solved).
    status : QPStatus
        The solver's status, mapped.
    raw : str
        The solver's own status word, or the exception's message.
    qp_iterations : int
        The solver's iterations.
    times : tuple of float
        ``(linearize, update, solve, solver, total)`` in s (:class:`Timings`).
    residual : float
        The solution's achieved worst row violation (NaN where the path does not measure it:
        CVXPY's).
    """

    X: np.ndarray
    U: np.ndarray
    omega: np.ndarray
    elastic: np.ndarray
    model_value: float
    status: QPStatus
    raw: str
    qp_iterations: int
    times: tuple[float, float, float, float, float]
    residual: float = float("nan")

    @property
    def solved(self) -> bool:
        """Whether the QP was solved to the tier (status ``SOLVED``)."""
        return self.status is QPStatus.SOLVED


class QPOracle(Protocol):
    """What a scheme needs from the controller (:class:`IterativeMPC` implements it)."""

    cftoc: CFTOC
    config: MPCConfig

    @property
    def solver_name(self) -> str:
        """Name of the QP solver, for messages."""
        ...

    @property
    def tolerance(self) -> float:
        """The QPs' feasibility tolerance (the accuracy tier's or the solver profile's)."""
        ...

    def solve_qp(
        self,
        x: np.ndarray,
        Xbar: np.ndarray,
        Ubar: np.ndarray,
        lower: np.ndarray | None = None,
        upper: np.ndarray | None = None,
        elastic: bool = False,
    ) -> QPOutcome:
        """Linearize Eq. (16) at ``(Xbar, Ubar)``, bound the inputs and solve.

        Parameters
        ----------
        x : (n,) ndarray
            The measured state ``x(t)``.
        Xbar : (N+1, n) ndarray
            Nominal states.
        Ubar : (N, q) ndarray
            Nominal inputs.
        lower : (N, q) ndarray or None
            Lower input bounds; ``None``: the input box.
        upper : (N, q) ndarray or None
            Upper input bounds, with ``lower``.
        elastic : bool
            Solve with the elastic state box instead of the hard one.

        Returns
        -------
        QPOutcome
            The QP's solution and status.
        """
        ...


@dataclass
class IterationRun:
    """What a scheme hands back: the plan, its status and one row per QP solved.

    Parameters
    ----------
    X : (N+1, n) ndarray
        The plan's states (the last nominal trajectory).
    U : (N, q) ndarray
        The plan's inputs.
    omega : (n_barriers, m_cbf, N) ndarray
        The plan's slacks (NaN where absent or before a QP was solved).
    status : StepStatus
        The step's outcome so far.
    raw : str
        The last QP's own status word.
    message : str
        Why the step ended as it did, when that needs saying.
    rows : list of tuple of float
        One ``(linearize, update, solve, solver, total)`` per QP, in s (:class:`Timings`).
    qp_iterations : list of int
        The solver's iterations of each QP.
    errors : list of float
        ``‖X* − X̄‖`` of each solved QP.
    iterates : list of (N+1, n) ndarray
        The nominal states after each accepted QP solution, when recorded.
    """

    X: np.ndarray
    U: np.ndarray
    omega: np.ndarray
    status: StepStatus = StepStatus.MAX_ITERATIONS
    raw: str = ""
    message: str = ""
    rows: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    qp_iterations: list[int] = field(default_factory=list)
    errors: list[float] = field(default_factory=list)
    iterates: list[np.ndarray] = field(default_factory=list)

    def record(self, outcome: QPOutcome, extra_s: float = 0.0) -> None:
        """Keep one QP's times, iterations and status word.

        Parameters
        ----------
        outcome : QPOutcome
            The QP.
        extra_s : float
            The scheme's own work around it (s), added to its total.
        """
        times = outcome.times
        self.rows.append((*times[:4], times[4] + extra_s))
        self.qp_iterations.append(outcome.qp_iterations)
        self.raw = outcome.raw

    def fail(self, outcome: QPOutcome, solver: str) -> None:
        """End the step on a QP that was not solved.

        The status becomes infeasible (the solver's certificate), inaccurate (solved, refined
        where possible, less accurately than asked) or a solver error.

        Parameters
        ----------
        outcome : QPOutcome
            The QP that was not solved.
        solver : str
            The solver's name, for the message.
        """
        self.status = _FAILED.get(outcome.status, StepStatus.SOLVER_ERROR)
        self.message = f"{solver} reported {outcome.status.value} ({outcome.raw})"


_FAILED = {
    QPStatus.INFEASIBLE: StepStatus.INFEASIBLE,
    QPStatus.SOLVED_INACCURATE: StepStatus.INACCURATE,
}

# An elastic plan is infeasible only when its box slack and its rollout's box violation both
# exceed this many times the QP's accuracy: the worse of the tolerance asked (the tier's,
# scaled as the solvers scale it) and the residual achieved. Below it the slack is the
# solver's rounding (OSQP's 1e-5 on a double integrator at rest, which zero input keeps in
# its box).
VERDICT_MARGIN = 10.0


class IterationScheme(Protocol):
    """A way to iterate one time step from the guess ``(X̄, Ū)`` with at most ``budget`` QPs."""

    name: str

    def run(
        self,
        oracle: QPOracle,
        x: np.ndarray,
        Xbar: np.ndarray,
        Ubar: np.ndarray,
        budget: int,
        record_iterates: bool,
    ) -> IterationRun:
        """Iterate one time step.

        Parameters
        ----------
        oracle : QPOracle
            The controller: its CFTOC, configuration and QP solves.
        x : (n,) ndarray
            The measured state ``x(t)``.
        Xbar : (N+1, n) ndarray
            The initial nominal states (the rollout of ``Ubar`` from ``x``).
        Ubar : (N, q) ndarray
            The initial nominal inputs.
        budget : int
            The most QPs the step may solve.
        record_iterates : bool
            Keep the nominal states after each accepted QP in :attr:`IterationRun.iterates`.

        Returns
        -------
        IterationRun
            The plan, its status and one row per QP.
        """
        ...


def _no_slacks(cftoc: CFTOC) -> np.ndarray:
    return np.full((len(cftoc.barriers), cftoc.config.mcbf, cftoc.config.horizon), np.nan)


class FullStep:
    """Algorithm 1: every QP solution becomes the next nominal trajectory (optionally damped).

    Stops when the convergence policy holds for ``‖X* − X̄‖`` (before damping) or after
    ``budget`` QPs; the first QP that is not solved ends the step.

    Parameters
    ----------
    damping : float
        The step ``α ∈ (0, 1]`` towards each QP solution (``mpc.damping``; 1: undamped).
    """

    name = "none"

    def __init__(self, damping: float = 1.0) -> None:
        self.damping = damping

    def run(
        self,
        oracle: QPOracle,
        x: np.ndarray,
        Xbar: np.ndarray,
        Ubar: np.ndarray,
        budget: int,
        record_iterates: bool,
    ) -> IterationRun:
        """Iterate one time step (:meth:`IterationScheme.run`).

        Parameters
        ----------
        oracle : QPOracle
            The controller: its CFTOC, configuration and QP solves.
        x : (n,) ndarray
            The measured state ``x(t)``.
        Xbar : (N+1, n) ndarray
            The initial nominal states (the rollout of ``Ubar`` from ``x``).
        Ubar : (N, q) ndarray
            The initial nominal inputs.
        budget : int
            The most QPs the step may solve.
        record_iterates : bool
            Keep the nominal states after each accepted QP in :attr:`IterationRun.iterates`.

        Returns
        -------
        IterationRun
            The plan, its status and one row per QP.
        """
        conv = oracle.config.convergence
        run = IterationRun(Xbar, Ubar, _no_slacks(oracle.cftoc))
        for _ in range(budget):
            out = oracle.solve_qp(x, Xbar, Ubar)
            run.record(out)
            if not out.solved:
                run.fail(out, oracle.solver_name)
                break
            X, U, run.omega = out.X, out.U, out.omega
            delta = float(np.linalg.norm(X - Xbar))
            run.errors.append(delta)
            done = conv.converged(delta, float(np.linalg.norm(Xbar)), Xbar.size)
            if self.damping < 1.0:
                X, U = Xbar + self.damping * (X - Xbar), Ubar + self.damping * (U - Ubar)
            Xbar, Ubar = X, U
            if record_iterates:
                run.iterates.append(X.copy())
            if done:
                run.status = StepStatus.CONVERGED
                break
        run.X, run.U = Xbar, Ubar
        return run


class Merit:
    """The merit of a plan ``U``, evaluated on the nonlinear model, without linearization.

    ``φ(U) = J(X(U), U, ω*(U)) + μ ‖box violation of X(U)‖₁``, with ``X(U)`` the rollout of
    ``U`` from ``x(t)`` on the true dynamics, ``J`` the cost of Eq. (16a), ``μ`` the elastic
    weight, and ``ω*`` the slacks of least cost that satisfy the relaxed DHOCBF rows of
    Eq. (14) with ``ψ_0(x_k) = ψ̃_0(x_k | x_k)`` — the barrier's linearization taken at the
    point itself (:attr:`Barrier.self_linearization`: ``h`` for a Taylor expansion; for
    Eq. (19), ``r (‖p − c‖ − r)``, whose Taylor expansion Eq. (19) is). Each slack sits in one
    row ``t − a ω ≥ 0``, so ``ω*`` is ``ω_r`` projected onto that half-line, and a row with
    ``a = 0`` that fails adds ``μ · (−t)``.

    At the nominal point of a consistent linearization (``X̄`` the rollout of ``Ū``), the QP of
    Eq. (16) is feasible at ``(X̄, Ū, ω*, s = violation)`` with objective exactly ``φ(Ū)``, so
    the QP's optimum predicts a decrease ``φ(Ū) − m* ≥ 0``.

    All of it is one expanded CasADi function of ``(x, U, times, world parameters, z_r)``,
    built once per CFTOC and called through fixed buffers (docs/choices.md, "Buffered CasADi
    calls").

    Parameters
    ----------
    cftoc : CFTOC
        The problem whose cost, barriers, rates and current step (:meth:`CFTOC.set_time`)
        define the merit.
    penalty : float
        ``μ``, the price of a unit of state-box violation (the elastic weight).
    """

    def __init__(self, cftoc: CFTOC, penalty: float) -> None:
        self.cftoc, self.penalty = cftoc, penalty
        fn = _merit_function(cftoc, penalty)
        N, n, q = cftoc.config.horizon, cftoc.model.system.n, cftoc.model.system.q
        # C-order (N, q) is CasADi's (q, N); (N+1, n) its (n, N+1).
        self._x0, self._U = np.zeros(n), np.zeros((N, q))
        self._times = np.zeros(N + 1)
        self._params = np.zeros(fn.size1_in(3))
        self._z_ref = np.zeros(cftoc.layout.size)
        self._phi, self._X = np.zeros(1), np.zeros((N + 1, n))
        self._buffer, self._eval = fn.buffer()
        args = (self._x0, self._U, self._times, self._params, self._z_ref)
        for i, array in enumerate(args):
            self._buffer.set_arg(i, memoryview(array))
        self._buffer.set_res(0, memoryview(self._phi))
        self._buffer.set_res(1, memoryview(self._X))

    def __call__(self, x: np.ndarray, U: np.ndarray) -> tuple[float, np.ndarray]:
        """The merit of a plan, with the world and references of the CFTOC's current step.

        Parameters
        ----------
        x : (n,) ndarray
            The measured state ``x(t)``.
        U : (N, q) ndarray
            The plan's inputs.

        Returns
        -------
        phi : float
            ``φ(U)``.
        X : (N+1, n) ndarray
            The rollout ``X(U)`` on the nonlinear model (a copy).
        """
        cftoc = self.cftoc
        self._x0[:] = x
        self._U[:] = U
        self._times[:] = cftoc.times
        self._params[:] = cftoc.world_parameters
        self._z_ref[:] = cftoc.z_ref
        self._eval()
        return float(self._phi[0]), self._X.copy()


def _merit_function(cftoc: CFTOC, penalty: float) -> ca.Function:
    """``(x0, U, times, p, z_r) → (φ, X)`` of :class:`Merit` as one expanded SX function."""
    cfg, lay, model = cftoc.config, cftoc.layout, cftoc.model
    system, world = model.system, model.world
    N, n, q = cfg.horizon, system.n, system.q
    x0, U = ca.SX.sym("x0", n), ca.SX.sym("U", q, N)
    times, p = ca.SX.sym("t", N + 1), ca.SX.sym("p", world.size)
    z_ref = ca.SX.sym("z_ref", lay.size)
    states = [x0]
    for k in range(N):
        states.append(system.f(states[-1], U[:, k]))
    X = ca.horzcat(*states)
    violation = ca.SX(0.0)
    for k in range(1, N + 1):
        for i in range(n):
            if np.isfinite(system.x_lower[i]):
                violation += ca.fmax(system.x_lower[i] - X[i, k], 0.0)
            if np.isfinite(system.x_upper[i]):
                violation += ca.fmax(X[i, k] - system.x_upper[i], 0.0)
    # Every order's rows of one barrier stacked, in the layout's order of its slacks.
    rows = [order_rows(cfg.gamma, i, N) for i in range(1, cfg.mcbf + 1)]
    T = ca.DM(np.vstack([T for T, _ in rows])) if rows else None
    w = np.concatenate([w for _, w in rows]) if rows else np.zeros(0)
    slacks = []
    for barrier in cftoc.barriers:
        b_world = barrier.world
        own = p if b_world is world else ca.DM(b_world.defaults)
        psi_fn = ca.Function("psi", [system.x, b_world.t, b_world.p], [barrier.self_linearization])
        psi = ca.vertcat(*(psi_fn(X[:, k], times[k], own) for k in range(N + 1)))
        t, a = ca.mtimes(T, psi), psi[0] * ca.DM(w)
        # ω_r projected onto {ω : a ω ≤ t}; a row with a = 0 cannot be relaxed.
        omega_ref = cfg.omega_ref
        bound = t / a
        slacks.append(
            ca.if_else(
                a > 0,
                ca.fmin(omega_ref, bound),
                ca.if_else(a < 0, ca.fmax(omega_ref, bound), omega_ref),
            )
        )
        violation += ca.sum1(ca.if_else(a == 0, ca.fmax(-t, 0.0), 0.0))
    z = ca.vertcat(ca.vec(X), ca.vec(U), *slacks)
    d = z - z_ref
    W = ca.DM(cftoc.weights)
    phi = ca.dot(d, ca.mtimes(W, d)) + penalty * violation
    return ca.Function("merit", [x0, U, times, p, z_ref], [phi, X])


# Below this Δ no QP step is measurable against the solvers' tolerances (≥ 1e-9).
_MIN_RADIUS = 1e-9
# A predicted decrease below this fraction of the merit is rounding: the QP found no descent.
_PRED_TOL = 1e-12


class TrustRegion:
    """The consistent iteration with an input trust region and a ratio test on :class:`Merit`.

    Each QP is Eq. (16) linearized as ``sqp`` at ``(X̄, Ū)`` (``X̄`` the rollout of ``Ū``) with
    the input box tightened to ``max(u_lower, ū_k − Δ) ≤ u_k ≤ min(u_upper, ū_k + Δ)``. With
    ``m*`` its optimum and ``U*`` its inputs, the ratio ``ρ = (φ(Ū) − φ(U*)) / (φ(Ū) − m*)``
    of actual to predicted decrease decides: ``ρ ≥ accept`` takes ``U*`` (and its rollout);
    otherwise Δ shrinks to ``shrink · ‖U* − Ū‖∞``; ``ρ > expand`` grows Δ to at least
    ``grow · ‖U* − Ū‖∞`` (at most ``max_radius``). An infeasible QP is solved again in the elastic
    mode (with ``mpc.elastic``, for the rest of the step), then with ``Δ = max_radius``, i.e.
    the plain input box; infeasible then, the step is. The step has converged when the QP
    predicts a decrease below ``decrease · φ(Ū)``, or when the convergence policy holds for
    ``‖X* − X̄‖``. A step that entered the elastic mode is infeasible when the last elastic
    QP's box slack and the plan's rollout's box violation both exceed :data:`VERDICT_MARGIN`
    times that QP's accuracy ``max(ε (1 + max |bound|), achieved residual)`` (``ε`` the
    tier's or the profile's tolerance, scaled as the solvers test a row); a step that never
    needed it was solved with the hard box, which no verdict overrides.

    Parameters
    ----------
    config : GlobalizationConfig
        ``radius`` (the first Δ), ``max_radius``, ``accept``, ``expand``, ``shrink``, ``grow``,
        ``decrease`` and ``backtracks`` (``mpc.globalization``).
    elastic : ElasticConfig or None
        The elastic box (``mpc.elastic``); its weight is the merit's penalty (the default
        weight without it), and without it an infeasible QP is not retried elastically.
    """

    name = "trust-region"

    def __init__(self, config: GlobalizationConfig, elastic: ElasticConfig | None) -> None:
        self.config = config
        self.elastic = elastic
        self.penalty = (elastic or ElasticConfig()).weight
        self._merits: dict[int, Merit] = {}

    def merit(self, cftoc: CFTOC) -> Merit:
        """The merit of the CFTOC's plans (built once per CFTOC).

        Parameters
        ----------
        cftoc : CFTOC
            The problem.

        Returns
        -------
        Merit
            With this scheme's penalty.
        """
        if id(cftoc) not in self._merits:
            self._merits[id(cftoc)] = Merit(cftoc, self.penalty)
        return self._merits[id(cftoc)]

    def run(
        self,
        oracle: QPOracle,
        x: np.ndarray,
        Xbar: np.ndarray,
        Ubar: np.ndarray,
        budget: int,
        record_iterates: bool,
    ) -> IterationRun:
        """Iterate one time step (:meth:`IterationScheme.run`).

        Parameters
        ----------
        oracle : QPOracle
            The controller: its CFTOC, configuration and QP solves.
        x : (n,) ndarray
            The measured state ``x(t)``.
        Xbar : (N+1, n) ndarray
            The initial nominal states (the rollout of ``Ubar`` from ``x``).
        Ubar : (N, q) ndarray
            The initial nominal inputs.
        budget : int
            The most QPs the step may solve.
        record_iterates : bool
            Keep the nominal states after each accepted QP in :attr:`IterationRun.iterates`.

        Returns
        -------
        IterationRun
            The plan, its status and one row per QP.
        """
        cfg, conv = self.config, oracle.config.convergence
        cftoc = oracle.cftoc
        system = cftoc.model.system
        merit = self.merit(cftoc)
        lo_box, hi_box, box_scale = _boxes(cftoc)
        start = time.perf_counter()
        Ubar = np.clip(Ubar, lo_box, hi_box)
        phi, Xbar = merit(x, Ubar)
        extra = time.perf_counter() - start
        run = IterationRun(Xbar, Ubar, _no_slacks(cftoc))
        radius, elastic = cfg.radius, False
        slack, residual = 0.0, float("nan")
        for _ in range(budget):
            lower = np.maximum(lo_box, Ubar - radius)
            upper = np.minimum(hi_box, Ubar + radius)
            out = oracle.solve_qp(x, Xbar, Ubar, lower, upper, elastic)
            if not out.solved:
                run.record(out, extra)
                extra = 0.0
                if out.status is QPStatus.INFEASIBLE and self.elastic is not None and not elastic:
                    elastic = True
                    continue
                if out.status is QPStatus.INFEASIBLE and radius < cfg.max_radius:
                    radius = cfg.max_radius
                    continue
                run.fail(out, oracle.solver_name)
                break
            start = time.perf_counter()
            if elastic:
                slack, residual = float(np.max(out.elastic, initial=0.0)), out.residual
            trial, X_trial = merit(x, out.U)
            predicted, actual = phi - out.model_value, phi - trial
            step = float(np.max(np.abs(out.U - Ubar), initial=0.0))
            # ``‖X* − X̄‖`` of a step cut short by Δ is not a distance to convergence, but
            # requiring the step to be inside the trust region doubled the QPs per step on
            # the paper's states for a median cost change of 1e-4 (measured): the policy
            # decides on every step.
            delta = float(np.linalg.norm(out.X - Xbar))
            # Near the plan the Gauss-Newton model keeps asking for steps the merit rejects,
            # so Δ, not the policy, ended most steps: with ``decrease`` 3e-3, 12.8 → 9.8 QPs
            # per cold step on the paper's states, median cost 1.0002× → 1.0007× the NMPC's.
            enough = max(_PRED_TOL * max(1.0, abs(phi)), cfg.decrease * abs(phi))
            done = predicted <= enough or conv.converged(
                delta, float(np.linalg.norm(Xbar)), Xbar.size
            )
            ratio = actual / predicted if predicted > 0 else 0.0
            fraction = 1.0 if ratio >= cfg.accept else 0.0
            # Before a new QP, try shorter steps along this one: the QP's model is convex, so
            # it predicts at least ``α · predicted`` at ``α``; a rollout costs a fraction of a
            # QP.
            alpha = 1.0
            for _ in range(cfg.backtracks if predicted > 0 and fraction == 0.0 else 0):
                alpha *= 0.5
                U_alpha = Ubar + alpha * (out.U - Ubar)
                trial_alpha, X_alpha = merit(x, U_alpha)
                if phi - trial_alpha >= cfg.accept * alpha * predicted:
                    fraction, trial, X_trial = alpha, trial_alpha, X_alpha
                    break
            if predicted > 0 and fraction > 0.0:
                Ubar = out.U if fraction == 1.0 else Ubar + fraction * (out.U - Ubar)
                Xbar, phi, run.omega = X_trial, trial, out.omega
                if record_iterates:
                    run.iterates.append(Xbar.copy())
            if fraction < 1.0:
                radius = cfg.shrink * step if fraction == 0.0 else fraction * step
            elif ratio > cfg.expand:
                radius = min(cfg.max_radius, max(radius, cfg.grow * step))
            run.errors.append(delta)
            run.record(out, extra + time.perf_counter() - start)
            extra = 0.0
            if done:
                run.status = StepStatus.CONVERGED
                break
            if radius < _MIN_RADIUS:
                run.message = f"trust region collapsed (Δ < {_MIN_RADIUS:g}) before convergence"
                break
        run.X, run.U = Xbar, Ubar
        if elastic and run.status.applied:
            worst = float(
                max(
                    np.max(system.x_lower - Xbar[1:], initial=0.0),
                    np.max(Xbar[1:] - system.x_upper, initial=0.0),
                )
            )
            accuracy = max(oracle.tolerance * box_scale, np.nan_to_num(residual))
            bound = VERDICT_MARGIN * accuracy
            if slack > bound and worst > bound:
                run.status = StepStatus.INFEASIBLE
                run.message = (
                    f"the plan's rollout leaves the state box by {worst:.3g}, its QP's elastic "
                    f"slack is {slack:.3g}, both > {bound:.3g} ({VERDICT_MARGIN:g}× the QP's "
                    f"accuracy {accuracy:.3g}): no input keeps the box"
                )
        return run


@functools.lru_cache(maxsize=64)
def _boxes(cftoc: CFTOC) -> tuple[np.ndarray, np.ndarray, float]:
    """The input box ``(N, q)`` twice (lower, upper; read-only) and ``1 + max |finite state
    bound|``, the scale of the solvers' own feasibility test (residual ≤ eps_abs + eps_rel ·
    |row|); every step of a trust region needs them, so they are cached per CFTOC."""
    system, N = cftoc.model.system, cftoc.config.horizon
    lower, upper = np.tile(system.u_lower, (N, 1)), np.tile(system.u_upper, (N, 1))
    lower.flags.writeable = upper.flags.writeable = False
    bounds = np.abs(np.r_[system.x_lower, system.x_upper])
    return lower, upper, 1.0 + float(np.max(bounds[np.isfinite(bounds)], initial=0.0))


def scheme_for(config: MPCConfig) -> IterationScheme:
    """The scheme a configuration asks for (``mpc.globalization``, ``mpc.damping``).

    Parameters
    ----------
    config : MPCConfig
        The MPC configuration.

    Returns
    -------
    IterationScheme
        :class:`TrustRegion` when ``config.scheme`` is ``trust-region``, else
        :class:`FullStep` with ``config.damping``.
    """
    if config.scheme == "trust-region":
        return TrustRegion(config.globalization, config.elastic_box)
    return FullStep(config.damping)
