"""The skeleton the plugins share: availability, version, accuracy tiers, recorded settings,
and the one-time conversion of ``l ≤ A z ≤ u`` into the row blocks other solvers take."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as dist_version
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from impc_framework.config import ACCURACY_PROFILES, ACCURACY_TIERS
from impc_framework.errors import SpecError
from impc_framework.solvers import QPSolution, QPStatus, SolverSettings, nan_solution


class PluginBase:
    """Common parts of a :class:`impc_framework.solvers.SolverPlugin`.

    Subclasses set the class attributes and implement ``tier_options`` (the solver's own
    option names for a tolerance), ``setup`` and, when CVXPY names options differently,
    ``cvxpy_options``.
    """

    name: ClassVar[str]
    module: ClassVar[str]
    distribution: ClassVar[str]
    cvxpy_name: ClassVar[str]
    supports_warm_start: ClassVar[bool] = True
    supports_update: ClassVar[bool] = True
    defaults: ClassVar[Mapping[str, Any]] = {}
    # Named profiles this plugin owns (config.ACCURACY_PROFILES): complete option sets that
    # replace ``defaults`` and the tiers, so a profile states every setting it depends on.
    profiles: ClassVar[Mapping[str, Mapping[str, Any]]] = {}

    @property
    def install_hint(self) -> str:
        return f"pip install 'impc-solvers[{self.name}]'  (the {self.distribution} package)"

    def available(self) -> bool:
        try:
            importlib.import_module(self.module)
        except ImportError:
            return False
        return True

    def version(self) -> str:
        try:
            return dist_version(self.distribution)
        except PackageNotFoundError:
            return "not installed"

    def tier_options(self, tolerance: float) -> dict[str, Any]:
        raise NotImplementedError

    def settings(self, accuracy: str, overrides: Mapping[str, Any] | None = None) -> SolverSettings:
        if accuracy in self.profiles:
            base = dict(self.profiles[accuracy])
        elif accuracy in ACCURACY_PROFILES:
            raise SpecError(
                "accuracy",
                accuracy,
                f"is a profile of {ACCURACY_PROFILES[accuracy]!r}, not {self.name!r}",
            )
        elif accuracy in ACCURACY_TIERS:
            base = {**self.defaults, **self.tier_options(ACCURACY_TIERS[accuracy])}
        else:
            raise SpecError(
                "accuracy", accuracy, f"must be one of {[*ACCURACY_TIERS, *ACCURACY_PROFILES]}"
            )
        return SolverSettings(self.name, accuracy, {**base, **dict(overrides or {})})

    def cvxpy_options(self, settings: SolverSettings) -> dict[str, Any]:
        return dict(settings.options)


def apply_options(target: Any, options: Mapping[str, Any], solver: str) -> Any:
    """Set each option as an attribute of a solver's settings object, naming unknown ones."""
    for key, value in options.items():
        if not hasattr(target, key):
            raise SpecError("solver_options", key, f"is not a {solver} setting")
        setattr(target, key, value)
    return target


class RowPattern:
    """Which rows of ``l ≤ A z ≤ u`` are equalities, and which have a finite lower/upper side.

    Fixed at set-up: solvers that split rows into blocks (Clarabel's cones, PIQP's ``A``/``G``)
    cannot move a row between blocks without a new set-up, so :meth:`check` refuses that.
    """

    def __init__(self, l: np.ndarray, u: np.ndarray) -> None:
        self._is_eq = np.isfinite(l) & (l == u)
        self._finite_l, self._finite_u = np.isfinite(l), np.isfinite(u)
        eq = self._is_eq
        self.eq = np.flatnonzero(eq)
        self.lower = np.flatnonzero(~eq & self._finite_l)
        self.upper = np.flatnonzero(~eq & self._finite_u)
        self.ineq = np.flatnonzero(~eq & (self._finite_l | self._finite_u))

    def check(self, l: np.ndarray, u: np.ndarray) -> None:
        """Raise ``ValueError`` unless ``l ≤ u`` and every row stays in its block."""
        if not (l <= u).all():
            raise ValueError("bounds: l ≤ u violated")
        # Equal elementwise comparisons instead of recomputing a row code: this runs every
        # iteration (7 µs instead of 14 µs for 435 rows).
        if not (
            ((l == u) == self._is_eq).all()
            and (np.isfinite(l) == self._finite_l).all()
            and (np.isfinite(u) == self._finite_u).all()
        ):
            raise ValueError(
                "bounds: a row changed between equality, one- and two-sided; "
                "set the solver up again"
            )


class RowMap:
    """Chosen rows of a CSC matrix, each times a sign, as a CSC matrix of fixed sparsity.

    ``values(Ax)`` maps the nonzeros of the original matrix to those of the new one by one
    gather, so that an update of ``A`` never builds a sparse matrix. Explicit zeros are kept:
    they are entries that other parameter values make nonzero.

    Parameters
    ----------
    A
        ``(m, nz)`` CSC with sorted indices.
    rows, signs
        ``(r,)`` row indices of ``A`` (repeats allowed) and their factors ``±1``.
    """

    def __init__(self, A: sp.csc_matrix, rows: np.ndarray, signs: np.ndarray) -> None:
        m = A.shape[0]
        select = sp.csc_matrix(
            (signs.astype(float), (np.arange(rows.size), rows)), shape=(rows.size, m)
        )
        # Tag every nonzero with its 1-based position, so the product tells where each came from.
        tagged = sp.csc_matrix(
            (np.arange(1, A.nnz + 1, dtype=float), A.indices, A.indptr), shape=A.shape
        )
        picked = sp.csc_matrix(select @ tagged)
        picked.sort_indices()
        self.rows, self.signs = rows, signs
        self.index = np.abs(picked.data).astype(np.int64) - 1
        self.sign = np.sign(picked.data)
        self.matrix = sp.csc_matrix(
            (self.values(A.data), picked.indices, picked.indptr), shape=picked.shape
        )

    def values(self, Ax: np.ndarray) -> np.ndarray:
        """Nonzeros of the picked matrix for nonzeros ``Ax`` of the original."""
        return self.sign * Ax[self.index]

    def scatter_duals(self, z: np.ndarray, m: int) -> np.ndarray:
        """Multipliers ``z: (r,)`` of the picked rows as OSQP-form ``y: (m,)``.

        OSQP's convention is ``P z + q + Aᵀ y = 0``; Clarabel and PIQP use the same sign for
        their own rows, so a row picked with sign −1 contributes ``−z``.
        """
        return np.bincount(self.rows, weights=self.signs * z, minlength=m)


def finish(
    n: int,
    m: int,
    status: QPStatus,
    raw: str,
    x: Any,
    y: Any,
    objective: float,
    iterations: int,
    reported_s: float,
    info: Mapping[str, Any],
) -> QPSolution:
    """A :class:`QPSolution`, NaN-filled unless the solver returned a (possibly inaccurate) point.

    The iterates are copied: PIQP's ``result.x`` is a view of the solver's memory, which the
    next solve overwrites (and with it the controller's nominal trajectory).
    """
    if status is not QPStatus.SOLVED and status is not QPStatus.SOLVED_INACCURATE:
        return nan_solution(n, m, status, raw, reported_s, iterations, info)
    return QPSolution(
        np.array(x, dtype=float),
        np.array(y, dtype=float),
        status,
        float(objective),
        iterations,
        reported_s,
        raw,
        dict(info),
    )
