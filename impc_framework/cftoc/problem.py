"""The linearized convex finite-time optimal control problem of iteration j (Eq. (16)).

Compiled once per (model, N, m_cbf, γ) into one DPP-compliant ``cvxpy.Problem``; every
quantity that changes between iterations is a ``cp.Parameter`` whose values live in one flat
vector ``theta`` laid out as CVXPY's canonicalization expects. :class:`ParametricQP` takes
CVXPY's affine map ``theta → (q, A, l, u)`` once, so an iteration costs a few sparse
matrix-vector products instead of a re-canonicalization.

Decision vector ``z = [x_0, …, x_N, u_0, …, u_{N−1}, ω]`` (states row by row).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from scipy.sparse._sparsetools import csc_matvec

from impc_framework.cftoc.parametric import ParametricQP
from impc_framework.config import MPCConfig
from impc_framework.errors import SpecError
from impc_framework.model.barriers import Model
from impc_framework.model.world import Reference
from impc_framework.solvers.protocol import QPData, QPSolver


def shift_coefficients(gamma: tuple[float, ...] | list[float], order: int) -> np.ndarray:
    """Coefficients ``c_{ν,i}``, ``ν = 0..i−1``, of ``∏_{s=1}^{i−1} (E − (1 − γ_s))``.

    ``ψ_{i−1}(x_k) = Σ_ν c_{ν,i} ψ_0(x_{k+ν})`` (the DCBF chain, Eq. (7), unrolled);
    ``c_{i−1,i} = 1``.

    Parameters
    ----------
    gamma : sequence of float
        The DHOCBF rates ``γ_1, γ_2, …`` (at least ``order − 1`` of them are read).
    order : int
        The order ``i ≥ 1``.

    Returns
    -------
    c : (order,) ndarray
        ``c_{0,i}, …, c_{i−1,i}``, by power of the shift ``E``.
    """
    coeffs = np.array([1.0])  # highest power first
    for s in range(order - 1):
        coeffs = np.convolve(coeffs, [1.0, -(1.0 - gamma[s])])
    return coeffs[::-1]


def z_coefficients(gamma: tuple[float, ...] | list[float]) -> np.ndarray:
    """The paper's ``Z_{ν,i}`` (Eq. (15)) as a matrix, row ``i−1``, column ``ν``.

    ``Z_{0,i} = c_{0,i}``, ``Z_{ν,i} = −c_{ν,i}`` for ``1 ≤ ν ≤ i−1`` (:func:`shift_coefficients`).
    Eq. (15) as printed has ``+c_{ν,i}`` for ``1 ≤ ν ≤ i−2``; the signs here follow from the
    polynomial (docs/choices.md, "DHOCBF coefficients").

    Parameters
    ----------
    gamma : sequence of float
        The DHOCBF rates ``γ_1..γ_{m_cbf}``.

    Returns
    -------
    Z : (m_cbf, m_cbf) ndarray
        Lower triangular; zero above the diagonal.
    """
    m = len(gamma)
    Z = np.zeros((m, m))
    for i in range(1, m + 1):
        c = shift_coefficients(gamma, i)
        Z[i - 1, 0] = c[0]
        Z[i - 1, 1:i] = -c[1:i]
    return Z


@dataclass(frozen=True)
class Layout:
    """Where each block lives in the decision vector ``z = [x_0..x_N, u_0..u_{N−1}, ω]``.

    Slack ``ω_{k,i}`` of a barrier exists for ``k = 1..N−i+1``: the steps at which every term
    of the order-i condition lies in the horizon.

    Parameters
    ----------
    n : int
        State dimension.
    q : int
        Input dimension.
    horizon : int
        The horizon ``N``.
    n_slack : int
        Number of slack variables ``ω`` in ``z``.
    slack : tuple of tuple of slice
        ``slack[b][i−1]``: where the ``ω`` of barrier ``b``, order ``i``, sit in the slack
        block (offsets after the states and inputs).
    """

    n: int
    q: int
    horizon: int
    n_slack: int
    slack: tuple[tuple[slice, ...], ...]

    @property
    def n_state_vars(self) -> int:
        """Number of state variables in ``z``, ``(N+1)·n``."""
        return (self.horizon + 1) * self.n

    @property
    def n_input_vars(self) -> int:
        """Number of input variables in ``z``, ``N·q``."""
        return self.horizon * self.q

    @property
    def size(self) -> int:
        """Length of ``z``: states, inputs and slacks."""
        return self.n_state_vars + self.n_input_vars + self.n_slack

    @cached_property
    def _omega_gather(self) -> tuple[tuple[int, int, int], np.ndarray, np.ndarray]:
        """Shape of ``omega``, and where each slack goes in it (flat) and comes from in ``z``:
        one gather per :meth:`unpack` instead of one slice per barrier and order."""
        mcbf = len(self.slack[0]) if self.slack else 0
        shape = (len(self.slack), mcbf, self.horizon)
        base = self.n_state_vars + self.n_input_vars
        dest, src = [], []
        for b, orders in enumerate(self.slack):
            for i, sl in enumerate(orders):
                start = np.ravel_multi_index((b, i, 0), shape)
                dest.extend(range(start, start + sl.stop - sl.start))
                src.extend(range(base + sl.start, base + sl.stop))
        return shape, np.array(dest, dtype=np.intp), np.array(src, dtype=np.intp)

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Split ``z`` into states, inputs and slacks.

        Parameters
        ----------
        z : (size,) ndarray
            A decision vector laid out as this :class:`Layout`.

        Returns
        -------
        X : (N+1, n) ndarray
            States ``x_0..x_N`` (a view of ``z``).
        U : (N, q) ndarray
            Inputs ``u_0..u_{N−1}`` (a view of ``z``).
        omega : (n_barriers, m_cbf, N) ndarray
            Slacks ``ω``: ``omega[b, i−1, k−1]`` is ``ω_{k,i}`` of barrier ``b``; NaN where a
            slack does not exist (``k > N−i+1``).
        """
        X = z[: self.n_state_vars].reshape(self.horizon + 1, self.n)
        U = z[self.n_state_vars : self.n_state_vars + self.n_input_vars].reshape(
            self.horizon, self.q
        )
        shape, dest, src = self._omega_gather
        omega = np.full(shape, np.nan)
        omega.ravel()[dest] = z[src]
        return X, U, omega


