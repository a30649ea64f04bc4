"""Figures of closed loops: the plane of the barriers' positions, obstacles and target."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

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


def plot_trajectories(
    spec: Spec,
    trajectories: Sequence[tuple[str, Trajectory]],
    path: str | Path | None = None,
    *,
    title: str | None = None,
    ax=None,
):
    """Closed-loop paths in the position plane, with obstacles, start and target.

    Returns the matplotlib figure; writes it to ``path`` (PNG, SVG, … by suffix) when given.
    """
    import matplotlib

    if ax is None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    i, j = _plane(spec)
    fig = ax.figure if ax is not None else plt.figure(figsize=(6.4, 4.2))
    ax = ax or fig.add_subplot()
    all_states = np.vstack([t.states for _, t in trajectories])
    extent = float(np.abs(all_states[:, [i, j]]).max()) + 1.0
    for barrier in spec.model.barriers:
        draw_barrier(ax, barrier, (i, j), extent)
    for label, traj in trajectories:
        (line,) = ax.plot(
            traj.states[:, i], traj.states[:, j], marker=".", ms=3, lw=1.2, label=label, zorder=3
        )
        if traj.status != "completed":
            ax.plot(
                traj.states[-1, i],
                traj.states[-1, j],
                "x",
                color=line.get_color(),
                ms=9,
                mew=2,
                zorder=4,
            )
    ax.plot(*trajectories[0][1].states[0, [i, j]], "o", color="k", label="start", zorder=4)
    ax.plot(
        spec.mpc.target[i],
        spec.mpc.target[j],
        "*",
        color="tab:red",
        ms=12,
        label="target",
        zorder=4,
    )
    names = spec.model.system.states
    ax.set_xlabel(f"{names[i]}")
    ax.set_ylabel(f"{names[j]}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=150)
    return fig
