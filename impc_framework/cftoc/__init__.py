"""What one iteration solves: the linearized CFTOC of Eq. (16), built once, fed each iteration."""

from impc_framework.cftoc.compiled import CompiledCFTOC
from impc_framework.cftoc.parametric import ParametricQP
from impc_framework.cftoc.problem import (
    CFTOC,
    Layout,
    cftoc_pair,
    order_rows,
    shift_coefficients,
    z_coefficients,
)

__all__ = [
    "CFTOC",
    "CompiledCFTOC",
    "Layout",
    "ParametricQP",
    "cftoc_pair",
    "order_rows",
    "shift_coefficients",
    "z_coefficients",
]