class CFTOC:
    """Eq. (16) for one (model, N, m_cbf, γ), compiled once.

    Parameters
    ----------
    model : Model
        System and barriers.
    config : MPCConfig
        Horizon, DHOCBF order and rates, weights, references.
    reference : Reference or None
        Target and input reference as functions of time and the run-time parameters; when
        they vary, the references of every step become the parameter ``zr`` (only the linear
        cost term changes, so the problem stays DPP). ``None``: ``config``'s constants.

    Raises
    ------
    SpecError
        If ``config.mcbf`` exceeds the relative degree of a barrier, or ``config.target``
        (``config.input_ref``) does not have ``n`` (``q``) entries.

    Notes
    -----
    Parameters (all vectors, so that each maps to a contiguous block of ``theta``):
    ``x0 (n,)``; ``a (N·L_A,)`` and ``b (N·L_B,)`` the structural nonzeros of ``A_k``, ``B_k``;
    ``r (N·n,)`` the affine residual of the dynamics; per barrier ``G (N+1)·L_h``, ``e (N+1,)``
    of ``ψ̃_0(x_k) = G_k · x_k[idx] + e_k`` and ``h0`` = ``ψ̃_0(x_0)``; ``u_lo``, ``u_hi`` the
    input bounds (the box, or a trust region: :meth:`set_input_bounds`); with a varying
    reference ``zr ((N+1)·n + N·q,)``, the targets of ``x_0..x_N`` then the input references
    of ``u_0..u_{N−1}``. Time and the run-time parameters (:meth:`set_time`) enter only
    through these values, so nothing is compiled again when they change. With
    ``config.elastic_box``, a second variable ``s ≥ 0`` relaxes the state box
    (:meth:`elastic_slack`).
    """

    def __init__(self, model: Model, config: MPCConfig, reference: Reference | None = None) -> None:
        system = model.system
        if config.mcbf > 0 and model.barriers and config.mcbf > model.min_relative_degree:
            raise SpecError(
                "mpc.mcbf",
                config.mcbf,
                f"must not exceed the relative degree of every barrier {model.relative_degrees}",
            )
        for name, ref, size in (
            ("mpc.target", config.target, system.n),
            ("mpc.input_ref", config.input_ref, system.q),
        ):
            if np.shape(ref) != (size,):
                raise SpecError(name, ref, f"needs {size} entries")
        self.model, self.config = model, config
        N = config.horizon
        self.barriers = model.barriers if config.mcbf > 0 else ()
        self.layout = _layout(system.n, system.q, N, config.mcbf, len(self.barriers))
        lay = self.layout
        self.z = cp.Variable(lay.size, name="z")
        # Index arrays of z: x_k row by row, u_k row by row, the first slack.
        xs = np.arange(lay.n_state_vars).reshape(N + 1, system.n)
        us = lay.n_state_vars + np.arange(lay.n_input_vars).reshape(N, system.q)
        ws = lay.n_state_vars + lay.n_input_vars
        self.params: dict[str, cp.Parameter] = {}
        # The order of the steps is the order of the rows (and of the parameters in theta).
        cons = [
            *self._dynamics_rows(xs, us),
            *self._barrier_rows(xs, ws),
            *self._state_box_rows(xs),
            *self._input_box_rows(us),
        ]
        objective = self._objective(reference)
        self.problem = cp.Problem(cp.Minimize(objective), cons)
        self.qp = ParametricQP(self.problem)
        self._bind_theta()
        self._bind_stage_linearization()

    # ------------------------------------------------------------------ build steps
    def _dynamics_rows(self, xs: np.ndarray, us: np.ndarray) -> list[cp.Constraint]:
        """``x_0 = x(t)`` and Eq. (16b)'s rows ``x_{k+1} = r_k + A_k x_k + B_k u_k`` on the
        structural nonzeros of ``A_k``, ``B_k`` (parameters ``x0, a, b, r``)."""
        system, N, z = self.model.system, self.config.horizon, self.z
        n = system.n
        (ra, ca_), (rb, cb) = system.jacobian_sparsity
        self.sparsity_A, self.sparsity_B = (ra, ca_), (rb, cb)
        self.params.update(
            x0=cp.Parameter(n, name="x0"),
            a=cp.Parameter(N * ra.size, name="a"),
            b=cp.Parameter(N * rb.size, name="b"),
            r=cp.Parameter(N * n, name="r"),
        )
        dyn = z[xs[1:].ravel()] - self.params["r"]
        for key, rows, cols, var_idx in (("a", ra, ca_, xs[:N]), ("b", rb, cb, us)):
            if rows.size == 0:
                continue
            gather = var_idx[:, cols].ravel()
            scatter = _scatter(np.arange(N)[:, None] * n + rows[None, :], N * n)
            dyn = dyn - scatter @ cp.multiply(self.params[key], z[gather])
        return [z[xs[0]] == self.params["x0"], dyn == 0]

    def _barrier_rows(self, xs: np.ndarray, ws: int) -> list[cp.Constraint]:
        """The linearized relaxed DHOCBF rows (Eq. (14)) of every barrier and order, on
        ``ψ̃_0(x_k) = G_k · x_k[idx] + e_k`` (parameters ``G{b}, e{b}, h0_{b}``)."""
        config, lay, z = self.config, self.layout, self.z
        N = config.horizon
        cons = []
        for b, barrier in enumerate(self.barriers):
            L = barrier.index.size
            G = cp.Parameter((N + 1) * L, name=f"G{b}")
            e = cp.Parameter(N + 1, name=f"e{b}")
            h0 = cp.Parameter(name=f"h0_{b}")
            self.params.update({f"G{b}": G, f"e{b}": e, f"h0_{b}": h0})
            gather = xs[:, barrier.index].ravel()
            psi = (
                _scatter(np.repeat(np.arange(N + 1), L).reshape(N + 1, L), N + 1)
                @ cp.multiply(G, z[gather])
                + e
            )
            for i in range(1, config.mcbf + 1):
                T, w_coef = order_rows(config.gamma, i, N)
                sl = lay.slack[b][i - 1]
                w = z[ws + sl.start : ws + sl.stop]
                cons.append(T @ psi - cp.multiply(h0 * w_coef, w) >= 0)
        return cons

    def _state_box_rows(self, xs: np.ndarray) -> list[cp.Constraint]:
        """The state box on ``x_1..x_N``; in elastic mode relaxed by one slack ``s ≥ 0`` per
        boxed state and step, shared by its two sides (only one side can be violated) and
        priced linearly in :meth:`_objective`: an exact penalty."""
        system, config, z = self.model.system, self.config, self.z
        N = config.horizon
        boxed = np.isfinite(system.x_lower) | np.isfinite(system.x_upper)
        elastic = config.elastic_box
        self.elastic_weight = elastic.weight if elastic is not None else 0.0
        n_elastic = N * int(boxed.sum()) if elastic is not None else 0
        self.elastic = cp.Variable(n_elastic, name="s") if n_elastic else None
        slot = np.cumsum(boxed) - 1
        cons = []
        for bound, sign in ((system.x_lower, 1.0), (system.x_upper, -1.0)):
            finite = np.isfinite(bound)
            if finite.any():
                row = sign * (z[xs[1:, finite].ravel()] - np.tile(bound[finite], N))
                if self.elastic is not None:
                    pick = (np.arange(N)[:, None] * boxed.sum() + slot[finite][None, :]).ravel()
                    row = row + self.elastic[pick]
                cons.append(row >= 0)
        if self.elastic is not None:
            cons.append(self.elastic >= 0)
        return cons

    def _input_box_rows(self, us: np.ndarray) -> list[cp.Constraint]:
        """The input bounds as parameters ``u_lo, u_hi``, so that a trust region tightens
        them without a new canonicalization; with one, every input has both rows (``ū ± Δ``
        is always finite)."""
        system, z = self.model.system, self.z
        N, q = self.config.horizon, system.q
        self.trust_region = self.config.scheme == "trust-region"
        self._input_rows = []
        cons = []
        for key, bound, sign in (("u_lo", system.u_lower, 1.0), ("u_hi", system.u_upper, -1.0)):
            rows = np.ones(q, dtype=bool) if self.trust_region else np.isfinite(bound)
            self._input_rows.append(rows)
            if rows.any():
                self.params[key] = cp.Parameter(N * int(rows.sum()), name=key)
                cons.append(sign * (z[us[:, rows].ravel()] - self.params[key]) >= 0)
        return cons

    def _objective(self, reference: Reference | None) -> cp.Expression:
        """Eq. (16a) ``(z − z_r)ᵀ W (z − z_r)``, plus the elastic penalty; with a moving
        reference the references are the parameter ``zr``."""
        lay, z = self.layout, self.z
        weights, z_ref = self._cost(self.config, lay)
        self.weights = weights
        self._moving = reference if reference is not None and reference.varies else None
        # The reference of every entry of z at the current time (:meth:`cost`).
        self.z_ref = z_ref
        if self._moving is None:
            objective = (
                cp.quad_form(z, weights, assume_PSD=True)
                - 2 * (weights @ z_ref) @ z
                + float(z_ref @ (weights @ z_ref))
            )
        else:
            # ‖z − z_r‖²_W without the constant z_rᵀ W z_r, which is quadratic in the
            # parameter (not DPP) and does not move the minimizer.
            n_xu = lay.n_state_vars + lay.n_input_vars
            zr = cp.Parameter(n_xu, name="zr")
            self.params["zr"] = zr
            slack_ref = np.concatenate([np.zeros(n_xu), z_ref[n_xu:]])
            linear = weights[:, :n_xu] @ zr + weights @ slack_ref
            objective = cp.quad_form(z, weights, assume_PSD=True) - 2 * linear @ z
        if self.elastic is not None:
            objective = objective + self.elastic_weight * cp.sum(self.elastic)
        return objective

    def _bind_theta(self) -> None:
        """Views of every parameter into ``theta``, the buffers of the hot loop, and the
        initial input box and time."""
        system, N, lay = self.model.system, self.config.horizon, self.layout
        self.theta = self.qp.theta_template()
        self._views = {}
        for name, param in self.params.items():
            col = self.qp.param_cols[param.id]
            self._views[name] = self.theta[col : col + param.size]
        self._z_col = self.qp.var_cols[self.z.id]
        self._barrier_views = [
            (barrier, self._views[f"G{b}"], self._views[f"e{b}"], self._views[f"h0_{b}"])
            for b, barrier in enumerate(self.barriers)
        ]
        self._box_bounds = (np.tile(system.u_lower, (N, 1)), np.tile(system.u_upper, (N, 1)))
        self._on_box = False
        # Buffers of :meth:`cost`, which runs after every solved QP.
        self._deviation, self._weighted = np.empty(lay.size), np.empty(lay.size)
        self._no_elastic = np.zeros((N, 0))
        self._times = system.dt * np.arange(N + 1)
        self._world_params = self.model.world.defaults.copy()
        self._e_col = self.qp.var_cols[self.elastic.id] if self.elastic is not None else 0
        self.set_input_bounds(None)
        self.set_time(0.0)

    def _bind_stage_linearization(self) -> None:
        """The whole horizon's Jacobians and residuals in one CasADi call that reads the
        nominal trajectory from, and writes into theta through, fixed buffers: no per-call
        conversion (docs/choices.md, "Buffered CasADi calls")."""
        system, N = self.model.system, self.config.horizon
        stages = system.stage_linearization(self.config.linearization).map(N)
        self._stage_fn = stages
        self._stage_buffer, self._stage_eval = stages.buffer()
        self._stage_in = (np.zeros((N, system.n)), np.zeros((N, system.q)), np.zeros((N, system.n)))
        for i, array in enumerate(self._stage_in):
            self._stage_buffer.set_arg(i, memoryview(array))
        for i, key in enumerate(("a", "b", "r")):
            out = self._views[key] if self.params[key].size else np.zeros(0)
            self._stage_buffer.set_res(i, memoryview(out))

    @staticmethod
    def _cost(config: MPCConfig, lay: Layout) -> tuple[sp.csc_matrix, np.ndarray]:
        """Block-diagonal weight ``W`` and reference ``z_r``: cost ``(z − z_r)ᵀ W (z − z_r)``."""
        N = lay.horizon
        slack_weights = []
        for orders in lay.slack:
            for i, sl in enumerate(orders):
                slack_weights.append(np.full(sl.stop - sl.start, config.S[i]))
        blocks = [
            sp.kron(sp.eye(N), sp.csc_matrix(config.Q)),
            sp.csc_matrix(config.P),
            sp.kron(sp.eye(N), sp.csc_matrix(config.R)),
        ]
        if slack_weights:
            blocks.append(sp.diags(np.concatenate(slack_weights)))
        W = sp.block_diag(blocks, format="csc")
        W.eliminate_zeros()
        reference = np.concatenate(
            [
                np.tile(config.target, N + 1),
                np.tile(config.input_ref, N),
                np.full(lay.n_slack, config.omega_ref),
            ]
        )
        return W, reference

    def set_time(self, t: float, params: np.ndarray | None = None) -> None:
        """Set the step's time and run-time parameters: prediction step ``k`` sees ``t + k·Δt``.

        Writes the references of every step when they vary; the barriers read the times at
        every :meth:`set_parameters`.

        Parameters
        ----------
        t : float
            Time of the step (s).
        params : (n_p,) ndarray or None
            The run-time parameters, resolved (``World.resolve``); ``None``: the model's
            defaults.
        """
        world = self.model.world
        self._times = float(t) + self.model.system.dt * np.arange(self.config.horizon + 1)
        self._world_params = world.defaults.copy() if params is None else world.resolve(params)
        if self._moving is not None:
            targets, input_refs = self._moving.evaluate(self._times, self._world_params)
            view = self._views["zr"]
            split = self.layout.n_state_vars
            view[:split] = targets.ravel()
            view[split:] = input_refs[:-1].ravel()
            self.z_ref[: view.size] = view

    @property
    def times(self) -> np.ndarray:
        """Times ``(N+1,)`` (s) of the prediction steps of the current step (:meth:`set_time`)."""
        return self._times

    @property
    def world_parameters(self) -> np.ndarray:
        """The run-time parameters ``(n_p,)`` of the current step (:meth:`set_time`)."""
        return self._world_params

    def step_references(self) -> tuple[np.ndarray, np.ndarray]:
        """The references of every prediction step at the current time (:meth:`set_time`).

        For costs evaluated outside the QP.

        Returns
        -------
        targets : (N+1, n) ndarray
            Targets of ``x_0..x_N``.
        input_refs : (N, q) ndarray
            Input references of ``u_0..u_{N−1}``.
        """
        N, n, q = self.config.horizon, self.model.system.n, self.model.system.q
        if self._moving is None:
            return np.tile(self.config.target, (N + 1, 1)), np.tile(self.config.input_ref, (N, 1))
        view, split = self._views["zr"], self.layout.n_state_vars
        return view[:split].reshape(N + 1, n).copy(), view[split:].reshape(N, q).copy()

    # ------------------------------------------------------------------ hot loop
    def set_parameters(self, x0: np.ndarray, Xbar: np.ndarray, Ubar: np.ndarray) -> None:
        """Linearize at the nominal ``(Xbar, Ubar)`` and write ``theta``.

        ``previous-iterate``: ``x_{k+1} − x̄_{k+1} = A_k (x_k − x̄_k) + B_k (u_k − ū_k)``, Eq. (16b)
        as printed. ``sqp``: ``x_{k+1} = f(x̄_k, ū_k) + A_k δx_k + B_k δu_k`` (dynamically
        consistent; a deviation from the paper). Barriers: Eq. (19) or their Taylor expansion,
        each step's with the world at its time (:meth:`set_time`).

        Parameters
        ----------
        x0 : (n,) ndarray
            The measured state ``x(t)``, the fixed ``x_0``.
        Xbar : (N+1, n) ndarray
            Nominal states ``x̄_0..x̄_N``.
        Ubar : (N, q) ndarray
            Nominal inputs ``ū_0..ū_{N−1}``.
        """
        N = self.config.horizon
        X_in, U_in, X_next = self._stage_in
        X_in[:] = Xbar[:N]
        U_in[:] = Ubar
        X_next[:] = Xbar[1:]
        self._stage_eval()
        self._views["x0"][:] = x0
        for barrier, G_view, e_view, h0_view in self._barrier_views:
            G, e = barrier.linearize(Xbar, self._times, self._world_params)
            G_view[:] = G.ravel()
            e_view[:] = e
            h0_view[:] = G[0] @ x0[barrier.index] + e[0]

    def set_input_bounds(self, lower: np.ndarray | None, upper: np.ndarray | None = None) -> None:
        """Bound the inputs by ``lower, upper`` (a trust region), or by the input box.

        Only entries with a row are read: every entry under a trust region, else those whose
        box bound is finite.

        Parameters
        ----------
        lower : (N, q) ndarray or None
            Lower bounds of ``u_0..u_{N−1}``; ``None``: the input box (``upper`` is ignored).
        upper : (N, q) ndarray or None
            Upper bounds of ``u_0..u_{N−1}`` (required with ``lower``).
        """
        # The paper's scheme asks for the box at every iteration: written once.
        if lower is None:
            if self._on_box:
                return
            lower, upper = self._box_bounds
        self._on_box = lower is self._box_bounds[0]
        for key, values, rows in zip(
            ("u_lo", "u_hi"), (lower, upper), self._input_rows, strict=True
        ):
            if rows.any():
                self._views[key][:] = values[:, rows].ravel()

    def cost(self, z: np.ndarray) -> float:
        """The tracking and slack cost of Eq. (16a), ``(z − z_r)ᵀ W (z − z_r)`` (no elastic term).

        Parameters
        ----------
        z : (size,) ndarray
            A decision vector laid out as :attr:`layout`.

        Returns
        -------
        float
            The cost, with the references of the current time (:meth:`set_time`).
        """
        d, Wd, W = self._deviation, self._weighted, self.weights
        np.subtract(z, self.z_ref, out=d)
        Wd.fill(0.0)
        csc_matvec(W.shape[0], W.shape[1], W.indptr, W.indices, W.data, d, Wd)
        return float(d @ Wd)

    def objective_value(self, solution: np.ndarray) -> float:
        """The QP's objective at a solver's solution: :meth:`cost` plus the elastic penalty.

        Parameters
        ----------
        solution : (n_var,) ndarray
            A solver's primal solution, in the solver-vector layout (``qp.n_var`` entries:
            ``z`` and, in elastic mode, ``s``).

        Returns
        -------
        float
            ``cost(z) + μ Σ s`` (``μ`` the elastic weight, 0 without the elastic box).
        """
        z = solution[self._z_col : self._z_col + self.layout.size]
        return self.cost(z) + self.elastic_weight * float(self.elastic_slack(solution).sum())

    def elastic_slack(self, solution: np.ndarray) -> np.ndarray:
        """The elastic slacks ``s`` in a solver's solution.

        Parameters
        ----------
        solution : (n_var,) ndarray
            A solver's primal solution, in the solver-vector layout.

        Returns
        -------
        s : (N, n_boxed) ndarray
            One slack per step ``x_1..x_N`` and boxed state (a state with a finite bound);
            shape ``(N, 0)`` without the elastic box.
        """
        if self.elastic is None:
            return self._no_elastic
        s = solution[self._e_col : self._e_col + self.elastic.size]
        return s.reshape(self.config.horizon, -1)

    def cvxpy_solution(self) -> np.ndarray:
        """The CVXPY variables' values in the solver-vector layout (the ``cvxpy`` path).

        Returns
        -------
        (n_var,) ndarray
            ``z`` and ``s`` where CVXPY holds a value, NaN elsewhere.
        """
        full = np.full(self.qp.n_var, np.nan)
        for var, col in ((self.z, self._z_col), (self.elastic, self._e_col)):
            if var is not None and var.value is not None:
                full[col : col + var.size] = var.value
        return full

    def qp_data(self) -> QPData:
        """The QP for the current parameters (for set-up and for the reference checks).

        Returns
        -------
        QPData
            ``P, q, A, l, u`` with the equality rows first (``n_eq``).
        """
        return self.qp.data(self.theta)

    def qp_vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The parameter-dependent vectors of the QP for the current parameters (copies).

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
        return self.qp.vectors(self.theta)

    def qp_updates(self) -> dict[str, np.ndarray]:
        """The parameter-dependent QP data for the current parameters.

        Returns
        -------
        dict of str to ndarray
            Keywords of :meth:`QPSolver.update` (``Ax``, ``l``, ``u``, and ``q`` when a
            parameter enters it): views that the next call overwrites
            (:meth:`ParametricQP.updates`).
        """
        return self.qp.updates(self.theta)

    def feed(self, solver: QPSolver) -> None:
        """Hand the current parameters' data to a persistent solver (its update).

        Parameters
        ----------
        solver : QPSolver
            A solver set up on :meth:`qp_data`; receives :meth:`qp_updates`.
        """
        solver.update(**self.qp_updates())

    def push_to_cvxpy(self) -> None:
        """Copy ``theta`` into the ``cp.Parameter`` values (only the ``cvxpy`` path needs it)."""
        for name, param in self.params.items():
            param.value = self._views[name].reshape(param.shape).copy()

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Split a solver's solution vector into states, inputs and slacks.

        Parameters
        ----------
        z : (n_var,) ndarray
            A solver's primal solution, in the solver-vector layout.

        Returns
        -------
        X : (N+1, n) ndarray
            States ``x_0..x_N``.
        U : (N, q) ndarray
            Inputs ``u_0..u_{N−1}``.
        omega : (n_barriers, m_cbf, N) ndarray
            Slacks, NaN where absent (:meth:`Layout.unpack`).
        """
        return self.layout.unpack(z[self._z_col : self._z_col + self.layout.size])

    def analytic_size(self) -> tuple[int, int, int]:
        """The QP's size counted from the formulation, not from CVXPY's canonicalization.

        Returns
        -------
        n_variables : int
            ``z`` and the elastic slacks.
        n_equality : int
            ``x_0 = x(t)`` and the dynamics, ``(N+1)·n``.
        n_inequality : int
            DHOCBF rows (one per slack), finite box sides (every input side under a trust
            region) and the elastic slacks' signs.
        """
        system, N = self.model.system, self.config.horizon
        finite = (np.isfinite(system.x_lower).sum() + np.isfinite(system.x_upper).sum()) * N + (
            np.isfinite(system.u_lower).sum() + np.isfinite(system.u_upper).sum()
        ) * N
        if self.trust_region:
            finite += (
                2 * system.q * N
                - (np.isfinite(system.u_lower).sum() + np.isfinite(system.u_upper).sum()) * N
            )
        n_eq = system.n * (N + 1)
        n_elastic = self.elastic.size if self.elastic is not None else 0
        return (
            self.layout.size + n_elastic,
            n_eq,
            int(self.layout.n_slack + finite + n_elastic),
        )


def _layout(n: int, q: int, N: int, mcbf: int, n_barriers: int) -> Layout:
    """The :class:`Layout` of ``z``: each barrier's slacks of order ``i`` for ``k = 1..N−i+1``."""
    slack, offset = [], 0
    for _ in range(n_barriers):
        orders = []
        for i in range(1, mcbf + 1):
            count = N - i + 1
            orders.append(slice(offset, offset + count))
            offset += count
        slack.append(tuple(orders))
    return Layout(n, q, N, offset, tuple(slack))


