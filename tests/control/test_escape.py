"""The escape from deadlocks (impc_framework/escape.py): spec keys, seeds, trigger, safety.

A square face-on to the path stops every local MPC in front of it (STALLED); with
``mpc.escape`` the same run reaches the target, safe on the plant. Where nothing stalls, the
escape changes nothing: the same plans from the same number of QPs.
"""

from __future__ import annotations

import numpy as np
import pytest

from impc_framework import NMPC, IterativeMPC, SpecError, load_spec, simulate
from impc_framework.closedloop.summary import summarize_run
from impc_framework.config import EscapeConfig
from impc_framework.control.escape import Escape, seed_inputs
from impc_framework.control.stall import StallTest, stalled
from tests.scripts import ROOT, load_script

EXAMPLE = ROOT / "examples" / "deadlock_escape.yaml"
# "Reached" as the benchmark counts it (benchmarks/deadlock.py), and the plant's tolerance.
REACH = 0.3
UNSAFE_TOL = 1e-9


@pytest.fixture(scope="module")
def square():
    """The example's scene (a face-on square) with the escape off."""
    return load_spec(EXAMPLE, escape=False)


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        (True, EscapeConfig()),
        (False, None),
        (None, None),
        ({"seeds": 3, "trigger": "always", "seed": 7}, EscapeConfig(3, "always", 7)),
    ],
)
def test_mpc_escape_parses_to_its_config(value, expected):
    spec = load_spec("unicycle", escape=value)
    assert spec.mpc.escape == expected
    assert spec.resolved()["escape"] == (None if expected is None else vars(expected))


def test_escape_is_off_by_default(unicycle):
    assert unicycle.mpc.escape is None
    assert IterativeMPC(unicycle).escape is None


@pytest.mark.parametrize(
    ("value", "field"),
    [
        ({"seeds": 0}, "mpc.escape.seeds"),
        ({"seeds": 65}, "mpc.escape.seeds"),
        ({"seeds": 2.5}, "mpc.escape.seeds"),
        ({"trigger": "sometimes"}, "mpc.escape.trigger"),
        ({"seed": -1}, "mpc.escape.seed"),
        ({"tries": 3}, "mpc.escape"),
        ("yes", "mpc.escape"),
    ],
)
def test_bad_escape_keys_are_one_line_errors_naming_the_field(value, field):
    with pytest.raises(SpecError) as info:
        load_spec("unicycle", escape=value)
    assert info.value.field == field
    assert "\n" not in str(info.value)


def test_seeds_are_deterministic_inside_the_box_and_differ_by_seed(square):
    system = square.model.system
    first, again = seed_inputs(square, 8, 0), seed_inputs(square, 8, 0)
    other = seed_inputs(square, 8, 1)
    assert len(first) == 8
    for U, V in zip(first, again, strict=True):
        assert U.shape == (square.mpc.horizon, system.q)
        np.testing.assert_array_equal(U, V)
        assert np.all(U >= system.u_lower) and np.all(U <= system.u_upper)
    # The four sign patterns of the half box come first, then the sampled sequences.
    np.testing.assert_array_equal(first[0][0], [3.5, 2.5])
    np.testing.assert_array_equal(first[3][0], [-3.5, -2.5])
    np.testing.assert_array_equal(first[0][-1], [0.0, 0.0])
    assert not np.array_equal(first[4], other[4])
    np.testing.assert_array_equal(first[0], other[0])


def test_the_plan_rule_is_the_summary_rule():
    test = StallTest()
    scale = np.array([7.0, 5.0])
    rest = np.zeros((12, 2))
    assert stalled(rest, np.zeros(2), scale, 6.0, 3.8, test)
    assert not stalled(rest, np.zeros(2), scale, 6.0, 0.2, test)  # near the target
    moving = rest.copy()
    moving[-1, 1] = 0.2  # 4 % of the acceleration bound: not at rest
    assert not stalled(moving, np.zeros(2), scale, 6.0, 3.8, test)
    assert not stalled(np.zeros((0, 2)), np.zeros(2), scale, 6.0, 3.8, test)


def test_a_stalled_plan_triggers_and_a_moving_one_does_not(square):
    escape = Escape(square.with_mpc(escape=EscapeConfig()))
    N, params = square.mpc.horizon, square.model.world.resolve(None)
    X = np.tile(square.initial_state, (N + 1, 1))
    assert escape.wanted(X, np.zeros((N, 2)), 0.0, params)
    assert not escape.wanted(X, np.full((N, 2), 1.0), 0.0, params)
    always = Escape(square.with_mpc(escape=EscapeConfig(trigger="always")))
    assert always.wanted(X, np.full((N, 2), 1.0), 0.0, params)


