"""Spec files (YAML or TOML, the same keys) → :class:`Spec`: a model, an MPC config, a run.

Spec files are data: every expression goes through :func:`parse_expression`'s whitelist.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from impc_framework import validate
from impc_framework.config import (
    ACCURACY_PROFILES,
    DEFAULT_SOLVER,
    ConvergenceConfig,
    ElasticConfig,
    EscapeConfig,
    GlobalizationConfig,
    MPCConfig,
    gamma_tuple,
    weight_matrix,
)
from impc_framework.errors import SpecError
from impc_framework.fileio import file_kind
from impc_framework.model.barriers import SHAPES, Barrier, Model
from impc_framework.model.documents import check_keys, load_document
from impc_framework.model.expressions import parse_expression
from impc_framework.model.finite import check_spec_numbers
from impc_framework.model.multi_agent import AgentLayout, expand_agents
from impc_framework.model.system import System
from impc_framework.model.world import Reference, World

_TOP_KEYS = {"name", "system", "parameters", "barriers", "mpc", "simulation", "solver"}
_SYSTEM_KEYS = {
    "states",
    "inputs",
    "constants",
    "dt",
    "integrator",
    "dynamics",
    "state_bounds",
    "input_bounds",
}
_MPC_KEYS = {
    "horizon",
    "mcbf",
    "gamma",
    "Q",
    "R",
    "P",
    "S",
    "target",
    "input_ref",
    "omega_ref",
    "convergence",
    "linearization",
    "damping",
    "globalization",
    "elastic",
    "distance_states",
    "accuracy",
    "path",
    "escape",
}
_COMMON_BARRIER_KEYS = {"type", "name", "linearization", "relative_degree"}
# Any h(x, t, p) of the states: the barrier kind no shape class stands for.
_EXPRESSION = "expression"


@dataclass(frozen=True)
class Spec:
    """A resolved spec: what :class:`IterativeMPC` and :func:`simulate` need.

    Made by :func:`load_spec`; frozen.

    Parameters
    ----------
    name : str
        The spec's name (the model's).
    model : Model
        The system, its barriers and its world.
    mpc : MPCConfig
        The CFTOC and the iteration around it.
    initial_state : (n,) ndarray
        The closed loop's first state.
    steps : int
        Time steps of closed loop.
    solver : str
        The QP solver plugin's name.
    source : str
        Where the spec came from: a file path or ``<mapping>``.
    reference : Reference or None, optional
        The target and input reference as expressions of time and the parameters; ``None``
        uses ``mpc.target`` and ``mpc.input_ref``.
    solver_options : Mapping[str, Any], optional
        Overrides of that plugin's options (the spec's ``solver.options``), validated by the
        plugin when a controller is built.
    agents : AgentLayout or None, optional
        Where each agent lives, when the spec was expanded from an ``agents`` block.
    solver_given : bool, optional
        Whether the document (or the loader's ``solver`` argument) named the solver, rather
        than leaving the default (``mpc.path: auto`` keeps a named solver's path).
    """

    name: str
    model: Model
    mpc: MPCConfig
    initial_state: np.ndarray
    steps: int
    solver: str
    source: str
    reference: Reference | None = None
    solver_options: Mapping[str, Any] = field(default_factory=dict)
    agents: AgentLayout | None = None
    solver_given: bool = False

    def with_mpc(self, **changes: Any) -> Spec:
        """A copy with MPC fields changed (validated again).

        A new ``target`` or ``input_ref`` (numbers) replaces that part of a time-varying
        reference.

        Parameters
        ----------
        **changes : Any
            New values of :class:`MPCConfig` fields, in their resolved form (matrices,
            tuples, config objects).

        Returns
        -------
        Spec
            The copy.

        Raises
        ------
        SpecError
            When the changed :class:`MPCConfig` does not validate.
        """
        mpc = self.mpc.with_(**changes)
        reference = self.reference
        if reference is not None and {"target", "input_ref"} & set(changes):
            reference = Reference(
                self.model.world,
                ca.DM(mpc.target) if "target" in changes else reference.target_expr,
                ca.DM(mpc.input_ref) if "input_ref" in changes else reference.input_ref_expr,
            )
        return replace(self, mpc=mpc, reference=reference)

    def target_at(self, time: float, parameters: Any = None) -> np.ndarray:
        """The target ``x_r: (n,)`` at ``time`` (s): ``mpc.target`` unless the target varies.

        Parameters
        ----------
        time : float
            The time, in s.
        parameters : Mapping[str, float], (n_p,) ndarray or None, optional
            The run-time parameters (see :meth:`World.resolve`); ``None`` for the defaults.

        Returns
        -------
        (n,) ndarray
            The target; ``mpc.target`` itself (not a copy) unless it is an expression of ``t``
            or of a parameter.

        Raises
        ------
        SpecError
            For parameters :meth:`World.resolve` refuses (only when the target varies).
        """
        if self.reference is None or not self.reference.varies:
            return self.mpc.target
        params = self.model.world.resolve(parameters)
        return self.reference.evaluate(np.array([float(time)]), params)[0][0]

    def with_solver(self, solver: str) -> Spec:
        """A copy that uses another solver plugin (the spec's options belong to its own).

        Parameters
        ----------
        solver : str
            The plugin's name; not checked here.

        Returns
        -------
        Spec
            The copy; its ``solver_options`` are kept only when ``solver`` is the spec's own.
        """
        options = self.solver_options if solver == self.solver else {}
        return replace(self, solver=solver, solver_options=options, solver_given=True)

    def resolved(self) -> dict[str, Any]:
        """The resolved configuration as plain JSON-ready data.

        Returns
        -------
        dict of str to Any
            Names, dimensions, every MPC setting with its defaults filled in, the initial
            state, the steps and the solver; ``solver_options``, ``parameters``,
            ``reference`` and ``agents`` only when the spec has them.
        """
        cfg, world = self.mpc, self.model.world
        return {
            "name": self.name,
            "source": self.source,
            "states": list(self.model.system.states),
            "inputs": list(self.model.system.inputs),
            "dt": self.model.system.dt,
            "integrator": self.model.system.integrator,
            "barriers": [b.describe() for b in self.model.barriers],
            "relative_degrees": list(self.model.relative_degrees),
            "horizon": cfg.horizon,
            "mcbf": cfg.mcbf,
            "gamma": list(cfg.gamma),
            "Q": cfg.Q.tolist(),
            "R": cfg.R.tolist(),
            "P": cfg.P.tolist(),
            "S": list(cfg.S),
            "target": cfg.target.tolist(),
            "input_ref": cfg.input_ref.tolist(),
            "omega_ref": cfg.omega_ref,
            "convergence": {
                "policy": cfg.convergence.policy,
                "abs": cfg.convergence.abs,
                "rel": cfg.convergence.rel,
                "max_iterations": cfg.convergence.max_iterations,
                "qps_per_step": cfg.convergence.qps_per_step,
            },
            "linearization": cfg.linearization,
            "damping": cfg.damping,
            "globalization": {**vars(cfg.globalization), "in_effect": cfg.scheme},
            "elastic": None if cfg.elastic_box is None else vars(cfg.elastic_box),
            "accuracy": cfg.accuracy,
            "path": cfg.path,
            "distance_states": [self.model.system.states[i] for i in cfg.distance_states],
            "escape": None if cfg.escape is None else vars(cfg.escape),
            "initial_state": self.initial_state.tolist(),
            "steps": self.steps,
            "solver": self.solver,
            **({"solver_options": dict(self.solver_options)} if self.solver_options else {}),
            **(
                {"parameters": dict(zip(world.names, world.defaults.tolist(), strict=True))}
                if world.size
                else {}
            ),
            **(
                {"reference": self.reference.text}
                if self.reference is not None and self.reference.varies
                else {}
            ),
            **({"agents": self.agents.describe(self.model.system.states)} if self.agents else {}),
        }


def builtin_specs() -> list[str]:
    """Names of the specs shipped with the package.

    Returns
    -------
    list of str
        The names (``unicycle``, …), sorted; each loads with :func:`load_spec`.
    """
    folder = resources.files("impc_framework") / "specs"
    return sorted(p.name.rsplit(".", 1)[0] for p in folder.iterdir() if p.name.endswith(".yaml"))


def read_spec(source: str | Path | Mapping[str, Any]) -> tuple[dict[str, Any], str]:
    """The raw document of a spec (a path, a built-in name or a mapping) and where it came from.

    Nothing is validated beyond reading it (see :func:`load_spec`).

    Parameters
    ----------
    source : str, pathlib.Path or Mapping[str, Any]
        A ``.yaml``/``.yml``/``.toml`` path, a built-in spec's name or the document itself.

    Returns
    -------
    tuple of (dict of str to Any, str)
        The document (a shallow copy of a mapping) and its origin: the file's path, or
        ``<mapping>``.

    Raises
    ------
    SpecError
        For a source that is neither such a file nor a built-in name, a missing file or one
        that is not a regular file, a document that cannot be read or is not a mapping.
    LimitError
        For a file beyond the spec limits (:func:`~impc_framework.model.documents.load_document`).
    """
    if isinstance(source, Mapping):
        return dict(source), "<mapping>"
    path = Path(source)
    if path.suffix.lower() not in {".yaml", ".yml", ".toml"}:
        if str(source) in builtin_specs():
            path = Path(str(resources.files("impc_framework") / "specs" / f"{source}.yaml"))
        else:
            raise SpecError(
                "spec",
                str(source),
                "is neither a .yaml/.yml/.toml file nor a built-in spec "
                f"({', '.join(builtin_specs())})",
            )
    kind = file_kind(path)
    if kind is not None or not path.is_file():
        raise SpecError("spec", str(source), f"is {kind}" if kind else "no such file")
    data = load_document(path)
    if not isinstance(data, dict):
        raise SpecError("spec", str(path), "must be a mapping of keys (name, system, barriers, …)")
    return data, str(path)


def _names(values: Any, field: str) -> list[str]:
    if not isinstance(values, list) or not values or not all(isinstance(v, str) for v in values):
        raise SpecError(field, values, "must be a non-empty list of names")
    return validate.names(values, field)


def _number(value: Any, field: str) -> float:
    return validate.number(value, field)


def _vector(value: Any, size: int, field: str, *, finite: bool = True) -> np.ndarray:
    return validate.vector(value, size, field, finite=finite)


# Below this the inputs' effect over m steps (∝ Δt^m) vanishes in floating point, and the
# relative degree of every barrier looks infinite (dt: 1.0e-300 blamed the barrier).
_MIN_DT = 1e-6


def _time_step(value: Any) -> float:
    dt = validate.number(value, "system.dt", positive=True)
    if dt < _MIN_DT:
        raise SpecError(
            "system.dt",
            value,
            f"must be ≥ {_MIN_DT:g} s: below it the inputs' effect over a step vanishes in "
            "floating point",
        )
    return dt


def _system(data: Any) -> tuple[System, dict[str, Any]]:
    d = check_keys(data, _SYSTEM_KEYS, "system", ["states", "inputs", "dynamics"])
    states = _names(d["states"], "system.states")
    inputs = _names(d["inputs"], "system.inputs")
    constants = d.get("constants") or {}
    if not isinstance(constants, Mapping):
        raise SpecError("system.constants", constants, "must be a mapping of name: number")
    validate.names(constants, "system.constants")
    clash = sorted(set(states) & set(inputs) | (set(constants) & (set(states) | set(inputs))))
    if clash:
        raise SpecError("system", clash, "state, input and constant names must be distinct")
    symbols: dict[str, Any] = {s: ca.SX.sym(s) for s in [*states, *inputs]}
    names: dict[str, Any] = dict(symbols)
    for key, value in constants.items():
        if not str(key).isidentifier():
            raise SpecError("system.constants", key, "names must be identifiers")
        names[key] = _number(value, f"system.constants.{key}")
    dynamics = d["dynamics"]
    if not isinstance(dynamics, Mapping):
        raise SpecError("system.dynamics", dynamics, "must map every state to an expression")
    exprs = {
        k: parse_expression(v, names, field=f"system.dynamics.{k}") for k, v in dynamics.items()
    }
    bounds = []
    for key, size in (("state_bounds", len(states)), ("input_bounds", len(inputs))):
        b = check_keys(d.get(key) or {}, {"lower", "upper"}, f"system.{key}")
        bounds.append(
            validate.bounds(
                *(
                    None
                    if b.get(s) is None
                    else _vector(b[s], size, f"system.{key}.{s}", finite=False)
                    for s in ("lower", "upper")
                ),
                f"system.{key}",
            )
        )
    return System.build(
        states,
        inputs,
        exprs,
        symbols=symbols,
        dt=_time_step(d.get("dt", 0.1)),
        integrator=d.get("integrator", "euler"),
        state_bounds=bounds[0],
        input_bounds=bounds[1],
    ), names


def _geometry(value: Any, names: Mapping[str, Any], field: str) -> Any:
    """Geometry as given, with every expression string parsed (numbers pass through)."""
    if isinstance(value, str):
        return parse_expression(value, names, field=field)
    if isinstance(value, list):
        return [_geometry(v, names, f"{field}[{i}]") for i, v in enumerate(value)]
    return value


def _barrier(
    system: System, names: Mapping[str, Any], data: Any, index: int, world: World
) -> Barrier:
    """One barrier of ``barriers[index]``: a :data:`~impc_framework.model.barriers.SHAPES`
    entry built from its geometry keys, or an ``expression``."""
    if not isinstance(data, Mapping) or "type" not in data:
        raise SpecError(f"barriers[{index}]", data, "must be a mapping with a 'type'")
    kind = data["type"]
    kinds = [*SHAPES, _EXPRESSION]
    if kind not in kinds:
        raise SpecError(f"barriers[{index}].type", kind, f"must be one of {', '.join(kinds)}")
    shape = SHAPES.get(kind)
    own = {"h"} if shape is None else {*shape.spec_keys, "position"}
    optional = set() if shape is None else set(shape.optional_keys)
    name = data.get("name", f"{kind}{index}")
    field = f"barriers[{index}]"
    validate.names([name], f"{field}.name", ascii_only=True)
    d = check_keys(data, own | _COMMON_BARRIER_KEYS, field, sorted(own - optional))
    lin = d.get("linearization", "taylor" if shape is None else "tangent")
    if shape is None:
        state_names = {
            **world.symbols,
            **{k: v for k, v in names.items() if k not in system.inputs},
        }
        h = parse_expression(d["h"], state_names, field=f"{field}.h")
        return Barrier(system, h, name=name, linearization=lin, world=world)
    for key in shape.spec_keys:
        validate.no_booleans(d.get(key), f"{field}.{key}")
    # Geometry may use t, the parameters and the constants; declared names shadow t.
    constants = {k: v for k, v in names.items() if not isinstance(v, ca.SX)}
    shape_names = {**world.symbols, **constants}
    geometry = {k: _geometry(d[k], shape_names, f"{field}.{k}") for k in shape.spec_keys if k in d}
    return shape(
        system,
        position=_names(d["position"], f"{field}.position"),
        name=name,
        linearization=lin,
        world=world,
        **geometry,
    )


def _reference_vector(
    value: Any, size: int, field: str, names: Mapping[str, Any]
) -> ca.SX | np.ndarray:
    """A reference as numbers, or as a CasADi column when an entry is an expression string."""
    if not (isinstance(value, list) and any(isinstance(v, str) for v in value)):
        return _vector(value, size, field)
    if len(value) != size:
        raise SpecError(field, value, f"must be a list of {size} numbers or expressions")
    return ca.vertcat(
        *(parse_expression(v, names, field=f"{field}[{i}]") for i, v in enumerate(value))
    )


def _mpc(
    data: Any, system: System, model: Model, overrides: Mapping[str, Any], names: Mapping[str, Any]
) -> tuple[MPCConfig, Reference]:
    d = check_keys(data or {}, _MPC_KEYS, "mpc")
    for key, value in overrides.items():
        if value is None:
            continue
        # A partial mapping (e.g. convergence={"policy": "reference"}) refines the spec's.
        if isinstance(value, Mapping) and isinstance(d.get(key), Mapping):
            d[key] = {**d[key], **value}
        else:
            d[key] = value
    n, q = system.n, system.q
    horizon = d.get("horizon", 24)
    mcbf = d.get("mcbf", min(2, model.min_relative_degree) if model.barriers else 0)
    for key, value in (("horizon", horizon), ("mcbf", mcbf)):
        if isinstance(value, bool) or not isinstance(value, int):
            raise SpecError(f"mpc.{key}", value, "must be an integer")
    if mcbf < 0:
        raise SpecError("mpc.mcbf", mcbf, "must be an integer ≥ 0 (0: no DHOCBF constraint)")
    if model.barriers and mcbf > model.min_relative_degree:
        raise SpecError(
            "mpc.mcbf",
            mcbf,
            f"exceeds the relative degree {model.min_relative_degree} of the barriers "
            f"(per barrier: {list(model.relative_degrees)})",
        )
    gamma = gamma_tuple(d.get("gamma", 0.4), mcbf)
    S = d.get("S", 1000.0)
    S_orders = gamma_tuple(S, mcbf, "mpc.S") if mcbf else ()
    world = model.world
    constants = {k: v for k, v in names.items() if not isinstance(v, ca.SX)}
    ref_names = {**world.symbols, **constants}
    raw_target, raw_input = d.get("target", [0.0] * n), d.get("input_ref", [0.0] * q)
    target_expr = _reference_vector(raw_target, n, "mpc.target", ref_names)
    input_expr = _reference_vector(raw_input, q, "mpc.input_ref", ref_names)
    reference = Reference(
        world,
        ca.SX(target_expr),
        ca.SX(input_expr),
        text={
            "target": raw_target if isinstance(raw_target, list) else [raw_target] * n,
            "input_ref": raw_input if isinstance(raw_input, list) else [raw_input] * q,
        },
    )
    # The config keeps the references at t = 0 with the default parameters.
    start = reference.evaluate(np.zeros(1), world.defaults)
    target, input_ref = start[0][0], start[1][0]
    for key, values in (("mpc.target", target), ("mpc.input_ref", input_ref)):
        if not np.all(np.isfinite(values)):
            raise SpecError(key, values.tolist(), "must be finite at t = 0")
    conv = check_keys(
        d.get("convergence") or {},
        {"policy", "abs", "rel", "max_iterations", "qps_per_step"},
        "mpc.convergence",
    )
    distance = d.get("distance_states", list(system.states))
    distance = _names(distance, "mpc.distance_states")
    unknown = [s for s in distance if s not in system.states]
    if unknown:
        raise SpecError(
            "mpc.distance_states", unknown, f"must name states of {list(system.states)}"
        )
    config = MPCConfig(
        horizon=horizon,
        mcbf=mcbf,
        gamma=gamma,
        Q=weight_matrix(d.get("Q", 1.0), n, "mpc.Q"),
        R=weight_matrix(d.get("R", 1.0), q, "mpc.R"),
        P=weight_matrix(d.get("P", d.get("Q", 1.0)), n, "mpc.P"),
        S=S_orders,
        target=target,
        input_ref=input_ref,
        omega_ref=_number(d.get("omega_ref", MPCConfig.default("omega_ref")), "mpc.omega_ref"),
        convergence=ConvergenceConfig(**conv),
        linearization=d.get("linearization", MPCConfig.default("linearization")),
        damping=_number(d.get("damping", MPCConfig.default("damping")), "mpc.damping"),
        globalization=_globalization(d.get("globalization")),
        elastic=_elastic(d.get("elastic", MPCConfig.default("elastic"))),
        distance_states=tuple(system.states.index(s) for s in distance),
        accuracy=d.get("accuracy", MPCConfig.default("accuracy")),
        path=d.get("path", MPCConfig.default("path")),
        escape=_escape(d.get("escape")),
    )
    return config, reference


def _profile_solver(accuracy: str, solver: str, *, explicit: bool) -> str:
    """The solver a profile belongs to (``paper-osqp`` → ``osqp``), else ``solver``.

    A profile overrides the spec file's solver; a solver asked for by name that is not the
    profile's is an error, not a silent substitution.
    """
    owner = ACCURACY_PROFILES.get(accuracy)
    if owner is None:
        return solver
    if explicit and solver != owner:
        raise SpecError("solver", solver, f"accuracy {accuracy!r} is a profile of {owner!r}")
    return owner


def _globalization(value: Any) -> GlobalizationConfig:
    """``mpc.globalization``: a method name or a mapping of :class:`GlobalizationConfig` keys."""
    if value is None:
        return GlobalizationConfig()
    if isinstance(value, str):
        return GlobalizationConfig(method=value)
    allowed = set(GlobalizationConfig.__dataclass_fields__)
    return GlobalizationConfig(**check_keys(value, allowed, "mpc.globalization"))


def _elastic(value: Any) -> ElasticConfig | str | None:
    """``mpc.elastic``: ``auto``, ``true``/``false``/``null`` or a mapping ``{weight: …}``."""
    if value is None or value is False:
        return None
    if value is True:
        return ElasticConfig()
    if value == "auto" or isinstance(value, ElasticConfig):
        return value
    return ElasticConfig(**check_keys(value, {"weight"}, "mpc.elastic"))


def _escape(value: Any) -> EscapeConfig | None:
    """``mpc.escape``: ``true`` (the defaults), ``false``/``null`` (off) or a mapping of
    :class:`EscapeConfig` keys."""
    if value is None or value is False:
        return None
    if value is True:
        return EscapeConfig()
    if isinstance(value, EscapeConfig):
        return value
    allowed = set(EscapeConfig.__dataclass_fields__)
    return EscapeConfig(**check_keys(value, allowed, "mpc.escape"))


def load_spec(
    source: str | Path | Mapping[str, Any],
    *,
    horizon: int | None = None,
    mcbf: int | None = None,
    gamma: float | Sequence[float] | None = None,
    solver: str | Mapping[str, Any] | None = None,
    **mpc_overrides: Any,
) -> Spec:
    """Load a spec from a .yaml/.yml/.toml path, a built-in name (``unicycle``) or a mapping.

    The document is validated whole: the system, its barriers and their relative degrees
    (Def. 1), the ``mpc`` section, the initial state (which must be safe, ``h(x0) ≥ 0``) and
    the finiteness of every number the controller will evaluate.

    Parameters
    ----------
    source : str, pathlib.Path or Mapping[str, Any]
        The spec (see :func:`read_spec`); a document with an ``agents`` block is expanded into
        one stacked system.
    horizon : int or None, optional
        Overrides ``mpc.horizon`` (default 24).
    mcbf : int or None, optional
        Overrides ``mpc.mcbf`` (default: 2, or the barriers' smallest relative degree when
        lower; 0 without barriers).
    gamma : float, sequence of float or None, optional
        Overrides ``mpc.gamma``: one decay rate for every order or one per order.
    solver : str, Mapping[str, Any] or None, optional
        Overrides the spec's ``solver`` section: a plugin name, or
        ``{"name": …, "options": {…}}``.
    **mpc_overrides : Any
        Any other ``mpc`` key, as in a spec (``convergence={"policy": "reference"}``); a
        mapping refines the spec's mapping instead of replacing it.

    Returns
    -------
    Spec
        The resolved spec.

    Raises
    ------
    SpecError
        Naming the field and the value, for anything malformed or inconsistent.
    LimitError
        When the file, the document, an expression or the horizon exceeds a limit
        (:mod:`impc_framework.limits`).
    """
    unknown = sorted(set(mpc_overrides) - _MPC_KEYS)
    if unknown:
        raise SpecError(
            "load_spec",
            unknown,
            f"unknown keyword overrides; allowed: {', '.join(sorted(_MPC_KEYS))}",
        )
    data, origin = read_spec(source)
    agents = None
    if "agents" in data:
        data, agents = expand_agents(data, origin, read_spec)
    d = check_keys(data, _TOP_KEYS, "spec", ["system"])
    system, names = _system(d["system"])
    parameters = d.get("parameters") or {}
    if not isinstance(parameters, Mapping):
        raise SpecError("parameters", parameters, "must be a mapping of name: default number")
    clash = sorted(set(parameters) & set(names))
    if clash:
        raise SpecError("parameters", clash, "names must differ from states, inputs, constants")
    world = World(parameters)
    raw_barriers = d.get("barriers") or []
    if not isinstance(raw_barriers, list):
        raise SpecError("barriers", raw_barriers, "must be a list")
    barriers = [_barrier(system, names, b, i, world) for i, b in enumerate(raw_barriers)]
    declared = [b.get("relative_degree") for b in raw_barriers]
    model = Model(
        system,
        barriers,
        declared_degrees=declared,
        name=str(d.get("name", "model")),
        world=world,
    )
    overrides = {"horizon": horizon, "mcbf": mcbf, "gamma": gamma, **mpc_overrides}
    mpc, reference = _mpc(d.get("mpc"), system, model, overrides, names)
    sim = check_keys(d.get("simulation") or {}, {"initial_state", "steps"}, "simulation")
    x0 = _vector(sim.get("initial_state", [0.0] * system.n), system.n, "simulation.initial_state")
    check_spec_numbers(model, reference, x0, mpc.horizon)
    h0 = model.barrier_values(x0)[0]
    labels = [b.name for b in model.barriers]
    duplicate = next((n for i, n in enumerate(labels) if n in labels[:i]), None)
    if duplicate is not None:
        raise SpecError("barriers", duplicate, "barrier names must be unique")
    for barrier, value in zip(model.barriers, h0, strict=True):
        if value < 0:
            raise SpecError(
                "simulation.initial_state",
                x0.tolist(),
                f"lies outside the safe set of barrier {barrier.name!r} (h = {value:.4g})",
            )
    steps = sim.get("steps", 50)
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise SpecError("simulation.steps", steps, "must be an integer ≥ 1")
    named, options = _solver(d.get("solver", DEFAULT_SOLVER))
    asked, asked_options = (named, {}) if solver is None else _solver(solver)
    chosen = _profile_solver(mpc.accuracy, asked, explicit=solver is not None)
    # The spec's options are its own solver's: another solver asked for runs at its defaults.
    options = asked_options or (options if chosen == named else {})
    given = solver is not None or "solver" in d
    return Spec(
        model.name, model, mpc, x0, steps, chosen, origin, reference, options, agents, given
    )


def _solver(value: Any) -> tuple[str, dict[str, Any]]:
    """``solver``: a plugin name, or ``{name: …, options: {…}}`` (the options are checked by
    the plugin, which alone knows them)."""
    if isinstance(value, Mapping):
        d = check_keys(value, {"name", "options"}, "solver", ["name"])
        name, options = d["name"], d.get("options") or {}
        if not isinstance(options, Mapping) or not all(isinstance(k, str) for k in options):
            raise SpecError("solver.options", options, "must be a mapping of option: value")
    else:
        name, options = value, {}
    if not isinstance(name, str):
        raise SpecError("solver" if value is name else "solver.name", name, "must be a solver name")
    return name, dict(options)
