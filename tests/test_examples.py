"""Every spec in examples/ runs its closed loop, stays safe and reaches its target.

The list is a glob, so an example added to examples/ is tested (and shown in the docs'
gallery) without touching this file.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from impc_framework import load_spec, simulate
from impc_framework.closedloop.factory import make_controller
from impc_framework.closedloop.summary import summarize_run

EXAMPLES_DIR = Path(__file__).resolve().parent.parent / "examples"
SPEC_SUFFIXES = (".yaml", ".yml", ".toml")
EXAMPLES = sorted(p for p in EXAMPLES_DIR.glob("*") if p.suffix in SPEC_SUFFIXES)

# "Reaches its target": the final distance (over mpc.distance_states) is at most this
# fraction of the initial one, or within ON_TARGET_ABS for an example that starts on a moving
# reference and tracks it. The paper's unicycle ends 0.22 m from a target 6 m away.
ON_TARGET = 0.1
ON_TARGET_ABS = 0.1


def test_the_gallery_has_the_six_kinds_of_example():
    kinds = {p.stem for p in EXAMPLES}
    assert len(EXAMPLES) >= 6
    assert {"unicycle", "bicycle", "double_integrator_slalom", "cart_expression"} <= kinds
    assert any(p.suffix == ".toml" for p in EXAMPLES)
    degrees = {p.stem: load_spec(p).model.min_relative_degree for p in EXAMPLES}
    assert max(degrees.values()) >= 3, degrees
    expression = load_spec(EXAMPLES_DIR / "cart_expression.yaml")
    assert expression.model.system.n == 2 and expression.model.barriers[0].kind == "expression"


@pytest.mark.slow
@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_is_safe_and_reaches_its_target(path):
    spec = load_spec(path)
    traj = simulate(make_controller(spec, "impc", spec.solver))
    summary = summarize_run(spec, traj)
    assert summary.status == "completed", summary.problems
    assert summary.safe and summary.min_h >= 0, summary.problems
    reach = max(ON_TARGET * summary.initial_distance, ON_TARGET_ABS)
    assert summary.final_distance <= reach, summary.problems
    assert not summary.stalled and not summary.problems, summary.problems
