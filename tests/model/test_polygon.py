"""Convex polygon obstacles: signed distance, nearest points, supporting half-planes, closed loops.

Every reference value here is recomputed by brute force (dense boundary sampling and a
point-in-polygon test written out below), never with the code under test.
"""

from __future__ import annotations

import json
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from impc_framework import SpecError, System, load_spec
from impc_framework.model import Model, Polygon, World
from impc_framework.model.barriers import polygon_projection
from tests.conftest import SPECS

QUAD = [[-1.0, 0.1], [0.1, -0.9], [1.0, 0.0], [-0.1, 1.0]]  # tests/specs/unicycle_polygon.yaml


def _plane() -> System:
    s = {n: ca.SX.sym(n) for n in ("px", "py", "vx", "vy", "ax", "ay")}
    rhs = {"px": s["vx"], "py": s["vy"], "vx": s["ax"], "vy": s["ay"]}
    return System.build(["px", "py", "vx", "vy"], ["ax", "ay"], rhs, symbols=s, dt=0.1)


def _random_polygon(rng: np.random.Generator) -> np.ndarray:
    points = rng.normal(size=(rng.integers(5, 12), 2)) * rng.uniform(0.5, 2.0, 2)
    hull = points[ConvexHull(points).vertices]  # counter-clockwise
    return hull + rng.uniform(-1, 1, 2)


def _dense_boundary(V: np.ndarray, per_edge: int = 1500) -> np.ndarray:
    s = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None]
    return np.vstack([a + s * (b - a) for a, b in zip(V, np.roll(V, -1, axis=0), strict=True)])


