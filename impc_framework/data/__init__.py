"""Data shipped with the package (see PROVENANCE.md): the paper's benchmark states and tables."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def data_path(name: str) -> Path:
    """Path of a shipped data file (``initial_states_1000.csv``, ``paper_tables.csv``)."""
    return Path(str(resources.files("impc_framework") / "data" / name))
