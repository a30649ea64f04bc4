"""Solver plugins for impc_framework: one file per solver, registered by entry points."""
