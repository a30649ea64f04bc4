"""The ``impc`` command: the paper's run as JSON, and one-line errors with a non-zero exit."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml

from tests.conftest import SPECS


def _impc(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "impc_framework", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
    )


@pytest.mark.slow
def test_simulate_writes_the_documented_json(tmp_path):
    out, png = tmp_path / "out.json", tmp_path / "out.png"
    proc = _impc(
        "simulate",
        "unicycle",
        "--horizon",
        "24",
        "--mcbf",
        "2",
        "--gamma",
        "0.4",
        "0.4",
        "--steps",
        "45",
        "--json",
        str(out),
        "--plot",
        str(png),
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    for key in (
        "status",
        "min_h",
        "infeasible_steps",
        "final_state",
        "final_distance",
        "steps",
        "config",
        "versions",
    ):
        assert key in data
    assert data["status"] == "completed" and data["min_h"] >= 0 and data["infeasible_steps"] == []
    assert data["final_distance"] < 0.3
    assert data["config"]["gamma"] == [0.4, 0.4] and data["config"]["horizon"] == 24
    assert len(data["steps"]) == 45
    assert set(data["steps"][0]) >= {"t", "x", "u", "iterations", "status", "time_s"}
    assert png.stat().st_size > 10_000


def _bad_spec(tmp_path, text: str, name="bad.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def _unicycle_with(tmp_path, dotted: str, value) -> str:
    data = yaml.safe_load((SPECS.parent.parent / "impc_framework/specs/unicycle.yaml").read_text())
    node = data
    *parents, last = dotted.split(".")
    for key in parents:
        node = node[int(key)] if key.isdigit() else node[key]
    node[last] = value
    return _bad_spec(tmp_path, yaml.safe_dump(data))


@pytest.mark.parametrize(
    ("case", "needle"),
    [
        (("system.dynamics.x", "cos(theta) * speed"), "system.dynamics.x: unknown name 'speed'"),
        (("system.dynamics.x", "__import__('os')"), "system.dynamics.x"),
        (("system.dynamics.x", "v.real"), "Attribute"),
        (("system.state_bounds.lower", [-10, -10]), "system.state_bounds.lower"),
        (("mpc.gamma", [1.2, 0.4]), "mpc.gamma"),
        (("mpc.mcbf", 3), "mpc.mcbf"),
        (("mpc.Q", [1, 2, -3, 1]), "mpc.Q"),
        (("simulation.initial_state", [0, 0, 0, 0]), "simulation.initial_state"),
        (("solver", "cplex-nonexistent"), "no plugin named 'cplex-nonexistent'"),
    ],
)
def test_bad_input_is_one_line_and_a_nonzero_exit(tmp_path, case, needle):
    proc = _impc("simulate", _unicycle_with(tmp_path, *case), "--steps", "1")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0]


@pytest.mark.parametrize(("name", "text"), [("bad.yaml", "a: [1,\n"), ("bad.toml", "a = [1,")])
def test_malformed_files_in_the_cli(tmp_path, name, text):
    proc = _impc("simulate", _bad_spec(tmp_path, text, name))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "malformed" in proc.stderr


def test_unknown_solver_flag():
    proc = _impc("simulate", "unicycle", "--solver", "nosuch", "--steps", "1")
    assert proc.returncode == 2 and "registered:" in proc.stderr and "Traceback" not in proc.stderr


def test_tables_keep_every_column_whole_in_a_pipe(tmp_path):
    """Off a terminal rich would fit tables to 80 columns, folding or cutting cells."""
    import numpy as np

    from impc_framework.bench import StateSet, TrialStore
    from impc_framework.solvers import registry
    from tests.benchrows import block_result, config_row

    proc = _impc("solvers")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    for name in registry.solver_names():
        for opts in registry.describe(name).get("settings", {}).values():
            for key, value in opts.items():
                assert any(f"{key}={value}" in line for line in lines), (name, key)
    store = tmp_path / "s.sqlite"
    with TrialStore(store) as db:
        x0 = db.add_states(StateSet(np.zeros((2, 4)), "test"))
        row = config_row("c", solver="a-solver-with-a-long-name")
        db.add_configs([row])
        db.add_block(db.begin_run("s", {}, {}, 2), block_result("c", [0, 1]), row, x0, None)
    proc = _impc("bench", "summary", str(store))
    assert proc.returncode == 0, proc.stderr
    assert "impc/a-solver-with-a-long-name" in proc.stdout and "…" not in proc.stdout
    header = next(line for line in proc.stdout.splitlines() if "method" in line)
    assert header.split() == "method N m γ n mean std p50 p90 infeas error j_max iters".split()


MOVING = SPECS.parent.parent / "examples" / "moving_obstacle.yaml"


def test_run_time_parameters_from_the_command_line_reach_every_step(tmp_path):
    (tmp_path / "p.json").write_text('{"ox": 0.2}')
    out, png = tmp_path / "run.json", tmp_path / "run.png"
    args = ("simulate", str(MOVING), "--steps", "3", "--json", str(out))
    proc = _impc(*args, "--params", str(tmp_path / "p.json"), "--param", "ox=0.4")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["parameters"] == {"ox": 0.4}
    assert [s["parameters"] for s in data["steps"]] == [{"ox": 0.4}] * 3
    proc = _impc(
        *args, "--params", str(tmp_path / "p.json"), "--plot", str(png), "--plane", "px,vx"
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text())["steps"][0]["parameters"] == {"ox": 0.2}
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--param", "oy=1"], "parameters: is not declared; declared parameters: ox (got 'oy')"),
        (["--param", "ox=abc"], "parameters.ox: must be a finite number (got 'abc')"),
        (["--param", "ox=inf"], "parameters.ox: must be a finite number (got inf)"),
        (["--param", "ox"], "param: must be NAME=VALUE"),
        (["--params", "missing.yaml"], "params: cannot read"),
        (["--params", "list.yaml"], "params: must hold a mapping of name: number"),
        (["--plane", "px,px"], "plane: must be two distinct states among px, py, vx, vy"),
        (["--plane", "px"], "plane: must be two distinct states"),
        (["--plane", "px,theta"], "plane: must be two distinct states"),
    ],
)
def test_bad_parameters_and_planes_are_one_line_before_the_run(
    tmp_path, capsys, monkeypatch, extra, needle
):
    from impc_framework.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "list.yaml").write_text("- 1\n")
    with pytest.raises(SystemExit) as done:
        main(["simulate", str(MOVING), "--steps", "2", "--json", "out.json", *extra])
    err = capsys.readouterr().err
    assert done.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert needle in err and not (tmp_path / "out.json").exists()
