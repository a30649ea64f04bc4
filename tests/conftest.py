"""Shared fixtures: the paper's spec and small helpers."""

from __future__ import annotations

from pathlib import Path

import pytest

from impc_framework import load_spec

SPECS = Path(__file__).parent / "specs"


@pytest.fixture(scope="session")
def unicycle():
    """The paper's case study (Sec. IV), as shipped."""
    return load_spec("unicycle")
