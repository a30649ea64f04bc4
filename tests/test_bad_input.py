"""Hostile and malformed input across spec files, CLI flags, the Python API and the store.

Every CLI row runs ``impc`` in-process (``main(argv)``) in a scratch folder holding a canary
path and checks: exit code 2; one line on stderr naming the field and the value; no
traceback; no file created or changed (SQLite's own ``-wal``/``-shm`` beside a store read
read-only aside); the canary never created (nothing from a spec is executed). API rows check
the :class:`SpecError`'s field and one-line message.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import hashlib
import json
import os
import sqlite3
import stat
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml

from impc_framework.bench import StateSet, TrialStore, export_trials, run_sweep, summarize
from impc_framework.bench.grid import Grid, SpecSource
from impc_framework.boundary import error_line
from impc_framework.cli import main
from impc_framework.errors import LimitError, SpecError, StoreError
from impc_framework.fileio import atomic_path, atomic_write
from impc_framework.model.spec import load_spec, read_spec
from tests.benchrows import block_result, config_row

CANARY = "CANARY"
BASE, _ = read_spec("unicycle")
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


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


def _moving(ox: float) -> str:
    """The moving-obstacle example with the default of its parameter ``ox`` set."""
    doc = yaml.safe_load((EXAMPLES / "moving_obstacle.yaml").read_text())
    doc["parameters"]["ox"] = ox
    return yaml.safe_dump(doc, sort_keys=False)


def _expression_barrier(h: str, **simulation: object) -> str:
    """The unicycle with one ``expression`` barrier ``h`` (and ``simulation`` keys set)."""
    doc = copy.deepcopy(BASE)
    doc["barriers"] = [{"type": "expression", "name": "b", "h": h}]
    doc["simulation"].update(simulation)
    return yaml.safe_dump(doc, sort_keys=False)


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
    # issue 22: numbers that overflow, NaN barriers, tags that are not plain data
    ("mcbf-negative", "s.yaml", _edit("mpc.mcbf", -1), "mpc.mcbf", "-1"),
    (
        "center-square-overflows",
        "s.yaml",
        _edit("barriers.0.center", [1.0e200, 0]),
        "barriers.obstacle.center",
        "1e+200",
    ),
    (
        "center-qp-data-overflows",
        "s.yaml",
        _edit("barriers.0.center", [1.0e120, 0]),
        "barriers.obstacle.center",
        "1e+120",
    ),
    ("parameter-overflows", "s.yaml", _moving(1.0e200), "barriers.crossing.center", "1e+200"),
    (
        "radius-power-overflows",
        "s.yaml",
        _edit("barriers.0.radius", "10**400"),
        "radius",
        "10**400",
    ),
    ("h-nan-at-x0", "s.yaml", _expression_barrier("sqrt(x) + 1"), "barriers[0]", "nan"),
    ("h-inf-at-x0", "s.yaml", _expression_barrier("1/(x + 3)"), "barriers[0]", "inf"),
    ("dt-1e-300", "s.yaml", _edit("system.dt", 1.0e-300), "system.dt", "1e-300"),
    ("state-overflows", "s.yaml", _edit("system.dynamics.v", "a + 1e300"), "dynamics", "1e+299"),
    (
        "jacobian-overflows",
        "s.yaml",
        _edit("system.dynamics.v", "a*1e300"),
        "dynamics",
        "Jacobians",
    ),
    (
        "target-overflows-over-horizon",
        "s.yaml",
        _edit("mpc.target", ["1e300*t^2", 0, 0, 0]),
        "mpc.target",
        "±1e+15",
    ),
    (
        "yaml-binary-tag",
        "s.yaml",
        _base_text().replace("name: unicycle", "name: !!binary aGVsbG8="),
        "spec",
        "!!binary",
    ),
    ("yaml-set-tag", "s.yaml", _base_text() + "extra: !!set {a, b}\n", "spec", "!!set"),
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
    for name, (column, value) in CRAFTED.items():
        _craft(root / "trials.csv", root / name, column, value)
    pages = sqlite3.connect(root / "pages.sqlite")
    pages.execute("CREATE TABLE t (a TEXT)")
    pages.executemany("INSERT INTO t VALUES (?)", [("x" * 500,)] * 200)
    pages.commit()
    pages.close()
    broken = bytearray((root / "pages.sqlite").read_bytes())
    for page in (3, 6):  # two leaf pages: quick_check reports their cells on many lines
        broken[4096 * page + 10 : 4096 * page + 210] = b"\xff" * 200
    (root / "pages.sqlite").write_bytes(bytes(broken))
    damaged = _make_store(root / "damaged.sqlite")
    with sqlite3.connect(damaged) as conn:
        conn.execute("UPDATE trials SET time_s = 'abc' WHERE state_index = 1")
    conn.close()


# Exports whose first row holds one value no sweep writes: file name → (column, value).
CRAFTED = {
    "x0-nan.csv": ("x0", "[NaN, 0.0, 0.0, 0.0]"),
    "x0-short.csv": ("x0", "[-3.0, 0.0, 0.0]"),
    "status-bogus.csv": ("status", "bogus"),
    "time-inf.csv": ("time_s", "inf"),
    "index-negative.csv": ("state_index", "-5"),
    "index-huge.csv": ("state_index", "1000000000"),
}


def _craft(source: Path, out: Path, column: str, value: str) -> None:
    lines = source.read_text().splitlines()
    rows = list(csv.DictReader(lines))
    rows[-1][column] = value
    with out.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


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
    # issue 22
    ("simulate-mcbf-negative", ["simulate", "unicycle", "--mcbf", "-1"], "mpc.mcbf", "-1"),
    ("simulate-json-dash", ["simulate", "unicycle", "--json", "-"], "json", "'-'"),
    (
        "simulate-json-and-plot-one-file",
        ["simulate", "unicycle", "--json", "o.png", "--plot", "o.png"],
        "plot",
        "--json",
    ),
    (
        "simulate-nmpc-solver",
        ["simulate", "unicycle", "--method", "nmpc", "--solver", "osqp"],
        "method",
        "--solver",
    ),
    (
        "simulate-nmpc-linearization",
        ["simulate", "unicycle", "--method", "nmpc", "--linearization", "previous-iterate"],
        "method",
        "--linearization",
    ),
    (
        "simulate-nmpc-accuracy",
        ["simulate", "unicycle", "--method", "nmpc", "--accuracy", "high"],
        "method",
        "--accuracy",
    ),
    (
        "simulate-impc-variant",
        ["simulate", "unicycle", "--variant", "paper"],
        "method",
        "--variant",
    ),
    (
        "bench-seed-huge",
        ["bench", "unicycle", "--quick", "--seed", "1180591620717411303424"],
        "seed",
        "1180591620717411303424",
    ),
    (
        "bench-store-mangled",
        ["bench", "unicycle", "--quick", "--store", "mangled.sqlite"],
        "store",
        "mangled.sqlite",
    ),
    ("summary-damaged-row", ["bench", "summary", "damaged.sqlite"], "time_s", "'abc'"),
    ("summary-corrupt-pages", ["bench", "summary", "pages.sqlite"], "store", "corrupt"),
    *(
        (
            f"import-{name.removesuffix('.csv')}",
            ["bench", "import", name, "--store", "n.sqlite"],
            column,
            f"row 2 of {name}",
        )
        for name, (column, _) in CRAFTED.items()
    ),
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


def _char_device(path: Path) -> None:
    """A character device (the null device's numbers) at ``path``; needs root."""
    try:
        os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    except PermissionError:
        pytest.skip("making a device node needs root")


# Outputs and inputs that are not regular files: (id, what to make at NAME, argv, field, value).
# A FIFO opened for reading (or writing) blocks: each must be refused by stat alone.
SPECIAL_ROWS = [
    ("json-char-device", "device", ["simulate", "unicycle", "--json", "NAME"], "json", "device"),
    ("json-fifo", "fifo", ["simulate", "unicycle", "--json", "NAME"], "json", "FIFO"),
    ("plot-fifo", "fifo", ["simulate", "unicycle", "--plot", "NAME"], "plot", "FIFO"),
    (
        "export-out-char-device",
        "device",
        ["bench", "export", "store.sqlite", "--out", "NAME"],
        "out",
        "device",
    ),
    ("spec-fifo", "fifo", ["simulate", "NAME"], "spec", "FIFO"),
    ("spec-link-to-dev-zero", "link:/dev/zero", ["simulate", "NAME"], "spec", "device"),
    ("summary-fifo", "fifo", ["bench", "summary", "NAME"], "store", "FIFO"),
    (
        "bench-store-fifo",
        "fifo",
        ["bench", "unicycle", "--quick", "--store", "NAME"],
        "store",
        "FIFO",
    ),
    ("import-fifo", "fifo", ["bench", "import", "NAME", "--store", "n.sqlite"], "file", "FIFO"),
    ("speed-json-fifo", "fifo", ["bench-speed", "--quick", "--json", "NAME"], "json", "FIFO"),
    ("overhead-json-fifo", "fifo", ["bench-overhead", "--json", "NAME"], "json", "FIFO"),
]


@pytest.mark.parametrize(
    ("row", "make", "argv", "field", "value"), SPECIAL_ROWS, ids=[r[0] for r in SPECIAL_ROWS]
)
def test_special_file_rows(scratch, capsys, row, make, argv, field, value):
    _store_files(scratch)
    name = scratch / ("special.csv" if "import" in argv else "special.yaml")
    if make == "device":
        _char_device(name)
    elif make == "fifo":
        os.mkfifo(name)
    else:
        name.symlink_to(make.removeprefix("link:"))
    before = _snapshot(scratch)
    code, _, err = _run_cli([str(name) if a == "NAME" else a for a in argv], capsys)
    assert code == 2, err
    _assert_one_line_error(err, field, value)
    assert _snapshot(scratch) == before
    kind = os.lstat(name).st_mode
    assert stat.S_ISLNK(kind) or stat.S_ISFIFO(kind) or stat.S_ISCHR(kind)


def test_an_output_link_is_followed_to_its_target_and_stays(scratch, capsys):
    (scratch / "real.json").write_text("{}")
    (scratch / "link.json").symlink_to("real.json")
    (scratch / "dangling.json").symlink_to("later.json")
    code, _, err = _run_cli(["simulate", "unicycle", "--steps", "1", "--json", "link.json"], capsys)
    assert code == 0, err
    assert (scratch / "link.json").is_symlink()
    assert json.loads((scratch / "real.json").read_text())["steps_run"] == 1
    code, _, err = _run_cli(
        ["simulate", "unicycle", "--steps", "1", "--json", "dangling.json"], capsys
    )
    assert code == 0, err
    assert (scratch / "dangling.json").is_symlink() and (scratch / "later.json").is_file()


def test_two_outputs_through_a_hard_link_are_one_file(scratch, capsys):
    (scratch / "a.json").write_text("{}")
    os.link(scratch / "a.json", scratch / "b.gif")
    code, _, err = _run_cli(
        ["simulate", "unicycle", "--json", "a.json", "--animate", "b.gif"], capsys
    )
    assert code == 2
    _assert_one_line_error(err, "animate", "same file as --json")


# --- the Python API ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def controllers():
    from impc_framework.baselines.nmpc import NMPC
    from impc_framework.control.controller import IterativeMPC

    spec = load_spec("unicycle", horizon=4)
    moving = load_spec(EXAMPLES / "moving_obstacle.yaml", horizon=4)
    return IterativeMPC(spec), NMPC(spec), IterativeMPC(moving)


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
    # issue 22
    ("load-spec-mcbf-negative", lambda c: load_spec("unicycle", mcbf=-1), "mpc.mcbf", "-1"),
    (
        "step-time-overflows",
        lambda c: c[2].step([-3.0, 0, 0, 0], t=1e300),
        "barriers.crossing.center",
        "t = 1e+300",
    ),
    (
        "step-parameter-overflows",
        lambda c: c[2].step([-3.0, 0, 0, 0], parameters={"ox": 1e308}),
        "barriers.crossing.center",
        "1e+308",
    ),
    (
        "step-masked-array",
        _impc_step(np.ma.masked_array([-3.0, 0, 0, 0], mask=[0, 1, 0, 0])),
        "state",
        "masked",
    ),
    (
        "simulate-parameters-callable-none",
        lambda c: _simulate(c[2], 1, parameters=lambda t, x: None),
        "parameters",
        "returned None",
    ),
    (
        "sample-seed-huge",
        lambda c: StateSet.sample(c[0].spec.model, 2, 2**70),
        "seed",
        str(2**70),
    ),
]


