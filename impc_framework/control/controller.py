"""Algorithm 1: iterative convex MPC with linearized DHOCBF constraints (iMPC-DHOCBF)."""

from __future__ import annotations

import time
from collections.abc import Mapping
from functools import cached_property
from typing import Any

import numpy as np

from impc_framework import validate
from impc_framework.cftoc.compiled import CompiledCFTOC
from impc_framework.cftoc.problem import CFTOC, cftoc_pair
from impc_framework.config import ACCURACY_TIERS, ElasticConfig
from impc_framework.control.escape import Escape
from impc_framework.control.generated import (
    GeneratedController,
    GeneratedRun,
    GeneratedSettings,
    auto_path,
)
from impc_framework.control.iteration import (
    IterationRun,
    IterationScheme,
    Merit,
    QPOutcome,
    TrustRegion,
    scheme_for,
)
from impc_framework.control.results import (
    StepResult,
    StepStatus,
    Timings,
    project_input,
    shift_guess,
)
from impc_framework.errors import SpecError
from impc_framework.model.finite import check_numbers, moving_numbers
from impc_framework.model.spec import Spec
from impc_framework.model.world import check_time
from impc_framework.solvers import QPSolver, QPStatus, SolverPlugin, get_solver
from impc_framework.solvers.checks import checked
from impc_framework.solvers.protocol import SolverSettings
from impc_framework.validate import MAX_MAGNITUDE

__all__ = ["IterativeMPC"]


_CVXPY_STATUS = {
    "optimal": QPStatus.SOLVED,
    "optimal_inaccurate": QPStatus.SOLVED_INACCURATE,
    "infeasible": QPStatus.INFEASIBLE,
    "infeasible_inaccurate": QPStatus.INFEASIBLE,
    "unbounded": QPStatus.DUAL_INFEASIBLE,
    "unbounded_inaccurate": QPStatus.DUAL_INFEASIBLE,
    "user_limit": QPStatus.MAX_ITERATIONS,
}


