"""DAQP (dual active set, dense) on the condensed QP, with a persistent, hot-started workspace.

The states are eliminated through the equality rows (``z = T v + t`` with ``x = x̂ + S v`` for
the kept variables ``v``, the inputs), so that the QP becomes Eq. (16) in the inputs alone,

    minimize ½ vᵀ H v + fᵀ v   s.t.   lo ≤ v ≤ hi,   l_I − A_I t ≤ A_I T v ≤ u_I − A_I t

and the slacks of single rows (the ω of the relaxed DHOCBF rows, Eq. (14)) become DAQP's soft
constraints, which is the same QP, not an approximation (the option ``soft_slacks``). Every
iteration rebuilds the dense problem, O(N³) work; what it buys is an exact active-set answer.
:class:`_DAQPSolver` says how the condensing and the soft rows work; docs/choices.md, "DAQP
plugin", what they cost and gain.
"""

from __future__ import annotations

import inspect
import time
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dtrtrs
from scipy.sparse._sparsetools import csr_matvec, csr_matvecs
from threadpoolctl import ThreadpoolController

from impc_framework.errors import SpecError
from impc_framework.solvers import QPData, QPSolution, QPStatus, SolverSettings, status_from_table
from impc_framework.solvers.checks import primal_violation
from impc_solvers._base import BoundRows, PluginBase, RowPattern, finish

# The loaded BLAS libraries (NumPy's and SciPy's OpenBLAS), to run the condensing on one thread.
_BLAS = [lib for lib in ThreadpoolController().lib_controllers if lib.user_api == "blas"]
_SOFT = 8  # DAQP's sense flag of a soft constraint
# A soft row whose weight ρ = κ²/p is below this is a hard row: DAQP's answer went wrong at
# ρ ~ 1e-24 (N = 48, where κ carries (1 − γ)^k), and hard instead of soft moves the row's
# value by at most ρ |λ|, λ its multiplier.
_HARD_RHO = 1e-12

_STATUS = {
    1: QPStatus.SOLVED,
    2: QPStatus.SOLVED,  # optimal with a soft row violated: a slack away from ω_r
    -1: QPStatus.INFEASIBLE,
    -2: QPStatus.SOLVER_ERROR,  # cycling
    -3: QPStatus.DUAL_INFEASIBLE,
    -4: QPStatus.MAX_ITERATIONS,
    -5: QPStatus.SOLVER_ERROR,  # non-convex
    -6: QPStatus.SOLVER_ERROR,  # overdetermined initial active set
    -7: QPStatus.TIME_LIMIT,
}


class DAQPPlugin(PluginBase):
    """DAQP ≥ 0.6 on the condensed QP: 1000 iterations, otherwise DAQP's own defaults.

    Tiers set ``primal_tol`` to the tier's tolerance (DAQP's ``dual_tol`` stays 1e-12).
    ``max_iter`` is the plugin's name for DAQP's ``iter_limit`` (one name across plugins).
    Warm start: DAQP's workspace keeps the last active set between solves. Reported time:
    DAQP's ``solve_time``; condensing (triangular solve, ``H``, the rows) is the framework's.

    ``soft_slacks`` (the plugin's own option, not DAQP's): the slacks of single rows as soft
    constraints (see the module); ``False`` keeps them as variables of the dense problem.
    """

    name = "daqp"
    module = "daqp"
    distribution = "daqp"
    cvxpy_name = "DAQP"
    defaults: ClassVar[dict[str, Any]] = {"max_iter": 1000, "soft_slacks": True}

    def tier_options(self, tolerance: float) -> dict[str, Any]:
        return {"primal_tol": tolerance}

    def native_options(self) -> dict[str, Any]:
        import daqp

        # DAQP's settings are keyword arguments of daqp.solve (iter_limit is ``max_iter``).
        data = {"H", "f", "A", "bupper", "blower", "sense", "break_points", "is_avi"}
        data |= {"primal_start", "dual_start"}
        params = inspect.signature(daqp.solve).parameters.values()
        options = {p.name: p.default for p in params if p.name not in data}
        options["max_iter"] = options.pop("iter_limit")
        return options

    def cvxpy_options(self, settings: SolverSettings) -> dict[str, Any]:
        options = {k: v for k, v in settings.options.items() if k != "soft_slacks"}
        options["iter_limit"] = options.pop("max_iter")
        return options

    def build(self, qp: QPData, settings: SolverSettings) -> _DAQPSolver:
        return _DAQPSolver(qp, settings)