def _simulate(ctrl, steps, x0=None, parameters=None):
    from impc_framework.closedloop.loop import simulate

    return simulate(ctrl, x0, steps=steps, parameters=parameters)


@pytest.mark.parametrize(("row", "call", "field", "value"), API_ROWS, ids=[r[0] for r in API_ROWS])
def test_api_rows(controllers, scratch, row, call, field, value):
    with pytest.raises((SpecError, LimitError)) as info:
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


@pytest.mark.parametrize("link", [Path.symlink_to, Path.hardlink_to], ids=["symlink", "hardlink"])
def test_the_store_lock_is_keyed_on_the_file_not_its_path(tmp_path, link):
    store = _make_store(tmp_path / "store.sqlite")
    link(tmp_path / "link.sqlite", store)
    with TrialStore(store), pytest.raises(StoreError, match="another sweep"):
        TrialStore(tmp_path / "link.sqlite")
    with TrialStore(tmp_path / "link.sqlite"):  # released on close
        pass
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(("-wal", "-shm"))) == [
        "link.sqlite",
        "store.sqlite",
    ]


def test_a_store_locked_by_another_connection_is_busy_after_a_bounded_wait(
    scratch, capsys, monkeypatch
):
    import impc_framework.bench.store as store_module

    monkeypatch.setattr(store_module, "_BUSY_WAIT_S", 0.2)
    store = _make_store(scratch / "store.sqlite")
    holder = sqlite3.connect(store, isolation_level=None)
    holder.execute("PRAGMA journal_mode=DELETE")
    holder.execute("BEGIN EXCLUSIVE")
    try:
        code, _, err = _run_cli(["bench", "summary", "store.sqlite"], capsys)
    finally:
        holder.close()
    assert code == 2
    _assert_one_line_error(err, "store", "busy")


