"""The results store: one embedded SQLite file, written by the sweep's client alone.

Tables: ``trials`` (one row per configuration × state, ``UNIQUE(config_id, state_index)``),
``configs`` (what each ``config_id`` means, with the resolved spec), ``states`` (the store's
state set: one store, one set), ``compiles`` (the one-off build time per configuration and
worker, excluded from trials), ``runs`` (settings, versions, machine of every start).

Rows of a block are committed in one transaction as the block arrives, in WAL mode with
``synchronous=FULL``, and inserted with ``INSERT OR IGNORE``: a sweep killed at any moment
keeps every committed trial, and started again it computes only the missing pairs and can
never write one twice.

:func:`export_trials` writes the ``trials`` table to CSV or Parquet; :func:`import_trials`
rebuilds a store (or adds to one) from such a file, so a committed export can be extended.
"""

from __future__ import annotations

import fcntl
import functools
import hashlib
import json
import math
import os
import sqlite3
import time
import urllib.parse
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from impc_framework import limits
from impc_framework.bench.sampling import StateSet
from impc_framework.bench.worker import BlockResult
from impc_framework.errors import SpecError, StoreError
from impc_framework.fileio import SQLITE_MAGIC, atomic_path, file_kind, guard_output, is_sqlite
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
    "plan_cost",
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
    ("trials", "plan_cost"): "REAL",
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
    plan_cost REAL,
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
    if "plan_cost" not in df:
        df["plan_cost"] = np.nan
    for col in ("nlp_solver", "variant"):
        # pandas reads SQL NULLs as None or NaN depending on the column's other values.
        df[col] = pd.Series(
            [v if isinstance(v, str) else None for v in df[col]], index=df.index, dtype=object
        )
    return df


def state_json(x: np.ndarray) -> str:
    """Encode a state or input as the store's JSON text (a list of floats).

    ``json`` writes floats with ``repr``, which round-trips exactly.

    Parameters
    ----------
    x : (n,) ndarray
        The vector (any array is flattened).

    Returns
    -------
    str
        ``"[x_0, x_1, …]"``.
    """
    return json.dumps([float(v) for v in np.asarray(x, dtype=float).ravel()])


# The tables a store must hold; any other SQLite file is someone else's data.
_STORE_TABLES = {"runs", "configs", "states", "compiles", "trials"}
# How long a reader waits for a lock another connection holds (s) before calling the store busy.
_BUSY_WAIT_S = 10.0


def _busy(exc: sqlite3.Error) -> bool:
    return isinstance(exc, sqlite3.OperationalError) and "locked" in str(exc)


def _busy_error(path: Path) -> StoreError:
    return StoreError(
        "store",
        str(path),
        f"is busy: another connection has held a lock on it for {_BUSY_WAIT_S:g} s; "
        "try again when it is done",
    )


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
        if _busy(exc):
            raise _busy_error(path) from None
        if "readonly" in str(exc):
            raise StoreError(
                "store",
                str(path),
                "is read-only, and SQLite writes the -shm file beside a WAL store even to read "
                "it; make the store (and its folder) writable",
            ) from None
        raise StoreError("store", str(path), f"is not a readable SQLite store ({exc})") from None
    if problems != ["ok"]:
        # quick_check's findings span lines; the error is one.
        found = "; ".join(" ".join(str(p).split()) for p in problems)
        raise StoreError("store", str(path), f"is corrupt (quick_check: {found})")
    tables = {t for t in tables if not t.startswith("sqlite_")}
    if empty_ok and not tables:
        return
    missing = sorted(_STORE_TABLES - tables)
    if missing:
        raise StoreError(
            "store",
            str(path),
            f"is a SQLite file of another schema (no table {', '.join(missing)}); "
            "pass a store written by `impc bench`",
        )


