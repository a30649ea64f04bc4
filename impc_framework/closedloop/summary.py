"""What a closed loop did, with every kind of trouble counted: the CLI's table and JSON record.

A run can end "completed" and still be unsafe, stuck at ``j_max`` or stalled in front of an
obstacle; :class:`RunSummary` names each of these with its time steps, so neither the table
nor the JSON hides it. The CLI renders it (:func:`summary_table`); the studies and the docs'
gallery read the same fields.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from impc_framework.closedloop.loop import Trajectory
from impc_framework.config import ACCURACY_TIERS
from impc_framework.control.results import StepStatus

# Re-exported: the rule lives below the controllers, which evaluate it on their plans.
from impc_framework.control.stall import StallTest, input_scale, stalled
from impc_framework.model.spec import Spec


@dataclass(frozen=True)
class SolverError:
    """A step whose QP (or NLP) the solver did not solve.

    Parameters
    ----------
    t : int
        The step's time index.
    status : str
        The solver's own status word (:attr:`StepResult.qp_status`).
    message : str
        The step's message.
    """

    t: int
    status: str
    message: str


@dataclass(frozen=True)
class RunSummary:
    """Counts of everything a closed loop did wrong, plus what it reached.

    Time indices ``t`` count steps (``t·Δt`` s). Distances are over ``mpc.distance_states``,
    each to the target of its own time.

    Parameters
    ----------
    name : str
        The spec's name.
    method : str
        The controller's method.
    solver : str
        The controller's solver name.
    status : str
        The run's status (:attr:`Trajectory.status`).
    steps_run : int
        Steps attempted.
    min_h : float
        Minimum over barriers and time of the true ``h`` (``inf`` without barriers).
    min_h_per_barrier : dict of str to float
        The same per barrier, by name.
    unsafe_steps : tuple of int
        Time indices of the plant states with some true ``h(x_t) < 0``.
    max_iterations_steps : tuple of int
        Steps that stopped at ``j_max`` (their input was applied, as in Algorithm 1).
    infeasible_steps : tuple of int
        Steps the solver declared infeasible.
    inaccurate_steps : tuple of int
        Steps whose QP was solved (and refined) less accurately than the tier asks.
    fallback_steps : tuple of int
        Steps another NLP solver answered (FATROP's StopAtTinyStep solved by IPOPT; applied).
    solver_errors : tuple of SolverError
        Every other failed step, with the solver's own message.
    stalled : bool
        The stall rule (:class:`StallTest`) holds for the applied inputs and the final
        distance.
    initial_distance : float
        Distance of ``x_0`` to the target.
    final_distance : float
        Distance of the final state to the target.
    final_time : float
        Time of the final state (s).
    final_state : tuple of float
        The final state, ``n`` entries.
    total_iterations : int
        :attr:`StepResult.iterations` summed over the steps.
    mean_iterations : float
        Their mean per step.
    max_iterations : int
        Their maximum.
    mean_step_time_s : float
        Mean wall time of a step (s; NaN without steps).
    nonfinite_steps : tuple of int
        Time indices of the plant states where some ``h`` is NaN or ±inf: nothing is known of
        their safety, so they are never counted safe.
    max_input_projection : float
        The largest distance of a plan's first input from the input box (the applied input
        is its projection).
    input_tolerance : float
        What the solvers may leave outside the input box: the tier's tolerance times
        ``max(1, max |input bound|)``; the table shows a projection only above it.
    min_pairwise_distance : float or None
        Least distance between two agents over the run, recomputed from the states (``None``
        for one robot).
    agent_final_distances : tuple of float
        Each agent's final distance to its target (empty for one robot).
    """

    name: str
    method: str
    solver: str
    status: str
    steps_run: int
    min_h: float
    min_h_per_barrier: dict[str, float]
    unsafe_steps: tuple[int, ...]
    max_iterations_steps: tuple[int, ...]
    infeasible_steps: tuple[int, ...]
    inaccurate_steps: tuple[int, ...]
    fallback_steps: tuple[int, ...]
    solver_errors: tuple[SolverError, ...]
    stalled: bool
    initial_distance: float
    final_distance: float
    final_time: float
    final_state: tuple[float, ...]
    total_iterations: int
    mean_iterations: float
    max_iterations: int
    mean_step_time_s: float
    nonfinite_steps: tuple[int, ...] = ()
    max_input_projection: float = 0.0
    # What the solvers may leave outside the input box: the tier's tolerance times
    # ``max(1, max |input bound|)``, as they test a row; the table shows only more than that.
    input_tolerance: float = 0.0
    min_pairwise_distance: float | None = None
    agent_final_distances: tuple[float, ...] = ()

    @property
    def safe(self) -> bool:
        """No plant state with ``h < 0``, and every ``h`` finite."""
        return not self.unsafe_steps and not self.nonfinite_steps

    @property
    def problems(self) -> list[str]:
        """One line per kind of trouble (empty when there is none)."""
        lines = []
        if self.nonfinite_steps:
            lines.append(
                f"NON-FINITE: h is NaN or inf at {len(self.nonfinite_steps)} plant state(s) "
                f"(first t = {self.nonfinite_steps[0]}): their safety is unknown"
            )
        if self.unsafe_steps:
            lines.append(
                f"UNSAFE: {len(self.unsafe_steps)} step(s) with h < 0 on the plant "
                f"(first t = {self.unsafe_steps[0]}, min h {self.min_h:.4g})"
            )
        if self.max_iterations_steps:
            lines.append(
                f"j_max: {len(self.max_iterations_steps)} of {self.steps_run} step(s) stopped "
                f"at the iteration limit (first t = {self.max_iterations_steps[0]})"
            )
        if self.infeasible_steps:
            lines.append(
                f"INFEASIBLE: {len(self.infeasible_steps)} step(s) "
                f"(t = {', '.join(map(str, self.infeasible_steps))})"
            )
        if self.inaccurate_steps:
            lines.append(
                f"INACCURATE: {len(self.inaccurate_steps)} step(s) solved less accurately than "
                f"the tier asks (t = {', '.join(map(str, self.inaccurate_steps))})"
            )
        if self.fallback_steps:
            lines.append(
                f"FALLBACK: {len(self.fallback_steps)} step(s) solved by the fallback NLP solver "
                f"(t = {', '.join(map(str, self.fallback_steps))})"
            )
        for err in self.solver_errors:
            lines.append(f"SOLVER ERROR at t = {err.t}: {err.message or err.status}")
        if self.stalled:
            lines.append(
                f"STALLED: inputs ≈ reference while {self.final_distance:.3g} from the target"
            )
        return lines

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (the ``impc simulate --json`` record's top level).

        Returns
        -------
        dict of str to Any
            Every field, plus ``safe`` and ``problems``.
        """
        d = asdict(self)
        d["safe"] = self.safe
        d["problems"] = self.problems
        return d


