"""impc_framework: iterative convex MPC with discrete-time high-order control barrier functions.

One folder per layer, each importing only the ones before it::

    model, solvers  →  cftoc  →  control  →  baselines  →  closedloop  →  viz, bench
                    →  reporting  →  cli

``model`` describes a system and its barriers, ``solvers`` what a QP solver plugin is;
``cftoc`` builds Eq. (16) once; ``control`` runs Algorithm 1 on it; ``baselines`` are the
NMPC-DHOCBF controllers on the same model; ``closedloop`` drives any of them on a plant.
This module exports what a user writes; everything else stays importable from its module.
"""

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings

from impc_framework.baselines import NMPC, AcadosNMPC
from impc_framework.closedloop import (
    RunSummary,
    Trajectory,
    make_controller,
    simulate,
    summarize_run,
)
from impc_framework.config import ConvergenceConfig, EscapeConfig, MPCConfig
from impc_framework.control import IterativeMPC, StallTest, StepResult, StepStatus
from impc_framework.errors import ImpcError, LimitError, SolverNotFound, SpecError, StoreError
from impc_framework.model import (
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
)
from impc_framework.solvers import solver_names
from impc_framework.viz import animate_closed_loop, plot_trajectories

__version__ = "0.1.0"

__all__ = [
    "NMPC",
    "AcadosNMPC",
    "Barrier",
    "Circle",
    "ConvergenceConfig",
    "Ellipse",
    "EscapeConfig",
    "Halfspace",
    "ImpcError",
    "IterativeMPC",
    "LimitError",
    "MPCConfig",
    "Model",
    "Polygon",
    "RunSummary",
    "SolverNotFound",
    "Spec",
    "SpecError",
    "StallTest",
    "StepResult",
    "StepStatus",
    "StoreError",
    "System",
    "Trajectory",
    "World",
    "__version__",
    "agents",
    "animate_closed_loop",
    "builtin_specs",
    "load_spec",
    "make_controller",
    "plot_trajectories",
    "simulate",
    "solver_names",
    "summarize_run",
]

# Where the modules of release 0.1 live now; each old path imports (with a
# DeprecationWarning, once) for one more release.
MOVED_MODULES: dict[str, tuple[str, ...]] = {
    "compiled_cftoc": ("cftoc.compiled",),
    "results": ("control.results",),
    "iteration": ("control.iteration",),
    "controller": ("control.controller",),
    "escape": ("control.escape",),
    "stall": ("control.stall",),
    "simulate": ("closedloop.loop",),
    "summary": ("closedloop.summary",),
    "methods": ("closedloop.factory",),
    "plotting": ("viz.plane", "viz.figures"),
    "agent_drawing": ("viz.agents",),
    "animation": ("viz.animation",),
    "report": ("reporting.report",),
    "study": ("reporting.study",),
}

# Names this module exported in release 0.1 that are internals now: where each lives.
MOVED_NAMES: dict[str, str] = {
    "CFTOC": "cftoc",
    "CompiledCFTOC": "cftoc",
    "shift_coefficients": "cftoc",
    "z_coefficients": "cftoc",
    "Timings": "control",
    "AgentLayout": "model",
    "relative_degree": "model",
    "QPStatus": "solvers",
    "get_solver": "solvers",
}


def _deprecated(old: str, new: str) -> None:
    warnings.warn(
        f"{old} moved to {new}; import it from there ({old} goes in the next release)",
        DeprecationWarning,
        stacklevel=3,
    )


class _MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolves the old module paths of :data:`MOVED_MODULES` to the modules that replaced them:
    the very module object where one replaced it, a module forwarding to each where several
    did."""

    def find_spec(self, fullname, path, target=None):  # noqa: ANN001, ANN201 - importlib's API
        prefix, _, old = fullname.rpartition(".")
        if prefix != __name__ or old not in MOVED_MODULES:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec):  # noqa: ANN001, ANN201
        old = spec.name.rpartition(".")[2]
        targets = [importlib.import_module(f"{__name__}.{new}") for new in MOVED_MODULES[old]]
        _deprecated(spec.name, " and ".join(t.__name__ for t in targets))
        if len(targets) == 1:
            return targets[0]
        forward = types.ModuleType(
            spec.name, f"Forwards to {', '.join(t.__name__ for t in targets)}."
        )
        for module in reversed(targets):
            forward.__dict__.update(
                {k: v for k, v in vars(module).items() if not k.startswith("__")}
            )
        return forward

    def exec_module(self, module) -> None:  # noqa: ANN001
        """Nothing to run: :meth:`create_module` returned the module whole."""


class _Package(types.ModuleType):
    """This package's module type: a moved module's old path never replaces a name exported
    here (``impc_framework.simulate``, the function, is also 0.1's module path)."""

    def __setattr__(self, name: str, value: object) -> None:
        # The import system binds every submodule it loads onto its package.
        current = self.__dict__.get(name)
        if name in MOVED_MODULES and current is not None and isinstance(value, types.ModuleType):
            if not isinstance(current, types.ModuleType):
                return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

if not any(isinstance(finder, _MovedModuleFinder) for finder in sys.meta_path):
    sys.meta_path.insert(0, _MovedModuleFinder())


def __getattr__(name: str) -> object:
    if name in MOVED_NAMES:
        home = f"{__name__}.{MOVED_NAMES[name]}"
        _deprecated(f"{__name__}.{name}", f"{home}.{name}")
        value = getattr(importlib.import_module(home), name)
        globals()[name] = value  # warned once: the next access finds it here
        return value
    if name in MOVED_MODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