def open_readonly(path: str | Path, *, empty_ok: bool = False) -> sqlite3.Connection:
    """Open a query-only connection to an existing, intact store; nothing is written to it.

    The schema is checked and SQLite's ``quick_check`` run before the connection is returned.

    Parameters
    ----------
    path : str or Path
        The store file.
    empty_ok : bool
        Also accept a SQLite database without any table.

    Returns
    -------
    sqlite3.Connection
        A connection with ``query_only`` on; the caller closes it.

    Raises
    ------
    StoreError
        Field ``store``: a missing path, a directory or device, a file that is not SQLite, a
        corrupt or read-only one, a foreign schema, or one locked for longer than the wait.
    """
    path = Path(path)
    kind = file_kind(path)
    if kind is not None or not path.is_file():
        raise StoreError("store", str(path), f"is {kind}" if kind else "no such file")
    with path.open("rb") as fh:
        if fh.read(len(SQLITE_MAGIC)) != SQLITE_MAGIC:
            raise StoreError("store", str(path), "is not a SQLite file (refusing to touch it)")
    # Opened for writing but refusing every write (query_only): a read-only connection
    # cannot remove the WAL's -wal and -shm files when it is the last to close, this one does
    # (having nothing to checkpoint after the writer's close, it leaves the store unchanged).
    uri = f"file:{urllib.parse.quote(str(path.resolve()))}?mode=rw"
    conn = sqlite3.connect(uri, uri=True, timeout=_BUSY_WAIT_S)
    try:
        conn.execute("PRAGMA query_only=ON")
        _check_store(conn, path, empty_ok=empty_ok)
    except BaseException:
        conn.close()
        raise
    return conn


