"""Importing an export: the store it rebuilds, merging, idempotence, and what is refused."""

from __future__ import annotations

import hashlib
import json
import sqlite3
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from impc_framework.bench import (
    Grid,
    StateSet,
    TrialStore,
    export_trials,
    import_trials,
    load_compiles,
    load_runs,
    load_trials,
    run_sweep,
    summarize,
)
from impc_framework.bench.worker import ERROR, BlockResult, error_trial
from impc_framework.cli import app
from impc_framework.errors import StoreError
from tests.benchrows import config_row

pytestmark = pytest.mark.slow

GRID = Grid(methods=("impc", "nmpc"), horizons=(4,), mcbfs=(2,), gammas=(0.4,))
STATES, SEED = 3, 5
# A trial whose controller raised: the NULLs and empty texts a CSV export has to tell apart.
ERROR_CONFIG = config_row(
    "impc-osqp/N4/m2/g0.4/paper/low/0123456789", spec="unicycle", spec_hash="0123456789"
)
ERROR_ROW = error_trial("RuntimeError: a bug", "2026-01-01T00:00:00+00:00")


def _table(store: Path, table: str) -> list[tuple]:
    conn = sqlite3.connect(store)
    try:
        return conn.execute(f"SELECT * FROM {table} ORDER BY 1, 2").fetchall()
    finally:
        conn.close()


def _configs(store: Path) -> pd.DataFrame:
    conn = sqlite3.connect(store)
    try:
        df = pd.read_sql_query("SELECT * FROM configs ORDER BY config_id", conn)
    finally:
        conn.close()
    return df.drop(columns="resolved")


@pytest.fixture(scope="module")
def swept(tmp_path_factory, unicycle) -> dict[str, Path]:
    """A real sweep (iMPC and NMPC at N = 4) with an error trial, and its two exports."""
    root = tmp_path_factory.mktemp("import")
    store = root / "swept.sqlite"
    states = StateSet.sample(unicycle.model, STATES, seed=SEED)
    run_sweep("unicycle", GRID, states, store=store, workers=1, block_size=2, progress=False)
    with TrialStore(store) as db:
        x0 = db.add_states(states)
        db.add_configs([ERROR_CONFIG])
        run = db.begin_run("unicycle", {}, {}, 1)
        block = BlockResult(
            ERROR_CONFIG["config_id"], ({"state_index": 1, **ERROR_ROW},), None, "w"
        )
        db.add_block(run, block, ERROR_CONFIG, x0, SEED)
        db.end_run(run, "completed", 1, 0.1)
    return {
        "store": store,
        **{fmt: export_trials(store, fmt, root / f"trials.{fmt}") for fmt in ("csv", "parquet")},
    }


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_an_import_rebuilds_the_trials_configs_and_states(swept, tmp_path, fmt):
    store = tmp_path / "imported.sqlite"
    result = import_trials(swept[fmt], store)
    original = load_trials(swept["store"], decode=False)
    assert (result.rows, result.trials_inserted, result.trials_skipped) == (len(original), 7, 0)
    assert (result.configs_inserted, result.states_inserted) == (3, STATES)
    imported = load_trials(store, decode=False)
    pd.testing.assert_frame_equal(imported, original)
    pd.testing.assert_frame_equal(load_trials(store), load_trials(swept["store"]))
    pd.testing.assert_frame_equal(summarize(store), summarize(swept["store"]))
    error = imported[imported["status"] == ERROR].iloc[0]
    assert pd.isna(error["u0"]) and error["qp_status"] == "" and np.isnan(error["time_s"])
    assert imported["nlp_solver"].tolist().count("ipopt") == STATES
    pd.testing.assert_frame_equal(_configs(store), _configs(swept["store"]))
    resolved = {json.loads(r[10])["imported_from"] for r in _table(store, "configs")}
    assert resolved == {str(swept[fmt])}
    assert [r[:2] for r in _table(store, "states")] == [
        r[:2] for r in _table(swept["store"], "states")
    ]
    assert {r[2] for r in _table(store, "states")} == {f"imported from {swept[fmt]}"}
    assert load_compiles(store).empty
    (run,) = load_runs(store).itertuples()
    # Above the exported store's two runs, which the trials still name.
    assert run.run_id == result.run_id == 3 and set(imported["run_id"]) == {1, 2}
    assert (run.status, run.planned, run.inserted) == ("completed", len(original), 7)
    settings = json.loads(run.settings)["import"]
    assert settings["sha256"] == hashlib.sha256(swept[fmt].read_bytes()).hexdigest()
    assert settings["run_ids"] == [1, 2] and settings["format"] == fmt
    assert "numpy" in json.loads(run.versions) and "cpu" in json.loads(run.machine)