def order_rows(gamma: tuple[float, ...], i: int, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the order-i condition (Eq. (14)) for ``k = 1..N−i+1``.

    ``Σ_ν c_ν ψ̃_0(x_{k+ν}) − ρ^k Σ_{ν≥1} c_ν ψ̃_0(x_ν) ≥ ω_{k,i} c_0 ρ^k ψ̃_0(x_0)``,
    ``ρ = 1 − γ_i``, ``c_ν = c_{ν,i}`` of :func:`shift_coefficients`.

    Parameters
    ----------
    gamma : tuple of float
        The DHOCBF rates ``γ_1..γ_{m_cbf}``.
    i : int
        The order, ``1 ≤ i ≤ m_cbf``.
    N : int
        The horizon.

    Returns
    -------
    T : (N−i+1, N+1) ndarray
        The left-hand sides, acting on ``(ψ̃_0(x_0), …, ψ̃_0(x_N))``.
    w_coef : (N−i+1,) ndarray
        The factors ``c_0 ρ^k`` of ``ω_{k,i} ψ̃_0(x_0)``.
    """
    c = shift_coefficients(gamma, i)
    rho = 1.0 - gamma[i - 1]
    ks = np.arange(1, N - i + 2)
    T = np.zeros((ks.size, N + 1))
    for row, k in enumerate(ks):
        T[row, k : k + i] += c
        T[row, 1:i] -= rho**k * c[1:]
    return T, c[0] * rho**ks


def _scatter(rows: np.ndarray, size: int) -> sp.csc_matrix:
    """Sparse ``(size, rows.size)`` summing each entry into its row."""
    rows = np.asarray(rows).ravel()
    return sp.csc_matrix(
        (np.ones(rows.size), (rows, np.arange(rows.size))), shape=(size, rows.size)
    )


def cftoc_pair(
    model: Model,
    config: MPCConfig,
    reference: Reference | None = None,
    build: type[CFTOC] = CFTOC,
) -> dict[bool, CFTOC]:
    """The CFTOCs a controller iterates on: the hard state box, and the elastic one.

    The hard one under ``False``; the elastic one under ``True``, when
    ``config.elastic_box`` is set.

    Two compiled problems, each for its own persistent solver, so that the elastic rows cost
    nothing while the hard box is feasible.

    Parameters
    ----------
    model : Model
    config : MPCConfig
    reference : Reference, optional
        The moving references (see :class:`CFTOC`).
    build : type
        :class:`CFTOC` or a subclass (the compiled path's).

    Returns
    -------
    dict of bool to CFTOC
    """
    pair = {False: build(model, config.with_(elastic=None), reference)}
    if config.elastic_box is not None:
        pair[True] = build(model, config, reference)
    return pair
