"""Figures of closed loops: the plane of the barriers' positions, obstacles and target."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from impc_framework.model.barriers import Barrier, Circle, Ellipse, Halfspace, Polygon, Shape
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


def draw_changing_barrier(
    ax,
    barrier: Barrier,
    plane: tuple[int, int],
    times: np.ndarray,
    params: np.ndarray,
    instants: int = 4,
    positions: np.ndarray | None = None,
    focus: int | None = None,
) -> bool:
    """Draw a polygon, or a circle, ellipse or polygon that moves, on ``ax``.

    A moving obstacle is drawn where it is at ``instants`` times spread over ``times: (T,)``
    (with the run-time parameters ``params: (T, n_p)`` in force then), fainter the earlier,
    each labelled with its time; ``positions: (T, 2)`` (a run's path in the plane) are marked
    at the same instants. With ``focus`` (an index of ``times``, e.g. the closest approach)
    the instants span twice that stretch, centred on it, instead of the whole run.
    Returns ``False`` (and draws nothing) for any other barrier.
    """
    from matplotlib import patches

    moving = isinstance(barrier, Shape) and barrier.geometry_varies
    if not isinstance(barrier, Circle | Ellipse | Polygon) or tuple(barrier.index) != plane:
        return False
    if not moving and not isinstance(barrier, Polygon):
        return False
    last = len(times) - 1 if focus is None else min(2 * focus, len(times) - 1)
    picks = np.unique(np.linspace(0, last, instants if moving else 1).round().astype(int))
    for rank, k in enumerate(picks):
        own = params[k] if barrier.world.size else None
        g = {key: value[0] for key, value in barrier.geometry(times[k : k + 1], own).items()}
        alpha = 0.25 + 0.75 * (rank + 1) / len(picks) if moving else 1.0
        style = {"facecolor": "0.75", "edgecolor": "0.25", "zorder": 1, "alpha": alpha}
        if isinstance(barrier, Circle):
            shape = patches.Circle(g["center"], g["radius"], **style)
        elif isinstance(barrier, Ellipse):
            shape = patches.Ellipse(
                g["center"], *(2 * g["semi_axes"]), angle=np.degrees(g["angle"]), **style
            )
        else:
            shape = patches.Polygon(g["vertices"], closed=True, **style)
        ax.add_patch(shape)
        if moving:
            centre = g["vertices"].mean(axis=0) if isinstance(barrier, Polygon) else g["center"]
            ax.annotate(f"t = {times[k]:g} s", centre, ha="center", fontsize=7, zorder=2)
            if positions is not None:
                ax.plot(*positions[k], "o", color="k", ms=4, alpha=alpha, zorder=4)
    return True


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
    times = runs[0][1].times if runs and runs[0][1].times.size else np.zeros(1)
    params = (
        runs[0][1].parameters
        if runs and runs[0][1].parameters.size
        else np.tile(spec.model.world.defaults, (times.size, 1))
    )
    for b, barrier in enumerate(spec.model.barriers):
        path = runs[0][1].states[:, [i, j]] if runs else None
        # The instants of a moving obstacle are spread around the first run's closest approach.
        h = runs[0][1].h if runs else np.zeros((0, 0))
        focus = int(np.argmin(h[:, b])) if h.shape[0] == times.size and h.size else None
        if not draw_changing_barrier(
            ax, barrier, (i, j), times, params, positions=path, focus=focus
        ):
            draw_barrier(ax, barrier, (i, j), extent)
    for label, traj, *style in runs:
        line_style = {"lw": 1.6, **(style[0] if style else {})}
        (line,) = ax.plot(traj.states[:, i], traj.states[:, j], label=label, zorder=3, **line_style)
        if traj.status != "completed":
            ax.plot(*traj.states[-1, [i, j]], "X", color=line.get_color(), ms=10, mec="k", zorder=5)
            ax.annotate(
                f"t = {len(traj.results) - 1}",
                traj.states[-1, [i, j]],
                textcoords="offset points",
                xytext=(4, 6),
                fontsize=8,
                color=line.get_color(),
            )
    ax.plot(*spec.initial_state[[i, j]], "D", color="tab:blue", ms=7, zorder=4, label="start")
    target = spec.target_at(times[-1], params[-1])
    if spec.reference is not None and spec.reference.varies:
        path = spec.reference.evaluate(times, params)[0]
        ax.plot(path[:, i], path[:, j], ":", color="tab:red", lw=1.2, zorder=2, label="reference")
    ax.plot(*target[[i, j]], "D", color="tab:red", ms=7, zorder=4, label="target")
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
