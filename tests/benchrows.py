"""Rows of a benchmark store's tables, written by hand for the store's tests."""

from __future__ import annotations

from typing import Any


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
