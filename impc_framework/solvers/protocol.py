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
    """A QP ``min ½ zᵀ P z + qᵀ z  s.t.  l ≤ A z ≤ u`` with fixed sparsity.

    Parameters
    ----------
    P : (nz, nz) scipy.sparse.csc_matrix
        The Hessian's upper triangle.
    q : (nz,) ndarray
        The linear cost.
    A : (m, nz) scipy.sparse.csc_matrix
        The constraint rows.
    l : (m,) ndarray
        The rows' lower bounds; ``-inf`` for none.
    u : (m,) ndarray
        The rows' upper bounds; ``+inf`` for none. A row with ``l = u`` is an equality.
    n_eq : int, optional
        The number of leading rows that are equalities (CVXPY's zero cone); informative, the
        plugins find equalities by ``l = u``.
    """

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    l: np.ndarray
    u: np.ndarray
    n_eq: int = 0

    @property
    def n_var(self) -> int:
        """Number of variables, ``nz``."""
        return self.P.shape[0]

    @property
    def n_con(self) -> int:
        """Number of rows of ``A``, ``m``."""
        return self.A.shape[0]


@dataclass(frozen=True)
class QPSolution:
    """Result of one solve: the primal point, the multipliers (lazily), status and statistics.

    Parameters
    ----------
    x : (nz,) ndarray
        The primal point; NaN-filled when nothing was solved.
    dual : (m,) ndarray or callable
        The row multipliers ``y``, or a function computing them, called on first access of
        :attr:`y` (docs/choices.md, "Lazy multipliers").
    status : QPStatus
        The outcome.
    objective : float
        ``½ xᵀ P x + qᵀ x``; NaN when nothing was solved.
    iterations : int
        The solver's iterations.
    solve_time_s : float
        The solver's time, in s.
    raw_status : str
        The solver's own status text (or the checks' explanation).
    info : Mapping[str, Any], optional
        Anything else the plugin reports; the checks add ``primal_residual`` (the worst row
        violation) and ``refined``.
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
        """The row multipliers ``(m,)``, computed on first access (NaN-filled unless solved)."""
        return np.asarray(self.dual() if callable(self.dual) else self.dual, dtype=float)


@dataclass(frozen=True)
class SolverSettings:
    """Resolved settings of a plugin: its own option names and values, recorded in results.

    Parameters
    ----------
    solver : str
        The plugin's name.
    accuracy : str
        The tier (``low``, ``mid``, ``high``) or profile (``paper-osqp``) they resolve.
    options : Mapping[str, Any]
        The solver's own option names and values, overrides included.
    """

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

    A solver is made by :meth:`SolverPlugin.setup`.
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
        """Replace vectors and nonzero values (same sparsity as at set-up).

        Parameters
        ----------
        q : (nz,) ndarray or None, optional
            The linear cost; ``None`` keeps it.
        l : (m,) ndarray or None, optional
            The rows' lower bounds; ``None`` keeps them.
        u : (m,) ndarray or None, optional
            The rows' upper bounds; ``None`` keeps them.
        Px : (nnz(P),) ndarray or None, optional
            The nonzeros of ``P``'s upper triangle, in CSC order; ``None`` keeps them.
        Ax : (nnz(A),) ndarray or None, optional
            The nonzeros of ``A``, in CSC order; ``None`` keeps them.

        Raises
        ------
        ValueError
            For data the solver refuses (``l > u``, a row that changes between equality and
            inequality where the solver splits them); the solver keeps its previous data.
        """

    def solve(self) -> QPSolution:
        """Solve the current QP, warm-started from the previous solution where supported.

        Returns
        -------
        QPSolution
            The answer; a failure is a status, not an exception.
        """


@runtime_checkable
class SolverPlugin(Protocol):
    """A QP solver adapter, registered under the entry-point group ``impc_framework.solvers``.

    Attributes
    ----------
    name : str
        Registry name (``osqp``).
    cvxpy_name : str
        The solver name CVXPY knows, for the reference path ``problem.solve``.
    install_hint : str
        What to ``pip install`` when the solver package is missing.
    supports_warm_start : bool
        Whether the solver warm-starts from primal/dual iterates.
    supports_update : bool
        Whether the solver updates its data in place.
    """

    name: str
    cvxpy_name: str
    install_hint: str
    supports_warm_start: bool
    supports_update: bool

    def available(self) -> bool:
        """Whether the solver package imports.

        Returns
        -------
        bool
            ``True`` when the package can be imported.
        """

    def version(self) -> str:
        """The solver package's version.

        Returns
        -------
        str
            The installed version, or ``"not installed"``.
        """

    def settings(self, accuracy: str, overrides: Mapping[str, Any] | None = None) -> SolverSettings:
        """Resolved options for an accuracy tier (``low``, ``mid``, ``high``) or a profile.

        Parameters
        ----------
        accuracy : str
            A tier of :data:`~impc_framework.config.ACCURACY_TIERS` or a profile the plugin
            owns.
        overrides : Mapping[str, Any] or None, optional
            Options that replace the tier's (a spec's ``solver.options``).

        Returns
        -------
        SolverSettings
            The plugin's name, ``accuracy`` and the solver's own options.

        Raises
        ------
        SpecError
            For an unknown accuracy, a profile of another plugin, or an override that is not
            an option of the solver or has a value of the wrong type.
        """

    def cvxpy_options(self, settings: SolverSettings) -> dict[str, Any]:
        """The same settings as keyword arguments of ``problem.solve``.

        Parameters
        ----------
        settings : SolverSettings
            Settings from :meth:`settings`.

        Returns
        -------
        dict of str to Any
            The options under the names CVXPY passes to the solver.
        """

    def setup(self, qp: QPData, settings: SolverSettings) -> QPSolver:
        """A persistent solver for this QP's sparsity pattern.

        Parameters
        ----------
        qp : QPData
            The first QP; later ones differ in values only.
        settings : SolverSettings
            Settings from :meth:`settings`.

        Returns
        -------
        QPSolver
            The solver, set up on ``qp``.
        """


@runtime_checkable
class OwnData(Protocol):
    """A persistent solver that takes its own data from the compiled call, skipping conversion.

    The compiled call is :class:`impc_framework.cftoc.compiled.CompiledCFTOC`'s. The
    expressions :meth:`own_data` returns depend on the QP's sparsity and the solver's options
    alone: solvers with equal ``own_key`` get one function.

    Attributes
    ----------
    own_key : Hashable
        Equal for solvers whose :meth:`own_data` gives the same expressions.
    """

    own_key: Hashable

    def own_data(self, Ax: Any, q: Any, l: Any, u: Any) -> dict[str, Any] | None:
        """The solver's own arrays as CasADi expressions of the OSQP-form data.

        Parameters
        ----------
        Ax : casadi.SX
            The nonzeros of ``A``, a column.
        q : casadi.SX or None
            The linear cost, a column; ``None`` when no parameter enters it.
        l : casadi.SX
            The rows' lower bounds, a column.
        u : casadi.SX
            The rows' upper bounds, a column.

        Returns
        -------
        dict of str to casadi.SX or None
            The solver's own arrays by name, or ``None`` when it takes the OSQP form after
            all.
        """

    def update_own(self, arrays: dict[str, np.ndarray]) -> None:
        """Take the arrays of :meth:`own_data`, evaluated, as the next QP's data.

        Parameters
        ----------
        arrays : dict of str to ndarray
            Every iteration, those arrays evaluated into fixed buffers (views the next call
            overwrites), with the OSQP-form ``Ax``, ``l``, ``u`` (and ``q`` when it varies)
            beside them, for the checks every answer gets.
        """


def status_from_table(table: Mapping[Any, QPStatus], code: Any) -> QPStatus:
    """Map a solver's own status code; unknown codes are solver errors, never success.

    Parameters
    ----------
    table : Mapping[Any, QPStatus]
        The plugin's table from its solver's codes.
    code : Any
        The code a solve returned.

    Returns
    -------
    QPStatus
        ``table[code]``, or :attr:`QPStatus.SOLVER_ERROR` for a code not in it.
    """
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
    """A failed solve: NaN iterates so that nothing downstream mistakes them for a solution.

    Parameters
    ----------
    nz : int
        The number of variables.
    m : int
        The number of rows.
    status : QPStatus
        The failure.
    raw : str
        The solver's status text or the reason.
    solve_time_s : float
        The time spent, in s.
    iterations : int, optional
        The iterations spent.
    info : Mapping[str, Any] or None, optional
        Anything else to report (copied).

    Returns
    -------
    QPSolution
        ``x: (nz,)`` and ``y: (m,)`` all NaN, objective NaN.
    """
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
