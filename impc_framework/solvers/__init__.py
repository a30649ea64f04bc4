"""The solver plugin interface, its statuses and the entry-point registry."""

from impc_framework.solvers.protocol import (
    OwnData,
    QPData,
    QPSolution,
    QPSolver,
    QPStatus,
    SolverPlugin,
    SolverSettings,
    nan_solution,
    status_from_table,
)
from impc_framework.solvers.registry import GROUP, describe, get_solver, refresh, solver_names

__all__ = [
    "GROUP",
    "OwnData",
    "QPData",
    "QPSolution",
    "QPSolver",
    "QPStatus",
    "SolverPlugin",
    "SolverSettings",
    "describe",
    "get_solver",
    "nan_solution",
    "refresh",
    "solver_names",
    "status_from_table",
]
