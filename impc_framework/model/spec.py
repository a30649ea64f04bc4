"""Spec files (YAML or TOML, the same keys) → :class:`Spec`: a model, an MPC config, a run.

Spec files are data: every expression goes through :func:`parse_expression`'s whitelist.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import yaml

from impc_framework.config import (
    ConvergenceConfig,
    ElasticConfig,
    GlobalizationConfig,
    MPCConfig,
    gamma_tuple,
    weight_matrix,
)
from impc_framework.errors import SpecError
from impc_framework.model.barriers import Barrier, Circle, Ellipse, Halfspace, Model
from impc_framework.model.expressions import parse_expression
from impc_framework.model.system import System

_TOP_KEYS = {"name", "system", "barriers", "mpc", "simulation", "solver"}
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
}
_BARRIER_KEYS = {
    "circle": {"center", "radius", "position"},
    "ellipse": {"center", "semi_axes", "angle", "position"},
    "halfspace": {"normal", "offset", "position"},
    "expression": {"h"},
}
_COMMON_BARRIER_KEYS = {"type", "name", "linearization", "relative_degree"}


@dataclass(frozen=True)
class Spec:
    """A resolved spec: what :class:`IterativeMPC` and :func:`simulate` need.

    ``initial_state: (n,)``; ``steps`` time steps of closed loop; ``solver`` a plugin name.
    """

    name: str
    model: Model
    mpc: MPCConfig
    initial_state: np.ndarray
    steps: int
    solver: str
    source: str

    def with_mpc(self, **changes: Any) -> Spec:
        """A copy with MPC fields changed (validated again)."""
        return replace(self, mpc=self.mpc.with_(**changes))

    def with_solver(self, solver: str) -> Spec:
        """A copy that uses another solver plugin."""
        return replace(self, solver=solver)

    def resolved(self) -> dict[str, Any]:
        """The resolved configuration as plain JSON-ready data."""
        cfg = self.mpc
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
            "initial_state": self.initial_state.tolist(),
            "steps": self.steps,
            "solver": self.solver,
        }


def builtin_specs() -> list[str]:
    """Names of the specs shipped with the package."""
    folder = resources.files("impc_framework") / "specs"
    return sorted(p.name.rsplit(".", 1)[0] for p in folder.iterdir() if p.name.endswith(".yaml"))


def read_spec(source: str | Path | Mapping[str, Any]) -> tuple[dict[str, Any], str]:
    """The raw document of a spec (a path, a built-in name or a mapping) and where it came from.

    Raises :class:`SpecError` for a missing file or malformed YAML/TOML; nothing is validated
    beyond that (see :func:`load_spec`).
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
    if not path.is_file():
        raise SpecError("spec", str(source), "no such file")
    text = path.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else yaml.safe_load(text)
    except (yaml.YAMLError, tomllib.TOMLDecodeError) as exc:
        detail = str(exc).replace("\n", " ")
        raise SpecError(
            "spec", str(path), f"malformed {path.suffix[1:].upper()}: {detail}"
        ) from exc
    if not isinstance(data, dict):
        raise SpecError("spec", str(path), "must be a mapping of keys (name, system, barriers, …)")
    return data, str(path)


def _check_keys(data: Any, allowed: set[str], field: str, required: Sequence[str] = ()) -> dict:
    if not isinstance(data, Mapping):
        raise SpecError(field, data, "must be a mapping")
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise SpecError(field, unknown, f"unknown keys; allowed: {', '.join(sorted(allowed))}")
    missing = [k for k in required if k not in data]
    if missing:
        raise SpecError(field, sorted(data), f"missing required keys {missing}")
    return dict(data)


def _names(values: Any, field: str) -> list[str]:
    if not isinstance(values, list) or not values or not all(isinstance(v, str) for v in values):
        raise SpecError(field, values, "must be a non-empty list of names")
    for v in values:
        if not v.isidentifier():
            raise SpecError(field, v, "names must be identifiers")
    if len(set(values)) != len(values):
        raise SpecError(field, values, "names must be unique")
    return values


