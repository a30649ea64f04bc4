"""What every controller returns: the outcome of one time step, its status and its timings.

Below both the iterative MPC (:mod:`impc_framework.control.controller`) and the NMPC
baseline, so that neither imports the other to share a result type.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class StepStatus(enum.Enum):
    """Outcome of one time step (all iterations)."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    # The NLP solver asked for stopped without an answer and another solved the step
    # (FATROP's StopAtTinyStep, then IPOPT): an input to apply, counted apart.
    FALLBACK = "fallback"
    INFEASIBLE = "infeasible"
    # A QP the solver (refined, where it can be) solved less accurately than the tier asks:
    # neither a solution to apply nor a claim that none exists.
    INACCURATE = "inaccurate"
    SOLVER_ERROR = "solver_error"

    @property
    def applied(self) -> bool:
        """Whether the step yields an input to apply (j_max reached still does, as in the paper)."""
        return self in (StepStatus.CONVERGED, StepStatus.MAX_ITERATIONS, StepStatus.FALLBACK)


@dataclass(frozen=True)
class Timings:
    """Per-iteration times (s) of one step, measured with ``perf_counter``.

    One entry per QP (iMPC, failed ones included), NLP solve (NMPC; several with the escape or
    the FATROP fallback) or worker step (acados).

    Parameters
    ----------
    linearize : (n_solves,) ndarray
        Jacobians, residuals and barrier half-planes into the parameters (s).
    update : (n_solves,) ndarray
        Parameters → solver data (s).
    solve : (n_solves,) ndarray
        Wall time of the solve call (s).
    solver : (n_solves,) ndarray
        The solver's own reported solve time (s; NaN where it reports none).
    total : (n_solves,) ndarray
        The whole iteration (s; for a globalized iteration, its merit evaluation too).
    """

    linearize: np.ndarray
    update: np.ndarray
    solve: np.ndarray
    solver: np.ndarray
    total: np.ndarray


@dataclass(frozen=True)
class StepResult:
    """One time step of a controller.

    Parameters
    ----------
    u : (q,) ndarray
        The input to apply: ``U[0]`` projected onto the input box (NaN unless
        ``status.applied``).
    X : (N+1, n) ndarray
        The last nominal (planned) states, ``X[0]`` the measured state.
    U : (N, q) ndarray
        The last nominal inputs.
    omega : (n_barriers, m_cbf, N) ndarray
        The plan's DHOCBF slacks (NaN where absent).
    iterations : int
        QPs of the step (iMPC: Algorithm 1's iterations, failed ones included), NLP solver
        iterations summed over its solves (NMPC), or QPs of the SQP (acados).
    status : StepStatus
        The step's outcome.
    qp_status : str
        The solver's own word for the last solve.
    solver : str
        The controller's solver name (QP plugin, NLP solver or acados variant).
    timings : Timings
        Per-iteration times.
    time_s : float
        Wall time of the whole step (s).
    qp_iterations : (n_solves,) ndarray
        The solver's own iteration count of each solve (as :class:`Timings`).
    errors : (n_solved,) ndarray
        ``‖X* − X̄‖`` of each solved QP (iMPC; empty for the NLP baselines).
    message : str
        Why the step ended as it did, when that needs saying (empty otherwise).
    settings : Mapping
        The solver options in force.
    iterates : tuple of (N+1, n) ndarray
        The nominal ``X`` after each accepted QP solution, when the controller records
        iterates (else empty).
    input_projection : float
        How far the plan's first input lay outside the input box, ``max |u − U[0]|``
        (solvers meet bounds only to their tolerance).
    native_time_s : float
        The part of ``time_s`` spent inside generated C (``mpc.path: generated``; NaN
        otherwise).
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
    input_projection: float = 0.0
    native_time_s: float = float("nan")


def project_input(u: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, float]:
    """Project an input onto its box and say how far it moved.

    Parameters
    ----------
    u : (q,) ndarray
        The input.
    lower : (q,) ndarray
        Lower bounds (``-inf`` where unbounded).
    upper : (q,) ndarray
        Upper bounds (``+inf`` where unbounded).

    Returns
    -------
    projected : (q,) ndarray
        ``u`` clipped to ``[lower, upper]``; NaN entries stay NaN.
    moved : float
        ``max |projected − u|`` over the finite entries (0.0 for an input inside the box).
    """
    projected = np.minimum(np.maximum(u, lower), upper)
    moved = np.abs(projected - u)
    return projected, float(np.max(moved, initial=0.0, where=np.isfinite(moved)))


def shift_guess(U: np.ndarray) -> np.ndarray:
    """Drop the applied input and repeat the last one (warm start of the next time step).

    Parameters
    ----------
    U : (N, q) ndarray
        The inputs of the step just taken.

    Returns
    -------
    (N, q) ndarray
        ``u_1..u_{N−1}, u_{N−1}``.
    """
    return np.vstack([U[1:], U[-1:]])
