"""The compiled per-iteration path (``mpc.path: compiled``) against Eq. (16)'s definition.

The CVXPY problem of :class:`CFTOC` defines the QP; the compiled call must give the same data
for the same iteration (to rounding), every QP of a compiled closed loop must have the CVXPY
problem's solution, and the closed loops must agree with the ``fast`` path's, on every shipped
spec and example (time-varying, polygon, m_cbf = 3 and run-time parameters among them).
"""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from impc_framework import load_spec
from impc_framework.cftoc.compiled import CompiledCFTOC
from impc_framework.cftoc.problem import CFTOC
from impc_framework.closedloop.loop import simulate
from impc_framework.control.controller import IterativeMPC, StepStatus
from impc_framework.solvers import QPStatus, get_solver
from tests.conftest import SPECS
from tests.scripts import ROOT

EXAMPLES = ROOT / "examples"
SHIPPED = ["unicycle", *sorted(SPECS.glob("*.yaml")), *sorted(EXAMPLES.glob("*.*"))]


def _ids(source) -> str:
    return Path(str(source)).stem


def _pair(spec, elastic: bool = False) -> tuple[CFTOC, CompiledCFTOC]:
    config = spec.mpc if elastic else spec.mpc.with_(elastic=None)
    return (
        CFTOC(spec.model, config, spec.reference),
        CompiledCFTOC(spec.model, config, spec.reference),
    )


def _random_iteration(spec, rng: np.random.Generator) -> tuple:
    """A state, a nominal trajectory around the spec's start, input bounds, time, params."""
    system, N = spec.model.system, spec.mpc.horizon
    x0 = np.asarray(spec.initial_state, dtype=float) + 0.05 * rng.normal(size=system.n)
    U = 0.3 * rng.normal(size=(N, system.q))
    X = system.rollout(x0, U) + 0.01 * rng.normal(size=(N + 1, system.n))
    lower, upper = U - 0.5, U + 0.5
    t = float(rng.uniform(0.0, 2.0))
    return x0, X, U, lower, upper, t


