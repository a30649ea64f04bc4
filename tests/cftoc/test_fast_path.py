"""The lean per-iteration QP path (issue 9 item 2) and non-finite QP data (issue 13 item 5).

Bounds from single-entry rows and condensing give the plain QP's solution on every shipped
spec; the parameter map and the plugins' updates allocate nothing that grows with the QP;
a claimed solution that violates the QP and non-finite data both end as ``solver_error``,
for every registered plugin.
"""

from __future__ import annotations

import dataclasses
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from impc_framework import load_spec
from impc_framework.cftoc.problem import CFTOC
from impc_framework.closedloop.loop import simulate
from impc_framework.control.controller import IterativeMPC, StepStatus
from impc_framework.errors import SpecError
from impc_framework.solvers import QPData, QPStatus, get_solver
from impc_framework.solvers.checks import nonfinite
from tests.conftest import SPECS
from tests.scripts import ROOT
from tests.solvers.test_plugins import PLUGINS

SHIPPED = ["unicycle", *sorted(SPECS.glob("*.yaml"))]


def _first_qp(spec) -> tuple[CFTOC, QPData]:
    cftoc = CFTOC(spec.model, spec.mpc)
    x0 = np.asarray(spec.initial_state, dtype=float)
    U = np.zeros((spec.mpc.horizon, spec.model.system.q))
    cftoc.set_parameters(x0, spec.model.system.rollout(x0, U), U)
    return cftoc, cftoc.qp_data()


def _states_and_inputs(cftoc: CFTOC, z: np.ndarray) -> np.ndarray:
    X, U, _ = cftoc.unpack(z)
    return np.concatenate([X.ravel(), U.ravel()])


@pytest.mark.skipif("piqp" not in PLUGINS, reason="piqp is not installed")
@pytest.mark.parametrize("spec", SHIPPED, ids=lambda s: Path(str(s)).stem)
def test_bounds_from_rows_give_the_plain_qp_solution(spec):
    cftoc, qp = _first_qp(load_spec(spec))
    plugin = get_solver("piqp")
    moved = plugin.setup(qp, plugin.settings("high")).solve()
    plain = plugin.setup(qp, plugin.settings("high", {"bounds_from_rows": False})).solve()
    assert moved.status is plain.status is QPStatus.SOLVED
    np.testing.assert_allclose(
        _states_and_inputs(cftoc, moved.x), _states_and_inputs(cftoc, plain.x), atol=1e-6
    )
    assert moved.objective == pytest.approx(plain.objective, rel=1e-9, abs=1e-9)


def _bound_rows_qp(a: float) -> QPData:
    """Rows ``z0 + z1 = 1``; ``a z0 ≤ 0.3·|a|`` style single-entry rows of varying sign,
    two on the same variable (the tighter one binds), and a general row."""
    P = sp.csc_matrix(np.diag([2.0, 1.0, 1.0]))
    A = sp.csc_matrix(
        np.array(
            [
                [1.0, 1.0, 0.0],  # equality
                [a, 0.0, 0.0],  # single entry, coefficient a
                [0.0, 0.0, 2.0],  # single entry: 2 z2 ≥ 1.2
                [0.0, 0.0, -1.0],  # single entry: −z2 ≥ −0.9 (z2 ≤ 0.9)
                [0.0, 1.0, -1.0],  # general
            ]
        )
    )
    l = np.array([1.0, -np.inf, 1.2, -0.9, -5.0])
    u = np.array([1.0, 0.3 * a, np.inf, np.inf, 5.0])
    return QPData(P, np.array([-3.0, -1.0, 0.0]), A, l, u, n_eq=1)


