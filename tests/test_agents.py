"""The ``agents`` block: the stacked spec it stands for, its checks, the Python builder."""

from __future__ import annotations

import copy
from itertools import combinations

import numpy as np
import pytest

from impc_framework import SpecError, agents, load_spec, simulate
from impc_framework.closedloop.summary import summarize_run
from impc_framework.control.controller import IterativeMPC
from impc_framework.model.multi_agent import ANTIPODAL_PERTURBATION
from tests.scripts import load_script

ROBOT = {
    "name": "swap",
    "system": {
        "states": ["x", "y", "vx", "vy"],
        "inputs": ["ax", "ay"],
        "dt": 0.1,
        "integrator": "euler",
        "dynamics": {"x": "vx", "y": "vy", "vx": "ax", "vy": "ay"},
        "state_bounds": {"lower": [-10, -10, -3, -3], "upper": [10, 10, 3, 3]},
        "input_bounds": {"lower": [-3, -3], "upper": [3, 3]},
    },
    "barriers": [
        {"type": "circle", "name": "pole", "center": [0, 2], "radius": 0.5, "position": ["x", "y"]},
        {"type": "expression", "name": "floor", "h": "y + 4"},
    ],
    "mpc": {"horizon": 8, "mcbf": 2, "gamma": 0.4, "Q": [10, 10, 1, 1], "R": 1},
    "simulation": {"steps": 5},
}
MEMBERS = [
    {"initial_state": [-3, 0, 0, 0], "target": [3, 0, 0, 0]},
    {"initial_state": [3, 0.1, 0, 0], "target": [-3, 0.1, 0, 0]},
    {"initial_state": [0, -3, 0, 0], "target": [0.2, 3, 0, 0]},
]


def document(**block):
    doc = copy.deepcopy(ROBOT)
    doc["agents"] = {"separation": {"radius": 0.3, "position": ["x", "y"]}, **block}
    return doc


def test_the_stacked_spec_is_the_one_written_by_hand():
    spec = load_spec(document(members=MEMBERS))
    system, team = spec.model.system, spec.agents
    assert system.states[:5] == ("x_1", "y_1", "vx_1", "vy_1", "x_2") and system.n == 12
    assert system.inputs == ("ax_1", "ay_1", "ax_2", "ay_2", "ax_3", "ay_3")
    assert team.count == 3 and team.pairs == ((0, 1), (0, 2), (1, 2))
    names = [b.name for b in spec.model.barriers]
    assert names[:4] == ["pole_1", "floor_1", "pole_2", "floor_2"]
    assert names[-3:] == ["separation_1_2", "separation_1_3", "separation_2_3"]
    np.testing.assert_allclose(
        spec.initial_state, np.concatenate([m["initial_state"] for m in MEMBERS])
    )
    np.testing.assert_allclose(spec.mpc.target, np.concatenate([m["target"] for m in MEMBERS]))
    np.testing.assert_allclose(spec.mpc.Q, np.kron(np.eye(3), np.diag([10, 10, 1, 1])))
    np.testing.assert_allclose(spec.mpc.R, np.eye(6))
    # Dynamics: agent 2's inputs move agent 2 only, as three separate double integrators.
    x, u = np.arange(12.0), np.zeros(6)
    u[2:4] = [1.0, -2.0]
    expected = x.copy()
    expected[[0, 1, 4, 5, 8, 9]] += 0.1 * x[[2, 3, 6, 7, 10, 11]]
    expected[[6, 7]] += 0.1 * u[2:4]
    np.testing.assert_allclose(system.step(x, u), expected)
    # Barriers against an independent evaluation at random stacked states.
    X = np.random.default_rng(1).uniform(-4, 4, (20, 12))
    H = spec.model.barrier_values(X)
    P = X[:, [0, 1, 4, 5, 8, 9]].reshape(20, 3, 2)
    for a in range(3):
        np.testing.assert_allclose(H[:, 2 * a], np.sum((P[:, a] - [0, 2]) ** 2, axis=1) - 0.25)
        np.testing.assert_allclose(H[:, 2 * a + 1], P[:, a, 1] + 4)
    for col, (a, b) in zip(range(6, 9), combinations(range(3), 2), strict=True):
        np.testing.assert_allclose(H[:, col], np.sum((P[:, a] - P[:, b]) ** 2, axis=1) - 0.36)
    np.testing.assert_allclose(team.pairwise_distances(X), np.sqrt(H[:, 6:] + 0.36), rtol=1e-12)
    assert spec.model.relative_degrees[-1] == 2
    record = spec.resolved()["agents"]
    assert record["members"][1] == {"states": [4, 8], "inputs": [2, 4], "position": ["x_2", "y_2"]}
    assert record["separation"] == pytest.approx(0.6)


