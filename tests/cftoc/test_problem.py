"""CFTOC (Eq. (16)): Z coefficients, DPP, canonical size, parameter map, linearized constraints."""

from __future__ import annotations

import cvxpy as cp
import cvxpy.settings as cps
import numpy as np
import pytest

from impc_framework import load_spec
from impc_framework.cftoc import CFTOC, shift_coefficients, z_coefficients
from impc_framework.cftoc.problem import order_rows as _order_rows
from tests.conftest import SPECS


def _recursion(psi0: np.ndarray, gamma, order: int) -> np.ndarray:
    """ψ_order(x_k) by the DCBF chain (Eq. (7)) applied to a sequence ψ_0(x_k)."""
    psi = psi0.copy()
    for i in range(order):
        psi = psi[1:] - (1 - gamma[i]) * psi[:-1]
    return psi


@pytest.mark.parametrize("m", [1, 2, 3, 4])
def test_shift_polynomial_reproduces_the_recursion(m):
    rng = np.random.default_rng(m)
    for _ in range(20):
        gamma = rng.uniform(0.05, 1.0, m)
        psi0 = rng.normal(size=12)
        for i in range(1, m + 1):
            c = shift_coefficients(gamma, i)
            assert c[-1] == 1.0
            expected = _recursion(psi0, gamma, i - 1)
            unrolled = np.array([c @ psi0[k : k + i] for k in range(expected.size)])
            np.testing.assert_allclose(unrolled, expected, atol=1e-12)


@pytest.mark.parametrize("m", [1, 2, 3, 4])
def test_order_rows_are_the_unrolled_condition_eq13(m):
    """With ω = 1 each row is ψ_{i−1}(x_k) − (1−γ_i)^k ψ_{i−1}(x_0), the unrolled condition."""
    rng = np.random.default_rng(10 + m)
    N = 9
    gamma = rng.uniform(0.05, 1.0, m)
    psi0 = rng.normal(size=N + 1)
    for i in range(1, m + 1):
        T, w_coef = _order_rows(tuple(gamma), i, N)
        psi_prev = _recursion(psi0, gamma, i - 1)  # ψ_{i−1}(x_k), k = 0..N−i+1
        ks = np.arange(1, N - i + 2)
        rho = 1 - gamma[i - 1]
        lhs = T @ psi0 - w_coef * psi0[0]
        np.testing.assert_allclose(lhs, psi_prev[ks] - rho**ks * psi_prev[0], atol=1e-12)


def test_z_coefficients_match_the_paper_for_mcbf_2():
    g1, g2 = 0.4, 0.6
    Z = z_coefficients((g1, g2))
    assert Z[0, 0] == 1.0  # Z_{0,1}
    assert Z[1, 0] == pytest.approx(g1 - 1)  # Z_{0,2}
    assert Z[1, 1] == -1.0  # Z_{1,2}


def test_z_coefficients_mcbf_3_signs_follow_the_polynomial():
    g = (0.3, 0.5, 0.7)
    Z = z_coefficients(g)
    c = shift_coefficients(g, 3)  # (E − (1−γ1))(E − (1−γ2))
    assert c[1] == pytest.approx(-((1 - g[0]) + (1 - g[1])))
    assert Z[2, 1] == pytest.approx(-c[1])  # eq. (15) as printed would give +c[1]


def _cvxpy_sizes(problem: cp.Problem) -> tuple[int, int, int]:
    data, _, _ = problem.get_problem_data(cp.OSQP)
    return data["n_var"], data["n_eq"], data["n_ineq"]


