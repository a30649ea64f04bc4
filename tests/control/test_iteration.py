"""Iteration schemes: the trust region's merit and rows, elastic slacks, RTI, NMPC agreement."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import impc_framework
from impc_framework import NMPC, IterativeMPC, SpecError, StepStatus, load_spec, simulate
from impc_framework.cftoc import CFTOC
from impc_framework.cftoc.problem import order_rows as _order_rows
from impc_framework.control.controller import StepResult as ControllerStepResult
from impc_framework.control.iteration import FullStep, Merit, TrustRegion, scheme_for
from impc_framework.control.results import StepResult
from impc_framework.data import data_path
from impc_framework.model.spec import read_spec
from impc_framework.solvers import QPStatus
from tests.conftest import SPECS
from tests.scripts import ROOT

STATES = np.loadtxt(data_path("initial_states_1000.csv"), delimiter=",", skiprows=1)
_ROOT = Path(impc_framework.__file__).parent
SHIPPED_SPECS = sorted(
    p
    for folder in (_ROOT / "specs", _ROOT.parent / "examples")
    for p in folder.iterdir()
    if p.suffix in (".yaml", ".yml", ".toml", ".json")
)


def _trust_region(spec, **mpc):
    return spec.with_mpc(linearization="sqp", **mpc)


class _RecordingTrustRegion(TrustRegion):
    """The trust region, keeping every merit evaluation ``(X, φ)``."""

    def __init__(self, config, elastic):
        super().__init__(config, elastic)
        self.calls: list[tuple[np.ndarray, float]] = []

    def merit(self, cftoc):
        inner = super().merit(cftoc)

        def call(x, U):
            value, X = inner(x, U)
            self.calls.append((X.copy(), value))
            return value, X

        return call


def _numpy_merit(cftoc: CFTOC, penalty: float, x: np.ndarray, U: np.ndarray) -> float:
    """:class:`Merit` written out in NumPy from its definition, with the barriers' own
    ``linearize`` at the rollout and :meth:`CFTOC.cost`: the independent reference."""
    cfg, lay, system = cftoc.config, cftoc.layout, cftoc.model.system
    N = cfg.horizon
    rows = [_order_rows(cfg.gamma, i, N) for i in range(1, cfg.mcbf + 1)]
    T = np.vstack([T for T, _ in rows]) if rows else np.zeros((0, N + 1))
    w = np.concatenate([w for _, w in rows]) if rows else np.zeros(0)
    X = system.rollout(x, U)
    z = np.zeros(lay.size)
    z[: lay.n_state_vars] = X.ravel()
    z[lay.n_state_vars : lay.n_state_vars + lay.n_input_vars] = U.ravel()
    tail = X[1:]
    violation = (
        np.maximum(system.x_lower - tail, 0).sum() + np.maximum(tail - system.x_upper, 0).sum()
    )
    for b, barrier in enumerate(cftoc.barriers):
        G, e = barrier.linearize(X, cftoc.times, cftoc.world_parameters)
        psi = np.einsum("kl,kl->k", G, X[:, barrier.index]) + e
        t, a = T @ psi, psi[0] * w
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = t / a
        omega = np.where(
            a > 0,
            np.minimum(cfg.omega_ref, bound),
            np.where(a < 0, np.maximum(cfg.omega_ref, bound), cfg.omega_ref),
        )
        violation += np.maximum(-t[a == 0], 0.0).sum()
        start = lay.n_state_vars + lay.n_input_vars + lay.slack[b][0].start
        z[start : start + omega.size] = omega
    return cftoc.cost(z) + penalty * float(violation)


@pytest.mark.parametrize("path", SHIPPED_SPECS, ids=lambda p: p.name)
def test_the_fused_merit_is_the_numpy_merit_on_every_shipped_spec(path):
    spec = load_spec(path, linearization="sqp")
    cftoc = IterativeMPC(spec, "piqp").cftoc
    system, N = spec.model.system, spec.mpc.horizon
    merit = Merit(cftoc, 1e4)
    rng = np.random.default_rng(0)
    # Beyond the box (the penalty), unbounded states and inputs inside ±5.
    x_lo = np.where(np.isfinite(system.x_lower), system.x_lower, -5.0)
    x_hi = np.where(np.isfinite(system.x_upper), system.x_upper, 5.0)
    u_lo = np.where(np.isfinite(system.u_lower), system.u_lower, -5.0)
    u_hi = np.where(np.isfinite(system.u_upper), system.u_upper, 5.0)
    names = spec.model.world.names
    for _ in range(20):
        params = {name: rng.uniform(-1.0, 1.0) for name in names}
        cftoc.set_time(rng.uniform(0.0, 5.0), spec.model.world.resolve(params))
        span = x_hi - x_lo
        x = rng.uniform(x_lo - 0.1 * span, x_hi + 0.1 * span)
        U = rng.uniform(u_lo, u_hi, (N, system.q))
        phi, X = merit(x, U)
        np.testing.assert_allclose(X, system.rollout(x, U), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(phi, _numpy_merit(cftoc, 1e4, x, U), rtol=1e-9)


@pytest.mark.parametrize(
    "path",
    [*SHIPPED_SPECS, SPECS / "double_integrator.yaml", SPECS / "unicycle_polygon.yaml"],
    ids=lambda p: p.name,
)
def test_each_barriers_self_linearization_is_its_linearization_at_the_point(path):
    """Every kind the specs use (the tests' own add an ellipse, whose nearest point is a
    symbolic Newton solve), at positions inside, outside and at the centre of each shape."""
    spec = load_spec(path, linearization="sqp")
    model, rng = spec.model, np.random.default_rng(1)
    times = rng.uniform(0.0, 5.0, 200)
    for barrier in model.barriers:
        psi = ca.Function(
            "psi",
            [model.system.x, barrier.world.t, barrier.world.p],
            [barrier.self_linearization],
        ).map(times.size)
        X = np.tile(spec.initial_state, (times.size, 1))
        X[:, barrier.index] = rng.uniform(-4.0, 4.0, (times.size, barrier.index.size))
        if barrier.kind == "circle":
            X[0, barrier.index] = barrier.center
        G, e = barrier.linearize(X, times, barrier.world.defaults)
        want = np.einsum("kl,kl->k", G, X[:, barrier.index]) + e
        params = np.tile(barrier.world.defaults[:, None], (1, times.size))
        got = np.asarray(psi(X.T, times[None, :], params)).ravel()
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_result_types_live_in_results_and_stay_importable_from_the_controller():
    assert ControllerStepResult is StepResult


def test_the_paper_scheme_is_the_full_step_with_a_hard_box(unicycle):
    cfg = unicycle.mpc.with_(linearization="previous-iterate")
    assert cfg.scheme == "none" and cfg.elastic_box is None
    assert isinstance(scheme_for(cfg), FullStep)
    sqp = cfg.with_(linearization="sqp")
    assert sqp.scheme == "trust-region" and sqp.elastic_box is not None
    assert sqp.with_(damping=0.5).scheme == "none"  # a damped sqp is Algorithm 1 damped


@pytest.mark.parametrize(("index", "backtracks"), [(0, 2), (3, 2), (6, 2), (0, 0), (6, 0)])
def test_the_merit_decreases_on_every_accepted_step(unicycle, index, backtracks):
    spec = _trust_region(unicycle, accuracy="mid")
    spec = spec.with_mpc(
        globalization=dataclasses.replace(spec.mpc.globalization, backtracks=backtracks)
    )
    scheme = _RecordingTrustRegion(spec.mpc.globalization, spec.mpc.elastic_box)
    mpc = IterativeMPC(spec, "piqp", iteration=scheme, record_iterates=True)
    result = mpc.step(STATES[index])
    assert result.status is StepStatus.CONVERGED
    assert len(result.iterates) >= 2
    values = [scheme.calls[0][1]]  # the guess's merit, then each accepted iterate's
    for X in result.iterates:
        values.append(next(v for Xc, v in scheme.calls if np.array_equal(Xc, X)))
    assert np.all(np.diff(values) < 0)
    # The accepted plan is the rollout of its inputs: dynamically consistent.
    np.testing.assert_allclose(result.X, spec.model.system.rollout(STATES[index], result.U))


def test_u0_matches_the_nmpc_where_both_pose_the_same_problem(unicycle):
    """Tight tolerances, N = 12. Where the NMPC's relaxed rows bind (some ω ≠ ω_r) the two
    slack forms (Eq. (14) unrolled vs Eq. (8)) are different problems and are left out."""
    tight = {"policy": "reference", "abs": 1e-7, "rel": 1e-7, "max_iterations": 400}
    spec = load_spec(
        "unicycle",
        horizon=12,
        accuracy="high",
        linearization="sqp",
        convergence=tight,
        globalization={"decrease": 1e-12},
    )
    impc, nmpc = IterativeMPC(spec, "piqp"), NMPC(spec)
    compared = 0
    for x in STATES[:16]:
        impc.reset()
        nmpc.reset()
        ours, theirs = impc.step(x), nmpc.step(x)
        if ours.status is not StepStatus.CONVERGED or theirs.status is not StepStatus.CONVERGED:
            continue
        omega = theirs.omega[~np.isnan(theirs.omega)]
        if np.max(np.abs(omega - spec.mpc.omega_ref)) > 1e-6:
            continue
        compared += 1
        np.testing.assert_allclose(ours.u, theirs.u, atol=1e-3)
    assert compared >= 10


def test_trust_region_rows_are_what_the_parameters_say(unicycle):
    spec = _trust_region(unicycle, horizon=6, accuracy="high")
    mpc = IterativeMPC(spec, "piqp")
    system, N = spec.model.system, 6
    x = spec.initial_state
    Ubar = np.tile([0.5, -0.5], (N, 1))
    Xbar = system.rollout(x, Ubar)
    lower, upper = Ubar - 0.1, Ubar + np.array([0.2, 0.05])
    out = mpc.solve_qp(x, Xbar, Ubar, lower, upper)
    qp = mpc.cftoc.qp_data()
    # Rows with one entry in an input column are the input bounds, in the parameters' order.
    A = qp.A.tocsr()
    start = mpc.cftoc.layout.n_state_vars
    single = np.flatnonzero(np.diff(A.indptr) == 1)
    cols = A.indices[A.indptr[single]]
    is_input = (cols >= start) & (cols < start + N * system.q)
    rows, cols = single[is_input], cols[is_input] - start
    signs = A.data[A.indptr[rows]]
    lo_rows, hi_rows = rows[signs > 0], rows[signs < 0]
    np.testing.assert_allclose(qp.l[lo_rows], lower.ravel()[cols[signs > 0]])
    np.testing.assert_allclose(-qp.l[hi_rows], upper.ravel()[cols[signs < 0]])
    assert lo_rows.size == hi_rows.size == N * system.q
    assert out.solved
    assert np.all(out.U >= lower - 1e-7) and np.all(out.U <= upper + 1e-7)
    assert np.any(np.isclose(out.U, lower, atol=1e-6) | np.isclose(out.U, upper, atol=1e-6))
    # None restores the box.
    mpc.cftoc.set_input_bounds(None)
    qp = mpc.cftoc.qp_data()
    np.testing.assert_allclose(qp.l[lo_rows], np.tile(system.u_lower, N)[cols[signs > 0]])


def test_elastic_slacks_are_zero_when_the_qp_is_feasible_without_them(unicycle):
    spec = _trust_region(unicycle, accuracy="high")
    mpc = IterativeMPC(spec, "piqp")
    x = STATES[0]
    U = np.zeros((spec.mpc.horizon, 2))
    X = spec.model.system.rollout(x, U)
    out = mpc.solve_qp(x, X, U, elastic=True)
    assert out.solved and out.elastic.shape == (spec.mpc.horizon, 4)
    assert np.max(out.elastic) < 1e-7
    hard = mpc.solve_qp(x, X, U)
    assert hard.elastic.shape == (spec.mpc.horizon, 0)
    np.testing.assert_allclose(out.U, hard.U, atol=1e-5)
    no_elastic = IterativeMPC(_trust_region(unicycle, elastic=None), "piqp")
    with pytest.raises(SpecError):
        no_elastic.solve_qp(x, X, U, elastic=True)


def test_a_state_that_must_leave_the_box_is_infeasible_with_the_elastic_box(unicycle):
    spec = _trust_region(unicycle, accuracy="high")
    mpc = IterativeMPC(spec, "piqp")
    x = np.array([9.99, 0.0, 0.0, 9.9])
    U = np.zeros((spec.mpc.horizon, 2))
    X = spec.model.system.rollout(x, U)
    assert mpc.solve_qp(x, X, U).status is QPStatus.INFEASIBLE
    out = mpc.solve_qp(x, X, U, elastic=True)
    assert out.solved and np.max(out.elastic) > 1e-3  # the QP is feasible, by leaving the box
    result = mpc.step(x)
    assert result.status is StepStatus.INFEASIBLE and not result.status.applied
    assert "leaves the state box" in result.message


def test_rti_closed_loop_is_safe_and_reaches_the_target():
    """The unicycle cannot move sideways: the converged loop itself settles ≈ 0.23 from the
    target (y ≈ 0.23), so RTI is held to where the converged loop gets."""
    rti = load_spec("unicycle", linearization="sqp", convergence={"qps_per_step": 1})
    full = load_spec("unicycle", linearization="sqp")
    traj = simulate(IterativeMPC(rti, "piqp"), steps=80)
    converged = simulate(IterativeMPC(full, "piqp"), steps=80)
    assert traj.status == converged.status == "completed"
    assert traj.min_h >= 0.0  # the true h on the plant
    target, states = rti.mpc.target, rti.mpc.distance_states
    assert traj.distance(target, states) < converged.distance(target, states) + 0.05
    assert traj.distance(target, states) < 0.3
    assert traj.results[0].iterations > 1
    assert all(r.iterations == 1 for r in traj.results[1:])


def test_rti_budget_applies_to_the_paper_scheme_too(unicycle):
    spec = load_spec("unicycle", convergence={"policy": "reference", "qps_per_step": 2})
    traj = simulate(IterativeMPC(spec), steps=5)
    assert all(r.iterations <= 2 for r in traj.results[1:])
    assert traj.results[0].iterations > 2


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        (
            {"linearization": "previous-iterate", "globalization": "trust-region"},
            "mpc.globalization.method",
        ),
        ({"linearization": "sqp", "globalization": {"radius": -1}}, "mpc.globalization.radius"),
        ({"globalization": {"method": "filter"}}, "mpc.globalization.method"),
        ({"globalization": {"step": 1}}, "mpc.globalization"),
        ({"globalization": {"accept": 0.9, "expand": 0.5}}, "mpc.globalization.accept"),
        ({"globalization": {"backtracks": -1}}, "mpc.globalization.backtracks"),
        ({"elastic": {"weight": 0}}, "mpc.elastic.weight"),
        ({"elastic": {"weights": 1}}, "mpc.elastic"),
        ({"convergence": {"qps_per_step": 0}}, "mpc.convergence.qps_per_step"),
        (
            {"linearization": "sqp", "globalization": "trust-region", "damping": 0.5},
            "mpc.damping",
        ),
    ],
)
def test_bad_iteration_settings_name_the_field(overrides, field):
    with pytest.raises(SpecError) as err:
        load_spec("unicycle", **overrides)
    assert err.value.field == field


@pytest.mark.slow
def test_no_oscillation_to_jmax_on_the_papers_first_100_states(unicycle):
    mpc = IterativeMPC(_trust_region(unicycle))
    statuses = []
    for x in STATES[:100]:
        mpc.reset()
        statuses.append(mpc.step(x).status)
    assert StepStatus.MAX_ITERATIONS not in statuses
    assert statuses.count(StepStatus.CONVERGED) >= 85


@pytest.mark.parametrize(
    ("spec", "horizon"),
    [("unicycle", 8), (SPECS / "double_integrator.yaml", 6), (SPECS / "bicycle.yaml", 6)],
)
def test_trust_region_cftoc_is_dpp_with_the_analytic_size(spec, horizon):
    import cvxpy as cp

    loaded = load_spec(spec, horizon=horizon, linearization="sqp")
    cftoc = CFTOC(loaded.model, loaded.mpc)
    assert cftoc.problem.is_dpp() and cftoc.elastic is not None
    data, _, _ = cftoc.problem.get_problem_data(cp.OSQP)
    assert (data["n_var"], data["n_eq"], data["n_ineq"]) == cftoc.analytic_size()


def test_trust_region_steps_on_a_model_with_unbounded_inputs():
    """Every input gets trust-region rows, finite at ``ū ± Δ`` even with no box."""
    data, _ = read_spec(SPECS / "double_integrator.yaml")
    del data["system"]["input_bounds"]
    spec = load_spec(data, horizon=8, linearization="sqp")
    mpc = IterativeMPC(spec, "piqp")
    assert (
        mpc.cftoc.analytic_size()[2]
        > CFTOC(spec.model, spec.mpc.with_(linearization="previous-iterate")).analytic_size()[2]
    )
    traj = simulate(mpc, steps=5)
    assert traj.status == "completed" and traj.min_h >= 0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["bicycle.yaml", "double_integrator.yaml"])
def test_trust_region_closed_loops_of_other_systems_stay_safe(name):
    """Their plans ride the state box at the `low` tier: a rollout outside it by less than
    the solvers' own row tolerance is not an infeasible step."""
    spec = load_spec(SPECS / name, linearization="sqp")
    traj = simulate(IterativeMPC(spec))
    assert traj.status == "completed" and traj.min_h >= 0


def test_a_state_at_rest_inside_its_box_is_never_called_infeasible():
    """The 3-D double integrator at rest, which zero input keeps in its box: OSQP's plan
    rolls out 1e-5 outside the box (its accuracy), and no verdict overrides a step solved
    with the hard box (issue 19: it was called infeasible)."""

    from impc_framework import load_spec
    from impc_framework.control.controller import IterativeMPC
    from impc_framework.control.results import StepStatus

    spec = load_spec(ROOT / "examples/double_integrator_sphere.yaml")
    result = IterativeMPC(spec, "osqp").step(spec.initial_state)
    assert result.status is StepStatus.CONVERGED, result.message
    system = spec.model.system
    assert np.all(result.u >= system.u_lower) and np.all(result.u <= system.u_upper)