def test_python_builder_matches_the_block():
    from_block = load_spec(document(members=MEMBERS))
    built = agents(
        ROBOT,
        separation=0.3,
        position=["x", "y"],
        members=[(m["initial_state"], m["target"]) for m in MEMBERS],
        name="swap",
    )
    assert built.model.system.states == from_block.model.system.states
    assert [b.name for b in built.model.barriers] == [b.name for b in from_block.model.barriers]
    X = np.random.default_rng(2).uniform(-4, 4, (5, 12))
    np.testing.assert_allclose(built.model.barrier_values(X), from_block.model.barrier_values(X))
    np.testing.assert_allclose(built.mpc.Q, from_block.mpc.Q)


def test_antipodal_generator_is_seeded_and_perturbed_within_its_bound():
    spec = load_spec(document(antipodal={"count": 6, "radius": 3, "seed": 4}))
    again = load_spec(document(antipodal={"count": 6, "radius": 3, "seed": 4}))
    np.testing.assert_array_equal(spec.initial_state, again.initial_state)
    team = spec.agents
    start = team.positions(spec.initial_state)[0]
    end = team.positions(spec.mpc.target)[0]
    angles = 2 * np.pi * np.arange(6) / 6
    ring = 3 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    offsets = np.linalg.norm(np.vstack([start - ring, end + ring]), axis=1)
    assert offsets.max() <= ANTIPODAL_PERTURBATION and offsets.min() > 0
    exact = load_spec(document(antipodal={"count": 6, "radius": 3, "perturbation": 0}))
    np.testing.assert_allclose(exact.agents.positions(exact.initial_state)[0], ring, atol=1e-12)


def test_unicycle_heading_points_at_the_target():
    spec = agents(
        "unicycle", separation=0.3, antipodal={"count": 4, "radius": 3, "heading": "theta"}
    )
    x0 = spec.initial_state.reshape(4, 4)
    way = spec.mpc.target.reshape(4, 4)[:, :2] - x0[:, :2]
    np.testing.assert_allclose(x0[:, 2], np.arctan2(way[:, 1], way[:, 0]))
    assert [b.name for b in spec.model.barriers][:4] == [f"obstacle_{a}" for a in range(1, 5)]


@pytest.fixture(scope="module")
def two_agents():
    spec = load_spec(document(members=MEMBERS[:2]))
    return spec, simulate(IterativeMPC(spec))


def test_summary_counts_pairwise_distance_and_each_agent(two_agents):
    spec, traj = two_agents
    summary = summarize_run(spec, traj)
    P = traj.states[:, [0, 1, 4, 5]].reshape(-1, 2, 2)
    assert summary.min_pairwise_distance == pytest.approx(
        np.linalg.norm(P[:, 0] - P[:, 1], axis=1).min()
    )
    finals = summary.agent_final_distances
    target = spec.mpc.target
    assert finals == pytest.approx(
        [
            np.linalg.norm(traj.states[-1, :4] - target[:4]),
            np.linalg.norm(traj.states[-1, 4:] - target[4:]),
        ]
    )
    assert summary.to_dict()["min_pairwise_distance"] == summary.min_pairwise_distance


@pytest.mark.parametrize(
    ("block", "field"),
    [
        ({"members": []}, "agents.members"),
        ({"antipodal": {"count": 0, "radius": 3}}, "agents.antipodal.count"),
        ({}, "agents"),
        (
            {"members": [MEMBERS[0], {"initial_state": [3, 0, 0, 0], "target": [3.2, 0.5, 0, 0]}]},
            "agents.members[1].target",
        ),
        (
            {"members": [MEMBERS[0], {"initial_state": [-2.7, 0.2, 0, 0], "target": [0, 3, 0, 0]}]},
            "agents.members[1].initial_state",
        ),
        (
            {"members": [{"initial_state": [0, 0, 0], "target": [1, 0, 0, 0]}]},
            "agents.members[0].initial_state",
        ),
        ({"members": MEMBERS, "model": "no_such_robot"}, "agents.model"),
        ({"antipodal": {"count": 40, "radius": 1}}, "agents.antipodal.radius"),
        ({"members": MEMBERS, "colour": "red"}, "agents"),
    ],
)
def test_bad_agents_input_is_one_line_naming_the_field(block, field):
    with pytest.raises(SpecError) as err:
        load_spec(document(**block))
    assert err.value.field == field
    assert "\n" not in str(err.value)


