"""Dynamical systems: named states and inputs, a discrete-time map, box bounds.

A continuous-time right-hand side is discretized here (forward Euler or RK4) so that every
later layer sees only the map ``x_{k+1} = f(x_k, u_k)`` of the paper's Eq. (1).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import cached_property

import casadi as ca
import numpy as np

from impc_framework.errors import SpecError

INTEGRATORS = ("euler", "rk4", "discrete")


def _bounds(values: Sequence[float] | None, size: int, field: str, fill: float) -> np.ndarray:
    if values is None:
        return np.full(size, fill)
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SpecError(field, values, "must be a list of numbers") from exc
    if array.ndim == 0:
        array = np.full(size, float(array))
    if array.shape != (size,):
        raise SpecError(field, values, f"must have length {size}, one entry per name")
    if np.isnan(array).any():
        raise SpecError(field, values, "must not contain NaN")
    return array


class System:
    """A discrete-time system ``x_{k+1} = f(x_k, u_k)`` with box bounds (paper Eq. (1)).

    Use :meth:`build` to make one from a right-hand side.

    Parameters
    ----------
    states : sequence of str
        Names of the ``n`` state coordinates, in the order of ``x``.
    inputs : sequence of str
        Names of the ``q`` input coordinates, in the order of ``u``.
    symbols : Mapping[str, casadi.SX]
        CasADi scalar symbols for every state and input name.
    update : casadi.SX
        The discrete map as a CasADi column ``(n, 1)`` in the symbols.
    dt : float
        Sampling time (s); recorded, used by the integrators and by the NMPC paper variant.
    integrator : {"euler", "rk4", "discrete"}
        How ``update`` was obtained.
    state_bounds : tuple of ((n,) ndarray, (n,) ndarray)
        ``(lower, upper)`` of the states; ``±inf`` for none.
    input_bounds : tuple of ((q,) ndarray, (q,) ndarray)
        ``(lower, upper)`` of the inputs; ``±inf`` for none.

    Raises
    ------
    SpecError
        When a lower bound exceeds its upper bound.
    """

    def __init__(
        self,
        states: Sequence[str],
        inputs: Sequence[str],
        symbols: Mapping[str, ca.SX],
        update: ca.SX,
        *,
        dt: float,
        integrator: str,
        state_bounds: tuple[np.ndarray, np.ndarray],
        input_bounds: tuple[np.ndarray, np.ndarray],
    ) -> None:
        self.states = tuple(states)
        self.inputs = tuple(inputs)
        self.symbols = dict(symbols)
        self.x = ca.vertcat(*(symbols[s] for s in self.states))
        self.u = ca.vertcat(*(symbols[s] for s in self.inputs))
        self.update = update
        self.dt = dt
        self.integrator = integrator
        self.x_lower, self.x_upper = state_bounds
        self.u_lower, self.u_upper = input_bounds
        self._rollouts: dict[int, _BufferedRollout] = {}
        if np.any(self.x_lower > self.x_upper):
            raise SpecError("system.state_bounds", state_bounds, "lower must not exceed upper")
        if np.any(self.u_lower > self.u_upper):
            raise SpecError("system.input_bounds", input_bounds, "lower must not exceed upper")

    @classmethod
    def build(
        cls,
        states: Sequence[str],
        inputs: Sequence[str],
        dynamics: Mapping[str, ca.SX] | Sequence[ca.SX],
        *,
        symbols: Mapping[str, ca.SX],
        dt: float,
        integrator: str = "euler",
        state_bounds: tuple[Sequence[float] | None, Sequence[float] | None] = (None, None),
        input_bounds: tuple[Sequence[float] | None, Sequence[float] | None] = (None, None),
    ) -> System:
        """Build a system from a right-hand side (``euler``/``rk4``) or a map (``discrete``).

        Parameters
        ----------
        states : sequence of str
            Names of the ``n`` states.
        inputs : sequence of str
            Names of the ``q`` inputs.
        dynamics : Mapping[str, casadi.SX] or sequence of casadi.SX
            One expression per state, as a mapping keyed by state name or a sequence in state
            order. For ``euler`` and ``rk4`` it is ``dx/dt``; for ``discrete`` it is
            ``x_{k+1}`` itself.
        symbols : Mapping[str, casadi.SX]
            CasADi scalar symbols for every state and input name.
        dt : float
            Sampling time, in s; > 0.
        integrator : {"euler", "rk4", "discrete"}, optional
            Forward Euler, the classical fourth-order Runge–Kutta step (inputs held over the
            step), or no discretization.
        state_bounds : tuple of (sequence of float or None, sequence of float or None), optional
            ``(lower, upper)`` of the states: ``n`` numbers or one for all, ``None`` for none.
        input_bounds : tuple of (sequence of float or None, sequence of float or None), optional
            ``(lower, upper)`` of the inputs, likewise with ``q``.

        Returns
        -------
        System
            The discrete-time system.

        Raises
        ------
        SpecError
            For an unknown integrator, a ``dt`` that is not a positive finite number, dynamics
            that do not give exactly one expression per state, or bounds that are not numbers,
            have the wrong length, contain NaN or cross.
        """
        if integrator not in INTEGRATORS:
            raise SpecError(
                "system.integrator", integrator, f"must be one of {', '.join(INTEGRATORS)}"
            )
        if not (isinstance(dt, int | float) and np.isfinite(dt) and dt > 0):
            raise SpecError("system.dt", dt, "must be a positive number of seconds")
        if isinstance(dynamics, Mapping):
            missing = [s for s in states if s not in dynamics]
            extra = [k for k in dynamics if k not in states]
            if missing or extra:
                raise SpecError(
                    "system.dynamics",
                    sorted(dynamics),
                    f"needs exactly one expression per state {list(states)}"
                    + (f"; missing {missing}" if missing else "")
                    + (f"; unknown {extra}" if extra else ""),
                )
            rhs = [dynamics[s] for s in states]
        else:
            rhs = list(dynamics)
            if len(rhs) != len(states):
                raise SpecError("system.dynamics", rhs, f"needs {len(states)} expressions")
        x = ca.vertcat(*(symbols[s] for s in states))
        u = ca.vertcat(*(symbols[s] for s in inputs))
        g = ca.vertcat(*rhs)
        if integrator == "discrete":
            update = g
        elif integrator == "euler":
            update = x + dt * g
        else:
            field = ca.Function("rhs", [x, u], [g])
            k1 = field(x, u)
            k2 = field(x + dt / 2 * k1, u)
            k3 = field(x + dt / 2 * k2, u)
            k4 = field(x + dt * k3, u)
            update = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        n, q = len(states), len(inputs)
        return cls(
            states,
            inputs,
            symbols,
            update,
            dt=float(dt),
            integrator=integrator,
            state_bounds=(
                _bounds(state_bounds[0], n, "system.state_bounds.lower", -np.inf),
                _bounds(state_bounds[1], n, "system.state_bounds.upper", np.inf),
            ),
            input_bounds=(
                _bounds(input_bounds[0], q, "system.input_bounds.lower", -np.inf),
                _bounds(input_bounds[1], q, "system.input_bounds.upper", np.inf),
            ),
        )

    @property
    def n(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def q(self) -> int:
        """Number of inputs."""
        return len(self.inputs)

    @cached_property
    def f(self) -> ca.Function:
        """``f(x, u) -> x_next``, the discrete map (Eq. (1))."""
        return ca.Function("f", [self.x, self.u], [self.update], ["x", "u"], ["x_next"])

    @cached_property
    def jacobian_sparsity(
        self,
    ) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """Structural nonzeros ``((rows_A, cols_A), (rows_B, cols_B))`` of ``∂f/∂x``, ``∂f/∂u``.

        The order is the order of :attr:`linearization`'s nonzero outputs.
        """
        out = []
        for var in (self.x, self.u):
            rows, cols = ca.jacobian(self.update, var).sparsity().get_triplet()
            out.append((np.asarray(rows, dtype=int), np.asarray(cols, dtype=int)))
        return out[0], out[1]

    @cached_property
    def linearization(self) -> ca.Function:
        """``(x, u) -> (f, A_nz, B_nz)``: the map and the structural nonzeros of A, B (Eq. (10)).

        Structural zeros of the Jacobians are never parameters of the QP, so its sparsity is
        that of the model, not of dense blocks.
        """
        jac_x = ca.jacobian(self.update, self.x)
        jac_u = ca.jacobian(self.update, self.u)
        a_nz = ca.vertcat(*jac_x.nonzeros()) if jac_x.nnz() else ca.SX(0, 1)
        b_nz = ca.vertcat(*jac_u.nonzeros()) if jac_u.nnz() else ca.SX(0, 1)
        return ca.Function("lin", [self.x, self.u], [self.update, a_nz, b_nz])

    def stage_linearization(self, mode: str) -> ca.Function:
        """``(x̄_k, ū_k, x̄_{k+1}) -> (A_nz, B_nz, r_k)`` for one stage of the linearized dynamics.

        ``x_{k+1} = A_k x_k + B_k u_k + r_k`` with ``r_k = t_k − A_k x̄_k − B_k ū_k``. One
        expanded SX function, so a horizon of stages is one mapped call.

        Parameters
        ----------
        mode : {"previous-iterate", "sqp"}
            ``previous-iterate``: ``t_k = x̄_{k+1}`` (Eq. (16b) as printed); any other value
            (``sqp``): ``t_k = f(x̄_k, ū_k)``.

        Returns
        -------
        casadi.Function
            ``(x̄_k: (n, 1), ū_k: (q, 1), x̄_{k+1}: (n, 1)) -> (A_nz, B_nz, r_k: (n, 1))``, the
            Jacobians' structural nonzeros in the order of :attr:`jacobian_sparsity`.
        """
        jac_x = ca.jacobian(self.update, self.x)
        jac_u = ca.jacobian(self.update, self.u)
        x_next = ca.SX.sym("x_next", self.n)
        target = x_next if mode == "previous-iterate" else self.update
        residual = target - ca.mtimes(jac_x, self.x) - ca.mtimes(jac_u, self.u)
        _, a_nz, b_nz = self.linearization(self.x, self.u)
        return ca.Function("stage", [self.x, self.u, x_next], [a_nz, b_nz, residual])

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Dense ``A = ∂f/∂x`` ``(n, n)`` and ``B = ∂f/∂u`` ``(n, q)`` at one point (Eq. (10)).

        Parameters
        ----------
        x : (n,) ndarray
            The state.
        u : (q,) ndarray
            The input.

        Returns
        -------
        tuple of ((n, n) ndarray, (n, q) ndarray)
            ``(A, B)``.
        """
        _, a_nz, b_nz = self.linearization(x, u)
        (ra, ca_), (rb, cb) = self.jacobian_sparsity
        A = np.zeros((self.n, self.n))
        B = np.zeros((self.n, self.q))
        A[ra, ca_] = np.asarray(a_nz).ravel()
        B[rb, cb] = np.asarray(b_nz).ravel()
        return A, B

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One step of the true nonlinear plant, ``f(x, u)`` (Eq. (1)).

        Parameters
        ----------
        x : (n,) ndarray
            The state.
        u : (q,) ndarray
            The input.

        Returns
        -------
        (n,) ndarray
            ``x_next``.
        """
        return np.asarray(self.f(x, u)).ravel()

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """States ``X: (N+1, n)`` from ``x0: (n,)`` under inputs ``U: (N, q)``.

        Parameters
        ----------
        x0 : (n,) ndarray
            The initial state, ``X[0]``.
        U : (N, q) ndarray
            The inputs; ``N = 0`` gives ``x0`` alone.

        Returns
        -------
        (N+1, n) ndarray
            The states of the true nonlinear map, a new array.
        """
        horizon = U.shape[0]
        if horizon == 0:
            return np.asarray(x0, dtype=float).reshape(1, self.n)
        if horizon not in self._rollouts:
            self._rollouts[horizon] = _BufferedRollout(self.f.mapaccum(horizon), self.n, self.q)
        return self._rollouts[horizon](x0, U)

    def in_box(self, x: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether ``x: (n,)`` lies in the state box.

        Parameters
        ----------
        x : (n,) ndarray
            The state.
        tol : float, optional
            How far outside a bound still counts as inside.

        Returns
        -------
        bool
            ``True`` when ``x_lower − tol ≤ x ≤ x_upper + tol`` entry by entry.
        """
        return bool(np.all(x >= self.x_lower - tol) and np.all(x <= self.x_upper + tol))


class _BufferedRollout:
    """A mapped rollout called through fixed buffers, with no conversion per call.

    A plain call converts its arguments to CasADi matrices and back (docs/choices.md,
    "Buffered CasADi calls").
    """

    def __init__(self, mapped: ca.Function, n: int, q: int) -> None:
        horizon = mapped.size2_out(0)
        # C-order (N, q) is CasADi's (q, N), and the rows 1..N of (N+1, n) its (n, N).
        self._x0, self._U = np.zeros(n), np.zeros((horizon, q))
        self._X = np.zeros((horizon + 1, n))
        self._buffer, self._eval = mapped.buffer()
        self._buffer.set_arg(0, memoryview(self._x0))
        self._buffer.set_arg(1, memoryview(self._U))
        self._buffer.set_res(0, memoryview(self._X[1:]))

    def __call__(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        self._x0[:] = np.asarray(x0, dtype=float).reshape(-1)
        self._U[:] = U
        self._eval()
        self._X[0] = self._x0
        return self._X.copy()
