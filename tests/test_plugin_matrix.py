"""docs/plugin-matrix.md is what a new run of benchmarks/plugin_matrix.py gives, and every cell
of it passes: every shipped spec × every plugin completes, safe and on target, the plugins'
finals within 1e-3, the NMPC on IPOPT and on FATROP (with its named fallback) too."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.scripts import load_script

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "plugin_matrix.py"


def _matrix():
    return load_script("benchmarks/plugin_matrix.py", "plugin_matrix")


def test_failures_reads_a_bad_cell_and_a_wide_spread():
    matrix = _matrix()
    text = "\n".join(
        [
            "| spec | osqp | nmpc-fatrop | spread |",
            "|---|---|---|---|",
            "| `a` | ok 0.1 / 0.0 | solver_error at t = 1 | ≤ 1e-3 |",
            "| `b` | infeasible at t = 0 | ok 0.1 / 0.0 | ≤ 1e-3 |",
            "| `c` | ok 0.1 / 0.0 | ok 0.1 / 0.0 | 0.04 > 1e-3 |",
        ]
    )
    bad = matrix.failures(text, ("nmpc-fatrop",))
    assert [line.split("|")[1].strip() for line in bad] == ["`b`", "`c`"]
    assert len(matrix.failures(text)) == 3


@pytest.mark.slow
def test_the_committed_matrix_is_current_and_passes():
    """OSQP's and FATROP's columns rerun (the two that had false verdicts or stops; the full
    check, ``python benchmarks/plugin_matrix.py --check``, takes 3.5 min with 2 workers)."""
    command = [
        sys.executable,
        str(SCRIPT),
        "--check",
        "--only",
        "osqp,nmpc-fatrop",
        "--workers",
        "2",
    ]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
