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

from impc_framework.controller import StepStatus
from impc_framework.model.spec import Spec
from impc_framework.simulate import Trajectory

# Re-exported: the rule lives below the controllers, which evaluate it on their plans.
from impc_framework.stall import StallTest, input_scale, stalled


@dataclass(frozen=True)
class SolverError:
    """A step whose QP (or NLP) the solver did not solve: ``t``, its status and own message."""

    t: int
    status: str
    message: str


@dataclass(frozen=True)
class RunSummary:
    """Counts of everything a closed loop did wrong, plus what it reached.

    ``unsafe_steps`` are the time indices ``t`` of the plant states with some true
    ``h(x_t) < 0``; ``max_iterations_steps`` the steps that stopped at ``j_max`` (their input
    was applied, as in Algorithm 1); ``infeasible_steps`` the steps the solver declared
    infeasible; ``solver_errors`` every other failed step, with the solver's own message.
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

    @property
    def safe(self) -> bool:
        """No plant state with ``h < 0``."""
        return not self.unsafe_steps

    @property
    def problems(self) -> list[str]:
        """One line per kind of trouble (empty when there is none)."""
        lines = []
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
        for err in self.solver_errors:
            lines.append(f"SOLVER ERROR at t = {err.t}: {err.message or err.status}")
        if self.stalled:
            lines.append(
                f"STALLED: inputs ≈ reference while {self.final_distance:.3g} from the target"
            )
        return lines

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (the ``impc simulate --json`` record's top level)."""
        d = asdict(self)
        d["safe"] = self.safe
        d["problems"] = self.problems
        return d


def _stalled(spec: Spec, traj: Trajectory, test: StallTest, initial: float, final: float) -> bool:
    system = spec.model.system
    scale = input_scale(system.u_lower, system.u_upper)
    return stalled(traj.inputs, spec.mpc.input_ref, scale, initial, final, test)


def summarize_run(spec: Spec, traj: Trajectory, stall: StallTest | None = None) -> RunSummary:
    """Count unsafe, ``j_max``, infeasible, failed and stalled steps of ``traj`` (see above)."""
    stall = stall or StallTest()
    states = spec.mpc.distance_states
    # A reference may move: each distance is to the target of its own time.
    initial = traj.distance(spec.target_at(traj.times[0], traj.parameters[0]), states, step=0)
    final = traj.distance(spec.target_at(traj.times[-1], traj.parameters[-1]), states)
    unsafe = tuple(int(t) for t in np.flatnonzero((traj.h < 0).any(axis=1))) if traj.h.size else ()
    by_status: dict[StepStatus, list[int]] = {s: [] for s in StepStatus}
    for t, result in enumerate(traj.results):
        by_status[result.status].append(t)
    errors = tuple(
        SolverError(t, traj.results[t].qp_status, traj.results[t].message)
        for t in by_status[StepStatus.SOLVER_ERROR]
    )
    iters = [r.iterations for r in traj.results] or [0]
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
    )


def trajectory_record(spec: Spec, traj: Trajectory, summary: RunSummary) -> dict[str, Any]:
    """The JSON record of a closed loop (``impc simulate --json``): the summary's fields, every
    step, the resolved configuration, package versions and machine."""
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
            "time_s": result.time_s,
            "message": result.message,
        }
        for t, result in enumerate(traj.results)
    ]
    return {
        **summary.to_dict(),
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
    """A rich table of the summary, trouble first (what ``impc simulate`` prints)."""
    from rich.table import Table

    table = Table(title=title)
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_row("status", summary.status)
    table.add_row("steps run", str(summary.steps_run))
    verdict = "safe" if summary.safe else f"UNSAFE at {len(summary.unsafe_steps)} step(s)"
    table.add_row("min h on the plant", f"{summary.min_h:.4f}  ({verdict})")
    table.add_row("unsafe steps (h < 0)", _steps(summary.unsafe_steps))
    table.add_row("steps at j_max", _steps(summary.max_iterations_steps))
    table.add_row("infeasible steps", _steps(summary.infeasible_steps))
    table.add_row(
        "solver errors",
        "\n".join(f"t = {e.t}: {e.message or e.status}" for e in summary.solver_errors) or "none",
    )
    table.add_row("stalled", "STALLED" if summary.stalled else "no")
    table.add_row("final state", np.array2string(np.array(summary.final_state), precision=3))
    table.add_row("final distance to target", f"{summary.final_distance:.4f}")
    table.add_row(
        "iterations per step",
        f"mean {summary.mean_iterations:.1f}, max {summary.max_iterations}",
    )
    table.add_row("time per step", f"mean {1e3 * summary.mean_step_time_s:.2f} ms")
    return table
