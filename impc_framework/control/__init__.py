"""Algorithm 1: the iteration schemes, the controller around them and what a step returns."""

from impc_framework.control.controller import IterativeMPC
from impc_framework.control.escape import Escape, EscapeChoice, seed_inputs
from impc_framework.control.iteration import (
    FullStep,
    IterationRun,
    IterationScheme,
    Merit,
    QPOracle,
    QPOutcome,
    TrustRegion,
    scheme_for,
)
from impc_framework.control.results import (
    StepResult,
    StepStatus,
    Timings,
    project_input,
    shift_guess,
)
from impc_framework.control.stall import StallTest

__all__ = [
    "Escape",
    "EscapeChoice",
    "FullStep",
    "IterationRun",
    "IterationScheme",
    "IterativeMPC",
    "Merit",
    "QPOracle",
    "QPOutcome",
    "StallTest",
    "StepResult",
    "StepStatus",
    "Timings",
    "TrustRegion",
    "project_input",
    "scheme_for",
    "seed_inputs",
    "shift_guess",
]