class TrialStore:
    """The writer of a store file (the sweep's client); holds an exclusive lock while open.

    Opening creates the file, its folder and the tables as needed, adds the columns of newer
    versions to an older store, and marks runs left ``running`` as ``interrupted``. The lock is
    an ``flock`` on the store file itself, so it belongs to the file's identity (device and
    inode), not to a path: through a symbolic or hard link the same store takes the same lock.
    (SQLite's own locks are POSIX record locks, which ``flock`` leaves alone on a local file
    system.)

    Parameters
    ----------
    path : str or Path
        The store file; created with its folder if absent.

    Raises
    ------
    StoreError
        Field ``store``: when another sweep holds the lock, when the path is not a regular
        file, is read-only, or is an existing file that :func:`open_readonly` refuses.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        kind = file_kind(self.path)
        if kind is not None:
            raise StoreError("store", str(self.path), f"is {kind}; give a file path")
        if self.path.exists() and not os.access(self.path, os.W_OK):
            raise StoreError(
                "store",
                str(self.path),
                "is read-only; a sweep writes to its store: pass another --store or make it "
                "writable",
            )
        # An existing file is checked before anything is written.
        if self.path.exists() and self.path.stat().st_size:
            open_readonly(self.path, empty_ok=True).close()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.path, "ab")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            self._lock.close()
            raise StoreError(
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
        """Close the connection and release the lock, leaving no file beside the store.

        SQLite removes ``-wal``/``-shm`` when the last connection closes (a reader still
        open does it, see :func:`open_readonly`); the lock is the store file's own ``flock``.
        """
        self.conn.close()
        self._lock.close()

    def trial_count(self) -> int:
        """Count the rows of ``trials``.

        Returns
        -------
        int
            The number of stored trials.
        """
        return int(self.conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0])

    def begin_run(
        self,
        spec_name: str,
        spec_document: Mapping[str, Any],
        settings: Mapping[str, Any],
        planned: int,
    ) -> int:
        """Record a start (status ``running``) with its settings, versions and machine.

        Parameters
        ----------
        spec_name : str
            The spec's name.
        spec_document : mapping
            The spec's document, stored as JSON.
        settings : mapping
            The run's settings (grid, states, executor, …), stored as JSON.
        planned : int
            Trials in the run's grid × states.

        Returns
        -------
        int
            The new ``run_id``.
        """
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
        """Mark a run ``completed``, ``interrupted`` or ``failed``, with its end time and counts.

        Parameters
        ----------
        run_id : int
            The run, as :meth:`begin_run` returned it.
        status : str
            ``completed``, ``interrupted`` or ``failed``.
        inserted : int
            Trials the run added.
        wall_time_s : float
            Its wall time (s).
        """
        with self.conn:
            self.conn.execute(
                "UPDATE runs SET finished_at = ?, status = ?, inserted = ?, wall_time_s = ? "
                "WHERE run_id = ?",
                (now(), status, inserted, wall_time_s, run_id),
            )

    def add_states(self, state_set: StateSet) -> list[str]:
        """Register the sweep's states and return them as JSON (``x0``), one per index.

        Parameters
        ----------
        state_set : StateSet
            The sweep's states; row ``i`` is ``state_index`` ``i``.

        Returns
        -------
        list of str
            :func:`state_json` of every state, in index order.

        Raises
        ------
        StoreError
            Field ``states``, if the store holds a different state under the same index: a
            store has one state set (a longer sample of the same seed extends it).
        """
        encoded = [state_json(x) for x in state_set.states]
        stored = dict(self.conn.execute("SELECT state_index, x0 FROM states"))
        clash = [i for i, x in enumerate(encoded) if i in stored and stored[i] != x]
        if clash:
            raise StoreError(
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
        """Describe configurations in ``configs``; an id already stored keeps its row.

        Parameters
        ----------
        rows : iterable of mapping
            One mapping per configuration with ``config_id``, ``spec``, ``spec_hash``,
            ``method``, ``solver``, ``horizon``, ``mcbf``, ``gamma``, ``policy``, ``accuracy``
            and ``resolved`` (the resolved spec as JSON); ``nlp_solver`` and ``variant`` may be
            absent (NULL).
        """
        cols = ("config_id", "spec", "spec_hash", *_CONFIG_COLUMNS[1:], "resolved")
        with self.conn:
            self.conn.executemany(
                f"INSERT OR IGNORE INTO configs ({', '.join(cols)}) "
                f"VALUES ({', '.join('?' * len(cols))})",
                [tuple(_value(row, c) for c in cols) for row in rows],
            )

    def finished(self) -> set[tuple[str, int]]:
        """List the trials already stored.

        Returns
        -------
        set of (str, int)
            Their ``(config_id, state_index)`` pairs.
        """
        return set(self.conn.execute("SELECT config_id, state_index FROM trials"))

    def add_block(
        self,
        run_id: int,
        block: BlockResult,
        config: Mapping[str, Any],
        x0: list[str],
        seed: int | None,
    ) -> int:
        """Insert a block's trials (and its build time, if any) in one transaction.

        A pair already stored is left as it is (``INSERT OR IGNORE``).

        Parameters
        ----------
        run_id : int
            The run that computed the block.
        block : BlockResult
            The worker's trials of one configuration.
        config : mapping
            The values of ``spec, method, …, accuracy, nlp_solver, variant`` for
            ``block.config_id`` (the last two may be absent: NULL).
        x0 : list of str
            The states as JSON, by ``state_index`` (as :meth:`add_states` returned them).
        seed : int or None
            The states' sampler seed (``None`` for a file).

        Returns
        -------
        int
            How many trials were new.
        """
        cols = ("config_id", "run_id", *_CONFIG_COLUMNS, "x0", "seed", "worker", *_TRIAL_COLUMNS)
        fixed = (block.config_id, run_id, *(_value(config, c) for c in _CONFIG_COLUMNS))
        values = [
            (
                *fixed,
                x0[row["state_index"]],
                seed,
                block.worker,
                *(_value(row, c) for c in _TRIAL_COLUMNS),
            )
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
    except sqlite3.OperationalError as exc:
        if _busy(exc):
            raise _busy_error(Path(store)) from None
        raise
    finally:
        conn.close()


def load_trials(store: str | Path, *, decode: bool = True) -> pd.DataFrame:
    """Read every trial of a store, ordered by configuration and state.

    Readable while a sweep writes (WAL).

    Parameters
    ----------
    store : str or Path
        The store file.
    decode : bool
        Decode ``x0`` and ``u0`` from their JSON text into lists of floats.

    Returns
    -------
    DataFrame
        One row per trial, the ``trials`` columns. With ``decode``, ``x0`` and ``u0`` are lists
        of floats (``u0`` ``None`` where no input was applied); otherwise the stored JSON
        text. ``nlp_solver`` is the NMPC's NLP solver (``None`` for iMPC); ``variant`` the
        NMPC's formulation (``None`` in stores written before it was recorded), or the
        iMPC's dynamics linearization (``None`` for ``previous-iterate``, see
        :class:`BenchConfig`). ``plan_cost`` is the applied plan rolled out on the true
        dynamics and priced by Eq. (16a)'s weights (NaN without an input, and in stores
        written before it was recorded).

    Raises
    ------
    StoreError
        As :func:`open_readonly`, or when the store stays busy.
    """
    df = _known_columns(_read_table(store, "SELECT * FROM trials ORDER BY config_id, state_index"))
    if decode:
        for col in ("x0", "u0"):
            # pandas reads SQL NULLs as None or NaN depending on the column's other values.
            df[col] = [json.loads(v) if isinstance(v, str) else None for v in df[col]]
    return df


def load_runs(store: str | Path) -> pd.DataFrame:
    """Read the ``runs`` table: one row per start (or import), ordered by ``run_id``.

    Parameters
    ----------
    store : str or Path
        The store file.

    Returns
    -------
    DataFrame
        The ``runs`` columns; ``settings``, ``versions`` and ``machine`` as JSON text.

    Raises
    ------
    StoreError
        As :func:`open_readonly`, or when the store stays busy.
    """
    return _read_table(store, "SELECT * FROM runs ORDER BY run_id")


def load_compiles(store: str | Path) -> pd.DataFrame:
    """Read the one-off build times per configuration and worker (excluded from every trial).

    Parameters
    ----------
    store : str or Path
        The store file.

    Returns
    -------
    DataFrame
        The ``compiles`` table: ``run_id``, ``config_id``, ``worker``, ``compile_time_s``,
        ``created_at``, ordered by run and configuration.

    Raises
    ------
    StoreError
        As :func:`open_readonly`, or when the store stays busy.
    """
    return _read_table(store, "SELECT * FROM compiles ORDER BY run_id, config_id")


EXPORT_FORMATS = ("csv", "parquet")


def export_trials(
    store: str | Path, fmt: str = "csv", out: str | Path | None = None, *, force: bool = False
) -> Path:
    """Write the ``trials`` table to CSV (``x0``/``u0`` as JSON text) or Parquet (lists).

    The file is written atomically.

    Parameters
    ----------
    store : str or Path
        The store file.
    fmt : str
        ``csv`` or ``parquet``.
    out : str or Path, optional
        The file written; default the store's path with the suffix ``.trials.<fmt>``.
    force : bool
        Replace ``out`` even when it is an existing SQLite file other than the store.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    SpecError
        Field ``format`` for another ``fmt``; field ``out`` when it resolves to the store (or
        its ``-wal``/``-shm``/lock files), is not a regular file path, or, unless ``force``,
        is any other existing SQLite file.
    StoreError
        As :func:`load_trials`.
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


