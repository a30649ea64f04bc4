"""The results store: one embedded SQLite file, written by the sweep's client alone.

Tables: ``trials`` (one row per configuration × state, ``UNIQUE(config_id, state_index)``),
``configs`` (what each ``config_id`` means, with the resolved spec), ``states`` (the store's
state set: one store, one set), ``compiles`` (the one-off build time per configuration and
worker, excluded from trials), ``runs`` (settings, versions, machine of every start).

Rows of a block are committed in one transaction as the block arrives, in WAL mode with
``synchronous=FULL``, and inserted with ``INSERT OR IGNORE``: a sweep killed at any moment
keeps every committed trial, and started again it computes only the missing pairs and can
never write one twice.
"""

from __future__ import annotations

import fcntl
import json
import sqlite3
import urllib.parse
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from impc_framework.bench.sampling import StateSet
from impc_framework.bench.worker import BlockResult
from impc_framework.errors import SpecError
from impc_framework.fileio import SQLITE_MAGIC, atomic_path, guard_output
from impc_framework.provenance import machine, now, versions

DEFAULT_STORE = Path("reports") / "bench.sqlite"

# Columns a block row carries (the worker's), in insertion order after the fixed ones.
_TRIAL_COLUMNS = (
    "state_index",
    "status",
    "qp_status",
    "iterations",
    "qp_iterations",
    "time_s",
    "solver_time_s",
    "u0",
    "h_min",
    "message",
    "created_at",
)
# Columns the client adds from the configuration, the state set and the run.
_CONFIG_COLUMNS = (
    "spec",
    "method",
    "solver",
    "horizon",
    "mcbf",
    "gamma",
    "policy",
    "accuracy",
    "nlp_solver",
    "variant",
)
# Columns added after the first stores were written: (table, column) → SQL type. Older stores
# get them on opening; NULL where unknown (``nlp_solver`` is known: old NMPC rows were IPOPT's).
_ADDED_COLUMNS = {
    ("configs", "nlp_solver"): "TEXT",
    ("configs", "variant"): "TEXT",
    ("trials", "nlp_solver"): "TEXT",
    ("trials", "variant"): "TEXT",
}
_ADDED_NAMES = {column for _, column in _ADDED_COLUMNS}

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_id INTEGER PRIMARY KEY AUTOINCREMENT,
    started_at TEXT NOT NULL, finished_at TEXT, status TEXT NOT NULL,
    spec TEXT NOT NULL, spec_document TEXT NOT NULL, settings TEXT NOT NULL,
    versions TEXT NOT NULL, machine TEXT NOT NULL,
    planned INTEGER, inserted INTEGER, wall_time_s REAL
);
CREATE TABLE IF NOT EXISTS configs (
    config_id TEXT PRIMARY KEY, spec TEXT NOT NULL, spec_hash TEXT NOT NULL,
    method TEXT NOT NULL, solver TEXT NOT NULL, horizon INTEGER NOT NULL, mcbf INTEGER NOT NULL,
    gamma REAL NOT NULL, policy TEXT NOT NULL, accuracy TEXT NOT NULL, resolved TEXT NOT NULL,
    nlp_solver TEXT, variant TEXT
);
CREATE TABLE IF NOT EXISTS states (
    state_index INTEGER PRIMARY KEY, x0 TEXT NOT NULL, source TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS compiles (
    run_id INTEGER NOT NULL, config_id TEXT NOT NULL, worker TEXT NOT NULL,
    compile_time_s REAL NOT NULL, created_at TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS trials (
    config_id TEXT NOT NULL, state_index INTEGER NOT NULL, run_id INTEGER NOT NULL,
    spec TEXT NOT NULL, method TEXT NOT NULL, solver TEXT NOT NULL, horizon INTEGER NOT NULL,
    mcbf INTEGER NOT NULL, gamma REAL NOT NULL, policy TEXT NOT NULL, accuracy TEXT NOT NULL,
    status TEXT NOT NULL, qp_status TEXT, iterations INTEGER NOT NULL, qp_iterations INTEGER,
    time_s REAL, solver_time_s REAL, x0 TEXT NOT NULL, u0 TEXT, h_min REAL, seed INTEGER,
    message TEXT, worker TEXT, created_at TEXT NOT NULL, nlp_solver TEXT, variant TEXT,
    UNIQUE (config_id, state_index)
);
"""


def _add_columns(conn: sqlite3.Connection) -> None:
    """Bring a store written by an older version up to the current columns (in place)."""
    for (table, column), kind in _ADDED_COLUMNS.items():
        present = {row[1] for row in conn.execute(f"PRAGMA table_info({table})")}
        if column not in present:
            conn.execute(f"ALTER TABLE {table} ADD COLUMN {column} {kind}")
            if column == "nlp_solver":
                conn.execute(f"UPDATE {table} SET nlp_solver = solver WHERE method = 'nmpc'")


def _value(row: Mapping[str, Any], column: str) -> Any:
    """``row[column]``; an added column may be absent (a caller that predates it): NULL."""
    return row.get(column) if column in _ADDED_NAMES else row[column]


def _known_columns(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with the added columns (text or ``None``), also from a store that lacks them."""
    if "nlp_solver" not in df:
        df["nlp_solver"] = df["solver"].where(df["method"] == "nmpc", None)
    if "variant" not in df:
        df["variant"] = None
    for col in ("nlp_solver", "variant"):
        # pandas reads SQL NULLs as None or NaN depending on the column's other values.
        df[col] = pd.Series(
            [v if isinstance(v, str) else None for v in df[col]], index=df.index, dtype=object
        )
    return df


def state_json(x: np.ndarray) -> str:
    """``x: (n,)`` as JSON; ``json`` writes floats with ``repr``, which round-trips exactly."""
    return json.dumps([float(v) for v in np.asarray(x, dtype=float).ravel()])


# The tables a store must hold; any other SQLite file is someone else's data.
_STORE_TABLES = {"runs", "configs", "states", "compiles", "trials"}


def _connect(path: Path) -> sqlite3.Connection:
    conn = sqlite3.connect(path, timeout=60.0)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=FULL")
    return conn


def _check_store(conn: sqlite3.Connection, path: Path, *, empty_ok: bool) -> None:
    """Refuse a corrupt file or one of another schema before reading or writing a row.

    ``quick_check`` reads every page (it skips only the index/table cross-checks), so a
    truncated or overwritten store is found here, not halfway through a sweep.
    """
    try:
        problems = [row[0] for row in conn.execute("PRAGMA quick_check(5)")]
        tables = {row[0] for row in conn.execute("SELECT name FROM sqlite_master")}
    except sqlite3.DatabaseError as exc:
        raise SpecError("store", str(path), f"is not a readable SQLite store ({exc})") from None
    if problems != ["ok"]:
        raise SpecError("store", str(path), f"is corrupt (quick_check: {'; '.join(problems)})")
    tables = {t for t in tables if not t.startswith("sqlite_")}
    if empty_ok and not tables:
        return
    missing = sorted(_STORE_TABLES - tables)
    if missing:
        raise SpecError(
            "store",
            str(path),
            f"is a SQLite file of another schema (no table {', '.join(missing)}); "
            "pass a store written by `impc bench`",
        )


def open_readonly(path: str | Path, *, empty_ok: bool = False) -> sqlite3.Connection:
    """A read-only connection to an existing, intact store (schema and ``quick_check`` tested).

    Raises :class:`SpecError` (field ``store``) for a missing path, a directory, a file that
    is not SQLite, a corrupt file or a foreign schema (``empty_ok``: a database without
    tables passes); nothing is ever written to the file.
    """
    path = Path(path)
    if not path.is_file():
        raise SpecError("store", str(path), "is a directory" if path.is_dir() else "no such file")
    with path.open("rb") as fh:
        if fh.read(len(SQLITE_MAGIC)) != SQLITE_MAGIC:
            raise SpecError("store", str(path), "is not a SQLite file (refusing to touch it)")
    uri = f"file:{urllib.parse.quote(str(path.resolve()))}?mode=ro"
    conn = sqlite3.connect(uri, uri=True, timeout=60.0)
    try:
        _check_store(conn, path, empty_ok=empty_ok)
    except BaseException:
        conn.close()
        raise
    return conn


class TrialStore:
    """The writer of a store file (the sweep's client); holds an exclusive lock while open.

    Raises :class:`SpecError` (field ``store``) when another sweep holds the lock.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise SpecError("store", str(self.path), "is a directory; give a file path")
        # An existing file is checked before anything (a lock file included) is written.
        if self.path.exists() and self.path.stat().st_size:
            open_readonly(self.path, empty_ok=True).close()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Keyed on the resolved file: through a symlink the same store takes the same lock.
        real = self.path.resolve()
        self._lock = open(real.with_name(real.name + ".lock"), "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            self._lock.close()
            raise SpecError(
                "store",
                str(self.path),
                "another sweep is writing to this store; wait for it or pass another --store",
            ) from exc
        self.conn = _connect(self.path)
        with self.conn:
            self.conn.executescript(_SCHEMA)
            _add_columns(self.conn)
            # The lock is ours, so a run still marked running died without saying so.
            self.conn.execute("UPDATE runs SET status = 'interrupted' WHERE status = 'running'")

    def __enter__(self) -> TrialStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection and release the lock."""
        self.conn.close()
        self._lock.close()

    def trial_count(self) -> int:
        """Rows in ``trials``."""
        return int(self.conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0])

    def begin_run(
        self,
        spec_name: str,
        spec_document: Mapping[str, Any],
        settings: Mapping[str, Any],
        planned: int,
    ) -> int:
        """Record a start with its settings, versions and machine; returns the ``run_id``."""
        with self.conn:
            cur = self.conn.execute(
                "INSERT INTO runs (started_at, status, spec, spec_document, settings, versions, "
                "machine, planned) VALUES (?, 'running', ?, ?, ?, ?, ?, ?)",
                (
                    now(),
                    spec_name,
                    json.dumps(spec_document, sort_keys=True, default=str),
                    json.dumps(settings, sort_keys=True, default=str),
                    json.dumps(versions()),
                    json.dumps(machine()),
                    planned,
                ),
            )
        return int(cur.lastrowid)

    def end_run(self, run_id: int, status: str, inserted: int, wall_time_s: float) -> None:
        """Mark a run ``completed``, ``interrupted`` or ``failed``."""
        with self.conn:
            self.conn.execute(
                "UPDATE runs SET finished_at = ?, status = ?, inserted = ?, wall_time_s = ? "
                "WHERE run_id = ?",
                (now(), status, inserted, wall_time_s, run_id),
            )

    def add_states(self, state_set: StateSet) -> list[str]:
        """Register the sweep's states and return them as JSON (``x0``), one per index.

        Raises :class:`SpecError` if the store holds a different state under the same index:
        a store has one state set (a longer sample of the same seed extends it).
        """
        encoded = [state_json(x) for x in state_set.states]
        stored = dict(self.conn.execute("SELECT state_index, x0 FROM states"))
        clash = [i for i, x in enumerate(encoded) if i in stored and stored[i] != x]
        if clash:
            raise SpecError(
                "states",
                state_set.source,
                f"differ from the states this store was run with (index {clash[0]}, "
                f"and {len(clash) - 1} more); pass the same states or another --store",
            )
        with self.conn:
            self.conn.executemany(
                "INSERT OR IGNORE INTO states (state_index, x0, source) VALUES (?, ?, ?)",
                [(i, x, state_set.source) for i, x in enumerate(encoded) if i not in stored],
            )
        return encoded

    def add_configs(self, rows: Iterable[Mapping[str, Any]]) -> None:
        """Describe configurations (``config_id`` … ``resolved``); existing ids are kept."""
        cols = ("config_id", "spec", "spec_hash", *_CONFIG_COLUMNS[1:], "resolved")
        with self.conn:
            self.conn.executemany(
                f"INSERT OR IGNORE INTO configs ({', '.join(cols)}) "
                f"VALUES ({', '.join('?' * len(cols))})",
                [tuple(_value(row, c) for c in cols) for row in rows],
            )

    def finished(self) -> set[tuple[str, int]]:
        """The ``(config_id, state_index)`` pairs already stored."""
        return set(self.conn.execute("SELECT config_id, state_index FROM trials"))

    def add_block(
        self,
        run_id: int,
        block: BlockResult,
        config: Mapping[str, Any],
        x0: list[str],
        seed: int | None,
    ) -> int:
        """Insert a block's trials in one transaction; returns how many rows were new.

        ``config`` holds the values of ``spec, method, …, accuracy, nlp_solver, variant`` for
        ``block.config_id`` (the last two may be absent: NULL).
        """
        cols = ("config_id", "run_id", *_CONFIG_COLUMNS, "x0", "seed", "worker", *_TRIAL_COLUMNS)
        fixed = (block.config_id, run_id, *(_value(config, c) for c in _CONFIG_COLUMNS))
        values = [
            (*fixed, x0[row["state_index"]], seed, block.worker, *(row[c] for c in _TRIAL_COLUMNS))
            for row in block.rows
        ]
        with self.conn:
            before = self.conn.total_changes
            self.conn.executemany(
                f"INSERT OR IGNORE INTO trials ({', '.join(cols)}) "
                f"VALUES ({', '.join('?' * len(cols))})",
                values,
            )
            inserted = self.conn.total_changes - before
            if block.compile_time_s is not None:
                self.conn.execute(
                    "INSERT INTO compiles (run_id, config_id, worker, compile_time_s, created_at)"
                    " VALUES (?, ?, ?, ?, ?)",
                    (run_id, block.config_id, block.worker, block.compile_time_s, now()),
                )
        return inserted


def _read_table(store: str | Path, query: str) -> pd.DataFrame:
    conn = open_readonly(store)
    try:
        return pd.read_sql_query(query, conn)
    finally:
        conn.close()


def load_trials(store: str | Path, *, decode: bool = True) -> pd.DataFrame:
    """Every trial of a store, ordered by configuration and state.

    With ``decode``, ``x0`` and ``u0`` are lists of floats (``None`` where no input was
    applied); otherwise the stored JSON text. Readable while a sweep writes (WAL).
    ``nlp_solver`` is the NMPC's NLP solver (``None`` for iMPC); ``variant`` the NMPC's
    formulation (``None`` in stores written before it was recorded), or the iMPC's dynamics
    linearization (``None`` for ``previous-iterate``, see :class:`BenchConfig`).
    """
    df = _known_columns(_read_table(store, "SELECT * FROM trials ORDER BY config_id, state_index"))
    if decode:
        for col in ("x0", "u0"):
            # pandas reads SQL NULLs as None or NaN depending on the column's other values.
            df[col] = [json.loads(v) if isinstance(v, str) else None for v in df[col]]
    return df


def load_runs(store: str | Path) -> pd.DataFrame:
    """The ``runs`` table: one row per start, settings/versions/machine as JSON text."""
    return _read_table(store, "SELECT * FROM runs ORDER BY run_id")


def load_compiles(store: str | Path) -> pd.DataFrame:
    """One-off build times per configuration and worker (excluded from every trial)."""
    return _read_table(store, "SELECT * FROM compiles ORDER BY run_id, config_id")


EXPORT_FORMATS = ("csv", "parquet")


def export_trials(
    store: str | Path, fmt: str = "csv", out: str | Path | None = None, *, force: bool = False
) -> Path:
    """Write the ``trials`` table to CSV (``x0``/``u0`` as JSON text) or Parquet (lists).

    ``out`` defaults to the store's path with the suffix ``.trials.<fmt>``. It is written
    atomically, and refused when it resolves to the store (or its ``-wal``/``-shm``/lock
    files) and, unless ``force``, when it is any other existing SQLite file.
    """
    if fmt not in EXPORT_FORMATS:
        raise SpecError("format", fmt, f"must be one of {', '.join(EXPORT_FORMATS)}")
    store = Path(store)
    out = Path(out) if out is not None else store.with_suffix(f".trials.{fmt}")
    guard_output(out, "out", inputs=[store], force=force)
    trials = load_trials(store, decode=fmt != "csv")
    with atomic_path(out) as tmp:
        if fmt == "csv":
            trials.to_csv(tmp, index=False)
        else:
            trials.to_parquet(tmp, index=False)
    return out
