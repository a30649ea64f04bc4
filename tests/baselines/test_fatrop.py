"""The FATROP NMPC baseline: the stage-wise NLP is the IPOPT one, and both answer alike."""

from __future__ import annotations

import json
import sqlite3

import casadi as ca
import numpy as np
import pytest
from typer.testing import CliRunner

from impc_framework.baselines.fatrop import FATROP_DEFAULTS
from impc_framework.baselines.nmpc import NMPC, VARIANTS
from impc_framework.baselines.stagewise import lifted_states
from impc_framework.bench import Grid, StateSet, load_trials, run_sweep
from impc_framework.bench.store import TrialStore
from impc_framework.cli import app
from impc_framework.closedloop.factory import make_controller
from impc_framework.closedloop.loop import simulate
from impc_framework.control.controller import StepStatus
from impc_framework.data import data_path
from impc_framework.errors import SpecError
from impc_framework.model.spec import load_spec
from tests.baselines.test_nmpc import POINT_MASS
from tests.scripts import ROOT

PAPER_STATES = np.loadtxt(data_path("initial_states_1000.csv"), delimiter=",", skiprows=1)

# Relative degree 3 (jerk input), so m_cbf = 3 needs two lifted states per barrier; one barrier
# of every type the spec knows.
JERK = {
    "name": "jerk",
    "system": {
        "states": ["px", "py", "vx", "vy", "ax", "ay"],
        "inputs": ["jx", "jy"],
        "integrator": "euler",
        "dynamics": {"px": "vx", "py": "vy", "vx": "ax", "vy": "ay", "ax": "jx", "ay": "jy"},
        "state_bounds": {"lower": [-6, -6, -3, -3, -3, -3], "upper": [6, 6, 3, 3, 3, 3]},
        "input_bounds": {"lower": [-5, -5], "upper": [5, 5]},
    },
    "barriers": [
        {"type": "circle", "center": [0, 0.1], "radius": 0.8, "position": ["px", "py"]},
        {
            "type": "ellipse",
            "center": [1.5, -1.0],
            "semi_axes": [0.6, 0.3],
            "angle": 0.4,
            "position": ["px", "py"],
        },
        {"type": "halfspace", "normal": [0, -1], "offset": -2.5, "position": ["px", "py"]},
        {"type": "expression", "h": "(px - 1)^2 + (py - 1.5)^2 - 0.25"},
    ],
    "mpc": {
        "horizon": 7,
        "mcbf": 3,
        "gamma": 0.5,
        "Q": 10,
        "R": 1,
        "S": 1000,
        "target": [3, 0, 0, 0, 0, 0],
    },
    "simulation": {"initial_state": [-3, 0, 1, 0, 0, 0], "steps": 40},
}


@pytest.fixture(scope="module")
def spec():
    return load_spec("unicycle")


