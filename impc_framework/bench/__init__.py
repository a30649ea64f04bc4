"""Benchmarks at paper scale: seeded states, configs × states sweeps, a resumable store.

``run_sweep`` runs one-time-step trials (Tables I and II) on a local process pool or a Dask
cluster into an SQLite store; ``load_trials`` and ``summarize`` read it back as DataFrames;
``export_trials`` writes its trials to CSV or Parquet and ``import_trials`` makes a store of
such a file again.
"""

from impc_framework.bench.grid import BenchConfig, Grid, SpecSource
from impc_framework.bench.sampling import StateSet, sample_states
from impc_framework.bench.store import (
    DEFAULT_STORE,
    ImportResult,
    TrialStore,
    export_trials,
    import_trials,
    load_compiles,
    load_runs,
    load_trials,
)
from impc_framework.bench.summary import one_config_per_cell, summarize
from impc_framework.bench.sweep import SweepResult, run_sweep

__all__ = [
    "DEFAULT_STORE",
    "BenchConfig",
    "Grid",
    "ImportResult",
    "SpecSource",
    "StateSet",
    "SweepResult",
    "TrialStore",
    "export_trials",
    "import_trials",
    "load_compiles",
    "load_runs",
    "load_trials",
    "one_config_per_cell",
    "run_sweep",
    "sample_states",
    "summarize",
]
