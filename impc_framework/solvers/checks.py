"""What every plugin's answer is checked against: finite data in, a feasible point out.

:class:`CheckedSolver` wraps any persistent :class:`QPSolver`. It never hands NaN/inf data to
the solver: such a QP is a ``solver_error`` naming the vector and the entry. And it tests every
point a solver calls solved against the original rows ``l ≤ A z ≤ u``, so a solver that
transformed the QP (bounds from rows, a condensed QP) or simply erred cannot report success on
a point that violates the QP. A solve that ends less accurate than the tier asks is refined
first where the solver can; what stays short is ``solved_inaccurate``, and a claim that misses
a row by more than :data:`INACCURATE_FACTOR` times the allowance is ``solver_error``
(docs/choices.md, "Every answer checked"). :class:`CheckedPlugin` puts every solver of a
plugin behind these checks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.sparse._sparsetools import csc_matvec

from impc_framework.config import ACCURACY_TIERS
from impc_framework.solvers.protocol import (
    QPData,
    QPSolution,
    QPSolver,
    QPStatus,
    SolverPlugin,
    SolverSettings,
    nan_solution,
)

# A point counts as feasible when its worst row violation is within this many times the
# tier's tolerance, scaled by the size of the data: interior point and ADMM solvers test
# their tolerances on scaled (equilibrated) problems, which a factor of 10 absorbs here
# (measured: the worst ratio over the closed loops of every shipped spec, plugin and tier
# was 1.7, OSQP's and PIQP's at the low tier).
RESIDUAL_FACTOR = 10.0

# A claimed solution that violates a row by at most this many times the allowance is a point
# solved less accurately than asked (OSQP's ADMM stopped at 4.6e-5 against 2.1e-5 on
# examples/reference_tracking.yaml); beyond it, the claim is wrong (DAQP's 32).
INACCURATE_FACTOR = 1e3

# Statuses worth a refinement: the solver stopped short of the tier on a point it has.
_REFINABLE = (QPStatus.SOLVED, QPStatus.SOLVED_INACCURATE, QPStatus.MAX_ITERATIONS)

# The infinity each vector may hold (an absent side of a row); elsewhere every entry is finite.
_ALLOWED_INFINITY = {"l": -np.inf, "u": np.inf}


def nonfinite(name: str, values: np.ndarray, *, infinite_ok: float = 0.0) -> str | None:
    """A one-line description of the first bad entry of ``values``, or ``None``.

    Parameters
    ----------
    name : str
        The vector's name in the message (``l``, ``Ax``).
    values : (k,) ndarray
        The entries.
    infinite_ok : float, optional
        The one infinity allowed: ``-inf`` for lower bounds, ``+inf`` for upper bounds (an
        absent side), ``0.0`` where every entry must be finite.

    Returns
    -------
    str or None
        ``"non-finite QP data: <count> entries of <name>, first <name>[i] = <value>"``, or
        ``None`` when every entry is finite or the allowed infinity.
    """
    # The sum is finite (or the allowed infinity) unless an entry is NaN or a forbidden
    # infinity, or finite entries overflow: a scalar test without allocation for the common
    # case, the entrywise one only when it fails. (On bad data NumPy warns about the sum;
    # np.errstate would silence it but cost twice the test on every call.)
    total = float(values.sum())
    if math.isfinite(total) or total == infinite_ok:
        return None
    good = np.isfinite(values)
    if infinite_ok:
        good |= values == infinite_ok
    if good.all():
        return None
    bad = np.flatnonzero(~good)
    first = bad[0]
    return (
        f"non-finite QP data: {bad.size} entries of {name}, first {name}[{first}] = {values[first]}"
    )


def primal_violation(Az: np.ndarray, l: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``max(l − A z, A z − u, 0)`` per row ``(m,)``; NaN where ``A z`` is NaN.

    Parameters
    ----------
    Az : (m,) ndarray
        The rows at the point, ``A z``.
    l : (m,) ndarray
        The rows' lower bounds.
    u : (m,) ndarray
        The rows' upper bounds.

    Returns
    -------
    (m,) ndarray
        Each row's violation, ≥ 0.
    """
    return np.maximum(np.maximum(l - Az, Az - u), 0.0)