@pytest.mark.skipif("piqp" not in PLUGINS, reason="piqp is not installed")
def test_bound_rows_follow_coefficients_of_either_sign_and_refuse_zero():
    plugin = get_solver("piqp")
    settings = plugin.settings("high")
    solver = plugin.setup(_bound_rows_qp(2.0), settings)
    solver.solve()
    for a in (-4.0, 0.5):
        qp = _bound_rows_qp(a)
        solver.update(q=qp.q, l=qp.l, u=qp.u, Ax=qp.A.data)
        updated = solver.solve()
        plain = plugin.setup(qp, plugin.settings("high", {"bounds_from_rows": False})).solve()
        assert updated.status is QPStatus.SOLVED
        np.testing.assert_allclose(updated.x, plain.x, atol=1e-7)
        np.testing.assert_allclose(updated.y, plain.y, atol=1e-6)
        # a z0 ≤ 0.3 a is z0 ≤ 0.3 for a > 0, z0 ≥ 0.3 for a < 0; z2 ≥ 0.6 binds.
        assert updated.x[2] == pytest.approx(0.6, abs=1e-7)
    Ax = _bound_rows_qp(1.0).A.data.copy()
    Ax[1] = 0.0  # column 0 holds rows 0 and 1: the coefficient a, kept as an explicit zero
    with pytest.raises(ValueError, match="row 1 became 0"):
        solver.update(Ax=Ax)


def _with_wrong_point(solver, shift: float, refined_too: bool = True):
    """Make the wrapped solver claim success on a point moved by ``shift`` in z[0] (and its
    refinement too, unless ``refined_too`` is false)."""
    inner = solver._inner

    def wrong(honest):
        def solve(*args):
            sol = honest(*args)
            x = sol.x.copy()
            x[0] += shift
            return dataclasses.replace(sol, x=x)

        return solve

    inner.solve = wrong(inner.solve)
    if refined_too and hasattr(inner, "refine"):
        inner.refine = wrong(inner.refine)


@pytest.mark.parametrize("name", PLUGINS)
def test_residual_check_turns_a_violating_solution_into_solver_error(name, unicycle):
    cftoc, qp = _first_qp(unicycle)
    plugin = get_solver(name)
    solver = plugin.setup(qp, plugin.settings("mid"))
    assert solver.solve().status is QPStatus.SOLVED
    _with_wrong_point(solver, 32.0)  # x_0 = x(t) violated by 32, as DAQP's once was
    sol = solver.solve()
    assert sol.status is QPStatus.SOLVER_ERROR
    assert "of the QP is violated by 32" in sol.raw_status
    assert np.isnan(sol.x).all()


@pytest.mark.parametrize("name", PLUGINS)
def test_a_point_slightly_outside_the_tier_is_inaccurate_not_an_error(name, unicycle):
    """Between the allowance and INACCURATE_FACTOR times it, a claimed point is a solve less
    accurate than asked: ``solved_inaccurate`` with the numbers, its point kept."""
    _, qp = _first_qp(unicycle)
    plugin = get_solver(name)
    solver = plugin.setup(qp, plugin.settings("mid"))
    _with_wrong_point(solver, 1e-3)  # x_0 row violated by 1e-3; allowed 10 · 1e-6 · 3
    sol = solver.solve()
    assert sol.status is QPStatus.SOLVED_INACCURATE
    assert "worst row violated by 0.001" in sol.raw_status
    assert sol.info["primal_residual"] == pytest.approx(1e-3)
    assert np.isfinite(sol.x).all()


def test_osqp_refines_a_solve_the_check_refuses(unicycle):
    """OSQP's refinement (a new solver warm from the iterate, polishing) answers anew: a
    claim the check refuses is replaced by the refined solution, which passes."""
    _, qp = _first_qp(unicycle)
    plugin = get_solver("osqp")
    solver = plugin.setup(qp, plugin.settings("mid"))
    _with_wrong_point(solver, 32.0, refined_too=False)
    sol = solver.solve()
    assert sol.status is QPStatus.SOLVED and sol.info["refined"]
    assert sol.info["primal_residual"] < 1e-5