# The sweep writes these as '' (never NULL), so an empty CSV field is '' there; in every other
# nullable column of a CSV export an empty field is a NULL (pandas writes both as nothing).
_EMPTY_TEXT = ("qp_status", "message")
_VECTORS = ("x0", "u0")
# What a configs row holds beside its id and resolved spec, all of it in every trial row.
_CONFIG_KEYS = ("spec", "spec_hash", *_CONFIG_COLUMNS[1:])


@functools.cache
def _schema_columns(table: str) -> dict[str, tuple[str, bool]]:
    """``{column: (SQL type, NOT NULL)}`` of ``table`` in the current schema, in its order."""
    conn = sqlite3.connect(":memory:")
    try:
        conn.executescript(_SCHEMA)
        return {
            row[1]: (row[2], bool(row[3])) for row in conn.execute(f"PRAGMA table_info({table})")
        }
    finally:
        conn.close()


@dataclass(frozen=True)
class ImportResult:
    """What one :func:`import_trials` did.

    Parameters
    ----------
    store : Path
        The store imported into.
    run_id : int
        The ``runs`` row of the import.
    rows : int
        Trials in the file.
    trials_inserted : int
        Trials added.
    trials_skipped : int
        Trials of the file the store held already.
    conflicting : int
        How many of the skipped trials differ from the file's row (kept as the store holds
        them).
    configs_inserted : int
        Configurations added.
    configs_skipped : int
        Configurations of the file the store held already.
    states_inserted : int
        States added.
    states_skipped : int
        States of the file the store held already.
    wall_time_s : float
        Wall time of the import (s).
    """

    store: Path
    run_id: int
    rows: int
    trials_inserted: int
    trials_skipped: int
    conflicting: int
    configs_inserted: int
    configs_skipped: int
    states_inserted: int
    states_skipped: int
    wall_time_s: float