class CheckedSolver:
    """A persistent solver whose inputs are checked to be finite and whose answers are checked.

    Solved points are tested against the original QP. An exception of the wrapped solver
    (other than ``ValueError``) becomes this solver's error: the next solve is a
    ``solver_error`` naming it, and the next finite update sets the solver up again.

    Parameters
    ----------
    build : callable
        ``build(qp) -> QPSolver``: sets the wrapped solver up for a QP (the plugin's own
        set-up).
    qp : QPData
        The QP at set-up; its vectors are copied and followed through every update. With
        non-finite data nothing is set up until the first finite update.
    tolerance : float
        The accuracy tier's tolerance (see :data:`RESIDUAL_FACTOR`).
    name : str
        The solver's name, for messages.
    """

    def __init__(
        self, build: Callable[[QPData], QPSolver], qp: QPData, tolerance: float, name: str
    ) -> None:
        self._build, self._name, self._tolerance = build, name, tolerance
        self._P, self._A, self._n_eq = qp.P.copy(), qp.A.copy(), qp.n_eq
        self._q, self._l, self._u = (np.array(v, dtype=float) for v in (qp.q, qp.l, qp.u))
        self._error = self._scan_all()
        self._stale = self._P_changed = False
        self._Az, self._violation, self._scratch = (np.empty(qp.n_con) for _ in range(3))
        # Without finite data there is nothing to set up; the first finite update does it.
        self._inner: QPSolver | None = None if self._error else self._guarded(build, qp)

    def _guarded(self, call: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """``call``, with any exception but ``ValueError`` (a refused update, the protocol's
        way to say so) kept as this solver's error: the solver's state is then unknown, so it
        is set up again from the kept data on the next finite update."""
        try:
            return call(*args, **kwargs)
        except ValueError:
            raise
        except Exception as exc:  # noqa: BLE001 - a solver's own exception types vary
            self._error = f"{self._name} raised {type(exc).__name__}: {exc}"
            self._inner = None
            return None

    def _scan_all(self) -> str | None:
        return self._scan(q=self._q, l=self._l, u=self._u, Px=self._P.data, Ax=self._A.data)

    def _scan(self, **vectors: np.ndarray | None) -> str | None:
        for name, values in vectors.items():
            if values is None:
                continue
            message = nonfinite(name, values, infinite_ok=_ALLOWED_INFINITY.get(name, 0.0))
            if message:
                return f"{message}; not passed to {self._name}"
        return None

    def update(self, *, q=None, l=None, u=None, Px=None, Ax=None) -> None:
        """Forward finite data to the solver; keep the last data either way.

        After non-finite data the wrapped solver holds an older QP; the next finite update
        hands it every vector again (or sets it up, if it never was).

        Parameters
        ----------
        q : (nz,) ndarray or None, optional
            The linear cost; ``None`` keeps it.
        l : (m,) ndarray or None, optional
            The rows' lower bounds (``-inf`` allowed); ``None`` keeps them.
        u : (m,) ndarray or None, optional
            The rows' upper bounds (``+inf`` allowed); ``None`` keeps them.
        Px : (nnz(P),) ndarray or None, optional
            The nonzeros of ``P``'s upper triangle; ``None`` keeps them.
        Ax : (nnz(A),) ndarray or None, optional
            The nonzeros of ``A``; ``None`` keeps them.

        Raises
        ------
        ValueError
            When the wrapped solver refuses the data (when it held the previous data, the
            refused data are not kept either).
        """
        self._error = self._scan(q=q, l=l, u=u, Px=Px, Ax=Ax)
        if self._error or self._inner is None or self._stale:
            self._keep(q, l, u, Px, Ax)
            self._P_changed |= Px is not None
            self._error = self._error or self._scan_all()
            if self._error:
                self._stale = True
                return
            if self._inner is None:
                self._inner = self._guarded(self._build, self.data())
            else:
                self._guarded(
                    self._inner.update,
                    q=self._q,
                    l=self._l,
                    u=self._u,
                    Px=self._P.data if self._P_changed else None,
                    Ax=self._A.data,
                )
            self._stale = self._P_changed = False
            return
        # The solver first: data it refuses (it raises) are not kept either.
        self._guarded(self._inner.update, q=q, l=l, u=u, Px=Px, Ax=Ax)
        self._keep(q, l, u, Px, Ax)
        self._stale = self._inner is None

    @property
    def own_key(self) -> object:
        """The wrapped solver's :class:`~impc_framework.solvers.protocol.OwnData` key."""
        return getattr(self._inner, "own_key", None)

    def own_data(self, Ax: Any, q: Any, l: Any, u: Any) -> dict[str, Any] | None:
        """The wrapped solver's own arrays as expressions of the OSQP-form data.

        See :class:`~impc_framework.solvers.protocol.OwnData`.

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
            The solver's own arrays by name, or ``None`` when it takes the OSQP form (or
            has no ``own_data``, or is not set up).
        """
        own = getattr(self._inner, "own_data", None)
        return None if own is None else own(Ax, q, l, u)

    def update_own(self, arrays: dict[str, np.ndarray]) -> None:
        """:meth:`update` for the OSQP-form entries of ``arrays``, the solver fed its own arrays.

        The solver gets its own arrays when it holds the previous data and the OSQP-form
        entries are finite; otherwise this is :meth:`update` with the OSQP form.

        Parameters
        ----------
        arrays : dict of str to ndarray
            The solver's own arrays (see
            :meth:`~impc_framework.solvers.protocol.OwnData.update_own`) with the OSQP-form
            ``Ax``, ``l``, ``u`` and, when it varies, ``q``.

        Raises
        ------
        ValueError
            When the wrapped solver refuses the data.
        """
        q, l, u, Ax = arrays.get("q"), arrays["l"], arrays["u"], arrays["Ax"]
        if self._inner is None or self._stale or self._scan(q=q, l=l, u=u, Ax=Ax):
            self.update(q=q, l=l, u=u, Ax=Ax)
            return
        self._error = None
        self._guarded(self._inner.update_own, arrays)
        self._keep(q, l, u, None, Ax)
        self._stale = self._inner is None

    def reset(self) -> None:
        """Forget the solves so far (see :class:`QPSolver`).

        The wrapped solver's own ``reset`` where it has one, else a new set-up from the kept
        data at the next update.
        """
        restart = getattr(self._inner, "reset", None)
        if restart is None:
            self._inner = None
        else:
            self._guarded(restart)

    def _keep(self, q, l, u, Px, Ax) -> None:
        for target, values in (
            (self._q, q),
            (self._l, l),
            (self._u, u),
            (self._P.data, Px),
            (self._A.data, Ax),
        ):
            if values is not None:
                target[:] = values

    def data(self) -> QPData:
        """The QP the caller last gave (copies).

        Returns
        -------
        QPData
            The kept data; ``q``, ``A``, ``l``, ``u`` are copies, ``P`` is the kept matrix
            itself.
        """
        return QPData(
            self._P, self._q.copy(), self._A.copy(), self._l.copy(), self._u.copy(), self._n_eq
        )

    def solve(self) -> QPSolution:
        """The wrapped solver's answer, refined where it fell short of the tier, then judged.

        The allowed violation is ``RESIDUAL_FACTOR · tolerance · max(1, ‖A z‖∞)``: at a
        feasible point the active bounds are of the size of ``A z``.

        Returns
        -------
        QPSolution
            The answer, with ``info["primal_residual"]`` (the worst row violation) when it is
            solved, and ``info["refined"]`` when it was refined (iterations and time summed).
            A ``solved`` answer that misses the allowance is ``solved_inaccurate``, or
            ``solver_error`` (NaN iterates) beyond :data:`INACCURATE_FACTOR` times it; one at
            the iteration limit stays ``max_iterations``. Non-finite data, a solver that is
            not set up or one that raised give ``solver_error`` with the reason.
        """
        n, m = self._P.shape[0], self._A.shape[0]
        if self._error or self._inner is None:
            raw = self._error or f"{self._name} is not set up"
            return nan_solution(n, m, QPStatus.SOLVER_ERROR, raw, 0.0)
        sol = self._guarded(self._inner.solve)
        if sol is None:
            return nan_solution(n, m, QPStatus.SOLVER_ERROR, self._error, 0.0)
        if sol.status not in _REFINABLE:
            return sol
        worst, bound = self._violation_of(sol)
        refine = getattr(self._inner, "refine", None)
        if not (sol.status is QPStatus.SOLVED and worst <= bound) and refine is not None:
            first = sol
            sol = self._guarded(refine, self.data())
            if sol is None:
                return nan_solution(n, m, QPStatus.SOLVER_ERROR, self._error, 0.0)
            sol = replace(
                sol,
                iterations=first.iterations + sol.iterations,
                solve_time_s=first.solve_time_s + sol.solve_time_s,
                info={**sol.info, "refined": True},
            )
            if sol.status not in _REFINABLE:
                return sol
            worst, bound = self._violation_of(sol)
        if sol.status is QPStatus.SOLVED and worst <= bound:
            # The dict ``finish`` made for this solve: one more entry, no copy of the result.
            sol.info["primal_residual"] = worst
            return sol
        refined = " after refinement" if sol.info.get("refined") else ""
        if sol.status is QPStatus.SOLVED and not worst <= INACCURATE_FACTOR * bound:
            worst_row = int(np.argmax(self._violation))  # the first NaN, if any
            raw = (
                f"{self._name} reported {sol.raw_status}{refined} but row {worst_row} of the QP "
                f"is violated by {self._violation[worst_row]:.3g} (allowed {bound:.3g})"
            )
            return nan_solution(
                n, m, QPStatus.SOLVER_ERROR, raw, sol.solve_time_s, sol.iterations, sol.info
            )
        if sol.status is QPStatus.MAX_ITERATIONS:
            return sol
        raw = (
            f"{self._name} reported {sol.raw_status}{refined}; worst row violated by "
            f"{worst:.3g} (allowed {bound:.3g})"
        )
        return replace(
            sol,
            status=QPStatus.SOLVED_INACCURATE,
            raw_status=raw,
            info={**sol.info, "primal_residual": worst},
        )

    def _violation_of(self, sol: QPSolution) -> tuple[float, float]:
        """``(worst row violation, allowed violation)`` of ``sol.x`` on the kept rows; the
        worst is NaN when ``x`` is (fixed buffers, SciPy's compiled kernel: this runs after
        every solve)."""
        n, m = self._P.shape[0], self._A.shape[0]
        Az, violation, A = self._Az, self._violation, self._A
        Az.fill(0.0)
        csc_matvec(m, n, A.indptr, A.indices, A.data, sol.x, Az)
        np.maximum(np.subtract(self._l, Az, out=violation), 0.0, out=violation)
        np.maximum(violation, np.subtract(Az, self._u, out=self._scratch), out=violation)
        largest = float(np.abs(Az, out=self._scratch).max(initial=0.0))
        bound = RESIDUAL_FACTOR * self._tolerance * max(1.0, largest)
        worst = float(violation.max(initial=0.0))
        if not math.isfinite(float(sol.x.sum())):
            worst = math.nan
        return worst, bound


def residual_tolerance(plugin: SolverPlugin, settings: SolverSettings) -> float:
    """The feasibility tolerance the checks hold ``plugin``'s answers to.

    The plugin's own ``residual_tolerance(settings)`` where it has one (a named profile
    states its tolerances in the solver's options), else the accuracy tier's.

    Parameters
    ----------
    plugin : SolverPlugin
        The plugin.
    settings : SolverSettings
        Its resolved settings.

    Returns
    -------
    float
        The tolerance (1e-3, 1e-6 or 1e-9 for the tiers).

    Raises
    ------
    ValueError
        For an accuracy that is neither a tier nor resolved by the plugin.
    """
    own = getattr(plugin, "residual_tolerance", None)
    if own is not None:
        return float(own(settings))
    if settings.accuracy not in ACCURACY_TIERS:
        raise ValueError(
            f"accuracy {settings.accuracy!r} is not a tier of {sorted(ACCURACY_TIERS)}"
        )
    return ACCURACY_TIERS[settings.accuracy]


class CheckedPlugin:
    """A plugin whose every persistent solver is a :class:`CheckedSolver`.

    The registry loads every plugin through this wrapper, so that no plugin, shipped or
    third-party, can hand an unchecked answer to the controller. Every other attribute is the
    wrapped plugin's.

    Parameters
    ----------
    plugin : SolverPlugin
        Any :class:`~impc_framework.solvers.protocol.SolverPlugin`.
    """

    def __init__(self, plugin: SolverPlugin) -> None:
        self.plugin = plugin

    def __getattr__(self, name: str) -> Any:
        # Only for attributes not found on the wrapper: a copy or an unpickling asks before
        # ``plugin`` is set.
        if name == "plugin":
            raise AttributeError(name)
        return getattr(self.plugin, name)

    def __repr__(self) -> str:
        return f"CheckedPlugin({self.plugin!r})"

    def setup(self, qp: QPData, settings: SolverSettings) -> CheckedSolver:
        """The plugin's persistent solver for ``qp``, wrapped in the checks.

        Parameters
        ----------
        qp : QPData
            The first QP.
        settings : SolverSettings
            The plugin's resolved settings; they give the checks' tolerance
            (:func:`residual_tolerance`).

        Returns
        -------
        CheckedSolver
            The wrapped solver.

        Raises
        ------
        ValueError
            For an accuracy that is neither a tier nor resolved by the plugin.
        """
        plugin = self.plugin
        tolerance = residual_tolerance(plugin, settings)
        return CheckedSolver(lambda data: plugin.setup(data, settings), qp, tolerance, plugin.name)


def checked(plugin: SolverPlugin) -> CheckedPlugin:
    """``plugin`` behind :class:`CheckedPlugin` (unchanged when it is one already).

    Parameters
    ----------
    plugin : SolverPlugin
        The plugin.

    Returns
    -------
    CheckedPlugin
        The wrapped plugin.
    """
    return plugin if isinstance(plugin, CheckedPlugin) else CheckedPlugin(plugin)
