"""Many robots from one: the ``agents`` block of a spec, expanded into an ordinary spec document.

A spec's ``system`` describes one robot; ``agents`` lists several copies of it (``members``, or
a generator such as ``antipodal``) and a ``separation`` between every two of them.
:func:`expand_agents` writes the document a user would write by hand: the stacked system
(agent ``i``'s states and inputs renamed ``x_i``, ``u_i``), one barrier per pair

    h_ij = ‖p_i − p_j‖² − (2r)²    (a disc of radius r around each agent's position p)

the spec's barriers (obstacles) once per agent, the weights block-diagonal, the targets and
initial states stacked. The layers below see a spec like any other; only :class:`AgentLayout`
(``Spec.agents``) remembers where each agent lives, for plots, summaries and the JSON record.
Names are renamed token by token, after the whitelist parser accepted every expression
(docs/choices.md, "Renaming agents' names").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from impc_framework import validate
from impc_framework.config import weight_matrix
from impc_framework.errors import SpecError
from impc_framework.model.documents import check_keys
from impc_framework.model.expressions import parse_expression, rename_names

_AGENTS_KEYS = {"model", "separation", "members", "antipodal"}
_SEPARATION_KEYS = {"radius", "position"}
_MEMBER_KEYS = {"initial_state", "target"}
_ANTIPODAL_KEYS = {"count", "radius", "center", "perturbation", "seed", "heading"}

ANTIPODAL_PERTURBATION = 0.05
"""Default size (m) of the antipodal generator's seeded perturbation of every start and target.

On an exact circle every straight path crosses every other at the centre, and the symmetric
problem has a symmetric stationary point (all agents waiting in a ring): the iteration starts
there and stays. Each position is moved by a seeded random offset of at most this length.
"""


@dataclass(frozen=True)
class AgentLayout:
    """Where each agent lives in the stacked spec.

    Agents are numbered from 1 in names, from 0 here.

    Parameters
    ----------
    count : int
        The number of agents.
    states : tuple of slice
        ``states[i]``: agent ``i``'s slice of the stacked state.
    inputs : tuple of slice
        ``inputs[i]``: agent ``i``'s slice of the stacked input.
    position : tuple of tuple of int
        ``position[i]``: the indices of agent ``i``'s position in the stacked state.
    radius : float
        The radius ``r`` (m) of the disc around each agent; two positions stay
        :attr:`separation` ``= 2r`` apart.
    pairs : tuple of (int, int)
        The agent pairs ``(i, j)``, ``i < j``, in the order of their barriers.
    pair_barriers : tuple of str
        The names of the pairs' separation barriers (``separation_1_2``, …).
    distance : tuple of tuple of int
        ``distance[i]``: agent ``i``'s indices of ``mpc.distance_states`` in the stacked
        state.
    """

    count: int
    states: tuple[slice, ...]
    inputs: tuple[slice, ...]
    position: tuple[tuple[int, ...], ...]
    radius: float
    pairs: tuple[tuple[int, int], ...]
    pair_barriers: tuple[str, ...]
    distance: tuple[tuple[int, ...], ...]

    @property
    def separation(self) -> float:
        """The least allowed distance between two agents' positions: ``2r``."""
        return 2.0 * self.radius

    def positions(self, X: np.ndarray) -> np.ndarray:
        """Every agent's position ``(K, count, dim)`` at stacked states ``X: (K, n)``.

        Parameters
        ----------
        X : (K, n) ndarray
            Stacked states (one ``(n,)`` state is ``K = 1``).

        Returns
        -------
        (K, count, dim) ndarray
            The positions, ``dim`` coordinates each.
        """
        X = np.atleast_2d(X)
        return np.stack([X[:, list(p)] for p in self.position], axis=1)

    def pairwise_distances(self, X: np.ndarray) -> np.ndarray:
        """``‖p_i − p_j‖`` of every pair ``(K, pairs)`` at stacked states ``X: (K, n)``.

        Parameters
        ----------
        X : (K, n) ndarray
            Stacked states (one ``(n,)`` state is ``K = 1``).

        Returns
        -------
        (K, len(pairs)) ndarray
            The distances, in the order of :attr:`pairs`.
        """
        P = self.positions(X)
        i, j = np.array(self.pairs, dtype=int).reshape(-1, 2).T
        return np.linalg.norm(P[:, i] - P[:, j], axis=2)

    def min_pairwise_distance(self, X: np.ndarray) -> float:
        """The smallest distance between two agents over the states ``X: (K, n)``.

        Parameters
        ----------
        X : (K, n) ndarray
            Stacked states.

        Returns
        -------
        float
            The smallest pairwise distance; ``inf`` for a single agent.
        """
        D = self.pairwise_distances(X)
        return float(D.min()) if D.size else math.inf

    def final_distances(self, x: np.ndarray, target: np.ndarray) -> tuple[float, ...]:
        """Each agent's distance to its target over its ``mpc.distance_states``.

        Parameters
        ----------
        x : (n,) ndarray
            A stacked state (the final one).
        target : (n,) ndarray
            The stacked target.

        Returns
        -------
        tuple of float
            ``‖x_d − target_d‖`` per agent, over its :attr:`distance` indices.
        """
        return tuple(
            float(np.linalg.norm(np.asarray(x)[list(d)] - np.asarray(target)[list(d)]))
            for d in self.distance
        )

    def describe(self, states: Sequence[str]) -> dict[str, Any]:
        """JSON-ready: each agent's slice of the state and input and its position's names.

        Parameters
        ----------
        states : sequence of str
            The stacked system's state names.

        Returns
        -------
        dict of str to Any
            ``count``, ``radius``, ``separation``, ``members`` (per agent: ``states`` and
            ``inputs`` as ``[start, stop]``, ``position`` as state names) and
            ``pair_barriers``.
        """
        return {
            "count": self.count,
            "radius": self.radius,
            "separation": self.separation,
            "members": [
                {
                    "states": [self.states[a].start, self.states[a].stop],
                    "inputs": [self.inputs[a].start, self.inputs[a].stop],
                    "position": [states[k] for k in self.position[a]],
                }
                for a in range(self.count)
            ],
            "pair_barriers": list(self.pair_barriers),
        }