@pytest.mark.parametrize("name", PLUGINS)
def test_residual_check_accepts_what_the_tier_allows(name, unicycle):
    """A violation well inside the tier's tolerance is not an error (the check is scaled)."""
    _, qp = _first_qp(unicycle)
    plugin = get_solver(name)
    solver = plugin.setup(qp, plugin.settings("low"))
    _with_wrong_point(solver, 1e-4)
    assert solver.solve().status is QPStatus.SOLVED


# h goes NaN (sqrt of a negative x, the whole left half-plane) or overflows to inf. The spec
# starts at x = 3, where h is finite (a spec whose h is not, at its initial state or along the
# horizon, is refused when loaded: tests/test_bad_input.py); the steps start at LEFT.
NON_FINITE = {"nan": "x^2 + y^2 - 1 + 1e-9*sqrt(x)", "inf": "x^2 + y^2 - 1 + exp(900 - 300*x)"}
LEFT = np.array([-3.0, 0, 0, 0])


def _non_finite_spec(tmp_path: Path, h: str) -> Path:
    """The paper's unicycle at N = 8 with barrier ``h``."""
    path = tmp_path / "non_finite.yaml"
    path.write_text(
        f"""
name: non_finite
system:
  states: [x, y, theta, v]
  inputs: [omega, a]
  dt: 0.1
  integrator: euler
  dynamics: {{x: v*cos(theta), y: v*sin(theta), theta: omega, v: a}}
  state_bounds: {{lower: [-10, -10, -10, -10], upper: [10, 10, 10, 10]}}
  input_bounds: {{lower: [-7, -5], upper: [7, 5]}}
barriers:
  - {{type: expression, name: obstacle, h: "{h}"}}
mpc: {{horizon: 8, mcbf: 2, gamma: [0.4, 0.4], target: [3, 0.01, 0, 0]}}
simulation: {{initial_state: [3, 3, 0, 0], steps: 5}}
"""
    )
    return path


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # NaN/inf is the point of the test
@pytest.mark.parametrize("kind", NON_FINITE)
@pytest.mark.parametrize("name", PLUGINS)
def test_non_finite_qp_data_is_a_solver_error_and_never_applied(name, kind, tmp_path):
    spec = load_spec(_non_finite_spec(tmp_path, NON_FINITE[kind]), solver=name)
    controller = IterativeMPC(spec)
    result = controller.step(LEFT)
    assert result.status is StepStatus.SOLVER_ERROR
    assert name in result.message and "non-finite QP data" in result.message
    assert np.isnan(result.u).all()
    trajectory = simulate(controller, LEFT, steps=3)
    assert trajectory.status == "solver_error"
    assert len(trajectory.states) == 1  # nothing applied


@pytest.mark.parametrize("name", PLUGINS)
def test_solver_recovers_after_non_finite_data(name, unicycle):
    """Set up on NaN data, the plugin waits for finite data and then solves that QP."""
    cftoc, qp = _first_qp(unicycle)
    plugin = get_solver(name)
    settings = plugin.settings("mid")
    bad_q = qp.q.copy()
    bad_q[3] = np.nan
    solver = plugin.setup(dataclasses.replace(qp, q=bad_q), settings)
    sol = solver.solve()
    assert sol.status is QPStatus.SOLVER_ERROR and "q[3] = nan" in sol.raw_status
    solver.update(q=qp.q)
    np.testing.assert_allclose(
        solver.solve().x, plugin.setup(qp, settings).solve().x, atol=1e-5, rtol=1e-6
    )
    Ax = qp.A.data.copy()
    Ax[0] = np.inf
    solver.update(Ax=Ax)
    assert "Ax[0] = inf" in solver.solve().raw_status
    solver.update(q=qp.q)  # finite, but the Ax kept from before is not
    assert "Ax[0] = inf" in solver.solve().raw_status
    solver.update(Ax=qp.A.data)
    assert solver.solve().status is QPStatus.SOLVED