def test_a_read_only_store_is_named_as_such():
    """As an unprivileged user (root writes anyway): a process of its own drops to nobody
    after its imports, in a folder that user may enter."""
    with tempfile.TemporaryDirectory() as folder:
        os.chmod(folder, 0o755)
        store = _make_store(Path(folder) / "store.sqlite")
        store.chmod(0o444)
        code = (
            "import os\n"
            "from impc_framework.bench import TrialStore, summarize\n"
            "from impc_framework.errors import StoreError\n"
            "if os.getuid() == 0:\n"
            "    os.setgid(65534)\n"
            "    os.setuid(65534)\n"
            "for use in (TrialStore, summarize):\n"
            "    try:\n"
            f"        use({str(store)!r})\n"
            "    except StoreError as exc:\n"
            "        print(exc)\n"
        )
        proc = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
        )
    lines = proc.stdout.splitlines()
    assert len(lines) == 2 and all("is read-only" in line for line in lines), (
        proc.stdout + proc.stderr
    )


def test_ctrl_c_during_a_sweep_is_raised_between_waits_not_inside_one():
    """The handler only notes the signal (a KeyboardInterrupt inside a lock's wait once ended
    in ``RuntimeError: release unlocked lock``); Python's own handler is back afterwards."""
    import signal

    from impc_framework.bench.sweep import _interrupt_between_waits

    before = signal.getsignal(signal.SIGINT)
    with _interrupt_between_waits() as interrupted:
        assert not interrupted()
        os.kill(os.getpid(), signal.SIGINT)
        assert interrupted()
    assert signal.getsignal(signal.SIGINT) is before