def agent_name(name: str, agent: int) -> str:
    """Agent ``agent``'s (from 1) copy of a state, input or barrier name: ``x`` → ``x_2``.

    The suffix after the last underscore is the agent, so two different names never meet.

    Parameters
    ----------
    name : str
        The one-robot name.
    agent : int
        The agent's number, from 1.

    Returns
    -------
    str
        ``f"{name}_{agent}"``.
    """
    return f"{name}_{agent}"


def _robot(
    document: dict[str, Any], block: Mapping[str, Any], origin: str, read: Callable
) -> dict[str, Any]:
    """The one-robot document: the spec itself, or ``agents.model`` (a built-in spec or a file
    beside the spec) under the keys the spec leaves out."""
    if "model" not in block:
        if "system" not in document:
            raise SpecError("spec", sorted(document), "needs a 'system' (or agents.model)")
        return document
    name = block["model"]
    if not isinstance(name, str):
        raise SpecError("agents.model", name, "must be a built-in spec name or a spec file")
    source: str | Path = name
    if Path(name).suffix.lower() in {".yaml", ".yml", ".toml"} and origin != "<mapping>":
        source = Path(origin).parent / name
    try:
        base, _ = read(source)
    except SpecError as exc:
        raise SpecError("agents.model", name, str(exc)) from None
    if "system" not in base:
        raise SpecError("agents.model", name, "has no 'system'")
    return {**base, **document}


def _names(values: Any, field: str) -> list[str]:
    if not isinstance(values, list) or not all(isinstance(v, str) for v in values):
        raise SpecError(field, values, "must be a list of names")
    return list(values)


def _members(
    block: Mapping[str, Any], states: list[str], x0: np.ndarray, target: np.ndarray, pos: list[int]
) -> tuple[list[np.ndarray], list[np.ndarray], Callable[[int, str], str]]:
    """Initial states and targets ``(n,)`` of every member, and the field that names member
    ``b``'s ``key`` in an error."""
    n = len(states)
    if ("members" in block) == ("antipodal" in block):
        raise SpecError("agents", sorted(block), "needs exactly one of 'members' or 'antipodal'")
    if "members" in block:
        members = block["members"]
        if not isinstance(members, list) or not members:
            raise SpecError("agents.members", members, "must be a non-empty list of agents")
        starts, ends = [], []
        for a, member in enumerate(members):
            field = f"agents.members[{a}]"
            m = check_keys(member, _MEMBER_KEYS, field, sorted(_MEMBER_KEYS))
            for key, v in (("initial_state", m["initial_state"]), ("target", m["target"])):
                if not isinstance(v, list):
                    raise SpecError(f"{field}.{key}", v, f"must be a list of {n} numbers")
            starts.append(validate.vector(m["initial_state"], n, f"{field}.initial_state"))
            ends.append(validate.vector(m["target"], n, f"{field}.target"))
        return starts, ends, lambda b, key: f"agents.members[{b}].{key}"
    g = check_keys(block["antipodal"], _ANTIPODAL_KEYS, "agents.antipodal", ["count", "radius"])
    count = validate.integer(g["count"], "agents.antipodal.count", minimum=1)
    radius = validate.number(g["radius"], "agents.antipodal.radius", positive=True)
    center = validate.vector(g.get("center", [0.0, 0.0]), 2, "agents.antipodal.center")
    size = validate.number(
        g.get("perturbation", ANTIPODAL_PERTURBATION), "agents.antipodal.perturbation"
    )
    if size < 0:
        raise SpecError("agents.antipodal.perturbation", size, "must be ≥ 0")
    seed = validate.integer(g.get("seed", 0), "agents.antipodal.seed", minimum=0)
    if len(pos) != 2:
        raise SpecError("agents.separation.position", pos, "the antipodal generator needs 2")
    heading = g.get("heading")
    if heading is not None and heading not in states:
        raise SpecError("agents.antipodal.heading", heading, f"must be a state of {states}")
    rng = np.random.default_rng(seed)
    angles = 2 * np.pi * np.arange(count) / count
    # Offsets uniform in a disc of radius `size`, drawn for all starts, then all targets.
    r = size * np.sqrt(rng.uniform(size=(2, count)))
    phi = rng.uniform(0.0, 2 * np.pi, size=(2, count))
    offsets = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=-1) * radius
    starts, ends = [], []
    for a in range(count):
        x, xr = x0.copy(), target.copy()
        x[pos] = center + ring[a] + offsets[0, a]
        xr[pos] = center - ring[a] + offsets[1, a]
        if heading is not None:
            way = xr[pos] - x[pos]
            x[states.index(heading)] = xr[states.index(heading)] = math.atan2(way[1], way[0])
        starts.append(x)
        ends.append(xr)
    # Too close on the ring (or the perturbation): the radius is too small for the count.
    return starts, ends, lambda b, key: "agents.antipodal.radius"


