"""PIQP (proximal interior point) behind the plugin protocol, with a persistent solver.

OSQP-form rows ``l ≤ A z ≤ u`` become PIQP's ``A_e z = b`` (rows with ``l = u``), variable
bounds ``x_l ≤ z ≤ x_u`` (inequality rows with one structural nonzero, :class:`BoundRows`:
the CFTOC's input and state boxes; docs/choices.md, "PIQP plugin") and ``h_l ≤ G z ≤ h_u``
(the others, infinite sides kept as ±inf, which PIQP ≥ 0.6 accepts) once at set-up; an update
gathers nonzeros into the two fixed CSC matrices in place and calls PIQP's ``update``, which
keeps the symbolic factorization.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from impc_framework.solvers import QPData, QPSolution, QPStatus, SolverSettings, status_from_table
from impc_solvers._base import (
    BoundRows,
    PluginBase,
    RowMap,
    RowPattern,
    apply_options,
    finish,
    settings_of,
)

_STATUS = {
    "PIQP_SOLVED": QPStatus.SOLVED,
    "PIQP_MAX_ITER_REACHED": QPStatus.MAX_ITERATIONS,
    "PIQP_PRIMAL_INFEASIBLE": QPStatus.INFEASIBLE,
    "PIQP_DUAL_INFEASIBLE": QPStatus.DUAL_INFEASIBLE,
}


class PIQPPlugin(PluginBase):
    """PIQP ≥ 0.6 (sparse backend): 250 iterations, timings on, the preconditioner kept.

    Otherwise PIQP's own defaults. Tiers set ``eps_abs = eps_rel = eps_duality_gap_abs =
    eps_duality_gap_rel`` to the tier's tolerance. ``compute_timings`` is on because without
    it PIQP reports 0.0 s (which is what CVXPY's ``solver_stats.solve_time`` then shows).
    ``preconditioner_reuse_on_update`` keeps the Ruiz scaling of the QP the solver was set up
    with, which makes an update of ``A``, ``G`` cheaper for the same closed loop at the mid
    tier (docs/choices.md, "PIQP plugin"). No warm start: PIQP's Python API takes no initial
    iterate; the persistent solver saves the set-up. Reported time: PIQP's ``update_time +
    solve_time``.

    ``bounds_from_rows`` (the plugin's own option, not PIQP's): single-entry rows as
    variable bounds; ``False`` keeps every row in ``G`` (the plain QP, for comparisons).
    """

    name = "piqp"
    module = "piqp"
    distribution = "piqp"
    cvxpy_name = "PIQP"
    supports_warm_start = False
    defaults: ClassVar[dict[str, Any]] = {
        "max_iter": 250,
        "compute_timings": True,
        "preconditioner_reuse_on_update": True,
        "verbose": False,
        "bounds_from_rows": True,
    }

    def tier_options(self, tolerance: float) -> dict[str, Any]:
        return {
            "eps_abs": tolerance,
            "eps_rel": tolerance,
            "eps_duality_gap_abs": tolerance,
            "eps_duality_gap_rel": tolerance,
        }

    def native_options(self) -> dict[str, Any]:
        import piqp

        return settings_of(piqp.SparseSolver().settings)

    def cvxpy_options(self, settings: SolverSettings) -> dict[str, Any]:
        return {k: v for k, v in settings.options.items() if k != "bounds_from_rows"}

    def build(self, qp: QPData, settings: SolverSettings) -> _PIQPSolver:
        return _PIQPSolver(qp, settings)


class _PIQPSolver:
    def __init__(self, qp: QPData, settings: SolverSettings) -> None:
        self.n, self.m = qp.n_var, qp.n_con
        self._pattern = RowPattern(qp.l, qp.u)
        pat = self._pattern
        options = dict(settings.options)
        self._bounds = BoundRows(qp.A, pat, enabled=options.pop("bounds_from_rows", True))
        self._eq = RowMap(qp.A, pat.eq, np.ones(pat.eq.size))
        self._ineq = RowMap(qp.A, self._bounds.kept, np.ones(self._bounds.kept.size))
        self._options = options
        self._P, self._q = qp.P.copy(), qp.q.copy()
        self._Ax, self._l, self._u = qp.A.data.copy(), qp.l.copy(), qp.u.copy()
        self._b = self._l[pat.eq]
        self._h_l, self._h_u = self._l[self._bounds.kept], self._u[self._bounds.kept]
        self._bounds.update(self._Ax, self._l, self._u)
        self._setup()

    def _setup(self) -> None:
        """A new PIQP on the current data: its scaling is this QP's, as at a first set-up."""
        import piqp

        self._solver = piqp.SparseSolver()
        apply_options(self._solver.settings, self._options, "PIQP")
        self._solver.setup(
            self._P,
            self._q,
            self._eq.matrix,
            self._b,
            self._ineq.matrix,
            self._h_l,
            self._h_u,
            self._bounds.lower,
            self._bounds.upper,
        )
        self._fresh = False

    def reset(self) -> None:
        """Forget the solves so far: the next solve sets PIQP up anew on the data of then.

        ``preconditioner_reuse_on_update`` keeps the set-up QP's scaling otherwise; the row
        blocks and bound maps, the costly part of a set-up, stay.
        """
        self._fresh = True

    def update(self, *, q=None, l=None, u=None, Px=None, Ax=None) -> None:
        changes: dict[str, Any] = {}
        if q is not None:
            self._q[:] = q
            changes["c"] = self._q
        if l is not None or u is not None:
            self._pattern.check(self._l if l is None else l, self._u if u is None else u)
            for target, values in ((self._l, l), (self._u, u)):
                if values is not None:
                    target[:] = values
            np.take(self._l, self._pattern.eq, out=self._b, mode="clip")
            np.take(self._l, self._bounds.kept, out=self._h_l, mode="clip")
            np.take(self._u, self._bounds.kept, out=self._h_u, mode="clip")
            changes.update(b=self._b, h_l=self._h_l, h_u=self._h_u)
        if Px is not None:
            self._P.data[:] = Px
            changes["P"] = self._P
        if Ax is not None:
            self._Ax[:] = Ax
            changes.update(A=self._eq.set_values(Ax), G=self._ineq.set_values(Ax))
        if Ax is not None or l is not None or u is not None:
            self._bounds.update(self._Ax, self._l, self._u)
            changes.update(x_l=self._bounds.lower, x_u=self._bounds.upper)
        if self._fresh:
            self._setup()
        elif changes:
            self._solver.update(**changes)

    @property
    def own_key(self) -> tuple[str, bool]:
        """Equal for every instance on one CFTOC's QP with the same row split."""
        return ("piqp", bool(self._bounds.entries.size))

    def own_data(self, Ax: ca.SX, q: ca.SX | None, l: ca.SX, u: ca.SX) -> dict[str, ca.SX]:
        """PIQP's own arrays as expressions of the OSQP-form data (see ``OwnData``).

        :meth:`update`'s gathers and bounds, so that on the compiled path an update is PIQP's
        call alone.

        Parameters
        ----------
        Ax : casadi.SX
            The nonzeros of ``A``, a column.
        q : casadi.SX or None
            The linear cost; ``None`` when no parameter enters it.
        l : casadi.SX
            The rows' lower bounds.
        u : casadi.SX
            The rows' upper bounds.

        Returns
        -------
        dict of str to casadi.SX
            ``A``, ``G``, ``b``, ``h_l``, ``h_u``, the bound maps' ``x_l``, ``x_u``, ``lo``,
            ``hi``, ``a``, and ``c`` when ``q`` is given.
        """
        pat, kept = self._pattern, self._bounds.kept.tolist()
        own = {
            "A": Ax[self._eq.index.tolist()] * ca.DM(self._eq.sign),
            "G": Ax[self._ineq.index.tolist()] * ca.DM(self._ineq.sign),
            "b": l[pat.eq.tolist()],
            "h_l": l[kept],
            "h_u": u[kept],
            **self._bounds.expressions(Ax, l, u),
        }
        return own if q is None else {**own, "c": q}

    def update_own(self, arrays: dict[str, np.ndarray]) -> None:
        """PIQP's arrays from the compiled call (:meth:`own_data`) into PIQP.

        Parameters
        ----------
        arrays : dict of str to ndarray
            :meth:`own_data`'s arrays evaluated, with the OSQP-form ``Ax``, ``l``, ``u``.
        """
        self._bounds.set_from(arrays)
        np.copyto(self._eq.matrix.data, arrays["A"])
        np.copyto(self._ineq.matrix.data, arrays["G"])
        for target, key in ((self._b, "b"), (self._h_l, "h_l"), (self._h_u, "h_u")):
            np.copyto(target, arrays[key])
        # Kept so that an OSQP-form update after this one starts from the same data.
        for target, key in ((self._Ax, "Ax"), (self._l, "l"), (self._u, "u")):
            np.copyto(target, arrays[key])
        changes = {
            "A": self._eq.matrix,
            "G": self._ineq.matrix,
            "b": self._b,
            "h_l": self._h_l,
            "h_u": self._h_u,
            "x_l": self._bounds.lower,
            "x_u": self._bounds.upper,
        }
        if "c" in arrays:
            np.copyto(self._q, arrays["c"])
            changes["c"] = self._q
        if self._fresh:
            self._setup()
        else:
            self._solver.update(**changes)

    def solve(self) -> QPSolution:
        if self._fresh:
            self._setup()
        start = time.perf_counter()
        raw = self._solver.solve().name
        wall = time.perf_counter() - start
        res = self._solver.result
        info = res.info
        y_eq, z, w = res.y.copy(), res.z_u - res.z_l, res.z_bu - res.z_bl
        state = self._bounds.snapshot()

        def y() -> np.ndarray:
            return (
                self._eq.scatter_duals(y_eq, self.m)
                + self._ineq.scatter_duals(z, self.m)
                + self._bounds.duals(w, self.m, state)
            )

        reported = float(info.update_time + info.solve_time)
        return finish(
            self.n,
            self.m,
            status_from_table(_STATUS, raw),
            raw,
            res.x,
            y,
            info.primal_obj,
            int(info.iter),
            reported,
            {"wall_time_s": wall, "update_time_s": float(info.update_time)},
        )
