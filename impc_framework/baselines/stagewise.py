"""The NMPC-DHOCBF NLP in stage-wise form, as FATROP's ``structure_detection: 'auto'`` wants it.

FATROP exploits the optimal-control structure: stage ``k`` holds states ``s_k`` and controls
``c_k``, a gap-closing equality ``s_{k+1} − F(s_k, c_k) = 0`` links stage ``k`` to ``k+1``, and
every other constraint of stage ``k`` may depend on ``(s_k, c_k)`` alone. CasADi finds the
stages from the sparsity of the constraint Jacobian when the decision vector is ordered
``[s_0, c_0, s_1, c_1, …, s_N]`` and the rows ``[gap_0, path_0, gap_1, path_1, …, path_N]``.

The relaxed DHOCBF condition of order ``i`` at step ``k`` (Eq. (8) with the chain of Eq. (7))

    ψ_{i−1}(x_{k+1}) − ω_{k,i} (1 − γ_i) ψ_{i−1}(x_k) ≥ 0

involves ``h(x_k), …, h(x_{k+i})``: ``i + 1`` consecutive steps, not one stage. It is moved to
stage ``j = k + i − 1``, where ``x_{j+1} = f(x_j, u_j)`` is substituted for the next state and
the earlier values ``h(x_{j−1}), …, h(x_{j−m_cbf+1})`` are carried by lifted states
(``m_cbf − 1`` per barrier, one for the paper's ``m_cbf = 2``) with the dynamics
``z_{j+1} = (h(x_j), z_j[:−1])``. The slack ``ω_{k,i}`` becomes a control of stage ``j``.
``x_0`` is a variable fixed to the parameter ``x(t)`` by an equality of stage 0; the lifted
states of stage 0 stand for steps before ``t``, which no row reads, and are fixed to 0.

On every point that satisfies the dynamics the rows equal the original ones (checked row by
row in the tests); the original constraints stay the ones a solution is accepted on.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from impc_framework.model.barriers import Barrier
from impc_framework.model.spec import Spec


def relaxed_row(
    h_values: Sequence[ca.SX], gammas: Sequence[float], omega: ca.SX, scale: float
) -> ca.SX:
    """The order-``i`` relaxed DHOCBF row from ``h(x_k), …, h(x_{k+i})`` (``i + 1`` values).

    ``ψ_s`` is built by Eq. (7), each order multiplied by ``scale`` (``1/Δt`` in the paper
    variant, else 1); the row is ``ψ_{i−1}(x_{k+1}) − ω (1 − γ_i) ψ_{i−1}(x_k)`` (Eq. (8)).
    """
    psi = list(h_values)
    order = len(psi) - 1
    for s in range(order - 1):
        rho = 1.0 - gammas[s]
        psi = [scale * (psi[t + 1] - rho * psi[t]) for t in range(len(psi) - 1)]
    return psi[1] - omega * (1.0 - gammas[order - 1]) * psi[0]


@dataclass(frozen=True)
class StagewiseNLP:
    """The stage-wise NLP and the index maps to and from the original decision vector.

    The original decision is ``w = [x_1..x_N, u_0..u_{N−1}, ω]`` (``NMPC``'s layout, ``ω`` by
    barrier, order, step); the stage-wise one ``v = [x_0, z_0, u_0, ω|_0, x_1, z_1, …]``.

    Attributes
    ----------
    nlp
        CasADi NLP ``{"x": v, "p": (x(t), t, parameters), "f": cost, "g": rows}``.
    equality
        One flag per row of ``g`` (FATROP's ``equality`` option).
    lbv, ubv, lbg, ubg
        Bounds of ``v`` and of ``g``.
    original_index
        ``(len(w),)``: where each entry of ``w`` sits in ``v``.
    state0_index
        ``(n,)``: where ``x_0`` sits in ``v``.
    lifted_index
        ``(N+1, n_z)``: where the lifted states ``z_k`` sit in ``v``.
    dynamics_rows, cbf_rows
        Rows of ``g`` that are the original dynamics rows and the original DHOCBF rows, in the
        original order (``NMPC``'s ``g``).
    stage_sizes
        ``(states, controls)`` of each stage ``k = 0..N``, as FATROP should detect them.
    """

    nlp: dict[str, ca.SX]
    equality: tuple[bool, ...]
    lbv: np.ndarray
    ubv: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    original_index: np.ndarray
    state0_index: np.ndarray
    lifted_index: np.ndarray
    dynamics_rows: np.ndarray
    cbf_rows: np.ndarray
    stage_sizes: tuple[tuple[int, int], ...]

    def to_stagewise(self, x: np.ndarray, w: np.ndarray, lifted: np.ndarray) -> np.ndarray:
        """``v`` from ``x(t): (n,)``, the original ``w`` and the lifted states ``(N+1, n_z)``."""
        v = np.zeros(self.lbv.size)
        v[self.original_index] = w
        v[self.state0_index] = x
        v[self.lifted_index] = lifted
        return v

    def to_original(self, v: np.ndarray) -> np.ndarray:
        """The original ``w`` from a stage-wise ``v``."""
        return v[self.original_index]


def lifted_states(
    barriers: Sequence[Barrier],
    X: np.ndarray,
    mcbf: int,
    times: np.ndarray | None = None,
    params: np.ndarray | None = None,
) -> np.ndarray:
    """``z_k = [h_b(x_{k−1}), …, h_b(x_{k−m_cbf+1})]`` per barrier ``b`` for ``X: (N+1, n)``,
    each ``h`` at its state's time ``times: (N+1,)`` (default 0) and parameters ``params``.

    Steps before ``k = 0`` are 0 (no row reads them). Returns ``(N+1, len(barriers)·(m_cbf−1))``.
    """
    depth = max(mcbf - 1, 0)
    Z = np.zeros((X.shape[0], len(barriers) * depth))
    for b, barrier in enumerate(barriers):
        h = barrier.values(X, times, params)
        for lag in range(1, depth + 1):
            Z[lag:, b * depth + lag - 1] = h[:-lag]
    return Z


def build_stagewise(
    spec: Spec,
    barriers: Sequence[Callable[[ca.SX, int], ca.SX]],
    params: ca.SX,
    steps: Sequence[range],
    slack: Sequence[Sequence[slice]],
    boxed: int,
    scale: float,
    objective: ca.Function,
) -> StagewiseNLP:
    """Reformulate ``NMPC``'s NLP stage-wise (module docstring).

    Parameters
    ----------
    spec
        The model and MPC configuration ``NMPC`` was built from.
    barriers
        ``barriers[b](x, k)``: ``ψ_0`` of each barrier with DHOCBF rows (none when
        ``m_cbf = 0``) at state ``x`` and the time of step ``k``, in terms of ``params``.
    params
        The NLP's parameter ``(x(t), t, run-time parameters)``; ``x(t)`` comes first.
    steps
        ``steps[i−1]``: the steps ``k`` of the order-``i`` rows (``cbf_steps``).
    slack
        ``slack[b][i−1]``: the slice of ``ω`` holding barrier ``b``'s order-``i`` slacks.
    boxed
        The state box applies to ``x_1..x_boxed``.
    scale
        Factor of each order of the chain (``relaxed_row``).
    objective
        ``NMPC``'s cost ``J(w, params)`` on the original decision vector.
    """
    system, cfg = spec.model.system, spec.mpc
    n, q, N, m = system.n, system.q, cfg.horizon, cfg.mcbf
    depth = max(m - 1, 0)
    n_z = len(barriers) * depth
    n_w = sum(sl.stop - sl.start for orders in slack for sl in orders)
    # Slacks of each stage, in (barrier, order) order: (original index in ω, b, i, k).
    stage_slacks: list[list[tuple[int, int, int, int]]] = [[] for _ in range(N)]
    for b, orders in enumerate(slack):
        for i, sl in enumerate(orders, start=1):
            for row, k in enumerate(steps[i - 1]):
                stage_slacks[k + i - 1].append((sl.start + row, b, i, k))

    p = params
    xs = [ca.SX.sym(f"x{k}", n) for k in range(N + 1)]
    zs = [ca.SX.sym(f"z{k}", n_z) for k in range(N + 1)]
    us = [ca.SX.sym(f"u{k}", q) for k in range(N)]
    oms = [ca.SX.sym(f"w{k}", len(stage_slacks[k])) for k in range(N)]

    parts: list[ca.SX] = []
    lbv: list[np.ndarray] = []
    ubv: list[np.ndarray] = []
    original_index = np.empty(N * n + N * q + n_w, dtype=int)
    lifted_index = np.empty((N + 1, n_z), dtype=int)
    state0_index = np.arange(n)
    offset = 0
    sizes = []
    for k in range(N + 1):
        x_lo = system.x_lower if 1 <= k <= boxed else np.full(n, -np.inf)
        x_hi = system.x_upper if 1 <= k <= boxed else np.full(n, np.inf)
        if k >= 1:
            original_index[(k - 1) * n : k * n] = offset + np.arange(n)
        lifted_index[k] = offset + n + np.arange(n_z)
        z_lo = np.zeros(n_z) if k == 0 else np.full(n_z, -np.inf)
        z_hi = np.zeros(n_z) if k == 0 else np.full(n_z, np.inf)
        parts += [xs[k], zs[k]]
        lbv += [x_lo, z_lo]
        ubv += [x_hi, z_hi]
        offset += n + n_z
        if k == N:
            sizes.append((n + n_z, 0))
            break
        base = N * n + k * q
        original_index[base : base + q] = offset + np.arange(q)
        for pos, (w_index, *_) in enumerate(stage_slacks[k]):
            original_index[N * (n + q) + w_index] = offset + q + pos
        n_om = len(stage_slacks[k])
        parts += [us[k], oms[k]]
        lbv += [system.u_lower, np.full(n_om, -np.inf)]
        ubv += [system.u_upper, np.full(n_om, np.inf)]
        offset += q + n_om
        sizes.append((n + n_z, q + n_om))

    rows: list[ca.SX] = []
    equality: list[bool] = []
    dynamics_rows = np.empty(N * n, dtype=int)
    cbf_rows = np.empty(n_w, dtype=int)

    def add(expr: ca.SX, is_equality: bool) -> np.ndarray:
        start = sum(r.numel() for r in rows)
        rows.append(expr)
        equality.extend([is_equality] * expr.numel())
        return start + np.arange(expr.numel())

    for k in range(N + 1):
        h_now = [h(xs[k], k) for h in barriers]
        if k < N:
            x_next = system.f(xs[k], us[k])
            dynamics_rows[k * n : (k + 1) * n] = add(xs[k + 1] - x_next, True)
            carried = []
            for b in range(len(barriers)):
                carried += [h_now[b], *(zs[k][b * depth + lag] for lag in range(depth - 1))]
            if n_z:
                add(zs[k + 1] - ca.vertcat(*carried), True)
        if k == 0:
            add(xs[0] - p[:n], True)
        if k == N:
            continue
        h_next = [h(x_next, k + 1) for h in barriers]
        for pos, (w_index, b, i, _) in enumerate(stage_slacks[k]):
            past = [zs[k][b * depth + lag - 1] for lag in range(i - 1, 0, -1)]
            row = relaxed_row([*past, h_now[b], h_next[b]], cfg.gamma, oms[k][pos], scale)
            cbf_rows[w_index] = add(row, False)[0]

    v = ca.vertcat(*parts)
    # The original cost on the stage-wise variables (x_0 is a variable here, fixed to x(t)).
    cost = objective(v[original_index.tolist()], p)

    g = ca.vertcat(*rows)
    eq = np.array(equality, dtype=bool)
    return StagewiseNLP(
        nlp={"x": v, "p": p, "f": cost, "g": g},
        equality=tuple(bool(e) for e in eq),
        lbv=np.concatenate(lbv),
        ubv=np.concatenate(ubv),
        lbg=np.zeros(eq.size),
        ubg=np.where(eq, 0.0, np.inf),
        original_index=original_index,
        state0_index=state0_index,
        lifted_index=lifted_index,
        dynamics_rows=dynamics_rows,
        cbf_rows=cbf_rows,
        stage_sizes=tuple(sizes),
    )