def _reached(spec, traj):
    summary = summarize_run(spec, traj)
    return summary, summary.final_distance <= REACH


@pytest.mark.slow
def test_impc_escapes_the_face_on_square_safely(square):
    plain = simulate(IterativeMPC(square))
    summary, reached = _reached(square, plain)
    assert summary.stalled and not reached and summary.final_distance > 3.0
    spec = square.with_mpc(escape=EscapeConfig())
    traj = simulate(IterativeMPC(spec))
    summary, reached = _reached(spec, traj)
    assert reached and not summary.stalled, summary.final_distance
    assert summary.status == "completed"
    assert float(traj.h.min()) >= -UNSAFE_TOL
    chosen = [r for r in traj.results if "lowered the merit" in r.message]
    assert chosen, "the escape never applied a seed's plan"
    # Until the first escape both runs take the same steps from the same states.
    first = next(t for t, r in enumerate(traj.results) if r.message.startswith("escape"))
    np.testing.assert_allclose(traj.states[: first + 1], plain.states[: first + 1], atol=1e-9)


def test_escape_costs_no_qp_where_nothing_stalls(unicycle):
    steps = 12
    plain = simulate(IterativeMPC(unicycle), steps=steps)
    escaping = simulate(IterativeMPC(unicycle.with_mpc(escape=EscapeConfig())), steps=steps)
    assert [r.iterations for r in escaping.results] == [r.iterations for r in plain.results]
    assert not any(r.message.startswith("escape") for r in escaping.results)
    np.testing.assert_allclose(escaping.states, plain.states, atol=1e-12)


def test_the_chosen_plan_has_the_least_merit_and_every_qp_counts(square):
    spec = square.with_mpc(escape=EscapeConfig(seeds=4, trigger="always"))
    ctrl, plain = IterativeMPC(spec), IterativeMPC(square)
    x = spec.initial_state
    result, own = ctrl.step(x), plain.step(x)
    assert result.message.startswith("escape")
    assert result.iterations > own.iterations
    assert len(result.timings.total) == result.iterations
    assert ctrl.merit(x, result.U) <= ctrl.merit(x, own.U) + 1e-9


@pytest.mark.slow
def test_nmpc_escapes_the_face_on_square_safely(square):
    spec = square.with_mpc(escape=EscapeConfig())
    traj = simulate(NMPC(spec))
    summary, reached = _reached(spec, traj)
    assert reached and not summary.stalled, summary.final_distance
    assert float(traj.h.min()) >= -UNSAFE_TOL
    assert any("lowered the merit" in r.message for r in traj.results)


def _benchmark():
    """benchmarks/deadlock.py as a module."""
    return load_script("benchmarks/deadlock.py", "deadlock_benchmark")


def test_the_suite_has_twenty_seeded_scenes_each_with_a_collision_free_route():
    bench = _benchmark()
    suite, again = bench.scenes(0), bench.scenes(0)
    assert len(suite) >= 20
    assert {s.kind for s in suite} >= {"square", "wall", "circle", "gap"}
    assert [s.barriers for s in suite] == [s.barriers for s in again]
    assert [s.angle for s in bench.scenes(1)] != [s.angle for s in suite]
    for scene in suite:
        spec = scene.spec(10, escape=False)  # load_spec refuses an unsafe start
        assert bench.route_clearance(scene, spec) >= bench.ROUTE_CLEARANCE, scene.name


def test_the_committed_record_meets_the_issue_targets():
    import json

    record = ROOT / "benchmarks" / "results" / "deadlock.json"
    data = json.loads(record.read_text(encoding="utf-8"))
    runs = data["runs"]
    assert len(data["scenes"]) >= 20 and data["seed"] == 0

    def reached(method, escape):
        return sum(r["reached"] for r in runs if r["method"] == method and r["escape"] is escape)

    assert reached("impc", True) >= 0.9 * len(data["scenes"])
    for method in {r["method"] for r in runs}:
        assert reached(method, True) >= reached(method, False), method
    assert all(r["unsafe_steps"] == 0 and r["min_h"] >= -UNSAFE_TOL for r in runs)
    assert data["versions"] and data["machine"]
