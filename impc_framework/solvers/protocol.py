"""The one interface every QP solver plugin implements, and the data that crosses it.

A plugin sees a QP in the form

    minimize ½ zᵀ P z + qᵀ z   subject to   l ≤ A z ≤ u

with sparsity fixed at set-up (``P`` upper-triangular CSC, ``A`` CSC). Rows with ``l = u`` are
equalities. It knows nothing of CVXPY or of MPC; it only keeps a persistent solver warm.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp


class QPStatus(enum.Enum):
    """Outcome of one QP solve, common to all solvers (each plugin maps its codes by a table)."""

    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    INFEASIBLE = "infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    MAX_ITERATIONS = "max_iterations"
    TIME_LIMIT = "time_limit"
    SOLVER_ERROR = "solver_error"

    @property
    def ok(self) -> bool:
        """Only ``solved`` is success; ``solved_inaccurate`` is neither success nor failure."""
        return self is QPStatus.SOLVED


@dataclass(frozen=True)
class QPData:
    """A QP with fixed sparsity. ``P: (nz, nz)`` upper-triangular CSC, ``A: (m, nz)`` CSC."""

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    l: np.ndarray
    u: np.ndarray
    n_eq: int = 0

    @property
    def n_var(self) -> int:
        return self.P.shape[0]

    @property
    def n_con(self) -> int:
        return self.A.shape[0]


@dataclass(frozen=True)
class QPSolution:
    """Result of one solve. ``x: (nz,)``, ``y: (m,)`` (NaN-filled unless solved).

    ``y`` is given as an array or as a function computing it, called on first access: the
    iteration never reads the multipliers, and scattering a solver's blocks back onto the
    rows cost PIQP's plugin ≈ 25 µs per QP.
    """

    x: np.ndarray
    dual: np.ndarray | Callable[[], np.ndarray] = field(repr=False)
    status: QPStatus
    objective: float
    iterations: int
    solve_time_s: float
    raw_status: str
    info: Mapping[str, Any] = field(default_factory=dict)

    @cached_property
    def y(self) -> np.ndarray:
        return np.asarray(self.dual() if callable(self.dual) else self.dual, dtype=float)


@dataclass(frozen=True)
class SolverSettings:
    """Resolved settings of a plugin: its own option names and values, recorded in results."""

    solver: str
    accuracy: str
    options: Mapping[str, Any]


@runtime_checkable
class QPSolver(Protocol):
    """A persistent solver instance set up once for one sparsity pattern.

    Optionally it has ``reset()``: forget everything the solves so far left behind (warm
    start, scaling, adapted parameters), so that the next solve after an update is the one a
    new set-up on that data would give, while the solver keeps what depends on the sparsity
    alone. :meth:`IterativeMPC.reset` calls it where it exists and sets up anew otherwise.

    Optionally it has ``refine(qp: QPData) -> QPSolution``: solve the QP of the last solve
    (``qp``, its data) again, more accurately than that solve ended — warm from its iterate,
    polishing, more iterations, whatever the solver offers. The checks call it when a solve
    stopped short of the tier (inaccurate, at its iteration limit, or rows found violated)
    before any verdict.
    """

    def update(
        self,
        *,
        q: np.ndarray | None = None,
        l: np.ndarray | None = None,
        u: np.ndarray | None = None,
        Px: np.ndarray | None = None,
        Ax: np.ndarray | None = None,
    ) -> None:
        """Replace vectors and nonzero values (same sparsity as at set-up)."""

    def solve(self) -> QPSolution:
        """Solve the current QP, warm-started from the previous solution where supported."""


@runtime_checkable
class SolverPlugin(Protocol):
    """A QP solver adapter, registered under the entry-point group ``impc_framework.solvers``.

    Attributes
    ----------
    name
        Registry name (``osqp``).
    cvxpy_name
        The solver name CVXPY knows, for the reference path ``problem.solve``.
    install_hint
        What to ``pip install`` when the solver package is missing.
    supports_warm_start, supports_update
        Capabilities: warm start of primal/dual iterates; in-place data update.
    """

    name: str
    cvxpy_name: str
    install_hint: str
    supports_warm_start: bool
    supports_update: bool

    def available(self) -> bool:
        """Whether the solver package imports."""

    def version(self) -> str:
        """The solver package's version."""

    def settings(self, accuracy: str, overrides: Mapping[str, Any] | None = None) -> SolverSettings:
        """Resolved options for an accuracy tier (``low``, ``mid``, ``high``)."""

    def cvxpy_options(self, settings: SolverSettings) -> dict[str, Any]:
        """The same settings as keyword arguments of ``problem.solve``."""

    def setup(self, qp: QPData, settings: SolverSettings) -> QPSolver:
        """A persistent solver for this QP's sparsity pattern."""


@runtime_checkable
class OwnData(Protocol):
    """A persistent solver that takes its own data from the compiled call
    (:class:`impc_framework.cftoc.compiled.CompiledCFTOC`), skipping its own conversion.

    ``own_data(Ax, q, l, u)`` gets the OSQP-form data of the QP as CasADi SX columns (``q``
    is ``None`` when no parameter enters it) and returns the solver's own arrays as SX
    expressions of them, by name, or ``None`` when it takes the OSQP form after all. The
    expressions depend on the QP's sparsity and the solver's options alone: solvers with
    equal ``own_key`` get one function. ``update_own(arrays)`` then receives, every
    iteration, those arrays evaluated into fixed buffers (views the next call overwrites),
    with the OSQP-form ``Ax, l, u`` (and ``q`` when it varies) beside them, for the checks
    every answer gets.
    """

    own_key: Hashable

    def own_data(self, Ax: Any, q: Any, l: Any, u: Any) -> dict[str, Any] | None: ...

    def update_own(self, arrays: dict[str, np.ndarray]) -> None: ...


def status_from_table(table: Mapping[Any, QPStatus], code: Any) -> QPStatus:
    """Map a solver's own status code; unknown codes are solver errors, never success."""
    return table.get(code, QPStatus.SOLVER_ERROR)


def nan_solution(
    nz: int,
    m: int,
    status: QPStatus,
    raw: str,
    solve_time_s: float,
    iterations: int = 0,
    info: Mapping[str, Any] | None = None,
) -> QPSolution:
    """A failed solve: NaN iterates so that nothing downstream mistakes them for a solution."""
    return QPSolution(
        np.full(nz, np.nan),
        np.full(m, np.nan),
        status,
        float("nan"),
        iterations,
        solve_time_s,
        raw,
        dict(info or {}),
    )