def _random_point(controller: NMPC, rng: np.random.Generator, consistent: bool):
    """A random ``x(t)``, ``w = [x_1..x_N, U, ω]`` and its ``X``; ``X`` rolled out if asked."""
    system, N = controller.model.system, controller.config.horizon
    x = rng.uniform(-2.0, 2.0, system.n)
    U = rng.uniform(system.u_lower, system.u_upper, (N, system.q))
    X = system.rollout(x, U) if consistent else rng.uniform(-2.0, 2.0, (N + 1, system.n))
    X[0] = x
    omega = rng.normal(1.0, 2.0, controller._n_w)
    return x, controller._pack(X, U, omega), X


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(
    ("source", "mcbf"), [("unicycle", 1), ("unicycle", 2), (JERK, 0), (JERK, 2), (JERK, 3)]
)
def test_stagewise_rows_equal_the_original_rows_on_random_points(source, mcbf, variant):
    controller = NMPC(load_spec(source, mcbf=mcbf), variant=variant, nlp_solver="fatrop")
    stage = controller.stagewise
    n_dyn = controller.config.horizon * controller.model.system.n
    stage_g = ca.Function("g", [stage.nlp["x"], stage.nlp["p"]], [stage.nlp["g"]])
    stage_f = ca.Function("f", [stage.nlp["x"], stage.nlp["p"]], [stage.nlp["f"]])
    np.testing.assert_array_equal(stage.lbv[stage.original_index], controller._lbx)
    np.testing.assert_array_equal(stage.ubv[stage.original_index], controller._ubx)
    np.testing.assert_array_equal(stage.lbg[stage.cbf_rows], controller._lbg[n_dyn:])
    np.testing.assert_array_equal(stage.ubg[stage.cbf_rows], controller._ubg[n_dyn:])
    assert not np.any(np.asarray(stage.equality)[stage.cbf_rows])
    rng = np.random.default_rng(7)
    for consistent in (True, False, True, False):
        x, w, X = _random_point(controller, rng, consistent)
        P = np.concatenate([x, [0.0], controller.model.world.defaults])
        v = stage.to_stagewise(x, w, lifted_states(controller.barriers, X, mcbf))
        np.testing.assert_array_equal(stage.to_original(v), w)
        original = np.asarray(controller._constraints(w, P)).ravel()
        rows = np.asarray(stage_g(v, P)).ravel()
        # The dynamics rows are the same expressions; the cost too, on any point.
        np.testing.assert_allclose(rows[stage.dynamics_rows], original[:n_dyn], atol=1e-12)
        np.testing.assert_allclose(float(stage_f(v, P)), float(controller._cost(w, P)), rtol=1e-12)
        other = np.setdiff1d(np.arange(rows.size), np.r_[stage.dynamics_rows, stage.cbf_rows])
        if consistent:
            # x_{k+1} = f(x_k, u_k) holds: the substituted DHOCBF rows are the original ones,
            # and the lifted states and x_0 satisfy their equalities.
            np.testing.assert_allclose(rows[stage.cbf_rows], original[n_dyn:], atol=1e-9)
            np.testing.assert_allclose(rows[other], 0.0, atol=1e-12)
        elif stage.cbf_rows.size:
            assert not np.allclose(rows[stage.cbf_rows], original[n_dyn:])


def test_fatrop_finds_the_stage_structure(spec):
    controller = NMPC(spec, nlp_solver="fatrop")
    controller.step(spec.initial_state)
    stats = controller._solver.stats()
    N, n, q = spec.mpc.horizon, spec.model.system.n, spec.model.system.q
    assert stats["N"] == N
    # One lifted state (h(x_{k−1})) for the one barrier at m_cbf = 2.
    assert list(stats["nx"]) == [n + 1] * (N + 1)
    # u_0, ω_{0,1}; then u_k, ω_{k,1}, ω_{k−1,2}; no control at x_N.
    assert list(stats["nu"]) == [q + 1] + [q + 2] * (N - 1) + [0]
    assert [size for size, _ in controller.stagewise.stage_sizes] == [n + 1] * (N + 1)


def test_fatrop_and_ipopt_agree_on_the_paper_states():
    spec = load_spec("unicycle", horizon=24, mcbf=2, gamma=0.4)
    ipopt, fatrop = NMPC(spec), NMPC(spec, nlp_solver="fatrop")
    same_point, other_optimum, status_differs = [], [], []
    for index, x in enumerate(PAPER_STATES[:50]):
        ipopt.reset()
        fatrop.reset()
        a, b = ipopt.step(x), fatrop.step(x)
        if a.status is not b.status:
            status_differs.append(index)
            continue
        if not a.status.applied:
            continue
        cost_a, cost_b = ipopt.objective(a), fatrop.objective(b)
        if abs(cost_a - cost_b) <= 1e-6 * max(1.0, abs(cost_a)):
            same_point.append(index)
            np.testing.assert_allclose(b.u, a.u, atol=1e-6, err_msg=f"state {index}")
        else:
            other_optimum.append(index)
    print(
        f"\n50 paper states: same point {len(same_point)}, another local optimum "
        f"{other_optimum}, status differs {status_differs}"
    )
    assert len(same_point) >= 40
    assert len(other_optimum) + len(status_differs) <= 5