def _condensable(qp: QPData, pattern: RowPattern) -> int:
    """The number of states ``n_x``; a :class:`SpecError` saying what is missing otherwise."""
    n_x = pattern.eq.size
    if n_x == 0 or n_x >= qp.n_var or not np.array_equal(pattern.eq, np.arange(n_x)):
        raise SpecError(
            "solver",
            "daqp",
            "condensing needs the equality rows first and fewer of them than variables "
            f"(equality rows {pattern.eq.tolist()[:8]}…, {qp.n_var} variables)",
        )
    block = sp.coo_matrix(qp.A[:n_x, :n_x])
    diagonal = np.zeros(n_x, dtype=bool)
    diagonal[block.row[block.row == block.col]] = True
    if (block.col > block.row).any() or not diagonal.all():
        raise SpecError(
            "solver",
            "daqp",
            "condensing needs the equality rows' block on the first variables (the states) "
            "to be lower-triangular with a structural diagonal",
        )
    return n_x


def _scatter_plan(
    A: sp.csc_matrix, rows: np.ndarray, columns: np.ndarray, stride: int
) -> tuple[np.ndarray, np.ndarray]:
    """Where the nonzeros of ``A[rows, columns]`` go in a dense C-order block of row length
    ``stride``: ``(positions in A.data, flat positions in the block)``."""
    position = np.full(A.shape[0], -1)
    position[rows] = np.arange(rows.size)
    column = np.full(A.shape[1], -1)
    column[columns] = np.arange(columns.size)
    col = column[np.repeat(np.arange(A.shape[1]), np.diff(A.indptr))]
    entries = np.flatnonzero((position[A.indices] >= 0) & (col >= 0))
    flat = position[A.indices[entries]] * stride + col[entries]
    return entries, flat


