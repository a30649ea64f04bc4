"""Conformance of every installed solver plugin, generated from the registry.

A plugin registered under ``impc_framework.solvers`` is tested here the moment it is
installed: same CFTOC, same answer as the other plugins and as the cvxpy reference path;
infeasibility and iteration limits mapped onto the one status enum; the closed loop of the
paper's case (N = 24, m_cbf = 2) the same whichever solver runs it.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import scipy.sparse as sp
from typer.testing import CliRunner

from impc_framework.cftoc.problem import CFTOC
from impc_framework.cli import app
from impc_framework.closedloop.loop import simulate
from impc_framework.config import ACCURACY_TIERS, MPCConfig
from impc_framework.control.controller import IterativeMPC, StepStatus
from impc_framework.errors import SolverNotFound
from impc_framework.solvers import (
    QPData,
    QPStatus,
    SolverPlugin,
    describe,
    get_solver,
    solver_names,
)


def _installed() -> list[str]:
    names = []
    for name in solver_names():
        try:
            get_solver(name)
        except SolverNotFound:
            continue
        names.append(name)
    return names


PLUGINS = _installed()
PAIRS = list(itertools.combinations(PLUGINS, 2))

# States of the paper's case: the start, and two near the obstacle where the DHOCBF rows bite.
STATES = {
    "start": [-3.0, 0.0, 0.0, 0.0],
    "approach": [-1.6, 0.05, 0.1, 1.5],
    "close": [-1.3, 0.3, 0.3, 1.5],
}


@pytest.fixture(scope="module")
def cftoc(paper):
    """Eq. (16) with the hard state box (the elastic box would make every QP feasible)."""
    return CFTOC(paper.model, paper.mpc)


def _linearize_at(cftoc, unicycle, x0):
    x0 = np.asarray(x0, dtype=float)
    U = np.zeros((unicycle.mpc.horizon, unicycle.model.system.q))
    cftoc.set_parameters(x0, unicycle.model.system.rollout(x0, U), U)
    return cftoc.qp_data()


def _full(P):
    """The symmetric matrix of an upper-triangular ``P``."""
    return P + P.T - sp.diags(P.diagonal())


def _objective(qp, z):
    return float(0.5 * z @ (_full(qp.P) @ z) + qp.q @ z)


@pytest.fixture(scope="module")
def high_accuracy_solutions(cftoc, unicycle):
    """Every plugin's fast-path solution at the high tier, for every state."""
    out = {}
    for state, x0 in STATES.items():
        qp = _linearize_at(cftoc, unicycle, x0)
        for name in PLUGINS:
            plugin = get_solver(name)
            out[state, name] = (qp, plugin.setup(qp, plugin.settings("high")).solve())
    return out


def test_shipped_plugins_are_registered():
    assert {"osqp", "clarabel", "piqp"} <= set(solver_names())


