"""A changing world: barriers and references of time and run-time parameters, compiled once."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest

from impc_framework import IterativeMPC, SpecError, load_spec, simulate
from impc_framework.baselines import NMPC
from impc_framework.cftoc import CFTOC

EXAMPLES = Path(__file__).parent.parent / "examples"
DT = 0.1

BASE = {
    "name": "moving",
    "system": {
        "states": ["px", "py", "vx", "vy"],
        "inputs": ["ax", "ay"],
        "dt": DT,
        "integrator": "euler",
        "dynamics": {"px": "vx", "py": "vy", "vx": "ax", "vy": "ay"},
        "state_bounds": {"lower": [-6, -6, -2, -2], "upper": [6, 6, 2, 2]},
        "input_bounds": {"lower": [-2, -2], "upper": [2, 2]},
    },
    "parameters": {"ox": 0.0, "oy": 0.0},
    "barriers": [
        {
            "type": "circle",
            "name": "mover",
            "center": ["ox + 0.2*t", "oy - 1.2 + 0.6*t"],
            "radius": 0.5,
            "position": ["px", "py"],
        }
    ],
    "mpc": {
        "horizon": 12,
        "mcbf": 2,
        "gamma": 0.4,
        "Q": [10, 10, 1, 1],
        "target": ["3*cos(0.2*t)", "3*sin(0.2*t)", 0, 0],
        "distance_states": ["px", "py"],
    },
    "simulation": {"initial_state": [-2.5, 0, 0, 0], "steps": 20},
}


def _center(t: float, ox: float = 0.0, oy: float = 0.0) -> np.ndarray:
    return np.array([ox + 0.2 * t, oy - 1.2 + 0.6 * t])


def _static(center: np.ndarray) -> dict:
    raw = copy.deepcopy(BASE)
    raw["barriers"][0]["center"] = center.tolist()
    raw["mpc"]["target"] = [3, 0, 0, 0]
    return raw


@pytest.fixture(scope="module")
def spec():
    return load_spec(BASE)


def _nominal(spec, seed=3):
    N = spec.mpc.horizon
    rng = np.random.default_rng(seed)
    U = rng.normal(scale=0.5, size=(N, 2))
    return spec.model.system.rollout(spec.initial_state, U), U


def test_rows_at_step_k_are_a_static_circle_at_time_t_plus_k_dt(spec):
    cftoc = CFTOC(spec.model, spec.mpc, spec.reference)
    X, U = _nominal(spec)
    t, params = 1.7, np.array([0.4, -0.3])
    cftoc.set_time(t, params)
    cftoc.set_parameters(spec.initial_state, X, U)
    G = cftoc._views["G0"].reshape(-1, 2)
    e = cftoc._views["e0"]
    for k in range(spec.mpc.horizon + 1):
        c = _center(t + k * DT, *params)
        # Eq. (19) written out: (p̃ − c)ᵀ(p − c) − r² with p̃ = c + r (p̄ − c)/‖p̄ − c‖.
        direction = (X[k, :2] - c) / np.linalg.norm(X[k, :2] - c)
        np.testing.assert_allclose(G[k], 0.5 * direction, atol=1e-12)
        np.testing.assert_allclose(e[k], -0.5 * direction @ c - 0.25, atol=1e-12)
        static = load_spec(_static(c))
        other = CFTOC(static.model, static.mpc)
        other.set_parameters(spec.initial_state, X, U)
        np.testing.assert_allclose(other._views["G0"].reshape(-1, 2)[k], G[k], atol=1e-12)
        np.testing.assert_allclose(other._views["e0"][k], e[k], atol=1e-12)
    # ψ̃_0(x_0) of the relaxed rows uses the current time's circle.
    assert cftoc._views["h0_0"][0] == pytest.approx(G[0] @ spec.initial_state[:2] + e[0])


def test_time_varying_target_is_the_linear_cost_of_every_step(spec):
    cftoc = CFTOC(spec.model, spec.mpc, spec.reference)
    assert cftoc.problem.is_dpp() and cftoc.qp.q_varies
    N, n, q = spec.mpc.horizon, 4, 2
    for t in (0.0, 2.3):
        cftoc.set_time(t)
        z_ref = np.zeros(cftoc.layout.size)
        times = t + DT * np.arange(N + 1)
        z_ref[: (N + 1) * n] = np.column_stack(
            [3 * np.cos(0.2 * times), 3 * np.sin(0.2 * times), 0 * times, 0 * times]
        ).ravel()
        z_ref[(N + 1) * n : (N + 1) * n + N * q] = 0.0
        z_ref[(N + 1) * n + N * q :] = spec.mpc.omega_ref
        qvec = cftoc.qp_vectors()[0][cftoc._z_col : cftoc._z_col + cftoc.layout.size]
        # CVXPY's QP form is ½ zᵀPz + qᵀz, so ‖z − z_r‖²_W gives q = −2 W z_r.
        np.testing.assert_allclose(qvec, -2 * cftoc.weights @ z_ref, atol=1e-9)


def test_a_constant_world_keeps_a_constant_linear_cost():
    spec = load_spec(_static(np.array([0.0, -1.0])))
    assert not spec.model.barriers[0].time_varying
    assert not CFTOC(spec.model, spec.mpc, spec.reference).qp.q_varies


@pytest.fixture
def count_compilations(monkeypatch):
    calls = []
    original = cp.Problem.get_problem_data

    def counted(self, *args, **kwargs):
        calls.append(1)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(cp.Problem, "get_problem_data", counted)
    return calls


def test_compiled_once_across_a_closed_loop_with_changing_time_and_parameters(
    spec, count_compilations
):
    controller = IterativeMPC(spec, "piqp")
    assert controller.cftoc.problem.is_dpp()
    # The hard and the elastic box: compiled with the controller, never again.
    compiled = len(controller._cftocs)
    assert len(count_compilations) == compiled
    setups = []
    plugin_setup = controller.plugin.setup
    controller.plugin = copy.copy(controller.plugin)
    controller.plugin.setup = lambda *a, **k: setups.append(1) or plugin_setup(*a, **k)
    seen = []

    def perception(t, x):
        seen.append((t, x))
        return {"ox": 0.1 * np.sin(t), "oy": 0.05 * t}

    traj = simulate(controller, steps=12, parameters=perception)
    assert traj.status == "completed"
    assert len(count_compilations) == compiled
    assert len(setups) == 1  # one persistent solver, updated in place
    np.testing.assert_allclose(traj.times, DT * np.arange(13))
    np.testing.assert_allclose(traj.parameters[:, 1], 0.05 * traj.times)
    assert len(seen) == 13 and seen[3][0] == pytest.approx(0.3)


def test_a_parameter_at_run_time_changes_the_plan_without_recompiling(spec, count_compilations):
    controller = IterativeMPC(spec, "piqp")
    compiled = len(count_compilations)
    x = np.array([-1.0, -0.3, 1.0, 0.0])
    first = controller.step(x, t=1.0, parameters={"oy": 0.0})
    controller.reset()
    moved = controller.step(x, t=1.0, parameters={"oy": 0.6})
    assert first.status.applied and moved.status.applied
    assert np.max(np.abs(first.X - moved.X)) > 0.05
    assert len(count_compilations) == compiled
    # The last QP was linearized at the converged plan, in the world with oy = 0.6.
    times = 1.0 + DT * np.arange(13)
    for oy, close in ((0.6, True), (0.0, False)):
        _, e = spec.model.barriers[0].linearize(moved.X, times, np.array([0.0, oy]))
        gap = np.max(np.abs(controller.cftoc._views["e0"] - e))
        assert (gap < 5e-3) if close else (gap > 0.05)


def test_nmpc_takes_time_and_parameters_at_run_time(spec):
    nmpc = NMPC(spec)
    x = np.array([-1.0, -0.3, 1.0, 0.0])
    a = nmpc.step(x, t=1.0, parameters={"oy": 0.0})
    nmpc.reset()
    b = nmpc.step(x, t=1.0, parameters={"oy": 0.6})
    assert a.status.applied and b.status.applied
    assert np.max(np.abs(a.X - b.X)) > 0.05
    for result, oy in ((a, 0.0), (b, 0.6)):
        times = 1.0 + DT * np.arange(13)
        centers = np.array([_center(tk, 0.0, oy) for tk in times])
        clearance = np.linalg.norm(result.X[:, :2] - centers, axis=1) - 0.5
        assert clearance.min() > -1e-4


def test_relative_degree_of_a_time_varying_barrier_on_the_unicycle_is_2():
    raw = load_spec("unicycle").source
    from impc_framework.model.spec import read_spec

    data, _ = read_spec(raw)
    data["barriers"] = [
        {"type": "circle", "center": ["cos(t)", "sin(t)"], "radius": 1, "position": ["x", "y"]},
        {"type": "expression", "h": "(x - 0.3*t)^2 + y^2 - 1 - 0.01*t", "name": "tube"},
    ]
    data["simulation"]["initial_state"] = [-3, 0, 0, 0]
    spec = load_spec(data)
    assert spec.model.relative_degrees == (2, 2)
    assert all(b.time_varying for b in spec.model.barriers)


def test_plant_safety_is_measured_at_the_time_of_each_state(spec):
    traj = simulate(IterativeMPC(spec, "piqp"), steps=8, parameters={"ox": 0.2})
    centers = np.array([_center(t, 0.2, 0.0) for t in traj.times])
    np.testing.assert_allclose(
        traj.h[:, 0], np.sum((traj.states[:, :2] - centers) ** 2, axis=1) - 0.25, atol=1e-12
    )
    frozen = spec.model.barrier_values(traj.states)  # every state at t = 0, defaults
    assert np.max(np.abs(frozen[:, 0] - traj.h[:, 0])) > 0.1


@pytest.mark.parametrize(
    ("change", "field", "needle"),
    [
        ({"parameters": {"t": 1.0}}, "parameters", "other than 't'"),
        ({"parameters": {"px": 1.0}}, "parameters", "must differ"),
        ({"parameters": {"ox": "fast"}}, "parameters.ox", "finite number"),
        ({"parameters": [1, 2]}, "parameters", "mapping"),
    ],
)
def test_bad_parameters_section(change, field, needle):
    raw = {**copy.deepcopy(BASE), **change}
    with pytest.raises(SpecError, match=needle) as err:
        load_spec(raw)
    assert err.value.field == field


def test_unknown_names_in_geometry_and_references_are_spec_errors():
    raw = copy.deepcopy(BASE)
    raw["barriers"][0]["center"] = ["oz", 0]
    with pytest.raises(SpecError, match="unknown name 'oz'") as err:
        load_spec(raw)
    assert err.value.field == "barriers[0].center[0]"
    raw = copy.deepcopy(BASE)
    raw["mpc"]["target"] = ["px", 0, 0, 0]  # a state is not a reference's name
    with pytest.raises(SpecError, match="unknown name 'px'") as err:
        load_spec(raw)
    assert err.value.field == "mpc.target[0]"
    raw = copy.deepcopy(BASE)
    raw["barriers"][0]["radius"] = "0.5 - 0.1*t"
    spec = load_spec(raw)
    with pytest.raises(SpecError, match=r"positive number at t = 5"):
        spec.model.barriers[0].linearize(np.zeros((2, 4)), np.array([0.0, 5.0]))


def test_bad_run_time_values_are_spec_errors(spec):
    controller = IterativeMPC(spec, "piqp")
    with pytest.raises(SpecError, match="not declared") as err:
        controller.step(spec.initial_state, parameters={"oz": 1.0})
    assert err.value.field == "parameters"
    with pytest.raises(SpecError) as err:
        controller.step(spec.initial_state, parameters={"ox": float("nan")})
    assert err.value.field == "parameters.ox"
    with pytest.raises(SpecError) as err:
        controller.step(spec.initial_state, t=float("inf"))
    assert err.value.field == "t"


def test_resolved_config_records_parameters_and_reference(spec):
    resolved = spec.resolved()
    assert resolved["parameters"] == {"ox": 0.0, "oy": 0.0}
    assert "t" in resolved["reference"]["target"][0]
    assert resolved["barriers"][0]["time_varying"] is True
    np.testing.assert_allclose(spec.target_at(5.0), [3 * np.cos(1.0), 3 * np.sin(1.0), 0, 0])


def _simulate_json(tmp_path, spec_path, *args) -> dict:
    out = tmp_path / "run.json"
    proc = subprocess.run(
        [sys.executable, "-m", "impc_framework", "simulate", str(spec_path), "--json", str(out)]
        + list(args),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(out.read_text())


def _states_and_times(run: dict) -> tuple[np.ndarray, np.ndarray]:
    X = np.array([s["x"] for s in run["steps"]] + [run["final_state"]])
    times = np.array([s["time"] for s in run["steps"]] + [run["final_time"]])
    return X, times


@pytest.mark.slow
@pytest.mark.parametrize("method", ["impc", "nmpc"])
def test_double_integrator_crosses_a_moving_obstacle(tmp_path, method):
    run = _simulate_json(tmp_path, EXAMPLES / "moving_obstacle.yaml", "--method", method)
    X, times = _states_and_times(run)
    np.testing.assert_allclose(np.diff(times), DT)
    centers = np.column_stack([0 * times, -1.6 + 0.8 * times])
    clearance = np.linalg.norm(X[:, :2] - centers, axis=1) - 0.5
    assert clearance.min() >= 0.0
    # The obstacle really crosses the straight line while the robot is near it.
    crossing = np.argmin(np.abs(centers[:, 1]))
    assert abs(X[crossing, 0]) < 1.5
    assert np.linalg.norm(X[-1, :2] - [3.0, 0.0]) <= 0.3


@pytest.mark.slow
def test_reference_trajectory_is_tracked_around_the_obstacle(tmp_path):
    run = _simulate_json(tmp_path, EXAMPLES / "reference_tracking.yaml")
    X, times = _states_and_times(run)
    assert (np.linalg.norm(X[:, :2], axis=1) - 1.0).min() >= 0.0
    ramp = np.clip(times / 4.0, 0.0, 1.0)
    reference = np.column_stack([-3 + 6 * ramp, 0.01 * ramp])
    # It tracks: far from the obstacle the path is close to the moving reference ...
    away = np.linalg.norm(reference, axis=1) > 2.5
    assert np.max(np.linalg.norm(X[away, :2] - reference[away], axis=1)) < 1.0
    # ... and ends on the reference's goal.
    assert np.linalg.norm(X[-1, :2] - [3.0, 0.01]) <= 0.1
    assert run["final_distance"] == pytest.approx(np.linalg.norm(X[-1, :2] - [3.0, 0.01]))


@pytest.mark.slow
def test_polygon_room_is_crossed_safely(tmp_path):
    from tests.model.test_polygon import _brute_signed_distance

    run = _simulate_json(tmp_path, EXAMPLES / "polygon_room.yaml")
    X, _ = _states_and_times(run)
    spec = load_spec(EXAMPLES / "polygon_room.yaml")
    for barrier in spec.model.barriers:
        assert _brute_signed_distance(X[:, :2], barrier.vertices).min() >= 0.0, barrier.name
    assert np.linalg.norm(X[-1, :2] - spec.mpc.target[:2]) <= 0.3


def test_step_references_follow_time_and_with_mpc_replaces_them(spec):
    cftoc = CFTOC(spec.model, spec.mpc, spec.reference)
    cftoc.set_time(1.5)
    targets, input_refs = cftoc.step_references()
    times = 1.5 + DT * np.arange(spec.mpc.horizon + 1)
    np.testing.assert_allclose(targets[:, 0], 3 * np.cos(0.2 * times))
    np.testing.assert_allclose(input_refs, 0.0)
    fixed = spec.with_mpc(target=[1.0, 2.0, 0.0, 0.0])
    assert not fixed.reference.varies
    np.testing.assert_allclose(fixed.target_at(7.0), [1, 2, 0, 0])
    assert not CFTOC(fixed.model, fixed.mpc, fixed.reference).qp.q_varies


def test_the_cvxpy_path_solves_the_same_time_varying_problem(spec):
    x = np.array([-1.0, -0.3, 1.0, 0.0])
    args = {"t": 1.2, "parameters": {"ox": 0.3}}
    fast = IterativeMPC(spec, "clarabel").step(x, **args)
    slow = IterativeMPC(spec.with_mpc(path="cvxpy"), "clarabel").step(x, **args)
    assert fast.status.applied and slow.status.applied
    np.testing.assert_allclose(fast.X, slow.X, atol=1e-3)


def test_plot_draws_a_moving_obstacle_at_instants_and_polygons(tmp_path):
    from matplotlib import patches

    from impc_framework.viz.figures import plot_trajectories

    spec = load_spec(EXAMPLES / "moving_obstacle.yaml")
    traj = simulate(IterativeMPC(spec, "piqp"), steps=30)
    fig = plot_trajectories(spec, [("run", traj)], tmp_path / "moving.png")
    discs = [p for p in fig.axes[0].patches if isinstance(p, patches.Circle)]
    assert len(discs) == 4
    # Each disc is the obstacle at one state's time: y = −1.6 + 0.8 t, t a multiple of Δt.
    times = (np.array([d.center[1] for d in discs]) + 1.6) / 0.8
    np.testing.assert_allclose(times / DT, np.round(times / DT), atol=1e-9)
    assert times[0] == 0.0 and np.all(np.diff(times) > 0) and times[-1] <= 3.0 + 1e-9
    assert sorted(d.get_alpha() for d in discs) == [d.get_alpha() for d in discs]  # fading in
    room = load_spec(EXAMPLES / "polygon_room.yaml")
    fig = plot_trajectories(room, [("run", simulate(IterativeMPC(room, "piqp"), steps=2))])
    drawn = [p for p in fig.axes[0].patches if isinstance(p, patches.Polygon)]
    assert len(drawn) == len(room.model.barriers)
    np.testing.assert_allclose(drawn[-1].get_xy()[:4], room.model.barriers[-1].vertices)
    assert (tmp_path / "moving.png").stat().st_size > 0


@pytest.mark.parametrize(
    ("moving", "static"),
    [
        (
            {
                "type": "ellipse",
                "center": ["0.3*t", "-1 + 0.2*t"],
                "semi_axes": ["0.6 + 0.1*t", 0.4],
                "angle": "0.5*t",
            },
            lambda t: {
                "type": "ellipse",
                "center": [0.3 * t, -1 + 0.2 * t],
                "semi_axes": [0.6 + 0.1 * t, 0.4],
                "angle": 0.5 * t,
            },
        ),
        (
            {"type": "halfspace", "normal": ["cos(t)", "sin(t)"], "offset": "-4 + 0.1*t"},
            lambda t: {
                "type": "halfspace",
                "normal": [np.cos(t), np.sin(t)],
                "offset": -4 + 0.1 * t,
            },
        ),
        (
            {"type": "expression", "h": "(px - 0.3*t)^2 + (py + 1)^2 - 0.25"},
            lambda t: {
                "type": "expression",
                "h": f"(px - {float(0.3 * t)!r})^2 + (py + 1)^2 - 0.25",
            },
        ),
    ],
    ids=["ellipse", "halfspace", "expression"],
)
def test_every_shape_is_linearized_with_its_geometry_at_t_plus_k_dt(moving, static):
    position = {} if moving["type"] == "expression" else {"position": ["px", "py"]}
    raw = copy.deepcopy(BASE)
    raw["barriers"] = [{**moving, **position, "name": "b"}]
    spec = load_spec(raw)
    X, _ = _nominal(spec, seed=5)
    t = 0.9
    times = t + DT * np.arange(X.shape[0])
    G, e = spec.model.barriers[0].linearize(X, times, spec.model.world.defaults)
    h = spec.model.barriers[0].values(X, times)
    for k in (0, 4, 12):
        fixed = copy.deepcopy(raw)
        fixed["barriers"] = [{**static(times[k]), **position, "name": "b"}]
        twin = load_spec(fixed).model.barriers[0]
        assert not twin.time_varying
        Gs, es = twin.linearize(X[k : k + 1])
        np.testing.assert_allclose(G[k], Gs[0], atol=1e-9)
        np.testing.assert_allclose(e[k], es[0], atol=1e-9)
        np.testing.assert_allclose(h[k], twin.values(X[k])[0], atol=1e-12)


def test_the_elastic_mode_sees_the_steps_world(spec):
    """The elastic problem is given the step's time and parameters when a step enters it."""
    controller = IterativeMPC(spec, "piqp")
    assert True in controller._cftocs
    x = np.array([-1.0, -0.3, 1.0, 0.0])
    controller.step(x, t=1.0, parameters={"oy": 0.6})
    elastic = controller._cftocs[True]
    Xbar, Ubar = controller.initial_guess(x)
    assert controller.solve_qp(x, Xbar, Ubar, elastic=True).solved
    np.testing.assert_allclose(elastic.times, controller.cftoc.times)
    np.testing.assert_allclose(elastic.world_parameters, controller.cftoc.world_parameters)
    assert elastic.times[0] == pytest.approx(1.0)