def _nan_later_spec(path: Path) -> Path:
    """A run whose h turns NaN on the plant: no DHOCBF row (m_cbf 0) keeps it where
    ``sqrt`` is defined, and the target lies beyond."""
    doc = yaml.safe_load(_expression_barrier("sqrt(x + 3.17)", initial_state=[-3.15, 0, 0, 0]))
    doc["mpc"].update(mcbf=0, target=[-5, 0, 0, 0])
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def test_a_nan_barrier_on_the_plant_is_never_safe(scratch, capsys):
    spec = _nan_later_spec(scratch / "s.yaml")
    code, out, err = _run_cli(["simulate", str(spec), "--steps", "4", "--json", "r.json"], capsys)
    assert code == 1, err
    assert "NON-FINITE" in err and "NON-FINITE" in out and "(safe)" not in out
    record = json.loads((scratch / "r.json").read_text())
    assert record["safe"] is False and record["nonfinite_steps"]
    assert "RuntimeWarning" not in err


def test_the_verdict_reaches_stderr_when_stdout_fails(scratch, capsys, monkeypatch):
    from rich.console import Console

    import impc_framework.cli as cli

    spec = _nan_later_spec(scratch / "s.yaml")
    full = open("/dev/full", "w", buffering=1)
    try:
        monkeypatch.setattr(cli, "console", Console(file=full))
        code, _, err = _run_cli(["simulate", str(spec), "--steps", "4"], capsys)
    finally:
        with contextlib.suppress(OSError):  # what is still buffered cannot be written either
            full.close()
    assert code != 0
    assert "NON-FINITE" in err and "No space left on device" in err


