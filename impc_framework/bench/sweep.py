"""Sweeps of configurations × states on a local process pool or a Dask cluster.

Tasks are one configuration × a block of states; workers compile a configuration once and
keep it (:mod:`impc_framework.bench.worker`); finished blocks flow back to this process, the
only writer of the store (:class:`TrialStore`), which commits each block as it arrives and
skips, when started again, every pair it already holds.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from impc_framework.bench.grid import BenchConfig, Grid, SpecSource
from impc_framework.bench.sampling import StateSet
from impc_framework.bench.store import DEFAULT_STORE, TrialStore
from impc_framework.bench.worker import BlockResult, Task, init_local_worker, run_block
from impc_framework.errors import SpecError, StoreError
from impc_framework.solvers import get_solver

DEFAULT_BLOCK = 50
DEFAULT_STATES = 1000
DEFAULT_SEED = 0
QUICK_STATES = 20


@dataclass(frozen=True)
class SweepResult:
    """What one start of a sweep did.

    Parameters
    ----------
    store : Path
        The store written.
    run_id : int
        The start's row of ``runs``.
    config_ids : tuple of str
        Every configuration of the grid.
    planned : int
        Trials in the grid × states.
    skipped : int
        Trials already stored before this start.
    inserted : int
        New rows.
    wall_time_s : float
        From the first task sent to the last block stored, workers' start-up included (s).
    executor : str
        ``local pool, <k> processes`` or ``dask <scheduler>``.
    status : str
        ``completed`` (``interrupted`` or ``failed`` runs raise instead).
    settings : mapping
        The settings recorded in ``runs`` (grid, states, block size, store, executor).
    """

    store: Path
    run_id: int
    config_ids: tuple[str, ...]
    planned: int
    skipped: int
    inserted: int
    wall_time_s: float
    executor: str
    status: str = "completed"
    settings: Mapping[str, Any] = field(default_factory=dict)

    @property
    def trials_per_s(self) -> float:
        """Throughput of this start: new trials per second of wall time."""
        return self.inserted / self.wall_time_s if self.wall_time_s > 0 else float("nan")


class _RateColumn(ProgressColumn):
    def render(self, task: Any) -> Text:
        speed = task.finished_speed or task.speed
        return Text("  ?  trials/s" if speed is None else f"{speed:6.1f} trials/s")


class _Progress:
    """A rich progress bar (rate, ETA) on a terminal; elsewhere (a ``nohup`` log) a plain line
    every ``every_s`` seconds, since a bar that only draws on a terminal would say nothing."""

    def __init__(
        self, description: str, total: int, done: int, enabled: bool, every_s: float = 30.0
    ) -> None:
        self.console = Console(stderr=True)
        self.plain = enabled and not self.console.is_terminal
        self.total, self.done, self.first, self.every_s = total, done, done, every_s
        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            _RateColumn(),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=self.console,
            disable=not enabled or self.plain,
        )
        self.task = self.bar.add_task(description, total=total, completed=done)
        self.description = description

    def __enter__(self) -> _Progress:
        self.bar.start()
        self.start = self.last = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.bar.stop()
        if self.plain:
            self._line()

    def advance(self, n: int) -> None:
        self.bar.advance(self.task, n)
        self.done += n
        if self.plain and time.perf_counter() - self.last >= self.every_s:
            self._line()

    def _line(self) -> None:
        self.last = time.perf_counter()
        rate = (self.done - self.first) / max(self.last - self.start, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        self.console.print(
            f"{self.description}: {self.done}/{self.total} trials, "
            f"{rate:.1f} trials/s, ETA {eta:.0f} s",
            highlight=False,
        )


def _local_pool(tasks: Sequence[Task], workers: int) -> Iterator[BlockResult]:
    pool = ProcessPoolExecutor(
        max_workers=workers,
        initializer=init_local_worker,
        initargs=(os.getpid(),),
        mp_context=multiprocessing.get_context("spawn"),
    )
    try:
        with _interrupt_between_waits() as interrupted:
            with _ignoring_interrupts():
                # The workers start here: they ignore Ctrl-C from their first instruction, not
                # only from their initializer on (one interrupted while importing printed its
                # traceback).
                pending = {pool.submit(run_block, task) for task in tasks}
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
                if interrupted():
                    raise KeyboardInterrupt
    finally:
        # Interrupted or failed: drop what has not started, let the running blocks end.
        pool.shutdown(wait=True, cancel_futures=True)


@contextlib.contextmanager
def _ignoring_interrupts() -> Iterator[None]:
    """Ctrl-C ignored for a moment, and for good in every process started in it (``SIG_IGN``
    survives exec, and Python then installs no handler of its own)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def _interrupt_between_waits() -> Iterator[Callable[[], bool]]:
    """Ctrl-C noted, and raised by the caller between waits, not wherever it lands.

    A ``KeyboardInterrupt`` raised inside a wait can break the pool's lock bookkeeping, and one
    between two statements of a block's commit is as unwelcome (docs/choices.md, "Ctrl-C
    during a sweep"). Outside the main thread signals cannot be handled, and Ctrl-C stays
    Python's.
    """
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    noted = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: noted.set())
    try:
        yield noted.is_set
    finally:
        signal.signal(signal.SIGINT, previous)


