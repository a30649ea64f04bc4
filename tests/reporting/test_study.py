"""``impc study``: the plan's checks and defaults, and one quick study end to end, with two of
its numbers recomputed from the store and the spec without the study's code."""

from __future__ import annotations

import hashlib
import sqlite3

import numpy as np
import pandas as pd
import pytest
import yaml

from impc_framework import load_spec
from impc_framework.closedloop.factory import make_controller
from impc_framework.closedloop.loop import simulate
from impc_framework.reporting.report import PAPER_REPORT, STUDIES
from impc_framework.reporting.study import (
    SPEC_REPORT,
    agreement_tolerance,
    input_spread,
    plan_study,
    sweep_study,
)
from impc_framework.solvers import solver_names
from tests.conftest import STUDY_EXAMPLE


def test_the_paper_report_is_one_definition_and_the_study_another():
    assert PAPER_REPORT.studies == STUDIES
    assert not {s.name for s in STUDIES} & {s.name for s in SPEC_REPORT.studies}
    assert SPEC_REPORT.prepare_store is None and SPEC_REPORT.provenance_first


def test_quick_plan_defaults_follow_the_spec():
    plan = plan_study(STUDY_EXAMPLE, quick=True)
    spec = load_spec(STUDY_EXAMPLE)
    assert plan.solvers == tuple(solver_names())
    assert plan.accuracy == (spec.mpc.accuracy,)
    assert plan.horizons == (spec.mpc.horizon // 2, spec.mpc.horizon)
    assert plan.methods == ("impc", "nmpc") and plan.states == 6
    # One grid per tier, the NMPC cells (which have no tier) once.
    full = plan_study(STUDY_EXAMPLE, accuracy=["low", "high"], horizons=[4])
    assert [g.accuracy for g in full.grids()] == ["low", "high"]
    assert [tuple(g.methods) for g in full.grids()] == [("impc", "nmpc"), ("impc",)]
    assert len(full.config_ids()) == 2 * len(solver_names()) + 1


def test_a_plan_survives_the_notebook_parameters():
    plane = ["py", "px"]
    plan = plan_study(STUDY_EXAMPLE, solvers=["osqp"], horizons=[6, 3], states=4, plane=plane)
    again = type(plan).from_parameters(plan.parameters())
    assert again.config_ids() == plan.config_ids() and again.plane == ("py", "px")
    assert (again.state_set().states == plan.state_set().states).all()


def test_input_spread_is_the_largest_componentwise_range_across_plugins():
    trials = pd.DataFrame(
        {
            "tier": ["mid"] * 5,
            "horizon": [4] * 5,
            "state_index": [0, 0, 0, 1, 1],
            "u0": [[0.0, 1.0], [0.5, 1.0], [0.2, 0.0], [1.0, 1.0], None],
        }
    )
    spread = input_spread(trials).set_index("state_index")
    assert spread.spread[0] == pytest.approx(1.0)  # the second input: 1.0 − 0.0
    assert not spread.status_disagrees[0]
    assert np.isnan(spread.spread[1]) and spread.status_disagrees[1]
    assert agreement_tolerance("mid") == pytest.approx(1e-3)


@pytest.mark.slow
def test_quick_study_writes_findings_then_provenance_then_sections(quick_study):
    plan, out, result = quick_study
    assert result.report.ok, result.report.runs
    readme = (out / "README.md").read_text(encoding="utf-8")
    assert readme.startswith("# Solver study of moving_obstacle (quick run)")
    positions = [readme.index(h) for h in ("## Findings", "## What was run", "## Closed loops")]
    assert positions == sorted(positions)
    digest = hashlib.sha256(STUDY_EXAMPLE.read_bytes()).hexdigest()
    assert f"spec file sha256: `{digest}`" in readme
    assert f"`{plan.command(out, None)}`" in readme and "--quick" in plan.command(out, None)
    for study in SPEC_REPORT.studies:
        for name in study.figures:
            assert f"![{name}](figures/{name}.png)" in readme
        for name in study.tables:
            assert (out / "tables" / f"{name}.csv").is_file()
    assert (out / "report.html").is_file()


@pytest.mark.slow
def test_a_second_run_of_the_same_study_runs_no_trial(quick_study):
    plan, out, result = quick_study
    assert result.inserted == len(plan.config_ids()) * plan.states
    assert sweep_study(plan, out / "bench.sqlite") == 0


@pytest.mark.slow
def test_a_closed_loop_min_h_recomputed_from_the_spec(quick_study):
    """The moving disc's h written out by hand from the spec file, on a closed loop run anew."""
    _, out, _ = quick_study
    table = pd.read_csv(out / "tables" / "study_closed_loops.csv")
    row = table[table.method == "impc"].iloc[-1]
    spec = load_spec(STUDY_EXAMPLE, accuracy=row.tier, solver=row.plugin)
    traj = simulate(make_controller(spec, "impc", row.plugin))
    disc = yaml.safe_load(STUDY_EXAMPLE.read_text())["barriers"][0]
    assert disc["center"] == ["ox", "-1.6 + 0.8*t"]
    t = np.arange(len(traj.states)) * spec.model.system.dt
    h = traj.states[:, 0] ** 2 + (traj.states[:, 1] - (-1.6 + 0.8 * t)) ** 2 - disc["radius"] ** 2
    assert row.min_h == pytest.approx(h.min(), rel=1e-6, abs=1e-9)


@pytest.mark.slow
def test_a_cells_infeasible_percentage_recomputed_from_the_store(quick_study):
    plan, out, _ = quick_study
    cells = pd.read_csv(out / "tables" / "study_cells.csv")
    cell = cells.loc[cells[cells.method == "impc"].infeasible_pct.idxmax()]
    with sqlite3.connect(out / "bench.sqlite") as conn:
        statuses = [
            s
            for (s,) in conn.execute(
                "SELECT status FROM trials WHERE spec = ? AND method = 'impc' AND solver = ? "
                "AND accuracy = ? AND horizon = ? AND state_index < ?",
                ("moving_obstacle", cell.plugin, cell.tier, int(cell.horizon), plan.states),
            )
        ]
    assert len(statuses) == cell.trials == plan.states
    pct = 100 * sum(s in ("infeasible", "solver_error") for s in statuses) / len(statuses)
    assert cell.infeasible_pct == pytest.approx(pct)
