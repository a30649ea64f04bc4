"""The controllers a user can pick by name: ``impc`` (Algorithm 1) and ``nmpc`` (the baseline)."""

from __future__ import annotations

from typing import Any

from impc_framework.errors import SpecError
from impc_framework.model.spec import Spec
from impc_framework.simulate import Controller

METHODS = ("impc", "nmpc")


def make_controller(
    spec: Spec, method: str = "impc", solver: str | None = None, **options: Any
) -> Controller:
    """A controller for ``spec``: ``impc`` uses a QP solver plugin, ``nmpc`` CasADi + IPOPT."""
    if method == "impc":
        from impc_framework.controller import IterativeMPC

        return IterativeMPC(spec, solver, **options)
    if method == "nmpc":
        from impc_framework.baselines.nmpc import NMPC

        return NMPC(spec, **options)
    raise SpecError("method", method, f"must be one of {', '.join(METHODS)}")