def _stalled(spec: Spec, traj: Trajectory, test: StallTest, initial: float, final: float) -> bool:
    system = spec.model.system
    scale = input_scale(system.u_lower, system.u_upper)
    return stalled(traj.inputs, spec.mpc.input_ref, scale, initial, final, test)


def summarize_run(spec: Spec, traj: Trajectory, stall: StallTest | None = None) -> RunSummary:
    """Count unsafe, ``j_max``, infeasible, failed and stalled steps of a closed loop.

    Parameters
    ----------
    spec : Spec
        The spec the run was made from (targets, barriers' names, input box, agents).
    traj : impc_framework.Trajectory
        The run.
    stall : StallTest or None
        The stall rule; ``None``: its defaults.

    Returns
    -------
    RunSummary
        Every count, with the time indices of the steps concerned.
    """
    stall = stall or StallTest()
    states = spec.mpc.distance_states
    # A reference may move: each distance is to the target of its own time.
    initial = traj.distance(spec.target_at(traj.times[0], traj.parameters[0]), states, step=0)
    final = traj.distance(spec.target_at(traj.times[-1], traj.parameters[-1]), states)
    unsafe = tuple(int(t) for t in np.flatnonzero((traj.h < 0).any(axis=1))) if traj.h.size else ()
    nonfinite = tuple(int(t) for t in np.flatnonzero(~np.isfinite(traj.h).all(axis=1)))
    by_status: dict[StepStatus, list[int]] = {s: [] for s in StepStatus}
    for t, result in enumerate(traj.results):
        by_status[result.status].append(t)
    errors = tuple(
        SolverError(t, traj.results[t].qp_status, traj.results[t].message)
        for t in by_status[StepStatus.SOLVER_ERROR]
    )
    iters = [r.iterations for r in traj.results] or [0]
    team = spec.agents
    return RunSummary(
        name=spec.name,
        method=traj.method,
        solver=traj.solver,
        status=traj.status,
        steps_run=len(traj.results),
        min_h=traj.min_h,
        min_h_per_barrier={
            b.name: float(traj.h[:, i].min()) for i, b in enumerate(spec.model.barriers)
        },
        unsafe_steps=unsafe,
        max_iterations_steps=tuple(by_status[StepStatus.MAX_ITERATIONS]),
        infeasible_steps=tuple(by_status[StepStatus.INFEASIBLE]),
        inaccurate_steps=tuple(by_status[StepStatus.INACCURATE]),
        fallback_steps=tuple(by_status[StepStatus.FALLBACK]),
        solver_errors=errors,
        stalled=_stalled(spec, traj, stall, initial, final),
        initial_distance=initial,
        final_distance=final,
        final_time=round(float(traj.times[-1]), 10),
        final_state=tuple(float(v) for v in traj.states[-1]),
        total_iterations=int(sum(iters)),
        mean_iterations=float(np.mean(iters)),
        max_iterations=int(max(iters)),
        mean_step_time_s=float(np.mean([r.time_s for r in traj.results] or [np.nan])),
        nonfinite_steps=nonfinite,
        max_input_projection=max((r.input_projection for r in traj.results), default=0.0),
        input_tolerance=_input_tolerance(spec),
        min_pairwise_distance=None if team is None else team.min_pairwise_distance(traj.states),
        agent_final_distances=()
        if team is None
        else team.final_distances(
            traj.states[-1], spec.target_at(traj.times[-1], traj.parameters[-1])
        ),
    )


