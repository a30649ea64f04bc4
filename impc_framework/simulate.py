"""Closed loop on the true nonlinear plant, with safety measured there (not assumed)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from impc_framework import validate
from impc_framework.controller import StepResult
from impc_framework.model.spec import Spec


class Controller(Protocol):
    """What :func:`simulate` drives: :class:`IterativeMPC` and the NMPC baseline alike."""

    spec: Spec
    method: str

    def step(self, x: np.ndarray) -> StepResult: ...

    def reset(self) -> None: ...

    @property
    def solver_name(self) -> str: ...


@dataclass(frozen=True)
class Trajectory:
    """A closed-loop run.

    ``states: (T+1, n)`` on the plant, ``inputs: (T, q)`` applied, ``h: (T+1, n_barriers)`` the
    true barrier values at every state, ``results`` one :class:`StepResult` per attempted
    step. ``status`` is ``completed`` or the status of the step that ended the run.
    """

    states: np.ndarray
    inputs: np.ndarray
    h: np.ndarray
    results: tuple[StepResult, ...]
    status: str
    method: str
    solver: str

    @property
    def min_h(self) -> float:
        """Minimum over barriers and time of the true ``h`` (safe iff ≥ 0)."""
        return float(self.h.min()) if self.h.size else float("inf")

    @property
    def infeasible_steps(self) -> list[int]:
        """Time indices whose step did not yield an input."""
        return [t for t, r in enumerate(self.results) if not r.status.applied]

    def distance(self, target: np.ndarray, states: tuple[int, ...] = ()) -> float:
        """``‖x_T − target‖`` over the selected state indices (all when empty)."""
        idx = list(states) or list(range(self.states.shape[1]))
        return float(np.linalg.norm(self.states[-1, idx] - np.asarray(target)[idx]))


def simulate(
    controller: Controller, x0: np.ndarray | None = None, steps: int | None = None
) -> Trajectory:
    """Run ``steps`` time steps from ``x0`` (defaults: the spec's), applying ``u_0`` each time.

    A step that yields no input (infeasible or failed) ends the run with its status; an input
    with NaN, or of the wrong shape, is never applied.
    """
    spec = controller.spec
    system = spec.model.system
    x = validate.state(spec.initial_state if x0 is None else x0, system.n, "x0")
    steps = spec.steps if steps is None else validate.integer(steps, "steps", minimum=1)
    controller.reset()
    states, inputs, results = [x], [], []
    status = "completed"
    for _ in range(steps):
        result = controller.step(x)
        results.append(result)
        if not result.status.applied:
            status = result.status.value
            break
        u = np.asarray(result.u, dtype=float)
        if u.shape != (system.q,) or not np.all(np.isfinite(u)):
            status = "solver_error"
            break
        x = system.step(x, u)
        states.append(x)
        inputs.append(u)
    X = np.array(states)
    return Trajectory(
        states=X,
        inputs=np.array(inputs).reshape(-1, system.q),
        h=spec.model.barrier_values(X),
        results=tuple(results),
        status=status,
        method=controller.method,
        solver=controller.solver_name,
    )
