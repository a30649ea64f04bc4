"""DAQP (dual active set, dense) on the condensed QP: the states eliminated through the
equality rows, with a persistent, hot-started DAQP workspace.

Generic from :class:`QPData`, checked at set-up: the equality rows come first and their
block on the first ``n_eq`` variables (the states ``x``) is unit lower-triangular, ``E_x``.
Then ``x = x̂ + S w`` for the other variables ``w`` (inputs, slacks), with
``[S | x̂] = E_x⁻¹ [−E_w | b]`` by one triangular solve, and with ``z = T w + t``,
``T = [S; I]``, ``t = [x̂; 0]`` the QP becomes (Eq. (16) in the inputs alone)

    minimize ½ wᵀ H w + fᵀ w   s.t.   lo ≤ w ≤ hi,   l_I − A_I t ≤ A_I T w ≤ u_I − A_I t

``H = Tᵀ P T``, ``f = Tᵀ (P t + q)``; single-entry rows on ``w`` become DAQP's simple
bounds (:class:`BoundRows`), the other inequality rows ``I`` stay rows. The slacks ω stay
variables with their weight S: turning them into DAQP's soft constraints would change the
cost of a violation from the paper's ``S (ω − ω_r)²``.

Every iteration rebuilds ``H``, ``f`` and the rows (dense; ``A_k``, ``B_k`` change ``S``):
O(N³) work. Measured (``benchmarks/lean_qp.py``, the paper's closed-loop QPs, mid tier):
DAQP's own time is 5 µs at N = 12 and 16 µs at N = 24, but update + solve take 1.6× and
2.6× PIQP's, the condensing and DAQP's refactorization of the new dense ``H`` dominating;
what it buys is an exact active-set answer (cost within 1e-12 of a tight solve, at any tier).
DAQP's answer is mapped back to ``z`` and, like every plugin's, tested against the original
rows by :class:`CheckedSolver`: an updated DAQP workspace reports success on an infeasible QP
(measured: exit flag 1 on ``5 ≤ z₁ + z₂ ≤ 1``), so a failed check here first asks a fresh
DAQP solve for its status.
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

_BLAS = ThreadpoolController()

_STATUS = {
    1: QPStatus.SOLVED,
    2: QPStatus.SOLVED,  # soft optimal: never reached, no soft constraints are set
    -1: QPStatus.INFEASIBLE,
    -2: QPStatus.SOLVER_ERROR,  # cycling
    -3: QPStatus.DUAL_INFEASIBLE,
    -4: QPStatus.MAX_ITERATIONS,
    -5: QPStatus.SOLVER_ERROR,  # non-convex
    -6: QPStatus.SOLVER_ERROR,  # overdetermined initial active set
    -7: QPStatus.TIME_LIMIT,
}


class DAQPPlugin(PluginBase):
    """DAQP ≥ 0.6 on the condensed QP. Defaults: 1000 iterations, otherwise DAQP's own.

    Tiers set ``primal_tol`` to the tier's tolerance (DAQP's ``dual_tol`` stays 1e-12).
    ``max_iter`` is the plugin's name for DAQP's ``iter_limit`` (one name across plugins).
    Warm start: DAQP's workspace keeps the last active set between solves. Reported time:
    DAQP's ``solve_time``; condensing (triangular solve, ``H``, the rows) is the framework's.
    """

    name = "daqp"
    module = "daqp"
    distribution = "daqp"
    cvxpy_name = "DAQP"
    defaults: ClassVar[dict[str, Any]] = {"max_iter": 1000}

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
        options = dict(settings.options)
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
    A: sp.csc_matrix, rows: np.ndarray, columns: slice, stride: int
) -> tuple[np.ndarray, np.ndarray]:
    """Where the nonzeros of ``A[rows, columns]`` go in a dense C-order block of row length
    ``stride``: ``(positions in A.data, flat positions in the block)``."""
    position = np.full(A.shape[0], -1)
    position[rows] = np.arange(rows.size)
    col = np.repeat(np.arange(A.shape[1]), np.diff(A.indptr))
    entries = np.flatnonzero(
        (position[A.indices] >= 0) & (col >= columns.start) & (col < columns.stop)
    )
    flat = position[A.indices[entries]] * stride + col[entries] - columns.start
    return entries, flat


class _DAQPSolver:
    def __init__(self, qp: QPData, settings: SolverSettings) -> None:
        import daqp

        self._daqp = daqp
        self.n, self.m = qp.n_var, qp.n_con
        self._pattern = RowPattern(qp.l, qp.u)
        n_x = _condensable(qp, self._pattern)
        self._n_x, n_w = n_x, qp.n_var - n_x
        options = dict(settings.options)
        options["iter_limit"] = options.pop("max_iter")
        self._options = options
        A = qp.A
        eq = self._pattern.eq
        states, others = slice(0, n_x), slice(n_x, self.n)
        self._bounds = BoundRows(A, self._pattern, columns=np.arange(self.n) >= n_x)
        kept = self._bounds.kept
        # Dense blocks filled by one gather and one scatter each from the nonzeros of A.
        self._E_plan = _scatter_plan(A, eq, states, n_x)
        self._Ew_plan = _scatter_plan(A, eq, others, n_w + 1)
        self._Iw_plan = _scatter_plan(A, kept, others, n_w)
        # The rows' state part stays sparse (CSR, values gathered in place): a product with S.
        tags = np.arange(1, A.nnz + 1, dtype=float)  # 1-based positions in A.data
        I_x = sp.csc_matrix((tags, A.indices, A.indptr), A.shape).tocsr()[kept][:, states]
        I_x.sort_indices()
        self._Ix_index = I_x.data.astype(np.intp) - 1
        self._I_x = I_x
        P = (qp.P + sp.triu(qp.P, 1).T).tocsc()
        self._P, self._A_indices, self._A_indptr = P, A.indices.copy(), A.indptr.copy()
        P_xx = P[states, states]
        # The CFTOC's state weights are diagonal: a scaling instead of a product.
        self._p_xx = P_xx.diagonal() if (P_xx - sp.diags(P_xx.diagonal())).nnz == 0 else None
        self._P_xx = P_xx.toarray()
        P_xw = P[states, others]
        self._P_xw = P_xw.toarray() if P_xw.nnz else None
        self._P_ww = P[others, others].toarray()
        self._q = qp.q.copy()
        self._Ax, self._l, self._u = A.data.copy(), qp.l.copy(), qp.u.copy()
        self._E = np.zeros((n_x, n_x))
        self._rhs = np.zeros((n_x, n_w + 1))
        self._C = np.zeros((kept.size, n_w))
        self._offset = np.zeros(kept.size)
        self._upper, self._lower = np.empty(n_w + kept.size), np.empty(n_w + kept.size)
        self._sense = np.zeros(n_w + kept.size, dtype=np.int32)
        self._model = daqp.Model()
        self._ready = False
        self._condense()

    def _condense(self) -> None:
        """``H, f``, the condensed rows and their bounds for the current data.

        BLAS runs on one thread: these matrices are ~100 × 100, and threaded OpenBLAS spent
        78 ms instead of 1.5 ms on one triangular solve at N = 24 on a loaded 2-core machine.
        """
        with _BLAS.limit(limits=1, user_api="blas"):
            self._condense_single_threaded()

    def _condense_single_threaded(self) -> None:
        n_x, Ax = self._n_x, self._Ax
        E, rhs, C = self._E, self._rhs, self._C
        entries, flat = self._E_plan
        E.flat[flat] = Ax[entries]
        if not np.all(np.diagonal(E) == 1.0):
            raise ValueError("daqp: the states' equality block must keep a unit diagonal")
        entries, flat = self._Ew_plan
        rhs.flat[flat] = -Ax[entries]
        rhs[:, -1] = self._l[:n_x]
        solved, _ = dtrtrs(E, rhs, lower=1, unitdiag=1)
        S = np.ascontiguousarray(solved[:, :-1])
        x_hat = solved[:, -1].copy()
        if self._p_xx is not None:
            PS, Px_hat = self._p_xx[:, None] * S, self._p_xx * x_hat
        else:
            PS, Px_hat = self._P_xx @ S, self._P_xx @ x_hat
        self._H = S.T @ PS + self._P_ww
        self._f = S.T @ (Px_hat + self._q[:n_x]) + self._q[n_x:]
        if self._P_xw is not None:
            cross = S.T @ self._P_xw
            self._H += cross + cross.T
            self._f += self._P_xw.T @ x_hat
        entries, flat = self._Iw_plan
        C.fill(0.0)
        C.flat[flat] = Ax[entries]
        I_x = self._I_x
        np.take(Ax, self._Ix_index, out=I_x.data, mode="clip")
        n_rows, n_w = C.shape
        csr_matvecs(n_rows, n_x, n_w, I_x.indptr, I_x.indices, I_x.data, S.ravel(), C.ravel())
        self._offset.fill(0.0)
        csr_matvec(n_rows, n_x, I_x.indptr, I_x.indices, I_x.data, x_hat, self._offset)
        kept = self._bounds.kept
        self._bounds.update(Ax, self._l, self._u)
        self._upper[:n_w] = self._bounds.upper[n_x:]
        self._lower[:n_w] = self._bounds.lower[n_x:]
        np.subtract(self._u[kept], self._offset, out=self._upper[n_w:])
        np.subtract(self._l[kept], self._offset, out=self._lower[n_w:])
        self._S, self._x_hat = S, x_hat

    def update(self, *, q=None, l=None, u=None, Px=None, Ax=None) -> None:
        if Px is not None:
            raise ValueError("daqp: P is condensed once at set-up; a new P needs a new set-up")
        if l is not None or u is not None:
            self._pattern.check(self._l if l is None else l, self._u if u is None else u)
        for target, values in ((self._q, q), (self._l, l), (self._u, u), (self._Ax, Ax)):
            if values is not None:
                target[:] = values
        self._condense()
        if self._ready:
            self._model.update(
                H=self._H, f=self._f, A=self._C, bupper=self._upper, blower=self._lower
            )

    def _fresh(self) -> tuple[Any, ...]:
        return self._daqp.solve(
            self._H, self._f, self._C, self._upper, self._lower, self._sense, **self._options
        )

    def solve(self) -> QPSolution:
        start = time.perf_counter()
        if not self._ready:
            flag, _ = self._model.setup(
                self._H, self._f, self._C, self._upper, self._lower, self._sense
            )
            self._model.settings = self._options
            self._ready = flag >= 0
        if self._ready:
            w, fval, flag, info = self._model.solve()
            if flag > 0 and self._violates(w):
                w, fval, flag, info = self._fresh()
        else:
            w, fval, flag, info = self._fresh()
        wall = time.perf_counter() - start
        status = status_from_table(_STATUS, int(flag))
        if status is not QPStatus.SOLVED:
            self._ready = False  # a workspace that failed is set up again
        w = np.array(w, dtype=float)
        z = np.concatenate([self._S @ w + self._x_hat, w])
        lam = np.array(info["lam"], dtype=float)
        state = (self._bounds.snapshot(), self._Ax.copy(), self._q.copy(), z)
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

    def _violates(self, w: np.ndarray) -> bool:
        tolerance = 10.0 * self._options["primal_tol"]
        n_w = self._H.shape[0]
        rows = primal_violation(self._C @ w, self._lower[n_w:], self._upper[n_w:])
        box = primal_violation(w, self._lower[:n_w], self._upper[:n_w])
        return bool(max(rows.max(initial=0.0), box.max(initial=0.0)) > tolerance)

    def _duals(
        self, lam: np.ndarray, bounds: tuple, Ax: np.ndarray, q: np.ndarray, z: np.ndarray
    ) -> np.ndarray:
        """OSQP-form ``y``: DAQP's multipliers on the rows and bounds (same sign convention),
        and the equality rows' from the stationarity of the states,
        ``E_xᵀ y_E = −(P z + q + A_Iᵀ y_I)_x`` (the bounds act on ``w`` only)."""
        n_x, n_w = self._n_x, self._H.shape[0]
        A = sp.csc_matrix((Ax, self._A_indices, self._A_indptr), (self.m, self.n))
        y = np.zeros(self.m)
        y[self._bounds.kept] = lam[n_w:]
        w_bounds = np.zeros(self.n)
        w_bounds[n_x:] = lam[:n_w]
        y += self._bounds.duals(w_bounds, self.m, bounds)
        gradient = self._P @ z + q + A.T @ y
        E_x = A[:n_x, :n_x].toarray()
        y[:n_x] = dtrtrs(E_x, -gradient[:n_x], lower=1, trans=1, unitdiag=1)[0]
        return y