def test_agents_model_takes_a_builtin_robot():
    doc = {"agents": {"model": "unicycle", "separation": {"radius": 0.3}, "members": MEMBERS[:2]}}
    spec = load_spec(doc)
    assert spec.model.system.states[:4] == ("x_1", "y_1", "theta_1", "v_1")
    assert spec.model.system.n == 8


def test_stacked_names_that_clash_are_refused():
    doc = document(members=MEMBERS[:2])
    doc["system"]["constants"] = {"x_2": 1.0}
    with pytest.raises(SpecError, match="clash") as err:
        load_spec(doc)
    assert err.value.field == "agents"


def test_plot_and_animation_draw_every_agent(two_agents, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.patches import Circle
    from PIL import Image

    from impc_framework.viz.animation import animate_closed_loop
    from impc_framework.viz.figures import plot_trajectories

    spec, traj = two_agents
    fig = plot_trajectories(spec, [("impc", traj)], predictions=[0, 2])
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"agent 1", "agent 2", "separation disc r = 0.3"} <= set(labels)
    assert not any("separation_1_2" in label for label in labels)  # no "not drawn" entries
    discs = [p for p in ax.patches if isinstance(p, Circle) and p.radius == pytest.approx(0.3)]
    ends = traj.states[-1, [0, 1, 4, 5]].reshape(2, 2)
    np.testing.assert_allclose(sorted(tuple(d.center) for d in discs), sorted(map(tuple, ends)))
    assert len([line for line in ax.lines if line.get_gid() == "prediction"]) == 2 * 2
    gif = animate_closed_loop(spec, traj, tmp_path / "run.gif", dpi=40)
    assert Image.open(gif).n_frames == len(traj.states)


def test_names_are_renamed_token_by_token():
    from impc_framework.model.expressions import rename_names

    text = "xv*cos(x) + x^2 - x_1"
    assert rename_names(text, {"x": "x_2"}) == "xv*cos(x_2) + x_2^2 - x_1"
    assert rename_names(0.5, {"x": "x_2"}) == 0.5


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"dynamics": {"x": "vx", "y": "vy", "vx": "ax"}}, "system.dynamics"),
        (
            {"dynamics": {"x": "vx", "y": "vy", "vx": "ax", "vy": "ay + import"}},
            "system.dynamics.vy",
        ),
        ({"constants": {"g": "nine"}}, "system.constants.g"),
    ],
)
def test_bad_robot_under_agents_is_one_line_naming_the_field(change, field):
    doc = document(members=MEMBERS[:2])
    doc["system"].update(change)
    doc["parameters"] = 3
    with pytest.raises(SpecError) as err:
        load_spec(doc)
    assert err.value.field == field and "\n" not in str(err.value)


def test_the_agents_benchmark_runs_the_chosen_contenders_on_the_same_steps(tmp_path):
    import json

    bench = load_script("benchmarks/agents.py", "agents_benchmark")
    out = tmp_path / "agents.json"
    argv = ["--counts", "2", "--steps", "4", "--nmpc-steps", "3", "--contenders", "nmpc-ipopt"]
    assert bench.main([*argv, "--families", "double_integrator", "--json", str(out)]) == 0
    record = json.loads(out.read_text())
    rows = {r["contender"]: r for r in record["rows"]}
    assert record["settings"]["contenders"] == ["impc", "nmpc-ipopt"]
    assert set(rows) == {"impc", "nmpc-ipopt"}
    assert rows["impc"]["steps_run"] == 4 and rows["nmpc-ipopt"]["steps_run"] == 3
    # Speed-ups compare the steps both loops ran, and safety is recomputed from the states.
    assert rows["nmpc-ipopt"]["speedup_of_impc"]["steps"] == 3
    assert rows["impc"]["safe"] and rows["impc"]["min_pairwise_distance"] >= 0.6
    # A loop cut short by its step limit is not judged a success or a failure.
    assert rows["nmpc-ipopt"]["success"] is None and rows["nmpc-ipopt"]["stopped"] == "step limit"