@pytest.mark.parametrize("name", PLUGINS)
def test_plugin_implements_protocol_and_records_tiers(name):
    plugin = get_solver(name)
    assert isinstance(plugin, SolverPlugin)
    described = describe(name)
    assert described["name"] == name and described["available"]
    tiers = [dict(plugin.settings(tier).options) for tier in ACCURACY_TIERS]
    # Each tier sets the solver's own tolerance options to the tier's value.
    for options, tolerance in zip(tiers, ACCURACY_TIERS.values(), strict=True):
        changed = {k for k in options if tiers[0][k] != tiers[-1].get(k)}
        assert changed and all(options[k] == tolerance for k in changed)
    assert plugin.settings("low", {"max_iter": 7}).options["max_iter"] == 7


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("name", PLUGINS)
def test_fast_path_equals_cvxpy_path(name, state, cftoc, unicycle, high_accuracy_solutions):
    _, sol = high_accuracy_solutions[state, name]
    assert sol.status is QPStatus.SOLVED
    plugin = get_solver(name)
    _linearize_at(cftoc, unicycle, STATES[state])
    cftoc.push_to_cvxpy()
    cftoc.problem.solve(
        solver=plugin.cvxpy_name, warm_start=False, **plugin.cvxpy_options(plugin.settings("high"))
    )
    assert cftoc.problem.status == "optimal"
    X, U, _ = cftoc.unpack(sol.x)
    X_ref, U_ref, _ = cftoc.layout.unpack(np.asarray(cftoc.z.value))
    np.testing.assert_allclose(X, X_ref, atol=1e-6)
    np.testing.assert_allclose(U, U_ref, atol=1e-5)


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize(("first", "second"), PAIRS)
def test_plugins_agree_on_the_same_cftoc(first, second, state, cftoc, high_accuracy_solutions):
    qp, a = high_accuracy_solutions[state, first]
    _, b = high_accuracy_solutions[state, second]
    assert a.status is QPStatus.SOLVED and b.status is QPStatus.SOLVED
    # The slacks ω are scaled by ψ̃_0(x_0) and weighted by S = 1000, which leaves them
    # poorly determined: compare states, inputs and cost.
    (Xa, Ua, _), (Xb, Ub, _) = cftoc.unpack(a.x), cftoc.unpack(b.x)
    np.testing.assert_allclose(Xa, Xb, atol=1e-4)
    np.testing.assert_allclose(Ua, Ub, atol=1e-3)
    fa, fb = _objective(qp, a.x), _objective(qp, b.x)
    assert abs(fa - fb) <= 1e-8 * max(1.0, abs(fa))
    # Each reports ½ zᵀPz + qᵀz, the same objective as OSQP's.
    assert a.objective == pytest.approx(fa, rel=1e-9) and b.objective == pytest.approx(fb, rel=1e-9)


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("name", PLUGINS)
def test_duals_satisfy_stationarity_in_osqp_form(name, state, high_accuracy_solutions):
    """``P z + q + Aᵀ y = 0`` with OSQP's sign convention, whatever form the solver took."""
    qp, sol = high_accuracy_solutions[state, name]
    residual = _full(qp.P) @ sol.x + qp.q + qp.A.T @ sol.y
    assert np.abs(residual).max() <= 1e-6 * max(1.0, np.abs(qp.q).max())
    # Lower-bounded inequality rows carry y ≤ 0 when active, never y > 0.
    ineq = slice(qp.n_eq, None)
    assert sol.y[ineq].max() <= 1e-6 * max(1.0, np.abs(sol.y).max())


@pytest.mark.parametrize("name", PLUGINS)
def test_update_solves_the_new_qp(name, cftoc, unicycle):
    """A persistent solver updated to another QP returns that QP's solution (cvxpy#2235)."""
    plugin = get_solver(name)
    settings = plugin.settings("high")
    first = _linearize_at(cftoc, unicycle, STATES["start"])
    solver = plugin.setup(first, settings)
    solver.solve()
    second = _linearize_at(cftoc, unicycle, STATES["close"])
    q, Ax, l, u = cftoc.qp_vectors()
    solver.update(q=q, l=l, u=u, Ax=Ax)
    updated = solver.solve()
    fresh = plugin.setup(second, settings).solve()
    assert updated.status is QPStatus.SOLVED
    np.testing.assert_allclose(updated.x, fresh.x, atol=1e-5, rtol=1e-6)


