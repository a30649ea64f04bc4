"""CVXPY's affine map from the parameters of Eq. (16) to the QP data, taken once."""

from __future__ import annotations

import cvxpy as cp
import cvxpy.settings as cps
import numpy as np
import scipy.sparse as sp
from scipy.sparse._sparsetools import csr_matvec

from impc_framework.solvers.protocol import QPData


class ParametricQP:
    """CVXPY's affine map from the parameter vector to OSQP-form QP data, taken once.

    For the compiled DPP problem, CVXPY's canonicalization is ``theta ↦ (P, q, A, b)`` with
    ``A z + b ∈ {0}^{n_eq} × R_+^{n_ineq}`` and ``theta`` the parameter values with a trailing 1.
    We keep the structurally nonzero rows of those tensors, fused into one CSR matrix whose
    rows are, in order, the nonzeros of ``A`` (CSC order), ``q`` (if any parameter enters
    it), ``l = −b`` and ``u = l`` on the equality rows: the data of a new ``theta`` is one
    sparse product written into a preallocated buffer, whose slices are ``Ax, q, l, u``
    (the inequality rows' ``u = +inf`` sits past the product's rows and is never touched).

    Parameters
    ----------
    problem : cvxpy.Problem
        A DPP-compliant QP (the CFTOC's), canonicalized here once for OSQP's form.

    Raises
    ------
    RuntimeError
        If the quadratic cost depends on a parameter (``P(theta)``): only ``q``, ``A``, ``l``
        and ``u`` may change.
    """

    def __init__(self, problem: cp.Problem) -> None:
        data, _, _ = problem.get_problem_data(cp.OSQP)
        prog = data[cps.PARAM_PROB]
        self.prog = prog
        n = prog.x.size
        m = prog.constr_size
        self.n_eq = prog.cone_dims.zero
        self.param_size = prog.total_param_size
        self.param_cols = dict(prog.param_id_to_col)
        self.var_cols = dict(prog.var_id_to_col)
        tensor_A = sp.csr_matrix(prog.A)
        rows = np.unique(tensor_A.nonzero()[0])
        entry_row, entry_col = rows % m, rows // m
        in_A = entry_col < n
        # CSC order: by column, then row.
        order = np.lexsort((entry_row[in_A], entry_col[in_A]))
        a_rows = rows[in_A][order]
        A_map = tensor_A[a_rows]
        r, c = entry_row[in_A][order], entry_col[in_A][order]
        self._A_pattern = sp.csc_matrix((np.ones(r.size), (r, c)), shape=(m, n))
        self._A_pattern.sort_indices()
        # l = −b: every row of the offset column, zero where structurally absent.
        l_map = -tensor_A[n * m + np.arange(m)]
        tensor_q = sp.csr_matrix(prog.q)
        q_map = tensor_q[:n]
        self._d_map = tensor_q[n]
        theta = self.theta_template()
        P_full = (
            sp.csr_matrix(prog.P @ theta).reshape((n, n), order="F")
            if prog.P is not None
            else sp.csr_matrix((n, n))
        )
        P_upper = sp.triu(sp.csc_matrix(P_full), format="csc")
        P_upper.eliminate_zeros()
        self.P = P_upper
        self.n_var, self.n_con = n, m
        if prog.P is not None and sp.csr_matrix(prog.P)[:, :-1].nnz:
            raise RuntimeError("CFTOC: the quadratic cost depends on parameters (P(theta))")
        # A linear cost with no parameter in it never needs an update.
        self.q_varies = bool(q_map[:, :-1].nnz)
        self._q_fixed = q_map @ theta
        blocks = [A_map, q_map] if self.q_varies else [A_map]
        self._map = sp.csr_matrix(sp.vstack([*blocks, l_map, l_map[: self.n_eq]], format="csr"))
        self._map.sort_indices()
        nnz = A_map.shape[0]
        q_end = nnz + (n if self.q_varies else 0)
        self._buffer = np.empty(q_end + 2 * m)
        self._buffer[q_end + m + self.n_eq :] = np.inf
        self._Ax = self._buffer[:nnz]
        self._q = self._buffer[nnz:q_end] if self.q_varies else self._q_fixed
        self._l = self._buffer[q_end : q_end + m]
        self._u = self._buffer[q_end + m :]
        self._mapped = self._buffer[: self._map.shape[0]]
        self._updates = {"Ax": self._Ax, "l": self._l, "u": self._u}
        if self.q_varies:
            self._updates["q"] = self._q

    def theta_template(self) -> np.ndarray:
        """A parameter vector of zeros with its trailing constant 1.

        Returns
        -------
        theta : (param_size + 1,) ndarray
            Zeros, and 1 in CVXPY's constant column.
        """
        theta = np.zeros(self.param_size + 1)
        theta[self.param_cols[-1]] = 1.0
        return theta

    def _evaluate(self, theta: np.ndarray) -> None:
        """``Ax, q, l, u`` for ``theta`` into the buffer: one sparse product, no allocation.

        SciPy's ``M @ theta`` always allocates its result; its compiled kernel
        ``csr_matvec`` (private, stable since SciPy 0.7) accumulates into a given array.
        """
        M = self._map
        self._mapped.fill(0.0)
        csr_matvec(M.shape[0], M.shape[1], M.indptr, M.indices, M.data, theta, self._mapped)

    def data(self, theta: np.ndarray) -> QPData:
        """QP data for a parameter vector; ``A`` shares one fixed sparsity pattern.

        Parameters
        ----------
        theta : (param_size + 1,) ndarray
            Parameter values in CVXPY's column layout, trailing 1 included.

        Returns
        -------
        QPData
            ``P, q, A, l, u`` (new vectors; ``P`` shared), the ``n_eq`` equality rows first.
        """
        self._evaluate(theta)
        return self.current_data()

    def vectors(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The parameter-dependent vectors for a parameter vector (copies).

        Parameters
        ----------
        theta : (param_size + 1,) ndarray
            Parameter values in CVXPY's column layout, trailing 1 included.

        Returns
        -------
        q : (n_var,) ndarray
            Linear cost.
        A_data : (A_nnz,) ndarray
            Nonzeros of ``A`` in its fixed CSC pattern.
        l : (n_con,) ndarray
            Row lower bounds.
        u : (n_con,) ndarray
            Row upper bounds (``+inf`` on the inequality rows).
        """
        self._evaluate(theta)
        return self.current_vectors()

    def updates(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        """What changes with ``theta``, as keywords of :meth:`QPSolver.update`.

        The only work of an iteration's update. The same dict of views into one buffer on
        every call (no allocation): the next call overwrites them, so a solver must copy what
        it keeps (every plugin does).

        Parameters
        ----------
        theta : (param_size + 1,) ndarray
            Parameter values in CVXPY's column layout, trailing 1 included.

        Returns
        -------
        dict of str to ndarray
            ``Ax`` ``(A_nnz,)``, ``l`` and ``u`` ``(n_con,)``, and ``q`` ``(n_var,)`` when a
            parameter enters it.
        """
        self._evaluate(theta)
        return self._updates

    # What another evaluation of the map (the compiled path) reads and writes.
    @property
    def map_matrix(self) -> sp.csr_matrix:
        """The fused map: ``mapped = map_matrix @ theta``."""
        return self._map

    @property
    def mapped(self) -> np.ndarray:
        """The buffer the map writes: ``A.data``, ``q`` (if it varies), ``l``, equality ``u``."""
        return self._mapped

    @property
    def A_nnz(self) -> int:
        """Number of structural nonzeros of ``A``."""
        return self._Ax.size

    @property
    def fixed_q(self) -> np.ndarray:
        """``q`` when no parameter enters it."""
        return self._q_fixed

    def current_updates(self) -> dict[str, np.ndarray]:
        """:meth:`updates`' views, for what :attr:`mapped` holds now.

        Returns
        -------
        dict of str to ndarray
            ``Ax``, ``l``, ``u`` (and ``q`` when it varies), views into the buffer.
        """
        return self._updates

    def current_vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The parameter-dependent vectors (copies) for what :attr:`mapped` holds now.

        Returns
        -------
        q : (n_var,) ndarray
            Linear cost.
        A_data : (A_nnz,) ndarray
            Nonzeros of ``A`` in its fixed CSC pattern.
        l : (n_con,) ndarray
            Row lower bounds.
        u : (n_con,) ndarray
            Row upper bounds.
        """
        return self._q.copy(), self._Ax.copy(), self._l.copy(), self._u.copy()

    def current_data(self) -> QPData:
        """The QP for what :attr:`mapped` holds now.

        Returns
        -------
        QPData
            ``P, q, A, l, u`` (new vectors; ``P`` shared), the ``n_eq`` equality rows first.
        """
        q, A_data, l, u = self.current_vectors()
        A = sp.csc_matrix(
            (A_data, self._A_pattern.indices, self._A_pattern.indptr), shape=self._A_pattern.shape
        )
        return QPData(self.P, q, A, l, u, n_eq=self.n_eq)
