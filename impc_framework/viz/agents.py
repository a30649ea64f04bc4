"""Several agents in one plane: each agent's path, prediction and separation disc, its own legend.

:func:`~impc_framework.viz.figures.draw_closed_loops` and
:func:`~impc_framework.viz.animation.animate_closed_loop` hand a spec with ``agents`` to this
module. The stacked state's pairwise barriers have no single curve in any plane of the stacked
state, so each agent is drawn with a disc of the separation radius instead (two discs that
touch are two agents exactly ``2r`` apart). Obstacles are drawn once (agent 1's copy: every
agent's is the same set).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from impc_framework.closedloop.loop import Trajectory
from impc_framework.model.spec import Spec
from impc_framework.viz.plane import draw_barrier, view_box


def agent_colors(count: int) -> list[Any]:
    """One colour per agent (``tab10`` up to 10 agents, ``tab20`` up to 20, then ``hsv``).

    Parameters
    ----------
    count : int
        Number of agents.

    Returns
    -------
    list of tuple
        ``count`` RGBA colours, agent 1's first.
    """
    from matplotlib import colormaps

    name = "tab10" if count <= 10 else "tab20" if count <= 20 else "hsv"
    cmap = colormaps[name]
    return [cmap(a if name != "hsv" else a / count) for a in range(count)]


def _obstacles(spec: Spec) -> list:
    """Agent 1's copy of every obstacle (the expansion names them ``<name>_1``)."""
    pairs = set(spec.agents.pair_barriers)
    return [b for b in spec.model.barriers if b.name not in pairs and b.name.endswith("_1")]


def draw_agents(
    ax,
    spec: Spec,
    runs: Sequence[tuple[str, Trajectory] | tuple[str, Trajectory, Mapping[str, Any]]],
    *,
    unit: str | None = None,
    predictions: Sequence[int] = (),
):
    """Draw every agent of the first run on ``ax``: path, start, target, separation disc.

    Each agent has its own colour: its path, start (diamond), target (star), a disc of the
    separation radius at its last position and its predicted horizon at the steps in
    ``predictions``. Obstacles are drawn once (agent 1's copy); later runs' paths are thin
    and dotted (grey unless their style says otherwise). The axes are labelled with the
    states' names without their ``_<agent>`` suffix, limited to the view box (grown by the
    separation radius) and of equal aspect.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes drawn on.
    spec : Spec
        A spec with ``agents`` (``spec.agents`` is not ``None``).
    runs : sequence of (str, Trajectory) or (str, Trajectory, dict)
        ``(label, trajectory)`` or ``(label, trajectory, matplotlib line style)``; the first
        is drawn agent by agent (only its ``alpha`` is taken from its style), the others as
        paths. A trajectory's ``states`` are ``(T+1, n)`` of the stacked state.
    unit : str, optional
        Unit appended to the axis labels (``"m"``).
    predictions : sequence of int
        Time steps of the first run whose predicted horizon ``X: (N+1, n)`` is drawn;
        steps out of range or with a non-finite ``X`` are skipped.

    Returns
    -------
    tuple of float
        The view box ``(x_min, x_max, y_min, y_max)`` the axes are limited to.
    """
    from matplotlib import patches

    team = spec.agents
    first = runs[0][1]
    shown = [
        t
        for t in predictions
        if 0 <= t < len(first.results) and np.isfinite(first.results[t].X).all()
    ]
    paths = [team.positions(run[1].states) for run in runs]
    points = [p.reshape(-1, p.shape[-1])[:, :2] for p in paths]
    points += [team.positions(spec.initial_state)[0], team.positions(spec.mpc.target)[0]]
    points += [team.positions(first.results[t].X).reshape(-1, 2) for t in shown]
    box = view_box(np.vstack(points))
    lo = np.array([box[0], box[2]]) - team.radius
    hi = np.array([box[1], box[3]]) + team.radius
    box = (lo[0], hi[0], lo[1], hi[1])
    plane = team.position[0][:2]
    for barrier in _obstacles(spec):
        draw_barrier(ax, barrier, plane, box, spec)
    colors = agent_colors(team.count)
    start = team.positions(spec.initial_state)[0]
    target = team.positions(spec.mpc.target)[0]
    path = paths[0]
    # The first run's own style may fade it (an animation's background); colours stay per agent.
    alpha = runs[0][2].get("alpha", 1.0) if len(runs[0]) > 2 else 1.0
    for a, color in enumerate(colors):
        ax.plot(*path[:, a].T, color=color, lw=1.5, alpha=alpha, zorder=3, label=f"agent {a + 1}")
        ax.plot(*start[a], "D", color=color, ms=5, zorder=4)
        ax.plot(*target[a], "*", color=color, ms=10, mec="k", mew=0.4, zorder=4)
        ax.add_patch(
            patches.Circle(path[-1, a], team.radius, fc=color, ec="k", alpha=0.35, zorder=2)
        )
        for n, t in enumerate(shown):
            plan = team.positions(first.results[t].X)[:, a]
            ax.plot(
                *plan.T,
                ls="--",
                lw=0.8,
                color=color,
                marker=".",
                ms=2,
                zorder=4,
                gid="prediction",
                label=f"predicted horizon at t = {', '.join(map(str, shown))}"
                if n == 0 and a == 0
                else None,
            )
    for label, traj, *style in runs[1:]:
        line_style = {"lw": 0.8, "ls": ":", "color": "0.3", **(style[0] if style else {})}
        P = team.positions(traj.states)
        for a in range(team.count):
            ax.plot(*P[:, a].T, zorder=3, label=label if a == 0 else None, **line_style)
    ax.plot([], [], "D", color="0.4", ms=5, label="start")
    ax.plot([], [], "*", color="0.4", ms=10, label="target")
    ax.add_patch(
        patches.Circle(
            (0, 0), 0, fc="0.6", ec="k", alpha=0.35, label=f"separation disc r = {team.radius:g}"
        )
    )
    names = spec.model.system.states
    suffix = f" ({unit})" if unit else ""
    ax.set_xlabel(f"{names[plane[0]].rsplit('_', 1)[0]}{suffix}")
    ax.set_ylabel(f"{names[plane[1]].rsplit('_', 1)[0]}{suffix}")
    ax.set_xlim(box[0], box[1])
    ax.set_ylim(box[2], box[3])
    ax.set_aspect("equal", adjustable="box")
    return box