def test_fatrop_follows_ipopt_with_every_barrier_type_at_m_cbf_3():
    # Along IPOPT's closed loop of the jerk system (the circle's rows active from step 13 on),
    # every state solved afresh by both: the same plan.
    spec = load_spec(JERK)
    ipopt, fatrop = NMPC(spec), NMPC(spec, nlp_solver="fatrop")
    traj = simulate(ipopt, steps=30)
    assert traj.status == "completed"
    active = 0
    for x in traj.states[:-1]:
        ipopt.reset()
        fatrop.reset()
        a, b = ipopt.step(x), fatrop.step(x)
        assert a.status is b.status is StepStatus.CONVERGED, b.message
        np.testing.assert_allclose(b.u, a.u, atol=1e-6)
        np.testing.assert_allclose(fatrop.objective(b), ipopt.objective(a), rtol=1e-9)
        active += bool(np.nanmax(np.abs(a.omega - spec.mpc.omega_ref)) > 1e-3)
    assert active >= 5


@pytest.mark.slow
def test_point_mass_closed_loop_with_fatrop_is_ipopts():
    spec = load_spec(POINT_MASS)
    ipopt, fatrop = simulate(NMPC(spec)), simulate(NMPC(spec, nlp_solver="fatrop"))
    assert fatrop.status == ipopt.status == "completed"
    np.testing.assert_allclose(fatrop.states, ipopt.states, atol=1e-6)
    assert fatrop.min_h >= 0.0


@pytest.mark.parametrize("x0", [[9.99, 0.0, 0.0, 10.0], [-9.5, 3.0, np.pi, 9.0]])
def test_start_that_must_leave_the_box_is_infeasible(spec, x0):
    result = NMPC(spec, nlp_solver="fatrop").step(np.array(x0))
    assert result.status is StepStatus.INFEASIBLE
    assert result.qp_status == "LocalInfeasibility"
    assert result.solver == "fatrop" and "fatrop" in result.message
    assert np.all(np.isnan(result.u))


def test_max_iterations_applies_only_a_point_within_the_tolerance(spec):
    # Three FATROP iterations from the rollout leave the dynamics violated by ~5e-4.
    strict = NMPC(spec, nlp_solver="fatrop", fatrop_options={"fatrop.max_iter": 3})
    result = strict.step(spec.initial_state)
    assert result.qp_status == "MaxIterExceeded"
    assert result.status is StepStatus.SOLVER_ERROR
    assert "violates the constraints" in result.message and np.all(np.isnan(result.u))
    loose = NMPC(
        spec,
        nlp_solver="fatrop",
        fatrop_options={"fatrop.max_iter": 3, "fatrop.constr_viol_tol": 1e-2},
    )
    result = loose.step(spec.initial_state)
    assert result.status is StepStatus.MAX_ITERATIONS and np.all(np.isfinite(result.u))


def test_step_result_records_fatrop(spec):
    controller = make_controller(spec, "nmpc-fatrop")
    result = controller.step(spec.initial_state)
    assert result.solver == "fatrop" and result.qp_status == "Success"
    assert result.status is StepStatus.CONVERGED and result.iterations > 0
    assert np.isfinite(result.timings.solver[0]) and result.timings.solver[0] > 0
    assert result.settings["fatrop.tol"] == FATROP_DEFAULTS["fatrop.tol"]
    assert result.settings["structure_detection"] == "auto"
    assert not any(key.startswith("jit") for key in result.settings)
    described = controller.describe()
    assert (described["nlp_solver"], described["jit"]) == ("fatrop", False)
    assert make_controller(spec, "nmpc-ipopt").solver_name == "ipopt"


