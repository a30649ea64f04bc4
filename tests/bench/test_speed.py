"""The speed benchmark's protocol: what it measures and records (never how fast anything is)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from impc_framework import SpecError, StoreError, load_spec
from impc_framework.bench.speed import (
    CONTENDERS,
    DEFAULT_CONTENDER,
    PAPER_CONTENDER,
    RECORD_COMMAND,
    SPEEDUP_TARGETS,
    Contender,
    check_targets,
    load_record,
    plan_quality,
    printed_table,
    run,
    speedup_frame,
    summary_frame,
)
from impc_framework.config import generated_solver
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


def test_the_reports_default_row_is_the_shipped_default_and_targets_name_baselines(unicycle):
    rows = {c.label: c for c in CONTENDERS}
    default = rows[DEFAULT_CONTENDER]
    tuned = load_spec(unicycle.source, **default.mpc)
    # The default path where a C compiler is found (mpc.path: auto), with the rule's solver.
    assert unicycle.mpc.path == "auto" and tuned.mpc.path == "generated"
    assert default.solver == generated_solver(unicycle.mpc.horizon, unicycle.model.system.q)
    assert tuned.mpc.linearization == unicycle.mpc.linearization
    assert tuned.mpc.scheme == unicycle.mpc.scheme == "trust-region"
    assert load_spec(unicycle.source, **rows[PAPER_CONTENDER].mpc).mpc.linearization == (
        "previous-iterate"
    )
    assert all(rows[t.baseline].method in ("nmpc", "acados") for t in SPEEDUP_TARGETS)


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


def _record(tmp_path, **changes):
    """A hand-made two-NMPC record at N = 24: the default iMPC 10 ms cold, 1 ms per loop step."""
    split = {"linearize": 0.05, "map": 0.05, "solver": 0.05, "glue": 0.05}
    cold = {
        "nmpc ipopt": {"mean_ms": 60.0, "median_ms": 50.0, "cost_ratio_median": 1.0},
        "nmpc fatrop jit": {"mean_ms": 8.0, "median_ms": 20.0, "cost_ratio_median": 1.0},
        DEFAULT_CONTENDER: {"mean_ms": 10.0, "median_ms": 10.0, "cost_ratio_median": 1.01, **split},
    }
    for row in cold.values():
        row.update(p90_ms=70.0, qps_per_step=5.0, infeasible_pct=0.0, jmax_pct=0.0)
        row.update(into_obstacle=0, cost_ratio_p90=1.03, du0_median=0.0)
    loop = {
        "nmpc ipopt": {"mean_ms": 12.0, "median_ms": 12.0, "status": "completed"},
        "nmpc fatrop jit": {"mean_ms": 3.0, "median_ms": 3.0, "status": "completed"},
        DEFAULT_CONTENDER: {"mean_ms": 1.0, "median_ms": 1.0, "status": "solver_error", **split},
    }
    for row in loop.values():
        row.update(p90_ms=20.0, qps_per_step=1.5, min_h=0.1, final_distance=0.2, cost_ratio=1.0)
    record = {
        "spec": "unicycle",
        "count": 3,
        "repeats": 1,
        "seed": 0,
        "accuracy": "mid",
        "contenders": [
            {"label": "nmpc ipopt", "method": "nmpc"},
            {"label": "nmpc fatrop jit", "method": "nmpc"},
            {"label": DEFAULT_CONTENDER, "method": "impc"},
        ],
        "versions": {"python": "3"},
        "machine": {"cpu": "x", "cores": 2},
        "created_at": "now",
        "horizons": {"24": {"cold": cold, "cold_trials": {}, "loop": loop}},
        **changes,
    }
    path = tmp_path / "speed.json"
    path.write_text(json.dumps(record, default=float))
    return path


def test_a_missing_record_names_its_path_and_the_command_that_makes_it(tmp_path):
    path = tmp_path / "results" / "speed.json"
    with pytest.raises(StoreError) as err:
        load_record(path)
    assert err.value.field == "record" and str(path) in str(err.value)
    assert RECORD_COMMAND in str(err.value)
    assert RECORD_COMMAND == "impc bench-speed --json benchmarks/results/speed.json"


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("{not json", "is not JSON"),
        ('{"horizons": {}}', "misses"),
        ("[1, 2]", "is not a record"),
    ],
)
def test_a_file_that_is_no_record_is_rejected_with_the_reason(tmp_path, text, problem):
    path = tmp_path / "speed.json"
    path.write_text(text)
    with pytest.raises(StoreError, match=problem) as err:
        load_record(path)
    assert str(path) in str(err.value) and RECORD_COMMAND in str(err.value)


def test_a_record_without_a_protocol_or_with_unlisted_contenders_is_rejected(tmp_path):
    record = json.loads(_record(tmp_path).read_text())
    del record["horizons"]["24"]["loop"]
    path = _record(tmp_path, horizons=record["horizons"])
    with pytest.raises(StoreError, match="no loop protocol at N = 24"):
        load_record(path)
    assert load_record(path, protocols=["cold"])["count"] == 3
    contenders = [{"label": "nmpc ipopt", "method": "nmpc"}]
    with pytest.raises(StoreError, match="does not list"):
        load_record(_record(tmp_path, contenders=contenders))
    with pytest.raises(StoreError, match="no NMPC"):
        load_record(_record(tmp_path, contenders=[{"label": "x", "method": "impc"}]))


def test_a_record_becomes_tidy_frames_and_the_printed_tables(tmp_path):
    frame = summary_frame(load_record(_record(tmp_path)))
    assert list(frame.protocol) == ["cold"] * 3 + ["loop"] * 3
    assert list(frame.contender[:3]) == ["nmpc ipopt", "nmpc fatrop jit", DEFAULT_CONTENDER]
    default = frame[(frame.contender == DEFAULT_CONTENDER) & (frame.protocol == "cold")]
    assert default.qp_ms.iloc[0] == pytest.approx(0.2)
    assert frame[frame.method == "nmpc"].qp_ms.isna().all()
    ups = speedup_frame(frame)
    one = ups[(ups.contender == DEFAULT_CONTENDER) & (ups.protocol == "cold")]
    assert dict(zip(one.baseline + " " + one.statistic, one.speedup, strict=True)) == {
        "nmpc ipopt median": 5.0,
        "nmpc ipopt mean": 6.0,
        "nmpc fatrop jit median": 2.0,
        "nmpc fatrop jit mean": 0.8,
    }
    cold, loop = printed_table(frame, "cold"), printed_table(frame, "loop")
    assert cold["× FATROP JIT median"].tolist() == [0.4, 1.0, 2.0]
    assert {"linearize (ms/QP)", "infeasible (%)", "cost × IPOPT p90"} <= set(cold.columns)
    assert loop.status.tolist()[-1] == "solver_error" and "status" not in cold


def test_targets_are_checked_on_both_statistics(tmp_path):
    frame = summary_frame(load_record(_record(tmp_path)))
    targets = check_targets(frame, 24, DEFAULT_CONTENDER)
    met = dict(zip(targets.target + " " + targets.statistic, targets.met, strict=True))
    # Targets over a baseline the record lacks (acados here) are left out.
    assert met == {
        "loop ≥ 15× IPOPT median speed-up": False,
        "loop ≥ 15× IPOPT mean speed-up": False,
        "loop ≥ 5× FATROP JIT median speed-up": False,
        "loop ≥ 5× FATROP JIT mean speed-up": False,
        "cold ≥ 10× IPOPT median speed-up": False,
        "cold ≥ 10× IPOPT mean speed-up": False,
        "cold ≥ 4× FATROP JIT median speed-up": False,
        "cold ≥ 4× FATROP JIT mean speed-up": False,
        "cold ≤ 0.2 ms per QP mean per QP": True,
        # The quality targets: the median cost, not its p90 (1.03 here).
        "plan cost ≤ 1.01× NMPC median ratio": True,
        "no plan rolls into an obstacle plans": True,
        "j_max on ≤ 2 % of states % of states": True,
        "infeasible ≤ the NMPC's + 1 point % of states": True,
        "closed loop cost ≤ 1.01× NMPC ratio": True,
        "closed loop safe on the plant min h": True,
    }
    assert [t.name for t in SPEEDUP_TARGETS] == [
        "loop ≥ 2× ACADOS RTI-1",
        "loop ≥ 15× IPOPT",
        "loop ≥ 5× FATROP JIT",
        "cold ≥ 10× IPOPT",
        "cold ≥ 4× FATROP JIT",
        "cold ≥ 8× ACADOS SQP",
    ]
