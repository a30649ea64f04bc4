"""The drawn plane of the state and every barrier in it: choosing, framing, drawing, checking.

The view is the trajectory's extent plus a margin (:func:`view_box`); every barrier is drawn
clipped to it and gets a legend entry. Shapes (circle, ellipse, half-space) are drawn exactly;
any other barrier whose ``h`` depends on the two plotted states only is drawn as its ``h = 0``
contour with the unsafe side shaded; a barrier that also depends on other states has no single
curve in this plane, so its legend entry says it is not drawn and why.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from impc_framework.errors import SpecError
from impc_framework.model.barriers import Barrier, Shape
from impc_framework.model.spec import Spec

Box = tuple[float, float, float, float]
"""``(x_min, x_max, y_min, y_max)`` of the plotted plane."""

MARGIN = 0.1
"""Margin of the view on every side, as a fraction of the larger span of the trajectory."""

_FACE = "0.8"
# One edge colour per barrier, so overlapping unsafe regions stay tellable in the legend.
EDGES = ("0.15", "tab:brown", "tab:olive", "tab:cyan", "tab:pink", "0.5")
_GRID = 240  # contour resolution per axis: smooth at the figure's size, ~60k h evaluations


def position_plane(spec: Spec) -> tuple[int, int]:
    """Pick the state indices drawn on the axes: the first 2-D barrier position, else 0 and 1.

    Parameters
    ----------
    spec : Spec
        The spec drawn.

    Returns
    -------
    tuple of int
        ``(i, j)``: the ``position`` states of the first barrier with a two-dimensional one,
        else ``(0, 1)`` (``(0, 0)`` for a one-state system).
    """
    for barrier in spec.model.barriers:
        if getattr(barrier, "position", None) and len(barrier.index) == 2:
            return int(barrier.index[0]), int(barrier.index[1])
    return 0, min(1, spec.model.system.n - 1)


def resolve_plane(spec: Spec, plane: Sequence[str] | Sequence[int] | None) -> tuple[int, int]:
    """Turn ``plane`` (two state names or indices) into the state indices of the drawn plane.

    Parameters
    ----------
    spec : Spec
        The spec drawn.
    plane : (str, str) or (int, int), optional
        Two distinct states of ``spec``, by name (surrounding spaces ignored) or by index;
        ``None`` for :func:`position_plane`.

    Returns
    -------
    tuple of int
        ``(i, j)``, the indices of the horizontal and the vertical state.

    Raises
    ------
    SpecError
        Field ``plane``, for anything but two distinct states of ``spec``.
    """
    if plane is None:
        return position_plane(spec)
    names = spec.model.system.states
    shown = ",".join(map(str, plane)) if isinstance(plane, Sequence) else repr(plane)
    problem = f"must be two distinct states among {', '.join(names)}, e.g. {names[0]},{names[-1]}"
    if isinstance(plane, str) or not isinstance(plane, Sequence) or len(plane) != 2:
        raise SpecError("plane", shown, problem)
    out = []
    for item in plane:
        if isinstance(item, str) and item.strip() in names:
            out.append(names.index(item.strip()))
        elif isinstance(item, int | np.integer) and not isinstance(item, bool):
            if not 0 <= item < len(names):
                raise SpecError("plane", shown, problem)
            out.append(int(item))
        else:
            raise SpecError("plane", shown, problem)
    if out[0] == out[1]:
        raise SpecError("plane", shown, problem)
    return out[0], out[1]


def view_box(points: np.ndarray, margin: float = MARGIN) -> Box:
    """Frame ``points``: their extent plus ``margin`` × the larger span on every side.

    Parameters
    ----------
    points : (K, 2) ndarray
        Points of the plane, ``K ≥ 1``.
    margin : float
        Padding on each side as a fraction of the larger of the two spans; a span below 1 counts
        as 1, so the padding is at least ``margin`` (in the states' units).

    Returns
    -------
    tuple of float
        The view box ``(x_min, x_max, y_min, y_max)``.
    """
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = margin * max(float((hi - lo).max()), 1.0)
    return (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad)


def bounded_extent(barrier: Barrier, plane: tuple[int, int]) -> np.ndarray | None:
    """Find the bounding box of a shape's bounded unsafe set in ``plane`` at ``t = 0``.

    Parameters
    ----------
    barrier : Barrier
        Any barrier.
    plane : (int, int)
        State indices of the drawn plane.

    Returns
    -------
    (2, 2) ndarray or None
        Corners ``[[x_min, y_min], [x_max, y_max]]`` (:meth:`Shape.extent`, with the
        geometry's defaults at ``t = 0``); ``None`` unless ``barrier`` is a shape whose
        position is ``plane`` in that order and whose unsafe set is bounded.
    """
    if not isinstance(barrier, Shape) or tuple(barrier.index) != plane:
        return None
    return barrier.extent({key: value[0] for key, value in barrier.geometry(np.zeros(1)).items()})


def overlaps(corners: np.ndarray, box: Box) -> bool:
    """Tell whether a bounding box meets a view box (touching counts).

    Parameters
    ----------
    corners : (2, 2) ndarray
        ``[[x_min, y_min], [x_max, y_max]]``, as :func:`bounded_extent` returns them.
    box : tuple of float
        A view box ``(x_min, x_max, y_min, y_max)``.

    Returns
    -------
    bool
        Whether the two boxes intersect.
    """
    return bool(
        corners[0, 0] <= box[1]
        and corners[1, 0] >= box[0]
        and corners[0, 1] <= box[3]
        and corners[1, 1] >= box[2]
    )


def draw_barrier(
    ax, barrier: Barrier, plane: tuple[int, int], box: Box, spec: Spec, edge: str = EDGES[0]
) -> str:
    """Draw one barrier's unsafe region ``h < 0`` clipped to ``box`` on ``ax``, with a legend entry.

    A barrier whose ``h`` depends on the plane's states only is drawn at ``t = 0`` with the
    world's default parameters (:func:`draw_section`, the states off the plane at the
    target's values); one that depends on other states is not drawn, and its label says so.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes drawn on.
    barrier : Barrier
        The barrier drawn.
    plane : (int, int)
        State indices of the drawn plane.
    box : tuple of float
        The view box ``(x_min, x_max, y_min, y_max)`` everything is clipped to.
    spec : Spec
        The spec of ``barrier`` (its world's defaults, its target, its state names).
    edge : str
        Matplotlib colour of the region's edge (one of :data:`EDGES` per barrier).

    Returns
    -------
    str
        The legend label: name and kind, ``h = 0`` for a contour, or why it is not drawn.
    """
    from matplotlib import patches

    index = tuple(int(k) for k in barrier.index)
    style = {"facecolor": _FACE, "edgecolor": edge, "lw": 1.2, "zorder": 1}
    label = f"{barrier.name} ({barrier.kind})"
    if set(index) <= set(plane):
        # h depends on the plane's states only, so the others may take any value (the target's).
        world = spec.model.world
        draw_section(ax, barrier, plane, box, 0.0, world.defaults, spec.mpc.target, style)
        if not isinstance(barrier, Shape) or index != plane:
            label = f"{barrier.name} ({barrier.kind}, h = 0)"
    else:
        names = spec.model.system.states
        others = ", ".join(names[k] for k in index if k not in plane)
        style = {"fill": False, "edgecolor": "none"}
        label = f"{barrier.name}: not drawn (h depends on {others}, off this plane)"
    # A zero-size proxy carries the legend entry the same way for every kind of barrier.
    ax.add_patch(patches.Rectangle((box[0], box[2]), 0, 0, label=label, **style))
    return label


def draw_section(
    ax,
    barrier: Barrier,
    plane: tuple[int, int],
    box: Box,
    time: float,
    params: np.ndarray | None,
    state: np.ndarray,
    style: Mapping[str, Any],
    grid: int = _GRID,
) -> list:
    """Draw one barrier's unsafe set ``h(x, t, p) < 0`` at one instant on ``ax``.

    A circle, ellipse, half-space or polygon of the plotted pair of states is drawn exactly,
    with its geometry at ``time`` and ``params``; any other barrier is shaded where ``h < 0``
    on a ``grid × grid`` raster of ``box`` and outlined at ``h = 0``, with the states off the
    plane at ``state`` (its section through that state). Everything is clipped to ``box``.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes drawn on.
    barrier : Barrier
        The barrier drawn.
    plane : (int, int)
        State indices of the drawn plane.
    box : tuple of float
        The view box ``(x_min, x_max, y_min, y_max)``.
    time : float
        The instant (s).
    params : (n_p,) ndarray or None
        The run-time parameters in force at ``time``; used only when the barrier has any.
    state : (n,) ndarray
        The state whose off-plane coordinates the section goes through.
    style : mapping
        Matplotlib patch options (``facecolor``, ``edgecolor``, ``zorder``, ``alpha``, …); a
        raster takes its ``facecolor``, ``edgecolor``, ``alpha`` and ``zorder`` only.
    grid : int
        Raster points per axis for a barrier that is not drawn exactly.

    Returns
    -------
    list
        The artists drawn: one patch, or the filled and line contours; empty when
        :meth:`Shape.outline` has nothing to draw in ``box`` or no raster point is unsafe.
    """
    from matplotlib import patches
    from matplotlib.path import Path as Outline

    index = tuple(int(k) for k in barrier.index)
    # Clipped to the box by a clip path, so that the clip box every artist added to the axes
    # gets (the axes) stays: a panel zoomed in after drawing (set_xlim) shows only what lies
    # inside it (a Rectangle as clip path would replace that box).
    clip = Outline([(box[0], box[2]), (box[1], box[2]), (box[1], box[3]), (box[0], box[3])])
    own = params if barrier.world.size else None
    if isinstance(barrier, Shape) and index == plane:
        g = {key: value[0] for key, value in barrier.geometry(np.array([time]), own).items()}
        drawing = barrier.outline(g, box)
        if drawing is None:
            return []
        name, args, options = drawing
        shape = getattr(patches, name)(*args, **options, **style)
        ax.add_patch(shape)
        shape.set_clip_path(clip, ax.transData)
        return [shape]
    xs = np.linspace(box[0], box[1], grid)
    ys = np.linspace(box[2], box[3], grid)
    gx, gy = np.meshgrid(xs, ys)
    X = np.tile(np.asarray(state, dtype=float), (gx.size, 1))
    X[:, plane[0]], X[:, plane[1]] = gx.ravel(), gy.ravel()
    H = barrier.values(X, time, own).reshape(gx.shape)
    drawn = []
    zorder = style.get("zorder", 1)
    if H.min() < 0:
        face = {"colors": [style.get("facecolor", _FACE)], "alpha": style.get("alpha")}
        drawn.append(ax.contourf(gx, gy, H, levels=[H.min() - 1.0, 0.0], zorder=zorder, **face))
    if H.min() < 0 < H.max():
        edge = {"colors": [style.get("edgecolor", EDGES[0])], "alpha": style.get("alpha")}
        drawn.append(ax.contour(gx, gy, H, levels=[0.0], linewidths=1.2, zorder=zorder, **edge))
    for artist in drawn:
        artist.set_clip_path(clip, ax.transData)
    return drawn


def changes_along_a_run(barrier: Barrier, plane: tuple[int, int]) -> bool:
    """Tell whether a barrier's drawing in ``plane`` changes along a run.

    Parameters
    ----------
    barrier : Barrier
        Any barrier.
    plane : (int, int)
        State indices of the drawn plane.

    Returns
    -------
    bool
        Whether it moves (its ``h`` depends on time or a run-time parameter) or depends on
        states off the plane.
    """
    return bool(barrier.time_varying) or not {int(k) for k in barrier.index} <= set(plane)


def _label_anchor(point: np.ndarray, box: Box, inset: float = 0.12) -> np.ndarray:
    """``point`` moved into ``box`` shrunk by ``inset`` of its spans, where a label centred
    on it stays inside the axes."""
    dx, dy = inset * (box[1] - box[0]), inset * (box[3] - box[2]) / 2
    return np.array(
        [np.clip(point[0], box[0] + dx, box[1] - dx), np.clip(point[1], box[2] + dy, box[3] - dy)]
    )


def draw_changing_barrier(
    ax,
    barrier: Barrier,
    plane: tuple[int, int],
    box: Box,
    times: np.ndarray,
    params: np.ndarray,
    states: np.ndarray,
    instants: int = 4,
    focus: int | None = None,
    marker_label: str | None = None,
) -> bool:
    """Draw a barrier whose drawing changes along a run at a few instants of the run on ``ax``.

    A barrier that changes (:func:`changes_along_a_run`) is drawn as it is at ``instants``
    times spread over ``times``, with the run-time parameters in force then and, for the
    states off the plane, the run's states then (:func:`draw_section`); fainter the earlier,
    each labelled with its time (inside the axes), and the run's position marked at the same
    instants. Any other barrier is left alone.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes drawn on.
    barrier : Barrier
        The barrier drawn.
    plane : (int, int)
        State indices of the drawn plane.
    box : tuple of float
        The view box ``(x_min, x_max, y_min, y_max)``.
    times : (T,) ndarray
        The run's times (s).
    params : (T, n_p) ndarray
        The run-time parameters in force at each time.
    states : (T, n) ndarray
        The run's state at each time.
    instants : int
        How many instants are drawn (fewer when they round to the same index).
    focus : int, optional
        An index of ``times`` (e.g. the closest approach): the instants span twice that
        stretch from the start, centred on it, instead of the whole run.
    marker_label : str, optional
        Legend label of the run's position marks (one entry for every changing barrier).

    Returns
    -------
    bool
        ``True`` when the barrier changes (and was drawn), ``False`` (nothing drawn) else.
    """
    if not changes_along_a_run(barrier, plane):
        return False
    last = len(times) - 1 if focus is None else min(2 * focus, len(times) - 1)
    picks = np.unique(np.linspace(0, last, instants).round().astype(int))
    used: list[np.ndarray] = []
    for rank, k in enumerate(picks):
        alpha = 0.25 + 0.75 * (rank + 1) / len(picks)
        style = {"facecolor": "0.75", "edgecolor": "0.25", "zorder": 1, "alpha": alpha}
        drawn = draw_section(ax, barrier, plane, box, times[k], params[k], states[k], style)
        if drawn:
            where = states[k, list(plane)]
            if isinstance(barrier, Shape) and tuple(barrier.index) == plane:
                own = params[k] if barrier.world.size else None
                g = {key: v[0] for key, v in barrier.geometry(times[k : k + 1], own).items()}
                centre = barrier.anchor(g)
                where = where if centre is None else centre
            spot = _label_anchor(where, box)
            # Discs beyond the same edge are labelled at one spot: stack them inwards.
            rise = 0.08 * (box[3] - box[2]) * (1 if spot[1] < (box[2] + box[3]) / 2 else -1)
            while any(
                np.all(np.abs(spot - u) < np.abs([0.1 * (box[1] - box[0]), rise])) for u in used
            ):
                spot = spot + [0.0, rise]
            used.append(spot)
            ax.annotate(
                f"t = {times[k]:g} s",
                spot,
                ha="center",
                va="center",
                fontsize=7,
                zorder=2,
                annotation_clip=False,
                clip_on=True,
            )
        ax.plot(
            *states[k, list(plane)],
            "o",
            color="k",
            ms=4,
            alpha=alpha,
            zorder=4,
            # One legend entry for the marks of every changing barrier.
            label=marker_label
            if rank == len(picks) - 1
            and marker_label not in [line.get_label() for line in ax.lines]
            else None,
        )
    return True


def outside_axes(fig, *, texts: bool = False) -> list[str]:
    """List what ``fig`` draws outside its axes; empty when everything stays inside.

    A patch counts when its drawn extent, after its clip path and clip box, leaves its axes by
    more than a pixel; with ``texts``, a text counts when its whole extent does (a clipped
    text is a cut one). Invisible artists and zero-size legend proxies are ignored. The
    figure is drawn first (extents need it).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure checked.
    texts : bool
        Also check every text of the axes.

    Returns
    -------
    list of str
        One description per offending artist: its type, its label and the axes' title.
    """
    from matplotlib.transforms import Bbox

    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    found = []
    for ax in fig.axes:
        frame = ax.get_window_extent(renderer)
        for artist in [*ax.patches, *(ax.texts if texts else ())]:
            extent = artist.get_window_extent(renderer)
            if not artist.get_visible() or (extent.width == 0 and extent.height == 0):
                continue
            if artist.get_clip_on() and artist not in ax.texts:
                clip = artist.get_clip_path()
                if clip is not None:
                    path, transform = clip.get_transformed_path_and_affine()
                    extent = Bbox.intersection(extent, path.get_extents(transform))
                if extent is not None and artist.get_clip_box() is not None:
                    extent = Bbox.intersection(extent, artist.get_clip_box())
            if extent is not None and not (
                extent.x0 >= frame.x0 - 1
                and extent.x1 <= frame.x1 + 1
                and extent.y0 >= frame.y0 - 1
                and extent.y1 <= frame.y1 + 1
            ):
                title = ax.get_title() or f"axes {fig.axes.index(ax)}"
                found.append(f"{type(artist).__name__} {artist.get_label()!r} leaves {title!r}")
    return found
