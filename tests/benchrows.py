"""Rows of a benchmark store's tables, written by hand for the store's tests."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from impc_framework.bench.worker import BlockResult


def config_row(config_id: str, **changes: Any) -> dict[str, Any]:
    """A ``configs`` row of a small iMPC cell (spec ``s``, hash ``h``), with ``changes``."""
    return {
        "config_id": config_id,
        "spec": "s",
        "spec_hash": "h",
        "method": "impc",
        "solver": "osqp",
        "horizon": 4,
        "mcbf": 2,
        "gamma": 0.4,
        "policy": "paper",
        "accuracy": "low",
        "resolved": "{}",
        **changes,
    }


def block_result(config_id: str, indices: Iterable[int], status: str = "converged") -> BlockResult:
    """A worker's block of trials for ``indices`` of ``config_id``, each with ``status``
    (``time_s`` 0.01·(i + 1), so that statistics over them differ)."""
    rows = tuple(
        {
            "state_index": i,
            "status": status,
            "qp_status": "solved",
            "iterations": 3,
            "qp_iterations": 30,
            "time_s": 0.01 * (i + 1),
            "solver_time_s": 0.001,
            "u0": "[0.0, 0.0]",
            "h_min": 1.0,
            "message": "",
            "created_at": "t",
        }
        for i in indices
    )
    return BlockResult(config_id, rows, 0.5, "w:1")