def agent_frames(ax, spec: Spec, traj: Trajectory, title) -> Callable[[int], tuple]:
    """Add every agent's animated artists to ``ax`` and return the function that sets frame ``t``.

    Per agent: its path up to ``x_t``, its disc of the separation radius at ``x_t`` and its
    prediction ``X: (N+1, n)`` of step ``t`` (none after the last step or where ``X`` is not
    finite); ``title`` names the time, the step's status and the closest pair's distance.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes drawn on (its static part already drawn by :func:`draw_agents`).
    spec : Spec
        A spec with ``agents``.
    traj : Trajectory
        The closed loop; ``states : (T+1, n)`` of the stacked state.
    title : matplotlib.text.Text
        The text whose content each frame sets.

    Returns
    -------
    callable
        ``frame(t: int) -> tuple`` of the artists it changed (for ``0 <= t <= T``).
    """
    from matplotlib import patches

    team = spec.agents
    P = team.positions(traj.states)
    T, dt = len(traj.results), spec.model.system.dt
    done, discs, plans = [], [], []
    for color in agent_colors(team.count):
        done.append(ax.plot([], [], color=color, lw=2.0, zorder=6)[0])
        plans.append(ax.plot([], [], "--", color=color, lw=1.0, zorder=6)[0])
        discs.append(ax.add_patch(patches.Circle(P[0, 0], team.radius, fc=color, ec="k", zorder=7)))

    def frame(t: int) -> tuple:
        X = traj.results[t].X if t < T else np.empty((0, traj.states.shape[1]))
        plan = team.positions(X) if np.isfinite(X).all() and X.size else None
        for a in range(team.count):
            done[a].set_data(P[: t + 1, a, 0], P[: t + 1, a, 1])
            discs[a].set_center(P[t, a])
            plans[a].set_data(*(plan[:, a].T if plan is not None else ([], [])))
        status = traj.results[t].status.value if t < T else traj.status
        gap = team.min_pairwise_distance(traj.states[t])
        title.set_text(f"{spec.name}: t = {t * dt:.1f} s, {status}, closest pair {gap:.2f} m")
        return (*done, *discs, *plans, title)

    return frame
