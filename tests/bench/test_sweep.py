"""Sweeps: the sampler, the store (resumable, exactly once), the executors, the summary."""

from __future__ import annotations

import copy
import importlib.util
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from impc_framework.bench import (
    Grid,
    SpecSource,
    StateSet,
    TrialStore,
    load_compiles,
    load_runs,
    load_trials,
    one_config_per_cell,
    run_sweep,
    sample_states,
    summarize,
)
from impc_framework.bench.grid import NMPC_SOLVER
from impc_framework.bench.store import open_readonly
from impc_framework.bench.worker import run_trial
from impc_framework.cli import app
from impc_framework.closedloop.factory import make_controller
from impc_framework.data import data_path
from impc_framework.errors import SpecError, StoreError
from impc_framework.model.spec import load_spec
from tests.benchrows import block_result, config_row

PAPER_STATES = data_path("initial_states_1000.csv")


@pytest.fixture(scope="module")
def unicycle():
    return load_spec("unicycle")


def _cells(df: pd.DataFrame) -> pd.DataFrame:
    cols = ["config_id", "state_index", "status", "qp_status", "iterations", "qp_iterations"]
    return df[cols].sort_values(["config_id", "state_index"]).reset_index(drop=True)


# --- sampler and state files --------------------------------------------------------------


def test_sampler_is_reproducible_and_safe(unicycle):
    model = unicycle.model
    X = sample_states(model, 2000, seed=7)
    assert X.shape == (2000, 4)
    np.testing.assert_array_equal(X, sample_states(model, 2000, seed=7))
    assert not np.array_equal(X[:10], sample_states(model, 10, seed=8))
    # A shorter sweep of the same seed is a prefix of a longer one (it can be extended).
    np.testing.assert_array_equal(sample_states(model, 30, seed=7), X[:30])
    assert np.all(model.barrier_values(X) > 0)
    assert np.all(X >= model.system.x_lower) and np.all(X <= model.system.x_upper)
    # Uniform on the box: each coordinate's mean near 0 on [-10, 10] (σ of the mean ≈ 0.13).
    assert np.all(np.abs(X.mean(axis=0)) < 0.6)


def test_sampler_rejects_near_boundary_never_inside():
    doc = copy.deepcopy(dict(SpecSource.read("unicycle").document))
    # A box barely larger than the obstacle: most draws are unsafe, none may be returned.
    doc["system"]["state_bounds"] = {"lower": [-1.2, -1.2, -1, -1], "upper": [1.2, 1.2, 1, 1]}
    doc["simulation"]["initial_state"] = [1.1, 0, 0, 0]  # (-3, 0) would lie outside the box
    model = load_spec(doc).model
    X = sample_states(model, 300, seed=1)
    assert np.all(np.hypot(X[:, 0], X[:, 1]) > 1.0)


def test_sampler_needs_finite_bounds():
    doc = copy.deepcopy(dict(SpecSource.read("unicycle").document))
    del doc["system"]["state_bounds"]
    model = load_spec(doc).model
    with pytest.raises(SpecError, match="system.state_bounds"):
        sample_states(model, 5, seed=0)
    with pytest.raises(SpecError, match="states"):
        sample_states(load_spec("unicycle").model, 0, seed=0)


def test_states_file_reads_the_paper_states_and_rejects_bad_files(unicycle, tmp_path):
    states = StateSet.from_csv(PAPER_STATES, unicycle.model)
    assert states.states.shape == (1000, 4) and states.seed is None
    raw = pd.read_csv(PAPER_STATES).to_numpy()
    np.testing.assert_array_equal(states.states, raw)
    bad_header = tmp_path / "h.csv"
    bad_header.write_text("a,b,c,d\n1,2,3,4\n")
    with pytest.raises(SpecError, match="header"):
        StateSet.from_csv(bad_header, unicycle.model)
    unsafe = tmp_path / "u.csv"
    unsafe.write_text("x,y,theta,v\n5,5,0,0\n0.1,0.2,0,0\n")
    with pytest.raises(SpecError, match=r"rows \[1\]"):
        StateSet.from_csv(unsafe, unicycle.model)


# --- grid ---------------------------------------------------------------------------------


