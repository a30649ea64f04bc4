"""impc_framework: iterative convex MPC with discrete-time high-order control barrier functions.

Flow: model → cftoc → controller → simulate → bench/report.
"""

from impc_framework.baselines import NMPC, AcadosNMPC
from impc_framework.cftoc import CFTOC, shift_coefficients, z_coefficients
from impc_framework.compiled_cftoc import CompiledCFTOC
from impc_framework.config import ConvergenceConfig, EscapeConfig, MPCConfig
from impc_framework.controller import IterativeMPC, StepResult, StepStatus, Timings
from impc_framework.errors import SolverNotFound, SpecError
from impc_framework.model import (
    AgentLayout,
    Barrier,
    Circle,
    Ellipse,
    Halfspace,
    Model,
    Polygon,
    Spec,
    System,
    World,
    agents,
    builtin_specs,
    load_spec,
    relative_degree,
)
from impc_framework.simulate import Trajectory, simulate
from impc_framework.solvers import QPStatus, get_solver, solver_names

__version__ = "0.1.0"

__all__ = [
    "CFTOC",
    "CompiledCFTOC",
    "AcadosNMPC",
    "AgentLayout",
    "Barrier",
    "Circle",
    "ConvergenceConfig",
    "Ellipse",
    "EscapeConfig",
    "Halfspace",
    "IterativeMPC",
    "MPCConfig",
    "Model",
    "NMPC",
    "Polygon",
    "QPStatus",
    "SolverNotFound",
    "Spec",
    "SpecError",
    "StepResult",
    "StepStatus",
    "System",
    "Timings",
    "Trajectory",
    "World",
    "__version__",
    "agents",
    "builtin_specs",
    "get_solver",
    "load_spec",
    "relative_degree",
    "shift_coefficients",
    "simulate",
    "solver_names",
    "z_coefficients",
]
