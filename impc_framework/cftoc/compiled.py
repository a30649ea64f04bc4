"""Eq. (16)'s QP data for one iteration from one compiled call (``mpc.path: compiled``).

:class:`CompiledCFTOC` is a :class:`CFTOC` with the same CVXPY problem, sparsity, row order
and affine map ``theta → (A, q, l, u)``; one expanded CasADi SX function computes ``theta``
from ``(x(t), X̄, Ū)``, the input bounds and the step's world, times that map, and writes
``(A.data, q, l, u)`` into :class:`ParametricQP`'s buffer. The barrier half-planes (Eq. (19))
stay :meth:`Barrier.linearize`'s, inputs of the function. Solvers see the same
:meth:`CFTOC.qp_updates` as on the ``fast`` path, or their own data from the same call
(:class:`OwnData`). How and why: docs/choices.md, "The compiled path".
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

import casadi as ca
import numpy as np

from impc_framework.cftoc.problem import CFTOC
from impc_framework.config import MPCConfig
from impc_framework.model.barriers import Model
from impc_framework.model.world import Reference
from impc_framework.solvers.protocol import OwnData, QPData, QPSolver

__all__ = ["CompiledCFTOC"]


class CompiledCFTOC(CFTOC):
    """:class:`CFTOC` whose iteration data come from one buffered CasADi call.

    The function's inputs are ``x(t) (n,)``, ``X̄ (N+1, n)``, ``Ū (N, q)``, every barrier's
    ``G``, ``e`` and the parameters that :meth:`set_input_bounds` and :meth:`set_time` write
    (``u_lo``, ``u_hi``, ``zr``); its output is :class:`ParametricQP`'s buffer of
    ``A.data, q, l, u``. ``theta`` is not maintained: :meth:`push_to_cvxpy` is for the
    ``cvxpy`` path, which uses :class:`CFTOC`.

    Parameters
    ----------
    model : Model
        System and barriers.
    config : MPCConfig
        Horizon, DHOCBF order and rates, weights, references.
    reference : Reference or None
        Target and input reference as functions of time and the run-time parameters
        (:class:`CFTOC`); ``None``: ``config``'s constants.

    Raises
    ------
    SpecError
        As :class:`CFTOC`.
    """

    def __init__(self, model: Model, config: MPCConfig, reference: Reference | None = None) -> None:
        super().__init__(model, config, reference)
        system, N = model.system, config.horizon
        self._X, self._U = np.zeros((N + 1, system.n)), np.zeros((N, system.q))
        # The parameters Python still writes get buffers of their own (the views that
        # set_input_bounds, set_time and set_parameters write into); the rest are computed.
        self._inputs = {"X": self._X, "U": self._U}
        for name in self._written_parameters():
            self._inputs[name] = np.array(self._views[name])
            self._views[name] = self._inputs[name]
        self._planes = [
            (barrier, self._views[f"G{b}"], self._views[f"e{b}"])
            for b, barrier in enumerate(self.barriers)
        ]
        symbols = {
            name: ca.SX.sym(name, *((system.n, N + 1) if name == "X" else (system.q, N)))
            if name in ("X", "U")
            else ca.SX.sym(name, array.size)
            for name, array in self._inputs.items()
        }
        self._symbols = symbols
        self._theta_sx = self._theta_expression(symbols)
        self._data_sx = self._map_expression(self._theta_sx)
        self._buffers: list[ca.FunctionBuffer] = []  # they own the bound memory views
        self._evaluate, _ = self._compile({})
        # Per solver structure (OwnData.own_key): the call and its arrays, built on first use.
        self._own: dict[Hashable, tuple[Callable[[], None], dict[str, np.ndarray]] | None] = {}

    def _bind_stage_linearization(self) -> None:
        """Nothing to bind: the compiled call computes the Jacobians and residuals itself
        (:meth:`_dynamics_theta`)."""

    def _written_parameters(self) -> list[str]:
        names = ["x0", *(f"{k}{b}" for b in range(len(self.barriers)) for k in ("G", "e"))]
        return [*names, *(k for k in ("u_lo", "u_hi", "zr") if k in self.params)]

    # ------------------------------------------------------------------ theta, step by step
    def _theta_expression(self, s: dict[str, ca.SX]) -> ca.SX:
        """``theta`` as an SX column: each parameter from the step of :class:`CFTOC` that
        writes it, and CVXPY's trailing constant 1."""
        pieces = {
            **self._dynamics_theta(s),
            **self._barrier_theta(s),
            **self._input_box_theta(s),
            **self._objective_theta(s),
        }
        entries = [ca.SX(0.0)] * self.theta.size
        entries[self.qp.param_cols[-1]] = ca.SX(1.0)
        for name, param in self.params.items():
            col = self.qp.param_cols[param.id]
            value = ca.vec(pieces[name])
            for i in range(param.size):
                entries[col + i] = value[i]
        return ca.vertcat(*entries)

    def _dynamics_theta(self, s: dict[str, ca.SX]) -> dict[str, ca.SX]:
        """``x0``, ``a``, ``b``, ``r`` of :meth:`CFTOC._dynamics_rows`: the stage
        linearization of :meth:`CFTOC.set_parameters`, one call per stage."""
        N = self.config.horizon
        X, U = s["X"], s["U"]
        stage = self.model.system.stage_linearization(self.config.linearization)
        a, b, r = [], [], []
        for k in range(N):
            a_k, b_k, r_k = stage(X[:, k], U[:, k], X[:, k + 1])
            a.append(a_k)
            b.append(b_k)
            r.append(r_k)
        return {"x0": s["x0"], "a": ca.vertcat(*a), "b": ca.vertcat(*b), "r": ca.vertcat(*r)}

    def _barrier_theta(self, s: dict[str, ca.SX]) -> dict[str, ca.SX]:
        """``G{b}``, ``e{b}`` as given and ``h0_{b} = ψ̃_0(x(t)) = G_0 · x(t)[idx] + e_0`` of
        :meth:`CFTOC._barrier_rows`."""
        out = {}
        for b, barrier in enumerate(self.barriers):
            G, e, x0 = s[f"G{b}"], s[f"e{b}"], s["x0"]
            h0 = e[0] + sum(G[j] * x0[int(idx)] for j, idx in enumerate(barrier.index))
            out.update({f"G{b}": G, f"e{b}": e, f"h0_{b}": h0})
        return out

    def _input_box_theta(self, s: dict[str, ca.SX]) -> dict[str, ca.SX]:
        """``u_lo``, ``u_hi`` of :meth:`CFTOC._input_box_rows` as given (the state box of
        :meth:`CFTOC._state_box_rows` has no parameter)."""
        return {k: s[k] for k in ("u_lo", "u_hi") if k in s}

    def _objective_theta(self, s: dict[str, ca.SX]) -> dict[str, ca.SX]:
        """``zr`` of :meth:`CFTOC._objective` as given, when the reference moves."""
        return {"zr": s["zr"]} if "zr" in s else {}

    def _map_expression(self, theta: ca.SX) -> ca.SX:
        """CVXPY's affine map of :class:`ParametricQP` applied to ``theta``: the buffer
        ``A.data, q, l, u`` (equality rows' ``u``) as an SX column."""
        M = self.qp.map_matrix.tocsc()
        sparsity = ca.Sparsity(
            M.shape[0], M.shape[1], M.indptr.astype(np.int64).tolist(), M.indices.tolist()
        )
        return ca.densify(ca.mtimes(ca.DM(sparsity, M.data), theta))

    # ------------------------------------------------------------------ the call
    def _compile(self, own: dict[str, ca.SX]) -> tuple[Callable[[], None], dict[str, np.ndarray]]:
        """One SX function from the inputs to the OSQP-form buffer and the arrays ``own``,
        its buffers bound: ``(evaluate, arrays)``, ``arrays`` holding the OSQP-form views and
        one array per entry of ``own``."""
        outputs = [self._data_sx, *(ca.densify(expr) for expr in own.values())]
        fn = ca.Function(
            "cftoc_data", list(self._symbols.values()), outputs, list(self._symbols), ["data", *own]
        )
        buffer, evaluate = fn.buffer()
        for i, array in enumerate(self._inputs.values()):
            buffer.set_arg(i, memoryview(array))
        buffer.set_res(0, memoryview(self.qp.mapped))
        arrays = dict(self.qp.current_updates())
        for i, (name, expr) in enumerate(own.items(), start=1):
            arrays[name] = np.zeros(expr.numel())
            buffer.set_res(i, memoryview(arrays[name]))
        self._buffers.append(buffer)
        return evaluate, arrays

    def _osqp_form(self) -> tuple[ca.SX, ca.SX | None, ca.SX, ca.SX]:
        """``Ax, q, l, u`` as SX columns of the data expression (inequality ``u = +inf``;
        ``q`` None when no parameter enters it)."""
        nnz, n, m, n_eq = self.qp.A_nnz, self.qp.n_var, self.qp.n_con, self.qp.n_eq
        data = self._data_sx
        start, q = nnz, None
        if self.qp.q_varies:
            q = data[start : start + n]
            start += n
        l = data[start : start + m]
        u = ca.vertcat(data[start + m : start + m + n_eq], ca.SX(ca.DM.inf(m - n_eq)))
        return data[:nnz], q, l, u

    def _own_call(self, solver: OwnData) -> tuple[Callable[[], None], dict[str, np.ndarray]] | None:
        key = solver.own_key
        if key not in self._own:
            own = solver.own_data(*self._osqp_form())
            self._own[key] = None if own is None else self._compile(own)
        return self._own[key]

    # ------------------------------------------------------------------ hot loop
    def set_parameters(self, x0: np.ndarray, Xbar: np.ndarray, Ubar: np.ndarray) -> None:
        """Take the nominal trajectory, the state and the barriers' half-planes at ``Xbar``.

        As :meth:`CFTOC.set_parameters`, except that the Jacobians, residuals and ``ψ̃_0(x_0)``
        are left to the compiled call (:meth:`qp_updates`, :meth:`feed`).

        Parameters
        ----------
        x0 : (n,) ndarray
            The measured state ``x(t)``.
        Xbar : (N+1, n) ndarray
            Nominal states ``x̄_0..x̄_N``.
        Ubar : (N, q) ndarray
            Nominal inputs ``ū_0..ū_{N−1}``.
        """
        self._X[:] = Xbar
        self._U[:] = Ubar
        self._views["x0"][:] = x0
        for barrier, G_view, e_view in self._planes:
            G, e = barrier.linearize(Xbar, self._times, self._world_params)
            G_view[:] = G.ravel()
            e_view[:] = e

    def qp_updates(self) -> dict[str, np.ndarray]:
        """``A.data, q, l, u`` for the current inputs: one compiled call.

        Returns
        -------
        dict of str to ndarray
            ``Ax``, ``l``, ``u`` (and ``q`` when it varies): the same views as
            :meth:`ParametricQP.updates`, overwritten by the next call.
        """
        self._evaluate()
        return self.qp.current_updates()

    def qp_vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The parameter-dependent vectors of the QP for the current inputs (copies).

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
        self._evaluate()
        return self.qp.current_vectors()

    def qp_data(self) -> QPData:
        """The QP for the current inputs (one compiled call).

        Returns
        -------
        QPData
            ``P, q, A, l, u`` with the equality rows first (``n_eq``).
        """
        self._evaluate()
        return self.qp.current_data()

    def feed(self, solver: QPSolver) -> None:
        """Hand the current data to a persistent solver: its own arrays, or :meth:`qp_updates`.

        Parameters
        ----------
        solver : QPSolver
            A solver set up on :meth:`qp_data`. One with an ``own_key`` (:class:`OwnData`)
            whose ``own_data`` returns expressions receives ``update_own`` with those arrays,
            computed by the same call (built on first use per key); any other gets
            ``update(**qp_updates())``.
        """
        # The key, not ``isinstance(solver, OwnData)``: the runtime Protocol check took 12.6 µs
        # of this call's 79 µs per QP (N = 24), the key 0.2 µs.
        call = None if getattr(solver, "own_key", None) is None else self._own_call(solver)
        if call is None:
            solver.update(**self.qp_updates())
            return
        evaluate, arrays = call
        evaluate()
        solver.update_own(arrays)

    def push_to_cvxpy(self) -> None:
        """Not available: the compiled path keeps no ``theta``.

        Raises
        ------
        NotImplementedError
            Always; the ``cvxpy`` path uses :class:`CFTOC`.
        """
        raise NotImplementedError("the compiled path keeps no theta; the cvxpy path uses CFTOC")