@pytest.mark.parametrize(
    ("spec", "horizon", "mcbf"),
    [
        ("unicycle", 4, 1),
        ("unicycle", 24, 2),
        (SPECS / "double_integrator.yaml", 8, 1),
        (SPECS / "bicycle.yaml", 6, 2),
    ],
)
def test_compiled_cftoc_is_dpp_with_the_analytic_size(spec, horizon, mcbf):
    # Eq. (16b)'s problem; the trust region's rows are counted in test_iteration.py.
    loaded = load_spec(
        spec, horizon=horizon, mcbf=mcbf, gamma=0.4, linearization="previous-iterate"
    )
    cftoc = CFTOC(loaded.model, loaded.mpc)
    assert cftoc.problem.is_dpp()
    n_var, n_eq, n_ineq = cftoc.analytic_size()
    nb, n = len(loaded.model.barriers), loaded.model.system.n
    assert n_var == (horizon + 1) * n + horizon * loaded.model.system.q + nb * sum(
        horizon - i + 1 for i in range(1, mcbf + 1)
    )
    assert _cvxpy_sizes(cftoc.problem) == (n_var, n_eq, n_ineq)


def _nominal(spec, rng):
    system = spec.model.system
    N = spec.mpc.horizon
    U = rng.uniform(-1, 1, size=(N, system.q))
    X = system.rollout(spec.initial_state, U) + rng.normal(scale=0.05, size=(N + 1, system.n))
    X[0] = spec.initial_state
    return X, U


def test_parameter_map_reproduces_cvxpy_canonicalization():
    spec = load_spec(SPECS / "double_integrator.yaml", horizon=6)
    cftoc = CFTOC(spec.model, spec.mpc)
    rng = np.random.default_rng(4)
    for _ in range(3):
        X, U = _nominal(spec, rng)
        cftoc.set_parameters(spec.initial_state, X, U)
        cftoc.push_to_cvxpy()
        data, _, _ = cftoc.problem.get_problem_data(cp.OSQP)
        ours = cftoc.qp_data()
        n_eq = data["n_eq"]
        # CVXPY's QP form: A z = b, F z ≤ g; ours: l ≤ A z ≤ u with the equalities first.
        A_ref = np.vstack([data[cps.A].toarray(), -data[cps.F].toarray()])
        np.testing.assert_allclose(ours.A.toarray(), A_ref, atol=1e-12)
        np.testing.assert_allclose(ours.l[:n_eq], data[cps.B], atol=1e-12)
        np.testing.assert_allclose(ours.u[:n_eq], data[cps.B], atol=1e-12)
        np.testing.assert_allclose(ours.l[n_eq:], -data[cps.G], atol=1e-12)
        assert np.all(np.isinf(ours.u[n_eq:]))
        np.testing.assert_allclose(ours.q, data[cps.Q], atol=1e-12)
        np.testing.assert_allclose(ours.P.toarray(), np.triu(data[cps.P].toarray()), atol=1e-12)


