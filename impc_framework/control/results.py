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
    """Per-iteration times (s), each of shape ``(iterations,)``, measured with ``perf_counter``.

    ``linearize``: Jacobians, residuals and barrier half-planes into the parameters;
    ``update``: parameters → solver data; ``solve``: wall time of the solve call;
    ``solver``: the solver's own reported solve time (NaN where it reports none);
    ``total``: the whole iteration (for a globalized iteration, its merit evaluation too).
    """

    linearize: np.ndarray
    update: np.ndarray
    solve: np.ndarray
    solver: np.ndarray
    total: np.ndarray


@dataclass(frozen=True)
class StepResult:
    """One time step of a controller.

    ``u: (q,)`` the input to apply (NaN unless ``status.applied``); ``X: (N+1, n)``,
    ``U: (N, q)`` the last nominal trajectory; ``omega: (n_barriers, m_cbf, N)`` slacks
    (NaN where absent); ``time_s`` the wall time of the whole step; ``input_projection`` how
    far the plan's first input lay outside the input box, ``max |u − U[0]|`` (``u`` is its
    projection onto the box: solvers meet bounds only to their tolerance); ``native_time_s``
    the part of ``time_s`` spent inside generated C (``mpc.path: generated``; NaN otherwise).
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
    """``(u projected onto [lower, upper], max |projected − u|)`` for ``u, lower, upper: (q,)``
    (0.0 for an input inside the box; NaN entries stay NaN)."""
    projected = np.minimum(np.maximum(u, lower), upper)
    moved = np.abs(projected - u)
    return projected, float(np.max(moved, initial=0.0, where=np.isfinite(moved)))


def shift_guess(U: np.ndarray) -> np.ndarray:
    """Drop the applied input and repeat the last one (warm start of the next time step)."""
    return np.vstack([U[1:], U[-1:]])