@pytest.mark.slow
def test_jit_is_compiled_at_build_and_gives_the_same_answer(spec, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    plain, compiled = NMPC(spec, nlp_solver="fatrop"), NMPC(spec, nlp_solver="fatrop", jit=True)
    # The generated C and the libraries go to the temporary directory, not the working one.
    assert list(tmp_path.iterdir()) == []
    assert compiled.settings["jit"] is True and compiled.describe()["jit"] is True
    assert compiled.solver_build_time_s > plain.solver_build_time_s
    assert compiled.compile_time_s >= compiled.solver_build_time_s
    for x in PAPER_STATES[:5]:
        plain.reset()
        compiled.reset()
        np.testing.assert_allclose(compiled.step(x).u, plain.step(x).u, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"nlp_solver": "snopt"}, "nmpc.nlp_solver"),
        (
            {"nlp_solver": "fatrop", "fatrop_options": {"fatrop.no_such_option": 1}},
            "nmpc.fatrop_options",
        ),
        ({"nlp_solver": "fatrop", "ipopt_options": {"ipopt.tol": 1e-6}}, "nmpc.ipopt_options"),
        ({"fatrop_options": {"fatrop.tol": 1e-6}}, "nmpc.fatrop_options"),
    ],
)
def test_bad_fatrop_options_name_the_field(spec, kwargs, field):
    with pytest.raises(SpecError) as info:
        NMPC(spec, **kwargs)
    assert info.value.field == field