@pytest.mark.parametrize("mode", ["previous-iterate", "sqp"])
def test_one_iteration_satisfies_the_linearized_constraints(unicycle, mode):
    """Checked independently of the compiled rows: Jacobians, Eq. (19) and the recursion."""
    spec = unicycle.with_mpc(horizon=10, linearization=mode)
    system, N, gamma = spec.model.system, 10, spec.mpc.gamma
    cftoc = CFTOC(spec.model, spec.mpc)
    rng = np.random.default_rng(5)
    X_bar, U_bar = _nominal(spec, rng)
    x0 = spec.initial_state
    cftoc.set_parameters(x0, X_bar, U_bar)
    cftoc.push_to_cvxpy()
    cftoc.problem.solve(solver=cp.CLARABEL)
    assert cftoc.problem.status == "optimal"
    X, U, omega = cftoc.unpack(cftoc.z.value)
    np.testing.assert_allclose(X[0], x0, atol=1e-7)
    for k in range(N):
        A, B = system.jacobians(X_bar[k], U_bar[k])
        base = X_bar[k + 1] if mode == "previous-iterate" else system.step(X_bar[k], U_bar[k])
        predicted = base + A @ (X[k] - X_bar[k]) + B @ (U[k] - U_bar[k])
        np.testing.assert_allclose(X[k + 1], predicted, atol=1e-6)
    # Eq. (19) at each nominal state, written out again here.
    c, r = np.zeros(2), 1.0
    tilde = X_bar[:, :2] / np.linalg.norm(X_bar[:, :2], axis=1, keepdims=True) * r
    psi0 = np.einsum("kl,kl->k", tilde - c, X[:, :2] - c) - r**2
    psi0_x0 = (tilde[0] - c) @ (x0[:2] - c) - r**2
    for i in range(1, spec.mpc.mcbf + 1):
        psi_prev = _recursion(np.r_[psi0_x0, psi0[1:]], gamma, i - 1)
        psi_prev_x0 = _recursion(np.r_[psi0_x0, psi0[1:]], gamma, i - 1)[0]
        for k in range(1, N - i + 2):
            w = omega[0, i - 1, k - 1]
            rho = 1 - gamma[i - 1]
            coupled = psi_prev_x0 - shift_coefficients(gamma, i)[0] * psi0_x0
            # ψ̃_{i−1}(x_k) − ρ^k (ψ̃_{i−1}(x_0) − c_0 ψ̃_0(x_0)) ≥ ω c_0 ρ^k ψ̃_0(x_0)
            lhs = psi_prev[k] - rho**k * coupled
            rhs = w * shift_coefficients(gamma, i)[0] * rho**k * psi0_x0
            assert lhs >= rhs - 1e-6
    assert np.all(X[1:] <= system.x_upper + 1e-6) and np.all(X[1:] >= system.x_lower - 1e-6)
    assert np.all(U <= system.u_upper + 1e-6) and np.all(U >= system.u_lower - 1e-6)
    assert np.isnan(omega[0, 1, N - 1]) and not np.isnan(omega[0, 1, N - 2])


def test_objective_value_is_the_weighted_tracking_cost(unicycle):
    spec = unicycle.with_mpc(horizon=5)
    cftoc = CFTOC(spec.model, spec.mpc)
    X_bar, U_bar = _nominal(spec, np.random.default_rng(6))
    cftoc.set_parameters(spec.initial_state, X_bar, U_bar)
    cftoc.push_to_cvxpy()
    cftoc.problem.solve(solver=cp.CLARABEL)
    X, U, omega = cftoc.unpack(cftoc.z.value)
    cfg = spec.mpc
    dx, du = X - cfg.target, U - cfg.input_ref
    cost = (
        sum(d @ cfg.Q @ d for d in dx[:-1])
        + dx[-1] @ cfg.P @ dx[-1]
        + sum(d @ cfg.R @ d for d in du)
    )
    for i in range(cfg.mcbf):
        w = omega[0, i][~np.isnan(omega[0, i])]
        cost += cfg.S[i] * np.sum((w - cfg.omega_ref) ** 2)
    assert cftoc.problem.value == pytest.approx(cost, rel=1e-6)


def test_mcbf_above_relative_degree_is_rejected(unicycle):
    from impc_framework import SpecError

    with pytest.raises(SpecError) as err:
        CFTOC(unicycle.model, unicycle.mpc.with_(mcbf=3, gamma=(0.4,) * 3, S=(1e3,) * 3))
    assert err.value.field == "mpc.mcbf"


def test_updates_carry_only_what_the_parameters_change(unicycle):
    cftoc = CFTOC(unicycle.model, unicycle.mpc.with_(horizon=6))
    X_bar, U_bar = _nominal(unicycle.with_mpc(horizon=6), np.random.default_rng(7))
    cftoc.set_parameters(unicycle.initial_state, X_bar, U_bar)
    q, Ax, l, u = cftoc.qp_vectors()
    changes = cftoc.qp_updates()
    assert set(changes) == {"Ax", "l", "u"}  # the tracking cost has no parameter in it
    np.testing.assert_array_equal(changes["Ax"], Ax)
    np.testing.assert_array_equal(changes["l"], l)
    np.testing.assert_array_equal(changes["u"], u)
    assert not cftoc.qp.q_varies
    cftoc.theta[:-1] = np.random.default_rng(8).normal(size=cftoc.theta.size - 1)
    np.testing.assert_array_equal(cftoc.qp_vectors()[0], q)