def _check_separation(
    points: list[np.ndarray],
    pos: list[int],
    separation: float,
    field: Callable[[int, str], str],
    key: str,
) -> None:
    """Every two positions at least ``separation`` apart, else name the closer pair."""
    for a, b in combinations(range(len(points)), 2):
        gap = float(np.linalg.norm(points[a][pos] - points[b][pos]))
        if gap < separation:
            raise SpecError(
                field(b, key),
                points[b].tolist(),
                f"is {gap:.4g} from agent {a + 1}'s; the separation needs ≥ {separation:g} "
                "(2 × agents.separation.radius)",
            )


def _weights(value: Any, n: int, count: int, field: str) -> Any:
    """A one-agent weight for ``count`` agents: a scalar stays, a diagonal is tiled, a matrix
    becomes block-diagonal."""
    if isinstance(value, list) and value and all(isinstance(v, list) for v in value):
        return np.kron(np.eye(count), weight_matrix(value, n, field)).tolist()
    if isinstance(value, list):
        weight_matrix(value, n, field)
        return value * count
    return value


def expand_agents(
    document: Mapping[str, Any], origin: str, read: Callable
) -> tuple[dict[str, Any], AgentLayout]:
    """The ordinary spec document an ``agents`` block stands for, and where each agent lives.

    Parameters
    ----------
    document : Mapping[str, Any]
        A spec document with an ``agents`` block; its ``system``, ``barriers``, ``mpc``
        (``target``, weights, ``distance_states``) and ``simulation.initial_state`` are one
        robot's.
    origin : str
        Where the document came from (a path resolves ``agents.model`` files beside it).
    read : callable
        Reads a spec source into ``(document, origin)`` (:func:`read_spec`).

    Returns
    -------
    tuple of (dict of str to Any, AgentLayout)
        The stacked document (named ``<count>_agents`` unless it has a name) and the layout
        of the agents in it.

    Raises
    ------
    SpecError
        Naming the field: no agents, a state of the wrong length, two targets or initial
        states closer than the separation, an unknown ``agents.model``, a stacked name that
        clashes with a constant or parameter.
    """
    block = check_keys(document["agents"], _AGENTS_KEYS, "agents", ["separation"])
    doc = _robot({k: v for k, v in document.items() if k != "agents"}, block, origin, read)
    system = doc["system"]
    if not isinstance(system, Mapping):
        raise SpecError("system", system, "must be a mapping")
    states = _names(system.get("states"), "system.states")
    inputs = _names(system.get("inputs"), "system.inputs")
    n, q = len(states), len(inputs)
    constants = system.get("constants") or {}
    constants = constants if isinstance(constants, Mapping) else {}
    # Every one-robot expression through the whitelist first, with the one-robot names (the
    # constants as symbols: their values are checked when the stacked spec is loaded).
    names = {s: ca.SX.sym(str(s)) for s in [*states, *inputs, *constants]}
    dynamics = system.get("dynamics")
    if not isinstance(dynamics, Mapping) or set(dynamics) != set(states):
        raise SpecError(
            "system.dynamics", dynamics, f"must map every state of {states} to an expression"
        )
    for key, text in dynamics.items():
        parse_expression(text, names, field=f"system.dynamics.{key}")

    sep = check_keys(block["separation"], _SEPARATION_KEYS, "agents.separation", ["radius"])
    radius = validate.number(sep["radius"], "agents.separation.radius", positive=True)
    position = _names(sep.get("position", states[:2]), "agents.separation.position")
    unknown = [p for p in position if p not in states]
    if unknown or not position:
        raise SpecError("agents.separation.position", position, f"must name states of {states}")
    pos = [states.index(p) for p in position]

    mpc = dict(doc.get("mpc") or {})
    sim = dict(doc.get("simulation") or {})
    x0 = validate.vector(sim.get("initial_state", [0.0] * n), n, "simulation.initial_state")
    target = validate.vector(mpc.get("target", [0.0] * n), n, "mpc.target")
    starts, ends, field = _members(block, states, x0, target, pos)
    count = len(starts)
    _check_separation(starts, pos, 2 * radius, field, "initial_state")
    _check_separation(ends, pos, 2 * radius, field, "target")

    renames = [{s: agent_name(s, a) for s in [*states, *inputs]} for a in range(1, count + 1)]
    parameters = doc.get("parameters")
    taken = {*constants, *(parameters if isinstance(parameters, Mapping) else {})}
    clash = sorted(taken & {v for r in renames for v in r.values()})
    if clash:
        raise SpecError("agents", clash, "stacked names clash with constants or parameters")

    stacked = dict(system)
    stacked["states"] = [r[s] for r in renames for s in states]
    stacked["inputs"] = [r[u] for r in renames for u in inputs]
    stacked["dynamics"] = {r[k]: rename_names(v, r) for r in renames for k, v in dynamics.items()}
    for key, size in (("state_bounds", n), ("input_bounds", q)):
        bounds = system.get(key)
        if isinstance(bounds, Mapping):
            stacked[key] = {
                side: (value * count if isinstance(value, list) and len(value) == size else value)
                for side, value in bounds.items()
            }

    barriers = []
    raw = doc.get("barriers") or []
    if not isinstance(raw, list):
        raise SpecError("barriers", raw, "must be a list")
    for a, r in enumerate(renames, start=1):
        for index, b in enumerate(raw):
            if not isinstance(b, Mapping) or "type" not in b:
                raise SpecError(f"barriers[{index}]", b, "must be a mapping with a 'type'")
            copy = dict(b)
            copy["name"] = agent_name(str(b.get("name", f"{b['type']}{index}")), a)
            if "position" in b:
                copy["position"] = [r.get(p, p) for p in _names(b["position"], "position")]
            if "h" in b:
                parse_expression(b["h"], names, field=f"barriers[{index}].h")
                copy["h"] = rename_names(b["h"], r)
            barriers.append(copy)
    pairs = tuple(combinations(range(count), 2))
    pair_names = tuple(f"separation_{a + 1}_{b + 1}" for a, b in pairs)
    for (a, b), label in zip(pairs, pair_names, strict=True):
        terms = " + ".join(f"({renames[a][p]} - {renames[b][p]})^2" for p in position)
        barriers.append(
            {
                "type": "expression",
                "name": label,
                "h": f"{terms} - {(2 * radius) ** 2!r}",
                "linearization": "taylor",
            }
        )

    mpc["target"] = np.concatenate(ends).tolist()
    for key, size in (("input_ref", q),):
        if isinstance(mpc.get(key), list) and len(mpc[key]) == size:
            mpc[key] = mpc[key] * count
    for key in ("Q", "R", "P"):
        if key in mpc:
            mpc[key] = _weights(mpc[key], q if key == "R" else n, count, f"mpc.{key}")
    distance = _names(mpc.get("distance_states", states), "mpc.distance_states")
    missing = [s for s in distance if s not in states]
    if missing:
        raise SpecError("mpc.distance_states", missing, f"must name states of {states}")
    mpc["distance_states"] = [r[s] for r in renames for s in distance]
    sim["initial_state"] = np.concatenate(starts).tolist()

    out = {k: v for k, v in doc.items() if k not in {"system", "barriers", "mpc", "simulation"}}
    out.update(system=stacked, barriers=barriers, mpc=mpc, simulation=sim)
    out.setdefault("name", f"{count}_agents")
    per = [slice(a * n, (a + 1) * n) for a in range(count)]
    layout = AgentLayout(
        count=count,
        states=tuple(per),
        inputs=tuple(slice(a * q, (a + 1) * q) for a in range(count)),
        position=tuple(tuple(a * n + k for k in pos) for a in range(count)),
        radius=radius,
        pairs=pairs,
        pair_barriers=pair_names,
        distance=tuple(tuple(a * n + states.index(s) for s in distance) for a in range(count)),
    )
    return out, layout