def _inside(P: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Strictly inside a counter-clockwise convex polygon: left of every edge."""
    E = np.roll(V, -1, axis=0) - V
    cross = E[None, :, 0] * (P[:, None, 1] - V[None, :, 1]) - E[None, :, 1] * (
        P[:, None, 0] - V[None, :, 0]
    )
    return np.all(cross > 0, axis=1)


def _brute_signed_distance(P: np.ndarray, V: np.ndarray) -> np.ndarray:
    boundary = _dense_boundary(V)
    d = np.min(np.linalg.norm(P[:, None, :] - boundary[None, :, :], axis=2), axis=1)
    return np.where(_inside(P, V), -d, d)


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(12)


def test_signed_distance_equals_brute_force(rng):
    system = _plane()
    for _ in range(5):
        V = _random_polygon(rng)
        poly = Polygon(system, V.tolist(), ["px", "py"], name="p")
        P = rng.uniform(-4, 4, size=(150, 2))
        X = np.column_stack([P, rng.normal(size=(150, 2))])
        brute = _brute_signed_distance(P, V)
        spacing = np.max(np.linalg.norm(np.roll(V, -1, axis=0) - V, axis=1)) / 1500
        np.testing.assert_allclose(poly.values(X), brute, atol=spacing)
        np.testing.assert_allclose(polygon_projection(P, V)[1], brute, atol=spacing)
        assert np.all(np.sign(poly.values(X)) == np.sign(brute))


def test_nearest_point_matches_a_dense_boundary_search(rng):
    for _ in range(5):
        V = _random_polygon(rng)
        boundary = _dense_boundary(V)
        P = rng.uniform(-4, 4, size=(150, 2))
        nearest, distance, _ = polygon_projection(P, V)
        dense = boundary[np.argmin(np.linalg.norm(P[:, None] - boundary[None], axis=2), axis=1)]
        spacing = np.max(np.linalg.norm(np.roll(V, -1, axis=0) - V, axis=1)) / 1500
        # The dense search's point is within one sample spacing of the exact nearest point
        # (the nearest point is unique outside; inside, ties between edges are measure zero).
        np.testing.assert_allclose(nearest, dense, atol=2 * spacing + 1e-9)
        np.testing.assert_allclose(np.linalg.norm(P - nearest, axis=1), np.abs(distance))


def test_half_planes_support_the_polygon_with_the_safe_side_outside(rng):
    system = _plane()
    for _ in range(5):
        V = _random_polygon(rng)
        poly = Polygon(system, V.tolist(), ["px", "py"], name="p")
        nominal = np.column_stack([rng.uniform(-4, 4, size=(40, 2)), np.zeros((40, 2))])
        G, e = poly.linearize(nominal)
        samples = rng.uniform(-6, 6, size=(5000, 2))
        nearest = polygon_projection(nominal[:, :2], V)[0]
        for k in range(nominal.shape[0]):
            np.testing.assert_allclose(np.linalg.norm(G[k]), 1.0)
            # A supporting line: through the nearest boundary point, polygon on one side.
            assert abs(G[k] @ nearest[k] + e[k]) < 1e-9
            assert np.all(V @ G[k] + e[k] <= 1e-9)
            # Its value at the nominal position is the signed distance there.
            assert G[k] @ nominal[k, :2] + e[k] == pytest.approx(
                _brute_signed_distance(nominal[k : k + 1, :2], V)[0], abs=1e-3
            )
            safe = samples[samples @ G[k] + e[k] >= 0]
            assert safe.shape[0] > 100
            assert not np.any(_inside(safe, V))


def test_either_orientation_gives_the_same_barrier():
    system = _plane()
    ccw = Polygon(system, QUAD, ["px", "py"], name="a")
    cw = Polygon(system, QUAD[::-1], ["px", "py"], name="b")
    X = np.column_stack(
        [np.random.default_rng(1).uniform(-3, 3, size=(200, 2)), np.zeros((200, 2))]
    )
    np.testing.assert_allclose(ccw.values(X), cw.values(X))
    for a, b in zip(ccw.linearize(X), cw.linearize(X), strict=True):
        np.testing.assert_allclose(a, b)
    np.testing.assert_allclose(cw.vertices, QUAD)  # stored counter-clockwise


@pytest.mark.parametrize(
    ("vertices", "needle"),
    [
        ([[0, 0], [1, 0]], "at least 3"),
        ([[0, 0], [2, 0], [1, 0.2], [1, 2]], "convex"),  # a dent
        ([[0, 0], [1, 0], [2, 0], [1, 1]], "collinear"),
        ([[0, 0], [1, 0], [1, 0], [0, 1]], "repeated"),
        ([[0, 0], [1, "a"], [0, 1]], "finite numbers"),
    ],
)
def test_bad_polygons_name_the_field(vertices, needle):
    with pytest.raises(SpecError, match=needle) as err:
        Polygon(_plane(), vertices, ["px", "py"], name="block")
    assert err.value.field.startswith("barriers.block.vertices")


def test_polygon_spec_key_is_validated(tmp_path):
    raw = {
        "system": {"states": ["x", "y"], "inputs": ["u", "w"], "dynamics": {"x": "u", "y": "w"}},
        "barriers": [{"type": "polygon", "vertices": [[0, 0], [1, 0], [0, 1]]}],
    }
    with pytest.raises(SpecError, match="missing required keys"):
        load_spec(raw)
    raw["barriers"][0]["position"] = ["x", "y"]
    raw["barriers"][0]["vertices"] = [[0, 0], [1, 0], [0.5, 0.5], [1, 1], [0, 1]]
    raw["simulation"] = {"initial_state": [3, 3]}
    with pytest.raises(SpecError) as err:
        load_spec(raw)
    assert err.value.field == "barriers.polygon0.vertices"


def test_a_moving_polygon_is_evaluated_at_each_time():
    world = World({"dx": 0.0})
    t, dx = world.symbols["t"], world.symbols["dx"]
    moved = [[x + 0.5 * t + dx, y] for x, y in QUAD]
    poly = Polygon(_plane(), moved, ["px", "py"], name="p", world=world)
    times = np.array([0.0, 1.0, 2.5])
    V = poly.geometry(times, np.array([0.2]))["vertices"]
    for k, tk in enumerate(times):
        np.testing.assert_allclose(V[k], np.array(QUAD) + [0.5 * tk + 0.2, 0.0])
    nominal = np.array([[2.0, 0.3, 0, 0]] * 3)
    G, e = poly.linearize(nominal, times, np.array([0.2]))
    for k in range(3):
        static = Polygon(_plane(), V[k].tolist(), ["px", "py"], name="s")
        Gs, es = static.linearize(nominal[k : k + 1])
        np.testing.assert_allclose(G[k], Gs[0])
        np.testing.assert_allclose(e[k], es[0])


def test_smooth_nlp_barrier_is_conservative(rng):
    system = _plane()
    poly = Polygon(system, QUAD, ["px", "py"], name="p")
    Model(system, [poly])
    smooth = ca.Function("s", [system.x], [poly.nlp_expr])
    P = rng.uniform(-3, 3, size=(1000, 2))
    X = np.column_stack([P, np.zeros((1000, 2))])
    h_s = np.asarray(smooth.map(1000)(X.T)).ravel()
    sd = _brute_signed_distance(P, np.array(QUAD))
    assert np.all(sd[h_s >= 0] >= -1e-9)  # safe for the NMPC ⇒ outside the polygon
    assert np.all(h_s <= sd + 1e-3)
    V = np.array(QUAD)
    E = np.roll(V, -1, axis=0) - V
    normals = np.column_stack([E[:, 1], -E[:, 0]]) / np.linalg.norm(E, axis=1)[:, None]
    edge_max = np.max(np.einsum("ml,kml->km", normals, P[:, None, :] - V[None]), axis=1)
    size = np.max(np.linalg.norm(V - V.mean(axis=0), axis=1))
    # max_i s_i − margin ≤ h_s ≤ max_i s_i, with the documented margin.
    assert np.all(h_s <= edge_max + 1e-9)
    assert np.all(h_s >= edge_max - 0.02 * size - 1e-9)


def test_relative_degree_of_a_polygon_on_the_unicycle_is_2():
    assert load_spec(SPECS / "unicycle_polygon.yaml").model.relative_degrees == (2,)


def _run(tmp_path, *args: str) -> dict:
    out = tmp_path / "run.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "impc_framework",
            "simulate",
            str(SPECS / "unicycle_polygon.yaml"),
            "--json",
            str(out),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(out.read_text())


@pytest.mark.slow
@pytest.mark.parametrize(
    "args", [(), ("--solver", "clarabel"), ("--method", "nmpc")], ids=["osqp", "clarabel", "nmpc"]
)
def test_unicycle_goes_around_a_quadrilateral(tmp_path, args):
    run = _run(tmp_path, *args)
    X = np.array([s["x"] for s in run["steps"]] + [run["final_state"]])
    clearance = _brute_signed_distance(X[:, :2], np.array(QUAD))
    assert clearance.min() >= 0.0, clearance.min()
    assert np.linalg.norm(X[-1, :2] - [3.0, 0.01]) <= 0.35
    assert run["status"] == "completed"
