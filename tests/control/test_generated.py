"""The generated C controller (``mpc.path: generated``) against the Python definition.

The C computes the same QP data as CVXPY's map (to rounding), solves it as the Python DAQP
plugin does, and runs the same scheme: its closed loops equal the Python path with DAQP on every
shipped spec and example, QP by QP and step by step.
"""

from __future__ import annotations

import glob
import json
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from impc_framework import IterativeMPC, load_spec, simulate
from impc_framework.codegen.build import build_library, find_compiler
from impc_framework.config import ConvergenceConfig
from impc_framework.data import data_path
from impc_framework.errors import CompilerNotFound, SpecError
from impc_framework.solvers import get_solver
from tests.scripts import ROOT

try:
    find_compiler()
except CompilerNotFound as missing:
    pytest.skip(f"no C compiler: {missing}", allow_module_level=True)

EXAMPLES = sorted(
    glob.glob(str(ROOT / "examples" / "*.y*ml")) + glob.glob(str(ROOT / "examples" / "*.toml"))
)
PAPER_STATES = np.loadtxt(data_path("initial_states_1000.csv"), delimiter=",", skiprows=1)


def _generated(spec, **kwargs):
    return IterativeMPC(spec.with_mpc(path="generated"), **kwargs)


def _linearization_point(spec, rng):
    """A random plan near the spec's start, its rollout, and a trust region's bounds."""
    system, N = spec.model.system, spec.mpc.horizon
    x = spec.initial_state + 0.1 * rng.normal(size=system.n)
    scale = np.where(np.isfinite(system.u_upper), np.abs(system.u_upper), 1.0)
    U = np.clip(0.3 * scale * rng.normal(size=(N, system.q)), system.u_lower, system.u_upper)
    X = system.rollout(x, U)
    lower = np.maximum(np.tile(system.u_lower, (N, 1)), U - 1.5)
    upper = np.minimum(np.tile(system.u_upper, (N, 1)), U + 1.5)
    return x, X, U, lower, upper


@pytest.mark.parametrize(
    "source",
    [
        "unicycle",
        "examples/moving_obstacle.yaml",
        "examples/polygon_room.yaml",
        "examples/triple_integrator.yaml",
        "examples/reference_tracking.yaml",
        "examples/agents_swap.yaml",
    ],
)
def test_qp_data_are_cvxpys_map_of_the_linearization(source):
    spec = load_spec(source if source == "unicycle" else ROOT / source)
    controller = _generated(spec)
    generated, rng = controller._generated, np.random.default_rng(3)
    params = spec.model.world.defaults + 0.05 * np.arange(spec.model.world.size)
    controller.step(
        spec.initial_state, t=0.7, parameters=dict(zip(spec.model.world.names, params, strict=True))
    )
    for elastic, cftoc in controller._cftocs.items():
        x, X, U, lower, upper = _linearization_point(spec, rng)
        _, data, _ = generated.solve_qp(x, X, U, lower, upper, elastic)
        cftoc.set_time(0.7, params)
        cftoc.set_parameters(x, X, U)
        cftoc.set_input_bounds(lower, upper)
        q, Ax, l, u = cftoc.qp_vectors()
        for name, c_value, python in (
            ("Ax", data["Ax"], Ax),
            ("q", data["q"], q),
            ("l", data["l"], l),
            ("u", data["u"], u),
        ):
            assert np.array_equal(np.isfinite(c_value), np.isfinite(python)), name
            finite = np.isfinite(python)
            scale = 1.0 + np.abs(python[finite])
            assert np.max(np.abs(c_value[finite] - python[finite]) / scale, initial=0.0) < 1e-12, (
                name
            )


