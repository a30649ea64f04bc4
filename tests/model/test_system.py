"""System: discretization, Jacobians against finite differences, rollout."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from impc_framework import SpecError, System


def _fd_jacobians(system: System, x: np.ndarray, u: np.ndarray, eps: float = 1e-6):
    A = np.column_stack(
        [
            (system.step(x + eps * e, u) - system.step(x - eps * e, u)) / (2 * eps)
            for e in np.eye(system.n)
        ]
    )
    B = np.column_stack(
        [
            (system.step(x, u + eps * e) - system.step(x, u - eps * e)) / (2 * eps)
            for e in np.eye(system.q)
        ]
    )
    return A, B


def test_jacobians_match_finite_differences(unicycle):
    system = unicycle.model.system
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, u = rng.uniform(-3, 3, system.n), rng.uniform(-3, 3, system.q)
        A, B = system.jacobians(x, u)
        A_fd, B_fd = _fd_jacobians(system, x, u)
        np.testing.assert_allclose(A, A_fd, atol=1e-7)
        np.testing.assert_allclose(B, B_fd, atol=1e-7)


@pytest.mark.parametrize("mode", ["previous-iterate", "sqp"])
def test_mapped_stage_linearization_matches_pointwise(unicycle, mode):
    system = unicycle.model.system
    rng = np.random.default_rng(2)
    X, U = rng.normal(size=(6, system.n)), rng.normal(size=(6, system.q))
    X_next = rng.normal(size=(6, system.n))
    a, b, r = system.stage_linearization(mode).map(6)(X.T, U.T, X_next.T)
    (ra, ca_), (rb, cb) = system.jacobian_sparsity
    for k in range(6):
        A, B = system.jacobians(X[k], U[k])
        np.testing.assert_allclose(np.asarray(a)[:, k], A[ra, ca_])
        np.testing.assert_allclose(np.asarray(b)[:, k], B[rb, cb])
        target = X_next[k] if mode == "previous-iterate" else system.step(X[k], U[k])
        np.testing.assert_allclose(np.asarray(r)[:, k], target - A @ X[k] - B @ U[k], atol=1e-12)


def test_euler_step_is_the_papers_unicycle(unicycle):
    system = unicycle.model.system
    x, u = np.array([1.0, 2.0, 0.3, 1.5]), np.array([0.2, -1.0])
    expected = x + 0.1 * np.array([x[3] * np.cos(x[2]), x[3] * np.sin(x[2]), u[0], u[1]])
    np.testing.assert_allclose(system.step(x, u), expected)


def test_rollout_is_repeated_steps(unicycle):
    system = unicycle.model.system
    U = np.random.default_rng(3).normal(size=(7, 2))
    X = system.rollout(np.array([-3.0, 0, 0, 0.5]), U)
    assert X.shape == (8, 4)
    for k in range(7):
        np.testing.assert_allclose(X[k + 1], system.step(X[k], U[k]))


def test_rk4_is_fourth_order():
    s = {n: ca.SX.sym(n) for n in ("p", "w")}
    exact = np.exp(-0.3)
    errors = []
    for dt in (0.1, 0.05):
        system = System.build(["p"], ["w"], {"p": -s["p"]}, symbols=s, dt=dt, integrator="rk4")
        steps = round(0.3 / dt)
        X = system.rollout(np.array([1.0]), np.zeros((steps, 1)))
        errors.append(abs(X[-1, 0] - exact))
    assert errors[0] / errors[1] == pytest.approx(16, rel=0.1)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"integrator": "leapfrog"}, "system.integrator"),
        ({"dt": -0.1}, "system.dt"),
        ({"state_bounds": ([0, 0], None)}, "system.state_bounds.lower"),
        ({"input_bounds": (None, [1, 2])}, "system.input_bounds.upper"),
    ],
)
def test_bad_system_fields_are_named(kwargs, field):
    s = {n: ca.SX.sym(n) for n in ("p", "w")}
    args = {"symbols": s, "dt": 0.1, **kwargs}
    with pytest.raises(SpecError) as err:
        System.build(["p"], ["w"], {"p": s["w"]}, **args)
    assert err.value.field == field