def _soft_slacks(
    A: sp.csc_matrix, P: sp.csc_matrix, rows: np.ndarray, first: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The slacks of single rows among the variables from ``first`` on: ``(columns, their
    rows' positions in rows, their entries in A.data)``.

    A slack has one structural entry in ``A``, in one of ``rows``, shared with no other
    slack, and one in the full symmetric ``P``, on the diagonal and positive.
    """
    n = A.shape[1]
    candidates = np.arange(first, n)
    one_entry = np.diff(A.indptr)[candidates] == 1
    diagonal = np.diff(P.indptr)[candidates] == 1
    candidates = candidates[one_entry & diagonal]
    p_first = P.indptr[candidates]
    candidates = candidates[(P.indices[p_first] == candidates) & (P.data[p_first] > 0)]
    entries = A.indptr[candidates]
    position = np.full(A.shape[0], -1)
    position[rows] = np.arange(rows.size)
    where = position[A.indices[entries]]
    shared = np.bincount(where[where >= 0], minlength=rows.size)
    ok = (where >= 0) & (shared[np.maximum(where, 0)] == 1)
    return candidates[ok], where[ok], entries[ok]


class _DAQPSolver:
    """The condensed QP of one sparsity pattern in a persistent DAQP workspace.

    Generic from :class:`QPData`, checked at set-up: the equality rows come first and their
    block on the first ``n_eq`` variables (the states ``x``) is unit lower-triangular, ``E_x``.
    Then ``x = x̂ + S v`` for the kept variables ``v`` (the inputs, and any other variable that
    is not a soft slack), with ``[S | x̂] = E_x⁻¹ [−E_v | b]`` by one triangular solve, and with
    ``z = T v + t``, ``T = [S; I]``, ``t = [x̂; 0]`` the QP becomes (Eq. (16) in the inputs
    alone)

        minimize ½ vᵀ H v + fᵀ v   s.t.   lo ≤ v ≤ hi,   l_I − A_I t ≤ A_I T v ≤ u_I − A_I t

    ``H = Tᵀ P T``, ``f = Tᵀ (P t + q)``; single-entry rows on ``v`` become DAQP's simple
    bounds (:class:`BoundRows`), the other inequality rows ``I`` stay rows.

    **Soft slacks** (the plugin's option ``soft_slacks``, on by default). A variable that
    appears in one inequality row alone, with a cost ``½ p ω² + q_ω ω`` of its own (no other
    entry of ``P`` in its column) and no bound, is a slack of that row: the ω of the relaxed
    DHOCBF rows (Eq. (14)). For the row ``l ≤ t(v) + κ ω ≤ u`` its optimal value given ``v`` is
    ``ω_r = −q_ω/p`` moved just as far as the row needs, so ω leaves the QP and the row becomes
    the soft row ``l − κ ω_r ≤ t(v) ≤ u − κ ω_r`` whose violation ``d`` costs ``½ p d²/κ²``:
    DAQP's soft constraint with reciprocal weight ``ρ = κ²/p``. That is the same QP, not an
    approximation: the solution's ω is recovered from its row, and the objective is the full
    QP's at the full ``z``. A row whose ``ρ`` is (nearly) 0 at an update (``ψ_0(x_0) = 0``, or
    ``κ`` carrying ``(1 − γ)^k`` far along a long horizon) is a hard row for that QP. A QP with
    variables that have no curvature (the elastic box's L1 slacks) keeps its slacks as
    variables.

    Every update rebuilds ``H``, ``f`` and the rows (dense; ``A_k``, ``B_k`` change ``S``):
    O(N³) work, the condensing and DAQP's refactorization of the new dense ``H`` dominating.
    What it buys is an exact active-set answer (cost within 1e-12 of a tight solve, at any
    tier). DAQP's answer is mapped back to ``z`` and, like every plugin's, tested against the
    original rows by :class:`CheckedSolver`; because an updated DAQP workspace can report
    success on an infeasible QP, a failed check here first asks a fresh DAQP solve for its
    status.

    Parameters
    ----------
    qp : QPData
        The first QP.
    settings : SolverSettings
        The plugin's settings (``max_iter`` is DAQP's ``iter_limit``).

    Raises
    ------
    SpecError
        When the QP cannot be condensed (equality rows not first, or their block on the
        states not lower-triangular with a structural diagonal).
    """

    def __init__(self, qp: QPData, settings: SolverSettings) -> None:
        import daqp

        self._daqp = daqp
        self.n, self.m = qp.n_var, qp.n_con
        self._pattern = RowPattern(qp.l, qp.u)
        n_x = _condensable(qp, self._pattern)
        self._n_x = n_x
        options = dict(settings.options)
        options["iter_limit"] = options.pop("max_iter")
        soft = options.pop("soft_slacks", True)
        self._options = options
        A = qp.A
        eq = self._pattern.eq
        states = np.arange(n_x)
        self._bounds = BoundRows(A, self._pattern, columns=np.arange(self.n) >= n_x)
        kept = self._bounds.kept
        P = (qp.P + sp.triu(qp.P, 1).T).tocsc()
        none = (np.zeros(0, dtype=int),) * 3
        slacks, rows, entries = _soft_slacks(A, P, kept, n_x) if soft else none
        self._v = np.setdiff1d(np.arange(n_x, self.n), slacks)
        if slacks.size and not np.all(np.diff(P.indptr)[self._v] > 0):
            # Variables without curvature (the elastic box's L1 slacks): DAQP's regularization
            # of the singular H with soft rows left their bounds 1.2e-7 short at the high
            # tier (1e-9) on the double integrator; as variables they are exact.
            slacks, rows, entries = none
            self._v = np.arange(n_x, self.n)
        self._slacks, self._soft_rows, self._kappa_entries = slacks, rows, entries
        self._p = P.diagonal()[slacks]
        n_v = self._v.size
        # Dense blocks filled by one gather and one scatter each from the nonzeros of A.
        self._E_plan = _scatter_plan(A, eq, states, n_x)
        self._Ev_plan = _scatter_plan(A, eq, self._v, n_v + 1)
        self._Iv_plan = _scatter_plan(A, kept, self._v, n_v)
        # The rows' state part stays sparse (CSR, values gathered in place): a product with S.
        tags = np.arange(1, A.nnz + 1, dtype=float)  # 1-based positions in A.data
        I_x = sp.csc_matrix((tags, A.indices, A.indptr), A.shape).tocsr()[kept][:, :n_x]
        I_x.sort_indices()
        self._Ix_index = I_x.data.astype(np.intp) - 1
        self._I_x = I_x
        self._P, self._A_indices, self._A_indptr = P, A.indices.copy(), A.indptr.copy()
        P_xx = P[:n_x, :n_x]
        # The CFTOC's state weights are diagonal: a scaling instead of a product.
        self._p_xx = P_xx.diagonal() if (P_xx - sp.diags(P_xx.diagonal())).nnz == 0 else None
        self._P_xx = P_xx.toarray()
        P_xv = P[:n_x][:, self._v]
        self._P_xv = P_xv.toarray() if P_xv.nnz else None
        self._P_vv = P[self._v][:, self._v].toarray()
        self._q = qp.q.copy()
        self._Ax, self._l, self._u = A.data.copy(), qp.l.copy(), qp.u.copy()
        self._E = np.zeros((n_x, n_x))
        self._rhs = np.zeros((n_x, n_v + 1))
        self._C = np.zeros((kept.size, n_v))
        self._offset = np.zeros(kept.size)
        self._upper, self._lower = np.empty(n_v + kept.size), np.empty(n_v + kept.size)
        self._sense = np.zeros(n_v + kept.size, dtype=np.int32)
        self._rho = np.ones(n_v + kept.size)
        self._kappa, self._omega_ref = np.zeros(slacks.size), np.zeros(slacks.size)
        self._hard = np.zeros(slacks.size, dtype=bool)  # soft rows that are hard now (ρ tiny)
        self._model = daqp.Model()
        self._ready = False
        self._condense()

    def _condense(self) -> None:
        """``H, f``, the condensed rows, their bounds and the soft rows' weights for the data.

        BLAS runs on one thread (these matrices are ~100 × 100), set through the libraries'
        own setters rather than ``ThreadpoolController.limit``, whose context costs a large
        share of a condensing (docs/choices.md, "DAQP plugin").
        """
        threads = [lib.get_num_threads() for lib in _BLAS]
        for lib in _BLAS:
            lib.set_num_threads(1)
        try:
            self._condense_single_threaded()
        finally:
            for lib, count in zip(_BLAS, threads, strict=True):
                lib.set_num_threads(count)
        self._soften()

    def _condense_single_threaded(self) -> None:
        n_x, Ax = self._n_x, self._Ax
        E, rhs, C = self._E, self._rhs, self._C
        entries, flat = self._E_plan
        E.flat[flat] = Ax[entries]
        if not np.all(np.diagonal(E) == 1.0):
            raise ValueError("daqp: the states' equality block must keep a unit diagonal")
        entries, flat = self._Ev_plan
        rhs.flat[flat] = -Ax[entries]
        rhs[:, -1] = self._l[:n_x]
        solved, _ = dtrtrs(E, rhs, lower=1, unitdiag=1)
        S = np.ascontiguousarray(solved[:, :-1])
        x_hat = solved[:, -1].copy()
        if self._p_xx is not None:
            PS, Px_hat = self._p_xx[:, None] * S, self._p_xx * x_hat
        else:
            PS, Px_hat = self._P_xx @ S, self._P_xx @ x_hat
        self._H = S.T @ PS + self._P_vv
        self._f = S.T @ (Px_hat + self._q[:n_x]) + self._q[self._v]
        if self._P_xv is not None:
            cross = S.T @ self._P_xv
            self._H += cross + cross.T
            self._f += self._P_xv.T @ x_hat
        entries, flat = self._Iv_plan
        C.fill(0.0)
        C.flat[flat] = Ax[entries]
        I_x = self._I_x
        np.take(Ax, self._Ix_index, out=I_x.data, mode="clip")
        n_rows, n_v = C.shape
        csr_matvecs(n_rows, n_x, n_v, I_x.indptr, I_x.indices, I_x.data, S.ravel(), C.ravel())
        self._offset.fill(0.0)
        csr_matvec(n_rows, n_x, I_x.indptr, I_x.indices, I_x.data, x_hat, self._offset)
        kept = self._bounds.kept
        self._bounds.update(Ax, self._l, self._u)
        self._upper[:n_v] = self._bounds.upper[self._v]
        self._lower[:n_v] = self._bounds.lower[self._v]
        np.subtract(self._u[kept], self._offset, out=self._upper[n_v:])
        np.subtract(self._l[kept], self._offset, out=self._lower[n_v:])
        self._S, self._x_hat = S, x_hat

    def _soften(self) -> None:
        """The soft rows' bounds shifted by ``κ ω_r``, their weights ``κ²/p`` and senses
        (soft, or hard where ``ρ`` is below :data:`_HARD_RHO`)."""
        if not self._slacks.size:
            return
        kappa, omega_ref = self._kappa, self._omega_ref
        np.take(self._Ax, self._kappa_entries, out=kappa, mode="clip")
        np.divide(self._q[self._slacks], -self._p, out=omega_ref)
        at = self._H.shape[0] + self._soft_rows
        shift = kappa * omega_ref
        self._upper[at] -= shift
        self._lower[at] -= shift
        rho = kappa**2 / self._p
        np.less(rho, _HARD_RHO, out=self._hard)
        self._rho[at] = np.where(self._hard, 1.0, rho)
        self._sense[at] = np.where(self._hard, 0, _SOFT)

    def update(self, *, q=None, l=None, u=None, Px=None, Ax=None) -> None:
        if Px is not None:
            raise ValueError("daqp: P is condensed once at set-up; a new P needs a new set-up")
        if l is not None or u is not None:
            self._pattern.check(self._l if l is None else l, self._u if u is None else u)
        for target, values in ((self._q, q), (self._l, l), (self._u, u), (self._Ax, Ax)):
            if values is not None:
                target[:] = values
        hard = self._hard.copy()
        self._condense()
        if self._ready:
            # A new sense resets DAQP's working set: only when a soft row turned hard or back.
            sense = None if np.array_equal(hard, self._hard) else self._sense.copy()
            self._model.update(
                H=self._H,
                f=self._f,
                A=self._C,
                bupper=self._upper,
                blower=self._lower,
                sense=sense,
            )
            if self._slacks.size:
                self._model.soft_weights(rho_l=self._rho, rho_u=self._rho)

    def _new_model(self) -> tuple[int, Any]:
        """A DAQP workspace set up from the current data: ``(setup flag, model)``."""
        model = self._daqp.Model()
        flag, _ = model.setup(
            self._H, self._f, self._C, self._upper, self._lower, self._sense.copy()
        )
        model.settings = self._options
        if self._slacks.size:
            model.soft_weights(rho_l=self._rho, rho_u=self._rho)
        return flag, model

    def solve(self) -> QPSolution:
        start = time.perf_counter()
        if not self._ready:
            flag, self._model = self._new_model()
            self._ready = flag >= 0
        w, fval, flag, info = self._model.solve() if self._ready else self._failed(flag)
        if flag > 0 and self._violates(w):
            flag, model = self._new_model()
            w, fval, flag, info = model.solve() if flag >= 0 else self._failed(flag)
        wall = time.perf_counter() - start
        status = status_from_table(_STATUS, int(flag))
        if status is not QPStatus.SOLVED:
            self._ready = False  # a workspace that failed is set up again
        lam = np.array(info["lam"], dtype=float)
        z, y_soft = self._full(np.array(w, dtype=float), lam)
        state = (self._bounds.snapshot(), self._Ax.copy(), self._q.copy(), z, y_soft)
        return finish(
            self.n,
            self.m,
            status,
            f"daqp exit flag {int(flag)}",
            z,
            lambda: self._duals(lam, *state),
            0.5 * z @ (self._P @ z) + self._q @ z,
            int(info["iterations"]),
            float(info["solve_time"]),
            {"wall_time_s": wall},
        )

    def _failed(self, flag: int) -> tuple[Any, ...]:
        """``solve()``'s result for a set-up that DAQP refused with ``flag`` (its bounds cross,
        its ``H`` is not positive definite): no point."""
        n = self._upper.size
        info = {"lam": np.full(n, np.nan), "iterations": 0, "solve_time": 0.0}
        return np.full(self._H.shape[0], np.nan), np.nan, flag, info

    def _full(self, v: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``z: (n,)`` from the kept variables ``v`` and DAQP's ``lam``, and the soft rows' ``y``.

        A soft row's ω is the one its row needs (``ω_r`` where the row holds), computed as a
        move from ``ω_r``, so that the row is met exactly and a row that holds gives ``ω_r``
        itself. Its multiplier is DAQP's λ where ``ρ |λ|`` accounts for the row's violation
        ``d`` to the tier's tolerance, else ``−p (ω − ω_r)/κ = −d/ρ``: ``d/ρ`` is imprecise
        when ρ is tiny, and DAQP may report λ = 0 on a row it left violated (docs/choices.md,
        "DAQP plugin"). A hard row (ρ tiny) has DAQP's λ, and its ω from ω's own
        stationarity, ``p (ω − ω_r) + κ λ = 0``, which moves the row by ρ |λ| into its
        feasible side.
        """
        z = np.empty(self.n)
        z[: self._n_x] = self._S @ v + self._x_hat
        z[self._v] = v
        if not self._slacks.size:
            return z, np.zeros(0)
        at, n_v, hard = self._soft_rows, self._H.shape[0], self._hard
        kept = self._bounds.kept[at]
        kappa, omega_ref, rho = self._kappa, self._omega_ref, self._rho[n_v + at]
        t = self._C[at] @ v + self._offset[at]  # the row without its slack
        at_ref = t + kappa * omega_ref
        move = np.clip(at_ref, self._l[kept], self._u[kept]) - at_ref  # κ (ω − ω_r)
        lam_soft = lam[n_v + at]
        accounted = np.abs(rho * lam_soft + move) <= self._options["primal_tol"]
        y_soft = np.where(accounted | hard, lam_soft, -move / rho)
        omega = np.where(hard, omega_ref - kappa * lam_soft / self._p, omega_ref)
        np.divide(move, kappa, out=move, where=~hard)
        omega[~hard] += move[~hard]
        z[self._slacks] = omega
        return z, y_soft

    def _violates(self, w: np.ndarray) -> bool:
        """Whether DAQP's ``w`` misses a hard row or bound by more than ten times the tier."""
        tolerance = 10.0 * self._options["primal_tol"]
        n_v = self._H.shape[0]
        rows = primal_violation(self._C @ w, self._lower[n_v:], self._upper[n_v:])
        rows[self._soft_rows[~self._hard]] = 0.0
        box = primal_violation(w, self._lower[:n_v], self._upper[:n_v])
        return bool(max(rows.max(initial=0.0), box.max(initial=0.0)) > tolerance)

    def _duals(
        self,
        lam: np.ndarray,
        bounds: tuple,
        Ax: np.ndarray,
        q: np.ndarray,
        z: np.ndarray,
        y_soft: np.ndarray,
    ) -> np.ndarray:
        """OSQP-form ``y``: DAQP's multipliers on the rows and bounds (same sign convention),
        the soft rows' of :meth:`_full`, and the equality rows' from the stationarity of the
        states, ``E_xᵀ y_E = −(P z + q + A_Iᵀ y_I)_x`` (the bounds act on ``v`` only)."""
        n_x, n_v = self._n_x, self._H.shape[0]
        A = sp.csc_matrix((Ax, self._A_indices, self._A_indptr), (self.m, self.n))
        y = np.zeros(self.m)
        y[self._bounds.kept] = lam[n_v:]
        y[self._bounds.kept[self._soft_rows]] = y_soft
        v_bounds = np.zeros(self.n)
        v_bounds[self._v] = lam[:n_v]
        y += self._bounds.duals(v_bounds, self.m, bounds)
        gradient = self._P @ z + q + A.T @ y
        E_x = A[:n_x, :n_x].toarray()
        y[:n_x] = dtrtrs(E_x, -gradient[:n_x], lower=1, trans=1, unitdiag=1)[0]
        return y
