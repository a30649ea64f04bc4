"""The overhead benchmark: what the framework adds per iteration of Algorithm 1.

For each horizon N and solver plugin, the fast path (persistent solver) and the ``cvxpy``
path of the same spec run the same closed loop in lockstep. :func:`measure` reports per QP
iteration the framework's time, the whole step's, the solver's own and the cvxpy path's,
each the minimum over repeated runs with the first (set-up) step left out; its
:class:`OverheadReport` checks the issue's targets (docs/choices.md, "The overhead
benchmark").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from impc_framework import validate
from impc_framework.control.controller import IterativeMPC
from impc_framework.control.results import StepResult
from impc_framework.errors import SolverNotFound
from impc_framework.model.spec import load_spec
from impc_framework.provenance import machine, now, versions
from impc_framework.solvers import get_solver, solver_names

HORIZONS = (4, 8, 16, 24, 48, 96)

# The targets: framework ≤ 1.3 × solver + 0.1 ms at N = 24; the fast path ≥ 5×
# faster than the cvxpy path for N ≤ 16; per-iteration time at most linear in N from 24 to 96.
TARGET_HORIZON, TARGET_FACTOR, TARGET_SLACK_MS = 24, 1.3, 0.1
TARGET_SPEEDUP, SPEEDUP_MAX_HORIZON = 5.0, 16
GROWTH_FROM, GROWTH_TO = 24, 96


@dataclass(frozen=True)
class OverheadRow:
    """One (horizon, solver) cell; every time in ms per QP iteration.

    Parameters
    ----------
    horizon : int
        Horizon N.
    solver : str
        The solver plugin.
    iterations : int
        QP iterations of the fast path's first run (the first step left out).
    cvxpy_iterations : int
        The same of the cvxpy path.
    framework_ms : float
        Linearize + update + solve wall time (``Timings.total``), the fast path.
    step_ms : float
        The whole time step's wall time over its iterations (adds the rollout of the initial
        guess, unpacking and the convergence test).
    solver_ms : float
        The time the solver itself reports for the QP.
    cvxpy_ms : float
        ``Timings.total`` of the cvxpy path.
    linearize_ms : float
        The fast path's ``Timings.linearize``.
    update_ms : float
        The fast path's ``Timings.update``.
    solve_ms : float
        The fast path's ``Timings.solve``.
    """

    horizon: int
    solver: str
    iterations: int
    cvxpy_iterations: int
    framework_ms: float
    step_ms: float
    solver_ms: float
    cvxpy_ms: float
    linearize_ms: float
    update_ms: float
    solve_ms: float

    @property
    def overhead_ms(self) -> float:
        """``framework − solver``: what the framework adds to the solver's own work."""
        return self.framework_ms - self.solver_ms

    @property
    def framework_over_solver(self) -> float:
        """``framework / solver``: the fast path's time in units of the solver's own."""
        return self.framework_ms / self.solver_ms

    @property
    def cvxpy_over_framework(self) -> float:
        """``cvxpy / framework``: the fast path's speed-up over the cvxpy path."""
        return self.cvxpy_ms / self.framework_ms

    def to_dict(self) -> dict[str, Any]:
        """Give the cell as JSON-ready data.

        Returns
        -------
        dict
            Every field, ``overhead_ms``, ``framework_over_solver`` and
            ``cvxpy_over_framework``.
        """
        return {
            **asdict(self),
            "overhead_ms": self.overhead_ms,
            "framework_over_solver": self.framework_over_solver,
            "cvxpy_over_framework": self.cvxpy_over_framework,
        }