# ImportResult's fields that the runs row holds in its own columns.
_RUN_FIELDS = ("store", "run_id", "wall_time_s")


def _missing(value: Any) -> bool:
    return value is None or value is pd.NA or (isinstance(value, float) and math.isnan(value))


def _integer(value: Any) -> int | None:
    if _missing(value):
        return None
    if isinstance(value, bool | np.bool_):
        raise ValueError(value)
    if isinstance(value, str):
        try:
            return int(value)
        except ValueError:
            value = float(value)
    if not float(value).is_integer():
        raise ValueError(value)
    return int(value)


def _real(value: Any) -> float | None:
    if _missing(value):
        return None
    if isinstance(value, bool | np.bool_):
        raise ValueError(value)
    # ``float`` of the text CSV holds is exact (pandas' own parser need not be); SQLite stores
    # NaN as NULL, so it is NULL here too and compares equal to a stored row.
    number = float(value)
    return None if math.isnan(number) else number


def _text(value: Any) -> str | None:
    if _missing(value):
        return None
    if not isinstance(value, str):
        raise ValueError(value)
    return value


def _vector(value: Any) -> str | None:
    """JSON text as the store holds it, from the CSV's JSON text or the Parquet's list."""
    if _missing(value):
        return None
    numbers = np.asarray(json.loads(value) if isinstance(value, str) else value, dtype=float)
    if numbers.ndim != 1:
        raise ValueError(value)
    return state_json(numbers)


_CONVERTERS = {"INTEGER": (_integer, "an integer"), "REAL": (_real, "a number")}


def _import_format(path: Path, store: Path) -> str:
    """The export format of ``path`` ("csv" or "parquet"), after refusing what is none."""
    if store.resolve() == path.resolve():
        raise StoreError("store", str(store), "is the file being imported; pass another --store")
    kind = file_kind(path)
    if kind is not None or not path.is_file():
        raise StoreError("file", str(path), f"is {kind}" if kind else "no such file")
    if is_sqlite(path):
        raise StoreError(
            "file",
            str(path),
            "is a SQLite file, not an export; import reads the CSV or Parquet "
            "written by `impc bench export`",
        )
    fmt = path.suffix.lower().removeprefix(".")
    if fmt not in EXPORT_FORMATS:
        raise StoreError(
            "file",
            str(path),
            f"has an unknown format: the suffix must be .{', .'.join(EXPORT_FORMATS)}",
        )
    return fmt


def _read_export(path: Path, fmt: str) -> pd.DataFrame:
    """The file's columns, checked against the ``trials`` table; CSV fields as written."""
    try:
        if fmt == "csv":
            # Text as written: numbers are parsed exactly below, and '' is told from NULL.
            df = pd.read_csv(path, dtype=str, keep_default_na=False)
        else:
            df = pd.read_parquet(path)
    except ValueError as exc:  # the parsers' errors, pyarrow's ArrowInvalid and bad UTF-8
        reason = " ".join(str(exc).split())[:200]
        raise StoreError("file", str(path), f"is not a readable {fmt} file ({reason})") from None
    columns = _schema_columns("trials")
    missing = [c for c in columns if c not in df and c not in _ADDED_NAMES]
    if missing:
        raise StoreError(
            "file",
            str(path),
            f"lacks the trials column(s) {', '.join(missing)} that `impc bench export` writes",
        )
    unknown = [c for c in df if c not in columns]
    if unknown:
        raise StoreError(
            "file",
            str(path),
            f"has column(s) the trials table has no place for: {', '.join(unknown)}",
        )
    if fmt == "csv":
        for column, (_, not_null) in columns.items():
            if column in df and not not_null and column not in _EMPTY_TEXT:
                df[column] = df[column].astype(object).where(df[column] != "", None)
    return _known_columns(df)


