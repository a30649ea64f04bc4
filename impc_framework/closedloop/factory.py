"""The controllers a user can pick by name: ``impc`` (Algorithm 1) and ``nmpc`` (the baseline)."""

from __future__ import annotations

from typing import Any

from impc_framework.closedloop.loop import Controller
from impc_framework.errors import SpecError
from impc_framework.model.spec import Spec

METHODS = ("impc", "nmpc")
# Names of the NMPC baseline with its NLP solver, for sweeps: ``nmpc`` is IPOPT, as it always was.
NMPC_METHODS = {"nmpc": "ipopt", "nmpc-ipopt": "ipopt", "nmpc-fatrop": "fatrop"}


def make_controller(
    spec: Spec, method: str = "impc", solver: str | None = None, **options: Any
) -> Controller:
    """A controller for ``spec``: ``impc`` uses a QP solver plugin, ``nmpc`` CasADi + IPOPT.

    ``nmpc`` takes ``nlp_solver="fatrop"`` (or the method name ``nmpc-fatrop``) for FATROP.

    Parameters
    ----------
    spec : Spec
        Model and MPC configuration.
    method : str
        ``impc`` (:class:`IterativeMPC`), or ``nmpc``, ``nmpc-ipopt``, ``nmpc-fatrop``
        (:class:`NMPC`; see :data:`NMPC_METHODS`).
    solver : str or None
        The QP solver plugin of ``impc`` (default: the spec's); not read by ``nmpc``.
    **options
        Keywords of the controller's constructor (``IterativeMPC``'s ``solver_options``,
        ``record_iterates``, ``iteration``; ``NMPC``'s ``variant``, ``nlp_solver``, …).

    Returns
    -------
    Controller
        The controller, built (its problem compiled).

    Raises
    ------
    SpecError
        For an unknown method, or what the controller's constructor raises.
    """
    if method == "impc":
        from impc_framework.control.controller import IterativeMPC

        return IterativeMPC(spec, solver, **options)
    if method in NMPC_METHODS:
        from impc_framework.baselines.nmpc import NMPC

        if method != "nmpc":
            options = {"nlp_solver": NMPC_METHODS[method], **options}
        return NMPC(spec, **options)
    raise SpecError("method", method, f"must be one of {', '.join(('impc', *NMPC_METHODS))}")
