"""The defaults (accuracy tier, solver) and the authors' solver profile ``paper-osqp``."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from impc_framework import IterativeMPC, load_spec, simulate, solver_names
from impc_framework.bench import Grid
from impc_framework.config import ACCURACY_PROFILES, DEFAULT_SOLVER, MPCConfig
from impc_framework.errors import SpecError
from impc_framework.model.spec import read_spec
from impc_framework.solvers import QPData, QPStatus, get_solver

AUTHORS_OSQP = {"eps_abs": 1e-3, "eps_rel": 1e-3, "polishing": False, "max_iter": 4000}


def test_defaults_are_written_once_in_config():
    spec = load_spec("unicycle")
    assert spec.mpc.accuracy == MPCConfig.default("accuracy") == "mid"
    assert spec.solver == DEFAULT_SOLVER == "piqp"
    document, _ = read_spec("unicycle")
    # The shipped spec takes both from config.py instead of repeating them.
    assert "solver" not in document and "accuracy" not in document["mpc"]


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in solver_names() if n != DEFAULT_SOLVER])
def test_default_tier_gives_the_default_solvers_closed_loop_with_every_plugin(name):
    """The paper's case as shipped: every plugin at the default tier ends within 1e-3 of the
    default solver (final state and min h on the plant)."""
    spec = load_spec("unicycle")
    ours = simulate(IterativeMPC(spec))
    other = simulate(IterativeMPC(spec, name))
    assert ours.status == other.status == "completed"
    assert ours.min_h >= 0 and other.min_h >= 0
    np.testing.assert_allclose(other.states[-1], ours.states[-1], atol=1e-3)
    assert abs(other.min_h - ours.min_h) <= 1e-3


def test_paper_osqp_profile_is_the_authors_setting():
    settings = get_solver("osqp").settings("paper-osqp")
    assert settings.accuracy == "paper-osqp"
    assert {k: settings.options[k] for k in AUTHORS_OSQP} == AUTHORS_OSQP
    assert settings.options["setup_every_iteration"] is True
    assert settings.options["warm_starting"] is False


def test_paper_osqp_selects_osqp_and_is_recorded_in_every_step():
    spec = load_spec("unicycle", accuracy="paper-osqp")
    assert spec.solver == ACCURACY_PROFILES["paper-osqp"] == "osqp"
    traj = simulate(IterativeMPC(spec), steps=3)
    assert traj.solver == "osqp" and len(traj.results) == 3
    for result in traj.results:
        assert {k: result.settings[k] for k in AUTHORS_OSQP} == AUTHORS_OSQP
        assert result.settings["setup_every_iteration"] is True


def test_a_sweep_cell_records_the_profile():
    spec = load_spec("unicycle")
    grid = Grid(("impc",), ("osqp",), (4,), (2,), (0.4,), accuracy="paper-osqp")
    cells = grid.configs(spec)
    assert [c.accuracy for c in cells] == ["paper-osqp"]
    assert "/paper-osqp/" in cells[0].config_id("h")
    assert load_spec("unicycle", **cells[0].overrides()).mpc.accuracy == "paper-osqp"


def test_a_profile_belongs_to_its_solver():
    with pytest.raises(SpecError, match="solver.*profile of 'osqp'"):
        load_spec("unicycle", accuracy="paper-osqp", solver="piqp")
    with pytest.raises(SpecError, match="accuracy.*profile of 'osqp'"):
        get_solver("piqp").settings("paper-osqp")
    with pytest.raises(SpecError, match="mpc.accuracy"):
        load_spec("unicycle", accuracy="paper-piqp")


def _qp(scale: float = 1.0) -> QPData:
    P = sp.csc_matrix(np.array([[2.0, 0.5], [0.0, 1.0]]) * scale)
    A = sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 0.0]]))
    return QPData(P, np.array([-1.0, -1.0]), A, np.array([1.0, 0.0]), np.array([1.0, 0.7]), 1)


def test_paper_osqp_sets_osqp_up_anew_at_every_update():
    plugin = get_solver("osqp")
    settings = plugin.settings("paper-osqp")
    solver = plugin.setup(_qp(), settings)
    assert solver.solve().status is QPStatus.SOLVED
    before = solver._inner._solver
    changed = _qp(3.0)
    solver.update(q=2 * changed.q, Px=changed.P.data)
    assert solver._inner._solver is not before
    fresh = plugin.setup(
        QPData(changed.P, 2 * changed.q, changed.A, changed.l, changed.u, changed.n_eq), settings
    ).solve()
    np.testing.assert_allclose(solver.solve().x, fresh.x, atol=1e-12)
    # Without the profile the same plugin keeps one warm-started OSQP.
    persistent = plugin.setup(_qp(), plugin.settings("mid"))
    kept = persistent._inner._solver
    persistent.update(q=2 * changed.q, Px=changed.P.data)
    assert persistent._inner._solver is kept
