"""What runs on a worker (a local process or a Dask worker): one block of trials.

A trial is the paper's benchmark unit (Tables I, II): ONE time step from one state, all
iterations, on a fresh controller state (``reset`` then ``step``). Its time is the step's wall
time (linearization, parameter updates, solver set-up at the first QP, every solve); building
the controller (the CFTOC compile) happens once per configuration and process, is timed
separately and is not part of any trial.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from impc_framework.bench.grid import BenchConfig, SpecSource
from impc_framework.bench.speed import plan_quality
from impc_framework.closedloop.factory import make_controller
from impc_framework.closedloop.loop import Controller
from impc_framework.provenance import now

# A trial whose controller raised (a bug or an unexpected input), not a solver's claim.
ERROR = "error"


@dataclass(frozen=True)
class Task:
    """One configuration × a block of states: the compile is amortized over the block.

    Parameters
    ----------
    spec : SpecSource
        The swept spec.
    config : BenchConfig
        The cell.
    config_id : str
        Its id in the store (:meth:`BenchConfig.config_id`).
    indices : tuple of int
        The block's ``state_index`` values.
    states : (B, n) ndarray
        The block's initial states, row ``k`` that of ``indices[k]``.
    """

    spec: SpecSource
    config: BenchConfig
    config_id: str
    indices: tuple[int, ...]
    states: np.ndarray


@dataclass(frozen=True)
class BlockResult:
    """The trials of one :class:`Task`, as a worker sends them back to the store's writer.

    Parameters
    ----------
    config_id : str
        The task's configuration.
    rows : tuple of mapping
        One row of ``trials`` per state (:func:`run_trial`, with its ``state_index``).
    compile_time_s : float or None
        Time to build the controller (s); ``None`` if the process had it already.
    worker : str
        ``<host>:<pid>`` of the process that ran the block.
    """

    config_id: str
    rows: tuple[Mapping[str, Any], ...]
    compile_time_s: float | None
    worker: str


# Controllers are not thread-safe, and a Dask worker may run tasks on several threads.
_local = threading.local()


def _controller(task: Task) -> tuple[Controller, float | None]:
    if not hasattr(_local, "cache"):
        _local.cache = {}
    cache: dict[tuple[str, BenchConfig], Controller] = _local.cache
    key = (task.spec.hash, task.config)
    if key in cache:
        return cache[key], None
    spec = task.spec.load(task.config)
    start = time.perf_counter()
    controller = make_controller(
        spec,
        task.config.method,
        task.config.solver if task.config.method == "impc" else None,
        **task.config.controller_options(),
    )
    compile_time = time.perf_counter() - start
    if controller.solver_name != task.config.solver:
        raise RuntimeError(
            f"{task.config_id}: the controller reports solver "
            f"{controller.solver_name!r}, not {task.config.solver!r}"
        )
    cache[key] = controller
    return controller, compile_time


def _nan_sum(values: np.ndarray) -> float:
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    return float(finite.sum()) if finite.size else float("nan")


def error_trial(message: str, created_at: str | None = None) -> dict[str, Any]:
    """Make the ``trials`` row of a trial whose controller raised (``status`` :data:`ERROR`).

    Parameters
    ----------
    message : str
        What was raised (``<type>: <message>``).
    created_at : str, optional
        Timestamp of the trial; now when ``None``.

    Returns
    -------
    dict
        The worker's columns of a trial: no input, no iterations, NaN times.
    """
    return {
        "status": ERROR,
        "qp_status": "",
        "iterations": 0,
        "qp_iterations": 0,
        "time_s": float("nan"),
        "solver_time_s": float("nan"),
        "u0": None,
        "h_min": None,
        "message": message,
        "created_at": created_at or now(),
        "plan_cost": None,
    }


def run_trial(controller: Controller, x0: np.ndarray) -> dict[str, Any]:
    """Run one time step from ``x0`` on a fresh controller state (``reset`` then ``step``).

    An exception of the controller becomes an :func:`error_trial` row instead of ending the
    sweep.

    Parameters
    ----------
    controller : Controller
        The configuration's controller (built once per process).
    x0 : (n,) ndarray
        The initial state.

    Returns
    -------
    dict
        The worker's columns of a ``trials`` row: ``status``, ``qp_status``, ``iterations``,
        ``qp_iterations``, ``time_s`` (the step's wall time), ``solver_time_s`` (the solver's
        own time summed over the step), ``u0`` as JSON, ``h_min`` (the smallest barrier value
        of the predicted next state, in the world one step later), ``message``, ``created_at``
        and ``plan_cost`` (:func:`~impc_framework.bench.speed.plan_quality`); ``u0``,
        ``h_min`` and ``plan_cost`` are ``None`` when the step yields no input.
    """
    controller.reset()
    try:
        result = controller.step(x0)
    except Exception as exc:  # noqa: BLE001 - one bad trial must not end a sweep of thousands
        return error_trial(f"{type(exc).__name__}: {exc}")
    applied = result.status.applied
    model = controller.spec.model
    h_min = None
    if applied and model.barriers:
        # The predicted state after the step, in the world one step later (a trial is at t = 0).
        h_min = float(model.barrier_values(result.X[1], model.system.dt)[0].min())
    return {
        "status": result.status.value,
        "qp_status": result.qp_status,
        "iterations": int(result.iterations),
        "qp_iterations": int(np.sum(result.qp_iterations)),
        "time_s": float(result.time_s),
        "solver_time_s": _nan_sum(result.timings.solver),
        "u0": json.dumps([float(v) for v in result.u]) if applied else None,
        "h_min": h_min,
        "message": result.message,
        "created_at": now(),
        # The plan rolled out on the true dynamics, priced by Eq. (16a)'s weights: comparable
        # across methods (an NMPC cell's is the NLP's optimum on the same state).
        "plan_cost": plan_quality(controller.spec, x0, result.U)[0] if applied else None,
    }


def run_block(task: Task) -> BlockResult:
    """Run every state of ``task`` on this process's controller for its configuration.

    The controller is built on the first task of a configuration in each process (thread) and
    kept for the next ones.

    Parameters
    ----------
    task : Task
        The configuration and its block of states.

    Returns
    -------
    BlockResult
        One row per state, and the build time when the controller was built here.

    Raises
    ------
    RuntimeError
        When the built controller reports another solver than the cell names.
    SpecError
        As :func:`~impc_framework.closedloop.factory.make_controller`, for a cell it refuses.
    SolverNotFound
        For a solver not installed in this process's environment.
    """
    controller, compile_time = _controller(task)
    rows = []
    for index, x0 in zip(task.indices, task.states, strict=True):
        rows.append({"state_index": int(index), **run_trial(controller, x0)})
    return BlockResult(
        task.config_id, tuple(rows), compile_time, f"{socket.gethostname()}:{os.getpid()}"
    )


def _exit_with(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


def init_local_worker(parent: int) -> None:
    """Initialize a process of the local pool: ignore Ctrl-C, exit when the client dies.

    Ctrl-C goes to the client alone (it stops the sweep in order), and a worker whose client
    died — even by SIGKILL, which no clean-up sees — exits instead of waiting forever (a
    daemon thread checks the parent once a second).

    Parameters
    ----------
    parent : int
        Process id of the client.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_exit_with, args=(parent,), daemon=True).start()
