"""Baselines built from the same model: NMPC-DHOCBF on CasADi + IPOPT (the paper's comparison)."""

from impc_framework.baselines.nmpc import INITIAL_GUESSES, IPOPT_DEFAULTS, NMPC, VARIANTS

__all__ = ["INITIAL_GUESSES", "IPOPT_DEFAULTS", "NMPC", "VARIANTS"]
