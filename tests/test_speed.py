"""The speed benchmark's protocol: what it measures and records (never how fast anything is)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from impc_framework import SpecError, load_spec
from impc_framework.bench.speed import CONTENDERS, Contender, plan_quality, run
from tests.test_cli import _impc


def test_plan_quality_is_the_tracking_cost_of_the_rollout(unicycle):
    x0 = unicycle.initial_state
    U = np.zeros((unicycle.mpc.horizon, 2))
    cost, min_h = plan_quality(unicycle, x0, U)
    # At rest: every state equals x0, so the cost is (N + 1) ‖x0 − x_r‖² with Q = P = 10 I.
    d = x0 - unicycle.mpc.target
    assert cost == pytest.approx((unicycle.mpc.horizon + 1) * 10 * d @ d)
    assert min_h == pytest.approx(float(np.sum(x0[:2] ** 2) - 1))


def test_one_small_run_records_both_protocols_against_the_nmpc():
    contenders = (
        Contender("nmpc ipopt", "nmpc"),
        Contender("paper", "impc", "piqp", {"linearization": "previous-iterate"}),
        Contender("tr", "impc", "piqp", {"linearization": "sqp"}),
    )
    lines: list[str] = []
    record = run(horizons=[6], count=3, repeats=1, contenders=contenders, log=lines.append)
    cold, loop = record["horizons"]["6"]["cold"], record["horizons"]["6"]["loop"]
    assert set(cold) == set(loop) == {"nmpc ipopt", "paper", "tr"}
    assert cold["nmpc ipopt"]["cost_ratio_median"] == 1.0
    assert cold["tr"]["qps_per_step"] >= 1 and "solver" in cold["tr"]
    assert loop["tr"]["status"] == "completed" and loop["tr"]["min_h"] >= 0
    assert record["versions"]["cvxpy"] and record["machine"]["cores"]
    assert any("speed-up" in line for line in lines)
    json.dumps(record, default=float)


def test_every_shipped_contender_builds():
    spec = load_spec("unicycle", horizon=4)
    assert CONTENDERS[0].method == "nmpc"
    for contender in CONTENDERS:
        load_spec(spec.source, horizon=4, **contender.mpc)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"protocols": ["warm"]}, "protocols"), ({"count": 0}, "count")],
)
def test_bad_benchmark_arguments_name_the_field(kwargs, field):
    with pytest.raises(SpecError) as err:
        run(horizons=[4], **kwargs)
    assert err.value.field == field


def test_cli_rejects_an_unknown_contender():
    proc = _impc("bench-speed", "--quick", "--contenders", "nmpc ipopt,nope")
    assert proc.returncode == 2 and "nope" in proc.stderr
