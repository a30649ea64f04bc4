"""Plugins are found only through the entry-point group ``impc_framework.solvers``.

A dummy third-party distribution (a module and its ``.dist-info`` with ``entry_points.txt``)
is put on ``sys.path``; the registry must list it, the controller must use it and
``impc solvers`` must show it. A missing solver package must say what to install.
"""

from __future__ import annotations

import json
import re
import sys
import textwrap

import numpy as np
import pytest
from typer.testing import CliRunner

from impc_framework.cli import app
from impc_framework.control.controller import IterativeMPC, StepStatus
from impc_framework.errors import SolverNotFound
from impc_framework.solvers import GROUP, get_solver, registry, solver_names

DUMMY = '''
from impc_solvers.osqp_ import OSQPPlugin
from impc_solvers._base import PluginBase


class DummyPlugin(OSQPPlugin):
    """A third-party plugin: OSQP under another name, counting what the controller asks."""

    name = "dummy"
    distribution = "dummy-impc-plugin"
    calls = {"setup": 0}

    def setup(self, qp, settings):
        type(self).calls["setup"] += 1
        return super().setup(qp, settings)


class AbsentPlugin(PluginBase):
    """A plugin whose solver package is not installed."""

    name = "absent"
    module = "no_such_qp_solver_package"
    distribution = "no-such-qp-solver"
    cvxpy_name = "ABSENT"

    def tier_options(self, tolerance):
        return {"tol": tolerance}

    def setup(self, qp, settings):
        raise AssertionError("never reached: the package is missing")


class NotAPlugin:
    pass
'''


@pytest.fixture
def third_party(tmp_path, monkeypatch):
    """A dummy distribution registering three entry points, on ``sys.path`` for one test."""
    (tmp_path / "dummy_impc_plugin.py").write_text(DUMMY)
    info = tmp_path / "dummy_impc_plugin-0.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: dummy-impc-plugin\nVersion: 0.0\n")
    (info / "entry_points.txt").write_text(
        textwrap.dedent(f"""\
        [{GROUP}]
        dummy = dummy_impc_plugin:DummyPlugin
        absent = dummy_impc_plugin:AbsentPlugin
        broken = dummy_impc_plugin:NotAPlugin
        """)
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.refresh()
    yield
    sys.modules.pop("dummy_impc_plugin", None)
    registry.refresh()


def test_dummy_plugin_is_listed_and_used_for_a_step(third_party, unicycle):
    assert {"dummy", "absent", "broken", "osqp", "clarabel", "piqp"} <= set(solver_names())
    plugin = get_solver("dummy")
    assert plugin.version() == "0.0"
    controller = IterativeMPC(unicycle, "dummy")
    result = controller.step(np.asarray(unicycle.initial_state))
    assert result.status is StepStatus.CONVERGED and result.solver == "dummy"
    assert type(plugin.plugin).calls["setup"] == 1  # the registry wraps it in the checks


def test_impc_solvers_lists_every_discovered_plugin(third_party):
    result = CliRunner().invoke(app, ["solvers", "--json"])
    assert result.exit_code == 0, result.output
    rows = {row["name"]: row for row in json.loads(result.output)}
    assert {"osqp", "clarabel", "piqp", "dummy", "absent", "broken"} <= set(rows)
    assert rows["dummy"]["version"] == "0.0" and rows["dummy"]["available"]
    assert rows["absent"]["available"] is False
    assert "does not implement SolverPlugin" in rows["broken"]["error"]
    for name in ("osqp", "clarabel", "piqp"):
        assert set(rows[name]["settings"]) == {"low", "mid", "high"}
        assert {"supports_warm_start", "supports_update", "version"} <= set(rows[name])


def test_plugins_leave_with_their_distribution(third_party, monkeypatch):
    monkeypatch.undo()
    registry.refresh()
    assert "dummy" not in solver_names()


def test_missing_package_names_what_to_install(third_party):
    with pytest.raises(SolverNotFound, match=r"no-such-qp-solver"):
        get_solver("absent")


@pytest.mark.parametrize("name", ["osqp", "clarabel", "piqp"])
def test_missing_solver_package_names_the_pip_extra(name, monkeypatch):
    monkeypatch.setitem(sys.modules, name, None)  # makes `import name` raise ImportError
    with pytest.raises(SolverNotFound, match=rf"impc-solvers\[{name}\]"):
        get_solver(name)


def test_cli_turns_a_missing_solver_into_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "piqp", None)
    result = CliRunner().invoke(app, ["simulate", "unicycle", "--solver", "piqp", "--steps", "1"])
    assert result.exit_code == 2
    assert "impc-solvers[piqp]" in result.output


def test_unregistered_name_lists_the_registered_ones():
    names = solver_names()
    assert {"clarabel", "osqp", "piqp"} <= set(names)
    with pytest.raises(SolverNotFound, match=re.escape(f"registered: {', '.join(names)}")):
        get_solver("gurobi")
