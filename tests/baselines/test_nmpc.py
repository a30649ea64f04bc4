"""Tests for the NMPC-DHOCBF baseline (CasADi + IPOPT), built from the same spec as iMPC."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from impc_framework.baselines.nmpc import INITIAL_GUESSES, NMPC, VARIANTS, cbf_steps
from impc_framework.cli import app
from impc_framework.closedloop.factory import make_controller
from impc_framework.closedloop.loop import simulate
from impc_framework.control.controller import IterativeMPC, StepStatus, shift_guess
from impc_framework.errors import SpecError
from impc_framework.model.spec import load_spec

# Both positions would leave |x| ≤ 10 after one step whatever the input: x_1 = x + Δt v cos θ.
LEAVES_BOX = ([9.99, 0.0, 0.0, 10.0], [-9.5, 3.0, np.pi, 9.0])

# A planar double integrator (forward Euler) with one disc: relative degree 2.
POINT_MASS = {
    "name": "point_mass",
    "system": {
        "states": ["px", "py", "vx", "vy"],
        "inputs": ["ax", "ay"],
        "integrator": "euler",
        "dynamics": {"px": "vx", "py": "vy", "vx": "ax", "vy": "ay"},
        "state_bounds": {"lower": [-6, -6, -2, -2], "upper": [6, 6, 2, 2]},
        "input_bounds": {"lower": [-2, -2], "upper": [2, 2]},
    },
    "barriers": [
        {
            "type": "circle",
            "name": "disc",
            "center": [0, 0.1],
            "radius": 0.8,
            "position": ["px", "py"],
        }
    ],
    "mpc": {
        "horizon": 12,
        "mcbf": 2,
        "gamma": 0.3,
        "Q": 10,
        "R": 1,
        "S": 1000,
        "target": [3, 0, 0, 0],
    },
    "simulation": {"initial_state": [-3, 0, 1, 0], "steps": 60},
}


@pytest.fixture(scope="module")
def spec():
    return load_spec("unicycle")


def relaxed_rows(spec, X: np.ndarray, omega: np.ndarray, variant: str) -> list[np.ndarray]:
    """``ψ_{i−1}(x_{k+1}) − ω_{k,i}(1−γ_i)ψ_{i−1}(x_k)`` from the plant's ``h`` (numpy, Eq. (8))."""
    cfg, N = spec.mpc, spec.mpc.horizon
    rows = []
    for b, barrier in enumerate(spec.model.barriers):
        psi = barrier.values(X)
        for i in range(1, cfg.mcbf + 1):
            rho = 1.0 - cfg.gamma[i - 1]
            ks = np.array(cbf_steps(variant, N, i))
            rows.append(psi[ks + 1] - omega[b, i - 1, : ks.size] * rho * psi[ks])
            psi = psi[1:] - rho * psi[:-1]
    return rows