@pytest.mark.parametrize(
    "source",
    ["unicycle", "examples/double_integrator_slalom.yaml", "examples/polygon_room.yaml"],
)
def test_each_qp_is_the_cvxpy_definitions_optimum_at_high(source):
    # The optimum's value and feasibility against Clarabel at high, and the point against the
    # Python DAQP plugin (the same algorithm): these QPs are flat in some inputs, where two
    # exact solvers may differ by 1e-4 at equal cost (DAQP's is the lower, by 1e-10).
    spec = load_spec(source if source == "unicycle" else ROOT / source).with_mpc(accuracy="high")
    controller = _generated(spec)
    controller.step(spec.initial_state)
    clarabel, daqp = get_solver("clarabel"), get_solver("daqp")
    rng = np.random.default_rng(5)
    compared = 0
    for _ in range(4):
        for elastic, cftoc in controller._cftocs.items():
            x, X, U, lower, upper = _linearization_point(spec, rng)
            status, data, value = controller._generated.solve_qp(x, X, U, lower, upper, elastic)
            cftoc.set_time(0.0)
            cftoc.set_parameters(x, X, U)
            cftoc.set_input_bounds(lower, upper)
            qp = cftoc.qp_data()
            reference = clarabel.setup(qp, clarabel.settings("high")).solve()
            assert (status == 0) == reference.status.ok, (elastic, status, reference.status)
            if status != 0:
                continue
            z = data["z"]
            optimum = cftoc.objective_value(reference.x)
            assert abs(value - optimum) <= 1e-8 * abs(optimum), (value, optimum)
            rows = qp.A @ z
            assert np.all(rows >= qp.l - 1e-8) and np.all(rows <= qp.u + 1e-8)
            python = daqp.setup(qp, daqp.settings("high")).solve()
            # The elastic QP is solved by proximal iterations: to the tier, not to rounding.
            tol = 1e-6 if elastic else 1e-9
            assert np.max(np.abs(z - python.x) / (1.0 + np.abs(python.x))) < tol
            compared += 1
    assert compared >= 4


def test_an_infeasible_qp_is_reported_infeasible_never_solved(unicycle):
    # Paper state 9 leaves the state box whatever the input: its first QP has no solution.
    controller = _generated(unicycle)
    x = PAPER_STATES[9]
    controller.step(x)
    system, N = unicycle.model.system, unicycle.mpc.horizon
    U = np.zeros((N, system.q))
    box = np.tile(system.u_lower, (N, 1)), np.tile(system.u_upper, (N, 1))
    status, _, value = controller._generated.solve_qp(x, system.rollout(x, U), U, *box)
    assert status == 2 and np.isnan(value)  # IMPC_QP_INFEASIBLE, no objective


@pytest.mark.parametrize("source", ["unicycle", "examples/moving_obstacle.yaml"])
def test_the_closed_loop_is_the_python_daqp_paths(source):
    spec = load_spec(source if source == "unicycle" else ROOT / source)
    python, generated = (
        simulate(IterativeMPC(spec, "daqp")),
        simulate(_generated(spec, solver="daqp")),
    )
    assert generated.status == python.status
    assert generated.states.shape == python.states.shape
    assert np.max(np.abs(generated.states - python.states)) < 1e-9
    assert [r.iterations for r in generated.results] == [r.iterations for r in python.results]
    assert [r.status for r in generated.results] == [r.status for r in python.results]
    assert all(r.solver == "daqp" and np.isfinite(r.native_time_s) for r in generated.results)


