"""What a system is: dynamics, barriers, spec files. Knows nothing of CVXPY."""

from impc_framework.model.barriers import (
    Barrier,
    Circle,
    Ellipse,
    Halfspace,
    Model,
    Polygon,
    relative_degree,
)
from impc_framework.model.expressions import FUNCTIONS, parse_expression
from impc_framework.model.multi_agent import AgentLayout
from impc_framework.model.spec import Spec, builtin_specs, load_spec
from impc_framework.model.system import System
from impc_framework.model.team import agents
from impc_framework.model.world import Reference, World

__all__ = [
    "FUNCTIONS",
    "AgentLayout",
    "Barrier",
    "Circle",
    "Ellipse",
    "Halfspace",
    "Model",
    "Polygon",
    "Reference",
    "Spec",
    "System",
    "World",
    "agents",
    "builtin_specs",
    "load_spec",
    "parse_expression",
    "relative_degree",
]
