"""Hostile and malformed input across spec files, CLI flags, the Python API and the store.

Every CLI row runs ``impc`` in-process (``main(argv)``) in a scratch folder holding a canary
path and checks: exit code 2; one line on stderr naming the field and the value; no
traceback; no file created or changed (SQLite's own ``-wal``/``-shm`` beside a store read
read-only aside); the canary never created (nothing from a spec is executed). API rows check
the :class:`SpecError`'s field and one-line message.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import sqlite3
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml

from impc_framework.bench import StateSet, TrialStore, export_trials, run_sweep, summarize
from impc_framework.bench.grid import Grid, SpecSource
from impc_framework.boundary import error_line
from impc_framework.cli import main
from impc_framework.errors import SpecError
from impc_framework.fileio import atomic_path, atomic_write
from impc_framework.model.spec import load_spec, read_spec
from tests.benchrows import block_result, config_row

CANARY = "CANARY"
BASE, _ = read_spec("unicycle")


def _edit(dotted: str, value: object) -> str:
    """The unicycle spec as YAML text with one entry (``mpc.gamma``, ``barriers.0.radius``) set."""
    doc = copy.deepcopy(BASE)
    *parents, last = dotted.split(".")
    node = doc
    for key in parents:
        node = node[int(key)] if isinstance(node, list) else node[key]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return yaml.safe_dump(doc, allow_unicode=True, sort_keys=False)


def _base_text() -> str:
    return yaml.safe_dump(BASE, allow_unicode=True, sort_keys=False)


def _nested(levels: int) -> str:
    return _base_text() + "extra: " + "[" * levels + "]" * levels + "\n"


BILLION_LAUGHS = "\n".join(
    ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    + [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 10)]
    + ["name: *a9", ""]
)

# (id, spec file name, its content (str → UTF-8, bytes as is), field, value shown in the message)
SPEC_ROWS = [
    ("duplicate-top-key", "s.yaml", "name: a\nname: b\nsystem: {}\n", "spec", "'name'"),
    (
        "duplicate-nested-key",
        "s.yaml",
        _base_text().replace("  horizon: 24\n", "  horizon: 24\n  horizon: 4\n"),
        "spec",
        "'horizon'",
    ),
    ("nfkc-barrier-h", "s.yaml", "", "barriers[0].h", "𝐱"),
    ("nfkc-state-name", "s.yaml", "", "system.states", "𝐯"),
    ("barrier-name-space", "s.yaml", _edit("barriers.0.name", "my obstacle"), "name", "obstacle"),
    ("barrier-name-dash", "s.yaml", _edit("barriers.0.name", "obs-1"), "name", "obs-1"),
    ("barrier-name-bool", "s.yaml", _edit("barriers.0.name", True), "name", "True"),
    ("gamma-3-for-2", "s.yaml", _edit("mpc.gamma", [0.4, 0.4, 0.4]), "mpc.gamma", "0.4"),
    ("S-5-for-2", "s.yaml", _edit("mpc.S", [1, 2, 3, 4, 5]), "mpc.S", "5"),
    ("gamma-1-for-2", "s.yaml", _edit("mpc.gamma", [0.4]), "mpc.gamma", "[0.4]"),
    ("gamma-true", "s.yaml", _edit("mpc.gamma", True), "mpc.gamma", "True"),
    ("dt-true", "s.yaml", _edit("system.dt", True), "system.dt", "True"),
    ("gamma-numeric-string", "s.yaml", _edit("mpc.gamma", "1"), "mpc.gamma", "'1'"),
    ("dt-numeric-string", "s.yaml", _edit("system.dt", "0.1"), "system.dt", "'0.1'"),
    ("horizon-string", "s.yaml", _edit("mpc.horizon", "24"), "mpc.horizon", "'24'"),
    ("horizon-float", "s.yaml", _edit("mpc.horizon", 24.0), "mpc.horizon", "24.0"),
    ("mcbf-bool", "s.yaml", _edit("mpc.mcbf", True), "mpc.mcbf", "True"),
    ("Q-string", "s.yaml", _edit("mpc.Q", "10"), "mpc.Q", "'10'"),
    ("R-bool-entry", "s.yaml", _edit("mpc.R", [True, 1]), "mpc.R[0]", "True"),
    ("target-nan", "s.yaml", _edit("mpc.target", [3, float("nan"), 0, 0]), "target[1]", "nan"),
    ("target-inf", "s.yaml", _edit("mpc.target", float("inf")), "mpc.target", "inf"),
    ("input-ref-inf", "s.yaml", _edit("mpc.input_ref", [float("inf"), 0]), "input_ref[0]", "inf"),
    ("omega-ref-nan", "s.yaml", _edit("mpc.omega_ref", float("nan")), "mpc.omega_ref", "nan"),
    (
        "constant-nan",
        "s.yaml",
        _edit("system.constants", {"k": float("nan")}),
        "system.constants.k",
        "nan",
    ),
    ("Q-inf", "s.yaml", _edit("mpc.Q", [[float("inf")] * 4] * 4), "mpc.Q", "inf"),
    ("damping-bool", "s.yaml", _edit("mpc.damping", True), "mpc.damping", "True"),
    (
        "lower-plus-inf",
        "s.yaml",
        _edit("system.state_bounds", {"lower": float("inf"), "upper": 10}),
        "system.state_bounds.lower",
        "inf",
    ),
    (
        "upper-minus-inf",
        "s.yaml",
        _edit("system.input_bounds", {"lower": -1, "upper": [float("-inf"), 5]}),
        "system.input_bounds.upper",
        "-inf",
    ),
    (
        "lower-above-upper",
        "s.yaml",
        _edit("system.state_bounds", {"lower": [-10, 11, -10, -10], "upper": 10}),
        "system.state_bounds",
        "11",
    ),
    (
        "bounds-wrong-length",
        "s.yaml",
        _edit("system.state_bounds", {"lower": [-10, -10, -10], "upper": 10}),
        "system.state_bounds.lower",
        "[-10, -10, -10]",
    ),
    (
        "x0-nan",
        "s.yaml",
        _edit("simulation.initial_state", [float("nan"), 0, 0, 0]),
        "initial_state[0]",
        "nan",
    ),
    ("x0-short", "s.yaml", _edit("simulation.initial_state", [-3, 0, 0]), "initial_state", "-3"),
    ("steps-zero", "s.yaml", _edit("simulation.steps", 0), "simulation.steps", "0"),
    ("abs-true", "s.yaml", _edit("mpc.convergence.abs", True), "convergence.abs", "True"),
    ("abs-inf", "s.yaml", _edit("mpc.convergence.abs", float("inf")), "convergence.abs", "inf"),
    (
        "max-iterations-true",
        "s.yaml",
        _edit("mpc.convergence.max_iterations", True),
        "convergence.max_iterations",
        "True",
    ),
    ("accuracy-list", "s.yaml", _edit("mpc.accuracy", ["low"]), "mpc.accuracy", "['low']"),
    ("path-mapping", "s.yaml", _edit("mpc.path", {"a": 1}), "mpc.path", "{'a': 1}"),
    ("radius-true", "s.yaml", _edit("barriers.0.radius", True), "barriers[0].radius", "True"),
    ("center-bool", "s.yaml", _edit("barriers.0.center", [True, 0]), "center[0]", "True"),
    ("horizon-1e6", "s.yaml", _edit("mpc.horizon", 10**6), "mpc.horizon", "IMPC_MAX_HORIZON"),
    ("billion-laughs", "s.yaml", BILLION_LAUGHS, "spec", "IMPC_MAX_SPEC_NODES"),
    ("cyclic-alias", "s.yaml", "name: &a [*a]\nsystem: {}\n", "spec", "cyclic alias"),
    ("nested-100", "s.yaml", _nested(100), "spec", "IMPC_MAX_SPEC_DEPTH"),
    ("nested-100000", "s.yaml", _nested(100_000), "spec", "s.yaml"),
    ("toml-nested-100000", "s.toml", "a = " + "[" * 100_000 + "]" * 100_000 + "\n", "spec", "TOML"),
    ("toml-duplicate-key", "s.toml", 'name = "a"\nname = "b"\n', "spec", "malformed TOML"),
    ("too-large", "s.yaml", "# " + "x" * (1 << 20) + "\n", "spec", "IMPC_MAX_SPEC_BYTES"),
    ("utf16", "s.yaml", _base_text().encode("utf-16"), "spec", "UTF-8"),
    ("binary", "s.yaml", b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x00", "spec", "UTF-8"),
    (
        "python-tag",
        "s.yaml",
        f'name: !!python/object/apply:os.system ["touch {CANARY}"]\n',
        "spec",
        "python/object",
    ),
    (
        "expression-import",
        "s.yaml",
        _edit("system.dynamics.x", f"__import__('os').system('touch {CANARY}')"),
        "system.dynamics.x",
        "__import__",
    ),
    (
        "expression-dunder",
        "s.yaml",
        _edit("system.dynamics.x", "().__class__.__base__"),
        "system.dynamics.x",
        "__class__",
    ),
    (
        "expression-too-long",
        "s.yaml",
        _edit("system.dynamics.x", "x+" * 10_000 + "x"),
        "system.dynamics.x",
        "IMPC_MAX_EXPRESSION_CHARS",
    ),
    (
        "expression-deep",
        "s.yaml",
        _edit("system.dynamics.x", "(" * 2000 + "x" + ")" * 2000),
        "system.dynamics.x",
        "nested",
    ),
    (
        "expression-deep-unary",
        "s.yaml",
        _edit("system.dynamics.x", "-" * 500 + "x"),
        "system.dynamics.x",
        "nested too deeply",
    ),
    ("int-key", "s.yaml", _base_text() + "1: one\n", "spec", "1"),
    ("yaml-bool-key", "s.yaml", _base_text() + "on: yes\n", "spec", "True"),
    ("top-level-list", "s.yaml", "- a\n- b\n", "spec", "s.yaml"),
    ("mcbf-float", "s.yaml", _edit("mpc.mcbf", 2.0), "mpc.mcbf", "2.0"),
]


def _spec_content(row_id: str, content: str | bytes) -> str | bytes:
    if row_id == "nfkc-barrier-h":
        doc = copy.deepcopy(BASE)
        doc["barriers"] = [{"type": "expression", "name": "b", "h": "x^2 + 𝐱^2 - 1"}]
        return yaml.safe_dump(doc, allow_unicode=True)
    if row_id == "nfkc-state-name":
        doc = copy.deepcopy(BASE)
        doc["system"]["states"] = ["x", "y", "theta", "𝐯"]
        doc["system"]["dynamics"] = {"x": "0", "y": "0", "theta": "omega", "𝐯": "a"}
        return yaml.safe_dump(doc, allow_unicode=True)
    return content


def _snapshot(root: Path) -> dict[str, str]:
    files = {}
    for path in sorted(root.rglob("*")):
        if path.is_file() and not path.name.endswith(("-wal", "-shm")):
            files[str(path.relative_to(root))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return files


def _run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as done:
        main(argv)
    out, err = capsys.readouterr()
    return done.value.code, out, err


def _assert_one_line_error(err: str, field: str, value: str) -> None:
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error:"), err
    assert field in lines[0] and value in lines[0], (field, value, lines[0])


@pytest.fixture
def scratch(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize(
    ("row", "name", "content", "field", "value"), SPEC_ROWS, ids=[r[0] for r in SPEC_ROWS]
)
def test_spec_file_rows(scratch, capsys, row, name, content, field, value):
    content = _spec_content(row, content)
    path = scratch / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    before = _snapshot(scratch)
    code, _, err = _run_cli(["simulate", str(path), "--steps", "1"], capsys)
    assert code == 2, err
    _assert_one_line_error(err, field, value)
    assert _snapshot(scratch) == before
    assert not (scratch / CANARY).exists()


# --- the store -----------------------------------------------------------------------------


def _make_store(path: Path, status: str = "converged", config_id: str = "c") -> Path:
    with TrialStore(path) as db:
        x0 = db.add_states(StateSet(np.array([[-3.0, 0, 0, 0], [-2.0, 1, 0, 0]]), "test"))
        db.add_configs([config_row(config_id)])
        run = db.begin_run("s", {}, {}, 2)
        db.add_block(run, block_result(config_id, [0, 1], status), config_row(config_id), x0, None)
        db.end_run(run, "completed", 2, 1.0)
    return path


def _store_files(root: Path) -> None:
    """The files the store and CLI-flag rows refer to, all in ``root``."""
    store = _make_store(root / "store.sqlite")
    (root / "link.sqlite").symlink_to(store)
    (root / "garbage.sqlite").write_bytes(b"this is no database\n" * 20)
    (root / "truncated.sqlite").write_bytes(store.read_bytes()[:1500])
    mangled = bytearray(store.read_bytes())
    mangled[100:400] = os.urandom(300)  # the schema page, after the file header
    (root / "mangled.sqlite").write_bytes(bytes(mangled))
    foreign = sqlite3.connect(root / "foreign.sqlite")
    foreign.execute("CREATE TABLE notes (body TEXT)")
    foreign.commit()
    foreign.close()
    (root / "folder").mkdir()
    (root / "afile.txt").write_text("a file\n")
    (root / "states-utf16.csv").write_bytes("x,y,theta,v\n-3,0,0,0\n".encode("utf-16"))
    (root / "states-nan.csv").write_text("x,y,theta,v\n-3,0,0,0\nnan,0,0,0\n")
    (root / "states-short.csv").write_text("x,y,theta,v\n-3,0,0\n")
    (root / "spec.yaml").write_text(_base_text())
    sweep = _make_store(root / "sweep.sqlite", config_id="impc-osqp/N4/m2/g0.4/paper/low/h")
    export_trials(sweep, "csv", root / "trials.csv")
    (root / "trials-short.csv").write_text("config_id,state_index\nc,0\n")


# (id, argv, field, value shown in the message)
CLI_ROWS = [
    ("simulate-steps-0", ["simulate", "unicycle", "--steps", "0"], "steps", "0"),
    ("simulate-steps-negative", ["simulate", "unicycle", "--steps", "-3"], "steps", "-3"),
    ("simulate-horizon-0", ["simulate", "unicycle", "--horizon", "0"], "mpc.horizon", "0"),
    (
        "simulate-horizon-huge",
        ["simulate", "unicycle", "--horizon", "2000000"],
        "mpc.horizon",
        "2000000",
    ),
    (
        "simulate-gamma-3",
        ["simulate", "unicycle", "--gamma", "0.4", "0.4", "0.4"],
        "mpc.gamma",
        "0.4",
    ),
    (
        "simulate-gamma-2-for-1",
        ["simulate", "unicycle", "--mcbf", "1", "--gamma", "0.4", "0.6"],
        "mpc.gamma",
        "0.6",
    ),
    ("simulate-json-folder", ["simulate", "unicycle", "--json", "folder"], "json", "folder"),
    (
        "simulate-json-store",
        ["simulate", "unicycle", "--json", "store.sqlite"],
        "json",
        "store.sqlite",
    ),
    (
        "simulate-json-is-spec",
        ["simulate", "spec.yaml", "--json", "spec.yaml"],
        "json",
        "spec.yaml",
    ),
    ("simulate-plot-suffix", ["simulate", "unicycle", "--plot", "out.xyz"], "plot", "out.xyz"),
    ("simulate-solver", ["simulate", "unicycle", "--solver", "nosuch"], "nosuch", "nosuch"),
    ("simulate-accuracy", ["simulate", "unicycle", "--accuracy", "ultra"], "accuracy", "ultra"),
    ("simulate-policy", ["simulate", "unicycle", "--policy", "magic"], "policy", "magic"),
    ("simulate-spec-folder", ["simulate", "folder"], "spec", "folder"),
    ("simulate-spec-missing", ["simulate", "missing.yaml"], "spec", "missing.yaml"),
    ("bench-workers-0", ["bench", "unicycle", "--quick", "--workers", "0"], "workers", "0"),
    (
        "bench-workers-negative",
        ["bench", "unicycle", "--quick", "--workers", "-1"],
        "workers",
        "-1",
    ),
    ("bench-states-0", ["bench", "unicycle", "--states", "0"], "states", "0"),
    ("bench-block-0", ["bench", "unicycle", "--quick", "--block", "0"], "block", "0"),
    ("bench-horizons-text", ["bench", "unicycle", "--horizons", "4,x"], "horizons", "4,x"),
    ("bench-horizons-0", ["bench", "unicycle", "--quick", "--horizons", "0"], "horizon", "0"),
    (
        "bench-states-and-file",
        ["bench", "unicycle", "--states", "5", "--states-file", "states-nan.csv"],
        "states",
        "5",
    ),
    (
        "bench-states-file-utf16",
        ["bench", "unicycle", "--states-file", "states-utf16.csv"],
        "states_file",
        "states-utf16.csv",
    ),
    (
        "bench-states-file-nan",
        ["bench", "unicycle", "--states-file", "states-nan.csv"],
        "states_file",
        "states-nan.csv",
    ),
    (
        "bench-states-file-short",
        ["bench", "unicycle", "--states-file", "states-short.csv"],
        "states_file",
        "states-short.csv",
    ),
    (
        "bench-store-folder",
        ["bench", "unicycle", "--quick", "--store", "folder"],
        "store",
        "folder",
    ),
    (
        "bench-store-garbage",
        ["bench", "unicycle", "--quick", "--store", "garbage.sqlite"],
        "store",
        "garbage.sqlite",
    ),
    (
        "bench-store-foreign",
        ["bench", "unicycle", "--quick", "--store", "foreign.sqlite"],
        "store",
        "foreign.sqlite",
    ),
    (
        "bench-store-truncated",
        ["bench", "unicycle", "--quick", "--store", "truncated.sqlite"],
        "store",
        "truncated.sqlite",
    ),
    (
        "bench-no-resume",
        ["bench", "unicycle", "--quick", "--no-resume", "--store", "store.sqlite"],
        "store",
        "store.sqlite",
    ),
    ("bench-method", ["bench", "unicycle", "--methods", "magic"], "methods", "magic"),
    ("bench-seed-negative", ["bench", "unicycle", "--quick", "--seed", "-1"], "seed", "-1"),
    (
        "bench-scheduler-malformed",
        ["bench", "unicycle", "--quick", "--scheduler", "notanaddress"],
        "scheduler",
        "notanaddress",
    ),
    ("overhead-repeats-0", ["bench-overhead", "--repeats", "0"], "repeats", "0"),
    ("overhead-steps-0", ["bench-overhead", "--steps", "0"], "steps", "0"),
    (
        "bench-store-is-spec",
        ["bench", "spec.yaml", "--quick", "--store", "spec.yaml"],
        "store",
        "spec.yaml",
    ),
    (
        "export-onto-store",
        ["bench", "export", "store.sqlite", "--out", "store.sqlite"],
        "out",
        "store.sqlite",
    ),
    (
        "export-onto-store-via-link",
        ["bench", "export", "store.sqlite", "--out", "link.sqlite"],
        "out",
        "link.sqlite",
    ),
    (
        "export-from-link-onto-store",
        ["bench", "export", "link.sqlite", "--out", "store.sqlite"],
        "out",
        "store.sqlite",
    ),
    (
        "export-onto-wal",
        ["bench", "export", "store.sqlite", "--out", "store.sqlite-wal"],
        "out",
        "store.sqlite-wal",
    ),
    (
        "export-onto-other-sqlite",
        ["bench", "export", "store.sqlite", "--out", "foreign.sqlite"],
        "out",
        "--force",
    ),
    ("export-onto-folder", ["bench", "export", "store.sqlite", "--out", "folder"], "out", "folder"),
    (
        "export-under-a-file",
        ["bench", "export", "store.sqlite", "--out", "afile.txt/t.csv"],
        "afile.txt",
        "File exists",
    ),
    ("export-format", ["bench", "export", "store.sqlite", "--format", "xml"], "format", "xml"),
    ("export-garbage", ["bench", "export", "garbage.sqlite"], "store", "garbage.sqlite"),
    ("export-truncated", ["bench", "export", "truncated.sqlite"], "store", "truncated.sqlite"),
    ("summary-garbage", ["bench", "summary", "garbage.sqlite"], "store", "garbage.sqlite"),
    ("summary-foreign", ["bench", "summary", "foreign.sqlite"], "store", "another schema"),
    ("summary-truncated", ["bench", "summary", "truncated.sqlite"], "store", "truncated.sqlite"),
    ("summary-mangled", ["bench", "summary", "mangled.sqlite"], "store", "mangled.sqlite"),
    ("summary-folder", ["bench", "summary", "folder"], "store", "folder"),
    ("summary-missing", ["bench", "summary", "nothere.sqlite"], "store", "nothere.sqlite"),
    (
        "import-missing",
        ["bench", "import", "nothere.csv", "--store", "n.sqlite"],
        "file",
        "nothere",
    ),
    ("import-folder", ["bench", "import", "folder", "--store", "n.sqlite"], "file", "folder"),
    ("import-suffix", ["bench", "import", "afile.txt", "--store", "n.sqlite"], "file", "afile.txt"),
    (
        "import-a-store",
        ["bench", "import", "store.sqlite", "--store", "n.sqlite"],
        "file",
        "SQLite",
    ),
    (
        "import-columns",
        ["bench", "import", "trials-short.csv", "--store", "n.sqlite"],
        "file",
        "x0",
    ),
    (
        "import-onto-itself",
        ["bench", "import", "trials.csv", "--store", "trials.csv"],
        "store",
        "trials.csv",
    ),
    (
        "import-into-garbage",
        ["bench", "import", "trials.csv", "--store", "garbage.sqlite"],
        "store",
        "garbage.sqlite",
    ),
    (
        "import-into-foreign",
        ["bench", "import", "trials.csv", "--store", "foreign.sqlite"],
        "store",
        "another schema",
    ),
    (
        "import-into-folder",
        ["bench", "import", "trials.csv", "--store", "folder"],
        "store",
        "folder",
    ),
    (
        "overhead-horizons",
        ["bench-overhead", "--horizons", "4,a"],
        "horizons",
        "4,a",
    ),
    ("overhead-json-store", ["bench-overhead", "--json", "store.sqlite"], "json", "store.sqlite"),
    ("study-unknown-solver", ["study", "unicycle", "--solvers", "gurobi"], "solver", "gurobi"),
    ("study-spec-missing", ["study", "missing.yaml"], "spec", "missing.yaml"),
    ("study-plane-one-state", ["study", "unicycle", "--plane", "x"], "plane", "x"),
    ("study-plane-unknown-state", ["study", "unicycle", "--plane", "x,z"], "plane", "x,z"),
    ("study-plane-same-state", ["study", "unicycle", "--plane", "x,x"], "plane", "x,x"),
    ("study-no-states", ["study", "unicycle", "--states", "0"], "states", "0"),
    ("study-unknown-method", ["study", "unicycle", "--methods", "impc,mpc"], "methods", "mpc"),
    ("study-unknown-tier", ["study", "unicycle", "--accuracy", "ultra"], "accuracy", "ultra"),
    ("study-horizon-0", ["study", "unicycle", "--horizons", "0"], "horizons", "0"),
    ("unknown-option", ["simulate", "unicycle", "--stepz", "3"], "--stepz", "--stepz"),
    ("steps-not-integer", ["simulate", "unicycle", "--steps", "abc"], "--steps", "integer"),
]


@pytest.mark.parametrize(("row", "argv", "field", "value"), CLI_ROWS, ids=[r[0] for r in CLI_ROWS])
def test_cli_rows(scratch, capsys, row, argv, field, value):
    _store_files(scratch)
    before = _snapshot(scratch)
    code, _, err = _run_cli(argv, capsys)
    assert code == 2, err
    _assert_one_line_error(err, field, value)
    assert _snapshot(scratch) == before
    assert not (scratch / CANARY).exists()


# --- the Python API ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def controllers():
    from impc_framework.baselines.nmpc import NMPC
    from impc_framework.controller import IterativeMPC

    spec = load_spec("unicycle", horizon=4)
    return IterativeMPC(spec), NMPC(spec)


def _impc_step(x):
    return lambda ctrl: ctrl[0].step(x)


API_ROWS: list[tuple[str, Callable, str, str]] = [
    ("load-spec-typo", lambda c: load_spec("unicycle", gama=0.9), "load_spec", "gama"),
    ("load-spec-steps-typo", lambda c: load_spec("unicycle", stepz=3), "load_spec", "stepz"),
    ("step-2d", _impc_step(np.zeros((1, 4))), "state", "(1, 4)"),
    ("step-column", _impc_step(np.zeros((4, 1))), "state", "(4, 1)"),
    ("step-complex", _impc_step(np.array([-3, 0, 0, 0j])), "state", "complex"),
    ("step-short", _impc_step(np.zeros(3)), "state", "(3,)"),
    ("step-nan", _impc_step([np.nan, 0, 0, 0]), "state", "nan"),
    ("step-strings", _impc_step(["-3", "0", "0", "0"]), "state", "'-3'"),
    ("step-bool", _impc_step(np.array([True, False, True, False])), "state", "bool"),
    ("nmpc-step-2d", lambda c: c[1].step(np.zeros((2, 2))), "state", "(2, 2)"),
    ("simulate-steps-0", lambda c: _simulate(c[0], 0), "steps", "0"),
    ("simulate-steps-negative", lambda c: _simulate(c[0], -1), "steps", "-1"),
    ("simulate-steps-bool", lambda c: _simulate(c[0], True), "steps", "True"),
    ("simulate-steps-float", lambda c: _simulate(c[0], 2.5), "steps", "2.5"),
    ("simulate-x0-2d", lambda c: _simulate(c[0], 1, np.zeros((1, 4))), "x0", "(1, 4)"),
    (
        "with-mpc-horizon-huge",
        lambda c: c[0].spec.with_mpc(horizon=10**6),
        "mpc.horizon",
        "IMPC_MAX_HORIZON",
    ),
    ("with-mpc-gamma-string", lambda c: c[0].spec.with_mpc(gamma=("0.4", 0.4)), "gamma", "'0.4'"),
    (
        "sweep-workers-0",
        lambda c: run_sweep("unicycle", Grid(), workers=0, progress=False),
        "workers",
        "0",
    ),
    (
        "sweep-workers-bool",
        lambda c: run_sweep("unicycle", Grid(), workers=True, progress=False),
        "workers",
        "True",
    ),
]


def _simulate(ctrl, steps, x0=None):
    from impc_framework.simulate import simulate

    return simulate(ctrl, x0, steps=steps)


@pytest.mark.parametrize(("row", "call", "field", "value"), API_ROWS, ids=[r[0] for r in API_ROWS])
def test_api_rows(controllers, scratch, row, call, field, value):
    with pytest.raises(SpecError) as info:
        call(controllers)
    message = str(info.value)
    assert "\n" not in message
    assert field in info.value.field and value in message, message
    assert list(scratch.iterdir()) == []


@pytest.mark.parametrize(
    ("exc", "needle"),
    [
        (FileNotFoundError(2, "No such file or directory", "/nowhere/x.csv"), "/nowhere/x.csv"),
        (sqlite3.DatabaseError("file is not a database"), "store"),
        (UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"), "UTF-8"),
        (RecursionError("maximum recursion depth exceeded"), "nested too deeply"),
        (MemoryError(), "IMPC_MAX_HORIZON"),
        (SpecError("mpc.gamma", True, "must be a number"), "mpc.gamma"),
    ],
)
def test_the_boundary_turns_environment_errors_into_one_line(exc, needle):
    line = error_line(exc)
    assert needle in line and "\n" not in line


def test_the_boundary_keeps_the_traceback_of_a_bug(monkeypatch):
    import impc_framework.cli as cli

    def broken(**_: object) -> None:
        raise ZeroDivisionError("a bug, not bad input")

    monkeypatch.setattr(cli, "app", broken)
    with pytest.raises(ZeroDivisionError):
        main(["solvers"])


def test_the_table_has_at_least_60_rows():
    assert len(SPEC_ROWS) + len(CLI_ROWS) + len(API_ROWS) >= 60


# --- one regression test per item of issue 13 ----------------------------------------------


def test_export_never_replaces_the_store_and_force_is_needed_for_other_sqlite(scratch, capsys):
    store = _make_store(scratch / "store.sqlite")
    other = _make_store(scratch / "other.sqlite", config_id="d")
    good = store.read_bytes()
    code, _, err = _run_cli(["bench", "export", "store.sqlite", "--out", "store.sqlite"], capsys)
    assert code == 2 and store.read_bytes() == good
    code, _, err = _run_cli(["bench", "export", "store.sqlite", "--out", "other.sqlite"], capsys)
    assert code == 2 and "--force" in err
    code, out, err = _run_cli(
        ["bench", "export", "store.sqlite", "--out", "other.sqlite", "--force"], capsys
    )
    assert code == 0, err
    assert other.read_text().startswith("config_id,")
    code, out, _ = _run_cli(["bench", "export", "store.sqlite"], capsys)
    assert code == 0 and (scratch / "store.trials.csv").read_text().count("\n") == 3


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "out.json"
    atomic_write(path, "old")
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text("half of the new con")
        raise RuntimeError("disk full")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]
    atomic_write(path, "new")
    assert path.read_text() == "new" and path.stat().st_mode & 0o777 != 0o600


def test_summary_and_export_open_the_store_read_only(scratch, capsys):
    store = _make_store(scratch / "store.sqlite")
    before = hashlib.sha256(store.read_bytes()).hexdigest()
    store.chmod(0o444)
    try:
        code, out, err = _run_cli(["bench", "summary", "store.sqlite"], capsys)
        assert code == 0, err
        code, _, err = _run_cli(["bench", "export", "store.sqlite", "--out", "t.csv"], capsys)
        assert code == 0, err
    finally:
        store.chmod(0o644)
    assert hashlib.sha256(store.read_bytes()).hexdigest() == before


def test_the_store_lock_is_keyed_on_the_resolved_path(tmp_path):
    store = _make_store(tmp_path / "store.sqlite")
    (tmp_path / "link.sqlite").symlink_to(store)
    with TrialStore(store), pytest.raises(SpecError, match="another sweep"):
        TrialStore(tmp_path / "link.sqlite")


def test_a_writer_refuses_a_foreign_or_corrupt_file_before_writing_anything(tmp_path):
    foreign = tmp_path / "notes.sqlite"
    conn = sqlite3.connect(foreign)
    conn.execute("CREATE TABLE notes (body TEXT)")
    conn.commit()
    conn.close()
    before = foreign.read_bytes()
    with pytest.raises(SpecError, match="another schema"):
        TrialStore(foreign)
    assert foreign.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.sqlite"]


def test_error_trials_are_counted_and_shown_in_the_summary(scratch, capsys):
    _make_store(scratch / "store.sqlite", status="error")
    summary = summarize(scratch / "store.sqlite")
    assert summary["errors"].tolist() == [2]
    code, out, err = _run_cli(["bench", "summary", "store.sqlite"], capsys)
    assert code == 0, err
    header = next(line for line in out.splitlines() if "infeas" in line)
    row = next(line for line in out.splitlines() if line.strip().startswith("impc/osqp"))
    assert "error" in header and "100.0" in row.split()


def test_the_recorded_worker_count_is_the_number_of_processes_run(tmp_path):
    """With every trial stored, no process starts: the run records 0, not the requested 8."""
    source = SpecSource.read("unicycle")
    grid = Grid(methods=("impc",), horizons=(4,), mcbfs=(2,), gammas=(0.4,))
    (config,) = grid.configs(source.load())
    cid = config.config_id(source.hash)
    states = StateSet(np.array([[-3.0, 0, 0, 0], [-2.0, 1, 0, 0]]), "test")
    store = tmp_path / "store.sqlite"
    with TrialStore(store) as db:
        x0 = db.add_states(states)
        run = db.begin_run("s", {}, {}, 2)
        db.add_block(run, block_result(cid, [0, 1]), config_row(cid, spec="unicycle"), x0, None)
    result = run_sweep("unicycle", grid, states, store=store, workers=8, progress=False)
    assert result.inserted == 0
    assert result.settings["workers"] == 0
    assert result.executor == "local pool, 0 processes"


def test_limits_are_raised_by_their_environment_variables(tmp_path, monkeypatch):
    path = tmp_path / "s.yaml"
    path.write_text(_edit("mpc.horizon", 1500))
    with pytest.raises(SpecError, match="IMPC_MAX_HORIZON"):
        load_spec(path)
    monkeypatch.setenv("IMPC_MAX_HORIZON", "2000")
    assert load_spec(path).mpc.horizon == 1500
    monkeypatch.setenv("IMPC_MAX_HORIZON", "lots")
    with pytest.raises(SpecError, match="IMPC_MAX_HORIZON"):
        load_spec(path)
    monkeypatch.delenv("IMPC_MAX_HORIZON")
    path.write_text("a: &a [x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a]\n")
    monkeypatch.setenv("IMPC_MAX_SPEC_NODES", "50")
    with pytest.raises(SpecError, match="IMPC_MAX_SPEC_NODES"):
        load_spec(path)


def test_yaml_merge_keys_may_override_and_plain_scalars_broadcast(tmp_path):
    """The strict loader keeps what YAML means: a merge is not a duplicate, one γ is every order."""
    text = _base_text().replace("mpc:\n", "defaults: &d {horizon: 8}\nmpc:\n  <<: *d\n", 1)
    path = tmp_path / "s.yaml"
    path.write_text(text.replace("defaults:", "x_defaults:"))
    data, _ = read_spec(path)
    assert data["mpc"]["horizon"] == 24
    assert load_spec("unicycle", gamma=0.6).mpc.gamma == (0.6, 0.6)


@pytest.mark.parametrize(
    ("written", "read"),
    [("1.0e4", 1.0e4), ("1e4", 1.0e4), ("2E-3", 2e-3), (".5e3", 500.0), ("1.0e+4", 1.0e4)],
)
def test_yaml_exponents_are_numbers_as_in_yaml_1_2_and_toml(tmp_path, written, read):
    """PyYAML reads ``1.0e4`` as text (YAML 1.1); a spec reads it as the number it is written
    as, while a quoted one stays text and is refused."""
    path = tmp_path / "s.yaml"
    path.write_text(_base_text().replace("mpc:\n", f"mpc:\n  elastic: {{weight: {written}}}\n", 1))
    assert load_spec(path).mpc.elastic_box.weight == pytest.approx(read)
    path.write_text(
        _base_text().replace("mpc:\n", f'mpc:\n  elastic: {{weight: "{written}"}}\n', 1)
    )
    with pytest.raises(SpecError, match="mpc.elastic.weight"):
        load_spec(path)


@pytest.mark.slow
def test_a_real_subprocess_reports_bad_input_in_one_line(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(_edit("mpc.gamma", True))
    proc = subprocess.run(
        [sys.executable, "-m", "impc_framework", "simulate", str(path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2
    _assert_one_line_error(proc.stderr, "mpc.gamma", "True")


@pytest.mark.slow
def test_a_sweep_records_the_processes_it_started_not_the_ones_asked_for(tmp_path):
    from impc_framework.bench import load_runs

    grid = Grid(methods=("impc",), horizons=(4,), mcbfs=(2,), gammas=(0.4,))
    states = StateSet(np.array([[-3.0, 0, 0, 0], [-2.0, 1, 0, 0]]), "test")
    store = tmp_path / "store.sqlite"
    result = run_sweep("unicycle", grid, states, store=store, workers=4, progress=False)
    assert result.inserted == 2 and result.executor == "local pool, 1 processes"
    settings = json.loads(load_runs(store)["settings"].iloc[-1])
    assert settings["workers"] == 1 and settings["executor"] == result.executor