def test_paper_closed_loop_from_the_cli_is_safe_and_reaches_the_target(tmp_path):
    out = tmp_path / "nmpc.json"
    result = CliRunner().invoke(
        app,
        [
            "simulate",
            "unicycle",
            "--method",
            "nmpc",
            "--horizon",
            "24",
            "--mcbf",
            "2",
            "--gamma",
            "0.4",
            "--gamma",
            "0.4",
            "--json",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(out.read_text())
    assert (summary["method"], summary["solver"], summary["status"]) == (
        "nmpc",
        "ipopt",
        "completed",
    )
    assert summary["config"]["distance_states"] == ["x", "y"]
    assert summary["min_h"] >= 0.0
    assert summary["final_distance"] <= 0.3


@pytest.mark.parametrize("variant", VARIANTS)
def test_solution_satisfies_eq8_on_the_true_model(spec, variant):
    controller = NMPC(spec, variant=variant)
    result = controller.step(spec.initial_state)
    assert result.status is StepStatus.CONVERGED, result.message
    system, N = spec.model.system, spec.mpc.horizon
    X, U = result.X, result.U
    assert X.shape == (N + 1, system.n) and U.shape == (N, system.q)
    np.testing.assert_allclose(X[0], spec.initial_state)
    rolled = np.array([system.step(X[k], U[k]) for k in range(N)])
    np.testing.assert_allclose(X[1:], rolled, atol=1e-7)
    boxed = X[1:] if variant == "clean" else X[1:N]
    assert np.all(boxed >= system.x_lower - 1e-7) and np.all(boxed <= system.x_upper + 1e-7)
    assert np.all(U >= system.u_lower - 1e-7) and np.all(U <= system.u_upper + 1e-7)
    for rows in relaxed_rows(spec, X, result.omega, variant):
        assert rows.min() >= -1e-6
    np.testing.assert_allclose(result.u, U[0])


def test_slack_layout_follows_the_variant(spec):
    N = spec.mpc.horizon
    present = {
        v: (~np.isnan(NMPC(spec, variant=v).step(spec.initial_state).omega)).sum(axis=2)
        for v in VARIANTS
    }
    # clean: order i on k = 0..N−i; paper: both orders on k = 0..N−2.
    np.testing.assert_array_equal(present["clean"], [[N, N - 1]])
    np.testing.assert_array_equal(present["paper"], [[N - 1, N - 1]])


@pytest.mark.parametrize("x0", [[5.0, 0.0, np.pi, 0.5], [3.5, 0.5, 0.0, 0.0]])
def test_agrees_with_dynamically_consistent_impc_far_from_the_obstacle(x0):
    # Far from the obstacle no DHOCBF row is active, so both solve the same problem; iMPC's
    # fixed point is NMPC's KKT point only with the consistent (sqp) linearization.
    x0 = np.array(x0)
    nmpc = NMPC(load_spec("unicycle")).step(x0)
    impc = IterativeMPC(
        load_spec(
            "unicycle",
            linearization="sqp",
            damping=0.5,
            accuracy="high",  # interior point at mid stops 2e-4 inside an active bound
            convergence={"policy": "reference", "abs": 1e-7, "rel": 1e-5},
        )
    ).step(x0)
    assert nmpc.status is StepStatus.CONVERGED, nmpc.message
    assert impc.status is StepStatus.CONVERGED, impc.message
    np.testing.assert_allclose(nmpc.omega[~np.isnan(nmpc.omega)], 1.0, atol=1e-6)
    np.testing.assert_allclose(impc.u, nmpc.u, atol=1e-4)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("guess", INITIAL_GUESSES)
@pytest.mark.parametrize("x0", LEAVES_BOX)
def test_start_that_must_leave_the_box_is_infeasible(spec, variant, guess, x0):
    result = NMPC(spec, variant=variant, initial_guess=guess).step(np.array(x0))
    assert result.status is StepStatus.INFEASIBLE
    assert result.qp_status in ("Infeasible_Problem_Detected", "Restoration_Failed")
    assert result.solver == "ipopt" and "ipopt" in result.message
    assert np.all(np.isnan(result.u))


def test_paper_variant_leaves_x_N_unboxed():
    # N = 2 from x = 8.5 at v = 9.9: x_1 fits in the box, x_2 cannot.
    spec = load_spec("unicycle", horizon=2)
    x0 = np.array([8.5, 0.0, 0.0, 9.9])
    assert NMPC(spec, variant="clean").step(x0).status is StepStatus.INFEASIBLE
    paper = NMPC(spec, variant="paper").step(x0)
    assert paper.status is StepStatus.CONVERGED
    assert paper.X[2, 0] > spec.model.system.x_upper[0]


def test_simulate_stops_on_an_infeasible_nmpc_step(spec):
    traj = simulate(NMPC(spec), x0=np.array(LEAVES_BOX[0]), steps=3)
    assert traj.status == "infeasible"
    assert traj.infeasible_steps == [0]
    assert traj.states.shape == (1, 4)


def test_max_iterations_applies_only_a_feasible_iterate(spec):
    # The Ū = 0 rollout is feasible, so one IPOPT iteration leaves a feasible, unproven point.
    capped = NMPC(spec, ipopt_options={"ipopt.max_iter": 1})
    result = capped.step(spec.initial_state)
    assert result.qp_status == "Maximum_Iterations_Exceeded"
    assert result.status is StepStatus.MAX_ITERATIONS and result.status.applied
    assert np.all(np.isfinite(result.u))
    # Zeros violate the dynamics; a capped run from there must not be applied.
    capped_zeros = NMPC(spec, initial_guess="zeros", ipopt_options={"ipopt.max_iter": 2})
    result = capped_zeros.step(spec.initial_state)
    assert result.qp_status == "Maximum_Iterations_Exceeded"
    assert result.status is StepStatus.SOLVER_ERROR
    assert "violates the constraints" in result.message
    assert np.all(np.isnan(result.u))


def test_other_ipopt_failures_are_solver_errors(spec):
    result = NMPC(spec, ipopt_options={"ipopt.max_cpu_time": 1e-9}).step(spec.initial_state)
    assert result.status is StepStatus.SOLVER_ERROR
    assert result.qp_status == "Maximum_CpuTime_Exceeded"
    assert np.all(np.isnan(result.u))


def test_rollout_guess_shifts_the_previous_solution_and_reset_forgets_it(spec):
    controller = NMPC(spec)
    system, N = spec.model.system, spec.mpc.horizon
    x = spec.initial_state
    first = controller.initial_guess(x)
    np.testing.assert_allclose(
        first,
        controller._pack(
            system.rollout(x, np.zeros((N, 2))),
            np.zeros((N, 2)),
            np.full(controller._n_w, spec.mpc.omega_ref),
        ),
    )
    result = controller.step(x)
    x_next = system.step(x, result.u)
    U = shift_guess(result.U)
    guess = controller.initial_guess(x_next)
    np.testing.assert_allclose(guess[: N * system.n], system.rollout(x_next, U)[1:].ravel())
    np.testing.assert_allclose(guess[N * system.n : N * (system.n + system.q)], U.ravel())
    slacks = guess[N * (system.n + system.q) :]
    for i, sl in enumerate(controller.slack[0]):
        present = result.omega[0, i, : sl.stop - sl.start]
        np.testing.assert_allclose(slacks[sl], np.append(present[1:], present[-1]))
    controller.reset()
    np.testing.assert_allclose(controller.initial_guess(x), first)


def test_zeros_guess_is_always_zero(spec):
    controller = NMPC(spec, initial_guess="zeros")
    controller.step(spec.initial_state)
    assert not np.any(controller.initial_guess(spec.initial_state))


def test_step_result_records_ipopt(spec):
    result = make_controller(spec, "nmpc").step(spec.initial_state)
    assert result.solver == "ipopt" and result.qp_status == "Solve_Succeeded"
    assert result.iterations == int(result.qp_iterations[0]) > 0
    assert result.omega.shape == (1, 2, spec.mpc.horizon)
    for name in ("linearize", "update", "solve", "solver", "total"):
        assert getattr(result.timings, name).shape == (1,)
    assert np.isfinite(result.timings.solver[0]) and result.timings.linearize[0] == 0.0
    assert result.settings["ipopt.print_level"] == 0
    assert result.settings["ipopt.tol"] == 1e-8
    assert result.errors.size == 0


def test_builds_from_any_spec():
    spec = load_spec(POINT_MASS)
    traj = simulate(NMPC(spec))
    assert traj.status == "completed", traj.results[-1].message
    assert traj.min_h >= 0.0
    assert traj.distance(spec.mpc.target, (0, 1)) < 0.5
    no_cbf = NMPC(load_spec(POINT_MASS, mcbf=0)).step(spec.initial_state)
    assert no_cbf.status is StepStatus.CONVERGED and no_cbf.omega.shape == (0, 0, 12)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"variant": "yalmip"}, "nmpc.variant"),
        ({"initial_guess": "random"}, "nmpc.initial_guess"),
        ({"ipopt_options": {"ipopt.no_such_option": 1}}, "nmpc.ipopt_options"),
        ({"ipopt_options": {"ipopt.linear_solver": "no-such-solver"}}, "nmpc.ipopt_options"),
        ({"solver_options": {}}, "nmpc"),
    ],
)
def test_bad_options_name_the_field(spec, kwargs, field):
    with pytest.raises(SpecError) as info:
        NMPC(spec, **kwargs)
    assert info.value.field == field


def test_cli_rejects_nmpc_options_for_impc():
    result = CliRunner().invoke(app, ["simulate", "unicycle", "--variant", "paper"])
    assert result.exit_code == 2
