"""docs/spec-reference.md states the defaults the code applies: each table row whose default is
one literal is compared with what :func:`load_spec` resolves for a spec that leaves it out."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from impc_framework import load_spec
from impc_framework.config import ACCURACY_PROFILES, ACCURACY_TIERS

DOC = Path(__file__).resolve().parent.parent / "docs" / "spec-reference.md"

# The smallest spec: every default in force (one barrier of relative degree 1, so mcbf = 1).
MINIMAL = {
    "system": {
        "states": ["x"],
        "inputs": ["u"],
        "dynamics": {"x": "u"},
    },
    "barriers": [{"type": "expression", "h": "1 - x"}],
}

# What the code resolved, by the documented key (section, key).
RESOLVED = {
    ("Top level", "name"): lambda s: s.name,
    ("Top level", "solver"): lambda s: s.solver,
    ("system", "dt"): lambda s: s.model.system.dt,
    ("system", "integrator"): lambda s: s.model.system.integrator,
    ("mpc", "horizon"): lambda s: s.mpc.horizon,
    ("mpc", "gamma"): lambda s: s.mpc.gamma[0],
    ("mpc", "Q"): lambda s: s.mpc.Q[0, 0],
    ("mpc", "R"): lambda s: s.mpc.R[0, 0],
    ("mpc", "S"): lambda s: s.mpc.S[0],
    ("mpc", "omega_ref"): lambda s: s.mpc.omega_ref,
    ("mpc", "convergence.policy"): lambda s: s.mpc.convergence.policy,
    ("mpc", "convergence.abs"): lambda s: s.mpc.convergence.abs,
    ("mpc", "convergence.rel"): lambda s: s.mpc.convergence.rel,
    ("mpc", "convergence.max_iterations"): lambda s: s.mpc.convergence.max_iterations,
    ("mpc", "convergence.qps_per_step"): lambda s: s.mpc.convergence.qps_per_step,
    ("mpc", "linearization"): lambda s: s.mpc.linearization,
    ("mpc", "damping"): lambda s: s.mpc.damping,
    ("mpc", "globalization"): lambda s: s.mpc.globalization.method,
    ("mpc", "elastic"): lambda s: s.mpc.elastic,
    ("mpc", "accuracy"): lambda s: s.mpc.accuracy,
    ("mpc", "path"): lambda s: s.mpc.path,
    ("simulation", "steps"): lambda s: s.steps,
}


def _rows() -> dict[tuple[str, str], tuple[str, str]]:
    """``(section, key) → (type cell, default cell)`` of every 4-column table row."""
    rows, section = {}, ""
    for line in DOC.read_text().splitlines():
        heading = re.match(r"^## `?([^`]+)`?$", line)
        if heading:
            section = heading.group(1)
            continue
        # Cells split on the unescaped pipes (``\|`` separates choices inside a cell).
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip().strip("|"))]
        key = re.fullmatch(r"`([\w.]+)`", cells[0]) if line.startswith("| `") else None
        if key and len(cells) >= 4:
            rows[section, key.group(1)] = (cells[1], cells[2])
    return rows


def _literal(cell: str):
    """The value of a default cell that is one backticked YAML literal, else ``...``."""
    match = re.fullmatch(r"`([^`]+)`", cell)
    if not match:
        return ...
    value = yaml.safe_load(match.group(1))
    try:  # PyYAML reads 1e-4 as text
        return float(value) if isinstance(value, str) else value
    except ValueError:
        return value


def test_every_documented_default_is_the_codes():
    spec = load_spec(MINIMAL)
    rows = _rows()
    checked = set()
    for where, resolve in RESOLVED.items():
        assert where in rows, f"{where} is not documented in {DOC.name}"
        documented = _literal(rows[where][1])
        if documented is ...:
            continue
        actual = resolve(spec)
        if isinstance(documented, int | float) and not isinstance(documented, bool):
            assert np.isclose(float(actual), float(documented)), (where, documented, actual)
        else:
            assert actual == documented, (where, documented, actual)
        checked.add(where)
    # The rows the issue found stale are among those compared.
    assert {("Top level", "solver"), ("mpc", "accuracy"), ("mpc", "horizon")} <= checked
    assert len(checked) >= 18, sorted(set(RESOLVED) - checked)


def test_the_accuracy_row_lists_every_tier_and_profile():
    kinds = _rows()[("mpc", "accuracy")][0]
    for name in (*ACCURACY_TIERS, *ACCURACY_PROFILES):
        assert f"`{name}`" in kinds, (name, kinds)


@pytest.mark.parametrize("section", ["Top level", "system", "mpc", "simulation"])
def test_the_doc_has_the_section(section):
    assert any(s == section for s, _ in _rows())