def _update_peak_bytes(spec, name: str) -> tuple[int, int]:
    """Peak bytes traced during one parameter map + solver update, and the bytes of Ax."""
    controller = IterativeMPC(spec, name)
    controller.step(np.asarray(spec.initial_state, dtype=float))
    cftoc, solver = controller.cftoc, controller._solvers[False]

    def one_update():
        solver.update(**cftoc.qp_updates())

    one_update()
    peaks = []
    tracemalloc.start()
    try:
        # The least of several calls: an occasional interpreter-level allocation (a dict
        # resized, a cache filled) is not the loop's.
        for _ in range(7):
            tracemalloc.reset_peak()
            base = tracemalloc.get_traced_memory()[0]
            one_update()
            peaks.append(tracemalloc.get_traced_memory()[1] - base)
    finally:
        tracemalloc.stop()
    peak = min(peaks)
    return peak, cftoc.qp_updates()["Ax"].nbytes


@pytest.mark.parametrize("name", [n for n in ("osqp", "piqp") if n in PLUGINS])
def test_parameter_map_and_update_allocate_nothing_that_grows(name, unicycle):
    """Only fixed per-call overhead (keyword dicts, scalars): no array of the QP's size
    (at N = 48 Ax alone is 13.7 kB, a mask of the rows 0.9 kB)."""
    peaks = []
    for horizon in (12, 48):
        peak, ax_bytes = _update_peak_bytes(unicycle.with_mpc(horizon=horizon), name)
        assert peak < 2048, (horizon, peak)
        peaks.append(peak)
    assert ax_bytes > 4 * 2048  # so that a copy of Ax could not hide under the bound
    assert peaks[1] <= peaks[0] + 512, peaks  # per-call noise ≈ 300 B; a row mask is 870 B


def test_fused_map_returns_views_of_one_buffer(unicycle):
    cftoc, qp = _first_qp(unicycle)
    first = cftoc.qp_updates()
    kept = {k: v.copy() for k, v in first.items()}
    cftoc.theta[:-1] = np.random.default_rng(3).normal(size=cftoc.theta.size - 1)
    second = cftoc.qp_updates()
    assert second is first and not np.array_equal(second["Ax"], kept["Ax"])
    np.testing.assert_array_equal(kept["Ax"], qp.A.data)
    np.testing.assert_array_equal(kept["l"], qp.l)
    np.testing.assert_array_equal(kept["u"], qp.u)


@pytest.mark.skipif("daqp" not in PLUGINS, reason="daqp is not installed")
@pytest.mark.parametrize("spec", SHIPPED, ids=lambda s: Path(str(s)).stem)
def test_condensing_gives_the_plain_qp_solution(spec):
    """Against DAQP on the plain (dense, uncondensed) QP: the same active-set method on both
    forms. An interior point reference at 1e-9 is not enough: on the double integrator the
    minimizer is flat to 1e-12 of the cost, and PIQP's X differs from the exact one by 2e-4."""
    import daqp

    cftoc, qp = _first_qp(load_spec(spec))
    plugin = get_solver("daqp")
    sol = plugin.setup(qp, plugin.settings("high")).solve()
    P = (qp.P + sp.triu(qp.P, 1).T).toarray()
    sense = np.zeros(qp.n_con, dtype=np.int32)
    sense[: qp.n_eq] = 5  # DAQP's equality constraints
    z, _, flag, _ = daqp.solve(P, qp.q, qp.A.toarray(), qp.u, qp.l, sense, primal_tol=1e-9)
    assert sol.status is QPStatus.SOLVED and flag == 1
    np.testing.assert_allclose(
        _states_and_inputs(cftoc, sol.x), _states_and_inputs(cftoc, z), atol=1e-6
    )


