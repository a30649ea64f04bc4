"""Baselines built from the same model: NMPC-DHOCBF on CasADi + IPOPT or FATROP, and acados."""

from impc_framework.baselines.acados import ACADOS_VARIANTS, AcadosNMPC, acados_problem
from impc_framework.baselines.fatrop import FATROP_DEFAULTS
from impc_framework.baselines.nmpc import (
    INITIAL_GUESSES,
    IPOPT_DEFAULTS,
    NLP_SOLVERS,
    NMPC,
    VARIANTS,
)

__all__ = [
    "ACADOS_VARIANTS",
    "AcadosNMPC",
    "FATROP_DEFAULTS",
    "INITIAL_GUESSES",
    "IPOPT_DEFAULTS",
    "NLP_SOLVERS",
    "NMPC",
    "VARIANTS",
    "acados_problem",
]