def _trial_rows(df: pd.DataFrame, path: Path) -> list[tuple[Any, ...]]:
    """The rows as the store holds them (``_schema_columns("trials")`` order, SQLite's types)."""
    converted = []
    for column, (kind, not_null) in _schema_columns("trials").items():
        convert, what = (
            (_vector, "a JSON list of numbers")
            if column in _VECTORS
            else _CONVERTERS.get(kind, (_text, "text"))
        )
        values = []
        for row, value in enumerate(df[column].tolist(), start=1):
            try:
                values.append(convert(value))
            except (TypeError, ValueError):
                raise StoreError(column, value, f"is not {what} (row {row} of {path})") from None
            if not_null and values[-1] is None:
                raise StoreError(column, value, f"is empty, and must not be (row {row} of {path})")
        converted.append(values)
    return list(zip(*converted, strict=True))


# What a sweep can write, column by column (statuses: StepStatus's and the worker's ERROR).
_STATUSES = ("converged", "max_iterations", "infeasible", "solver_error", "error")
_METHODS = ("impc", "nmpc")
# ≥ 0 in every row a sweep writes; ``run_id`` ≥ 1 (SQLite's AUTOINCREMENT starts there).
_MINIMUM = {
    "state_index": 0,
    "iterations": 0,
    "qp_iterations": 0,
    "horizon": 1,
    "mcbf": 0,
    "run_id": 1,
    "seed": 0,
}
_NONNEGATIVE = ("time_s", "solver_time_s", "gamma")


def _row_problem(
    row: tuple[Any, ...], index: Mapping[str, int], lengths: dict[str, int]
) -> tuple[str, str] | None:
    """``(column, what is wrong)`` for the first value of ``row`` no sweep writes, else None.

    ``lengths`` holds the length of ``x0`` and ``u0`` the rows before had (set by the first).
    """
    status = row[index["status"]]
    if status not in _STATUSES:
        return "status", f"is not a trial status ({', '.join(_STATUSES)})"
    if row[index["method"]] not in _METHODS:
        return "method", f"is not a method ({', '.join(_METHODS)})"
    for column, minimum in _MINIMUM.items():
        value = row[index[column]]
        if value is not None and value < minimum:
            return column, f"must be ≥ {minimum}"
    if row[index["state_index"]] >= limits.STATES.value:
        return "state_index", (
            f"exceeds the limit of {limits.STATES.value} states ({limits.STATES.variable})"
        )
    for column in (*_NONNEGATIVE, "h_min"):
        value = row[index[column]]
        if value is not None and not math.isfinite(value):
            return column, "must be finite"
        if value is not None and column in _NONNEGATIVE and value < 0:
            return column, "must be ≥ 0"
    for column in _VECTORS:
        text = row[index[column]]
        if text is None:
            if column == "u0" and status in ("converged", "max_iterations"):
                return column, "is missing on a trial whose step yields an input"
            continue
        vector = json.loads(text)
        if not all(math.isfinite(v) for v in vector):
            return column, "must hold finite numbers"
        if len(vector) != lengths.setdefault(column, len(vector)):
            return column, f"has {len(vector)} entries, the rows before {lengths[column]}"
    return None


def _check_values(rows: Sequence[tuple[Any, ...]], path: Path) -> None:
    """Refuse values no sweep writes (the store's schema takes any of them), naming the first
    bad row: statuses and methods known, integers in range (``state_index`` below the limit of
    states), times and γ finite and ≥ 0, ``h_min`` finite, ``x0`` finite and of one length,
    ``u0`` finite, of one length, and present on every row whose step yields an input."""
    index = {c: i for i, c in enumerate(_schema_columns("trials"))}
    lengths: dict[str, int] = {}
    for number, row in enumerate(rows, start=1):
        problem = _row_problem(row, index, lengths)
        if problem is not None:
            column, message = problem
            raise StoreError(column, row[index[column]], f"{message} (row {number} of {path})")


def _first_clash(pairs: Iterable[tuple[Any, Any]]) -> tuple[Any, Any, Any] | None:
    """The first key seen with two different values: ``(key, first, second)``."""
    seen: dict[Any, Any] = {}
    for key, value in pairs:
        if seen.setdefault(key, value) != value:
            return key, seen[key], value
    return None


