"""Numbers that stay numbers: ``h``, its gradient, the dynamics' Jacobians and the references
finite and of bounded size where the controller will evaluate them.

Finite inputs can still overflow. A circle centred at ``1.0e200`` squares to ``h = inf``: every
step "converged" with ``u = 0`` and the summary said "inf (safe)"; a centre from ``1e100`` to
``1e154`` gave QP data the solvers squared into ``inf`` ("non-finite QP data: l[21] = nan").
A barrier undefined at the initial state (``sqrt(x) + 1`` at ``x = −3``) was NaN, which no
comparison calls negative. Every number of a spec or a caller that reaches the QP goes through
the functions checked here, so evaluating them at the points the controller will use (the
initial state and a rollout over the horizon when a spec is loaded; the state and the horizon's
last time at each step) finds the offending field before any work.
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
    """Raise :class:`SpecError` naming the field when ``h``, ``∂h/∂x``, the references or the
    dynamics' Jacobians are NaN, ±inf or beyond ±:data:`MAX_MAGNITUDE` at the states
    ``X: (K, n)``, times ``times: (K,)`` (s) and parameters ``params: (n_p,)``.

    ``U: (K, q)`` are the inputs at which the dynamics are checked (``None``: not checked).
    ``varying_only`` checks only the barriers and references that depend on time or the
    parameters (a controller's step: the rest were checked when the spec was loaded, and the
    QP data check sees them at every state).
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    times = np.asarray(times, dtype=float)
    shown = f" with parameters {params.tolist()}" if params.size else ""
    bad = _bad(X)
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
    """:func:`check_numbers` at ``x0`` and along the rollout of the input reference over
    ``horizon`` steps from ``t = 0`` with the parameters' defaults (a spec being loaded)."""
    system, world = model.system, model.world
    times = system.dt * np.arange(horizon + 1)
    _, input_ref = reference.evaluate(times, world.defaults)
    # The input reference first: the rollout below is only as finite as it is.
    check_numbers(model, reference, np.asarray(x0)[None, :], times[:1], world.defaults)
    with np.errstate(all="ignore"):
        X = system.rollout(x0, input_ref[:-1])
    check_numbers(model, reference, X, times, world.defaults, input_ref)