def test_a_writer_refuses_a_foreign_or_corrupt_file_before_writing_anything(tmp_path):
    foreign = tmp_path / "notes.sqlite"
    conn = sqlite3.connect(foreign)
    conn.execute("CREATE TABLE notes (body TEXT)")
    conn.commit()
    conn.close()
    before = foreign.read_bytes()
    with pytest.raises(StoreError, match="another schema"):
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
    with pytest.raises(LimitError, match="IMPC_MAX_HORIZON"):
        load_spec(path)
    monkeypatch.setenv("IMPC_MAX_HORIZON", "2000")
    assert load_spec(path).mpc.horizon == 1500
    monkeypatch.setenv("IMPC_MAX_HORIZON", "lots")
    with pytest.raises(LimitError, match="IMPC_MAX_HORIZON"):
        load_spec(path)
    monkeypatch.delenv("IMPC_MAX_HORIZON")
    path.write_text("a: &a [x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a]\n")
    monkeypatch.setenv("IMPC_MAX_SPEC_NODES", "50")
    with pytest.raises(LimitError, match="IMPC_MAX_SPEC_NODES"):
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


@pytest.mark.parametrize("interrupted", [True, False], ids=["interrupted", "finished"])
def test_a_report_moves_a_notebook_into_its_folder_only_when_executed(
    tmp_path, monkeypatch, interrupted
):
    """papermill stands in for the kernel here: it writes its output notebook cell by cell, so
    a run stopped halfway leaves a notebook with a cell still running wherever it writes."""
    import papermill as pm

    import impc_framework.reporting.report as report

    def execute(source, output, **_):
        Path(output).write_text('{"cells": [{"metadata": {"execution": "running"}}]}')
        if interrupted:
            raise KeyboardInterrupt
        Path(output).write_text('{"cells": []}')

    monkeypatch.setattr(pm, "execute_notebook", execute)
    notebook = tmp_path / "notebooks" / "speed_benchmark.ipynb"
    if interrupted:
        with pytest.raises(KeyboardInterrupt):
            report.run_report(tmp_path, only=["speed_benchmark"], log=lambda _: None)
        assert not notebook.exists()
        assert not any((tmp_path / "notebooks").iterdir())
    else:
        report.run_report(tmp_path, only=["speed_benchmark"], log=lambda _: None)
        assert notebook.read_text() == '{"cells": []}'
