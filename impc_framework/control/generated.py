"""Algorithm 1 as generated C (``mpc.path: generated``): one C call per time step.

:func:`controller_sources` writes a spec's controller as C: the model's functions (CasADi
codegen of the same SX the other paths evaluate), the CFTOC's data as constant arrays
(CVXPY's map θ → QP data, layouts, the condensing plan of the DAQP solve) and the scheme's
settings, beside the fixed sources of ``codegen/csrc``. :class:`GeneratedController` builds
it (cached) and steps it. The measurements behind it are in docs/choices.md ("Generated C").
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.sparse as sp

from impc_framework.cftoc.problem import CFTOC, cftoc_pair, order_rows
from impc_framework.codegen.build import (
    CSRC,
    GeneratedLibrary,
    build_library,
    core_sources,
    find_compiler,
    solver_library,
)
from impc_framework.codegen.emit import c_array, c_double
from impc_framework.config import (
    ACCURACY_TIERS,
    GENERATED_SOLVERS,
    ElasticConfig,
    MPCConfig,
    generated_solver,
)
from impc_framework.control.results import StepStatus, Timings
from impc_framework.errors import CompilerNotFound, SpecError
from impc_framework.fileio import atomic_write
from impc_framework.model.barriers import Model
from impc_framework.model.spec import Spec
from impc_framework.model.world import Reference
from impc_framework.solvers.condensing import CondensingPlan, SplitPlan

# The C statuses (impc.h) as the Python ones.
STATUSES = (
    StepStatus.CONVERGED,
    StepStatus.MAX_ITERATIONS,
    StepStatus.INFEASIBLE,
    StepStatus.INACCURATE,
    StepStatus.SOLVER_ERROR,
)
# DAQP's proximal weight where the condensed Hessian is only semidefinite (the elastic box's
# slacks have no curvature): DAQP 0.5 then solves a converging sequence of regularized QPs.
_EPS_PROX = 1e-3
# The plugins' defaults, so that a generated solve is the plugin's.
DEFAULT_ITER_LIMIT = {"daqp": 1000, "piqp": 250}


@dataclass(frozen=True)
class GeneratedSettings:
    """What the generated controller's QP solves are asked: a solver in C, a tolerance.

    Parameters
    ----------
    solver : str
        ``daqp`` (the condensed QP) or ``piqp`` (the sparse QP), :data:`GENERATED_SOLVERS`.
    tolerance : float
        The solver's tolerance and the checks' (the accuracy tier's).
    iter_limit : int
        The solver's iteration limit per QP.
    """

    solver: str
    tolerance: float
    iter_limit: int

    @property
    def options(self) -> dict[str, object]:
        """The settings as a result records them."""
        return {
            "path": "generated",
            "solver": self.solver,
            "tolerance": self.tolerance,
            "max_iter": self.iter_limit,
        }

    @classmethod
    def of(
        cls,
        config: MPCConfig,
        inputs: int,
        solver: str | None = None,
        options: Mapping[str, object] | None = None,
    ) -> GeneratedSettings:
        """The settings for ``config``: the solver asked for or the rule's, its ``max_iter``.

        The rule is :func:`~impc_framework.config.generated_solver`.

        Parameters
        ----------
        config : MPCConfig
        inputs : int
            Inputs per stage, ``q``.
        solver : str, optional
            One of :data:`GENERATED_SOLVERS`; ``None`` takes the rule's.
        options : mapping, optional
            The solver's options (only ``max_iter`` is read).

        Returns
        -------
        GeneratedSettings

        Raises
        ------
        SpecError
            ``mpc.accuracy`` for a solver profile (it names another solver's options),
            ``solver`` for a solver without a C backend, and ``solver.options.<key>`` for an
            option the generated path does not take.
        """
        if config.accuracy not in ACCURACY_TIERS:
            raise SpecError(
                "mpc.accuracy",
                config.accuracy,
                f"the generated path takes a tier ({', '.join(ACCURACY_TIERS)}), not a profile",
            )
        chosen = generated_solver(config.horizon, inputs) if solver is None else solver
        if chosen not in GENERATED_SOLVERS:
            raise SpecError(
                "solver",
                chosen,
                f"mpc.path: generated solves its QPs in C with {' or '.join(GENERATED_SOLVERS)};"
                " choose another path for another solver",
            )
        options = dict(options or {})
        unknown = sorted(set(options) - {"max_iter"})
        if unknown:
            raise SpecError(
                f"solver.options.{unknown[0]}",
                options[unknown[0]],
                "is not an option of the generated path (max_iter)",
            )
        default = DEFAULT_ITER_LIMIT[chosen]
        return cls(chosen, ACCURACY_TIERS[config.accuracy], int(options.get("max_iter", default)))


DEFAULT_PATH_VARIABLE = "IMPC_DEFAULT_PATH"


def auto_path(spec: Spec, solver: object = None, scheme_given: bool = False) -> tuple[str, str]:
    """The path ``mpc.path: auto`` takes for ``spec``, and why when it is not ``generated``.

    ``generated`` where a C compiler and the solver libraries are found, the accuracy is a
    tier, no solver without a C backend was named (as ``solver=`` or in the spec) and no
    iteration scheme of the caller's was given; ``fast`` otherwise. The environment variable
    ``IMPC_DEFAULT_PATH`` (``fast`` or ``generated``) pins it.

    Parameters
    ----------
    spec : Spec
    solver : str or SolverPlugin, optional
        The controller's ``solver`` argument.
    scheme_given : bool
        Whether the controller was given an iteration scheme (a Python object).

    Returns
    -------
    tuple of str
        ``(path, note)``; ``note`` is empty on ``generated``.

    Raises
    ------
    SpecError
        For an ``IMPC_DEFAULT_PATH`` other than ``fast`` or ``generated``.
    """
    pinned = os.environ.get(DEFAULT_PATH_VARIABLE)
    if pinned is not None and pinned not in ("fast", "generated"):
        raise SpecError(DEFAULT_PATH_VARIABLE, pinned, "must be fast or generated")
    if pinned == "fast":
        return "fast", f"{DEFAULT_PATH_VARIABLE}=fast"
    named = getattr(solver, "name", solver) or (spec.solver if spec.solver_given else None)
    if named is not None and named not in GENERATED_SOLVERS:
        return "fast", f"solver {named} has no generated C path"
    if spec.mpc.accuracy not in ACCURACY_TIERS:
        return "fast", f"accuracy {spec.mpc.accuracy} is a solver profile"
    if scheme_given:
        return "fast", "the iteration scheme is a Python object"
    try:
        find_compiler()
        solver_library()
    except CompilerNotFound as exc:
        if pinned == "generated":
            raise
        return "fast", str(exc)
    return "generated", ""


# ---------------------------------------------------------------------------- the C sources


def _functions(model: Model, config: MPCConfig, reference: Reference | None) -> list[ca.Function]:
    """The model's functions the C calls, named as the definition refers to them (the
    barriers of the CFTOC: none without DHOCBF orders)."""
    system, world = model.system, model.world
    stage = system.stage_linearization(config.linearization)
    functions = [
        ca.Function("impc_f", [system.x, system.u], [system.update]),
        ca.Function("impc_stage", stage.sx_in(), stage.call(stage.sx_in())),
    ]
    for b, barrier in enumerate(model.barriers if config.mcbf > 0 else ()):
        G, e = barrier.plane_expr()
        args = [system.x, barrier.world.t, barrier.world.p]
        functions.append(ca.Function(f"impc_plane_{b}", args, [G, e]))
        functions.append(ca.Function(f"impc_psi_{b}", args, [barrier.self_linearization]))
    if reference is not None and reference.varies:
        functions.append(
            ca.Function(
                "impc_reference",
                [world.t, world.p],
                [reference.target_expr, reference.input_ref_expr],
            )
        )
    return functions


def _casadi_source(functions: list[ca.Function]) -> str:
    generator = ca.CodeGenerator(
        "impc_functions.c", {"casadi_int": "int", "with_header": False, "with_export": False}
    )
    for fn in functions:
        generator.add(fn)
    return generator.dump()


def _ints(name: str, values: object) -> str:
    return c_array(name, np.asarray(values, dtype=np.int64), "int")


def _doubles(name: str, values: object) -> str:
    return c_array(name, np.asarray(values, dtype=float))


def _qp_definition(prefix: str, cftoc: CFTOC, solver: str) -> tuple[str, str]:
    """The arrays of one CFTOC and the initializer of its ``impc_qp_def``."""
    qp = cftoc.qp
    data = cftoc.qp_data()
    plan = CondensingPlan.of(data, soft_slacks=True)
    split = SplitPlan.of(data)
    A = qp._A_pattern
    P = sp.csc_matrix(qp.P)
    M = sp.csr_matrix(qp.map_matrix)
    names = cftoc.params
    col = {name: qp.param_cols[param.id] for name, param in names.items()}
    nb = len(cftoc.barriers)
    e_size = cftoc.elastic.size if cftoc.elastic is not None else 0
    Pxx = sp.csc_matrix(plan.P_xx)
    diagonal = (Pxx - sp.diags(Pxx.diagonal())).count_nonzero() == 0
    Pxv = sp.csc_matrix(plan.P_xv)
    arrays = [
        _ints(f"{prefix}A_p", A.indptr),
        _ints(f"{prefix}A_i", A.indices),
        _ints(f"{prefix}P_p", P.indptr),
        _ints(f"{prefix}P_i", P.indices),
        _doubles(f"{prefix}P_x", P.data),
        _doubles(f"{prefix}q_fixed", qp.fixed_q),
        _ints(f"{prefix}M_p", M.indptr),
        _ints(f"{prefix}M_j", M.indices),
        _doubles(f"{prefix}M_x", M.data),
        _doubles(f"{prefix}theta0", qp.theta_template()),
        _ints(f"{prefix}off_G", [col[f"G{b}"] for b in range(nb)]),
        _ints(f"{prefix}off_e", [col[f"e{b}"] for b in range(nb)]),
        _ints(f"{prefix}off_h0", [col[f"h0_{b}"] for b in range(nb)]),
        _ints(f"{prefix}ulo_mask", cftoc._input_rows[0]),
        _ints(f"{prefix}uhi_mask", cftoc._input_rows[1]),
        _ints(f"{prefix}c_v", plan.v),
        _ints(f"{prefix}c_E_p", plan.E_p),
        _ints(f"{prefix}c_E_j", plan.E_j),
        _ints(f"{prefix}c_E_a", plan.E_a),
        _ints(f"{prefix}c_Ev_row", plan.Ev_row),
        _ints(f"{prefix}c_Ev_col", plan.Ev_col),
        _ints(f"{prefix}c_Ev_a", plan.Ev_a),
        _ints(f"{prefix}c_S_last", plan.S_last),
        _doubles(f"{prefix}c_p_xx", Pxx.diagonal()),
        _ints(f"{prefix}c_Pxx_p", Pxx.indptr),
        _ints(f"{prefix}c_Pxx_i", Pxx.indices),
        _doubles(f"{prefix}c_Pxx_x", Pxx.data),
        _ints(f"{prefix}c_Pxv_p", Pxv.indptr),
        _ints(f"{prefix}c_Pxv_i", Pxv.indices),
        _doubles(f"{prefix}c_Pxv_x", Pxv.data),
        _doubles(f"{prefix}c_P_vv", plan.P_vv),
        _ints(f"{prefix}c_bound_entry", plan.bound_entry),
        _ints(f"{prefix}c_bound_row", plan.bound_row),
        _ints(f"{prefix}c_bound_var", plan.bound_var),
        _ints(f"{prefix}c_bound_start", plan.bound_start),
        _ints(f"{prefix}c_rows", plan.rows),
        _ints(f"{prefix}c_Cv_p", plan.Cv_p),
        _ints(f"{prefix}c_Cv_j", plan.Cv_j),
        _ints(f"{prefix}c_Cv_a", plan.Cv_a),
        _ints(f"{prefix}c_Ix_p", plan.Ix_p),
        _ints(f"{prefix}c_Ix_j", plan.Ix_j),
        _ints(f"{prefix}c_Ix_a", plan.Ix_a),
        _ints(f"{prefix}c_soft_col", plan.soft_col),
        _ints(f"{prefix}c_soft_row", plan.soft_row),
        _ints(f"{prefix}c_soft_a", plan.soft_a),
        _doubles(f"{prefix}c_soft_p", plan.soft_p),
        _ints(f"{prefix}s_eq_rows", split.eq_rows),
        _ints(f"{prefix}s_ineq_rows", split.ineq_rows),
        _ints(f"{prefix}s_Ae_p", split.Ae_p),
        _ints(f"{prefix}s_Ae_i", split.Ae_i),
        _ints(f"{prefix}s_Ae_a", split.Ae_a),
        _ints(f"{prefix}s_G_p", split.G_p),
        _ints(f"{prefix}s_G_i", split.G_i),
        _ints(f"{prefix}s_G_a", split.G_a),
        _ints(f"{prefix}s_bound_entry", split.bound_entry),
        _ints(f"{prefix}s_bound_row", split.bound_row),
        _ints(f"{prefix}s_bound_var", split.bound_var),
        _ints(f"{prefix}s_bound_start", split.bound_start),
    ]

    def off(name: str, absent: int = -1) -> int:
        # A block of size 0 (no structural nonzero in B_k) is written nowhere: any offset.
        return col.get(name, absent)

    p = prefix
    init = f"""{{
    {qp.n_var}, {qp.n_con}, {qp.n_eq}, {qp.A_nnz},
    {p}A_p, {p}A_i, {p}P_p, {p}P_i, {p}P_x,
    {int(qp.q_varies)}, {p}q_fixed,
    {qp.theta_template().size}, {M.shape[0]}, {p}M_p, {p}M_j, {p}M_x, {p}theta0,
    {off("x0", 0)}, {off("a", 0)}, {off("b", 0)}, {off("r", 0)},
    {off("u_lo")}, {off("u_hi")}, {off("zr")},
    {p}off_G, {p}off_e, {p}off_h0, {p}ulo_mask, {p}uhi_mask,
    {cftoc._z_col}, {cftoc._e_col if e_size else 0}, {e_size}, {c_double(cftoc.elastic_weight)},
    {1 if solver == "piqp" else 0},
    {{
        {plan.n_x}, {plan.n_v}, {p}c_v,
        {p}c_E_p, {p}c_E_j, {p}c_E_a,
        {plan.Ev_row.size}, {p}c_Ev_row, {p}c_Ev_col, {p}c_Ev_a,
        {p}c_S_last,
        {int(diagonal)}, {p}c_p_xx, {p}c_Pxx_p, {p}c_Pxx_i, {p}c_Pxx_x,
        {p}c_Pxv_p, {p}c_Pxv_i, {p}c_Pxv_x, {p}c_P_vv,
        {plan.bound_entry.size}, {p}c_bound_entry, {p}c_bound_row,
        {plan.bound_var.size}, {p}c_bound_var, {p}c_bound_start,
        {plan.rows.size}, {p}c_rows,
        {p}c_Cv_p, {p}c_Cv_j, {p}c_Cv_a,
        {p}c_Ix_p, {p}c_Ix_j, {p}c_Ix_a,
        {plan.soft_col.size}, {p}c_soft_col, {p}c_soft_row, {p}c_soft_a, {p}c_soft_p,
        {c_double(_EPS_PROX if plan.semidefinite else 0.0)}
    }},
    {{
        {split.eq_rows.size}, {split.ineq_rows.size}, {p}s_eq_rows, {p}s_ineq_rows,
        {p}s_Ae_p, {p}s_Ae_i, {p}s_Ae_a, {p}s_G_p, {p}s_G_i, {p}s_G_a,
        {split.bound_entry.size}, {p}s_bound_entry, {p}s_bound_row,
        {split.bound_var.size}, {p}s_bound_var, {p}s_bound_start
    }}
}}"""
    return "".join(arrays), init


def model_source(
    cftocs: Mapping[bool, CFTOC], settings: GeneratedSettings, functions: list[ca.Function]
) -> str:
    """``impc_model.c``: the definition of one controller (``impc_def.h``'s ``IMPC_MODEL``).

    Parameters
    ----------
    cftocs : mapping of bool to CFTOC
        The hard CFTOC (``False``) and, with an elastic box, the elastic one (``True``).
    settings : GeneratedSettings
    functions : list of casadi.Function
        From :func:`_functions`, in that order.

    Returns
    -------
    str
    """
    hard = cftocs[False]
    model, config = hard.model, hard.config
    system, world = model.system, model.world
    N, n, q = config.horizon, system.n, system.q
    lay = hard.layout
    nb = len(hard.barriers)
    glob, conv = config.globalization, config.convergence
    elastic_box = config.elastic_box
    rows = [order_rows(config.gamma, i, N) for i in range(1, config.mcbf + 1)]
    T = np.vstack([T for T, _ in rows]) if rows else np.zeros((0, N + 1))
    w = np.concatenate([w for _, w in rows]) if rows else np.zeros(0)
    shape, dest, src = lay._omega_gather
    W = sp.csc_matrix(hard.weights)
    index = [np.asarray(b.index, dtype=int) for b in hard.barriers]
    own = [b.world is world for b in hard.barriers]
    own_defaults = [
        np.zeros(0) if o else b.world.defaults for b, o in zip(hard.barriers, own, strict=True)
    ]
    sizes = [f.sz_arg() for f in functions], [f.sz_res() for f in functions]
    sz_iw, sz_w = max(f.sz_iw() for f in functions), max(f.sz_w() for f in functions)
    (ra, _), (rb, _) = system.jacobian_sparsity
    bounds = np.abs(np.r_[system.x_lower, system.x_upper])
    box_scale = 1.0 + float(np.max(bounds[np.isfinite(bounds)], initial=0.0))
    hard_arrays, hard_init = _qp_definition("H_", hard, settings.solver)
    parts = [
        '#include <math.h>\n#include <stddef.h>\n#include "impc_def.h"\n\n',
        "".join(
            f"int {fn.name()}(const double **arg, double **res, int *iw, double *w, int mem);\n"
            for fn in functions
        ),
        hard_arrays,
    ]
    elastic_ref = "NULL"
    if True in cftocs:
        elastic_arrays, elastic_init = _qp_definition("E_", cftocs[True], settings.solver)
        parts.append(elastic_arrays)
        parts.append(f"static const impc_qp_def QP_ELASTIC = {elastic_init};\n")
        elastic_ref = "&QP_ELASTIC"
    parts.append(f"static const impc_qp_def QP_HARD = {hard_init};\n")
    parts += [
        _doubles("x_lower", system.x_lower),
        _doubles("x_upper", system.x_upper),
        _doubles("u_lower", system.u_lower),
        _doubles("u_upper", system.u_upper),
        _ints("bar_L", [i.size for i in index]),
        _ints("bar_index_start", np.cumsum([0, *(i.size for i in index)])[:-1]),
        _ints("bar_index", np.concatenate(index) if index else []),
        _ints("bar_own_world", own),
        _doubles("bar_defaults", np.concatenate(own_defaults) if own_defaults else []),
        _ints("bar_defaults_start", np.cumsum([0, *(d.size for d in own_defaults)])[:-1]),
        _ints("omega_dest", dest),
        _ints("omega_src", src),
        _ints("W_p", W.indptr),
        _ints("W_i", W.indices),
        _doubles("W_x", W.data),
        _doubles("z_ref", hard.z_ref),
        _doubles("merit_T", T),
        _doubles("merit_w", w),
        _doubles("p_defaults", world.defaults),
        "static const impc_casadi_fn plane_fns[] = {"
        + ", ".join(f"impc_plane_{b}" for b in range(nb))
        + ("" if nb else "0")
        + "};\n",
        "static const impc_casadi_fn psi_fns[] = {"
        + ", ".join(f"impc_psi_{b}" for b in range(nb))
        + ("" if nb else "0")
        + "};\n",
    ]
    reference = "impc_reference" if hard._moving is not None else "0"
    penalty = (elastic_box or ElasticConfig()).weight
    d = c_double
    parts.append(f"""
const impc_model IMPC_MODEL = {{
    {n}, {q}, {N}, {nb}, {config.mcbf}, {world.size},
    {d(system.dt)},
    {ra.size}, {rb.size},
    x_lower, x_upper, u_lower, u_upper,
    bar_L, bar_index_start, bar_index, bar_own_world, bar_defaults, bar_defaults_start,
    {lay.n_state_vars}, {lay.n_input_vars}, {lay.n_slack}, {lay.size},
    omega_dest, omega_src,
    W_p, W_i, W_x, z_ref, {int(hard._moving is not None)},
    {T.shape[0]}, merit_T, merit_w,
    {d(config.omega_ref)},
    p_defaults,
    {int(config.scheme == "trust-region")}, {d(config.damping)},
    {int(conv.policy == "reference")}, {d(conv.abs)}, {d(conv.rel)},
    {conv.max_iterations}, {conv.qps_per_step or 0},
    {d(glob.radius)}, {d(glob.max_radius)}, {d(glob.accept)}, {d(glob.expand)},
    {d(glob.shrink)}, {d(glob.grow)}, {d(glob.decrease)},
    {glob.backtracks},
    {int(True in cftocs)},
    {d(penalty)},
    {d(settings.tolerance)},
    {d(box_scale)},
    {settings.iter_limit},
    &QP_HARD, {elastic_ref},
    impc_f, impc_stage, {reference},
    plane_fns, psi_fns,
    {max(sizes[0])}, {max(sizes[1])}, {sz_iw}, {sz_w}
}};
""")
    return "".join(parts)


def controller_sources(cftocs: Mapping[bool, CFTOC], settings: GeneratedSettings) -> dict[str, str]:
    """Every C file of the controller of ``cftocs`` (the spec's own and the fixed ones).

    Parameters
    ----------
    cftocs : mapping of bool to CFTOC
        As :func:`model_source` takes them.
    settings : GeneratedSettings

    Returns
    -------
    dict of str to str
        File name to text.
    """
    hard = cftocs[False]
    functions = _functions(hard.model, hard.config, hard._moving)
    return {
        "impc_functions.c": _casadi_source(functions),
        "impc_model.c": model_source(cftocs, settings, functions),
        **core_sources(),
    }


def definition_key(
    model: Model, config: MPCConfig, reference: Reference | None, settings: GeneratedSettings
) -> str:
    """A hash of everything the generated sources are made from, without making them.

    The serialized CasADi functions (dynamics, stage linearization, every barrier's
    half-plane and self-linearization, the reference), the configuration, the bounds and
    barriers' layout, the solver settings, and the versions of the code and the libraries that
    turn them into C (this package, CVXPY, CasADi, NumPy, SciPy). With the compiler, the flags
    and the solver's archive (:func:`~impc_framework.codegen.build.library_key`) it names the
    library in the cache, so a second process loads it without building a CFTOC.

    Parameters
    ----------
    model : Model
    config : MPCConfig
    reference : Reference or None
    settings : GeneratedSettings

    Returns
    -------
    str
    """
    from importlib.metadata import version

    digest = hashlib.sha256()
    for fn in _functions(model, config, reference):
        digest.update(fn.serialize().encode())
    system = model.system
    barriers = model.barriers if config.mcbf > 0 else ()
    layout = [(b.name, b.index, b.world is model.world, b.world.defaults) for b in barriers]
    parts = (
        config,
        settings,
        (system.x_lower, system.x_upper, system.u_lower, system.u_upper, system.dt),
        system.jacobian_sparsity,
        layout,
        model.world.defaults,
        tuple(version(name) for name in ("impc-framework", "cvxpy", "casadi", "numpy", "scipy")),
    )
    for part in parts:
        digest.update(_stable(part).encode() + b"\0")
    return digest.hexdigest()


def _stable(value: object) -> str:
    """Text of ``value`` with every array whole (NumPy's repr elides long ones)."""
    if isinstance(value, np.ndarray):
        return f"array({value.dtype},{value.shape},{value.tobytes().hex()})"
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = (f"{f.name}={_stable(getattr(value, f.name))}" for f in dataclasses.fields(value))
        return f"{type(value).__name__}({','.join(fields)})"
    if isinstance(value, list | tuple):
        return "(" + ",".join(_stable(v) for v in value) + ")"
    if isinstance(value, dict):
        return "{" + ",".join(f"{_stable(k)}:{_stable(v)}" for k, v in value.items()) + "}"
    return repr(value)


# ---------------------------------------------------------------------------- the library


class _Result(ctypes.Structure):
    _fields_ = [
        ("status", ctypes.c_int),
        ("applied", ctypes.c_int),
        ("n_qp", ctypes.c_int),
        ("n_errors", ctypes.c_int),
        ("n_iterates", ctypes.c_int),
        ("projection", ctypes.c_double),
        ("time_s", ctypes.c_double),
        ("u", ctypes.POINTER(ctypes.c_double)),
        ("X", ctypes.POINTER(ctypes.c_double)),
        ("U", ctypes.POINTER(ctypes.c_double)),
        ("omega", ctypes.POINTER(ctypes.c_double)),
        ("rows", ctypes.POINTER(ctypes.c_double)),
        ("qp_iterations", ctypes.POINTER(ctypes.c_int)),
        ("errors", ctypes.POINTER(ctypes.c_double)),
        ("iterates", ctypes.POINTER(ctypes.c_double)),
        ("raw", ctypes.c_char_p),
        ("message", ctypes.c_char_p),
    ]


@dataclass(frozen=True)
class GeneratedRun:
    """One run of the C scheme, copied out of the workspace.

    Parameters
    ----------
    status : StepStatus
    X : (N+1, n) ndarray
    U : (N, q) ndarray
    omega : (n_barriers, m_cbf, N) ndarray
    u : (q,) ndarray
        The input to apply (NaN unless applied; :meth:`GeneratedController.step` only).
    timings : Timings
    qp_iterations : (n_qp,) ndarray
    errors : (n_solved,) ndarray
    iterates : tuple of (N+1, n) ndarray
    raw : str
    message : str
    projection : float
    time_s : float
        Wall time inside C.
    """

    status: StepStatus
    X: np.ndarray
    U: np.ndarray
    omega: np.ndarray
    u: np.ndarray
    timings: Timings
    qp_iterations: np.ndarray
    errors: np.ndarray
    iterates: tuple[np.ndarray, ...]
    raw: str
    message: str
    projection: float
    time_s: float


class GeneratedController:
    """The C controller of one CFTOC pair, built (or found in the cache) and loaded.

    Parameters
    ----------
    model : Model
    config : MPCConfig
    reference : Reference or None
    settings : GeneratedSettings
    cftocs : callable
        Makes the CFTOC pair (:func:`~impc_framework.cftoc.problem.cftoc_pair`), called only
        when the sources must be written (a cache miss) or :meth:`solve_qp` asks for them.
    record_iterates : bool
        Keep ``X`` of every iteration.

    Raises
    ------
    CompilerNotFound
        Without a C compiler (or when it fails).
    """

    def __init__(
        self,
        model: Model,
        config: MPCConfig,
        reference: Reference | None,
        settings: GeneratedSettings,
        cftocs: Callable[[], Mapping[bool, CFTOC]],
        record_iterates: bool = False,
    ) -> None:
        system = model.system
        self.settings = settings
        self._make_cftocs = cftocs
        key = definition_key(model, config, reference, settings)
        self.library: GeneratedLibrary = build_library(
            lambda: controller_sources(self._cftocs, settings),
            with_piqp=settings.solver == "piqp",
            definition=key,
        )
        lib = self.library.load()
        self._lib = lib
        double_p, int_p = ctypes.POINTER(ctypes.c_double), ctypes.c_int
        lib.impc_init.restype = ctypes.c_void_p
        lib.impc_init.argtypes = [int_p]
        lib.impc_free.argtypes = [ctypes.c_void_p]
        lib.impc_reset.argtypes = [ctypes.c_void_p]
        lib.impc_step.restype = ctypes.c_int
        lib.impc_step.argtypes = [
            ctypes.c_void_p,
            double_p,
            ctypes.c_double,
            double_p,
            double_p,
            ctypes.POINTER(_Result),
        ]
        lib.impc_run_from.restype = ctypes.c_int
        lib.impc_run_from.argtypes = [
            ctypes.c_void_p,
            double_p,
            double_p,
            ctypes.c_int,
            ctypes.POINTER(_Result),
        ]
        lib.impc_set_previous.argtypes = [ctypes.c_void_p, double_p]
        lib.impc_solve_qp.restype = ctypes.c_int
        lib.impc_solve_qp.argtypes = [ctypes.c_void_p, ctypes.c_int] + [double_p] * 10
        lib.impc_merit.restype = ctypes.c_double
        lib.impc_merit.argtypes = [ctypes.c_void_p, double_p, double_p]
        self._ws = lib.impc_init(int(record_iterates))
        if not self._ws:
            raise MemoryError("impc_init: out of memory")
        self._N, self._n, self._q = config.horizon, system.n, system.q
        barriers = len(model.barriers) if config.mcbf > 0 else 0
        self._omega_shape = (barriers, config.mcbf, config.horizon)
        self._x = np.zeros(system.n)
        self._p = np.zeros(max(model.world.size, 1))
        self._u = np.zeros(system.q)
        self._U = np.zeros((config.horizon, system.q))
        self._result = _Result()
        self._ptr = {
            name: array.ctypes.data_as(double_p)
            for name, array in (("x", self._x), ("p", self._p), ("u", self._u), ("U", self._U))
        }
        self._result_ref = ctypes.byref(self._result)
        self.max_iterations = config.convergence.max_iterations
        self._view = self._views()

    @cached_property
    def _cftocs(self) -> dict[bool, CFTOC]:
        return dict(self._make_cftocs())

    @property
    def sources(self) -> dict[str, str]:
        """The library's C sources, as written into the cache."""
        return {
            p.name: p.read_text(encoding="utf-8")
            for p in sorted(self.library.path.parent.glob("*.[ch]"))
        }

    def __del__(self) -> None:
        ws, lib = getattr(self, "_ws", None), getattr(self, "_lib", None)
        if ws and lib is not None:
            lib.impc_free(ws)
            self._ws = None

    def reset(self) -> None:
        """Forget the previous step (the next one starts from ``U = 0``)."""
        self._lib.impc_reset(self._ws)

    def _views(self) -> dict[str, np.ndarray]:
        """NumPy views of the workspace's result arrays (their addresses never change)."""
        lib, r = self._lib, self._result
        lib.impc_views.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Result)]
        lib.impc_views(self._ws, self._result_ref)
        N, n, q = self._N, self._n, self._q
        limit = self.max_iterations

        def view(pointer: object, shape: tuple[int, ...]) -> np.ndarray:
            return np.ctypeslib.as_array(pointer, shape) if int(np.prod(shape)) else np.zeros(shape)

        return {
            "u": view(r.u, (q,)),
            "X": view(r.X, (N + 1, n)),
            "U": view(r.U, (N, q)),
            "omega": view(r.omega, self._omega_shape),
            "rows": view(r.rows, (limit, 5)),
            "qp_iterations": view(r.qp_iterations, (limit,)),
            "errors": view(r.errors, (limit,)),
            "iterates": view(r.iterates, (limit, N + 1, n))
            if r.iterates
            else np.zeros((0, N + 1, n)),
        }

    def _run(self, u_out: bool) -> GeneratedRun:
        r, v = self._result, self._view
        k, e = r.n_qp, r.n_errors
        rows = v["rows"][:k]
        return GeneratedRun(
            status=STATUSES[r.status],
            X=v["X"].copy(),
            U=v["U"].copy(),
            omega=v["omega"].copy(),
            u=v["u"].copy() if u_out else np.full(self._q, np.nan),
            timings=Timings(*(rows[:, i].copy() for i in range(5))),
            qp_iterations=v["qp_iterations"][:k].copy(),
            errors=v["errors"][:e].copy(),
            iterates=tuple(X.copy() for X in v["iterates"][: r.n_iterates]),
            raw=r.raw.decode() if r.raw else "",
            message=r.message.decode() if r.message else "",
            projection=r.projection,
            time_s=r.time_s,
        )

    def step(self, x: np.ndarray, t: float, parameters: np.ndarray) -> GeneratedRun:
        """One time step from ``x: (n,)`` at ``t`` (s) with the parameters ``(n_p,)``.

        Parameters
        ----------
        x : (n,) ndarray
        t : float
        parameters : (n_p,) ndarray

        Returns
        -------
        GeneratedRun
        """
        self._x[:] = x
        self._p[: parameters.size] = parameters
        ptr = self._ptr
        self._lib.impc_step(self._ws, ptr["x"], t, ptr["p"], ptr["u"], self._result_ref)
        return self._run(True)

    def run_from(self, x: np.ndarray, U0: np.ndarray, budget: int) -> GeneratedRun:
        """The scheme from the inputs ``U0: (N, q)`` at the last step's time (the escape).

        Parameters
        ----------
        x : (n,) ndarray
        U0 : (N, q) ndarray
        budget : int
            QPs allowed.

        Returns
        -------
        GeneratedRun
        """
        self._x[:] = x
        self._U[:] = U0
        ptr = self._ptr
        self._lib.impc_run_from(self._ws, ptr["x"], ptr["U"], budget, self._result_ref)
        return self._run(False)

    def set_previous(self, U: np.ndarray | None) -> None:
        """Keep ``U`` as the previous plan, whose shift starts the next step.

        Parameters
        ----------
        U : (N, q) ndarray or None
            The plan; ``None`` forgets it (the next step starts from ``U = 0``).
        """
        if U is None:
            self._lib.impc_set_previous(self._ws, None)
            return
        self._U[:] = U
        self._lib.impc_set_previous(self._ws, self._ptr["U"])

    def solve_qp(
        self,
        x: np.ndarray,
        Xbar: np.ndarray,
        Ubar: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        elastic: bool = False,
    ) -> tuple[int, dict[str, np.ndarray], float]:
        """One linearize-and-solve in C, for comparing with the Python definition.

        Parameters
        ----------
        x : (n,) ndarray
        Xbar : (N+1, n) ndarray
        Ubar : (N, q) ndarray
        lower : (N, q) ndarray
        upper : (N, q) ndarray
        elastic : bool

        Returns
        -------
        status : int
            The C QP status (``impc.h``).
        data : dict of str to ndarray
            ``Ax``, ``q``, ``l``, ``u`` and the solution ``z``.
        value : float
            The QP's cost at ``z``.
        """
        cftoc = self._cftocs[elastic]
        qp = cftoc.qp
        out = {
            "Ax": np.zeros(qp.A_nnz),
            "q": np.zeros(qp.n_var),
            "l": np.zeros(qp.n_con),
            "u": np.zeros(qp.n_con),
            "z": np.zeros(qp.n_var),
        }
        value = ctypes.c_double()
        args = [np.ascontiguousarray(a, dtype=float) for a in (x, Xbar, Ubar, lower, upper)]
        double_p = ctypes.POINTER(ctypes.c_double)
        status = self._lib.impc_solve_qp(
            self._ws,
            int(elastic),
            *(a.ctypes.data_as(double_p) for a in args),
            *(out[k].ctypes.data_as(double_p) for k in ("Ax", "q", "l", "u", "z")),
            ctypes.byref(value),
        )
        return int(status), out, float(value.value)

    def merit(self, x: np.ndarray, U: np.ndarray) -> float:
        """The trust region's merit of ``U: (N, q)`` from ``x: (n,)`` at the last step's time.

        Parameters
        ----------
        x : (n,) ndarray
        U : (N, q) ndarray

        Returns
        -------
        float
        """
        self._x[:] = x
        self._U[:] = U
        return float(self._lib.impc_merit(self._ws, self._ptr["x"], self._ptr["U"]))


# ---------------------------------------------------------------------------- the export

# The fixed files of an exported controller beside the generated ones (codegen/csrc).
EXPORTED = ("example_main.c", "Makefile", "CMakeLists.txt")

_README = """# The generated controller of `{name}`

Algorithm 1 (iMPC-DHOCBF) for this spec, generated by `impc codegen` (impc_framework {version}):
N = {horizon}, m_cbf = {mcbf}, gamma = {gamma}, accuracy `{accuracy}` (DAQP primal tolerance
{tolerance:g}). No Python is needed to build or run it.

    make            # libimpc.a and ./example
    ./example       # the spec's closed loop on its own model, as CSV: k, t, x..., u..., status
    make check      # the same loop counting allocations while stepping (must be 0)

or with CMake: `cmake -S . -B build && cmake --build build`.

The API is `impc.h`: `impc_init` allocates a controller once, `impc_step(ws, x, t, p, u, NULL)`
runs one time step from state `x` ({n} values) at time `t` (s) with the run-time parameters `p`
({n_p} values; NULL for their defaults) and writes the input to apply into `u` ({q} values),
returning the step's status (`IMPC_CONVERGED`, ...); `impc_free` releases it. `impc_step`
allocates nothing. `impc_plant` is the spec's own model, for simulation.

Files: `impc_model.c` (this spec's problem: CVXPY's map from the linearization to the QP data,
the layouts, the condensing plan), `impc_functions.c` (the model's functions, CasADi-generated),
`impc_core.c` (the iteration), `daqp/` (DAQP, the QP solver, as the CasADi wheel ships it;
its license is `daqp/LICENSE`).
"""


def example_header(x0: np.ndarray, steps: int) -> str:
    """``impc_example.h``: the initial state and the number of steps of the spec's example.

    Parameters
    ----------
    x0 : (n,) ndarray
    steps : int

    Returns
    -------
    str
    """
    return (
        "#ifndef IMPC_EXAMPLE_H\n#define IMPC_EXAMPLE_H\n#include <math.h>\n"
        + c_array("IMPC_EXAMPLE_X0", x0)
        + f"#define IMPC_EXAMPLE_STEPS {int(steps)}\n#endif\n"
    )


def export_files(spec: Spec) -> dict[str, str | bytes]:
    """Every file of the self-contained C library of ``spec``'s controller, by relative path.

    Parameters
    ----------
    spec : Spec
        With ``mpc.path`` any (the export is the generated path's).

    Returns
    -------
    dict of str to str or bytes

    Raises
    ------
    SpecError
        For a configuration the generated path does not take (see :class:`GeneratedSettings`).
    CompilerNotFound
        When the CasADi wheel has no DAQP to ship with it.
    """
    from importlib.metadata import version

    config = spec.mpc
    system = spec.model.system
    options = spec.solver_options if spec.solver == "daqp" else {}
    settings = GeneratedSettings.of(config, system.q, "daqp", options)
    cftocs = cftoc_pair(spec.model, config.with_(path="generated"), spec.reference)
    files: dict[str, str | bytes] = dict(controller_sources(cftocs, settings))
    files["impc_example.h"] = example_header(spec.initial_state, spec.steps)
    for name in EXPORTED:
        files[name] = (CSRC / name).read_text(encoding="utf-8")
    system = spec.model.system
    files["README.md"] = _README.format(
        name=spec.name,
        version=version("impc-framework"),
        horizon=config.horizon,
        mcbf=config.mcbf,
        gamma=list(config.gamma),
        accuracy=config.accuracy,
        tolerance=settings.tolerance,
        n=system.n,
        q=system.q,
        n_p=spec.model.world.size,
    )
    solver = solver_library()
    for header in sorted((solver.include / "daqp").glob("*.h")):
        files[f"daqp/include/daqp/{header.name}"] = header.read_text(encoding="utf-8")
    files["daqp/lib/libdaqpstat.a"] = solver.archive.read_bytes()
    license_file = solver.include / "licenses" / "daqp-external" / "LICENSE"
    if license_file.is_file():
        files["daqp/LICENSE"] = license_file.read_text(encoding="utf-8")
    return files


def write_controller(spec: Spec, out_dir: str | Path) -> list[Path]:
    """Write :func:`export_files` into ``out_dir`` (created; our files in it replaced).

    Parameters
    ----------
    spec : Spec
    out_dir : str or Path

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    SpecError
        Field ``out`` when ``out_dir`` exists and is not a folder.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise SpecError("out", str(out), "exists and is not a folder")
    written = []
    for name, content in export_files(spec).items():
        path = out / name
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, content)
        written.append(path)
    return written
