"""The stall rule: far from the target while the inputs are ≈ the reference.

One rule for two readers: :mod:`impc_framework.closedloop.summary` applies it to the inputs a
closed loop applied, and the escape (:mod:`impc_framework.control.escape`) to the inputs a step
*plans*, so that a controller recognises the deadlock the summary would report. It sits below
the controllers and imports nothing of the framework.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StallTest:
    """When a run counts as *stalled*: far from the target while its inputs are ≈ the reference.

    Over the last ``window`` applied steps (fewer if the run is shorter), every input satisfies
    ``|u − u_r| ≤ input_tol · scale`` (``scale`` is the largest magnitude of that input's box,
    1 where the input is unbounded), and the final distance to the target (over
    ``mpc.distance_states``) is at least ``far`` times the initial distance, and at least
    ``far_abs``.

    Parameters
    ----------
    window : int
        Number of last applied (or planned) steps whose inputs are tested.
    input_tol : float
        Tolerance on ``|u − u_r|``, relative to each input's ``scale``.
    far : float
        Least final distance, relative to the initial distance.
    far_abs : float
        Least final distance, absolute (in the units of ``mpc.distance_states``).
    """

    window: int = 10
    input_tol: float = 0.02
    far: float = 0.05
    far_abs: float = 1e-2


def input_scale(u_lower: np.ndarray, u_upper: np.ndarray) -> np.ndarray:
    """The largest magnitude of each input's box, 1 where it is unbounded or zero.

    Parameters
    ----------
    u_lower : (q,) ndarray
        Lower input bounds.
    u_upper : (q,) ndarray
        Upper input bounds.

    Returns
    -------
    scale : (q,) ndarray
        ``max(|u_lower|, |u_upper|)``, or 1.
    """
    bound = np.maximum(np.abs(u_lower), np.abs(u_upper))
    return np.where(np.isfinite(bound) & (bound > 0), bound, 1.0)


def at_rest(inputs: np.ndarray, input_ref: np.ndarray, scale: np.ndarray, test: StallTest) -> bool:
    """Whether the last ``window`` inputs are within ``input_tol · scale`` of the reference.

    Parameters
    ----------
    inputs : (T, q) ndarray
        Inputs, applied or planned, oldest first.
    input_ref : (q,) ndarray
        The input reference ``u_r``.
    scale : (q,) ndarray
        Each input's scale (:func:`input_scale`).
    test : StallTest
        The rule's ``window`` and ``input_tol``.

    Returns
    -------
    bool
        True if every entry of the last ``window`` rows is that close; False for no inputs.
    """
    if len(inputs) == 0:
        return False
    recent = inputs[-test.window :] - input_ref
    return bool(np.all(np.abs(recent) <= test.input_tol * scale))


def far_from_target(initial: float, final: float, test: StallTest) -> bool:
    """Whether the ``final`` distance is at least ``far · initial`` and at least ``far_abs``.

    Parameters
    ----------
    initial : float
        Distance to the target at the start of the run.
    final : float
        Distance to the target at the end (of the run, or of a plan).
    test : StallTest
        The rule's ``far`` and ``far_abs``.

    Returns
    -------
    bool
        True when still far from the target.
    """
    return final >= max(test.far * initial, test.far_abs)


def stalled(
    inputs: np.ndarray,
    input_ref: np.ndarray,
    scale: np.ndarray,
    initial: float,
    final: float,
    test: StallTest,
) -> bool:
    """The rule of :class:`StallTest`: far from the target while the inputs are at rest.

    Parameters
    ----------
    inputs : (T, q) ndarray
        Inputs, oldest first; their last ``window`` rows are tested (:func:`at_rest`).
    input_ref : (q,) ndarray
        The input reference ``u_r``.
    scale : (q,) ndarray
        Each input's scale (:func:`input_scale`).
    initial : float
        Initial distance to the target.
    final : float
        Final distance to the target (:func:`far_from_target`).
    test : StallTest
        The thresholds.

    Returns
    -------
    bool
        True when stalled.
    """
    return far_from_target(initial, final, test) and at_rest(inputs, input_ref, scale, test)