@pytest.mark.slow
@pytest.mark.parametrize("source", EXAMPLES, ids=lambda p: os.path.basename(p))
def test_every_example_closes_the_loop_as_the_python_daqp_path(source):
    spec = load_spec(source)
    controller = _generated(spec)  # the rule's solver: its plugin is the Python reference
    python, generated = simulate(IterativeMPC(spec, controller.solver_name)), simulate(controller)
    assert generated.status == python.status
    assert np.max(np.abs(generated.states - python.states)) < 1e-6
    assert sum(r.iterations for r in generated.results) == sum(r.iterations for r in python.results)
    assert generated.min_h == pytest.approx(python.min_h, abs=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize(
    "changes",
    [
        {"linearization": "previous-iterate", "convergence": ConvergenceConfig(policy="reference")},
        {"convergence": ConvergenceConfig(qps_per_step=1)},
        {"damping": 0.5},
    ],
    ids=["paper-scheme", "rti", "damped"],
)
def test_the_other_schemes_close_the_loop_as_python(unicycle, changes):
    spec = unicycle.with_mpc(**changes)
    python, generated = simulate(IterativeMPC(spec, "daqp")), simulate(_generated(spec))
    assert np.max(np.abs(generated.states - python.states)) < 1e-9
    assert [r.iterations for r in generated.results] == [r.iterations for r in python.results]


@pytest.mark.slow
def test_at_high_the_closed_loop_is_the_cvxpy_definitions(unicycle):
    spec = unicycle.with_mpc(accuracy="high")
    reference = simulate(IterativeMPC(spec.with_mpc(path="cvxpy"), "clarabel"))
    generated = simulate(_generated(spec))
    # 6.2e-6 measured: the QPs are flat in some inputs (see the QP-by-QP test), where exact
    # solvers part by 1e-4 at equal cost; against the Python DAQP path the loop agrees to 1e-13.
    assert np.max(np.abs(generated.states - reference.states)) < 2e-5
    assert generated.min_h == pytest.approx(reference.min_h, abs=1e-6)


def test_cold_steps_from_the_paper_states_end_as_pythons(unicycle):
    # Paper states 9 and 30 start with an infeasible hard QP: the elastic mode solves them.
    python, generated = IterativeMPC(unicycle, "daqp"), _generated(unicycle)
    for i, x in enumerate(PAPER_STATES[:40]):
        python.reset()
        generated.reset()
        a, b = python.step(x), generated.step(x)
        assert a.status is b.status and a.iterations == b.iterations, i
        if a.status.applied:
            # The elastic QP is solved by proximal iterations to the tier's tolerance.
            assert np.max(np.abs(a.U - b.U)) < 1e-3, i
        if i in (9, 30):
            assert b.status.applied, (i, b.message)


def test_a_hot_start_gives_the_cold_answer(unicycle):
    warm = _generated(unicycle)
    trajectory = simulate(warm, steps=6)  # the workspace holds the last working set
    cold = _generated(unicycle)
    cold.step(unicycle.initial_state)
    rng = np.random.default_rng(11)
    for _ in range(5):
        x, X, U, lower, upper = _linearization_point(unicycle, rng)
        x = trajectory.states[-1]
        X = unicycle.model.system.rollout(x, U)
        hot = warm._generated.solve_qp(x, X, U, lower, upper)
        cold.reset()
        fresh = cold._generated.solve_qp(x, X, U, lower, upper)
        assert hot[0] == fresh[0] == 0
        assert np.max(np.abs(hot[1]["z"] - fresh[1]["z"])) < 1e-9 * (
            1 + np.abs(fresh[1]["z"]).max()
        )


@pytest.mark.slow
def test_ten_thousand_steps_do_not_grow_memory(unicycle):
    controller = _generated(unicycle)
    trajectory = simulate(controller)

    def resident() -> int:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

    states = trajectory.states
    for k in range(1000):  # warm-up: every buffer that lives is allocated
        controller.step(states[k % len(states)], t=0.1 * k)
    before = resident()
    for k in range(10_000):
        if k % len(states) == 0:
            controller.reset()
        controller.step(states[k % len(states)], t=0.1 * k)
    assert resident() - before < 2 << 20


def test_the_cache_is_keyed_by_the_controller_itself(unicycle, tmp_path, monkeypatch):
    monkeypatch.setenv("IMPC_CACHE_DIR", str(tmp_path / "cache"))
    first = _generated(unicycle)._generated.library
    again = _generated(unicycle)._generated.library
    other = _generated(unicycle.with_mpc(gamma=(0.3, 0.7)))._generated.library
    assert first.built and not again.built and again.path == first.path
    assert other.built and other.key != first.key
    assert sorted(
        p.name for p in (tmp_path / "cache" / "generated").iterdir() if p.is_dir()
    ) == sorted([first.key, other.key])


def test_two_processes_building_one_key_at_once_both_get_it(tmp_path):
    cache = tmp_path / "cache"
    code = textwrap.dedent(
        """
        import json
        from impc_framework import IterativeMPC, load_spec
        c = IterativeMPC(load_spec("unicycle").with_mpc(path="generated", horizon=9))
        lib = c._generated.library
        r = c.step(c.spec.initial_state)
        print(json.dumps({"built": lib.built, "path": str(lib.path), "status": r.status.value}))
        """
    )
    env = {**os.environ, "IMPC_CACHE_DIR": str(cache)}
    procs = [
        subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)
        for _ in range(2)
    ]
    results = [json.loads(p.communicate(timeout=600)[0]) for p in procs]
    assert [p.returncode for p in procs] == [0, 0]
    assert sorted(r["built"] for r in results) == [False, True]
    assert results[0]["path"] == results[1]["path"]
    assert {r["status"] for r in results} == {"converged"}