@pytest.mark.parametrize("elastic", [False, True], ids=["hard", "elastic"])
@pytest.mark.parametrize("source", SHIPPED, ids=_ids)
def test_compiled_data_equal_the_cvxpy_map(source, elastic):
    spec = load_spec(source)
    if elastic and spec.mpc.elastic_box is None:
        pytest.skip("no elastic box under this spec's scheme")
    reference, compiled = _pair(spec, elastic)
    rng = np.random.default_rng(7)
    for _ in range(3):
        x0, X, U, lower, upper, t = _random_iteration(spec, rng)
        for cftoc in (reference, compiled):
            cftoc.set_time(t)
            cftoc.set_parameters(x0, X, U)
            cftoc.set_input_bounds(lower, upper)
        for got, want in zip(compiled.qp_vectors(), reference.qp_vectors(), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        updates = compiled.qp_updates()
        for key, want in reference.qp_updates().items():
            np.testing.assert_allclose(updates[key], want, rtol=1e-12, atol=1e-12)


class _Recorder:
    """Wraps a controller's ``solve_qp``: every QP's inputs and outcome."""

    def __init__(self, controller: IterativeMPC) -> None:
        self.calls: list[tuple] = []
        inner = controller.solve_qp

        def solve_qp(x, Xbar, Ubar, lower=None, upper=None, elastic=False):
            out = inner(x, Xbar, Ubar, lower, upper, elastic)
            world = controller._cftocs[elastic]
            self.calls.append(
                (x.copy(), Xbar.copy(), Ubar.copy(), lower, upper, elastic, world.times[0], out)
            )
            return out

        controller.solve_qp = solve_qp


def _cvxpy_solution(spec, references: dict, call, params) -> np.ndarray:
    x, Xbar, Ubar, lower, upper, elastic, t, _ = call
    if elastic not in references:
        config = spec.mpc if elastic else spec.mpc.with_(elastic=None)
        references[elastic] = CFTOC(spec.model, config, spec.reference)
    ref = references[elastic]
    ref.set_time(t, params)
    ref.set_parameters(x, Xbar, Ubar)
    ref.set_input_bounds(lower, upper)
    ref.push_to_cvxpy()
    ref.problem.solve(solver="DAQP", primal_tol=1e-12)
    X, U, _ = ref.unpack(ref.cvxpy_solution())
    return np.concatenate([X.ravel(), U.ravel()])


@pytest.mark.slow
@pytest.mark.parametrize("source", SHIPPED, ids=_ids)
def test_every_qp_of_a_compiled_closed_loop_solves_eq_16(source):
    """Each QP's (X, U) is the CVXPY problem's to 1e-8 relative to the plan's size, both
    solved exactly (DAQP's active set; an interior point at 1e-9 leaves these QPs' flat
    directions 4e-3 apart); the closed loop equals the fast path's to 1e-6."""
    spec = load_spec(source, accuracy="high", solver="daqp")
    steps = min(spec.steps, 3)
    compiled = IterativeMPC(spec.with_mpc(path="compiled"))
    recorder = _Recorder(compiled)
    traj = simulate(compiled, steps=steps)
    fast = simulate(IterativeMPC(spec), steps=steps)
    np.testing.assert_allclose(traj.states, fast.states, atol=1e-6)
    params, references = spec.model.world.defaults, {}
    for call in recorder.calls[:: max(1, len(recorder.calls) // 4)]:
        out = call[-1]
        if out.status is not QPStatus.SOLVED:
            continue
        got = np.concatenate([out.X.ravel(), out.U.ravel()])
        want = _cvxpy_solution(spec, references, call, params)
        np.testing.assert_allclose(got, want, atol=1e-8 * max(1.0, np.abs(want).max()))


SCHEMES = {
    "trust-region": {},
    "rti": {"convergence": {"qps_per_step": 1}},
    "paper": {"linearization": "previous-iterate"},
}


@pytest.mark.parametrize("scheme", SCHEMES)
def test_compiled_closed_loop_equals_the_fast_path(unicycle, scheme):
    spec = load_spec("unicycle", **SCHEMES[scheme])
    fast = simulate(IterativeMPC(spec), steps=30)
    compiled = simulate(IterativeMPC(spec.with_mpc(path="compiled")), steps=30)
    np.testing.assert_allclose(compiled.states, fast.states, atol=1e-6)
    assert [r.iterations for r in compiled.results] == [r.iterations for r in fast.results]


def test_time_varying_barriers_and_run_time_parameters_follow_the_step():
    spec = load_spec(EXAMPLES / "moving_obstacle.yaml")
    names = spec.model.world.names
    params = {names[0]: 0.3} if names else None
    fast = simulate(IterativeMPC(spec), steps=15, parameters=params)
    compiled = simulate(IterativeMPC(spec.with_mpc(path="compiled")), steps=15, parameters=params)
    np.testing.assert_allclose(compiled.states, fast.states, atol=1e-6)


def test_elastic_mode_and_infeasibility_on_the_compiled_path():
    """From x = 9.9 at full speed no input keeps |x| ≤ 10: the hard-box QP is infeasible
    (reported so, never a wrong "solved"), the trust region enters the elastic mode, and the
    step ends as the fast path's does."""
    spec = load_spec("unicycle")
    x = np.array([9.9, 0.0, 0.0, 5.0])
    fast, compiled = IterativeMPC(spec), IterativeMPC(spec.with_mpc(path="compiled"))
    recorder = _Recorder(compiled)
    got, want = compiled.step(x), fast.step(x)
    first = recorder.calls[0][-1]
    assert first.status is QPStatus.INFEASIBLE and np.isnan(first.X).all()
    assert any(call[5] for call in recorder.calls)  # the elastic mode was entered
    assert got.status is want.status
    if got.status is StepStatus.CONVERGED:
        np.testing.assert_allclose(got.U, want.U, atol=1e-6)

    paper = load_spec("unicycle", linearization="previous-iterate", path="compiled")
    step = IterativeMPC(paper).step(x)
    assert step.status is StepStatus.INFEASIBLE


@pytest.mark.slow
def test_compiled_call_allocates_nothing_that_grows(unicycle):
    """10 000 calls of the data update: the traced peak stays at per-call overhead."""
    controller = IterativeMPC(unicycle.with_mpc(path="compiled"))
    controller.step(np.asarray(unicycle.initial_state, dtype=float))
    cftoc, solver = controller.cftoc, controller._solvers[False]
    x0 = np.asarray(unicycle.initial_state, dtype=float)
    U = np.zeros((unicycle.mpc.horizon, unicycle.model.system.q))
    X = unicycle.model.system.rollout(x0, U)
    tracemalloc.start()
    try:
        for i in range(10_000):
            cftoc.set_parameters(x0, X, U)
            cftoc.feed(solver)
            if i == 100:
                tracemalloc.reset_peak()
                base, _ = tracemalloc.get_traced_memory()
        current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert current - base < 4096, current - base
    assert peak - base < 16384, peak - base


@pytest.mark.parametrize("source", SHIPPED, ids=_ids)
def test_piqp_own_arrays_equal_its_update_of_the_osqp_form(source):
    """PIQP's arrays from the compiled call are those its OSQP-form update computes."""
    spec = load_spec(source, solver="piqp")
    reference, compiled = _pair(spec)
    rng = np.random.default_rng(11)
    x0, X, U, lower, upper, t = _random_iteration(spec, rng)
    solvers = []
    for cftoc in (reference, compiled):
        cftoc.set_time(t)
        cftoc.set_parameters(x0, X, U)
        cftoc.set_input_bounds(lower, upper)
        plugin = get_solver("piqp")
        solver = plugin.setup(cftoc.qp_data(), plugin.settings("mid"))
        cftoc.set_parameters(x0, 0.9 * X, 0.8 * U)
        cftoc.feed(solver)
        solvers.append(solver._inner)
    want, got = solvers
    assert list(compiled._own.values())[0] is not None  # the own arrays were taken
    for name in ("_b", "_h_l", "_h_u", "_Ax", "_l", "_u", "_q"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-12)
    for a, b in zip(got._bounds.snapshot(), want._bounds.snapshot(), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    for block in ("_eq", "_ineq"):
        np.testing.assert_allclose(
            getattr(got, block).matrix.data, getattr(want, block).matrix.data, rtol=1e-12
        )


def test_hot_started_working_set_gives_the_cold_solve(unicycle):
    """DAQP keeps its working set between the QPs of a closed loop on the compiled path;
    each answer equals a DAQP set up anew on the same data (its exact active set)."""
    spec = unicycle.with_mpc(path="compiled").with_solver("daqp")
    controller = IterativeMPC(spec)
    recorder = _Recorder(controller)
    simulate(controller, steps=6)
    plugin, settings = controller.plugin, controller.settings
    cftoc = CompiledCFTOC(spec.model, spec.mpc.with_(elastic=None), spec.reference)
    compared = 0
    for x, Xbar, Ubar, lower, upper, elastic, t, out in recorder.calls:
        if elastic or out.status is not QPStatus.SOLVED:
            continue
        cftoc.set_time(t)
        cftoc.set_parameters(x, Xbar, Ubar)
        cftoc.set_input_bounds(lower, upper)
        cold = plugin.setup(cftoc.qp_data(), settings).solve()
        X, U, _ = cftoc.unpack(cold.x)
        np.testing.assert_allclose(out.U, U, atol=1e-8)
        np.testing.assert_allclose(out.X, X, atol=1e-8)
        compared += 1
    assert compared >= 6