def test_grid_crosses_solvers_with_impc_only(unicycle):
    grid = Grid(
        methods=("impc", "nmpc"),
        solvers=("osqp", "piqp"),
        horizons=(4, 8),
        mcbfs=(1, 2),
        gammas=(0.4,),
    )
    configs = grid.configs(unicycle)
    assert len(configs) == 2 * 4 + 4
    assert {c.solver for c in configs if c.method == "nmpc"} == {NMPC_SOLVER}
    assert {(c.policy, c.accuracy) for c in configs if c.method == "impc"} == {("paper", "mid")}
    # Algorithm 1's stopping test and the QP tier do not apply to NMPC: one cell, not one each.
    assert {(c.policy, c.accuracy) for c in configs if c.method == "nmpc"} == {("-", "-")}
    both = Grid(policy="reference").configs(unicycle) + Grid(policy="paper").configs(unicycle)
    assert len({c for c in both if c.method == "nmpc"}) == len(both) // 4
    ids = [c.config_id("h") for c in configs]
    assert len(set(ids)) == len(ids)
    with pytest.raises(SpecError, match="methods"):
        Grid(methods=("mpc",)).configs(unicycle)


def test_impc_cells_carry_their_linearization(unicycle):
    """The default (``sqp``) is recorded in the cell; Eq. (16b)'s cells keep the ids and the
    NULL variant of stores written while it was the default."""
    paper, tr = (
        Grid(
            methods=("impc",),
            solvers=("piqp",),
            horizons=(8,),
            mcbfs=(2,),
            gammas=(0.4,),
            linearization=lin,
        ).configs(unicycle)[0]
        for lin in ("previous-iterate", None)
    )
    assert (paper.variant, paper.linearization) == (None, "previous-iterate")
    assert (tr.variant, tr.linearization) == ("sqp", unicycle.mpc.linearization) == ("sqp", "sqp")
    assert paper.config_id("h") == "impc-piqp/N8/m2/g0.4/paper/mid/h"
    assert tr.config_id("h") == "impc-piqp/N8/m2/g0.4/paper/mid/sqp/h"
    for cell in (paper, tr):
        assert load_spec("unicycle", **cell.overrides()).mpc.linearization == cell.linearization
    with pytest.raises(SpecError, match="linearization"):
        Grid(linearization="exact").configs(unicycle)


def test_config_ids_follow_the_spec_content():
    source = SpecSource.read("unicycle")
    doc = copy.deepcopy(dict(source.document))
    assert SpecSource(copy.deepcopy(doc), "elsewhere").hash == source.hash
    doc["mpc"]["S"] = 100
    assert SpecSource(doc, "<mapping>").hash != source.hash


# --- trials, store, summary ---------------------------------------------------------------


def test_a_trial_starts_from_a_fresh_controller_state(unicycle):
    controller = make_controller(unicycle.with_mpc(horizon=4), "impc", "osqp")
    x0, x1 = StateSet.from_csv(PAPER_STATES, unicycle.model).states[:2]
    first = run_trial(controller, x0)
    run_trial(controller, x1)
    again = run_trial(controller, x0)
    for key in ("status", "iterations", "qp_iterations", "u0"):
        assert first[key] == again[key]
    assert first["time_s"] > 0 and first["solver_time_s"] >= 0


def test_store_writes_each_pair_once_and_keeps_x0_exact(tmp_path):
    path = tmp_path / "s.sqlite"
    # Floats whose shortest repr has 17 digits: a lossy encoding would change them.
    X = np.array(
        [
            [0.1 + 0.2, -1 / 3, np.pi * 1e-7, 6.2944737278635792],
            [np.nextafter(1.0, 2.0), -9.999999999999998, 1e300, -2.5e-310],
        ]
    )
    states = StateSet(X, "test")
    with TrialStore(path) as db:
        x0 = db.add_states(states)
        db.add_configs([config_row("c")])
        run = db.begin_run("s", {}, {}, 2)
        assert db.add_block(run, block_result("c", [0, 1]), config_row("c"), x0, None) == 2
        assert db.add_block(run, block_result("c", [1]), config_row("c"), x0, None) == 0
        assert db.finished() == {("c", 0), ("c", 1)}
        with pytest.raises(StoreError, match="another sweep"):
            TrialStore(path)
        with pytest.raises(StoreError, match="differ from the states"):
            db.add_states(StateSet(X[::-1].copy(), "other"))
        db.end_run(run, "completed", 2, 1.0)
    trials = load_trials(path)
    assert len(trials) == 2
    np.testing.assert_array_equal(np.array(trials["x0"].tolist()), X)
    assert load_compiles(path)["compile_time_s"].tolist() == [0.5, 0.5]
    runs = load_runs(path)
    assert runs["status"].tolist() == ["completed"]
    assert "numpy" in json.loads(runs["versions"][0]) and "cpu" in json.loads(runs["machine"][0])
    # Closed, then read: no -wal, -shm or .lock beside the store.
    assert [p.name for p in tmp_path.iterdir()] == ["s.sqlite"]


