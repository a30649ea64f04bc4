"""Summaries and exit codes that never hide trouble: unsafe, j_max, solver errors, stalls."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

from impc_framework import IterativeMPC, simulate
from impc_framework.closedloop.summary import StallTest, summarize_run, summary_table
from tests.conftest import SPECS

# A cart at 3 m/s, 1 m from a wall, braking at most 1 m/s²: it stops after 4.5 m whatever the
# controller does (the slacks keep the QP feasible), so the plant crosses h = 0.
CRASH = {
    "name": "crash",
    "system": {
        "states": ["p", "v"],
        "inputs": ["F"],
        "dt": 0.1,
        "integrator": "euler",
        "dynamics": {"p": "v", "v": "F"},
        "state_bounds": {"lower": [-50, -10], "upper": [50, 10]},
        "input_bounds": {"lower": [-1], "upper": [1]},
    },
    "barriers": [
        {"type": "halfspace", "name": "wall", "normal": [-1], "offset": -1, "position": ["p"]}
    ],
    "mpc": {"horizon": 10, "mcbf": 1, "gamma": 0.5, "Q": [10, 1], "R": 1, "target": [0, 0]},
    "simulation": {"initial_state": [0, 3], "steps": 15},
    # OSQP calls the QP just before the wall infeasible (it needs ω ≈ −1e4; DESIGN §4).
    "solver": "clarabel",
}


def _impc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "impc_framework", *args],
        capture_output=True,
        text=True,
        timeout=600,
        # Wide enough that rich does not wrap the rows the tests read.
        env={**os.environ, "COLUMNS": "200"},
    )


def _write(tmp_path, data: dict, name: str) -> str:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return str(path)


def test_unsafe_run_says_unsafe_and_fails_only_when_asked(tmp_path):
    spec = _write(tmp_path, CRASH, "crash.yaml")
    out = tmp_path / "run.json"
    plain = _impc("simulate", spec, "--json", str(out))
    assert plain.returncode == 0, plain.stderr
    data = json.loads(out.read_text())
    n_unsafe = len(data["unsafe_steps"])
    assert n_unsafe > 0 and data["min_h"] < 0 and data["safe"] is False
    assert f"UNSAFE at {n_unsafe} step(s)" in plain.stdout
    assert f"UNSAFE: {n_unsafe} step(s) with h < 0" in plain.stderr
    strict = _impc("simulate", spec, "--fail-on-unsafe")
    assert strict.returncode == 1
    assert f"UNSAFE at {n_unsafe} step(s)" in strict.stdout


def test_safe_run_passes_every_fail_on_check(tmp_path):
    data = yaml.safe_load((SPECS / "double_integrator.yaml").read_text())
    data["simulation"]["steps"] = 5
    spec = _write(tmp_path, data, "di.yaml")
    proc = _impc("simulate", spec, "--fail-on-unsafe", "--fail-on-jmax")
    assert proc.returncode == 0, proc.stderr
    assert "unsafe steps (h < 0)" in proc.stdout and "(safe)" in proc.stdout


def test_jmax_steps_are_counted_and_fail_on_jmax_exits_1(tmp_path):
    data = yaml.safe_load((SPECS.parent.parent / "impc_framework/specs/unicycle.yaml").read_text())
    data["mpc"]["convergence"] = {"policy": "reference", "max_iterations": 2}
    data["simulation"]["steps"] = 6
    spec = _write(tmp_path, data, "jmax.yaml")
    out = tmp_path / "run.json"
    plain = _impc("simulate", spec, "--json", str(out))
    assert plain.returncode == 0, plain.stderr
    record = json.loads(out.read_text())
    at_jmax = [s["t"] for s in record["steps"] if s["status"] == "max_iterations"]
    assert at_jmax and record["max_iterations_steps"] == at_jmax
    assert f"{len(at_jmax)} (t = " in plain.stdout
    assert f"j_max: {len(at_jmax)} of 6 step(s)" in plain.stderr
    assert _impc("simulate", spec, "--fail-on-jmax").returncode == 1


def test_solver_error_shows_the_solvers_message(unicycle):
    # Five OSQP iterations cannot solve these QPs: OSQP says so, and the summary repeats it.
    controller = IterativeMPC(unicycle, "osqp", solver_options={"max_iter": 5})
    traj = simulate(controller, steps=3)
    summary = summarize_run(unicycle, traj)
    assert traj.status == "solver_error"
    (error,) = summary.solver_errors
    assert summary.infeasible_steps == ()
    assert "osqp reported max_iterations" in error.message
    assert error.status == "maximum iterations reached"
    assert any(error.message in line for line in summary.problems)
    from rich.console import Console

    console = Console(record=True, width=200)
    console.print(summary_table(summary, "t"))
    assert error.message in console.export_text()
    assert summary.to_dict()["solver_errors"][0]["message"] == error.message


def test_stalled_means_far_from_target_with_inputs_at_reference(unicycle):
    # The paper's convergence test at N = 8 stops the robot in front of the obstacle.
    spec = unicycle.with_mpc(horizon=8)
    traj = simulate(IterativeMPC(spec), steps=60)
    summary = summarize_run(spec, traj)
    assert summary.final_distance > 1.0
    assert summary.stalled, (summary.final_distance, np.abs(traj.inputs[-10:]).max())
    assert any(line.startswith("STALLED") for line in summary.problems)
    # The same run with a strict input tolerance is not stalled: the test is the definition.
    assert not summarize_run(spec, traj, StallTest(input_tol=0.0)).stalled


def test_simulate_help_shows_resolved_spec_defaults_and_bench_its_bare_form():
    sim = _impc("simulate", "--help")
    assert sim.returncode == 0
    text = " ".join(sim.stdout.split())
    assert "from spec, unicycle: 24" in text and "from spec, unicycle: 0.4 0.4" in text
    assert "Exit codes" in text
    bench = _impc("bench", "--help")
    assert "impc bench SPEC [OPTIONS]" in bench.stdout


@pytest.mark.parametrize("suffix", [".png", ".gif.txt"])
def test_animate_rejects_other_suffixes(tmp_path, suffix):
    proc = _impc("simulate", "unicycle", "--steps", "1", "--animate", str(tmp_path / f"a{suffix}"))
    assert proc.returncode == 2
    assert "--animate" in proc.stderr and ".gif or .mp4" in proc.stderr


def test_the_applied_input_is_the_plans_projected_onto_the_box():
    """``project_input``: inside the box nothing moves; outside, the distance is recorded."""
    from impc_framework.control.results import project_input

    lower, upper = np.array([-7.0, -5.0]), np.array([7.0, 5.0])
    u, moved = project_input(np.array([1.0, -2.0]), lower, upper)
    assert moved == 0.0 and u.tolist() == [1.0, -2.0]
    u, moved = project_input(np.array([7.00000007, -5.00036]), lower, upper)
    assert u.tolist() == [7.0, -5.0] and moved == pytest.approx(3.6e-4)


def test_inaccurate_steps_are_counted_apart_and_projections_recorded(unicycle):
    import dataclasses

    from impc_framework.control.controller import StepStatus

    traj = simulate(IterativeMPC(unicycle), steps=2)
    results = list(traj.results)
    results[-1] = dataclasses.replace(results[-1], status=StepStatus.INACCURATE)
    results[0] = dataclasses.replace(results[0], input_projection=0.5)
    summary = summarize_run(unicycle, dataclasses.replace(traj, results=tuple(results)))
    assert summary.inaccurate_steps == (1,) and not summary.solver_errors
    assert any(line.startswith("INACCURATE: 1 step(s)") for line in summary.problems)
    assert summary.max_input_projection == 0.5 > summary.input_tolerance
