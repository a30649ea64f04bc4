"""Spec files: YAML and TOML parity, and one clear error per kind of bad input."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import tomli_w
import yaml

from impc_framework import SpecError, load_spec
from impc_framework.model.spec import builtin_specs
from tests.scripts import ROOT


@pytest.fixture(scope="module")
def raw() -> dict:
    path = ROOT / "impc_framework" / "specs" / "unicycle.yaml"
    return yaml.safe_load(path.read_text())


def _load(tmp_path, data, suffix=".yaml", **kwargs):
    path = tmp_path / f"spec{suffix}"
    text = tomli_w.dumps(data) if suffix == ".toml" else yaml.safe_dump(data)
    path.write_text(text)
    return load_spec(path, **kwargs)


def _edit(raw, dotted: str, value):
    data = copy.deepcopy(raw)
    node = data
    *parents, last = dotted.split(".")
    for key in parents:
        node = node[int(key)] if key.isdigit() else node[key]
    node[int(last) if last.isdigit() else last] = value
    return data


def test_builtin_unicycle_is_the_papers_case_study(unicycle):
    cfg = unicycle.mpc
    assert "unicycle" in builtin_specs()
    assert unicycle.model.system.states == ("x", "y", "theta", "v")
    np.testing.assert_array_equal(unicycle.initial_state, [-3, 0, 0, 0])
    np.testing.assert_array_equal(cfg.target, [3, 0.01, 0, 0])
    np.testing.assert_array_equal(cfg.Q, 10 * np.eye(4))
    np.testing.assert_array_equal(cfg.R, np.eye(2))
    assert cfg.S == (1000.0, 1000.0) and cfg.gamma == (0.4, 0.4) and cfg.horizon == 24
    np.testing.assert_array_equal(unicycle.model.system.u_lower, [-7, -5])


def test_toml_has_the_same_keys_as_yaml(tmp_path, raw, unicycle):
    from_toml = _load(tmp_path, raw, ".toml")
    assert from_toml.resolved() | {"source": ""} == unicycle.resolved() | {"source": ""}


def test_overrides_refine_the_spec(raw, tmp_path):
    spec = _load(tmp_path, raw, horizon=8, mcbf=1, gamma=0.6, convergence={"policy": "reference"})
    assert spec.mpc.horizon == 8 and spec.mpc.gamma == (0.6,)
    assert spec.mpc.convergence.policy == "reference"
    assert spec.mpc.convergence.abs == 1e-4  # kept from the spec


@pytest.mark.parametrize(
    ("dotted", "value", "field", "needle"),
    [
        ("system.dynamics.x", "v*cos(theta) + z", "system.dynamics.x", "unknown name 'z'"),
        ("system.dynamics.x", "__import__('os').system('true')", "system.dynamics.x", "__import__"),
        ("system.dynamics.x", "v.__class__", "system.dynamics.x", "__class__"),
        ("system.dynamics.y", "eval('1')", "system.dynamics.y", "eval"),
        ("system.state_bounds.lower", [-10, -10, -10], "system.state_bounds.lower", "4 numbers"),
        ("system.input_bounds.upper", [7, 5, 1], "system.input_bounds.upper", "2"),
        ("mpc.gamma", [0.4, 1.5], "mpc.gamma", "(0, 1]"),
        ("mpc.gamma", [0.0, 0.4], "mpc.gamma", "(0, 1]"),
        ("mpc.mcbf", 3, "mpc.mcbf", "relative degree"),
        ("mpc.Q", [[1, 2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "mpc.Q", "symmetric"),
        ("mpc.R", [1, -1], "mpc.R", "semidefinite"),
        ("mpc.P", -1, "mpc.P", "semidefinite"),
        ("mpc.S", -5, "mpc.S", "nonnegative"),
        ("simulation.initial_state", [0.2, 0.1, 0, 0], "simulation.initial_state", "safe set"),
        ("barriers.0.radius", -1, "barriers.obstacle.radius", "positive"),
        ("barriers.0.relative_degree", 1, "barriers.obstacle.relative_degree", "disagrees"),
        ("system.integrator", "verlet", "system.integrator", "euler"),
        ("mpc.horizon", 0, "mpc.horizon", "≥ 1"),
        ("mpc.convergence.policy", "sometimes", "mpc.convergence.policy", "reference"),
        ("mpc.bogus", 1, "mpc", "unknown keys"),
    ],
)
def test_bad_input_names_the_field_and_value(tmp_path, raw, dotted, value, field, needle):
    with pytest.raises(SpecError) as err:
        _load(tmp_path, _edit(raw, dotted, value))
    assert err.value.field == field
    assert needle in str(err.value)
    assert "\n" not in str(err.value)


def test_unknown_solver_names_the_registered_ones(unicycle):
    from impc_framework import IterativeMPC, SolverNotFound

    with pytest.raises(SolverNotFound, match="registered: .*osqp"):
        IterativeMPC(unicycle, "gurobi-nonexistent")


@pytest.mark.parametrize(
    ("suffix", "text"),
    [(".yaml", "system: {states: [x\n  inputs: ]"), (".toml", "system = {states = [x,")],
)
def test_malformed_files_are_one_clear_error(tmp_path, suffix, text):
    path = tmp_path / f"bad{suffix}"
    path.write_text(text)
    with pytest.raises(SpecError) as err:
        load_spec(path)
    assert err.value.field == "spec"
    assert f"malformed {suffix[1:].upper()}" in str(err.value)


def test_unknown_builtin_or_missing_file(tmp_path):
    with pytest.raises(SpecError, match="built-in"):
        load_spec("no_such_builtin")
    with pytest.raises(SpecError, match="no such file"):
        load_spec(tmp_path / "missing.yaml")


def test_a_spec_carries_solver_options_checked_by_the_plugin(tmp_path):
    """``solver: {name, options}``: the options reach the plugin's settings; an unknown or
    mistyped one is a one-line error naming ``solver.options.<key>``; another solver asked
    for runs at its own defaults."""
    from impc_framework.control.controller import IterativeMPC
    from impc_framework.errors import SpecError

    base = {
        "system": {"states": ["x"], "inputs": ["u"], "dynamics": {"x": "u"}},
        "barriers": [{"type": "expression", "h": "1 - x"}],
        "mpc": {"horizon": 5},
    }
    spec = load_spec({**base, "solver": {"name": "osqp", "options": {"polish_first": None}}})
    assert spec.solver == "osqp" and spec.solver_options == {"polish_first": None}
    assert IterativeMPC(spec).settings.options["polish_first"] is None
    assert load_spec({**base, "solver": "piqp"}).solver_options == {}
    other = load_spec(
        {**base, "solver": {"name": "osqp", "options": {"max_iter": 9}}}, solver="piqp"
    )
    assert other.solver == "piqp" and other.solver_options == {}
    # The keyword takes what the section takes; a malformed one names the field.
    asked = load_spec(base, solver={"name": "osqp", "options": {"max_iter": 9}})
    assert asked.solver == "osqp" and asked.solver_options == {"max_iter": 9}
    with pytest.raises(SpecError, match=r"solver: must be a solver name"):
        load_spec(base, solver=3)
    with pytest.raises(SpecError, match=r"solver: unknown keys"):
        load_spec(base, solver={"nam": "osqp"})
    for options, field in (
        ({"eps_abz": 1e-3}, "solver.options.eps_abz"),
        ({"max_iter": 2.5}, "solver.options.max_iter"),
    ):
        bad = load_spec({**base, "solver": {"name": "osqp", "options": options}})
        with pytest.raises(SpecError, match=field.replace(".", r"\.")):
            IterativeMPC(bad)
    with pytest.raises(SpecError, match="solver"):
        load_spec({**base, "solver": {"options": {}}})