def _configs_and_states(
    rows: Sequence[tuple[Any, ...]], path: Path
) -> tuple[dict[str, tuple[Any, ...]], dict[int, str]]:
    """``{config_id: _CONFIG_KEYS values}`` and ``{state_index: x0}`` the rows agree on."""
    index = {c: i for i, c in enumerate(_schema_columns("trials"))}
    cid, si, x0 = index["config_id"], index["state_index"], index["x0"]
    pairs = [(row[cid], row[si]) for row in rows]
    if len(set(pairs)) != len(pairs):
        twice = next(p for p, n in Counter(pairs).items() if n > 1)
        raise StoreError("state_index", twice, f"appears twice for one config_id in {path}")
    configs: dict[str, tuple[Any, ...]] = {}
    for row in rows:
        if row[cid] in configs:
            continue
        spec_hash = row[cid].rpartition("/")[2]
        if "/" not in row[cid] or not spec_hash:
            raise StoreError(
                "config_id", row[cid], "does not end in /<spec hash> as sweeps write it"
            )
        configs[row[cid]] = (
            row[index["spec"]],
            spec_hash,
            *(row[index[c]] for c in _CONFIG_COLUMNS[1:]),
        )
    for column in _CONFIG_COLUMNS:
        clash = _first_clash((row[cid], row[index[column]]) for row in rows)
        if clash:
            raise StoreError(
                "config_id",
                clash[0],
                f"has rows of different {column} in {path} ({clash[1]!r}, {clash[2]!r})",
            )
    clash = _first_clash((row[si], row[x0]) for row in rows)
    if clash:
        raise StoreError("state_index", clash[0], f"has two different x0 in {path}")
    return configs, dict((row[si], row[x0]) for row in rows)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _check_against_store(
    conn: sqlite3.Connection,
    configs: Mapping[str, tuple[Any, ...]],
    states: Mapping[int, str],
    file: Path,
) -> tuple[set[str], set[int]]:
    """The stored config ids and state indices; raises if the file disagrees with either."""
    stored_configs = {
        row[0]: row[1:]
        for row in conn.execute(f"SELECT config_id, {', '.join(_CONFIG_KEYS)} FROM configs")
    }
    for cid, values in configs.items():
        if cid in stored_configs and stored_configs[cid] != values:
            column, was, new = next(
                (c, a, b)
                for c, a, b in zip(_CONFIG_KEYS, stored_configs[cid], values, strict=True)
                if a != b
            )
            raise StoreError(
                "config_id",
                cid,
                f"is in the store with {column} {was!r}, the file has {new!r}; "
                "import into another --store",
            )
    stored_states = dict(conn.execute("SELECT state_index, x0 FROM states"))
    clash = sorted(i for i, x in states.items() if i in stored_states and stored_states[i] != x)
    if clash:
        raise StoreError(
            "states",
            str(file),
            f"differ from the states of this store (index {clash[0]}, and "
            f"{len(clash) - 1} more); a store has one state set: pass another --store",
        )
    return set(stored_configs), set(stored_states)


