"""The structure of a condensed QP: which entries of ``l ≤ A z ≤ u`` go where when the states
are eliminated through the equality rows and the slacks of single rows become soft rows.

Decided once from a QP's sparsity (:meth:`CondensingPlan.of`); the numbers of every
iteration are then gathers and small dense products (the DAQP plugin in Python, the generated
controller in C). The formulation is described in docs/choices.md ("DAQP on the condensed QP").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from impc_framework.errors import SpecError
from impc_framework.solvers.protocol import QPData


def _int(values: object) -> np.ndarray:
    return np.asarray(values, dtype=np.int64)


@dataclass(frozen=True)
class CondensingPlan:
    """Where each nonzero of ``A`` (an index into ``A.data``) and each cost entry goes.

    With ``E_x`` the equality rows' unit lower-triangular block on the states (the first
    ``n_x`` variables), ``x = x̂ + S v`` for the kept variables ``v`` and
    ``[S | x̂] = E_x⁻¹ [−E_v | l_eq]``. Single-entry inequality rows on ``v`` are its bounds;
    the other inequality rows (``rows``) are ``C v = C_v v + I_x S v`` against bounds shifted
    by ``I_x x̂``. A slack of one of those rows (one entry in ``A``, a positive diagonal of its
    own in ``P`` and no bound) leaves the QP as a soft row.

    Parameters
    ----------
    n_x : int
        States (equality rows).
    v : (n_v,) ndarray
        Columns of ``z`` kept.
    E_p, E_j, E_a : ndarray
        ``E_x`` strictly below its diagonal, CSR over the states: row pointers ``(n_x + 1,)``,
        columns and entries of ``A.data``.
    E_diag : (n_x,) ndarray
        The entries of ``A.data`` on ``E_x``'s diagonal (each must stay 1).
    Ev_row, Ev_col, Ev_a : ndarray
        The equality rows' entries on ``v``: state row, position in ``v``, entry.
    S_last : (n_x,) ndarray
        Row ``i`` of ``S`` is structurally zero from column ``S_last[i]`` on.
    P_xx : sparse (n_x, n_x)
        The states' block of the full symmetric ``P``.
    P_xv : sparse (n_x, n_v)
        The cross block.
    P_vv : (n_v, n_v) ndarray
        The kept variables' block, dense.
    bound_entry, bound_row, bound_var, bound_start : ndarray
        The single-entry rows (entry, row), grouped by variable (position in ``v`` and the
        first of its rows).
    rows : (n_rows,) ndarray
        The inequality rows kept as rows.
    Cv_p, Cv_j, Cv_a : ndarray
        Their entries on ``v``, CSR over ``rows``: pointers, position in ``v``, entry.
    Ix_p, Ix_j, Ix_a : ndarray
        Their entries on the states, CSR over ``rows``: pointers, state, entry.
    soft_col, soft_row, soft_a : ndarray
        Soft slacks: column in ``z``, position of their row in ``rows``, entry of ``κ``.
    soft_p : ndarray
        Their curvature ``p``.
    semidefinite : bool
        Whether a kept variable has no curvature (``P_vv`` singular: the elastic box's L1
        slacks), which soft rows are then never used for.
    """

    n_x: int
    v: np.ndarray
    E_p: np.ndarray
    E_j: np.ndarray
    E_a: np.ndarray
    E_diag: np.ndarray
    Ev_row: np.ndarray
    Ev_col: np.ndarray
    Ev_a: np.ndarray
    S_last: np.ndarray
    P_xx: sp.csc_matrix
    P_xv: sp.csc_matrix
    P_vv: np.ndarray
    bound_entry: np.ndarray
    bound_row: np.ndarray
    bound_var: np.ndarray
    bound_start: np.ndarray
    rows: np.ndarray
    Cv_p: np.ndarray
    Cv_j: np.ndarray
    Cv_a: np.ndarray
    Ix_p: np.ndarray
    Ix_j: np.ndarray
    Ix_a: np.ndarray
    soft_col: np.ndarray
    soft_row: np.ndarray
    soft_a: np.ndarray
    soft_p: np.ndarray
    semidefinite: bool

    @property
    def n_v(self) -> int:
        """Kept variables."""
        return int(self.v.size)

    @classmethod
    def of(cls, qp: QPData, *, soft_slacks: bool = True) -> CondensingPlan:
        """The plan of ``qp``'s sparsity (its values are not read, but for ``l = u``).

        Parameters
        ----------
        qp : QPData
            Equality rows first, their block on the first variables unit lower-triangular.
        soft_slacks : bool
            Make the slacks of single rows soft rows.

        Returns
        -------
        CondensingPlan

        Raises
        ------
        SpecError
            Field ``solver``, when the QP cannot be condensed this way.
        """
        A = sp.csc_matrix(qp.A)
        A.sort_indices()
        l, u = np.asarray(qp.l, dtype=float), np.asarray(qp.u, dtype=float)
        m, n = A.shape
        is_eq = np.isfinite(l) & (l == u)
        eq = np.flatnonzero(is_eq)
        ineq = np.flatnonzero(~is_eq & (np.isfinite(l) | np.isfinite(u)))
        n_x = eq.size
        if n_x == 0 or n_x >= n or not np.array_equal(eq, np.arange(n_x)):
            raise SpecError(
                "solver",
                "daqp",
                "condensing needs the equality rows first and fewer of them than variables "
                f"(equality rows {eq.tolist()[:8]}…, {n} variables)",
            )
        entry_col = np.repeat(np.arange(n), np.diff(A.indptr))
        entry_row = A.indices
        entries = np.arange(A.nnz)
        in_E = (entry_row < n_x) & (entry_col < n_x)
        diagonal = in_E & (entry_row == entry_col)
        if (in_E & (entry_col > entry_row)).any() or np.bincount(
            entry_row[diagonal], minlength=n_x
        ).min(initial=1) == 0:
            raise SpecError(
                "solver",
                "daqp",
                "condensing needs the equality rows' block on the first variables (the states) "
                "to be lower-triangular with a structural diagonal",
            )
        E_diag = np.zeros(n_x, dtype=np.int64)
        E_diag[entry_row[diagonal]] = entries[diagonal]
        lower = in_E & ~diagonal
        order = np.lexsort((entry_col[lower], entry_row[lower]))
        E_rows, E_cols, E_ents = (x[lower][order] for x in (entry_row, entry_col, entries))
        E_p = np.concatenate([[0], np.cumsum(np.bincount(E_rows, minlength=n_x))])
        # Single-entry inequality rows on non-state columns: bounds of those variables.
        per_row = np.bincount(entry_row, minlength=m)
        single = np.zeros(m, dtype=bool)
        single[ineq[per_row[ineq] == 1]] = True
        single[entry_row[entry_col < n_x]] = False
        kept = ineq[~single[ineq]]
        P = sp.csc_matrix(qp.P)
        P = (P + sp.triu(P, 1).T).tocsc()
        P.sort_indices()
        slacks, slack_rows, slack_entries = (np.zeros(0, dtype=np.int64),) * 3
        if soft_slacks:
            slacks, slack_rows, slack_entries = _soft_slacks(A, P, kept, n_x)
        v = np.setdiff1d(np.arange(n_x, n), slacks)
        curved = np.diff(P.indptr)[v] > 0
        semidefinite = not bool(np.all(curved))
        if slacks.size and semidefinite:
            slacks, slack_rows, slack_entries = (np.zeros(0, dtype=np.int64),) * 3
            v = np.arange(n_x, n)
        position_v = np.full(n, -1)
        position_v[v] = np.arange(v.size)
        position_row = np.full(m, -1)
        position_row[kept] = np.arange(kept.size)
        in_Ev = (entry_row < n_x) & (position_v[entry_col] >= 0)
        in_Cv = (position_row[entry_row] >= 0) & (position_v[entry_col] >= 0)
        Cv_order = np.lexsort((position_v[entry_col[in_Cv]], position_row[entry_row[in_Cv]]))
        Cv_rows = position_row[entry_row[in_Cv]][Cv_order]
        Cv_p = np.concatenate([[0], np.cumsum(np.bincount(Cv_rows, minlength=kept.size))])
        in_Ix = (position_row[entry_row] >= 0) & (entry_col < n_x)
        order = np.lexsort((entry_col[in_Ix], position_row[entry_row[in_Ix]]))
        Ix_rows = position_row[entry_row[in_Ix]][order]
        Ix_p = np.concatenate([[0], np.cumsum(np.bincount(Ix_rows, minlength=kept.size))])
        bound = single[entry_row] & (position_v[entry_col] >= 0)
        bound_entries = entries[bound][np.argsort(entry_col[bound], kind="stable")]
        bound_cols = entry_col[bound_entries]
        bound_vars, bound_start = np.unique(bound_cols, return_index=True)
        S_last = _structural_last(
            E_rows, E_cols, entry_row[in_Ev], position_v[entry_col[in_Ev]], n_x
        )
        return cls(
            n_x=n_x,
            v=_int(v),
            E_p=_int(E_p),
            E_j=_int(E_cols),
            E_a=_int(E_ents),
            E_diag=E_diag,
            Ev_row=_int(entry_row[in_Ev]),
            Ev_col=_int(position_v[entry_col[in_Ev]]),
            Ev_a=_int(entries[in_Ev]),
            S_last=_int(S_last),
            P_xx=sp.csc_matrix(P[:n_x, :n_x]),
            P_xv=sp.csc_matrix(P[:n_x][:, v]),
            P_vv=P[v][:, v].toarray(),
            bound_entry=_int(bound_entries),
            bound_row=_int(entry_row[bound_entries]),
            bound_var=_int(position_v[bound_vars]),
            bound_start=_int(bound_start),
            rows=_int(kept),
            Cv_p=_int(Cv_p),
            Cv_j=_int(position_v[entry_col[in_Cv]][Cv_order]),
            Cv_a=_int(entries[in_Cv][Cv_order]),
            Ix_p=_int(Ix_p),
            Ix_j=_int(entry_col[in_Ix][order]),
            Ix_a=_int(entries[in_Ix][order]),
            soft_col=_int(slacks),
            soft_row=_int(slack_rows),
            soft_a=_int(slack_entries),
            soft_p=P.diagonal()[slacks].astype(float),
            semidefinite=semidefinite,
        )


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
    return _int(candidates[ok]), _int(where[ok]), _int(entries[ok])


def _structural_last(
    E_rows: np.ndarray, E_cols: np.ndarray, Ev_rows: np.ndarray, Ev_cols: np.ndarray, n_x: int
) -> np.ndarray:
    """One past the last structurally nonzero column of each row of ``S = E_x⁻¹ (−E_v)``:
    row ``i`` reaches the columns of its own ``E_v`` entries and of every row it couples to
    (forward substitution, in order)."""
    last = np.zeros(n_x, dtype=np.int64)
    np.maximum.at(last, Ev_rows, Ev_cols + 1)
    starts = np.searchsorted(E_rows, np.arange(n_x + 1))
    for i in range(n_x):
        coupled = E_cols[starts[i] : starts[i + 1]]
        if coupled.size:
            last[i] = max(last[i], int(last[coupled].max()))
    return last


@dataclass(frozen=True)
class SplitPlan:
    """The rows of ``l ≤ A z ≤ u`` as a sparse interior-point solver takes them.

    Equalities ``A_e z = b``, two-sided rows ``h_l ≤ G z ≤ h_u`` and variable bounds
    ``x_l ≤ z ≤ x_u`` (the single-entry inequality rows), with where each nonzero comes from
    in ``A.data``.

    Parameters
    ----------
    eq_rows, ineq_rows : ndarray
        The rows of ``A_e`` and of ``G``.
    Ae_p, Ae_i, Ae_a : ndarray
        ``A_e`` in CSC (column pointers, row indices) and each nonzero's entry of ``A.data``.
    G_p, G_i, G_a : ndarray
        ``G`` alike.
    bound_entry, bound_row, bound_var, bound_start : ndarray
        The single-entry rows (entry, row), grouped by variable (the variable, and the first
        of its rows).
    """

    eq_rows: np.ndarray
    ineq_rows: np.ndarray
    Ae_p: np.ndarray
    Ae_i: np.ndarray
    Ae_a: np.ndarray
    G_p: np.ndarray
    G_i: np.ndarray
    G_a: np.ndarray
    bound_entry: np.ndarray
    bound_row: np.ndarray
    bound_var: np.ndarray
    bound_start: np.ndarray

    @classmethod
    def of(cls, qp: QPData) -> SplitPlan:
        """The split of ``qp``'s rows (its ``l = u`` rows are the equalities).

        Parameters
        ----------
        qp : QPData

        Returns
        -------
        SplitPlan
        """
        A = sp.csc_matrix(qp.A)
        A.sort_indices()
        l, u = np.asarray(qp.l, dtype=float), np.asarray(qp.u, dtype=float)
        m, n = A.shape
        is_eq = np.isfinite(l) & (l == u)
        eq = np.flatnonzero(is_eq)
        ineq = np.flatnonzero(~is_eq & (np.isfinite(l) | np.isfinite(u)))
        entry_col = np.repeat(np.arange(n), np.diff(A.indptr))
        per_row = np.bincount(A.indices, minlength=m)
        single = np.zeros(m, dtype=bool)
        single[ineq[per_row[ineq] == 1]] = True
        kept = ineq[~single[ineq]]
        entries = np.arange(A.nnz)
        bound = single[A.indices]
        bound_entries = entries[bound][np.argsort(entry_col[bound], kind="stable")]
        bound_vars, bound_start = np.unique(entry_col[bound_entries], return_index=True)

        def block(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            tagged = sp.csc_matrix((entries + 1.0, A.indices, A.indptr), A.shape)[rows]
            tagged = sp.csc_matrix(tagged)
            tagged.sort_indices()
            return _int(tagged.indptr), _int(tagged.indices), _int(tagged.data - 1)

        Ae_p, Ae_i, Ae_a = block(eq)
        G_p, G_i, G_a = block(kept)
        return cls(
            eq_rows=_int(eq),
            ineq_rows=_int(kept),
            Ae_p=Ae_p,
            Ae_i=Ae_i,
            Ae_a=Ae_a,
            G_p=G_p,
            G_i=G_i,
            G_a=G_a,
            bound_entry=_int(bound_entries),
            bound_row=_int(A.indices[bound_entries]),
            bound_var=_int(bound_vars),
            bound_start=_int(bound_start),
        )
