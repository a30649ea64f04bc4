"""acados as a contender: the exported OCP is the stage-wise NLP, and acados prices it alike.

The export (our side, no acados needed) is checked stage by stage against the stage-wise NLP
FATROP solves, through the functions the worker rebuilds from their tapes (its own code). The
acados side runs only where ``benchmarks/acados/.venv`` is built
(``bash benchmarks/acados/setup.sh``); CI does not build it (a 13 MB download and a solver
compile per variant, ~3 min on a loaded machine), so those tests skip there.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from impc_framework.baselines.acados import (
    BIG,
    SETUP_COMMAND,
    AcadosNMPC,
    acados_problem,
    from_acados,
    missing_reason,
    to_acados,
)
from impc_framework.baselines.nmpc import NMPC
from impc_framework.baselines.stagewise import lifted_states
from impc_framework.bench import speed
from impc_framework.data import data_path
from impc_framework.errors import SpecError
from impc_framework.model.spec import load_spec
from tests.baselines.test_fatrop import JERK
from tests.scripts import load_script

# The worker's own code (it imports nothing of ours), here on the project's CasADi.
WORKER = load_script("benchmarks/acados/worker.py", "acados_worker")
PAPER_STATES = np.loadtxt(data_path("initial_states_1000.csv"), delimiter=",", skiprows=1)
NO_ACADOS = missing_reason()


def _stagewise_functions(nmpc: NMPC) -> tuple[ca.Function, ca.Function]:
    stage = nmpc.stagewise
    v, p = stage.nlp["x"], stage.nlp["p"]
    return ca.Function("f", [v, p], [stage.nlp["f"]]), ca.Function("g", [v, p], [stage.nlp["g"]])


def _rolled_point(problem: dict, x0: np.ndarray, params: np.ndarray, seed: int) -> tuple:
    """A random acados point ``(X, U)`` on the exported dynamics from ``(x0, z0 = 0)``."""
    rng = np.random.default_rng(seed)
    F = WORKER.replay(problem["functions"]["dynamics"])
    N, nx, q = problem["N"], problem["nx"], problem["q"]
    U = np.tile(np.asarray(problem["guess_u"]), (N, 1))
    U[:, :q] = rng.uniform(-0.5, 0.5, (N, q))
    U[:, q:] += rng.uniform(-0.3, 0.3, U[:, q:].shape)
    for k, own in enumerate(problem["slots"]):  # padded slacks stay at ω_r
        padded = [q + j for j in range(problem["nh"]) if j not in own]
        U[k, padded] = problem["guess_u"][q]
    X = np.zeros((N + 1, nx))
    X[0, : x0.size] = x0
    for k in range(N):
        X[k + 1] = np.asarray(F(X[k], U[k], _stage_p(problem, params, k))).ravel()
    return X, U


def _stage_p(problem: dict, params: np.ndarray, k: int) -> np.ndarray:
    n = problem["n"]
    return np.concatenate([params[:n], [params[n] + problem["time_shift"][k]], params[n + 1 :]])


@pytest.mark.parametrize(
    ("source", "t"),
    [
        ("unicycle", 0.0),
        ("unicycle", 0.7),
        ("examples/moving_obstacle.yaml", 1.3),
        ("examples/reference_tracking.yaml", 0.9),
        ("examples/polygon_room.yaml", 0.0),
        (JERK, 0.0),
    ],
    ids=["unicycle", "unicycle-t", "moving-obstacle", "reference", "polygon", "jerk-mcbf3"],
)
def test_exported_stages_are_the_stagewise_nlp(source, t) -> None:
    spec = load_spec(source, horizon=7) if isinstance(source, str) else load_spec(source)
    nmpc = NMPC(spec, nlp_solver="fatrop")
    problem = acados_problem(nmpc)
    fn = {k: WORKER.replay(v) for k, v in problem["functions"].items()}
    f, g = _stagewise_functions(nmpc)
    stage = nmpc.stagewise
    x0 = np.asarray(spec.initial_state, float)
    params = np.concatenate([x0, [t], spec.model.world.resolve(None)])
    X, U = _rolled_point(problem, x0, params, seed=1)
    v = from_acados(problem, X, U)
    N, q = problem["N"], problem["q"]
    G = np.asarray(g(v, params)).ravel()
    # Every equality of the stage-wise NLP holds on the exported dynamics' rollout.
    eq = np.array(stage.equality)
    assert np.max(np.abs(G[eq])) < 1e-12
    # Stage by stage, the exported rows at the stage's parameter are the NLP's DHOCBF rows,
    # and the padded rows are never active.
    for k, own in enumerate(problem["slots"]):
        rows = np.asarray(fn["rows"](X[k], U[k], _stage_p(problem, params, k))).ravel()
        lower = np.asarray(problem["lh"][k])
        assert len(own) == stage.stage_sizes[k][1] - q
        assert np.all(lower[[j for j in range(problem["nh"]) if j not in own]] == -BIG)
        start = sum(a + b for a, b in stage.stage_sizes[:k]) + problem["nx"] + q
        slack_at = stage.original_index[N * (spec.model.system.n + q) :]
        for pos, j in enumerate(own):
            w_index = int(np.flatnonzero(slack_at == start + pos)[0])
            assert rows[j] == pytest.approx(G[stage.cbf_rows[w_index]], abs=1e-12)
    # acados' total cost (stage costs at tf = N, i.e. time step 1) is the NLP's cost.
    total = sum(float(fn["stage_cost"](X[k], U[k], _stage_p(problem, params, k))) for k in range(N))
    total += float(fn["terminal_cost"](X[N], params))
    assert total == pytest.approx(float(f(v, params)), rel=1e-12, abs=1e-10)
    X2, U2 = to_acados(problem, v)
    np.testing.assert_array_equal(X2, X)
    np.testing.assert_array_equal(U2, U)


def test_missing_environment_names_the_command(tmp_path) -> None:
    assert SETUP_COMMAND in missing_reason(tmp_path)
    with pytest.raises(SpecError, match="setup.sh"):
        AcadosNMPC(load_spec("unicycle", horizon=5), root=tmp_path)
    with pytest.raises(SpecError, match="acados.variant"):
        AcadosNMPC(load_spec("unicycle", horizon=5), variant="ipm")


def test_bench_speed_skips_acados_without_its_environment(tmp_path) -> None:
    lines: list[str] = []
    kept, skipped = speed._available(speed.CONTENDERS, lines.append, root=tmp_path)
    acados = [c.label for c in speed.CONTENDERS if c.method == "acados"]
    assert sorted(skipped) == sorted(acados) and len(acados) == 3
    assert [c.label for c in kept] == [c.label for c in speed.CONTENDERS if c.label not in acados]
    assert len(lines) == 3 and all(SETUP_COMMAND in line and "skipped" in line for line in lines)


@pytest.mark.slow
@pytest.mark.skipif(NO_ACADOS is not None, reason=f"acados: {NO_ACADOS}")
@pytest.mark.parametrize(
    ("source", "horizon", "t"),
    [("unicycle", 12, 0.0), ("examples/moving_obstacle.yaml", None, 1.3)],
    ids=["unicycle", "moving-obstacle-t"],
)
def test_acados_objective_equals_ours_and_solves_the_same_nlp(source, horizon, t) -> None:
    spec = load_spec(source) if horizon is None else load_spec(source, horizon=horizon)
    acados = AcadosNMPC(spec, "sqp")
    try:
        nmpc = NMPC(spec)
        x0 = PAPER_STATES[0] if source == "unicycle" else np.asarray(spec.initial_state, float)
        ours = nmpc.step(x0, t=t)
        assert ours.status.applied
        w = np.concatenate([ours.X[1:].ravel(), ours.U.ravel(), nmpc._slack_vector(ours.omega)])
        world = spec.model.world.resolve(None)
        times = t + spec.model.system.dt * np.arange(ours.X.shape[0])
        lifted = lifted_states(nmpc.barriers, ours.X, spec.mpc.mcbf, times, world)
        v = acados.nmpc.stagewise.to_stagewise(x0, w, lifted)
        ours_cost = nmpc.objective(ours, t)
        # acados' own cost at our solution, through the environment's CasADi 3.6 and acados.
        assert acados.acados_cost(v, t) == pytest.approx(ours_cost, rel=1e-10, abs=1e-10)
        # Its SQP stops at a point of ours (the original constraints hold: it is applied) that
        # is at least as good as IPOPT's (from the paper's first state, the same optimum).
        theirs = acados.step(x0, t=t)
        assert theirs.status.applied, theirs.message
        assert nmpc.objective(theirs, t) <= ours_cost * (1 + 1e-6)
        if source == "unicycle":
            assert nmpc.objective(theirs, t) == pytest.approx(ours_cost, rel=1e-6)
            np.testing.assert_allclose(theirs.u, ours.u, atol=1e-4)
    finally:
        acados.close()
