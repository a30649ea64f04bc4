"""Barriers: relative degree (Def. 1), tangent half-planes (Eq. (19)), Taylor fallback."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from impc_framework import Barrier, Circle, Ellipse, Halfspace, Model, SpecError, System


def _integrator_chain(order: int) -> System:
    names = [f"x{i}" for i in range(order)]
    s = {n: ca.SX.sym(n) for n in [*names, "u"]}
    rhs = {names[i]: s[names[i + 1]] for i in range(order - 1)} | {names[-1]: s["u"]}
    return System.build(names, ["u"], rhs, symbols=s, dt=0.1, integrator="euler")


def _plane() -> System:
    s = {n: ca.SX.sym(n) for n in ("px", "py", "vx", "vy", "ax", "ay")}
    rhs = {"px": s["vx"], "py": s["vy"], "vx": s["ax"], "vy": s["ay"]}
    return System.build(["px", "py", "vx", "vy"], ["ax", "ay"], rhs, symbols=s, dt=0.1)


def test_unicycle_position_barrier_has_relative_degree_2(unicycle):
    assert unicycle.model.relative_degrees == (2,)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_integrator_chain_relative_degree(order):
    system = _integrator_chain(order)
    h = system.symbols["x0"] ** 2 - 1
    model = Model(system, [Barrier(system, h, name="h", linearization="taylor")])
    assert model.relative_degrees == (order,)


def test_declared_relative_degree_must_agree():
    system = _integrator_chain(3)
    barrier = Barrier(system, system.symbols["x0"] - 1, name="h", linearization="taylor")
    with pytest.raises(SpecError) as err:
        Model(system, [barrier], declared_degrees=[2])
    assert err.value.field == "barriers.h.relative_degree"
    assert "3" in str(err.value)


def test_barrier_without_input_path_is_an_error():
    s = {n: ca.SX.sym(n) for n in ("a", "b", "u")}
    system = System.build(["a", "b"], ["u"], {"a": -s["a"], "b": s["u"]}, symbols=s, dt=0.1)
    with pytest.raises(SpecError, match="never enter"):
        Model(system, [Barrier(system, s["a"] - 1, name="h", linearization="taylor")])


def _safe_side_inside(barrier: Barrier, nominal: np.ndarray, rng, n_points=4000) -> None:
    """Every sampled point on the safe side of the half-plane lies in C (Fig. 1)."""
    G, e = barrier.linearize(nominal[None, :])
    pts = np.tile(nominal, (n_points, 1))
    pts[:, barrier.index] = rng.uniform(-6, 6, size=(n_points, barrier.index.size))
    lin = pts[:, barrier.index] @ G[0] + e[0]
    safe = lin >= 0
    assert safe.sum() > 100
    assert np.all(barrier.values(pts[safe]) >= -1e-9)


@pytest.mark.parametrize("position", [["px", "py"], ["py", "px"]])
def test_circle_tangent_plane_is_eq19_and_conservative(position):
    system = _plane()
    circle = Circle(system, [0.5, -0.2], 1.3, position, name="c")
    rng = np.random.default_rng(0)
    for _ in range(10):
        nominal = np.r_[rng.uniform(-4, 4, 2), rng.normal(size=2)]
        G, e = circle.linearize(nominal[None, :])
        p = nominal[circle.index]
        tilde = circle.center + circle.radius * (p - circle.center) / np.linalg.norm(
            p - circle.center
        )
        q = rng.normal(size=2)
        paper = (tilde - circle.center) @ (q - circle.center) - circle.radius**2
        assert G[0] @ q + e[0] == pytest.approx(paper)
        assert G[0] @ tilde + e[0] == pytest.approx(0.0, abs=1e-12)
        _safe_side_inside(circle, nominal, rng)


def test_ellipse_projection_and_tangent_plane():
    system = _plane()
    ellipse = Ellipse(system, [1.0, -0.5], [2.0, 0.7], ["px", "py"], angle=0.6, name="e")
    rng = np.random.default_rng(1)
    P = rng.uniform(-5, 5, size=(50, 2))
    tilde = ellipse.nearest_boundary_point(P)
    X = np.zeros((50, 4))
    X[:, :2] = tilde
    np.testing.assert_allclose(ellipse.values(X), 0.0, atol=1e-9)
    # Nearest: no boundary point sampled densely is closer.
    t = np.linspace(0, 2 * np.pi, 20000)
    c, s = np.cos(ellipse.angle), np.sin(ellipse.angle)
    local = np.column_stack([2.0 * np.cos(t), 0.7 * np.sin(t)])
    boundary = local @ np.array([[c, s], [-s, c]]) + ellipse.center
    for p, q in zip(P, tilde, strict=True):
        best = np.min(np.linalg.norm(boundary - p, axis=1))
        assert np.linalg.norm(q - p) <= best + 1e-6
    for p in P[:10]:
        _safe_side_inside(ellipse, np.r_[p, 0.0, 0.0], rng)


def test_halfspace_linearization_is_exact():
    system = _plane()
    half = Halfspace(system, [1.0, 2.0], 0.5, ["py", "px"], name="wall")
    X = np.random.default_rng(2).normal(size=(5, 4))
    G, e = half.linearize(X)
    np.testing.assert_allclose(np.einsum("kl,kl->k", G, X[:, half.index]) + e, half.values(X))


def test_taylor_linearization_matches_finite_differences():
    system = _plane()
    s = system.symbols
    barrier = Barrier(
        system, ca.sin(s["px"]) * s["py"] ** 2 + s["vx"] - 1, name="h", linearization="taylor"
    )
    x = np.array([0.3, -1.2, 0.5, 0.1])
    G, e = barrier.linearize(x[None, :])
    eps = 1e-6
    grad = np.array(
        [
            (barrier.values(x + eps * d)[0] - barrier.values(x - eps * d)[0]) / (2 * eps)
            for d in np.eye(4)
        ]
    )
    np.testing.assert_allclose(G[0], grad[barrier.index], atol=1e-8)
    assert G[0] @ x[barrier.index] + e[0] == pytest.approx(barrier.values(x)[0])


def test_tangent_needs_a_shape():
    system = _plane()
    with pytest.raises(SpecError, match="taylor"):
        Barrier(system, system.symbols["px"], name="h", linearization="tangent")