def test_importing_twice_changes_nothing_but_the_runs_log(swept, tmp_path):
    store = tmp_path / "twice.sqlite"
    import_trials(swept["parquet"], store)
    tables = {t: _table(store, t) for t in ("trials", "configs", "states")}
    again = import_trials(swept["csv"], store)
    assert (again.trials_inserted, again.trials_skipped, again.conflicting) == (0, 7, 0)
    assert (again.configs_inserted, again.configs_skipped) == (0, 3)
    assert (again.states_inserted, again.states_skipped) == (0, STATES)
    assert {t: _table(store, t) for t in tables} == tables
    assert load_runs(store)["inserted"].tolist() == [7, 0]


def test_a_merge_adds_the_missing_trials_and_keeps_the_stored_ones(swept, tmp_path):
    full = pd.read_parquet(swept["parquet"])
    part = tmp_path / "part.parquet"
    full[full["method"] == "nmpc"].to_parquet(part, index=False)
    store = tmp_path / "merged.sqlite"
    first = import_trials(part, store)
    assert (first.trials_inserted, first.configs_inserted) == (STATES, 1)
    # One trial of the file differs from the stored one: the store keeps its own.
    changed = full.copy()
    nmpc = changed.index[changed["method"] == "nmpc"][0]
    changed.loc[nmpc, "time_s"] = 99.0
    edited = tmp_path / "edited.parquet"
    changed.to_parquet(edited, index=False)
    merged = import_trials(edited, store)
    assert (merged.trials_inserted, merged.trials_skipped, merged.conflicting) == (4, 3, 1)
    assert (merged.configs_inserted, merged.configs_skipped) == (2, 1)
    trials = load_trials(store, decode=False)
    pd.testing.assert_frame_equal(trials, load_trials(swept["store"], decode=False))
    assert 99.0 not in trials["time_s"].tolist()


def test_a_config_stored_with_other_columns_is_an_error_and_nothing_is_written(swept, tmp_path):
    store = tmp_path / "clash.sqlite"
    import_trials(swept["parquet"], store)
    before = {t: _table(store, t) for t in ("trials", "configs", "states", "runs")}
    frame = pd.read_parquet(swept["parquet"])
    rows = frame["accuracy"] == "mid"
    cid = frame.loc[rows, "config_id"].iloc[0]
    frame.loc[rows, "accuracy"] = "high"
    frame["state_index"] += 100  # new trials and states, which must not be written either
    other = tmp_path / "other.parquet"
    frame.to_parquet(other, index=False)
    with pytest.raises(StoreError, match="accuracy") as info:
        import_trials(other, store)
    assert info.value.field == "config_id" and cid in str(info.value)
    assert {t: _table(store, t) for t in before} == before
    frame.loc[frame.index[rows][0], "accuracy"] = "mid"
    frame.to_parquet(other, index=False)
    with pytest.raises(StoreError, match="rows of different accuracy"):
        import_trials(other, tmp_path / "fresh.sqlite")
    assert not (tmp_path / "fresh.sqlite").exists()


def test_a_failure_after_the_inserts_leaves_the_store_as_it_was(swept, tmp_path, monkeypatch):
    store = tmp_path / "half.sqlite"
    part = tmp_path / "part.parquet"
    full = pd.read_parquet(swept["parquet"])
    full[full["method"] == "nmpc"].to_parquet(part, index=False)
    import_trials(part, store)
    before = {t: _table(store, t) for t in ("trials", "configs", "states", "runs")}

    def broken() -> dict:
        raise RuntimeError("the disk filled up")

    # ``versions`` is read for the runs row, after every trial, config and state is inserted.
    monkeypatch.setattr("impc_framework.bench.store.versions", broken)
    with pytest.raises(RuntimeError, match="disk"):
        import_trials(swept["parquet"], store)
    assert {t: _table(store, t) for t in before} == before


