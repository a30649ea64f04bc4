"""Per-cell statistics of a store, as in Tables I and II of the paper."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from impc_framework.bench.store import load_trials
from impc_framework.bench.worker import ERROR
from impc_framework.errors import StoreError

CELL = ("spec", "method", "solver", "horizon", "mcbf", "gamma", "policy", "accuracy")
# Statuses whose step yields an input (reaching j_max included, as the paper counted it).
APPLIED = ("converged", "max_iterations", "fallback")
# Steps that yield no input (``inaccurate`` too, as the paper counted OSQP's); ``error`` trials
# are counted apart.
NOT_APPLIED = ("infeasible", "inaccurate", "solver_error")


# The columns the statistics compute with; SQLite's columns take text as readily as numbers.
_NUMERIC = ("horizon", "mcbf", "gamma", "iterations", "time_s", "solver_time_s")


def _numeric(df: pd.DataFrame, origin: str) -> pd.DataFrame:
    """``df`` with :data:`_NUMERIC` as numbers; a damaged row (text in ``time_s``) is named."""
    df = df.copy()
    for column in _NUMERIC:
        numbers = pd.to_numeric(df[column], errors="coerce")
        damaged = numbers.isna() & df[column].notna()
        if damaged.any():
            row = df[damaged].iloc[0]
            raise StoreError(
                column,
                row[column],
                f"is not a number in the trial of {row['config_id']}, state "
                f"{row['state_index']} ({origin}, {int(damaged.sum())} such row(s)); "
                "the store is damaged",
            )
        df[column] = numbers
    return df


def summarize(
    trials: pd.DataFrame | str | Path,
    by: Sequence[str] = CELL,
    config_ids: Sequence[str] | None = None,
) -> pd.DataFrame:
    """One row per cell: time statistics over feasible trials and the rates of the rest.

    Parameters
    ----------
    trials : DataFrame or str or Path
        A store path or a frame from :func:`load_trials`.
    by : sequence of str
        The columns that make a cell.
    config_ids : sequence of str, optional
        Keep only these configurations (default: all in the store).

    Returns
    -------
    DataFrame
        ``by`` columns, then ``trials``; ``feasible`` (status converged, max_iterations or
        fallback);
        ``mean_s``, ``std_s`` (ddof 1), ``median_s``, ``p90_s`` of the step's wall time over
        feasible trials (the paper's mean ± std leaves infeasible ones out);
        ``infeasible_rate`` (infeasible, inaccurate or solver_error, over all trials, as the
        paper);
        ``max_iterations_rate`` (j_max reached, counted feasible); ``fallbacks`` (steps
        another NLP solver answered, counted feasible); ``errors`` (trials whose
        controller raised); ``mean_iterations`` over feasible trials; ``mean_solver_s`` the
        solver's own time summed over a step, over feasible trials.

    Raises
    ------
    StoreError
        When a numeric column holds text (a damaged store; the first such trial named), or
        as :func:`load_trials` for a store path.
    """
    df = trials if isinstance(trials, pd.DataFrame) else load_trials(trials, decode=False)
    df = _numeric(df, "the frame" if isinstance(trials, pd.DataFrame) else str(trials))
    if config_ids is not None:
        df = df[df["config_id"].isin(list(config_ids))]
    by = list(by)
    status = df["status"]
    counts = (
        df.assign(
            feasible=status.isin(APPLIED),
            infeasible=status.isin(NOT_APPLIED),
            max_iterations=status.eq("max_iterations"),
            fallbacks=status.eq("fallback"),
            errors=status.eq(ERROR),
        )
        .groupby(by, sort=True)
        .agg(
            trials=("status", "size"),
            feasible=("feasible", "sum"),
            infeasible=("infeasible", "sum"),
            max_iterations=("max_iterations", "sum"),
            fallbacks=("fallbacks", "sum"),
            errors=("errors", "sum"),
        )
    )
    feasible = (
        df[status.isin(APPLIED)]
        .groupby(by, sort=True)
        .agg(
            mean_s=("time_s", "mean"),
            std_s=("time_s", "std"),
            median_s=("time_s", "median"),
            p90_s=("time_s", lambda s: s.quantile(0.9)),
            mean_iterations=("iterations", "mean"),
            mean_solver_s=("solver_time_s", "mean"),
        )
    )
    out = counts.join(feasible, how="left")
    out["infeasible_rate"] = out.pop("infeasible") / out["trials"]
    out["max_iterations_rate"] = out.pop("max_iterations") / out["trials"]
    columns = [
        "trials",
        "feasible",
        "mean_s",
        "std_s",
        "median_s",
        "p90_s",
        "infeasible_rate",
        "max_iterations_rate",
        "fallbacks",
        "errors",
        "mean_iterations",
        "mean_solver_s",
    ]
    return out[columns].reset_index()


def one_config_per_cell(trials: pd.DataFrame, cell: Sequence[str]) -> pd.DataFrame:
    """Keep the trials of one configuration per ``cell``: the most states, then the newest.

    A store resumed after its spec changed holds a cell under two config ids (their spec
    hashes differ); a summary over ``cell`` would count both.

    Parameters
    ----------
    trials : DataFrame
        Trials as :func:`load_trials` returns them; needs ``config_id``, ``state_index`` and
        ``created_at`` beside the ``cell`` columns.
    cell : sequence of str
        The columns that make a cell.

    Returns
    -------
    DataFrame
        The rows of ``trials`` whose configuration is, in its cell, the one with the most
        distinct states (ties: the one with the newest trial).
    """
    sizes = (
        trials.groupby([*cell, "config_id"])
        .agg(states=("state_index", "nunique"), newest=("created_at", "max"))
        .reset_index()
    )
    chosen = sizes.sort_values(["states", "newest"]).groupby(list(cell)).tail(1).config_id
    return trials[trials.config_id.isin(chosen)]
