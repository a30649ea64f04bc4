"""Figures of closed loops: paths, predictions, start and target over every barrier."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from impc_framework.closedloop.loop import Trajectory
from impc_framework.model.spec import Spec
from impc_framework.viz.agents import draw_agents
from impc_framework.viz.plane import (
    EDGES,
    Box,
    bounded_extent,
    changes_along_a_run,
    draw_barrier,
    draw_changing_barrier,
    overlaps,
    resolve_plane,
    view_box,
)


def draw_closed_loops(
    ax,
    spec: Spec,
    runs: Sequence[tuple[str, Trajectory] | tuple[str, Trajectory, Mapping[str, Any]]],
    *,
    unit: str | None = None,
    predictions: Sequence[int] = (),
    plane: tuple[str, str] | tuple[int, int] | None = None,
    instants: int = 4,
) -> Box:
    """Draw closed-loop paths in the plane of the barriers' positions on ``ax``.

    Drawn: every barrier, start, target (at the first run's end; the reference path too when
    it varies), a cross with its time index where a run did not complete, and the predicted
    horizon ``X: (N+1, n)`` of the first run at the time steps in ``predictions``. The axes
    are limited to :func:`~impc_framework.viz.plane.view_box` of the paths, start, target,
    the predictions drawn and every bounded shape of the plane whose extent meets the box of
    those; every barrier is clipped to that box. A barrier that moves, or depends on
    states off the plane, is drawn at ``instants`` times of the first run (its section through
    the run's other states then). A spec of several agents is drawn agent by agent
    (:func:`~impc_framework.viz.agents.draw_agents`; ``plane`` and ``instants`` unused).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes drawn on; equal aspect, labelled with the two states' names.
    spec : Spec
        The spec the runs were made with.
    runs : sequence of (str, Trajectory) or (str, Trajectory, dict)
        ``(label, trajectory)`` or ``(label, trajectory, matplotlib line style)``; each
        trajectory's ``states`` are ``(T+1, n)``. The first run's times, parameters and
        barrier values place the changing barriers.
    unit : str, optional
        Unit appended to the axis labels (``"m"``).
    predictions : sequence of int
        Time steps of the first run whose predicted horizon is drawn; steps out of range or
        with a non-finite ``X`` are skipped.
    plane : (str, str) or (int, int), optional
        The two states drawn (:func:`~impc_framework.viz.plane.resolve_plane`); default
        :func:`~impc_framework.viz.plane.position_plane`.
    instants : int
        Times at which a changing barrier is drawn, spread around the first run's closest
        approach to it; ``0`` draws none of them, only the legend entry (the animation draws
        them in every frame).

    Returns
    -------
    tuple of float
        The view box ``(x_min, x_max, y_min, y_max)``.

    Raises
    ------
    SpecError
        For a bad ``plane`` (:func:`~impc_framework.viz.plane.resolve_plane`).
    """
    from matplotlib import patches

    if spec.agents is not None:
        return draw_agents(ax, spec, runs, unit=unit, predictions=predictions)

    i, j = resolve_plane(spec, plane)
    first = runs[0][1]
    shown = [
        t
        for t in predictions
        if 0 <= t < len(first.results) and np.isfinite(first.results[t].X).all()
    ]
    points = [run[1].states[:, [i, j]] for run in runs]
    points += [spec.initial_state[None, [i, j]], spec.mpc.target[None, [i, j]]]
    points += [first.results[t].X[:, [i, j]] for t in shown]
    box = view_box(np.vstack(points))
    # A bounded obstacle the path passes is shown whole; unbounded sets stay clipped to the box.
    points += [
        extent
        for b in spec.model.barriers
        if (extent := bounded_extent(b, (i, j))) is not None and overlaps(extent, box)
    ]
    box = view_box(np.vstack(points))
    times = first.times if first.times.size else np.zeros(1)
    params = (
        first.parameters
        if first.parameters.size
        else np.tile(spec.model.world.defaults, (times.size, 1))
    )
    names = spec.model.system.states
    marker = f"{runs[0][0]} at the drawn instants"
    for k, barrier in enumerate(spec.model.barriers):
        # The instants of a moving obstacle are spread around the first run's closest approach.
        h = first.h
        focus = int(np.argmin(h[:, k])) if h.shape[0] == times.size and h.size else None
        states = first.states[: times.size]
        if instants == 0 and changes_along_a_run(barrier, (i, j)):
            drawn = True
        else:
            drawn = draw_changing_barrier(
                ax, barrier, (i, j), box, times, params, states, max(instants, 1), focus, marker
            )
        if drawn:
            off = [names[m] for m in barrier.index if m not in (i, j)]
            section = f", section at the run's {', '.join(off)}" if off else ""
            ax.add_patch(
                patches.Rectangle(
                    (box[0], box[2]),
                    0,
                    0,
                    facecolor="0.75",
                    edgecolor="0.25",
                    label=f"{barrier.name} ({barrier.kind}{section})",
                )
            )
        else:
            draw_barrier(ax, barrier, (i, j), box, spec, EDGES[k % len(EDGES)])
    stops = 0
    for label, traj, *style in runs:
        line_style = {"lw": 1.6, **(style[0] if style else {})}
        (line,) = ax.plot(traj.states[:, i], traj.states[:, j], label=label, zorder=3, **line_style)
        if traj.status != "completed":
            ax.plot(*traj.states[-1, [i, j]], "X", color=line.get_color(), ms=10, mec="k", zorder=5)
            # Runs often stop a step apart at nearly the same point: stack their labels.
            ax.annotate(
                f"t = {len(traj.results) - 1}",
                traj.states[-1, [i, j]],
                textcoords="offset points",
                xytext=(6, 6 + 11 * stops),
                fontsize=8,
                color=line.get_color(),
                bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.8},
                zorder=6,
            )
            stops += 1
    for n, t in enumerate(shown):
        X = first.results[t].X
        ax.plot(
            X[:, i],
            X[:, j],
            ls="--",
            lw=1.0,
            color="tab:purple",
            marker=".",
            ms=3,
            zorder=4,
            gid="prediction",
            label=f"predicted horizon at t = {', '.join(map(str, shown))}" if n == 0 else None,
        )
    ax.plot(*spec.initial_state[[i, j]], "D", color="tab:blue", ms=7, zorder=4, label="start")
    target = spec.target_at(times[-1], params[-1])
    if spec.reference is not None and spec.reference.varies:
        path = spec.reference.evaluate(times, params)[0]
        ax.plot(path[:, i], path[:, j], ":", color="tab:red", lw=1.2, zorder=2, label="reference")
    ax.plot(*target[[i, j]], "*", color="tab:red", ms=12, zorder=4, label="target")
    suffix = f" ({unit})" if unit else ""
    ax.set_xlabel(f"{names[i]}{suffix}")
    ax.set_ylabel(f"{names[j]}{suffix}")
    ax.set_xlim(box[0], box[1])
    ax.set_ylim(box[2], box[3])
    # "box" keeps the limits just set (``datalim`` would widen them past the margin).
    ax.set_aspect("equal", adjustable="box")
    return box


def plot_trajectories(
    spec: Spec,
    trajectories: Sequence[tuple[str, Trajectory]],
    path: str | Path | None = None,
    *,
    title: str | None = None,
    predictions: Sequence[int] | None = None,
    plane: tuple[str, str] | tuple[int, int] | None = None,
):
    """Make a figure of :func:`draw_closed_loops`, written to ``path`` when one is given.

    The figure is 8 inches wide, its height fitted to the view box (3 to 7 inches), with a
    grid and the legend outside the axes on the right.

    Parameters
    ----------
    spec : Spec
        The spec the runs were made with.
    trajectories : sequence of (str, Trajectory)
        ``(label, trajectory)`` pairs (a third item, a matplotlib line style, is passed on);
        ``states : (T+1, n)`` each.
    path : str or Path, optional
        Where to save the figure (150 dpi; PNG, SVG, … by suffix); not saved when ``None``.
    title : str, optional
        Title of the axes.
    predictions : sequence of int, optional
        Time steps of the first run whose predicted horizon is drawn; default four, evenly
        spaced over the first run.
    plane : (str, str) or (int, int), optional
        The two states drawn (:func:`~impc_framework.viz.plane.resolve_plane`).

    Returns
    -------
    matplotlib.figure.Figure
        The figure (not closed).

    Raises
    ------
    SpecError
        For a bad ``plane`` (:func:`~impc_framework.viz.plane.resolve_plane`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if predictions is None:
        T = len(trajectories[0][1].results)
        predictions = sorted({int(t) for t in np.linspace(0, max(T - 1, 0), 4)}) if T else ()
    fig, ax = plt.subplots(figsize=(8.0, 4.6))
    box = draw_closed_loops(ax, spec, trajectories, predictions=predictions, plane=plane)
    # Equal aspect: size the figure to the box so the plot is not a strip in white space.
    ratio = (box[3] - box[2]) / (box[1] - box[0])
    fig.set_size_inches(8.0, float(np.clip(4.6 * ratio + 1.2, 3.0, 7.0)))
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=150, bbox_inches="tight")
    return fig
