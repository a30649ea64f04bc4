"""Closed loops on the true nonlinear plant: safety measured there, failures reported."""

from __future__ import annotations

import numpy as np
import pytest

from impc_framework import IterativeMPC, load_spec, simulate
from tests.conftest import SPECS


@pytest.mark.slow
@pytest.mark.parametrize(
    ("mcbf", "gamma", "policy"),
    [(2, 0.4, "paper"), (2, 0.6, "paper"), (1, 0.4, "paper"), (2, 0.4, "reference")],
)
def test_paper_closed_loop_is_safe_and_reaches_the_target(mcbf, gamma, policy):
    spec = load_spec("unicycle", mcbf=mcbf, gamma=gamma, convergence={"policy": policy})
    traj = simulate(IterativeMPC(spec), steps=45)
    assert traj.status == "completed" and not traj.infeasible_steps
    assert traj.min_h >= 0
    assert traj.distance(spec.mpc.target, (0, 1)) < 0.3
    # Safety is read off the plant: h recomputed from the states themselves.
    np.testing.assert_allclose(traj.h[:, 0], np.sum(traj.states[:, :2] ** 2, axis=1) - 1)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["bicycle.yaml", "double_integrator.yaml"])
def test_unseen_systems_from_yaml_alone_stay_safe(name):
    spec = load_spec(SPECS / name)
    traj = simulate(IterativeMPC(spec))
    assert traj.status == "completed"
    assert traj.min_h >= 0
    assert traj.distance(spec.mpc.target, spec.mpc.distance_states) < 0.3


def test_an_infeasible_step_ends_the_run_and_applies_nothing(unicycle):
    traj = simulate(IterativeMPC(unicycle), x0=np.array([9.99, 0.0, 0.0, 9.9]), steps=5)
    assert traj.status == "infeasible"
    assert traj.infeasible_steps == [0]
    assert traj.states.shape == (1, 4) and traj.inputs.shape == (0, 2)


def test_trajectory_shapes(unicycle):
    traj = simulate(IterativeMPC(unicycle), steps=3)
    assert traj.states.shape == (4, 4) and traj.inputs.shape == (3, 2) and traj.h.shape == (4, 1)
    assert len(traj.results) == 3 and traj.method == "impc" and traj.solver == "piqp"