def _dask(tasks: Sequence[Task], scheduler: str) -> Iterator[BlockResult]:
    from distributed import Client
    from distributed import as_completed as dask_completed

    try:
        client = Client(scheduler, timeout="20s")
    except (OSError, ValueError, TypeError) as exc:
        raise SpecError(
            "scheduler", scheduler, f"cannot connect to a Dask scheduler ({exc})"
        ) from exc
    try:
        futures = client.map(run_block, tasks, pure=False)
        for future in dask_completed(futures):
            yield future.result()
            future.release()
    finally:
        client.close()


def _check_scheduler(scheduler: str) -> None:
    """Refuse a malformed address before the store is opened (connecting comes later)."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, location = parse_address(scheduler)
        if scheme in ("tcp", "tls"):
            parse_host_port(location)
    except (ValueError, TypeError) as exc:
        raise SpecError("scheduler", scheduler, f"is not a Dask address ({exc})") from None


def _config_rows(source: SpecSource, configs: Sequence[BenchConfig]) -> list[dict[str, Any]]:
    rows = []
    for config in configs:
        spec = source.load(config)
        if config.method == "impc":
            get_solver(config.solver)
        rows.append(
            {
                "config_id": config.config_id(source.hash),
                "spec": spec.name,
                "spec_hash": source.hash,
                "method": config.method,
                "solver": config.solver,
                "horizon": config.horizon,
                "mcbf": config.mcbf,
                "gamma": config.gamma,
                "policy": config.policy,
                "accuracy": config.accuracy,
                "nlp_solver": config.nlp_solver,
                "variant": config.variant,
                "resolved": json.dumps(spec.resolved(), sort_keys=True),
            }
        )
    return rows


def _tasks(
    source: SpecSource,
    configs: Sequence[BenchConfig],
    config_rows: Sequence[Mapping],
    states: StateSet,
    done: set[tuple[str, int]],
    block_size: int,
) -> tuple[list[Task], int]:
    """Blocks of the pairs not yet stored, configuration by configuration; and how many were."""
    tasks, skipped = [], 0
    for config, row in zip(configs, config_rows, strict=True):
        cid = row["config_id"]
        missing = [i for i in range(len(states.states)) if (cid, i) not in done]
        skipped += len(states.states) - len(missing)
        for start in range(0, len(missing), block_size):
            block = tuple(missing[start : start + block_size])
            tasks.append(Task(source, config, cid, block, states.states[list(block)]))
    return tasks, skipped


def run_sweep(
    spec: str | Path | Mapping[str, Any],
    grid: Grid | None = None,
    states: StateSet | None = None,
    *,
    store: str | Path = DEFAULT_STORE,
    workers: int | None = None,
    scheduler: str | None = None,
    block_size: int = DEFAULT_BLOCK,
    resume: bool = True,
    progress: bool = True,
) -> SweepResult:
    """Run every trial of ``grid`` × ``states`` not yet in ``store``; one trial = one time step.

    Parameters
    ----------
    spec
        A spec file, a built-in name or a mapping; each cell overrides its ``mpc`` section.
    grid
        The configurations (default: the paper's Tables I and II, iMPC/OSQP and NMPC).
    states
        The initial states (default: 1000 states of the paper's distribution, seed 0).
    store
        The SQLite file; created with its folder if absent.
    workers
        Processes of the local pool (default: one per core). Not used with ``scheduler``.
    scheduler
        Address of a Dask distributed scheduler (``tcp://host:8786``); its workers need
        ``impc_framework`` and the solver plugins installed.
    block_size
        States per task (the compile is amortized over a block; a kill loses at most the
        blocks in flight).
    resume
        Skip pairs the store holds; ``False`` refuses a store that already holds trials.
    progress
        Show a progress bar (rate, ETA) on stderr; a plain line every 30 s when stderr is not
        a terminal.

    Returns
    -------
    SweepResult
        What this start did: planned, skipped and inserted trials, wall time, executor.

    Raises
    ------
    SpecError
        Bad spec, grid, states, ``workers``, ``block_size`` or scheduler (also one that
        cannot be reached).
    LimitError
        A spec file over a resource limit (:mod:`impc_framework.limits`).
    StoreError
        A store that :class:`TrialStore` refuses (locked, not a store, another state set), or
        one that holds trials when ``resume`` is off.
    SolverNotFound
        An iMPC cell's solver is not installed.
    KeyboardInterrupt
        After recording the run as ``interrupted``: every block stored so far stays.

    Notes
    -----
    The local pool starts its processes with ``spawn`` (forking a process that holds threads
    is unsafe), so a script that calls this needs the usual ``if __name__ == "__main__":``.
    """
    if scheduler is not None and workers is not None:
        raise SpecError(
            "workers",
            workers,
            "sets the local pool; a Dask cluster has its own "
            "workers (drop --workers or --scheduler)",
        )
    # ``workers or cpu_count`` made 0 mean "every core": 0 is an error, None the default.
    if scheduler is not None:
        _check_scheduler(scheduler)
    workers = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SpecError("workers", workers, "must be an integer ≥ 1")
    if isinstance(block_size, bool) or not isinstance(block_size, int) or block_size < 1:
        raise SpecError("block", block_size, "must be an integer ≥ 1")
    source = SpecSource.read(spec)
    base = source.load()
    configs = (grid or Grid(solvers=(base.solver,))).configs(base)
    config_rows = _config_rows(source, configs)
    if states is None:
        states = StateSet.sample(base.model, DEFAULT_STATES, DEFAULT_SEED)
    if states.states.shape[1:] != (base.model.system.n,):
        raise SpecError("states", states.source, f"must have {base.model.system.n} columns")
    settings: dict[str, Any] = {
        "grid": [{k: v for k, v in r.items() if k != "resolved"} for r in config_rows],
        "states": {"source": states.source, "seed": states.seed, "count": len(states.states)},
        "block_size": block_size,
        "store": str(store),
    }
    with TrialStore(store) as db:
        if not resume and db.trial_count():
            raise StoreError(
                "store",
                str(store),
                f"already holds {db.trial_count()} trials; resume it or pass another --store",
            )
        x0 = db.add_states(states)
        db.add_configs(config_rows)
        done = db.finished()
        tasks, skipped = _tasks(source, configs, config_rows, states, done, block_size)
        planned = len(configs) * len(x0)
        # The pool never starts more processes than there are tasks: record what runs.
        processes = min(workers, len(tasks))
        executor = f"dask {scheduler}" if scheduler else f"local pool, {processes} processes"
        settings |= {"executor": executor, "workers": None if scheduler else processes}
        run_id = db.begin_run(base.name, source.document, settings, planned)
        by_id = {row["config_id"]: row for row in config_rows}
        inserted, status, start = 0, "failed", time.perf_counter()
        try:
            description = f"{base.name}: {len(configs)} configs"
            with _Progress(description, planned, skipped, progress) as bar:
                if not tasks:
                    results: Iterator[BlockResult] = iter(())
                elif scheduler:
                    results = _dask(tasks, scheduler)
                else:
                    results = _local_pool(tasks, processes)
                for block in results:
                    inserted += db.add_block(run_id, block, by_id[block.config_id], x0, states.seed)
                    bar.advance(len(block.rows))
            status = "completed"
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        finally:
            wall = time.perf_counter() - start
            db.end_run(run_id, status, inserted, wall)
    return SweepResult(
        Path(store),
        run_id,
        tuple(by_id),
        planned,
        skipped,
        inserted,
        wall,
        executor,
        status,
        settings,
    )