@pytest.mark.skipif("daqp" not in PLUGINS, reason="daqp is not installed")
def test_condensing_refuses_a_qp_without_a_triangular_state_block():
    P = sp.csc_matrix(np.eye(3))
    A = sp.csc_matrix(np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))  # z0 + z1 = 1: z1 above
    l, u = np.array([1.0, 0.0]), np.array([1.0, np.inf])
    rows_not_first = QPData(P, np.zeros(3), A[::-1].tocsc(), l[::-1], u[::-1], n_eq=1)
    upper = QPData(
        P,
        np.zeros(3),
        sp.csc_matrix(np.array([[1.0, 1, 0], [1, 1, 0], [0, 0, 1]])),
        np.array([1.0, 2.0, 0.0]),
        np.array([1.0, 2.0, np.inf]),
        n_eq=2,
    )
    plugin = get_solver("daqp")
    for qp, message in ((rows_not_first, "equality rows first"), (upper, "lower-triangular")):
        with pytest.raises(SpecError, match=message):
            plugin.setup(qp, plugin.settings("mid"))


@pytest.mark.skipif("daqp" not in PLUGINS, reason="daqp is not installed")
def test_condensed_update_to_an_infeasible_qp_is_infeasible(paper):
    """DAQP's updated workspace claims success on an infeasible QP; the plugin asks a fresh
    solve instead, so the status is honest (and the residual check stands behind it)."""
    plugin = get_solver("daqp")
    cftoc, feasible = _first_qp(paper)
    solver = plugin.setup(feasible, plugin.settings("mid"))
    assert solver.solve().status is QPStatus.SOLVED
    x0 = np.array([9.9, 0.0, 0.0, 5.0])  # x_1 = 10.4 whatever the input: outside |x| ≤ 10
    U = np.zeros((paper.mpc.horizon, paper.model.system.q))
    cftoc.set_parameters(x0, paper.model.system.rollout(x0, U), U)
    solver.update(**cftoc.qp_updates())
    sol = solver.solve()
    assert sol.status is QPStatus.INFEASIBLE and np.isnan(sol.x).all()


@pytest.mark.parametrize("name", PLUGINS)
def test_a_solver_that_raises_is_a_solver_error_and_set_up_again(name, unicycle):
    """Any exception of the solver's own (not a refused update) ends as ``solver_error`` with
    its message; the next update sets the solver up again from the kept data."""
    _, qp = _first_qp(unicycle)
    plugin = get_solver(name)
    solver = plugin.setup(qp, plugin.settings("mid"))

    def broken():
        raise RuntimeError("workspace corrupted")

    solver._inner.solve = broken
    sol = solver.solve()
    assert sol.status is QPStatus.SOLVER_ERROR
    assert sol.raw_status == f"{name} raised RuntimeError: workspace corrupted"
    solver.update(q=qp.q)
    assert solver.solve().status is QPStatus.SOLVED


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # NumPy's, on the sum of bad data
@pytest.mark.parametrize(
    ("values", "allowed", "expected"),
    [
        ([1.0, -np.inf, 2.0], -np.inf, None),  # an absent lower side
        ([1.0, np.inf, -np.inf], -np.inf, "v[1] = inf"),  # +inf is no lower bound
        ([1e308, 1e308], 0.0, None),  # the sum overflows, the entries are finite
        ([0.0, np.nan], np.inf, "1 entries of v, first v[1] = nan"),
        ([np.inf], 0.0, "v[0] = inf"),
    ],
)
def test_nonfinite_names_the_first_bad_entry(values, allowed, expected):
    message = nonfinite("v", np.array(values), infinite_ok=allowed)
    assert message is None if expected is None else expected in message


EXAMPLES = sorted((ROOT / "examples").glob("*.y*ml"))