def test_without_a_compiler_the_generated_path_says_what_to_install(tmp_path):
    spec = tmp_path / "s.yaml"
    spec.write_text(
        (ROOT / "examples" / "unicycle.yaml")
        .read_text()
        .replace("mpc:\n", "mpc:\n  path: generated\n", 1)
    )
    env = {**os.environ, "CC": str(tmp_path / "no-such-cc"), "IMPC_CACHE_DIR": str(tmp_path / "c")}
    out = subprocess.run(
        [sys.executable, "-m", "impc_framework", "simulate", str(spec), "--steps", "1"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert out.returncode == 2, out.stderr
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "C compiler" in lines[0] and "install" in lines[0], out.stderr


def test_build_reports_a_compiler_error_in_one_message(tmp_path, monkeypatch):
    monkeypatch.setenv("IMPC_CACHE_DIR", str(tmp_path))
    with pytest.raises(CompilerNotFound, match="failed to build"):
        build_library({"broken.c": "int f(void) { return }\n"})


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("make") is None, reason="no make on this machine")
def test_the_exported_library_builds_with_make_and_runs_the_pythons_loop(unicycle, tmp_path):
    out = tmp_path / "controller"
    done = subprocess.run(
        [sys.executable, "-m", "impc_framework", "codegen", "unicycle", "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = "/usr/bin:/bin"  # no Python needed
    subprocess.run(["make", "-s"], cwd=out, check=True, env=env, capture_output=True)
    run = subprocess.run(["./example"], cwd=out, check=True, capture_output=True, text=True)
    rows = [line.split(",") for line in run.stdout.strip().splitlines()]
    n, q = unicycle.model.system.n, unicycle.model.system.q
    states = np.array([[float(v) for v in row[2 : 2 + n]] for row in rows])
    inputs = np.array([[float(v) for v in row[2 + n : 2 + n + q]] for row in rows[:-1]])
    python = simulate(_generated(unicycle))
    assert states.shape == python.states.shape
    assert np.max(np.abs(states - python.states)) < 1e-9
    assert np.max(np.abs(inputs - python.inputs)) < 1e-9
    check = subprocess.run(
        ["make", "-s", "check"], cwd=out, env=env, capture_output=True, text=True
    )
    assert check.returncode == 0 and "allocations while stepping: 0" in check.stderr, check.stderr
    for name in ("Makefile", "CMakeLists.txt", "impc.h", "README.md", "daqp/lib/libdaqpstat.a"):
        assert (out / name).is_file(), name
    if shutil.which("cmake"):
        build = tmp_path / "build"
        subprocess.run(
            ["cmake", "-S", str(out), "-B", str(build)], check=True, capture_output=True, env=env
        )
        subprocess.run(["cmake", "--build", str(build)], check=True, capture_output=True, env=env)
        assert (build / "example").is_file()


def test_auto_takes_the_generated_path_where_a_compiler_is_found(unicycle, monkeypatch):
    monkeypatch.delenv("IMPC_DEFAULT_PATH", raising=False)
    controller = IterativeMPC(unicycle)
    result = controller.step(unicycle.initial_state)
    assert controller.path == "generated" and result.settings["path"] == "generated"
    assert np.isfinite(result.native_time_s) and "path_note" not in result.settings
    # A solver without a C backend, named in the spec, keeps its Python path, and says why.
    named = load_spec("unicycle", solver="osqp")
    fallback = IterativeMPC(named)
    assert fallback.path == "fast" and "osqp" in fallback.path_note
    assert IterativeMPC(unicycle, "clarabel").path == "fast"
    monkeypatch.setenv("IMPC_DEFAULT_PATH", "sideways")
    with pytest.raises(SpecError, match="IMPC_DEFAULT_PATH"):
        IterativeMPC(unicycle)


def test_without_a_compiler_auto_runs_fast_and_the_record_says_so(tmp_path):
    env = {**os.environ, "CC": str(tmp_path / "no-cc"), "IMPC_CACHE_DIR": str(tmp_path / "c")}
    env.pop("IMPC_DEFAULT_PATH", None)
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "impc_framework",
            "simulate",
            "unicycle",
            "--steps",
            "2",
            "--json",
            str(tmp_path / "run.json"),
        ],
        capture_output=True,
        text=True,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    record = json.loads((tmp_path / "run.json").read_text())
    assert record["path"] == "fast" and "C compiler" in record["path_note"]
    assert "path: fast, not generated" in out.stderr


def test_piqps_c_interface_is_the_abi_the_generated_path_declares():
    # The struct layouts of codegen/csrc/impc_piqp.h against libpiqpc's own defaults.
    spec = load_spec("unicycle", horizon=40)
    python = simulate(IterativeMPC(spec, "piqp"), steps=8)
    generated = simulate(_generated(spec, solver="piqp"), steps=8)
    assert generated.results[0].solver == "piqp"
    assert np.max(np.abs(generated.states - python.states)) < 1e-8
    assert [r.iterations for r in generated.results] == [r.iterations for r in python.results]
