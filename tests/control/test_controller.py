"""Algorithm 1: statuses, convergence policies, guesses, the fast path against the cvxpy path."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from impc_framework import ConvergenceConfig, IterativeMPC, StepStatus, solver_names
from impc_framework.config import ACCURACY_TIERS, MPCConfig
from impc_framework.control.controller import shift_guess
from impc_framework.data import data_path


def test_convergence_policies_differ_as_documented():
    paper = ConvergenceConfig("paper", abs=1e-4, rel=1e-2)
    reference = ConvergenceConfig("reference", abs=1e-4, rel=1e-2)
    # Relative change small, absolute change large: the paper's OR stops, the code's AND does not.
    assert paper.converged(delta=0.5, nominal=100.0, size=100)
    assert not reference.converged(delta=0.5, nominal=100.0, size=100)
    # RMS: ‖Δ‖/√size = 1e-4 exactly meets the reference test's absolute part.
    assert reference.converged(delta=1e-3, nominal=1.0, size=100)
    assert not reference.converged(delta=1.1e-3, nominal=1.0, size=100)
    assert paper.converged(delta=0.9e-4, nominal=1e-3, size=100)


def test_shift_guess_repeats_the_last_input():
    U = np.arange(6.0).reshape(3, 2)
    np.testing.assert_array_equal(shift_guess(U), [[2, 3], [4, 5], [4, 5]])


def test_first_step_converges_with_timings_per_iteration(unicycle):
    mpc = IterativeMPC(unicycle, record_iterates=True)
    result = mpc.step(unicycle.initial_state)
    assert result.status is StepStatus.CONVERGED
    system = unicycle.model.system
    assert np.all(result.u >= system.u_lower - 1e-6) and np.all(result.u <= system.u_upper + 1e-6)
    assert result.X.shape == (25, 4) and result.U.shape == (24, 2)
    assert result.omega.shape == (1, 2, 24)
    for name in ("linearize", "update", "solve", "solver", "total"):
        assert getattr(result.timings, name).shape == (result.iterations,)
    assert np.all(result.timings.total >= result.timings.solve)
    assert len(result.iterates) == result.iterations
    np.testing.assert_array_equal(result.iterates[-1], result.X)
    assert result.settings["eps_abs"] == ACCURACY_TIERS[MPCConfig.default("accuracy")]
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.iterations = 0  # type: ignore[misc]


def test_reset_forgets_the_previous_solution(unicycle):
    mpc = IterativeMPC(unicycle)
    first = mpc.step(unicycle.initial_state)
    mpc.step(unicycle.initial_state + [0.05, 0, 0, 0.2])
    mpc.reset()
    again = mpc.step(unicycle.initial_state)
    np.testing.assert_allclose(again.u, first.u, atol=1e-9)
    assert again.iterations == first.iterations


def test_next_step_is_warm_started_from_the_shifted_solution(unicycle):
    mpc = IterativeMPC(unicycle)
    result = mpc.step(unicycle.initial_state)
    x1 = unicycle.model.system.step(unicycle.initial_state, result.u)
    X_guess, U_guess = mpc.initial_guess(x1)
    np.testing.assert_array_equal(U_guess, shift_guess(result.U))
    np.testing.assert_allclose(X_guess, unicycle.model.system.rollout(x1, U_guess))


@pytest.mark.parametrize("policy", ["paper", "reference"])
def test_fast_path_agrees_with_the_cvxpy_path(unicycle, policy):
    spec = unicycle.with_mpc(convergence=ConvergenceConfig(policy, 1e-4, 1e-2, 1000))
    fast = IterativeMPC(spec).step(spec.initial_state)
    slow = IterativeMPC(spec.with_mpc(path="cvxpy")).step(spec.initial_state)
    assert fast.status is slow.status is StepStatus.CONVERGED
    # Same solver, same tolerance (1e-3): the iterates agree to that accuracy.
    np.testing.assert_allclose(fast.u, slow.u, atol=5e-3)
    np.testing.assert_allclose(fast.X, slow.X, atol=1e-2)
    assert abs(fast.iterations - slow.iterations) <= 3


@pytest.mark.parametrize(
    ("linearization", "says"),
    [("previous-iterate", "infeasible"), ("sqp", "leaves the state box")],
)
def test_a_state_that_must_leave_the_box_is_infeasible(unicycle, linearization, says):
    # The hard box: the solver's claim, named; the elastic box: the plan's rollout, measured.
    spec = unicycle.with_mpc(linearization=linearization)
    result = IterativeMPC(spec).step(np.array([9.99, 0.0, 0.0, 9.9]))
    assert result.status is StepStatus.INFEASIBLE
    assert not result.status.applied
    assert np.all(np.isnan(result.u))
    assert says in result.message
    if linearization == "previous-iterate":
        assert unicycle.solver in result.message


def test_iteration_limit_is_reported(paper):
    # Eq. (16b): the trust region may stop earlier, when a QP predicts too little decrease.
    spec = paper.with_mpc(convergence=ConvergenceConfig("reference", 1e-9, 1e-9, 3))
    result = IterativeMPC(spec).step(spec.initial_state)
    assert result.status is StepStatus.MAX_ITERATIONS
    assert result.iterations == 3 and result.status.applied


def test_damping_moves_part_way(paper):
    spec = paper.with_mpc(damping=0.5, convergence=ConvergenceConfig("paper", 1e-4, 1e-2, 1))
    mpc = IterativeMPC(spec)
    X_bar, U_bar = mpc.initial_guess(spec.initial_state)
    damped = mpc.step(spec.initial_state)
    full = IterativeMPC(spec.with_mpc(damping=1.0)).step(spec.initial_state)
    np.testing.assert_allclose(damped.U, U_bar + 0.5 * (full.U - U_bar), atol=1e-9)


def test_state_of_wrong_shape_is_a_clear_error(unicycle):
    from impc_framework import SpecError

    with pytest.raises(SpecError, match="4 finite numbers"):
        IterativeMPC(unicycle).step(np.array([1.0, np.nan, 0, 0]))


class _ThirdPartySolver:
    """A persistent solver of a plugin not built on the shipped checks: it raises its own error."""

    def update(self, **_):
        pass

    def solve(self):
        raise RuntimeError("license expired")


class _ThirdPartyPlugin:
    name, cvxpy_name, install_hint = "acme", "ACME", "pip install acme"
    supports_warm_start = supports_update = True

    def available(self):
        return True

    def version(self):
        return "1.0"

    def settings(self, accuracy, overrides=None):
        from impc_framework.solvers import SolverSettings

        return SolverSettings("acme", accuracy, dict(overrides or {}))

    def cvxpy_options(self, settings):
        return {}

    def setup(self, qp, settings):
        return _ThirdPartySolver()


def test_a_plugin_that_raises_its_own_error_makes_a_solver_error_step(unicycle):
    """Whatever a plugin raises ends the step as ``solver_error`` naming the solver and the
    error; the input is never applied (issue: non-finite or failing QPs never escape step())."""
    result = IterativeMPC(unicycle, _ThirdPartyPlugin()).step(unicycle.initial_state)
    assert result.status is StepStatus.SOLVER_ERROR
    assert np.isnan(result.u).all()
    assert "acme raised RuntimeError: license expired" in result.message


@pytest.mark.parametrize("name", solver_names())
def test_reset_takes_the_step_a_new_controller_takes(unicycle, name):
    """A reset keeps the solver's structures (PIQP's) but nothing of its solves: the next
    step equals a new controller's exactly, also after a step whose solver was set up on
    another QP."""
    states = np.loadtxt(data_path("initial_states_1000.csv"), delimiter=",", skiprows=1)[:6]
    used = IterativeMPC(unicycle, name)
    used.step(unicycle.initial_state)
    for x in states:
        used.reset()
        again, fresh = used.step(x), IterativeMPC(unicycle, name).step(x)
        assert again.status is fresh.status and again.iterations == fresh.iterations
        np.testing.assert_array_equal(again.U, fresh.U)
