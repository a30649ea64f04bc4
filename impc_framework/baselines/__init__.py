"""Baselines built from the same model: NMPC-DHOCBF on CasADi + IPOPT or FATROP."""

from impc_framework.baselines.fatrop import FATROP_DEFAULTS
from impc_framework.baselines.nmpc import (
    INITIAL_GUESSES,
    IPOPT_DEFAULTS,
    NLP_SOLVERS,
    NMPC,
    VARIANTS,
)

__all__ = [
    "FATROP_DEFAULTS",
    "INITIAL_GUESSES",
    "IPOPT_DEFAULTS",
    "NLP_SOLVERS",
    "NMPC",
    "VARIANTS",
]