class IterativeMPC:
    """iMPC-DHOCBF (Algorithm 1) on a compiled :class:`CFTOC`.

    Parameters
    ----------
    spec : Spec
        Model and MPC configuration (:func:`load_spec`).
    solver : str or SolverPlugin or None
        Plugin name or object; defaults to the spec's solver.
    solver_options : Mapping or None
        Overrides of the plugin's options for the configured accuracy tier (over the spec's
        ``solver.options``).
    record_iterates : bool
        Keep ``X`` of every iteration in :attr:`StepResult.iterates` (for convergence plots).
    iteration : IterationScheme or None
        The iteration scheme (:mod:`impc_framework.control.iteration`); defaults to the one
        the spec's ``mpc.globalization`` and ``mpc.damping`` ask for.

    Raises
    ------
    SolverNotFound
        If no installed plugin provides ``solver``.
    SpecError
        If the plugin refuses an option, or the CFTOC cannot be built for the spec
        (:class:`CFTOC`).
    """

    method = "impc"

    def __init__(
        self,
        spec: Spec,
        solver: str | SolverPlugin | None = None,
        *,
        solver_options: Mapping[str, Any] | None = None,
        record_iterates: bool = False,
        iteration: IterationScheme | None = None,
    ) -> None:
        self.spec = spec
        self.model = spec.model
        path, self.path_note = spec.mpc.path, ""
        if path == "auto":
            path, self.path_note = auto_path(spec, solver, iteration is not None)
        self.config = spec.mpc.with_(path=path)
        #: The path in use (``mpc.path: auto`` resolved).
        self.path = path
        generated = path == "generated"
        if generated:
            # A C solver solves every QP: the one asked for, else the rule's by size.
            asked = getattr(solver, "name", solver)
            gen = GeneratedSettings.of(self.config, self.model.system.q, asked)
            own = spec.solver_options if spec.solver == gen.solver else {}
            options = {**own, **dict(solver_options or {})}
            self._generated_settings = GeneratedSettings.of(
                self.config, self.model.system.q, gen.solver, options
            )
            self.plugin = None
            self.settings = SolverSettings(
                gen.solver, self.config.accuracy, self._generated_settings.options
            )
        else:
            self.plugin = (
                get_solver(solver or spec.solver)
                if not hasattr(solver, "setup")
                else checked(solver)
            )
            # The spec's ``solver.options`` belong to its solver; the argument's override them.
            own = spec.solver_options if self.plugin.name == spec.solver else {}
            self.settings = self.plugin.settings(
                self.config.accuracy, {**own, **dict(solver_options or {})}
            )
        self.record_iterates = record_iterates
        self.scheme = iteration if iteration is not None else scheme_for(self.config)
        start = time.perf_counter()
        # The hard state box, and the elastic mode a scheme may switch to on an infeasible QP.
        if generated:
            # The C holds the CFTOCs: Python builds them only to write the C, or when asked.
            self._generated = GeneratedController(
                self.model,
                self.config,
                spec.reference,
                self._generated_settings,
                lambda: self._cftocs,
                record_iterates,
            )
        else:
            build = CompiledCFTOC if self.config.path == "compiled" else CFTOC
            self._cftocs = cftoc_pair(self.model, self.config, spec.reference, build)
            self.cftoc = self._cftocs[False]
            self._generated = None
        self.compile_time_s = time.perf_counter() - start
        self._solvers: dict[bool, QPSolver] = {}
        self._U_prev: np.ndarray | None = None
        # The world of the current step, and which CFTOCs have been given it: the elastic one
        # only when a step enters the elastic mode (its set-up costs 12 µs a step otherwise).
        self._world_now: tuple[float, np.ndarray | None] = (0.0, None)
        self._timed: set[bool] = {False}
        self.escape = Escape(spec) if self.config.escape is not None else None
        # What every result records of the solve: the solver's options and the path.
        self._recorded = {**self.settings.options, "path": self.path}
        if self.path_note:
            self._recorded["path_note"] = self.path_note
        self._moving_numbers = moving_numbers(self.model, spec.reference)
        self._merit: Merit | None = None

    @cached_property
    def _cftocs(self) -> dict[bool, CFTOC]:
        # The generated path's CFTOCs, built on first use (the Python paths set them).
        return cftoc_pair(self.model, self.config, self.spec.reference)

    @cached_property
    def cftoc(self) -> CFTOC:
        """The CFTOC of the hard state box (Eq. (16))."""
        return self._cftocs[False]

    @property
    def solver_name(self) -> str:
        """Name of the QP solver: the plugin's, or the generated path's DAQP."""
        return self.settings.solver if self.plugin is None else self.plugin.name

    @property
    def tolerance(self) -> float:
        """The QPs' feasibility tolerance: the accuracy tier's, or a profile's as its plugin
        resolves it (profiles belong to shipped plugins)."""
        accuracy = self.config.accuracy
        if self._generated is not None:
            return self._generated_settings.tolerance
        if accuracy in ACCURACY_TIERS:
            return ACCURACY_TIERS[accuracy]
        return float(self.plugin.residual_tolerance(self.settings))

    def reset(self) -> None:
        """Forget the previous solution and what the solvers kept from their solves.

        The next step is the one a new controller would take. A solver that can (PIQP's)
        keeps what depends on the sparsity alone (docs/choices.md, "Reset keeps the
        sparsity"); any other is dropped and set up again.
        """
        self._U_prev = None
        if self.escape is not None:
            self.escape.reset()
        if self._generated is not None:
            self._generated.reset()
        for key, solver in list(self._solvers.items()):
            restart = getattr(solver, "reset", None)
            if restart is None:
                del self._solvers[key]
            else:
                restart()

    def initial_guess(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The first nominal trajectory of a step: ``Ū`` rolled out from ``x``.

        Parameters
        ----------
        x : (n,) ndarray
            The measured state.

        Returns
        -------
        Xbar : (N+1, n) ndarray
            The rollout of ``Ubar`` from ``x`` on the nonlinear model.
        Ubar : (N, q) ndarray
            Zeros at the first step (after :meth:`reset`), else the previous step's inputs
            shifted by one (:func:`shift_guess`).
        """
        N, q = self.config.horizon, self.model.system.q
        U = np.zeros((N, q)) if self._U_prev is None else shift_guess(self._U_prev)
        return self.model.system.rollout(x, U), U

    def solve_qp(
        self,
        x: np.ndarray,
        Xbar: np.ndarray,
        Ubar: np.ndarray,
        lower: np.ndarray | None = None,
        upper: np.ndarray | None = None,
        elastic: bool = False,
    ) -> QPOutcome:
        """Linearize Eq. (16) at ``(Xbar, Ubar)`` from state ``x`` and solve it.

        A QP that is not solved drops its persistent solver: its warm start is not to be
        trusted. A plugin's exception becomes a ``solver_error`` outcome, never a traceback.

        Parameters
        ----------
        x : (n,) ndarray
            The measured state ``x(t)``.
        Xbar : (N+1, n) ndarray
            Nominal states.
        Ubar : (N, q) ndarray
            Nominal inputs.
        lower : (N, q) ndarray or None
            Lower input bounds (a trust region); ``None``: the input box.
        upper : (N, q) ndarray or None
            Upper input bounds, with ``lower``.
        elastic : bool
            Solve with the elastic (L1-penalized) state box instead of the hard one.

        Returns
        -------
        QPOutcome
            The QP's plan, slacks, objective, status and times (NaN plan unless solved).

        Raises
        ------
        SpecError
            If ``elastic`` is asked for without ``mpc.elastic``.
        """
        if elastic not in self._cftocs:
            raise SpecError("mpc.elastic", None, "the elastic mode needs mpc.elastic")
        cftoc = self._cftocs[elastic]
        if elastic not in self._timed:
            cftoc.set_time(*self._world_now)
            self._timed.add(elastic)
        t0 = time.perf_counter()
        cftoc.set_parameters(x, Xbar, Ubar)
        cftoc.set_input_bounds(lower, upper)
        t1 = time.perf_counter()
        solve = self._solve_cvxpy if self.config.path == "cvxpy" else self._solve_fast
        try:
            sol, qp_status, raw, solver_time, n_iter, t_update, residual = solve(elastic)
        except Exception as exc:  # noqa: BLE001 - a third-party plugin's exceptions are its own
            # ValueError is the protocol's refused update; anything else a plugin raises (one
            # not built on the shipped checks) is that solver's failure, never a traceback.
            raw = (
                str(exc)
                if isinstance(exc, ValueError)
                else (f"{self.plugin.name} raised {type(exc).__name__}: {exc}")
            )
            sol, qp_status, solver_time, n_iter, t_update, residual = (
                None,
                QPStatus.SOLVER_ERROR,
                float("nan"),
                0,
                0.0,
                float("nan"),
            )
        t2 = time.perf_counter()
        times = (t1 - t0, t_update, t2 - t1 - t_update, solver_time, t2 - t0)
        if qp_status is not QPStatus.SOLVED or sol is None:
            self._solvers.pop(elastic, None)
            nan = np.full(cftoc.layout.size, np.nan)
            X, U, omega = cftoc.layout.unpack(nan)
            return QPOutcome(X, U, omega, nan[:0], float("nan"), qp_status, raw, n_iter, times)
        X, U, omega = cftoc.unpack(sol)
        value = cftoc.objective_value(sol)
        return QPOutcome(
            X, U, omega, cftoc.elastic_slack(sol), value, qp_status, raw, n_iter, times, residual
        )

    def _solve_fast(
        self, elastic: bool
    ) -> tuple[np.ndarray, QPStatus, str, float, int, float, float]:
        cftoc = self._cftocs[elastic]
        start = time.perf_counter()
        solver = self._solvers.get(elastic)
        if solver is None:
            solver = self._solvers[elastic] = self.plugin.setup(cftoc.qp_data(), self.settings)
        else:
            cftoc.feed(solver)
        t_update = time.perf_counter() - start
        sol = solver.solve()
        residual = float(sol.info.get("primal_residual", np.nan))
        return (
            sol.x,
            sol.status,
            sol.raw_status,
            sol.solve_time_s,
            sol.iterations,
            t_update,
            residual,
        )

    def _solve_cvxpy(
        self, elastic: bool
    ) -> tuple[np.ndarray, QPStatus, str, float, int, float, float]:
        cftoc = self._cftocs[elastic]
        start = time.perf_counter()
        cftoc.push_to_cvxpy()
        t_update = time.perf_counter() - start
        problem = cftoc.problem
        try:
            problem.solve(
                solver=self.plugin.cvxpy_name,
                warm_start=True,
                **self.plugin.cvxpy_options(self.settings),
            )
        except Exception as exc:  # noqa: BLE001 - CVXPY raises SolverError and others alike
            return (
                np.full(cftoc.qp.n_var, np.nan),
                QPStatus.SOLVER_ERROR,
                str(exc),
                float("nan"),
                0,
                t_update,
                float("nan"),
            )
        status = _CVXPY_STATUS.get(problem.status, QPStatus.SOLVER_ERROR)
        iters = problem.solver_stats.num_iters or 0
        sol = cftoc.cvxpy_solution()
        return sol, status, str(problem.status), float("nan"), int(iters), t_update, float("nan")

    def merit(self, x: np.ndarray, U: np.ndarray) -> float:
        """The trust region's merit of a plan at the current step (built once, on first use).

        Parameters
        ----------
        x : (n,) ndarray
            The measured state.
        U : (N, q) ndarray
            The plan's inputs.

        Returns
        -------
        float
            ``φ(U)`` of :class:`~impc_framework.control.iteration.Merit` (with the elastic
            weight of ``mpc.elastic``, or its default, as the penalty).
        """
        if self._generated is not None:
            return self._generated.merit(x, U)
        if self._merit is None:
            if isinstance(self.scheme, TrustRegion):
                self._merit = self.scheme.merit(self.cftoc)
            else:
                weight = (self.config.elastic_box or ElasticConfig()).weight
                self._merit = Merit(self.cftoc, weight)
        return self._merit(x, U)[0]

    def _escape(self, escape: Escape, x: np.ndarray, run: IterationRun) -> tuple[IterationRun, str]:
        """Multi-start from the escape's seeds (:mod:`impc_framework.control.escape`); every
        QP of every seed counts in the step's rows."""
        budget = self.config.convergence.budget(True)
        tried: list[IterationRun] = []

        def solve(U: np.ndarray) -> tuple[IterationRun, float]:
            if self._generated is not None:
                cand = _iteration_run(self._generated.run_from(x, U, budget))
            else:
                X = self.model.system.rollout(x, U)
                cand = self.scheme.run(self, x, X, U, budget, False)
            tried.append(cand)
            return cand, (self.merit(x, cand.U) if cand.status.applied else float("inf"))

        choice = escape.choose(run, self.merit(x, run.U), solve)
        chosen = choice.plan
        rows, qp_iterations = list(run.rows), list(run.qp_iterations)
        for cand in tried:
            rows += cand.rows
            qp_iterations += cand.qp_iterations
        chosen.rows, chosen.qp_iterations = rows, qp_iterations
        return chosen, choice.message

    def step(
        self,
        x: np.ndarray,
        t: float = 0.0,
        parameters: Mapping[str, float] | None = None,
    ) -> StepResult:
        """Run Algorithm 1 from state ``x`` at time ``t`` and return the input to apply.

        Time and parameters only change values of the compiled CFTOC. With ``mpc.escape``, a
        stalled plan is solved again from the escape's seeds
        (:mod:`impc_framework.control.escape`).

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
        x = validate.state(x, self.model.system.n)
        t, params = check_time(t), self.model.world.resolve(parameters)
        # Only what moves with time or the parameters is checked again at a step (the rest
        # was when the spec was loaded), and the state's size; the common case costs one test.
        if self._moving_numbers or not np.abs(x).max(initial=0.0) <= MAX_MAGNITUDE:
            check_numbers(
                self.model,
                self.spec.reference,
                np.vstack([x, x]),
                np.array([t, t + self.config.horizon * self.model.system.dt]),
                params,
                varying_only=True,
            )
        t_start = time.perf_counter()
        conv = self.config.convergence
        first = self._U_prev is None
        native_s = float("nan")
        if self._generated is not None:
            out = self._generated.step(x, t, params)
            run, native_s = _iteration_run(out), out.time_s
        else:
            self.cftoc.set_time(t, params)
            self._world_now, self._timed = (t, params), {False}
            Xbar, Ubar = self.initial_guess(x)
            run = self.scheme.run(self, x, Xbar, Ubar, conv.budget(first), self.record_iterates)
        message = run.message
        if (
            self.escape is not None
            and run.status.applied
            and self.escape.wanted(run.X, run.U, t, params)
        ):
            run, message = self._escape(self.escape, x, run)
            if self._generated is not None:
                self._generated.set_previous(run.U if run.status.applied else None)
        status, Ubar = run.status, run.U
        if status is StepStatus.MAX_ITERATIONS and conv.budget(first) < conv.max_iterations:
            message = message or f"real-time iteration: {conv.qps_per_step} QP(s) per step"
        applied = status.applied
        system = self.model.system
        u, projection = (
            project_input(Ubar[0], system.u_lower, system.u_upper)
            if applied
            else (np.full(system.q, np.nan), 0.0)
        )
        self._U_prev = Ubar if applied else None
        timings = Timings(*(np.array(col) for col in zip(*run.rows, strict=True)))
        return StepResult(
            u=u,
            X=run.X,
            U=Ubar,
            omega=run.omega,
            iterations=len(run.rows),
            status=status,
            qp_status=run.raw,
            solver=self.solver_name,
            timings=timings,
            time_s=time.perf_counter() - t_start,
            native_time_s=native_s,
            qp_iterations=np.array(run.qp_iterations),
            errors=np.array(run.errors),
            message=message,
            settings=self._recorded,
            iterates=tuple(run.iterates),
            input_projection=projection,
        )


def _iteration_run(out: GeneratedRun) -> IterationRun:
    """The C scheme's run as the Python schemes hand theirs back."""
    times = out.timings
    rows = list(
        zip(times.linearize, times.update, times.solve, times.solver, times.total, strict=True)
    )
    return IterationRun(
        out.X,
        out.U,
        out.omega,
        status=out.status,
        raw=out.raw,
        message=out.message,
        rows=rows,
        qp_iterations=out.qp_iterations.tolist(),
        errors=out.errors.tolist(),
        iterates=list(out.iterates),
    )