def test_other_states_under_the_same_index_are_an_error(swept, tmp_path):
    store = tmp_path / "states.sqlite"
    import_trials(swept["parquet"], store)
    frame = pd.read_parquet(swept["parquet"])
    frame["x0"] = [np.asarray(x) + 1.0 for x in frame["x0"]]
    frame["config_id"] = frame["config_id"].str.replace("/N4/", "/N5/")
    shifted = tmp_path / "shifted.parquet"
    frame.to_parquet(shifted, index=False)
    with pytest.raises(StoreError, match="differ from the states of this store") as info:
        import_trials(shifted, store)
    assert info.value.field == "states"


def _write_csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_bad_files_are_refused_with_one_line_naming_them(swept, tmp_path):
    csv = swept["csv"].read_text()
    header, first, *_ = csv.splitlines()
    fields = first.split(",")
    bad_value = ",".join([*fields[:13], "many", *fields[14:]])  # iterations
    cases = [
        (tmp_path / "nothere.csv", "file", "no such file"),
        (tmp_path, "file", "is a directory"),
        (swept["store"], "file", "is a SQLite file"),
        (_write_csv(tmp_path / "t.xlsx", csv), "file", "unknown format"),
        (_write_csv(tmp_path / "cols.csv", "config_id,state_index\nc,0\n"), "file", "x0"),
        (
            _write_csv(tmp_path / "extra.csv", csv.replace("variant", "variant,more", 1)),
            "file",
            "more",
        ),
        (_write_csv(tmp_path / "value.csv", f"{header}\n{bad_value}\n"), "iterations", "row 1"),
        (_write_csv(tmp_path / "bad.parquet", "not parquet\n"), "file", "readable parquet"),
        (
            _write_csv(tmp_path / "twice.csv", f"{header}\n{first}\n{first}\n"),
            "state_index",
            "twice",
        ),
        (
            _write_csv(tmp_path / "id.csv", f"{header}\n{first.replace(fields[0], 'c', 1)}\n"),
            "config_id",
            "spec hash",
        ),
    ]
    for path, field, needle in cases:
        with pytest.raises(StoreError) as info:
            import_trials(path, tmp_path / "new.sqlite")
        message = str(info.value)
        assert info.value.field == field and needle in message and "\n" not in message, message
    assert not (tmp_path / "new.sqlite").exists()
    with pytest.raises(StoreError, match="is the file being imported") as info:
        import_trials(swept["csv"], swept["csv"])
    assert info.value.field == "store"


def test_the_cli_refuses_a_locked_store_and_a_sweep_resumes_into_an_import(
    swept, tmp_path, unicycle
):
    runner = CliRunner()
    store = tmp_path / "cli.sqlite"
    with TrialStore(store):
        locked = runner.invoke(
            app, ["bench", "import", str(swept["parquet"]), "--store", str(store)]
        )
    assert locked.exit_code == 2 and "another sweep" in locked.output
    assert load_trials(store).empty
    done = runner.invoke(app, ["bench", "import", str(swept["parquet"]), "--store", str(store)])
    assert done.exit_code == 0, done.output
    assert "7 trials inserted, 0 already stored" in done.output
    assert "3 configs inserted" in done.output and "compiles" in done.output
    resumed = runner.invoke(
        app,
        [
            *("bench", "run", "unicycle", "--methods", "impc,nmpc", "--solvers", "osqp"),
            *("--horizons", "4"),
            *("--mcbf", "2", "--gamma", "0.4", "--states", str(STATES), "--seed", str(SEED)),
            *("--workers", "1", "--store", str(store), "--no-progress"),
        ],
    )
    assert resumed.exit_code == 0, resumed.output
    assert f"0 new trials, {2 * STATES} already stored" in resumed.output
    # A longer grid computes only what the import did not bring: iMPC at N = 8.
    extended = run_sweep(
        "unicycle",
        Grid(methods=("impc",), horizons=(4, 8), mcbfs=(2,), gammas=(0.4,)),
        StateSet.sample(unicycle.model, STATES, seed=SEED),
        store=store,
        workers=1,
        progress=False,
    )
    assert (extended.skipped, extended.inserted) == (STATES, STATES)
    trials = load_trials(store)
    assert len(trials) == 7 + STATES and trials["run_id"].max() == extended.run_id
