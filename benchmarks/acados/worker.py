"""The acados worker: runs in ``benchmarks/acados/.venv`` (acados and its own CasADi 3.6), never
in the project's environment, and talks JSON lines on stdin/stdout.

It imports neither ``impc_framework`` nor anything the project installs: the formulation
comes from the driver (``impc_framework/baselines/acados.py``) as plain data and the SX
instruction tapes of the functions of one generic stage (dynamics, stage cost, DHOCBF rows)
and of the terminal stage, so that the NLP is defined once, on the project's side.

Requests (one JSON object per line) and replies:

``{"cmd": "build", "problem": {...}, "variant": {...}, "build_dir": "..."}``
    generate and compile the solver (cached by a hash of problem and variant); replies
    ``{"build_s": …, "cached": …, "versions": {…}}``.
``{"cmd": "reset"}``
    forget the warm start (the next step starts from ``u = 0`` rolled out).
``{"cmd": "step", "x": […], "t": t, "p": […]}``
    one MPC step; replies the stage-wise solution, acados' status, QPs and times. ``solve_s``
    is the wall time of the whole step inside this process (bounds, parameters, warm start,
    the solve calls, reading the solution): the pipe is not in it.
``{"cmd": "objective", "x": [[…]], "u": [[…]], "t": t, "p": […], "x0": […]}``
    acados' own cost at a stage-wise point.
Errors are replied as ``{"error": "…"}``; the worker keeps running until its input ends.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np


def _versions() -> dict[str, str]:
    from importlib.metadata import version

    import casadi

    return {
        "comma-deps-acados": version("comma-deps-acados"),
        "casadi (acados env)": casadi.__version__,
        "cython": version("cython"),
    }


def replay(tape: dict):
    """The CasADi function of an SX instruction tape (``baselines.acados.sx_tape``)."""
    import casadi as ca

    inputs = [ca.SX.sym(f"i{k}", n) for k, n in enumerate(tape["inputs"])]
    outputs = [[ca.SX(0)] * n for n in tape["outputs"]]
    work: dict[int, object] = {}
    for name, out, args, const in tape["ops"]:
        if name == "OP_CONST":
            work[out[0]] = ca.SX(const)
        elif name == "OP_INPUT":
            work[out[0]] = inputs[args[0]][args[1]]
        elif name == "OP_OUTPUT":
            outputs[out[0]][out[1]] = work[args[0]]
        elif len(args) == 1:
            work[out[0]] = ca.SX.unary(getattr(ca, name), work[args[0]])
        else:
            work[out[0]] = ca.SX.binary(getattr(ca, name), work[args[0]], work[args[1]])
    return ca.Function(tape["name"], inputs, [ca.vertcat(*o) for o in outputs])


class Worker:
    def __init__(self) -> None:
        self.solver = None
        self.guess: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ build
    def build(self, problem: dict, variant: dict, build_dir: str) -> dict:
        import casadi as ca
        from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

        start = time.perf_counter()
        fn = {k: replay(v) for k, v in problem["functions"].items()}
        self.F = fn["dynamics"]
        self.problem, self.variant = problem, variant
        N, nx, nu, npar = problem["N"], problem["nx"], problem["nu"], problem["np"]
        digest = hashlib.sha256(
            json.dumps([problem, variant, _versions()], sort_keys=True).encode()
        ).hexdigest()[:12]
        name = f"impc_{variant['name']}_{digest}"
        root = Path(build_dir)
        root.mkdir(parents=True, exist_ok=True)
        # acados imports the Cython module by its path relative to the working directory.
        os.chdir(root)
        if str(root) not in sys.path:
            sys.path.insert(0, str(root))
        json_file = f"{name}.json"
        cached = (root / name / "acados_ocp_solver_pyx.so").exists()
        if not cached:
            s, c, p = ca.SX.sym("s", nx), ca.SX.sym("c", nu), ca.SX.sym("p", npar)
            model = AcadosModel()
            model.name = name
            model.x, model.u, model.p = s, c, p
            model.disc_dyn_expr = fn["dynamics"](s, c, p)
            model.cost_expr_ext_cost = fn["stage_cost"](s, c, p)
            model.cost_expr_ext_cost_e = fn["terminal_cost"](s, p)
            model.con_h_expr = fn["rows"](s, c, p)
            ocp = AcadosOcp()
            ocp.model = model
            ocp.dims.N = N
            ocp.parameter_values = np.zeros(npar)
            ocp.cost.cost_type = "EXTERNAL"
            ocp.cost.cost_type_e = "EXTERNAL"
            con = ocp.constraints
            con.x0 = np.zeros(nx)
            con.idxbu = np.array(problem["idxbu"], dtype=int)
            con.lbu, con.ubu = np.array(problem["lbu"]), np.array(problem["ubu"])
            if problem["idxbx"]:
                con.idxbx = np.array(problem["idxbx"], dtype=int)
                con.lbx, con.ubx = np.array(problem["lbx"]), np.array(problem["ubx"])
            if problem["idxbx_e"]:
                con.idxbx_e = np.array(problem["idxbx_e"], dtype=int)
                con.lbx_e, con.ubx_e = np.array(problem["lbx_e"]), np.array(problem["ubx_e"])
            nh = problem["nh"]
            con.lh, con.uh = np.zeros(nh), np.array(problem["uh"])
            opts = ocp.solver_options
            opts.integrator_type = "DISCRETE"
            # acados multiplies each stage cost by its time step: tf = N makes it 1.
            opts.tf = float(N)
            opts.qp_solver = "PARTIAL_CONDENSING_HPIPM"
            opts.nlp_solver_type = variant["nlp_solver_type"]
            opts.hessian_approx = variant["hessian_approx"]
            if variant.get("regularize_method"):
                opts.regularize_method = variant["regularize_method"]
            opts.nlp_solver_max_iter = int(variant.get("max_iter", 100))
            tol = float(variant.get("tol", 1e-6))
            opts.nlp_solver_tol_stat = opts.nlp_solver_tol_eq = tol
            opts.nlp_solver_tol_ineq = opts.nlp_solver_tol_comp = tol
            opts.print_level = 0
            ocp.code_export_directory = name
            AcadosOcpSolver.generate(ocp, json_file=json_file)
            AcadosOcpSolver.build(name, with_cython=True, verbose=False)
        self.solver = AcadosOcpSolver.create_cython_solver(json_file)
        lh = np.array(problem["lh"])
        for k in range(N):
            self.solver.constraints_set(k, "lh", lh[k])
        self.guess = None
        return {"build_s": time.perf_counter() - start, "cached": cached, "versions": _versions()}

    # ------------------------------------------------------------------ per step
    def _parameters(self, x: np.ndarray, t: float, p: np.ndarray) -> None:
        if not self.problem.get("uses_parameters", True):
            return
        for k, shift in enumerate(self.problem["time_shift"]):
            self.solver.set(k, "p", np.concatenate([x, [t + shift], p]))

    def _x0(self, x: np.ndarray) -> np.ndarray:
        s0 = np.zeros(self.problem["nx"])
        s0[: x.size] = x
        self.solver.set(0, "lbx", s0)
        self.solver.set(0, "ubx", s0)
        return s0

    def _load(self, X: np.ndarray, U: np.ndarray) -> None:
        for k in range(U.shape[0]):
            self.solver.set(k, "x", X[k])
            self.solver.set(k, "u", U[k])
        self.solver.set(U.shape[0], "x", X[-1])

    def _rollout(self, s0: np.ndarray, t: float, x: np.ndarray, p: np.ndarray) -> tuple:
        """``u = 0``, slacks at ω_r, rolled out from ``s0`` (the NMPC's first guess)."""
        N = self.problem["N"]
        U = np.tile(np.array(self.problem["guess_u"]), (N, 1))
        X = np.empty((N + 1, s0.size))
        X[0] = s0
        for k in range(N):
            pk = np.concatenate([x, [t + self.problem["time_shift"][k]], p])
            X[k + 1] = np.asarray(self.F(X[k], U[k], pk)).ravel()
        return X, U

    def step(self, x: list, t: float, p: list) -> dict:
        x, p = np.asarray(x, float), np.asarray(p, float)
        N, solver = self.problem["N"], self.solver
        start = time.perf_counter()
        s0 = self._x0(x)
        self._parameters(x, t, p)
        if self.guess is None:
            solver.reset()
            X, U = self._rollout(s0, t, x, p)
        else:  # shifted by one step, the last input repeated, as acados users do
            Xp, Up = self.guess
            X = np.vstack([s0, Xp[2:], Xp[-1:]])
            U = np.vstack([Up[1:], Up[-1:]])
        self._load(X, U)
        qps, status, solver_s = 0, 0, 0.0
        for _ in range(int(self.variant.get("calls", 1))):
            status = solver.solve()
            sqp = int(np.ravel(solver.get_stats("sqp_iter"))[0])
            qps += sqp if self.variant["count_sqp"] else 1
            solver_s += float(np.ravel(solver.get_stats("time_tot"))[0])
            if status != 0:
                break
        X = np.array([solver.get(k, "x") for k in range(N + 1)])
        U = np.array([solver.get(k, "u") for k in range(N)])
        self.guess = (X, U) if status in (0, 2) and np.all(np.isfinite(U)) else None
        solve_s = time.perf_counter() - start
        return {
            "status": int(status),
            "qps": qps,
            "solve_s": solve_s,
            "acados_s": solver_s,
            "X": X.tolist(),
            "U": U.tolist(),
        }

    def objective(self, x0: list, X: list, U: list, t: float, p: list) -> dict:
        x0, p = np.asarray(x0, float), np.asarray(p, float)
        self._x0(x0)
        self._parameters(x0, t, p)
        self._load(np.asarray(X, float), np.asarray(U, float))
        return {"cost": float(self.solver.get_cost())}


def main() -> None:
    worker = Worker()
    # acados, its C code and its build print to descriptor 1: the protocol gets a copy of it
    # and descriptor 1 becomes stderr.
    out = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    for line in sys.stdin:
        request = json.loads(line)
        cmd = request.pop("cmd")
        try:
            if cmd == "reset":
                worker.guess = None
                reply: dict = {}
            else:
                reply = getattr(worker, cmd)(**request)
        except Exception as exc:  # the driver reports it; the worker stays up
            reply = {"error": f"{type(exc).__name__}: {exc}", "trace": traceback.format_exc()}
        out.write(json.dumps(reply) + "\n")
        out.flush()


if __name__ == "__main__":
    main()
