"""Figures of closed loops: the plane of the barriers' positions, obstacles and target."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from impc_framework.model.barriers import Barrier, Circle, Ellipse, Halfspace
from impc_framework.model.spec import Spec
from impc_framework.simulate import Trajectory


def _plane(spec: Spec) -> tuple[int, int]:
    """State indices drawn on the axes: the first 2-D barrier position, else states 0 and 1."""
    for barrier in spec.model.barriers:
        if getattr(barrier, "position", None) and len(barrier.index) == 2:
            return int(barrier.index[0]), int(barrier.index[1])
    return 0, 1


def draw_barrier(ax, barrier: Barrier, plane: tuple[int, int], extent: float) -> None:
    """Shade the unsafe region of one barrier on ``ax`` (matplotlib axes)."""
    from matplotlib import patches

    style = {"facecolor": "0.75", "edgecolor": "0.25", "zorder": 1}
    if isinstance(barrier, Circle) and tuple(barrier.index) == plane:
        ax.add_patch(patches.Circle(barrier.center, barrier.radius, **style))
    elif isinstance(barrier, Ellipse) and tuple(barrier.index) == plane:
        ax.add_patch(
            patches.Ellipse(
                barrier.center,
                2 * barrier.semi_axes[0],
                2 * barrier.semi_axes[1],
                angle=np.degrees(barrier.angle),
                **style,
            )
        )
    elif isinstance(barrier, Halfspace) and tuple(barrier.index) == plane:
        nx, ny = barrier.normal
        t = np.linspace(-extent, extent, 2)
        if abs(ny) > abs(nx):
            ax.fill_between(
                t,
                (barrier.offset - nx * t) / ny,
                -np.sign(ny) * extent * 10,
                color="0.85",
                zorder=0,
            )
        else:
            ax.fill_betweenx(
                t,
                (barrier.offset - ny * t) / nx,
                -np.sign(nx) * extent * 10,
                color="0.85",
                zorder=0,
            )


def draw_closed_loops(
    ax,
    spec: Spec,
    runs: Sequence[tuple[str, Trajectory] | tuple[str, Trajectory, Mapping[str, Any]]],
    *,
    unit: str | None = None,
) -> None:
    """Closed-loop paths in the position plane on ``ax``: obstacles, start, target, and a cross
    with its time index where a run stopped on an infeasible or failed step.

    ``runs``: ``(label, Trajectory)`` or ``(label, Trajectory, matplotlib line style)``;
    ``unit`` labels the axes (``"m"``).
    """
    i, j = _plane(spec)
    states = np.vstack([run[1].states for run in runs] + [spec.initial_state[None, :]])
    extent = float(np.abs(states[:, [i, j]]).max()) + 1.0
    for barrier in spec.model.barriers:
        draw_barrier(ax, barrier, (i, j), extent)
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
    ax.plot(*spec.initial_state[[i, j]], "D", color="tab:blue", ms=7, zorder=4, label="start")
    ax.plot(*spec.mpc.target[[i, j]], "D", color="tab:red", ms=7, zorder=4, label="target")
    names = spec.model.system.states
    suffix = f" ({unit})" if unit else ""
    ax.set_xlabel(f"{names[i]}{suffix}")
    ax.set_ylabel(f"{names[j]}{suffix}")
    ax.set_aspect("equal", adjustable="datalim")


def plot_trajectories(
    spec: Spec,
    trajectories: Sequence[tuple[str, Trajectory]],
    path: str | Path | None = None,
    *,
    title: str | None = None,
):
    """A figure of :func:`draw_closed_loops`; written to ``path`` (PNG, SVG, … by suffix).

    Returns the matplotlib figure.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    draw_closed_loops(ax, spec, trajectories)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=150)
    return fig