def import_trials(file: str | Path, store: str | Path = DEFAULT_STORE) -> ImportResult:
    """Rebuild a store from a CSV or Parquet file of :func:`export_trials`, or add it to one.

    Trials are inserted as they were (``config_id``, ``state_index``, the ``run_id`` of the
    start that wrote them in the exported store, every column, ``x0``/``u0`` as the store's JSON
    text); ``states`` from their ``state_index`` and ``x0``, the file named as their source;
    ``configs`` from the trials' columns, ``spec_hash`` the ``config_id``'s last segment and
    ``resolved`` a JSON that names the file (an export holds no resolved spec). One ``runs``
    row records the import (file, sha256, versions, machine, counts), under an id above every
    imported ``run_id``. The ``compiles`` table cannot be recovered from an export: imported
    configurations have no build time.

    As a resumed sweep, an import adds only the ``(config_id, state_index)`` pairs the store
    lacks; a stored trial that differs from the file's row is kept as stored (counted in
    ``conflicting``), so importing twice changes nothing but the ``runs`` log. Everything is
    written in one transaction: a failure leaves the store as it was.

    Parameters
    ----------
    file : str or Path
        A ``.csv`` or ``.parquet`` file written by :func:`export_trials`.
    store : str or Path
        The SQLite store; created with its folder if absent.

    Returns
    -------
    ImportResult
        How many trials, configurations and states were inserted and skipped.

    Raises
    ------
    StoreError
        ``file`` missing, a folder, a SQLite file, of another suffix, unreadable, lacking
        trials columns or holding a bad value (named with its column and row); ``store`` the
        file itself, not a store, or locked by a running sweep; ``config_id`` stored with
        other configuration columns; ``states`` stored with another ``x0`` under the same
        index.
    """
    start, started_at = time.perf_counter(), now()
    file, store = Path(file), Path(store)
    fmt = _import_format(file, store)
    rows = _trial_rows(_read_export(file, fmt), file)
    _check_values(rows, file)
    configs, states = _configs_and_states(rows, file)
    digest = _sha256(file)
    trial_columns = list(_schema_columns("trials"))
    pair = (trial_columns.index("config_id"), trial_columns.index("state_index"))
    run_ids = sorted({row[trial_columns.index("run_id")] for row in rows})
    resolved = json.dumps(
        {"imported_from": str(file), "sha256": digest, "note": "an export holds no resolved spec"},
        sort_keys=True,
    )
    with TrialStore(store) as db, db.conn:
        conn = db.conn
        conn.execute("BEGIN IMMEDIATE")
        stored_configs, stored_states = _check_against_store(conn, configs, states, file)
        stored_trials = {
            (row[pair[0]], row[pair[1]]): row
            for row in conn.execute(f"SELECT {', '.join(trial_columns)} FROM trials")
        }
        new_trials = [row for row in rows if (row[pair[0]], row[pair[1]]) not in stored_trials]
        conflicting = sum(
            stored_trials[key] != row
            for row in rows
            if (key := (row[pair[0]], row[pair[1]])) in stored_trials
        )
        conn.executemany(
            f"INSERT INTO trials ({', '.join(trial_columns)}) "
            f"VALUES ({', '.join('?' * len(trial_columns))})",
            new_trials,
        )
        new_configs = [
            (cid, *v, resolved) for cid, v in configs.items() if cid not in stored_configs
        ]
        conn.executemany(
            f"INSERT INTO configs (config_id, {', '.join(_CONFIG_KEYS)}, resolved) "
            f"VALUES ({', '.join('?' * (len(_CONFIG_KEYS) + 2))})",
            new_configs,
        )
        new_states = [
            (i, x, f"imported from {file}") for i, x in states.items() if i not in stored_states
        ]
        conn.executemany(
            "INSERT INTO states (state_index, x0, source) VALUES (?, ?, ?)", new_states
        )
        # Above every imported id, so no trial seems written by a start that did not write it.
        last = conn.execute(
            "SELECT MAX(run_id) FROM runs "
            "UNION ALL SELECT seq FROM sqlite_sequence WHERE name = 'runs'"
        ).fetchall()
        run_id = max([r[0] for r in last if r[0] is not None] + run_ids + [0]) + 1
        result = ImportResult(
            store,
            run_id,
            len(rows),
            len(new_trials),
            len(rows) - len(new_trials),
            conflicting,
            len(new_configs),
            len(configs) - len(new_configs),
            len(new_states),
            len(states) - len(new_states),
            time.perf_counter() - start,
        )
        counts = {k: v for k, v in asdict(result).items() if k not in _RUN_FIELDS}
        settings = {
            "import": {
                "file": str(file),
                "format": fmt,
                "sha256": digest,
                "run_ids": run_ids,
                "compiles": "not in an export: no build times for the imported configurations",
                **counts,
            },
            "store": str(store),
        }
        conn.execute(
            "INSERT INTO runs (run_id, started_at, finished_at, status, spec, spec_document, "
            "settings, versions, machine, planned, inserted, wall_time_s) "
            "VALUES (?, ?, ?, 'completed', ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                run_id,
                started_at,
                now(),
                ", ".join(sorted({v[0] for v in configs.values()})),
                "{}",
                json.dumps(settings, sort_keys=True),
                json.dumps(versions()),
                json.dumps(machine()),
                len(rows),
                len(new_trials),
                result.wall_time_s,
            ),
        )
    return result
