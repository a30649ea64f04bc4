"""Closed loop on the true nonlinear plant, with safety measured there (not assumed)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from impc_framework import validate
from impc_framework.control.results import StepResult
from impc_framework.errors import SpecError
from impc_framework.model.spec import Spec


class Controller(Protocol):
    """What :func:`simulate` drives: :class:`IterativeMPC` and the NMPC baseline alike."""

    spec: Spec
    method: str

    def step(
        self, x: np.ndarray, t: float = 0.0, parameters: Mapping[str, float] | None = None
    ) -> StepResult:
        """One MPC step from state ``x`` at time ``t``.

        Parameters
        ----------
        x : (n,) ndarray
            The measured state.
        t : float
            Time of the step (s).
        parameters : Mapping of str to float, or None
            Run-time parameters of the spec; the rest keep their defaults.

        Returns
        -------
        StepResult
            The input to apply (NaN unless ``status.applied``) and the step's record.
        """
        ...

    def reset(self) -> None:
        """Forget everything from previous steps: the next step starts a new run."""
        ...

    @property
    def solver_name(self) -> str:
        """The solver's name, as :attr:`StepResult.solver` and the summary show it."""
        ...


@dataclass(frozen=True)
class Trajectory:
    """A closed-loop run of ``T`` applied steps.

    Parameters
    ----------
    states : (T+1, n) ndarray
        The plant's states, ``x_0`` first.
    inputs : (T, q) ndarray
        The inputs applied.
    h : (T+1, n_barriers) ndarray
        The true barrier values ``h(x_t, t)`` at every state.
    results : tuple of StepResult
        One per attempted step (``T``, or ``T + 1`` when a step ended the run).
    status : str
        ``completed``, or the status of the step that ended the run (``solver_error`` for
        an input that is not finite or of the wrong shape).
    method : str
        The controller's ``method`` (``impc``, ``nmpc``, ``acados``).
    solver : str
        The controller's ``solver_name``.
    times : (T+1,) ndarray
        The time of every state (s).
    parameters : (T+1, n_p) ndarray
        The run-time parameters in force at every state.
    """

    states: np.ndarray
    inputs: np.ndarray
    h: np.ndarray
    results: tuple[StepResult, ...]
    status: str
    method: str
    solver: str
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    parameters: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def min_h(self) -> float:
        """Minimum over barriers and time of the true ``h`` (safe iff ≥ 0)."""
        return float(self.h.min()) if self.h.size else float("inf")

    @property
    def infeasible_steps(self) -> list[int]:
        """Time indices whose step did not yield an input."""
        return [t for t, r in enumerate(self.results) if not r.status.applied]

    def distance(self, target: np.ndarray, states: tuple[int, ...] = (), step: int = -1) -> float:
        """Distance of one state of the run to a target, ``‖x_step − target‖``.

        Parameters
        ----------
        target : (n,) ndarray
            The target state.
        states : tuple of int
            The state indices compared (all when empty).
        step : int
            Index into :attr:`states` (default: the final state).

        Returns
        -------
        float
            The Euclidean distance over the selected indices.
        """
        idx = list(states) or list(range(self.states.shape[1]))
        return float(np.linalg.norm(self.states[step, idx] - np.asarray(target)[idx]))


ParameterSource = Mapping[str, float] | Callable[[float, np.ndarray], Mapping[str, float]]


def simulate(
    controller: Controller,
    x0: np.ndarray | None = None,
    steps: int | None = None,
    parameters: ParameterSource | None = None,
) -> Trajectory:
    """Run ``steps`` time steps on the true plant, applying each step's ``u_0``.

    Step ``k`` is taken at time ``t = k·Δt``; the controller is reset first. A step that yields
    no input (infeasible or failed) ends the run with its status; an input with NaN, or of the
    wrong shape, is never applied.

    Parameters
    ----------
    controller : Controller
        :class:`IterativeMPC`, :class:`NMPC`, :class:`AcadosNMPC` or any object of the
        :class:`Controller` protocol.
    x0 : (n,) ndarray or None
        The initial state; ``None``: the spec's ``initial_state``.
    steps : int or None
        Number of steps (≥ 1); ``None``: the spec's ``steps``.
    parameters : Mapping of str to float, or callable, or None
        The spec's run-time parameters: a fixed mapping, or a callable ``(t, x) -> mapping``
        asked at every state (a perception system's estimate, say); missing names keep
        their defaults.

    Returns
    -------
    impc_framework.Trajectory
        States, inputs, true barrier values and every step's result.

    Raises
    ------
    SpecError
        For an invalid ``x0`` or ``steps``, an undeclared parameter name, or a callable that
        returns None; and what the controller's step raises.
    """
    spec = controller.spec
    system = spec.model.system
    world = spec.model.world
    x = validate.state(spec.initial_state if x0 is None else x0, system.n, "x0")
    steps = spec.steps if steps is None else validate.integer(steps, "steps", minimum=1)

    def world_at(t: float, x: np.ndarray) -> np.ndarray:
        given = parameters(t, x.copy()) if callable(parameters) else parameters
        if callable(parameters) and given is None:
            # Silently "the defaults" hid a perception callback that forgot to return.
            raise SpecError(
                "parameters",
                parameters,
                f"returned None at t = {t:g} s; return a mapping ({{}} keeps every default)",
            )
        return world.resolve(given)

    controller.reset()
    states, inputs, results = [x], [], []
    times, values = [0.0], [world_at(0.0, x)]
    status = "completed"
    for k in range(steps):
        t = k * system.dt
        named = dict(zip(world.names, values[-1].tolist(), strict=True))
        result = controller.step(x, t=t, parameters=named)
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
        times.append((k + 1) * system.dt)
        values.append(world_at(times[-1], x))
    X = np.array(states)
    P = np.array(values).reshape(len(states), world.size)
    return Trajectory(
        states=X,
        inputs=np.array(inputs).reshape(-1, system.q),
        h=spec.model.barrier_values(X, np.array(times), P),
        results=tuple(results),
        status=status,
        method=controller.method,
        solver=controller.solver_name,
        times=np.array(times),
        parameters=P,
    )