def _closed_loop_qps(spec, steps: int) -> tuple[CFTOC, list[QPData]]:
    """The hard-box QPs of a closed loop's first ``steps`` steps (DAQP, the default scheme)."""
    controller = IterativeMPC(spec.with_solver("daqp"))
    qps, solve_qp = [], controller.solve_qp

    def recording(x, Xbar, Ubar, lower=None, upper=None, elastic=False):
        out = solve_qp(x, Xbar, Ubar, lower, upper, elastic)
        if not elastic:
            qps.append(controller.cftoc.qp_data())
        return out

    controller.solve_qp = recording
    simulate(controller, steps=steps)
    return controller.cftoc, qps


@pytest.mark.skipif("daqp" not in PLUGINS, reason="daqp is not installed")
@pytest.mark.parametrize("spec", [*SHIPPED, *EXAMPLES], ids=lambda s: Path(str(s)).stem)
def test_soft_slacks_solve_the_qp_with_slack_variables(spec):
    """DAQP with the ω slacks as soft rows (the default) against the same QPs with them as
    variables, QP by QP over a closed loop: the same point and objective, and multipliers
    that make it stationary."""
    spec = load_spec(spec)
    cftoc, qps = _closed_loop_qps(spec, steps=15)
    plugin = get_solver("daqp")
    soft_settings = plugin.settings("high")
    full_settings = plugin.settings("high", {"soft_slacks": False})
    for qp in qps:
        soft_solver = plugin.setup(qp, soft_settings)
        assert soft_solver._inner._slacks.size == cftoc.layout.n_slack  # all eliminated
        soft, full = soft_solver.solve(), plugin.setup(qp, full_settings).solve()
        assert soft.status is full.status is QPStatus.SOLVED
        # 1e-7: on reference_tracking the two exact answers are 2.3e-8 apart (a flat minimum).
        scale = max(1.0, np.abs(full.x).max())
        np.testing.assert_allclose(soft.x, full.x, rtol=0, atol=1e-7 * scale)
        assert soft.objective == pytest.approx(full.objective, rel=1e-10, abs=1e-8)
        # Multipliers need not be unique (the agents' rows are degenerate): stationarity.
        stationarity = _full_p(qp.P) @ soft.x + qp.q + qp.A.T @ soft.y
        assert np.abs(stationarity).max() <= 1e-6 * max(1.0, np.abs(qp.q).max())


@pytest.mark.skipif("daqp" not in PLUGINS, reason="daqp is not installed")
def test_soft_rows_with_vanishing_weight_are_solved_hard(unicycle):
    """At N = 48 the slacks' coefficients carry (1 − γ)^k down to ρ ~ 1e-24, where DAQP's
    soft rows gave a wrong optimum (5.5e6 against −9.0e4); such rows are solved hard, with
    the same objective as the QP with slack variables."""
    spec = unicycle.with_mpc(horizon=48, elastic=None)
    cftoc, qp = _first_qp(spec)
    plugin = get_solver("daqp")
    solver = plugin.setup(qp, plugin.settings("high"))
    soft = solver.solve()
    full = plugin.setup(qp, plugin.settings("high", {"soft_slacks": False})).solve()
    assert solver._inner._hard.any() and not solver._inner._hard.all()
    assert soft.objective == pytest.approx(full.objective, rel=1e-9)
    stationarity = _full_p(qp.P) @ soft.x + qp.q + qp.A.T @ soft.y
    assert np.abs(stationarity).max() <= 1e-6 * max(1.0, np.abs(qp.q).max())


@pytest.mark.skipif("daqp" not in PLUGINS, reason="daqp is not installed")
def test_elastic_qp_keeps_its_slacks_as_variables(unicycle):
    """The elastic box's L1 slacks have no curvature; with them the ω stay variables."""
    assert unicycle.mpc.elastic_box is not None
    cftoc, qp = _first_qp(unicycle)
    plugin = get_solver("daqp")
    solver = plugin.setup(qp, plugin.settings("high"))
    assert qp.n_var > cftoc.layout.size and solver._inner._slacks.size == 0
    assert solver.solve().status is QPStatus.SOLVED


def _full_p(P):
    return P + sp.triu(P, 1).T