def _general_qp() -> QPData:
    """Every row form of ``l ≤ A z ≤ u``: equality, two-sided, upper only, free, lower only."""
    P = sp.csc_matrix(np.array([[2.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
    A = sp.csc_matrix(np.array([[1.0, 1, 0], [0, 1, -1], [0, 0, 1], [1, 0, 0], [1, 0, 0]]))
    l = np.array([1.0, -0.2, -np.inf, -np.inf, 0.0])
    u = np.array([1.0, 0.1, 0.3, np.inf, np.inf])
    return QPData(P, np.array([-1.0, -1.0, -1.0]), A, l, u, n_eq=1)


@pytest.mark.parametrize("name", PLUGINS)
def test_every_row_form_gives_osqp_form_primal_and_dual(name):
    plugin = get_solver(name)
    sol = plugin.setup(_general_qp(), plugin.settings("high")).solve()
    assert sol.status is QPStatus.SOLVED
    # By hand: z1 − z2 ≤ 0.1 and z2 ≤ 0.3 active; y > 0 on active upper sides.
    np.testing.assert_allclose(sol.x, [0.6, 0.4, 0.3], atol=1e-7)
    np.testing.assert_allclose(sol.y, [-0.4, 0.7, 1.4, 0.0, 0.0], atol=1e-7)


@pytest.mark.parametrize("name", PLUGINS)
def test_update_that_moves_a_row_is_solved_or_refused(name):
    """Turning a two-sided row into an equality either works or raises, never solves the old QP."""
    plugin, qp = get_solver(name), _general_qp()
    settings = plugin.settings("high")
    solver = plugin.setup(qp, settings)
    solver.solve()
    l, u = qp.l.copy(), qp.u.copy()
    l[1] = u[1] = 0.05
    try:
        solver.update(l=l, u=u)
    except ValueError:
        return
    fresh = plugin.setup(QPData(qp.P, qp.q, qp.A, l, u, qp.n_eq), settings).solve()
    np.testing.assert_allclose(solver.solve().x, fresh.x, atol=1e-7)


@pytest.mark.skipif("clarabel" not in PLUGINS, reason="clarabel is not installed")
def test_clarabel_sets_up_again_when_it_refuses_updates(cftoc, unicycle):
    """Dropping the CFTOC's explicit zeros makes Clarabel refuse data updates; the plugin then
    builds a new solver for each QP instead of solving the old one."""
    plugin = get_solver("clarabel")
    settings = plugin.settings("high", {"input_sparse_dropzeros": True})
    solver = plugin.setup(_linearize_at(cftoc, unicycle, STATES["start"]), settings)
    solver.solve()
    second = _linearize_at(cftoc, unicycle, STATES["close"])
    q, Ax, l, u = cftoc.qp_vectors()
    solver.update(q=q, l=l, u=u, Ax=Ax)
    np.testing.assert_allclose(
        solver.solve().x, plugin.setup(second, settings).solve().x, atol=1e-6
    )


@pytest.mark.parametrize("name", PLUGINS)
def test_solution_survives_the_next_solve(name, cftoc, unicycle):
    """A returned solution is the caller's: the next solve must not overwrite it (PIQP's
    ``result.x`` is a view of the solver's memory)."""
    plugin = get_solver(name)
    solver = plugin.setup(_linearize_at(cftoc, unicycle, STATES["start"]), plugin.settings("mid"))
    first = solver.solve()
    kept = first.x.copy()
    _linearize_at(cftoc, unicycle, STATES["close"])
    q, Ax, l, u = cftoc.qp_vectors()
    solver.update(q=q, l=l, u=u, Ax=Ax)
    solver.solve()
    np.testing.assert_array_equal(first.x, kept)


@pytest.mark.parametrize("name", PLUGINS)
def test_rejected_update_raises(name, cftoc, unicycle):
    plugin = get_solver(name)
    qp = _linearize_at(cftoc, unicycle, STATES["start"])
    solver = plugin.setup(qp, plugin.settings("low"))
    l = qp.l.copy()
    l[qp.n_eq] = 1e3  # l > u on one row: the solver must refuse, not keep the old QP
    u = qp.u.copy()
    u[qp.n_eq] = 0.0
    with pytest.raises(ValueError):
        solver.update(l=l, u=u)


@pytest.mark.parametrize("accuracy", list(ACCURACY_TIERS))
@pytest.mark.parametrize("name", PLUGINS)
def test_infeasible_qp_is_infeasible(name, accuracy, cftoc, unicycle):
    # x_1 = x_0 + Δt v cos θ = 10.4 whatever the input: outside |x| ≤ 10.
    qp = _linearize_at(cftoc, unicycle, [9.9, 0.0, 0.0, 5.0])
    plugin = get_solver(name)
    sol = plugin.setup(qp, plugin.settings(accuracy)).solve()
    assert sol.status is QPStatus.INFEASIBLE
    assert np.isnan(sol.x).all()


@pytest.mark.parametrize("name", PLUGINS)
def test_infeasible_step_names_the_solver(name, paper):
    controller = IterativeMPC(paper, name)
    result = controller.step(np.array([9.9, 0.0, 0.0, 5.0]))
    assert result.status is StepStatus.INFEASIBLE
    assert name in result.message and np.isnan(result.u).all()


@pytest.mark.parametrize("name", PLUGINS)
def test_iteration_limit_is_max_iterations(name, cftoc, unicycle):
    qp = _linearize_at(cftoc, unicycle, STATES["close"])
    plugin = get_solver(name)
    sol = plugin.setup(qp, plugin.settings("high", {"max_iter": 2})).solve()
    assert sol.status is QPStatus.MAX_ITERATIONS
    # A refinement (OSQP's) runs once more under the same limit; the count is the total.
    assert sol.iterations == (4 if sol.info.get("refined") else 2)


@pytest.mark.parametrize("name", PLUGINS)
def test_step_records_settings_and_solver_time(name, unicycle):
    controller = IterativeMPC(unicycle, name)
    result = controller.step(np.asarray(unicycle.initial_state))
    assert result.status is StepStatus.CONVERGED
    options = dict(get_solver(name).settings(unicycle.mpc.accuracy).options)
    assert {k: result.settings[k] for k in options} == options
    assert result.settings["path"] == controller.path
    assert np.all(result.timings.solver > 0)


@pytest.mark.slow
@pytest.mark.parametrize("name", PLUGINS)
def test_closed_loop_fast_path_matches_cvxpy_path(name, paper):
    """The paper's case and scheme (N = 24, m_cbf = 2) at tier low: the reference path agrees
    (at mid, OSQP through CVXPY reaches its iteration limit at t = 13). The paper's scheme
    because a trust region's ratio test turns differences within the tolerance into
    different accepted steps.

    OSQP's warm start differs between the paths (CVXPY warm-starts only after an optimal
    solve and re-applies the settings), so its iterates differ within OSQP's 1e-3 tolerance.
    """
    spec = paper.with_mpc(accuracy="low")
    fast = simulate(IterativeMPC(spec, name))
    ref = simulate(IterativeMPC(spec.with_mpc(path="cvxpy"), name))
    assert fast.status == ref.status == "completed"
    assert fast.min_h >= 0 and ref.min_h >= 0
    np.testing.assert_allclose(fast.states[-1], ref.states[-1], atol=1e-2)
    assert np.abs(fast.states - ref.states).max() <= 5e-2


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    """``impc simulate unicycle --solver NAME --json`` at the default tier, per plugin."""
    runner, out = CliRunner(), {}
    for name in PLUGINS:
        path = tmp_path_factory.mktemp(name) / "run.json"
        result = runner.invoke(app, ["simulate", "unicycle", "--solver", name, "--json", str(path)])
        assert result.exit_code == 0, result.output
        out[name] = json.loads(path.read_text())
    return out


@pytest.mark.slow
@pytest.mark.parametrize(("first", "second"), PAIRS)
def test_closed_loop_is_the_same_whichever_solver(first, second, cli_runs):
    """At the default tier every plugin ends the paper's closed loop within 1e-3 of every other
    (at ``low``, 1e-3 tolerances mean different things to ADMM and interior point methods: the
    final states differ by ≈ 0.04). Along the way the states differ by up to 1.3e-2: the trust
    region ends a step when a QP predicts less than 0.3 % of the merit to gain, so solutions
    equal to 1e-6 may stop one QP apart (with Eq. (16b) the paths were 4.8e-3 apart, within
    Algorithm 1's ε_rel = 1e-2)."""
    a, b = cli_runs[first], cli_runs[second]
    assert a["config"]["accuracy"] == b["config"]["accuracy"] == MPCConfig.default("accuracy")
    assert a["status"] == b["status"] == "completed"
    assert a["min_h"] >= 0 and b["min_h"] >= 0
    np.testing.assert_allclose(a["final_state"], b["final_state"], atol=1e-3)
    assert abs(a["min_h"] - b["min_h"]) <= 1e-3
    states_a = np.array([s["x"] for s in a["steps"]])
    states_b = np.array([s["x"] for s in b["steps"]])
    assert np.abs(states_a - states_b).max() <= 2e-2


@pytest.mark.slow
def test_overhead_benchmark_reports_every_plugin(tmp_path):
    """``impc bench-overhead`` runs and records its cells; it asserts no wall-clock time."""
    path = tmp_path / "overhead.json"
    result = CliRunner().invoke(
        app,
        [
            "bench-overhead",
            "--horizons",
            "4",
            "--steps",
            "3",
            "--repeats",
            "1",
            "--json",
            str(path),
        ],
    )
    assert result.exit_code == 0, result.output
    report = json.loads(path.read_text())
    assert {row["solver"] for row in report["rows"]} == set(PLUGINS)
    for row in report["rows"]:
        assert row["iterations"] > 0 and row["cvxpy_iterations"] > 0
        assert row["framework_ms"] >= row["solve_ms"] > 0 and row["cvxpy_ms"] > 0
    assert {t["solver"] for t in report["targets"]} == set(PLUGINS)
    assert set(report["settings"]) == set(PLUGINS) and "versions" in report