@pytest.mark.slow
def test_paper_closed_loop_with_fatrop_is_safe_and_matches_ipopt(tmp_path):
    out = tmp_path / "fatrop.json"
    args = ["simulate", "unicycle", "--method", "nmpc", "--nlp-solver", "fatrop"]
    args += ["--horizon", "24", "--mcbf", "2", "--gamma", "0.4", "--gamma", "0.4"]
    result = CliRunner().invoke(app, [*args, "--json", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads(out.read_text())
    assert (summary["method"], summary["solver"], summary["status"]) == (
        "nmpc",
        "fatrop",
        "completed",
    )
    assert summary["min_h"] >= 0.0
    assert summary["final_distance"] <= 0.3
    spec = load_spec("unicycle", horizon=24, mcbf=2, gamma=0.4)
    ipopt, fatrop = simulate(NMPC(spec)), simulate(NMPC(spec, nlp_solver="fatrop"))
    assert fatrop.states.shape == ipopt.states.shape
    np.testing.assert_allclose(fatrop.states, ipopt.states, atol=1e-6)
    assert fatrop.min_h >= 0.0


def test_cli_rejects_nlp_solver_for_impc():
    result = CliRunner().invoke(app, ["simulate", "unicycle", "--nlp-solver", "fatrop"])
    assert result.exit_code == 2


def test_bench_records_the_nlp_solver_and_the_variant(tmp_path):
    spec = load_spec("unicycle")
    store = tmp_path / "bench.sqlite"
    grid = Grid(
        methods=("impc", "nmpc", "nmpc-ipopt", "nmpc-fatrop"),
        solvers=("osqp",),
        horizons=(4,),
        mcbfs=(2,),
        gammas=(0.4,),
    )
    configs = grid.configs(spec)
    assert [(c.method, c.solver, c.variant) for c in configs] == [
        ("impc", "osqp", "sqp"),
        ("nmpc", "ipopt", "clean"),
        ("nmpc", "fatrop", "clean"),
    ]
    run_sweep(
        "unicycle", grid, StateSet.sample(spec.model, 3, 0), store=store, workers=1, progress=False
    )
    trials = load_trials(store)
    by_solver = {
        solver: set(zip(rows.nlp_solver, rows.variant, strict=True))
        for solver, rows in trials.groupby("solver")
    }
    assert by_solver == {
        "osqp": {(None, "sqp")},
        "ipopt": {("ipopt", "clean")},
        "fatrop": {("fatrop", "clean")},
    }
    assert set(trials.loc[trials.solver == "fatrop", "status"]) <= {"converged", "infeasible"}
    fatrop_ids = trials.loc[trials.solver == "fatrop", "config_id"]
    assert all(cid.startswith("nmpc-fatrop/N4/") for cid in fatrop_ids)


_FIRST_RELEASE_TABLES = """
CREATE TABLE runs (
    run_id INTEGER PRIMARY KEY AUTOINCREMENT,
    started_at TEXT NOT NULL, finished_at TEXT, status TEXT NOT NULL,
    spec TEXT NOT NULL, spec_document TEXT NOT NULL, settings TEXT NOT NULL,
    versions TEXT NOT NULL, machine TEXT NOT NULL,
    planned INTEGER, inserted INTEGER, wall_time_s REAL
);
CREATE TABLE configs (
    config_id TEXT PRIMARY KEY, spec TEXT NOT NULL, spec_hash TEXT NOT NULL,
    method TEXT NOT NULL, solver TEXT NOT NULL, horizon INTEGER NOT NULL, mcbf INTEGER NOT NULL,
    gamma REAL NOT NULL, policy TEXT NOT NULL, accuracy TEXT NOT NULL, resolved TEXT NOT NULL
);
CREATE TABLE states (state_index INTEGER PRIMARY KEY, x0 TEXT NOT NULL, source TEXT NOT NULL);
CREATE TABLE compiles (
    run_id INTEGER NOT NULL, config_id TEXT NOT NULL, worker TEXT NOT NULL,
    compile_time_s REAL NOT NULL, created_at TEXT NOT NULL
);
"""


def test_stores_without_the_new_columns_stay_readable(tmp_path):
    store = tmp_path / "old.sqlite"
    conn = sqlite3.connect(store)
    # The store as the first release wrote it, with one iMPC and one NMPC trial.
    conn.executescript(_FIRST_RELEASE_TABLES)
    conn.execute(
        "CREATE TABLE trials (config_id TEXT NOT NULL, state_index INTEGER NOT NULL, "
        "run_id INTEGER NOT NULL, spec TEXT NOT NULL, method TEXT NOT NULL, solver TEXT NOT "
        "NULL, horizon INTEGER NOT NULL, mcbf INTEGER NOT NULL, gamma REAL NOT NULL, policy "
        "TEXT NOT NULL, accuracy TEXT NOT NULL, status TEXT NOT NULL, qp_status TEXT, "
        "iterations INTEGER NOT NULL, qp_iterations INTEGER, time_s REAL, solver_time_s REAL, "
        "x0 TEXT NOT NULL, u0 TEXT, h_min REAL, seed INTEGER, message TEXT, worker TEXT, "
        "created_at TEXT NOT NULL, UNIQUE (config_id, state_index))"
    )
    row = "(?, 0, 1, 's', ?, ?, 4, 2, 0.4, ?, ?, 'converged', '', 1, 1, 0.1, 0.1, '[0]', "
    row += "'[0]', 1.0, 0, '', 'w', 't')"
    conn.execute(f"INSERT INTO trials VALUES {row}", ("a", "impc", "osqp", "paper", "low"))
    conn.execute(f"INSERT INTO trials VALUES {row}", ("b", "nmpc", "ipopt", "-", "-"))
    conn.commit()
    conn.close()
    before = load_trials(store)
    assert list(before.nlp_solver) == [None, "ipopt"]
    assert list(before.variant) == [None, None]
    TrialStore(store).close()  # the writer adds the columns in place
    after = load_trials(store)
    assert list(after.nlp_solver) == [None, "ipopt"]
    assert list(after.variant) == [None, None]


def test_a_step_fatrop_stops_on_is_ipopts_and_named_fallback():
    """The slalom's t = 1: FATROP stops on a tiny step (no answer); IPOPT solves the same NLP
    from the same guess, the step is ``fallback`` (applied, counted in the summary), and its
    timings hold both solves."""

    from impc_framework.closedloop.summary import summarize_run

    spec = load_spec(ROOT / "examples/double_integrator_slalom.yaml")
    traj = simulate(NMPC(spec, nlp_solver="fatrop"), steps=2)
    first, second = traj.results
    assert first.status is StepStatus.CONVERGED
    assert second.status is StepStatus.FALLBACK and second.status.applied
    assert second.qp_status.startswith("StopAtTinyStep; ipopt ") and "fallback" in second.message
    assert second.solver == "fatrop" and second.timings.total.shape == (2,)
    summary = summarize_run(spec, traj)
    assert summary.status == "completed" and summary.fallback_steps == (1,)
    assert any(line.startswith("FALLBACK: 1 step(s)") for line in summary.problems)
