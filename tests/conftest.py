"""Shared fixtures: the paper's spec and small helpers."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from impc_framework import load_spec

SPECS = Path(__file__).parent / "specs"


# The suite tests the Python path, the definition, wherever ``mpc.path: auto`` is left to
# resolve (tests/control/test_generated.py asks for the generated path by name).
os.environ.setdefault("IMPC_DEFAULT_PATH", "fast")


@pytest.fixture(scope="session", autouse=True)
def generated_cache(tmp_path_factory):
    """Generated controllers are built into a cache of this session's (as on a new machine),
    unless ``IMPC_CACHE_DIR`` names one."""
    if "IMPC_CACHE_DIR" in os.environ:
        yield Path(os.environ["IMPC_CACHE_DIR"])
        return
    cache = tmp_path_factory.mktemp("impc-cache")
    os.environ["IMPC_CACHE_DIR"] = str(cache)
    yield cache
    os.environ.pop("IMPC_CACHE_DIR", None)


@pytest.fixture(scope="session")
def unicycle():
    """The paper's case study (Sec. IV), as shipped."""
    return load_spec("unicycle")


@pytest.fixture(scope="session")
def paper():
    """The paper's scheme on its case study: Eq. (16b) as printed with the hard state box
    (the shipped default is the consistent linearization under a trust region)."""
    return load_spec("unicycle", linearization="previous-iterate")


@pytest.fixture(scope="session")
def docs_root(tmp_path_factory):
    """The documentation site built once per session with ``mkdocs build --strict``."""
    from tests.docsite import build_site

    return build_site(tmp_path_factory.mktemp("site"))


# The example `impc study --quick` runs in the tests (a time-varying barrier: the moving disc).
STUDY_EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "moving_obstacle.yaml"


@pytest.fixture(scope="session")
def quick_study(tmp_path_factory):
    """``impc study examples/moving_obstacle.yaml --quick`` run once per session: the plan,
    the report folder and the :class:`~impc_framework.reporting.study.StudyResult`."""
    from impc_framework.reporting.study import plan_study, run_study

    # Two plugins keep it short; the defaults (every plugin) are checked by the plan's tests.
    plan = plan_study(STUDY_EXAMPLE, quick=True, solvers=["osqp", "piqp"])
    out = tmp_path_factory.mktemp("study")
    return plan, out, run_study(plan, out, log=lambda _: None)