def test_a_writer_closing_under_a_reader_leaves_the_cleanup_to_the_next(tmp_path):
    path = tmp_path / "s.sqlite"
    with TrialStore(path) as db:
        db.add_configs([config_row("c")])
        reader = open_readonly(path)
        reader.execute("SELECT count(*) FROM configs").fetchall()
    reader.close()
    with TrialStore(path):
        pass
    assert [p.name for p in tmp_path.iterdir()] == ["s.sqlite"]
    assert len(load_trials(path)) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["s.sqlite"]


def test_summary_leaves_infeasible_trials_out_of_the_times():
    base = {**config_row("c"), "solver_time_s": 0.0}
    rows = [
        (0.1, "converged", 2),
        (0.2, "converged", 4),
        (0.3, "max_iterations", 1000),
        (9.0, "infeasible", 1),
        (8.0, "solver_error", 5),
        (float("nan"), "error", 0),
    ]
    df = pd.DataFrame([{**base, "time_s": t, "status": s, "iterations": i} for t, s, i in rows])
    (row,) = summarize(df).to_dict("records")
    assert row["trials"] == 6 and row["feasible"] == 3
    assert row["mean_s"] == pytest.approx(0.2)
    assert row["std_s"] == pytest.approx(0.1)  # ddof 1, as MATLAB's std
    assert row["median_s"] == pytest.approx(0.2)
    assert row["p90_s"] == pytest.approx(0.28)
    assert row["infeasible_rate"] == pytest.approx(2 / 6)
    assert row["max_iterations_rate"] == pytest.approx(1 / 6)
    assert row["errors"] == 1
    assert row["mean_iterations"] == pytest.approx(1006 / 3)


def test_one_config_per_cell_keeps_the_largest_then_the_newest():
    def trials(config_id, states, created_at, horizon=4):
        return [
            {"config_id": config_id, "horizon": horizon, "state_index": i, "created_at": created_at}
            for i in range(states)
        ]

    df = pd.DataFrame(
        trials("old", 250, "2026-12-15")  # the cell before the spec changed, fewer states
        + trials("new", 1000, "2026-12-21")
        + trials("a", 10, "2026-12-15", horizon=8)  # equal sizes: the newest stands
        + trials("b", 10, "2026-12-21", horizon=8)
    )
    kept = one_config_per_cell(df, ["horizon"])
    assert sorted(kept.config_id.unique()) == ["b", "new"]
    assert len(kept) == 1010


# --- sweeps -------------------------------------------------------------------------------

SMALL_GRID = Grid(methods=("impc",), horizons=(4, 12), mcbfs=(1, 2), gammas=(0.4,))


@pytest.mark.slow
def test_sweep_compiles_once_per_config_and_resumes_to_nothing(unicycle, tmp_path):
    store = tmp_path / "b.sqlite"
    states = StateSet.sample(unicycle.model, 12, seed=5)
    first = run_sweep(
        "unicycle", SMALL_GRID, states, store=store, workers=1, block_size=4, progress=False
    )
    assert (first.planned, first.skipped, first.inserted) == (48, 0, 48)
    compiles = load_compiles(store)
    # One worker process, three blocks per configuration: built once per configuration.
    assert sorted(compiles["config_id"]) == sorted(first.config_ids)
    again = run_sweep("unicycle", SMALL_GRID, states, store=store, workers=1, progress=False)
    assert (again.skipped, again.inserted) == (48, 0)
    with pytest.raises(StoreError, match="already holds 48 trials"):
        run_sweep("unicycle", SMALL_GRID, states, store=store, resume=False, progress=False)
    trials = load_trials(store)
    assert len(trials) == 48 and trials["seed"].eq(5).all()
    summary = summarize(store, config_ids=first.config_ids)
    assert len(summary) == 4 and summary["trials"].eq(12).all()


def _live_group_members(pgid: int) -> list[int]:
    live = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            live.append(int(entry.name))
    return live