@dataclass(frozen=True)
class OverheadReport:
    """All cells of one run, the settings they ran with, and where they ran.

    Parameters
    ----------
    spec : str
        The spec's name.
    accuracy : str
        The accuracy tier the solvers ran at.
    steps : int
        Closed-loop time steps per run.
    repeats : int
        Runs per cell.
    rows : tuple of OverheadRow
        The cells, horizon by horizon.
    settings : dict
        Per solver, the options it ran with.
    provenance : dict
        ``versions``, ``machine`` and ``created_at``.
    """

    spec: str
    accuracy: str
    steps: int
    repeats: int
    rows: tuple[OverheadRow, ...]
    settings: dict[str, dict[str, Any]]
    provenance: dict[str, Any] = field(default_factory=dict)

    def row(self, horizon: int, solver: str) -> OverheadRow | None:
        """Find the cell of ``horizon`` and ``solver``.

        Parameters
        ----------
        horizon : int
            Horizon N.
        solver : str
            The solver plugin.

        Returns
        -------
        OverheadRow or None
            The cell, ``None`` when it was not measured.
        """
        return next((r for r in self.rows if r.horizon == horizon and r.solver == solver), None)

    def targets(self) -> list[dict[str, Any]]:
        """Check each target per solver: measured value, bound, whether it is met, and context.

        The targets: framework ≤ 1.3 × solver + 0.1 ms at N = 24; the fast path ≥ 5× faster
        than the cvxpy path at every N ≤ 16; the framework's time at most linear in N from 24
        to 96 (growth exponent ≤ 1). A check is left out where its cells were not measured.

        Returns
        -------
        list of dict
            ``target``, ``solver``, ``value``, ``bound``, ``met``, and context: ``overhead_ms``
            for the first target; ``limit`` of a speed-up, what zero framework overhead would
            give (cvxpy / solver); for a growth check the exponents of the solver's time and
            of the overhead (``solver_exponent``, ``overhead_exponent``), to tell which of
            the two grows.
        """
        checks = []
        for solver in dict.fromkeys(r.solver for r in self.rows):
            row = self.row(TARGET_HORIZON, solver)
            if row is not None:
                bound = TARGET_FACTOR * row.solver_ms + TARGET_SLACK_MS
                checks.append(
                    _check(
                        f"framework ≤ {TARGET_FACTOR} × solver + {TARGET_SLACK_MS} ms at "
                        f"N = {TARGET_HORIZON}",
                        solver,
                        row.framework_ms,
                        bound,
                        row.framework_ms <= bound,
                        overhead_ms=row.overhead_ms,
                    )
                )
            for r in self.rows:
                if r.solver == solver and r.horizon <= SPEEDUP_MAX_HORIZON:
                    checks.append(
                        _check(
                            f"cvxpy / fast ≥ {TARGET_SPEEDUP} at N = {r.horizon}",
                            solver,
                            r.cvxpy_over_framework,
                            TARGET_SPEEDUP,
                            r.cvxpy_over_framework >= TARGET_SPEEDUP,
                            limit=r.cvxpy_ms / r.solver_ms,
                        )
                    )
            lo, hi = self.row(GROWTH_FROM, solver), self.row(GROWTH_TO, solver)
            if lo is not None and hi is not None:

                def exponent(a: float, b: float) -> float:
                    return math.log(b / a) / math.log(GROWTH_TO / GROWTH_FROM)

                value = exponent(lo.framework_ms, hi.framework_ms)
                checks.append(
                    _check(
                        f"growth exponent of framework time in N, {GROWTH_FROM}→{GROWTH_TO} ≤ 1",
                        solver,
                        value,
                        1.0,
                        value <= 1.0,
                        solver_exponent=exponent(lo.solver_ms, hi.solver_ms),
                        overhead_exponent=exponent(lo.overhead_ms, hi.overhead_ms),
                    )
                )
        return checks

    def to_dict(self) -> dict[str, Any]:
        """Give the report as JSON-ready data.

        Returns
        -------
        dict
            ``spec``, ``accuracy``, ``steps``, ``repeats``, ``rows`` (:meth:`OverheadRow.to_dict`),
            ``targets`` (:meth:`targets`), ``settings`` and the provenance's keys.
        """
        return {
            "spec": self.spec,
            "accuracy": self.accuracy,
            "steps": self.steps,
            "repeats": self.repeats,
            "rows": [r.to_dict() for r in self.rows],
            "targets": self.targets(),
            "settings": self.settings,
            **self.provenance,
        }

    def lines(self) -> list[str]:
        """Format the rows and the targets as a plain-text table.

        Returns
        -------
        list of str
            A title line, the header, one line per cell, then one line per target.
        """
        head = (
            f"{'N':>3} {'solver':<9} {'iters':>5} {'framework':>9} {'step':>7} {'solver':>7} "
            f"{'cvxpy':>7} {'overhead':>8} {'fw/sol':>6} {'cvx/fw':>6}   "
            f"{'linearize':>9} {'update':>6} {'solve':>6}"
        )
        out = [
            f"{self.spec}, accuracy {self.accuracy}, {self.steps} steps, best of "
            f"{self.repeats}; ms per QP iteration",
            head,
        ]
        for r in self.rows:
            out.append(
                f"{r.horizon:>3} {r.solver:<9} {r.iterations:>5} {r.framework_ms:>9.3f} "
                f"{r.step_ms:>7.3f} {r.solver_ms:>7.3f} {r.cvxpy_ms:>7.3f} "
                f"{r.overhead_ms:>8.3f} {r.framework_over_solver:>6.2f} "
                f"{r.cvxpy_over_framework:>6.1f}   {r.linearize_ms:>9.3f} "
                f"{r.update_ms:>6.3f} {r.solve_ms:>6.3f}"
            )
        out.append("targets:")
        for check in self.targets():
            context = ", ".join(
                f"{k} {v:.3f}"
                for k, v in check.items()
                if k not in ("target", "solver", "value", "bound", "met")
            )
            out.append(
                f"  [{'met' if check['met'] else 'NOT MET'}] {check['solver']:<9} "
                f"{check['target']}: {check['value']:.3f} vs {check['bound']:.3f}"
                + (f"  ({context})" if context else "")
            )
        return out


def _check(
    target: str, solver: str, value: float, bound: float, met: bool, **context: float
) -> dict[str, Any]:
    return {
        "target": target,
        "solver": solver,
        "value": value,
        "bound": bound,
        "met": met,
        **context,
    }


