"""The NMPC-DHOCBF NLP in stage-wise form, as FATROP's ``structure_detection: 'auto'`` wants it.

Stage ``k`` holds states ``s_k`` and controls ``c_k``; a gap-closing equality
``s_{k+1} − F(s_k, c_k) = 0`` links it to stage ``k+1``, and its other rows depend on
``(s_k, c_k)`` alone. CasADi finds the stages from the Jacobian's sparsity, with the decision
ordered ``[s_0, c_0, s_1, c_1, …, s_N]`` and the rows ``[gap_0, path_0, gap_1, …, path_N]``.
The relaxed DHOCBF row of order ``i`` at step ``k`` (Eq. (8), chain of Eq. (7)) reads
``h(x_k), …, h(x_{k+i})``; it moves to stage ``j = k + i − 1``, with ``x_{j+1} = f(x_j, u_j)``
substituted and the earlier values of ``h`` carried by lifted states (``m_cbf − 1`` per
barrier), and its slack becomes a control of stage ``j``. ``x_0`` is a variable fixed to
``x(t)``. Where the dynamics hold the rows equal the original ones; a solution is accepted
on the original constraints. Derivation: docs/choices.md ("FATROP's stage-wise form").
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
    """The order-``i`` relaxed DHOCBF row from ``h(x_k), …, h(x_{k+i})``.

    ``ψ_s`` is built by Eq. (7), each order multiplied by ``scale`` (``1/Δt`` in the paper
    variant, else 1); the row is ``ψ_{i−1}(x_{k+1}) − ω (1 − γ_i) ψ_{i−1}(x_k)`` (Eq. (8)).

    Parameters
    ----------
    h_values : sequence of casadi.SX
        ``h(x_k), …, h(x_{k+i})``: ``i + 1`` scalars, which set the order ``i``.
    gammas : sequence of float
        The rates ``γ_1..γ_i`` (at least ``i``).
    omega : casadi.SX
        The slack ``ω_{k,i}``.
    scale : float
        Factor of each order of the chain.

    Returns
    -------
    casadi.SX
        The row's left-hand side, ``≥ 0`` when the condition holds.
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

    Parameters
    ----------
    nlp : dict of str to casadi.SX
        CasADi NLP ``{"x": v, "p": (x(t), t, parameters), "f": cost, "g": rows}``.
    equality : tuple of bool
        One flag per row of ``g`` (FATROP's ``equality`` option).
    lbv : (n_v,) ndarray
        Lower bounds of ``v``.
    ubv : (n_v,) ndarray
        Upper bounds of ``v``.
    lbg : (n_g,) ndarray
        Lower bounds of ``g`` (zeros).
    ubg : (n_g,) ndarray
        Upper bounds of ``g`` (0 on the equalities, ``+inf`` on the DHOCBF rows).
    original_index : (len(w),) ndarray
        Where each entry of ``w`` sits in ``v``.
    state0_index : (n,) ndarray
        Where ``x_0`` sits in ``v``.
    lifted_index : (N+1, n_z) ndarray
        Where the lifted states ``z_k`` sit in ``v``.
    dynamics_rows : (N·n,) ndarray
        Rows of ``g`` that are the original dynamics rows, in the original order
        (``NMPC``'s ``g``).
    cbf_rows : (n_ω,) ndarray
        Rows of ``g`` that are the original DHOCBF rows, in the original order (one per
        slack).
    stage_sizes : tuple of tuple of int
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
        """The stage-wise point of an original one.

        Parameters
        ----------
        x : (n,) ndarray
            The measured state ``x(t)``, for ``x_0``.
        w : (len(w),) ndarray
            The original decision ``[x_1..x_N, u, ω]``.
        lifted : (N+1, n_z) ndarray
            The lifted states ``z_k`` (:func:`lifted_states`).

        Returns
        -------
        v : (n_v,) ndarray
            The stage-wise decision.
        """
        v = np.zeros(self.lbv.size)
        v[self.original_index] = w
        v[self.state0_index] = x
        v[self.lifted_index] = lifted
        return v

    def to_original(self, v: np.ndarray) -> np.ndarray:
        """The original decision of a stage-wise point.

        Parameters
        ----------
        v : (n_v,) ndarray
            A stage-wise decision.

        Returns
        -------
        w : (len(w),) ndarray
            ``[x_1..x_N, u, ω]``.
        """
        return v[self.original_index]


def lifted_states(
    barriers: Sequence[Barrier],
    X: np.ndarray,
    mcbf: int,
    times: np.ndarray | None = None,
    params: np.ndarray | None = None,
) -> np.ndarray:
    """The lifted states ``z_k = [h_b(x_{k−1}), …, h_b(x_{k−m_cbf+1})]`` of a trajectory.

    Steps before ``k = 0`` are 0 (no row reads them).

    Parameters
    ----------
    barriers : sequence of Barrier
        The barriers with DHOCBF rows, in order.
    X : (N+1, n) ndarray
        States ``x_0..x_N``.
    mcbf : int
        The DHOCBF order ``m_cbf``.
    times : (N+1,) ndarray or None
        Time of each state (s); ``None``: 0.
    params : (n_p,) ndarray or None
        Run-time parameters; ``None``: the defaults.

    Returns
    -------
    Z : (N+1, n_barriers·(m_cbf−1)) ndarray
        ``z_k`` row by row, barrier by barrier, most recent value first.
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

    Returns
    -------
    StagewiseNLP
        The stage-wise NLP (cost ``J`` of the original decision, ``x_0`` priced through
        ``params``) and its index maps.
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
