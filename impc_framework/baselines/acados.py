"""acados as a contender: the stage-wise NMPC-DHOCBF NLP exported to a worker in acados' own env.

acados solves an optimal control problem with one generic stage (the same dimensions and
CasADi expressions at every stage ``0..N−1``, a terminal stage, per-stage parameters and
bounds). :func:`acados_problem` makes that from the *one* definition of the NLP, the
stage-wise form FATROP solves (:mod:`~impc_framework.baselines.stagewise`), with no second
NLP; :func:`sx_tape` carries its functions as SX instruction lists. The worker,
``benchmarks/acados/worker.py``, runs in the acados environment and is driven over JSON
lines; :class:`AcadosNMPC` is its controller in this process (``.step(x)``/``.reset()``
like the NMPC). How the export works: docs/choices.md ("acados in the speed benchmark",
"The acados export").
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import casadi as ca
import numpy as np

from impc_framework import validate
from impc_framework.baselines.nmpc import NMPC
from impc_framework.baselines.stagewise import StagewiseNLP
from impc_framework.control.results import StepResult, StepStatus, Timings, project_input
from impc_framework.errors import SpecError
from impc_framework.model.spec import Spec
from impc_framework.model.world import check_time

# acados 0.2 has no infinity: the DHOCBF rows' upper bound and the padded rows' lower bound.
# HPIPM's interior point needs it moderate: at 1e9 its QPs end at 50 iterations unconverged
# (status 1-2, which SQP-RTI passes on), at 1e4 they converge in 7-13. A step whose row
# comes within a tenth of it is refused (the bound would be a constraint of its own).
BIG = 1e4
# Where the acados environment lives, relative to the repository root, and what builds it.
ENV_DIR = Path("benchmarks") / "acados"
SETUP_COMMAND = "bash benchmarks/acados/setup.sh"

# acados' solver settings per variant. ``calls`` solve calls per step; ``count_sqp``: a call's
# QPs are its SQP iterations (else one per call, SQP-RTI). EXACT needs PROJECT: without it
# 76 % of the paper's cold states fail (indefinite Hessians).
ACADOS_VARIANTS: dict[str, dict[str, Any]] = {
    "sqp": {
        "nlp_solver_type": "SQP",
        "hessian_approx": "EXACT",
        "regularize_method": "PROJECT",
        "tol": 1e-6,
        "max_iter": 100,
        "calls": 1,
        "count_sqp": True,
    },
    "rti-1": {
        "nlp_solver_type": "SQP_RTI",
        "hessian_approx": "GAUSS_NEWTON",
        "calls": 1,
        "count_sqp": False,
    },
    "rti-3": {
        "nlp_solver_type": "SQP_RTI",
        "hessian_approx": "GAUSS_NEWTON",
        "calls": 3,
        "count_sqp": False,
    },
}

# acados' return codes (ACADOS_SUCCESS, NAN_DETECTED, MAXITER, MINSTEP, QP_FAILURE, READY).
_RAW = {0: "success", 1: "nan_detected", 2: "maxiter", 3: "minstep", 4: "qp_failure", 5: "ready"}
_STATUS = {0: StepStatus.CONVERGED, 2: StepStatus.MAX_ITERATIONS}


def repository_root() -> Path:
    """The source checkout this package runs from (where ``benchmarks/`` is).

    Returns
    -------
    Path
        Two levels above this module's folder.
    """
    return Path(__file__).resolve().parents[2]


def acados_env(root: Path | None = None) -> dict[str, str] | None:
    """The environment variables the worker needs, or ``None`` if the env is not built.

    ``ACADOS_SOURCE_DIR`` is the link tree ``setup.sh`` makes; the libraries are found through
    ``LD_LIBRARY_PATH`` (read when the process starts, so the driver sets it), the template
    renderer through ``TERA_PATH``, ``cython`` through ``PATH``.

    Parameters
    ----------
    root : Path or None
        The repository root holding ``benchmarks/acados``; ``None``: :func:`repository_root`.

    Returns
    -------
    dict of str to str, or None
        This process's environment with those set and ``VIRTUAL_ENV``, ``PYTHONPATH``
        removed; ``None`` if the environment's Python or acados' libraries are missing.
    """
    venv = (root or repository_root()) / ENV_DIR / ".venv"
    source = venv / "acados_source"
    if not (venv / "bin" / "python").exists() or not (source / "lib").exists():
        return None
    env = dict(os.environ)
    env.update(
        {
            "ACADOS_SOURCE_DIR": str(source),
            "LD_LIBRARY_PATH": os.pathsep.join(
                p for p in (str(source / "lib"), os.environ.get("LD_LIBRARY_PATH", "")) if p
            ),
            "TERA_PATH": str(source / "bin" / "t_renderer"),
            "PATH": os.pathsep.join((str(venv / "bin"), os.environ.get("PATH", ""))),
        }
    )
    env.pop("VIRTUAL_ENV", None)
    env.pop("PYTHONPATH", None)
    return env


def missing_reason(root: Path | None = None) -> str | None:
    """Why acados cannot run here (with the command that fixes it), or ``None``.

    Parameters
    ----------
    root : Path or None
        The repository root; ``None``: :func:`repository_root`.

    Returns
    -------
    str or None
        The reason, naming :data:`SETUP_COMMAND`; ``None`` when the environment is built.
    """
    if acados_env(root) is None:
        return f"the acados environment is not built: run `{SETUP_COMMAND}`"
    return None


_OP_NAMES = {getattr(ca, name): name for name in dir(ca) if name.startswith("OP_")}


def sx_tape(fn: ca.Function) -> dict[str, Any]:
    """An SX function as its instruction list, by operation name (JSON-ready).

    CasADi 3.6 (the acados environment's) refuses what 3.8 serializes ("written in version 9
    but can only read version 1...6"), while the instruction set of SX is the same: the
    worker replays the tape with ``SX.unary``/``SX.binary`` by name. Outputs are densified, so
    an output's nonzero ``j`` is its ``j``-th entry.

    Parameters
    ----------
    fn : casadi.Function
        An SX function.

    Returns
    -------
    dict of str to Any
        ``name``; ``inputs`` and ``outputs``, the nonzero count of each; ``ops``, one
        ``[operation name, output slot, input slots, constant or None]`` per instruction.
    """
    dense = ca.Function(fn.name(), fn.sx_in(), [ca.densify(out) for out in fn.call(fn.sx_in())])
    ops = []
    for k in range(dense.n_instructions()):
        name = _OP_NAMES[dense.instruction_id(k)]
        const = float(dense.instruction_constant(k)) if name == "OP_CONST" else None
        ops.append([name, dense.instruction_output(k), dense.instruction_input(k), const])
    return {
        "name": fn.name(),
        "inputs": [dense.nnz_in(i) for i in range(dense.n_in())],
        "outputs": [dense.nnz_out(i) for i in range(dense.n_out())],
        "ops": ops,
    }


def _stage_slots(nmpc: NMPC) -> list[list[tuple[int, int, int]]]:
    """Per stage ``k < N``: its slacks ``(ω index, barrier b, order i)`` in control order."""
    stage = nmpc.stagewise
    assert stage is not None
    N, n, q = nmpc.config.horizon, nmpc.model.system.n, nmpc.model.system.q
    starts = np.cumsum([0] + [a + b for a, b in stage.stage_sizes])
    slots: list[list[tuple[int, int, int, int]]] = [[] for _ in range(N)]  # (v index, ω, b, i)
    for b, orders in enumerate(nmpc.slack):
        for i, sl in enumerate(orders, start=1):
            for w_index in range(sl.start, sl.stop):
                at = int(stage.original_index[N * (n + q) + w_index])
                k = int(np.searchsorted(starts, at, side="right")) - 1
                slots[k].append((at, w_index, b, i))
    return [[(w, b, i) for _, w, b, i in sorted(s)] for s in slots]


def acados_problem(nmpc: NMPC) -> dict[str, Any]:
    """The acados OCP of an NMPC's stage-wise NLP, JSON-ready.

    The generic stage is ``j*``, the first stage with the most DHOCBF rows: its gap rows with
    the next state set to 0, negated, are the dynamics ``s_{k+1} = F(s_k, c_k, p)``
    (``s = (x, z)``, ``c = (u, ω)``); its DHOCBF rows (next state substituted) are the path
    constraints, ``≥ 0``. The cost, with ``x(t)`` replaced by the variable ``x_0``, is split
    into stage costs ``ℓ(s, c) = f(v̄ | v_{j*} = (s, c)) − f(v̄)`` around the point ``v̄``
    (0, slacks at ``ω_r``) and a terminal cost ``f(v̄ | v_N = s)``, so that acados' total is
    ``f``. Stage ``k`` gets the parameter ``(x(t), t + (k − j*)·Δt, world)``. A stage with
    fewer rows gets the missing ones with lower bound ``−BIG`` and their slacks priced
    ``S_i (ω − ω_r)²``, zero at their optimum; ``x_0`` and ``z_0 = 0`` are acados'
    initial-state bound.

    Parameters
    ----------
    nmpc : NMPC
        Built with ``nlp_solver="fatrop"`` (it then holds the stage-wise form).

    Returns
    -------
    dict of str to Any
        Sizes ``N, nx, nu, np, nh``; ``functions`` (:func:`sx_tape` of ``dynamics(s, c, p)``,
        ``stage_cost(s, c, p)``, ``rows(s, c, p)``, ``terminal_cost(s, p)``); the boxes
        ``idxbu/lbu/ubu``, ``idxbx/lbx/ubx`` (stages 1..N−1), ``idxbx_e/lbx_e/ubx_e``;
        ``lh: (N, nh)`` the rows' lower bounds, ``uh: (nh,)`` their upper ones (``BIG``);
        ``time_shift: (N+1,)``; ``uses_parameters`` whether any function reads ``p``;
        ``guess_u`` the controls of the first guess; ``slots`` per stage the positions of
        its own rows among the ``nh``; ``j_star``, ``n``, ``q``.

    Raises
    ------
    SpecError
        If ``nmpc`` has no stage-wise form, a stage has DHOCBF rows the generic stage lacks,
        stage ``j*``'s gap rows are not ``s_{k+1} − F(s_k, c_k)``, the stages' state or input
        boxes differ, or a slack is bounded.
    """
    stage = nmpc.stagewise
    if stage is None:
        raise SpecError("acados", nmpc.nlp_solver, "needs the NMPC built with nlp_solver fatrop")
    system, cfg = nmpc.model.system, nmpc.config
    N, n, q = cfg.horizon, system.n, system.q
    v, p, f, g = (stage.nlp[k] for k in ("x", "p", "f", "g"))
    nx = stage.stage_sizes[0][0]
    slots = _stage_slots(nmpc)
    j_star = int(np.argmax([len(s) for s in slots]))
    full = [(b, i) for _, b, i in slots[j_star]]
    positions = []
    for k, own in enumerate(slots):
        have = [(b, i) for _, b, i in own]
        if any(slot not in full for slot in have):
            raise SpecError("acados", f"stage {k}", f"has DHOCBF rows {have} beyond {full}")
        positions.append([full.index(slot) for slot in have])
    nh = len(full)
    nu = q + nh
    starts = np.cumsum([0] + [a + b for a, b in stage.stage_sizes])

    # Stage j*'s own variables and the next state's, as symbols of the NLP.
    at = int(starts[j_star])
    s, c = v[at : at + nx], v[at + nx : at + nx + nu]
    s_next = v[int(starts[j_star + 1]) : int(starts[j_star + 1]) + nx]
    first_gap = int(stage.dynamics_rows[j_star * n])
    gap = g[first_gap : first_gap + nx]
    if not ca.is_equal(ca.densify(ca.jacobian(gap, s_next)), ca.SX.eye(nx), 1):
        raise SpecError("acados", f"stage {j_star}", "gap rows are not s_{k+1} − F(s_k, c_k)")
    dynamics = -ca.substitute(gap, s_next, ca.SX.zeros(nx))
    rows = ca.vertcat(*(g[int(stage.cbf_rows[w])] for w, _, _ in slots[j_star]))

    # The reference point v̄ of the cost split, and the cost with one stage's variables free.
    vbar = np.zeros(v.numel())
    slack_positions = stage.original_index[N * (n + q) :]
    vbar[slack_positions] = cfg.omega_ref
    # The NLP prices x_0 through the parameter x(t); acados' stage 0 prices its variable x_0
    # (fixed to x(t)), so the split is made of the cost with x(t) replaced by x_0.
    x0_of_v = v[stage.state0_index.tolist()]
    cost = ca.Function("J", [v, p], [ca.substitute(f, p[:n], x0_of_v)])

    def with_stage(start: int, block: ca.SX) -> ca.SX:
        end = start + block.numel()
        return ca.vertcat(ca.DM(vbar[:start]), block, ca.DM(vbar[end:]))

    stage_cost = cost(with_stage(at, ca.vertcat(s, c)), p) - cost(ca.DM(vbar), p)
    s_end = ca.SX.sym("s", nx)
    terminal_cost = cost(with_stage(int(starts[N]), s_end), p)

    # A time-invariant problem (the paper's) reads no parameter: the worker then sets none.
    uses_parameters = any(
        ca.depends_on(expr, p) for expr in (dynamics, stage_cost, rows, terminal_cost)
    )
    functions = {
        "dynamics": ca.Function("dynamics", [s, c, p], [dynamics]),
        "stage_cost": ca.Function("stage_cost", [s, c, p], [stage_cost]),
        "rows": ca.Function("rows", [s, c, p], [rows]),
        "terminal_cost": ca.Function("terminal_cost", [s_end, p], [terminal_cost]),
    }

    def box(k: int, count: int, offset: int) -> tuple[list[int], list[float], list[float]]:
        lo = stage.lbv[starts[k] + offset : starts[k] + offset + count]
        hi = stage.ubv[starts[k] + offset : starts[k] + offset + count]
        idx = [j for j in range(count) if np.isfinite(lo[j]) or np.isfinite(hi[j])]
        return idx, np.clip(lo[idx], -BIG, BIG).tolist(), np.clip(hi[idx], -BIG, BIG).tolist()

    # acados' generic stage has one box: the NLP's must be the same at every stage.
    state_box, input_box = box(1, nx, 0), box(0, q, nx)
    for k in range(N):
        if k and box(k, nx, 0) != state_box:
            raise SpecError("acados", f"stage {k}", "has another state box than stage 1")
        if box(k, q, nx) != input_box:
            raise SpecError("acados", f"stage {k}", "has another input box than stage 0")
        if box(k, len(slots[k]), nx + q)[0]:
            raise SpecError("acados", f"stage {k}", "bounds a slack; acados bounds only u")
    terminal_box = box(N, nx, 0)
    lh = np.full((N, nh), -BIG)
    for k, have in enumerate(positions):
        lh[k, have] = stage.lbg[[int(stage.cbf_rows[w]) for w, _, _ in slots[k]]]
    dt = system.dt
    return {
        "N": N,
        "n": n,
        "q": q,
        "nx": nx,
        "nu": nu,
        "np": int(p.numel()),
        "nh": nh,
        "j_star": j_star,
        "slots": positions,
        "functions": {k: sx_tape(fn) for k, fn in functions.items()},
        "idxbu": input_box[0],
        "lbu": input_box[1],
        "ubu": input_box[2],
        "idxbx": state_box[0],
        "lbx": state_box[1],
        "ubx": state_box[2],
        "idxbx_e": terminal_box[0],
        "lbx_e": terminal_box[1],
        "ubx_e": terminal_box[2],
        "lh": lh.tolist(),
        "uh": [BIG] * nh,
        "time_shift": [(k - j_star) * dt for k in range(N)] + [0.0],
        "uses_parameters": bool(uses_parameters),
        "guess_u": [0.0] * q + [float(cfg.omega_ref)] * nh,
    }


def to_acados(problem: Mapping[str, Any], v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """acados' states and controls of a stage-wise point.

    Parameters
    ----------
    problem : Mapping
        :func:`acados_problem`'s dict.
    v : (n_v,) ndarray
        A stage-wise decision.

    Returns
    -------
    X : (N+1, nx) ndarray
        States ``s_k = (x_k, z_k)``.
    U : (N, nu) ndarray
        Controls ``c_k = (u_k, ω)``, the padded slacks at ``ω_r``.
    """
    N, nx, q = problem["N"], problem["nx"], problem["q"]
    X, U = np.empty((N + 1, nx)), np.tile(np.asarray(problem["guess_u"], float), (N, 1))
    at = 0
    for k in range(N + 1):
        X[k] = v[at : at + nx]
        at += nx
        if k == N:
            break
        own = problem["slots"][k]
        U[k, :q] = v[at : at + q]
        U[k, [q + j for j in own]] = v[at + q : at + q + len(own)]
        at += q + len(own)
    return X, U


def from_acados(problem: Mapping[str, Any], X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """The stage-wise point of acados' states and controls (padded slacks dropped).

    Parameters
    ----------
    problem : Mapping
        :func:`acados_problem`'s dict.
    X : (N+1, nx) ndarray
        acados' states.
    U : (N, nu) ndarray
        acados' controls.

    Returns
    -------
    v : (n_v,) ndarray
        The stage-wise decision.
    """
    q = problem["q"]
    parts = []
    for k, own in enumerate(problem["slots"]):
        parts += [X[k], U[k, :q], U[k, [q + j for j in own]]]
    return np.concatenate([*parts, X[-1]])


class AcadosNMPC:
    """acados on the NMPC-DHOCBF NLP, in a worker process; ``.step(x)``/``.reset()`` as NMPC.

    A step's ``time_s`` is the worker's step (bounds, parameters, shifted warm start, solve
    calls, reading the solution), measured inside the worker; the pipe's round trip beyond it
    is kept in ``pipe_s``.

    Parameters
    ----------
    spec : Spec
        Model and MPC configuration (the NMPC's ``clean`` variant is exported).
    variant : str
        A key of :data:`ACADOS_VARIANTS`: ``sqp`` (SQP to tol 1e-6, exact Hessian), ``rti-1`` or
        ``rti-3`` (SQP-RTI, Gauss–Newton, 1 or 3 QPs per step).
    root : Path or None
        The repository root holding ``benchmarks/acados`` (default: this checkout).

    Raises
    ------
    SpecError
        For an unknown variant, when the acados environment is not built (naming the
        command that builds it), or a problem acados cannot take (:func:`acados_problem`).
    RuntimeError
        If the worker fails to build the solver.
    """

    method = "acados"

    def __init__(self, spec: Spec, variant: str = "sqp", *, root: Path | None = None) -> None:
        if variant not in ACADOS_VARIANTS:
            known = ", ".join(ACADOS_VARIANTS)
            raise SpecError("acados.variant", variant, f"must be one of {known}")
        root = root or repository_root()
        env = acados_env(root)
        if env is None:
            raise SpecError("acados", str(root / ENV_DIR / ".venv"), missing_reason(root) or "")
        self.spec, self.model, self.config, self.variant = spec, spec.model, spec.mpc, variant
        start = time.perf_counter()
        self.nmpc = NMPC(spec, nlp_solver="fatrop")
        self.problem = acados_problem(self.nmpc)
        self._stage = cast(StagewiseNLP, self.nmpc.stagewise)  # acados_problem refuses None
        self.settings = dict(ACADOS_VARIANTS[variant])
        self.pipe_s: list[float] = []
        self._process = subprocess.Popen(
            [str(root / ENV_DIR / ".venv" / "bin" / "python"), str(root / ENV_DIR / "worker.py")],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=env,
            text=True,
        )
        try:
            built = self._ask(
                "build",
                problem=self.problem,
                variant={"name": variant.replace("-", "_"), **self.settings},
                build_dir=str(root / ENV_DIR / "build"),
            )
        except RuntimeError:
            self._process.kill()
            raise
        # The acados environment's versions (the record's ``versions`` are this process's).
        self.worker_versions: dict[str, str] = built["versions"]
        self.solver_build_time_s = float(built["build_s"])
        self.compile_time_s = time.perf_counter() - start

    @property
    def solver_name(self) -> str:
        """``acados <variant>``."""
        return f"acados {self.variant}"

    def _ask(self, cmd: str, **request: Any) -> dict[str, Any]:
        process = self._process
        if process.stdin is None or process.stdout is None or process.poll() is not None:
            raise RuntimeError("the acados worker is not running")
        process.stdin.write(json.dumps({"cmd": cmd, **request}) + "\n")
        process.stdin.flush()
        line = process.stdout.readline()
        if not line:
            raise RuntimeError(f"the acados worker ended during {cmd!r}")
        reply = json.loads(line)
        if "error" in reply:
            raise RuntimeError(f"acados worker, {cmd}: {reply['error']}")
        return reply

    def close(self) -> None:
        """End the worker process (it ends at the end of its input)."""
        if self._process.poll() is None and self._process.stdin is not None:
            self._process.stdin.close()
            self._process.wait(timeout=10)

    def __del__(self) -> None:
        process = getattr(self, "_process", None)
        if process is not None and process.poll() is None:
            process.kill()

    def reset(self) -> None:
        """Forget the warm start (the next step starts from ``u = 0`` rolled out).

        Raises
        ------
        RuntimeError
            If the worker is not running or answers with an error.
        """
        self._ask("reset")

    def acados_cost(self, v: np.ndarray, t: float = 0.0, parameters: Any = None) -> float:
        """acados' own cost at a stage-wise point, evaluated by the worker.

        Parameters
        ----------
        v : (n_v,) ndarray
            A stage-wise decision; ``x_0`` is read from it.
        t : float
            Time of the step (s).
        parameters : Mapping of str to float, or None
            Run-time parameters.

        Returns
        -------
        float
            The cost acados' solver would report at ``v``.

        Raises
        ------
        RuntimeError
            If the worker is not running or answers with an error.
        """
        X, U = to_acados(self.problem, v)
        world = self.model.world.resolve(parameters)
        x0 = v[self._stage.state0_index]
        reply = self._ask(
            "objective", x0=x0.tolist(), X=X.tolist(), U=U.tolist(), t=t, p=world.tolist()
        )
        return float(reply["cost"])

    def step(
        self,
        x: np.ndarray,
        t: float = 0.0,
        parameters: Mapping[str, float] | None = None,
    ) -> StepResult:
        """One MPC step from state ``x`` at time ``t``: the worker's solve.

        An answer is applied only when finite, no DHOCBF row comes within a tenth of
        :data:`BIG`, and (``sqp``) it satisfies the original constraints as the NMPC's must.

        Parameters
        ----------
        x : (n,) ndarray
            The measured state ``x(t)``.
        t : float
            Time of the step (s).
        parameters : Mapping of str to float, or None
            Run-time parameters of the spec; the rest keep their defaults.

        Returns
        -------
        StepResult
            The input ``u`` (NaN unless ``status.applied``), the plan and the step's record.

        Raises
        ------
        SpecError
            If ``x``, ``t`` or ``parameters`` are not valid.
        RuntimeError
            If the worker is not running or answers with an error.
        """
        system = self.model.system
        x = validate.state(x, system.n)
        t = check_time(t)
        world = self.model.world.resolve(parameters)
        start = time.perf_counter()
        reply = self._ask("step", x=x.tolist(), t=t, p=world.tolist())
        round_trip = time.perf_counter() - start
        solve_s = float(reply["solve_s"])
        self.pipe_s.append(round_trip - solve_s)
        code = int(reply["status"])
        raw = _RAW.get(code, f"status {code}")
        status = _STATUS.get(code, StepStatus.SOLVER_ERROR)
        if self.variant != "sqp" and code == 0:
            raw = "rti"
        v = from_acados(self.problem, np.asarray(reply["X"]), np.asarray(reply["U"]))
        w = self._stage.to_original(v)
        message = "" if status is StepStatus.CONVERGED else f"acados reported {raw}"
        if not np.all(np.isfinite(w)):
            status, message = StepStatus.SOLVER_ERROR, f"acados reported {raw}, non-finite plan"
        elif status.applied:
            params = np.concatenate([x, [t], world])
            g = np.asarray(self.nmpc._constraints(w, params)).ravel()
            worst = self.nmpc.violation(w, g)
            tol = float(self.nmpc.settings["fatrop.constr_viol_tol"])
            if np.max(g[g.size - self.nmpc._n_w :], initial=0.0) > BIG / 10:
                status = StepStatus.SOLVER_ERROR
                message = f"a DHOCBF row came within a tenth of acados' stand-in bound {BIG:g}"
            elif self.variant == "sqp" and worst > tol:
                status = StepStatus.SOLVER_ERROR
                message = (
                    f"acados reported {raw} but its point violates the constraints by {worst:.3g}"
                )
        X, U, omega = self.nmpc._unpack(x, w)
        applied = status.applied
        u, projection = (
            project_input(U[0], system.u_lower, system.u_upper)
            if applied
            else (np.full(system.q, np.nan), 0.0)
        )
        qps = int(reply["qps"])
        return StepResult(
            u=u,
            X=X,
            U=U,
            omega=omega,
            iterations=qps,
            status=status,
            qp_status=raw,
            solver=self.solver_name,
            timings=Timings(
                linearize=np.zeros(1),
                update=np.zeros(1),
                solve=np.array([solve_s]),
                solver=np.array([float(reply["acados_s"])]),
                total=np.array([solve_s]),
            ),
            time_s=solve_s,
            qp_iterations=np.array([qps]),
            errors=np.zeros(0),
            message=message,
            settings=dict(self.settings),
            input_projection=projection,
        )
