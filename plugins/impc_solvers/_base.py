"""The skeleton the plugins share: availability, version, tiers, settings and row blocks.

:class:`PluginBase` answers the protocol's questions from class attributes (availability,
version, accuracy tiers, recorded settings); :class:`RowPattern`, :class:`RowMap` and
:class:`BoundRows` convert ``l ≤ A z ≤ u`` once at set-up into the row blocks and variable
bounds other solvers take; :func:`finish` builds a solution.
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as dist_version
from typing import Any, ClassVar

import casadi as ca
import numpy as np
import scipy.sparse as sp

from impc_framework.config import ACCURACY_PROFILES, ACCURACY_TIERS
from impc_framework.errors import SpecError
from impc_framework.solvers import (
    QPData,
    QPSolution,
    QPSolver,
    QPStatus,
    SolverSettings,
    nan_solution,
)


class PluginBase:
    """Common parts of a :class:`impc_framework.solvers.SolverPlugin`.

    Subclasses set the class attributes and implement ``tier_options`` (the solver's own
    option names for a tolerance), ``build`` (a persistent solver) and, when CVXPY names
    options differently, ``cvxpy_options``. The registry checks every answer of what
    :meth:`setup` returns (:class:`~impc_framework.solvers.checks.CheckedPlugin`).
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
        """What to ``pip install`` for the solver package (the ``impc-solvers`` extra)."""
        return f"pip install 'impc-solvers[{self.name}]'  (the {self.distribution} package)"

    def available(self) -> bool:
        """Whether the solver package imports.

        Returns
        -------
        bool
            ``True`` when :attr:`module` can be imported.
        """
        try:
            importlib.import_module(self.module)
        except ImportError:
            return False
        return True

    def version(self) -> str:
        """The solver package's version.

        Returns
        -------
        str
            The installed version of :attr:`distribution`, or ``"not installed"``.
        """
        try:
            return dist_version(self.distribution)
        except PackageNotFoundError:
            return "not installed"

    def tier_options(self, tolerance: float) -> dict[str, Any]:
        """The solver's own options that set an accuracy tier's tolerance.

        Parameters
        ----------
        tolerance : float
            The tier's tolerance (:data:`~impc_framework.config.ACCURACY_TIERS`).

        Returns
        -------
        dict of str to Any
            Option name to value (``{"eps_abs": tolerance, "eps_rel": tolerance}``).
        """
        raise NotImplementedError

    def native_options(self) -> Mapping[str, Any]:
        """The solver's own settings, each with a value of its type (its default).

        Returns
        -------
        Mapping[str, Any]
            Option name to default, used to check a spec's ``solver.options``; empty here.
        """
        return {}

    def check_options(self, options: Mapping[str, Any]) -> None:
        """Raise :class:`SpecError` for an option that is not the solver's or has the wrong type.

        The known options are :meth:`native_options`, :attr:`defaults`, the profiles' and
        :meth:`tier_options`'.

        Parameters
        ----------
        options : Mapping[str, Any]
            A spec's ``solver.options``.

        Raises
        ------
        SpecError
            Naming ``solver.options.<key>``, for an option that is neither the solver's nor
            the plugin's (with the closest name as a hint), or whose value has the wrong type.
        """
        known = dict(self.native_options())
        for owned in (self.defaults, *self.profiles.values()):
            known.update({k: v for k, v in owned.items() if k not in known})
        known.update({k: 0.0 for k in self.tier_options(1.0) if k not in known})
        for key, value in options.items():
            field = f"solver.options.{key}"
            if key not in known:
                close = difflib.get_close_matches(key, known, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise SpecError(field, value, f"is not an option of {self.name}{hint}")
            reason = _type_error(known[key], value)
            if reason:
                raise SpecError(field, value, reason)

    def settings(self, accuracy: str, overrides: Mapping[str, Any] | None = None) -> SolverSettings:
        """Resolved options for an accuracy tier or one of this plugin's profiles.

        Parameters
        ----------
        accuracy : str
            A tier (``low``, ``mid``, ``high``): :attr:`defaults` with :meth:`tier_options`;
            or a profile of :attr:`profiles`, whose options replace both.
        overrides : Mapping[str, Any] or None, optional
            Options that replace those (checked by :meth:`check_options`).

        Returns
        -------
        SolverSettings
            The plugin's name, ``accuracy`` and the options.

        Raises
        ------
        SpecError
            For an unknown accuracy, a profile of another plugin, or a bad override.
        """
        self.check_options(overrides or {})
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
        """The settings as keyword arguments of CVXPY's ``problem.solve``.

        Parameters
        ----------
        settings : SolverSettings
            Settings from :meth:`settings`.

        Returns
        -------
        dict of str to Any
            The options; here all of them, unchanged (plugins drop their own).
        """
        return dict(settings.options)

    def build(self, qp: QPData, settings: SolverSettings) -> QPSolver:
        """A persistent solver for ``qp``'s sparsity (the plugin's own; see :meth:`setup`).

        Parameters
        ----------
        qp : QPData
            The first QP.
        settings : SolverSettings
            Settings from :meth:`settings`.

        Returns
        -------
        QPSolver
            The solver, set up on ``qp``.
        """
        raise NotImplementedError

    def residual_tolerance(self, settings: SolverSettings) -> float:
        """The loosest of the tier's tolerance options as resolved (overrides included).

        Parameters
        ----------
        settings : SolverSettings
            Settings from :meth:`settings`.

        Returns
        -------
        float
            The largest value among the options :meth:`tier_options` names.
        """
        keys = self.tier_options(1.0)
        return max(float(settings.options[k]) for k in keys)

    def setup(self, qp: QPData, settings: SolverSettings) -> QPSolver:
        """A persistent solver for this QP's sparsity pattern: :meth:`build`'s.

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
        return self.build(qp, settings)


def _type_error(example: Any, value: Any) -> str | None:
    """Why ``value`` cannot stand where ``example`` (an option's default) does, or None.

    ``None`` is accepted where the default is ``None`` or for the plugin's own options that
    take it; bool where an integer is (OSQP's flags are integers); any number where a float is.
    """
    if value is None or example is None:
        return None
    if isinstance(example, bool):
        return None if isinstance(value, bool) else "must be true or false"
    if isinstance(example, int):
        return None if isinstance(value, int) else "must be an integer"
    if isinstance(example, float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        return None if ok else "must be a number"
    if isinstance(example, str):
        return None if isinstance(value, str) else "must be a string"
    return None


def settings_of(target: Any) -> dict[str, Any]:
    """The public data attributes of a solver's settings object, with their values.

    Parameters
    ----------
    target : object
        The solver's settings object (Clarabel's ``DefaultSettings()``, …).

    Returns
    -------
    dict of str to Any
        Each attribute not starting with ``_`` and not callable, with its value.
    """
    names = (k for k in dir(target) if not k.startswith("_"))
    return {k: v for k in names if not callable(v := getattr(target, k))}


def apply_options(target: Any, options: Mapping[str, Any], solver: str) -> Any:
    """Set each option as an attribute of a solver's settings object, naming unknown ones.

    Parameters
    ----------
    target : object
        The solver's settings object.
    options : Mapping[str, Any]
        Option name to value.
    solver : str
        The solver's name, for the error.

    Returns
    -------
    object
        ``target``, changed in place.

    Raises
    ------
    SpecError
        Naming ``solver.options.<key>``, for an option that is not an attribute of
        ``target``.
    """
    for key, value in options.items():
        if not hasattr(target, key):
            raise SpecError(f"solver.options.{key}", options[key], f"is not a {solver} setting")
        setattr(target, key, value)
    return target


class RowPattern:
    """Which rows of ``l ≤ A z ≤ u`` are equalities, and which have a finite lower/upper side.

    Fixed at set-up: solvers that split rows into blocks (Clarabel's cones, PIQP's ``A``/``G``)
    cannot move a row between blocks without a new set-up, so :meth:`check` refuses that.

    Parameters
    ----------
    l : (m,) ndarray
        The rows' lower bounds at set-up.
    u : (m,) ndarray
        The rows' upper bounds at set-up.
    """

    def __init__(self, l: np.ndarray, u: np.ndarray) -> None:
        self._is_eq = np.isfinite(l) & (l == u)
        self._finite_l, self._finite_u = np.isfinite(l), np.isfinite(u)
        eq = self._is_eq
        self.eq = np.flatnonzero(eq)
        self.lower = np.flatnonzero(~eq & self._finite_l)
        self.upper = np.flatnonzero(~eq & self._finite_u)
        self.ineq = np.flatnonzero(~eq & (self._finite_l | self._finite_u))
        self._mask = np.empty(l.size, dtype=bool)

    def check(self, l: np.ndarray, u: np.ndarray) -> None:
        """Raise ``ValueError`` unless ``l ≤ u`` and every row stays in its block.

        Elementwise comparisons into one preallocated mask, counted with ``count_nonzero``
        (``ndarray.all`` allocates a buffer the size of the mask): this runs every iteration.

        Parameters
        ----------
        l : (m,) ndarray
            The new lower bounds.
        u : (m,) ndarray
            The new upper bounds.

        Raises
        ------
        ValueError
            When ``l ≤ u`` fails (also for NaN) or a row changes between equality, one- and
            two-sided.
        """
        mask, m = self._mask, self._mask.size
        if np.count_nonzero(np.less_equal(l, u, out=mask)) < m:
            raise ValueError("bounds: l ≤ u violated")
        same = (
            np.count_nonzero(np.equal(np.equal(l, u, out=mask), self._is_eq, out=mask)) == m
            and np.count_nonzero(np.equal(np.isfinite(l, out=mask), self._finite_l, out=mask)) == m
            and np.count_nonzero(np.equal(np.isfinite(u, out=mask), self._finite_u, out=mask)) == m
        )
        if not same:
            raise ValueError(
                "bounds: a row changed between equality, one- and two-sided; "
                "set the solver up again"
            )


# Gathers into fixed buffers use np.take(..., out=, mode="clip"): with the default
# mode="raise" NumPy buffers the output, an allocation of its size, and the indices are valid
# by construction.


class RowMap:
    """Chosen rows of a CSC matrix, each times a sign, as a CSC matrix of fixed sparsity.

    ``values(Ax)`` maps the nonzeros of the original matrix to those of the new one by one
    gather, so that an update of ``A`` never builds a sparse matrix. Explicit zeros are kept:
    they are entries that other parameter values make nonzero.

    Parameters
    ----------
    A : (m, nz) scipy.sparse.csc_matrix
        The original rows, with sorted indices.
    rows : (r,) ndarray of int
        Row indices of ``A`` to pick (repeats allowed), in the order of the new rows.
    signs : (r,) ndarray
        Their factors, ``±1``.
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
        """Nonzeros of the picked matrix for nonzeros ``Ax`` of the original.

        Parameters
        ----------
        Ax : (nnz(A),) ndarray
            The original matrix's nonzeros, in CSC order.

        Returns
        -------
        ndarray
            The picked matrix's nonzeros, in its CSC order (a new array).
        """
        return self.sign * Ax[self.index]

    def set_values(self, Ax: np.ndarray) -> sp.csc_matrix:
        """Write the nonzeros for ``Ax`` into :attr:`matrix` in place, and return it.

        Parameters
        ----------
        Ax : (nnz(A),) ndarray
            The original matrix's nonzeros, in CSC order.

        Returns
        -------
        (r, nz) scipy.sparse.csc_matrix
            :attr:`matrix`, its values updated.
        """
        data = self.matrix.data
        np.take(Ax, self.index, out=data, mode="clip")
        np.multiply(data, self.sign, out=data)
        return self.matrix

    def scatter_duals(self, z: np.ndarray, m: int) -> np.ndarray:
        """Multipliers ``z: (r,)`` of the picked rows as OSQP-form ``y: (m,)``.

        OSQP's convention is ``P z + q + Aᵀ y = 0``; Clarabel and PIQP use the same sign for
        their own rows, so a row picked with sign −1 contributes ``−z``.

        Parameters
        ----------
        z : (r,) ndarray
            The multipliers of the picked rows.
        m : int
            The number of rows of the original matrix.

        Returns
        -------
        (m,) ndarray
            The multipliers of the original rows (summed over repeats; 0 for rows not
            picked).
        """
        return np.bincount(self.rows, weights=self.signs * z, minlength=m)


class BoundRows:
    """Inequality rows of ``l ≤ A z ≤ u`` with one structural nonzero, as bounds on variables.

    A row ``l_r ≤ a_r z_j ≤ u_r`` is ``l_r/a_r ≤ z_j ≤ u_r/a_r`` (sides swapped for
    ``a_r < 0``); the bounds of ``z_j`` are the tightest of its rows. Chosen from the sparsity
    at set-up; ``a_r`` is read from every update, so a coefficient that varies with the
    parameters (even in sign) is followed. A coefficient that becomes 0 would turn the row
    into a condition on the data alone: :meth:`update` refuses it.

    Parameters
    ----------
    A : (m, nz) scipy.sparse.csc_matrix
        The rows, with sorted indices; their structural nonzeros decide.
    pattern : RowPattern
        The rows' blocks (only inequality rows move).
    columns : (nz,) ndarray of bool or None, optional
        Mask of the variables that may take bounds (all by default).
    enabled : bool, optional
        ``False``: no row moves (the plain QP).
    """

    def __init__(
        self,
        A: sp.csc_matrix,
        pattern: RowPattern,
        *,
        columns: np.ndarray | None = None,
        enabled: bool = True,
    ) -> None:
        m, nz = A.shape
        per_row = np.bincount(A.indices, minlength=m)
        entry_col = np.repeat(np.arange(nz), np.diff(A.indptr))
        single = np.zeros(m, dtype=bool)
        if enabled:
            allowed = np.ones(nz, dtype=bool) if columns is None else columns
            single[pattern.ineq[per_row[pattern.ineq] == 1]] = True
            single[A.indices[~allowed[entry_col]]] = False
        entries = np.flatnonzero(single[A.indices])
        # Grouped by variable, so that one reduceat gives each variable's tightest bound.
        entries = entries[np.argsort(entry_col[entries], kind="stable")]
        # intp indices: np.take casts any other index type through a temporary array.
        self.entries, self.cols = entries, entry_col[entries]
        self.rows = A.indices[entries].astype(np.intp)
        self.vars, self.starts = np.unique(self.cols, return_index=True)
        self.kept = pattern.ineq[~single[pattern.ineq]]
        self.lower, self.upper = np.full(nz, -np.inf), np.full(nz, np.inf)
        k = entries.size
        self._a, self._lo, self._hi, self._tmp = (np.empty(k) for _ in range(4))
        self._swap = np.empty(k, dtype=bool)
        self._per_var = np.empty(self.vars.size)

    def update(self, Ax: np.ndarray, l: np.ndarray, u: np.ndarray) -> None:
        """Recompute :attr:`lower`, :attr:`upper` ``(nz,)`` from the rows' current data.

        Parameters
        ----------
        Ax : (nnz(A),) ndarray
            The nonzeros of ``A``, in CSC order.
        l : (m,) ndarray
            The rows' lower bounds.
        u : (m,) ndarray
            The rows' upper bounds.

        Raises
        ------
        ValueError
            When the only coefficient of a moved row has become 0.
        """
        if not self.entries.size:
            return
        a, lo, hi, tmp, swap = self._a, self._lo, self._hi, self._tmp, self._swap
        np.take(Ax, self.entries, out=a, mode="clip")
        self._refuse_zero(a)
        np.take(l, self.rows, out=lo, mode="clip")
        np.take(u, self.rows, out=hi, mode="clip")
        if np.count_nonzero(np.less(a, 0.0, out=swap)):
            np.copyto(tmp, lo)
            np.copyto(lo, hi, where=swap)
            np.copyto(hi, tmp, where=swap)
        np.divide(lo, a, out=lo)
        np.divide(hi, a, out=hi)
        self.lower[self.vars] = np.maximum.reduceat(lo, self.starts, out=self._per_var)
        self.upper[self.vars] = np.minimum.reduceat(hi, self.starts, out=self._per_var)

    def _refuse_zero(self, a: np.ndarray) -> None:
        if np.count_nonzero(a) < a.size:
            row = self.rows[np.flatnonzero(a == 0)[0]]
            raise ValueError(
                f"bounds: the only coefficient of row {row} became 0; set the solver up again"
            )

    def expressions(self, Ax: ca.SX, l: ca.SX, u: ca.SX) -> dict[str, ca.SX]:
        """What :meth:`update` computes, as CasADi expressions of the data (the compiled path).

        Parameters
        ----------
        Ax : casadi.SX
            The nonzeros of ``A``, a column.
        l : casadi.SX
            The rows' lower bounds, a column.
        u : casadi.SX
            The rows' upper bounds, a column.

        Returns
        -------
        dict of str to casadi.SX
            ``x_l``, ``x_u`` ``(nz, 1)`` and the moved rows' ``lo``, ``hi``, ``a`` ``(k, 1)``
            (after the swap and the division), which :meth:`set_from` takes back.
        """
        k, nz = self.entries.size, self.lower.size
        if not k:
            empty = ca.SX(0, 1)
            return {
                "x_l": ca.SX(ca.DM(self.lower)),
                "x_u": ca.SX(ca.DM(self.upper)),
                "lo": empty,
                "hi": empty,
                "a": empty,
            }
        a = Ax[self.entries.tolist()]
        lo, hi = l[self.rows.tolist()], u[self.rows.tolist()]
        lo, hi = ca.if_else(a < 0, hi, lo) / a, ca.if_else(a < 0, lo, hi) / a
        lower, upper = [ca.SX(-np.inf)] * nz, [ca.SX(np.inf)] * nz
        stops = [*self.starts[1:], k]
        for var, start, stop in zip(self.vars, self.starts, stops, strict=True):
            lower[var], upper[var] = ca.mmax(lo[start:stop]), ca.mmin(hi[start:stop])
        return {"x_l": ca.vertcat(*lower), "x_u": ca.vertcat(*upper), "lo": lo, "hi": hi, "a": a}

    def set_from(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Take :meth:`expressions`' values (as :meth:`update` would have computed them).

        Parameters
        ----------
        arrays : Mapping[str, ndarray]
            The evaluated ``x_l``, ``x_u``, ``lo``, ``hi`` and ``a``.

        Raises
        ------
        ValueError
            When the only coefficient of a moved row is 0.
        """
        self._refuse_zero(arrays["a"])
        for target, key in (
            (self._lo, "lo"),
            (self._hi, "hi"),
            (self._a, "a"),
            (self.lower, "x_l"),
            (self.upper, "x_u"),
        ):
            np.copyto(target, arrays[key])

    def snapshot(self) -> tuple[np.ndarray, ...]:
        """The rows' current bounds and coefficients, for :meth:`duals` after later updates.

        Returns
        -------
        tuple of ndarray
            Copies of ``(lo, hi, a)`` of the moved rows and of :attr:`lower`, :attr:`upper`.
        """
        return (
            self._lo.copy(),
            self._hi.copy(),
            self._a.copy(),
            self.lower.copy(),
            self.upper.copy(),
        )

    def duals(self, w: np.ndarray, m: int, state: tuple[np.ndarray, ...]) -> np.ndarray:
        """Multipliers ``w: (nz,)`` of the variable bounds as OSQP-form ``y: (m,)`` of the rows.

        Each variable's multiplier goes to the rows that attain its bound (shared equally
        among ties), divided by the row's coefficient.

        Parameters
        ----------
        w : (nz,) ndarray
            The bounds' multipliers: ``> 0`` on an active upper bound, the sign of
            ``P z + q + … + w = 0``.
        m : int
            The number of rows.
        state : tuple of ndarray
            :meth:`snapshot` taken when the QP was solved.

        Returns
        -------
        (m,) ndarray
            The rows' multipliers (0 for rows that did not move).
        """
        lo, hi, a, lower, upper = state
        cols = self.cols
        wr = w[cols]
        tight = ((hi == upper[cols]) & (wr > 0)) | ((lo == lower[cols]) & (wr < 0))
        ties = np.bincount(cols, weights=tight, minlength=w.size)[cols]
        share = np.where(tight, wr / np.maximum(ties, 1.0), 0.0)
        return np.bincount(self.rows, weights=share / a, minlength=m)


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

    Parameters
    ----------
    n : int
        The number of variables.
    m : int
        The number of rows.
    status : QPStatus
        The outcome.
    raw : str
        The solver's own status text.
    x : array_like
        ``(n,)`` primal point.
    y : array_like or callable
        ``(m,)`` row multipliers, or a function computing them that reads only copies (see
        :class:`QPSolution`).
    objective : float
        The objective at ``x``.
    iterations : int
        The solver's iterations.
    reported_s : float
        The solver's time, in s.
    info : Mapping[str, Any]
        Anything else to report (copied).

    Returns
    -------
    QPSolution
        The solution; for a status other than ``solved`` or ``solved_inaccurate``,
        :func:`~impc_framework.solvers.protocol.nan_solution`'s.
    """
    if status is not QPStatus.SOLVED and status is not QPStatus.SOLVED_INACCURATE:
        return nan_solution(n, m, status, raw, reported_s, iterations, info)
    return QPSolution(
        np.array(x, dtype=float),
        y if callable(y) else np.array(y, dtype=float),
        status,
        float(objective),
        iterations,
        reported_s,
        raw,
        dict(info),
    )