def _lockstep(
    controllers: Sequence[IterativeMPC], x0: np.ndarray, steps: int
) -> list[list[StepResult]]:
    """Closed loops of several controllers, one time step of each in turn."""
    system = controllers[0].spec.model.system
    states = [x0.copy() for _ in controllers]
    results: list[list[StepResult]] = [[] for _ in controllers]
    active = [True] * len(controllers)
    for c in controllers:
        c.reset()
    for _ in range(steps):
        for i, c in enumerate(controllers):
            if not active[i]:
                continue
            result = c.step(states[i])
            results[i].append(result)
            if result.status.applied:
                states[i] = system.step(states[i], result.u)
            else:
                active[i] = False
    return results


def _per_iteration(results: list[StepResult]) -> dict[str, float]:
    """Sums over the steps after the first, divided by their iterations (ms)."""
    kept = results[1:]
    iterations = sum(r.iterations for r in kept)
    if iterations == 0:
        return {"iterations": 0}

    def total(name: str) -> float:
        return 1e3 * float(sum(np.nansum(getattr(r.timings, name)) for r in kept)) / iterations

    return {
        "iterations": iterations,
        "framework_ms": total("total"),
        "solver_ms": total("solver"),
        "linearize_ms": total("linearize"),
        "update_ms": total("update"),
        "solve_ms": total("solve"),
        "step_ms": 1e3 * sum(r.time_s for r in kept) / iterations,
    }


def measure(
    spec: str = "unicycle",
    horizons: Sequence[int] = HORIZONS,
    solvers: Sequence[str] | None = None,
    *,
    steps: int | None = None,
    repeats: int = 3,
    accuracy: str | None = None,
) -> OverheadReport:
    """Run the overhead benchmark: fast and cvxpy paths in lockstep, per horizon and solver.

    A cell whose runs all end before a second step (no iterations left once the first step is
    left out) is not reported.

    Parameters
    ----------
    spec : str
        Spec file or built-in name; the paper's unicycle by default.
    horizons : sequence of int
        Horizons N to measure.
    solvers : sequence of str, optional
        Plugin names; every installed plugin by default.
    steps : int, optional
        Closed-loop time steps per run (the spec's by default).
    repeats : int
        Runs per cell; the minimum of each per-iteration quantity is kept.
    accuracy : str, optional
        Solver accuracy tier (the spec's by default).

    Returns
    -------
    OverheadReport
        The measured cells, the solvers' settings and the provenance.

    Raises
    ------
    SpecError
        For ``repeats`` or ``steps`` not an integer ≥ 1, or a spec or horizon that does not
        load.
    SolverNotFound
        For a named solver that is not installed.
    """
    validate.integer(repeats, "repeats", minimum=1)
    if steps is not None:
        validate.integer(steps, "steps", minimum=1)
    if solvers is None:
        solvers = [n for n in solver_names() if _installed(n)]
    rows, settings = [], {}
    base = load_spec(spec, **({"accuracy": accuracy} if accuracy else {}))
    steps = base.steps if steps is None else steps
    for N in horizons:
        loaded = load_spec(spec, horizon=N, **({"accuracy": accuracy} if accuracy else {}))
        x0 = np.asarray(loaded.initial_state, dtype=float)
        for name in solvers:
            fast = IterativeMPC(loaded.with_mpc(path="fast"), name)
            ref = IterativeMPC(loaded.with_mpc(path="cvxpy"), name)
            settings[name] = dict(fast.settings.options)
            runs = [
                [_per_iteration(r) for r in _lockstep([fast, ref], x0, steps)]
                for _ in range(repeats)
            ]
            fast_runs = [f for f, _ in runs if f["iterations"]]
            ref_runs = [c for _, c in runs if c["iterations"]]
            if not fast_runs or not ref_runs:
                continue
            rows.append(
                OverheadRow(
                    horizon=N,
                    solver=name,
                    iterations=fast_runs[0]["iterations"],
                    cvxpy_iterations=ref_runs[0]["iterations"],
                    framework_ms=_best("framework_ms", fast_runs),
                    step_ms=_best("step_ms", fast_runs),
                    solver_ms=_best("solver_ms", fast_runs),
                    cvxpy_ms=_best("framework_ms", ref_runs),
                    linearize_ms=_best("linearize_ms", fast_runs),
                    update_ms=_best("update_ms", fast_runs),
                    solve_ms=_best("solve_ms", fast_runs),
                )
            )
    return OverheadReport(
        spec=base.name,
        accuracy=base.mpc.accuracy,
        steps=steps,
        repeats=repeats,
        rows=tuple(rows),
        settings=settings,
        provenance={"versions": versions(), "machine": machine(), "created_at": now()},
    )


def _best(key: str, runs: list[dict[str, float]]) -> float:
    return min(run[key] for run in runs)


def _installed(name: str) -> bool:
    try:
        get_solver(name)
    except SolverNotFound:
        return False
    return True
