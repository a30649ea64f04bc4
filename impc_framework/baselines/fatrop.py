"""FATROP through CasADi: pinned options, the status table, an option check; JIT options.

FATROP (Vanroye et al.) is an interior-point method like IPOPT whose linear algebra is a
Riccati recursion over the stages of an optimal control problem, so it needs the NLP in the
stage-wise form of :mod:`~impc_framework.baselines.stagewise`. Its options mirror IPOPT's where
they decide the answer (tolerances, iteration cap); the rest are Fatrop's own defaults. Fatrop
is built into CasADi (Fatrop 1.1.8 in CasADi 3.8.2), so the CasADi version every run records
(``provenance.versions``) fixes it.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from impc_framework.control.results import StepStatus

# Tolerances and iteration cap equal to IPOPT_DEFAULTS'; output off, timing recorded.
FATROP_DEFAULTS: dict[str, Any] = {
    "structure_detection": "auto",
    "print_time": False,
    "record_time": True,
    "error_on_fail": False,
    "fatrop.print_level": 0,
    "fatrop.tol": 1e-8,
    "fatrop.constr_viol_tol": 1e-4,
    "fatrop.max_iter": 3000,
}

# Fatrop's IpSolverReturnFlag, in its order (CasADi reports the integer in stats["fatrop"]).
FATROP_FLAGS = (
    "Success",
    "MaxIterExceeded",
    "StopAtTinyStep",
    "StopAtAcceptablePoint",
    "LocalInfeasibility",
    "FeasiblePointFound",
    "DivergingIterates",
    "ErrorInStepComputation",
    "InvalidOption",
    "InternalError",
    "Unknown",
)
# Flags after which the NMPC solves the step again with IPOPT (``NMPC.step``): FATROP stopped
# on a tiny step with no answer on the three double integrators of examples/ at t = 1, warm
# from its own solution of t = 0, under every option or initialization tried (mu_init,
# bound_push, tol_acceptable, a zero guess), and then reported a local infeasibility (an
# interior point method's local statement, not a certificate) where IPOPT solves the step.
FALLBACK_FLAGS = ("StopAtTinyStep", "LocalInfeasibility")
_STATUS = {
    "Success": StepStatus.CONVERGED,
    "StopAtAcceptablePoint": StepStatus.CONVERGED,
    "LocalInfeasibility": StepStatus.INFEASIBLE,
    "MaxIterExceeded": StepStatus.MAX_ITERATIONS,
}


def fatrop_outcome(stats: Mapping[str, Any]) -> tuple[str, StepStatus, float]:
    """FATROP's outcome of a solve, read from CasADi's solver statistics.

    Parameters
    ----------
    stats : Mapping
        ``nlpsol.stats()`` after a FATROP solve (``stats["fatrop"]["return_flag"]`` and
        ``["time_total"]``).

    Returns
    -------
    raw : str
        The return flag by name (:data:`FATROP_FLAGS`), or ``flag <int>`` if out of range.
    status : StepStatus
        Its status; unknown flags → solver_error.
    time_s : float
        FATROP's own total time (s; NaN when not reported).
    """
    own = stats.get("fatrop", {})
    flag = int(own.get("return_flag", len(FATROP_FLAGS) - 1))
    raw = FATROP_FLAGS[flag] if 0 <= flag < len(FATROP_FLAGS) else f"flag {flag}"
    return raw, _STATUS.get(raw, StepStatus.SOLVER_ERROR), float(own.get("time_total", np.nan))


def check_fatrop_options(options: Mapping[str, Any]) -> None:
    """Check ``options``' ``fatrop.*`` entries on a one-stage problem.

    FATROP reads its options only when a solve starts, so an unknown name would otherwise
    surface as a failed first step; a one-stage problem with the same options finds it at build.

    Parameters
    ----------
    options : Mapping
        CasADi ``nlpsol`` options; only the ``fatrop.*`` entries are tried.

    Raises
    ------
    RuntimeError
        If FATROP rejects one of them (CasADi's error).
    """
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    x1 = ca.SX.sym("x1")
    own = {k: v for k, v in options.items() if k.startswith("fatrop.")}
    probe = ca.nlpsol(
        "fatrop_options",
        "fatrop",
        {"x": ca.vertcat(x, u, x1), "f": x**2 + u**2 + x1**2, "g": ca.vertcat(x1 - x - u, x)},
        {
            "structure_detection": "auto",
            "equality": [True, True],
            "print_time": False,
            "error_on_fail": False,
            **own,
            "fatrop.print_level": 0,
        },
    )
    probe(x0=0.0, lbg=[0.0, 1.0], ubg=[0.0, 1.0])


# JIT: the NLP's functions are generated as C and compiled by the shell compiler at build time.
JIT_OPTIONS: dict[str, Any] = {
    "jit": True,
    "compiler": "shell",
    "jit_options": {"flags": ["-O2"], "verbose": False},
}


@contextmanager
def jit_build(options: Mapping[str, Any]) -> Iterator[dict[str, Any]]:
    """``options`` with JIT's files in a private temporary directory, removed on exit.

    For either NLP solver. CasADi's ``nlpsol`` writes the generated source to the working
    directory whatever its ``directory`` option says (only an empty placeholder of the same
    name goes there), so the source of each placeholder is removed from the working directory
    too. The compiled library is loaded when the solver is built, so nothing is needed after.

    Parameters
    ----------
    options : Mapping
        CasADi ``nlpsol`` options with JIT on (:data:`JIT_OPTIONS`).

    Yields
    ------
    dict of str to Any
        ``options`` with ``jit_cleanup`` off and ``jit_options.directory`` the temporary
        directory; build the solver inside the ``with`` block.
    """
    directory = tempfile.mkdtemp(prefix="impc_nmpc_jit_")
    jit = dict(options.get("jit_options", {}))
    try:
        yield {
            **options,
            "jit_cleanup": False,
            "jit_options": {**jit, "directory": os.path.join(directory, ""), "cleanup": False},
        }
    finally:
        for name in os.listdir(directory):
            if name.endswith(".c"):
                Path(name).unlink(missing_ok=True)
        shutil.rmtree(directory, ignore_errors=True)
