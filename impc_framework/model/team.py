"""Many robots from Python: :func:`agents` builds the spec an ``agents`` block stands for."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from impc_framework.model.spec import Spec, load_spec, read_spec


def agents(
    robot: str | Path | Mapping[str, Any],
    *,
    separation: float,
    members: Sequence[tuple[Sequence[float], Sequence[float]] | Mapping[str, Any]] | None = None,
    antipodal: Mapping[str, Any] | None = None,
    position: Sequence[str] | None = None,
    barriers: Sequence[Mapping[str, Any]] | None = None,
    steps: int | None = None,
    name: str | None = None,
    **load_options: Any,
) -> Spec:
    """A spec of several copies of one robot that keep ``2 · separation`` apart.

    Parameters
    ----------
    robot : str, pathlib.Path or Mapping[str, Any]
        The one-robot spec (a built-in name such as ``unicycle``, a file or a mapping): its
        ``system``, obstacles (``barriers``, one copy per agent), ``mpc`` (per agent) and the
        templates of the states the generator does not set (``simulation.initial_state``,
        ``mpc.target``).
    separation : float
        The radius ``r`` (m) of the disc around each agent: ``‖p_i − p_j‖ ≥ 2r`` per pair.
    members : sequence of (initial_state, target) pairs or mappings, optional
        ``(initial_state, target)`` per agent, each ``(n,)``, or mappings with those keys.
    antipodal : Mapping[str, Any], optional
        Instead of ``members``: ``{count, radius, center?, perturbation?, seed?, heading?}``,
        agents on a circle swapping to the opposite point (see ``docs/agents.md``).
    position : sequence of str, optional
        The states of an agent's position (default: its first two states).
    barriers : sequence of Mapping[str, Any], optional
        Obstacles replacing the robot's (``[]`` drops them).
    steps : int, optional
        Closed-loop steps (default: the robot's ``simulation.steps``).
    name : str, optional
        The spec's name (default: ``<count>_agents``).
    **load_options : Any
        Passed to :func:`load_spec` (``horizon``, ``mcbf``, ``gamma``, ``solver``, …).

    Returns
    -------
    Spec
        The loaded multi-agent spec: the agents' states stacked into one system.

    Raises
    ------
    SpecError
        As the ``agents`` block would, naming the field.
    """
    document, _ = read_spec(robot)
    document = dict(document)
    block: dict[str, Any] = {
        "separation": {
            "radius": separation,
            **({"position": list(position)} if position is not None else {}),
        }
    }
    if members is not None:
        block["members"] = [
            dict(m)
            if isinstance(m, Mapping)
            else {"initial_state": [float(v) for v in m[0]], "target": [float(v) for v in m[1]]}
            for m in members
        ]
    if antipodal is not None:
        block["antipodal"] = dict(antipodal)
    document["agents"] = block
    if barriers is not None:
        document["barriers"] = [dict(b) for b in barriers]
    if steps is not None:
        document["simulation"] = {**(document.get("simulation") or {}), "steps": steps}
    document.pop("name", None)
    if name is not None:
        document["name"] = name
    return load_spec(document, **load_options)