def _number(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SpecError(field, value, "must be a number")
    return float(value)


def _vector(value: Any, size: int, field: str) -> np.ndarray:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return np.full(size, float(value))
    if not isinstance(value, list) or len(value) != size:
        raise SpecError(field, value, f"must be a list of {size} numbers")
    return np.array([_number(v, f"{field}[{i}]") for i, v in enumerate(value)])


def _system(data: Any) -> tuple[System, dict[str, Any]]:
    d = _check_keys(data, _SYSTEM_KEYS, "system", ["states", "inputs", "dynamics"])
    states = _names(d["states"], "system.states")
    inputs = _names(d["inputs"], "system.inputs")
    constants = d.get("constants") or {}
    if not isinstance(constants, Mapping):
        raise SpecError("system.constants", constants, "must be a mapping of name: number")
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
        b = _check_keys(d.get(key) or {}, {"lower", "upper"}, f"system.{key}")
        bounds.append(
            tuple(
                None if b.get(s) is None else _vector(b[s], size, f"system.{key}.{s}")
                for s in ("lower", "upper")
            )
        )
    return System.build(
        states,
        inputs,
        exprs,
        symbols=symbols,
        dt=d.get("dt", 0.1),
        integrator=d.get("integrator", "euler"),
        state_bounds=bounds[0],
        input_bounds=bounds[1],
    ), names


def _barrier(system: System, names: Mapping[str, Any], data: Any, index: int) -> Barrier:
    if not isinstance(data, Mapping) or "type" not in data:
        raise SpecError(f"barriers[{index}]", data, "must be a mapping with a 'type'")
    kind = data["type"]
    if kind not in _BARRIER_KEYS:
        raise SpecError(
            f"barriers[{index}].type", kind, f"must be one of {', '.join(_BARRIER_KEYS)}"
        )
    name = str(data.get("name", f"{kind}{index}"))
    field = f"barriers[{index}]"
    d = _check_keys(
        data,
        _BARRIER_KEYS[kind] | _COMMON_BARRIER_KEYS,
        field,
        sorted(_BARRIER_KEYS[kind] - {"angle"}),
    )
    lin = d.get("linearization", "taylor" if kind == "expression" else "tangent")
    if kind == "circle":
        return Circle(
            system,
            d["center"],
            d["radius"],
            _names(d["position"], f"{field}.position"),
            name=name,
            linearization=lin,
        )
    if kind == "ellipse":
        return Ellipse(
            system,
            d["center"],
            d["semi_axes"],
            _names(d["position"], f"{field}.position"),
            angle=d.get("angle", 0.0),
            name=name,
            linearization=lin,
        )
    if kind == "halfspace":
        return Halfspace(
            system,
            d["normal"],
            _number(d["offset"], f"{field}.offset"),
            _names(d["position"], f"{field}.position"),
            name=name,
            linearization=lin,
        )
    state_names = {k: v for k, v in names.items() if k not in system.inputs}
    h = parse_expression(d["h"], state_names, field=f"{field}.h")
    return Barrier(system, h, name=name, linearization=lin)


def _mpc(data: Any, system: System, model: Model, overrides: Mapping[str, Any]) -> MPCConfig:
    d = _check_keys(data or {}, _MPC_KEYS, "mpc")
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
    target = _vector(d.get("target", [0.0] * n), n, "mpc.target")
    input_ref = _vector(d.get("input_ref", [0.0] * q), q, "mpc.input_ref")
    conv = _check_keys(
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
    return MPCConfig(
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
    )


def _globalization(value: Any) -> GlobalizationConfig:
    """``mpc.globalization``: a method name or a mapping of :class:`GlobalizationConfig` keys."""
    if value is None:
        return GlobalizationConfig()
    if isinstance(value, str):
        return GlobalizationConfig(method=value)
    allowed = set(GlobalizationConfig.__dataclass_fields__)
    return GlobalizationConfig(**_check_keys(value, allowed, "mpc.globalization"))


def _elastic(value: Any) -> ElasticConfig | str | None:
    """``mpc.elastic``: ``auto``, ``true``/``false``/``null`` or a mapping ``{weight: …}``."""
    if value is None or value is False:
        return None
    if value is True:
        return ElasticConfig()
    if value == "auto" or isinstance(value, ElasticConfig):
        return value
    return ElasticConfig(**_check_keys(value, {"weight"}, "mpc.elastic"))


def load_spec(
    source: str | Path | Mapping[str, Any],
    *,
    horizon: int | None = None,
    mcbf: int | None = None,
    gamma: float | Sequence[float] | None = None,
    solver: str | None = None,
    **mpc_overrides: Any,
) -> Spec:
    """Load a spec from a .yaml/.yml/.toml path, a built-in name (``unicycle``) or a mapping.

    Keyword arguments override the ``mpc`` section (``horizon``, ``mcbf``, ``gamma``, and any
    other ``mpc`` key such as ``convergence``) and the solver.

    Raises
    ------
    SpecError
        Naming the field and the value, for anything malformed or inconsistent.
    """
    data, origin = read_spec(source)
    d = _check_keys(data, _TOP_KEYS, "spec", ["system"])
    system, names = _system(d["system"])
    raw_barriers = d.get("barriers") or []
    if not isinstance(raw_barriers, list):
        raise SpecError("barriers", raw_barriers, "must be a list")
    barriers = [_barrier(system, names, b, i) for i, b in enumerate(raw_barriers)]
    declared = [b.get("relative_degree") for b in raw_barriers]
    model = Model(system, barriers, declared_degrees=declared, name=str(d.get("name", "model")))
    overrides = {"horizon": horizon, "mcbf": mcbf, "gamma": gamma, **mpc_overrides}
    mpc = _mpc(d.get("mpc"), system, model, overrides)
    sim = _check_keys(d.get("simulation") or {}, {"initial_state", "steps"}, "simulation")
    x0 = _vector(sim.get("initial_state", [0.0] * system.n), system.n, "simulation.initial_state")
    h0 = model.barrier_values(x0)[0]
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
    chosen = solver or d.get("solver", "osqp")
    if not isinstance(chosen, str):
        raise SpecError("solver", chosen, "must be a solver name")
    return Spec(model.name, model, mpc, x0, steps, chosen, origin)
