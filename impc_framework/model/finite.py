"""Numbers that stay numbers: ``h``, its gradient, the dynamics' Jacobians and the references.

:func:`check_numbers` evaluates them where the controller will (the initial state and a rollout
over the horizon when a spec is loaded, :func:`check_spec_numbers`; the state and the horizon's
last time at each step) and names the offending field when one is NaN, ±inf or beyond
±:data:`~impc_framework.validate.MAX_MAGNITUDE`, before any work (docs/choices.md, "Finite
numbers").
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from impc_framework.errors import SpecError
from impc_framework.validate import MAX_MAGNITUDE

if TYPE_CHECKING:
    from impc_framework.model.barriers import Model
    from impc_framework.model.world import Reference


def _bad(values: np.ndarray) -> np.ndarray:
    """Rows of ``values: (K, …)`` with an entry NaN, ±inf or larger than :data:`MAX_MAGNITUDE`."""
    values = np.asarray(values, dtype=float).reshape(len(values), -1)
    with np.errstate(invalid="ignore"):
        return ~(np.abs(values) <= MAX_MAGNITUDE).all(axis=1)


def _where(times: np.ndarray, X: np.ndarray, k: int) -> str:
    return f"at t = {times[k]:g} s, x = {np.array2string(X[k], precision=4)}"


def moving_numbers(model: Model, reference: Reference) -> bool:
    """Whether :func:`check_numbers` with ``varying_only`` checks anything but the states.

    That is a barrier (other than a shape) or a reference that depends on time or the
    parameters.

    Parameters
    ----------
    model : Model
    reference : Reference

    Returns
    -------
    bool
    """
    moving = any(b.time_varying and not hasattr(b, "geometry_varies") for b in model.barriers)
    return moving or bool(reference.varies)


def check_numbers(
    model: Model,
    reference: Reference,
    X: np.ndarray,
    times: np.ndarray,
    params: np.ndarray,
    U: np.ndarray | None = None,
    *,
    varying_only: bool = False,
) -> None:
    """Raise :class:`SpecError` naming the field when a number the QP will use is not finite.

    Checked, in this order: the states themselves, the dynamics' Jacobians, each barrier's
    ``h``, ``∂h/∂x`` and linearization offset (Eq. (19)), and the references; "not finite"
    means NaN, ±inf or beyond ±:data:`~impc_framework.validate.MAX_MAGNITUDE`.

    Parameters
    ----------
    model : Model
        The model whose barriers and dynamics are evaluated.
    reference : Reference
        The target and input reference.
    X : (K, n) ndarray
        The states (a single ``(n,)`` state is taken as ``K = 1``).
    times : (K,) ndarray
        The time of each state, in s.
    params : (n_p,) ndarray
        The world's parameter values; they reach only the barriers of ``model.world``.
    U : (K, q) ndarray or None, optional
        The inputs at which the dynamics' Jacobians are checked, at ``X[:len(U)]``; ``None``
        does not check them.
    varying_only : bool, optional
        Check only the expression barriers and references that depend on time or the
        parameters, with each barrier's ``h`` taken from its linearization (a controller's
        step: the rest were checked when the spec was loaded, and the QP data check sees them
        at every state). Shapes are skipped: their geometry is checked wherever it is
        evaluated.

    Raises
    ------
    SpecError
        Field ``system.dynamics`` (a state or a Jacobian), ``barriers[i]`` or ``mpc.target`` /
        ``mpc.input_ref``, with the time and state where it first fails.
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    times = np.asarray(times, dtype=float)
    shown = f" with parameters {params.tolist()}" if params.size else ""
    # A controller's step checks this for every step: the scalar test first (it passes).
    bad = np.zeros(len(X), dtype=bool) if np.abs(X).max(initial=0.0) <= MAX_MAGNITUDE else _bad(X)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise SpecError(
            "system.dynamics",
            X[k].tolist(),
            f"the predicted state at t = {times[k]:g} s is not finite or beyond "
            f"±{MAX_MAGNITUDE:g}: a number in the dynamics or system.dt is too large",
        )
    if U is not None:
        # The Jacobians' structural nonzeros at every (x_k, u_k), in one mapped call.
        _, a_nz, b_nz = model.system.linearization.map(len(U))(X[: len(U)].T, U.T)
        bad = _bad(np.vstack([np.asarray(a_nz), np.asarray(b_nz)]).T)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            A, B = model.system.jacobians(X[k], U[k])
            raise SpecError(
                "system.dynamics",
                {"A": A.tolist(), "B": B.tolist()},
                f"their Jacobians {_where(times, X, k)} are not finite or beyond "
                f"±{MAX_MAGNITUDE:g}: a number in the dynamics is too large",
            )
    for i, barrier in enumerate(model.barriers):
        # A step checks only what moves, and not a shape: its geometry is checked wherever it
        # is evaluated (Shape.geometry), the step's linearization included.
        if varying_only and (not barrier.time_varying or hasattr(barrier, "geometry_varies")):
            continue
        own = params if barrier.world is model.world else None
        # inf − inf in an offset is NaN, reported below, not a RuntimeWarning on stderr.
        with np.errstate(all="ignore"):
            G, e = barrier.linearize(X, times, own)
            # A Taylor row's offset and gradient give h at its own point (one call, not two).
            h = (
                e + np.einsum("kl,kl->k", G, X[:, barrier.index])
                if varying_only
                else barrier.values(X, times, own)
            )
        bad = _bad(np.column_stack([h, e, G]))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise SpecError(
                f"barriers[{i}]",
                float(h[k]),
                f"h of barrier {barrier.name!r} or its linearization is not finite or beyond "
                f"±{MAX_MAGNITUDE:g} {_where(times, X, k)}{shown}: a number in the barrier or "
                "a parameter it uses is too large, or h is undefined there",
            )
    if varying_only and not reference.varies:
        return
    target, input_ref = reference.evaluate(times, params)
    for field, values in (("mpc.target", target), ("mpc.input_ref", input_ref)):
        bad = _bad(values)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise SpecError(
                field,
                values[k].tolist(),
                f"is not finite or beyond ±{MAX_MAGNITUDE:g} at t = {times[k]:g} s{shown}",
            )


def check_spec_numbers(model: Model, reference: Reference, x0: np.ndarray, horizon: int) -> None:
    """:func:`check_numbers` at ``x0`` and along the input reference's rollout (a spec loading).

    The rollout applies the input reference over ``horizon`` steps from ``t = 0``, with the
    world's default parameters; ``x0`` alone is checked first, the rollout being only as
    finite as the input reference is.

    Parameters
    ----------
    model : Model
        The model being loaded.
    reference : Reference
        Its target and input reference.
    x0 : (n,) ndarray
        The initial state.
    horizon : int
        The horizon ``N``; the rollout has ``N + 1`` states.

    Raises
    ------
    SpecError
        As :func:`check_numbers`, naming the field.
    """
    system, world = model.system, model.world
    times = system.dt * np.arange(horizon + 1)
    _, input_ref = reference.evaluate(times, world.defaults)
    # The input reference first: the rollout below is only as finite as it is.
    check_numbers(model, reference, np.asarray(x0)[None, :], times[:1], world.defaults)
    with np.errstate(all="ignore"):
        X = system.rollout(x0, input_ref[:-1])
    check_numbers(model, reference, X, times, world.defaults, input_ref)
