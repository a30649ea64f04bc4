"""Data shipped with the package (see PROVENANCE.md): the paper's benchmark states and tables."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def data_path(name: str) -> Path:
    """Path of a shipped data file (``initial_states_1000.csv``, ``paper_tables.csv``).

    Parameters
    ----------
    name : str
        The file's name inside the package's ``data`` folder.

    Returns
    -------
    pathlib.Path
        Where the file is installed; its existence is not checked.
    """
    return Path(str(resources.files("impc_framework") / "data" / name))