def _input_tolerance(spec: Spec) -> float:
    bounds = np.abs(np.r_[spec.model.system.u_lower, spec.model.system.u_upper])
    scale = max(1.0, float(np.max(bounds[np.isfinite(bounds)], initial=0.0)))
    # A profile (paper-osqp, eps 1e-3) counts as the loosest tier.
    tier = ACCURACY_TIERS.get(spec.mpc.accuracy, max(ACCURACY_TIERS.values()))
    return tier * scale


def trajectory_record(spec: Spec, traj: Trajectory, summary: RunSummary) -> dict[str, Any]:
    """The JSON record of a closed loop (``impc simulate --json``).

    Parameters
    ----------
    spec : Spec
        The spec the run was made from.
    traj : impc_framework.Trajectory
        The run.
    summary : RunSummary
        Its summary (:func:`summarize_run`).

    Returns
    -------
    dict of str to Any
        The summary's fields, ``steps`` (one dict per attempted step: ``t``, ``time``, the
        parameters if the spec has any, ``x``, ``u``, ``iterations``, ``status``,
        ``qp_status``, ``input_projection``, ``time_s``, ``message``), ``path`` (the solve
        path in use) and ``path_note`` (why ``auto`` fell back to ``fast``, when it did),
        ``config`` (the resolved spec), ``versions``, ``machine`` and ``created_at``.
    """
    from impc_framework.provenance import machine, now, versions

    dt = spec.model.system.dt
    world = spec.model.world
    steps = [
        {
            "t": t,
            "time": round(t * dt, 10),
            **(
                {"parameters": dict(zip(world.names, traj.parameters[t].tolist(), strict=True))}
                if world.size
                else {}
            ),
            "x": traj.states[t].tolist(),
            "u": result.u.tolist() if result.status.applied else None,
            "iterations": result.iterations,
            "status": result.status.value,
            "qp_status": result.qp_status,
            "input_projection": result.input_projection,
            "time_s": result.time_s,
            "message": result.message,
        }
        for t, result in enumerate(traj.results)
    ]
    recorded = traj.results[0].settings if traj.results else {}
    return {
        **summary.to_dict(),
        # The path the controller took (``mpc.path: auto`` resolved), and why when it fell back.
        **{key: recorded[key] for key in ("path", "path_note") if key in recorded},
        "steps": steps,
        "config": spec.resolved(),
        "versions": versions(),
        "machine": machine(),
        "created_at": now(),
    }


def _steps(ts: tuple[int, ...]) -> str:
    if not ts:
        return "none"
    shown = ", ".join(map(str, ts[:8])) + (", …" if len(ts) > 8 else "")
    return f"{len(ts)} (t = {shown})"


def summary_table(summary: RunSummary, title: str):
    """A rich table of the summary, trouble first (what ``impc simulate`` prints).

    Parameters
    ----------
    summary : RunSummary
        The summary.
    title : str
        The table's title.

    Returns
    -------
    rich.table.Table
        Two columns, ``quantity`` and ``value``.
    """
    from rich.table import Table

    table = Table(title=title)
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_row("status", summary.status)
    table.add_row("steps run", str(summary.steps_run))
    verdict = (
        f"NON-FINITE at {len(summary.nonfinite_steps)} step(s)"
        if summary.nonfinite_steps
        else "safe"
        if summary.safe
        else f"UNSAFE at {len(summary.unsafe_steps)} step(s)"
    )
    table.add_row("min h on the plant", f"{summary.min_h:.4f}  ({verdict})")
    table.add_row("unsafe steps (h < 0)", _steps(summary.unsafe_steps))
    table.add_row("steps at j_max", _steps(summary.max_iterations_steps))
    table.add_row("infeasible steps", _steps(summary.infeasible_steps))
    if summary.inaccurate_steps:
        table.add_row("inaccurate steps", _steps(summary.inaccurate_steps))
    if summary.fallback_steps:
        table.add_row("fallback steps", _steps(summary.fallback_steps))
    table.add_row(
        "solver errors",
        "\n".join(f"t = {e.t}: {e.message or e.status}" for e in summary.solver_errors) or "none",
    )
    table.add_row("stalled", "STALLED" if summary.stalled else "no")
    if summary.max_input_projection > summary.input_tolerance:
        table.add_row("input projected onto box", f"by at most {summary.max_input_projection:.3g}")
    table.add_row("final state", np.array2string(np.array(summary.final_state), precision=3))
    table.add_row("final distance to target", f"{summary.final_distance:.4f}")
    if summary.min_pairwise_distance is not None:
        table.add_row("min distance between agents", f"{summary.min_pairwise_distance:.4f}")
        table.add_row(
            "each agent's final distance",
            ", ".join(f"{d:.3f}" for d in summary.agent_final_distances),
        )
    table.add_row(
        "iterations per step",
        f"mean {summary.mean_iterations:.1f}, max {summary.max_iterations}",
    )
    table.add_row("time per step", f"mean {1e3 * summary.mean_step_time_s:.2f} ms")
    return table