def _count(store: Path) -> int:
    try:
        conn = sqlite3.connect(store, timeout=5)
        try:
            return conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
        finally:
            conn.close()
    except sqlite3.OperationalError:
        return 0


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads process groups from /proc")
def test_sweep_killed_by_sigkill_resumes_to_every_trial_exactly_once(tmp_path):
    store = tmp_path / "kill.sqlite"
    args = [
        sys.executable,
        "-m",
        "impc_framework",
        "bench",
        "unicycle",
        "--methods",
        "impc",
        "--horizons",
        "4,8,12",
        "--mcbf",
        "2",
        "--gamma",
        "0.4",
        "--policy",
        "reference",
        "--states",
        "120",
        "--seed",
        "3",
        "--workers",
        "2",
        "--block",
        "4",
        "--store",
        str(store),
        "--no-progress",
    ]
    proc = subprocess.Popen(
        args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 120
        while _count(store) < 8:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the sweep stored nothing in 120 s"
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        # The pool's workers notice their client is gone and exit (no orphans left running).
        deadline = time.monotonic() + 15
        while _live_group_members(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert _live_group_members(proc.pid) == []
    finally:
        if _live_group_members(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
    survived = load_trials(store)
    assert 8 <= len(survived) < 360, "the kill did not land part-way"

    resumed = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    trials = load_trials(store)
    pairs = list(zip(trials["config_id"], trials["state_index"], strict=True))
    assert len(pairs) == len(set(pairs)) == 360
    assert {i for _, i in pairs} == set(range(120)) and trials["config_id"].nunique() == 3
    # What the killed run committed stays as it was; the second run computed only the rest.
    kept = trials[trials["run_id"] == 1]
    pd.testing.assert_frame_equal(_cells(kept), _cells(survived))
    assert (trials["run_id"] == 2).sum() == 360 - len(survived)
    assert load_runs(store)["status"].tolist() == ["interrupted", "completed"]


@pytest.mark.slow
def test_dask_local_cluster_gives_the_local_pool_results(unicycle, tmp_path):
    distributed = pytest.importorskip("distributed")
    states = StateSet.sample(unicycle.model, 16, seed=11)
    local = run_sweep(
        "unicycle",
        SMALL_GRID,
        states,
        store=tmp_path / "local.sqlite",
        workers=2,
        block_size=4,
        progress=False,
    )
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        remote = run_sweep(
            "unicycle",
            SMALL_GRID,
            states,
            store=tmp_path / "dask.sqlite",
            scheduler=cluster.scheduler_address,
            block_size=4,
            progress=False,
        )
    assert local.inserted == remote.inserted == 64
    assert remote.executor.startswith("dask tcp://127.0.0.1")
    a, b = load_trials(local.store), load_trials(remote.store)
    pd.testing.assert_frame_equal(_cells(a), _cells(b))
    assert a["x0"].tolist() == b["x0"].tolist()
    assert b["status"].isin(["converged", "max_iterations", "infeasible", "solver_error"]).all()


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("impc_framework.baselines.nmpc") is None,
    reason="the NMPC baseline (impc_framework.baselines.nmpc) is not there yet",
)
def test_sweep_runs_nmpc_beside_impc(unicycle, tmp_path):
    grid = Grid(methods=("impc", "nmpc"), horizons=(4,), mcbfs=(2,), gammas=(0.4,))
    states = StateSet.from_csv(PAPER_STATES, unicycle.model)
    states = StateSet(states.states[:10], states.source)
    result = run_sweep(
        "unicycle",
        grid,
        states,
        store=tmp_path / "n.sqlite",
        workers=2,
        block_size=5,
        progress=False,
    )
    trials = load_trials(result.store)
    nmpc = trials[trials["method"] == "nmpc"]
    assert len(nmpc) == 10 and nmpc["solver"].eq("ipopt").all()
    applied = nmpc[nmpc["status"].isin(["converged", "max_iterations"])]
    assert len(applied) > 0 and (applied["time_s"] > 0).all()
    assert set(summarize(result.store)["method"]) == {"impc", "nmpc"}


@pytest.mark.slow
def test_cli_bench_run_summary_and_export(tmp_path):
    store = tmp_path / "cli.sqlite"
    runner = CliRunner()
    run = runner.invoke(
        app,
        [
            "bench",
            "unicycle",
            "--quick",
            "--methods",
            "impc",
            "--states",
            "6",
            "--workers",
            "1",
            "--store",
            str(store),
            "--no-progress",
        ],
    )
    assert run.exit_code == 0, run.output
    assert "12 new trials" in run.output
    for fmt in ("csv", "parquet"):
        out = tmp_path / f"t.{fmt}"
        result = runner.invoke(
            app, ["bench", "export", str(store), "--format", fmt, "--out", str(out)]
        )
        assert result.exit_code == 0, result.output
        frame = pd.read_csv(out) if fmt == "csv" else pd.read_parquet(out)
        assert len(frame) == 12
    assert runner.invoke(app, ["bench", "summary", str(store)]).exit_code == 0
    bad = runner.invoke(
        app,
        [
            "bench",
            "unicycle",
            "--states",
            "3",
            "--states-file",
            str(PAPER_STATES),
            "--store",
            str(store),
        ],
    )
    assert bad.exit_code == 2 and "states" in bad.output
    bad = runner.invoke(app, ["bench", "export", str(store), "--format", "xlsx"])
    assert bad.exit_code == 2
    # Every command has ended: nothing but the store and the exports in the folder.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cli.sqlite", "t.csv", "t.parquet"]
