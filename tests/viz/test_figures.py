"""Plots show every barrier, clipped to the trajectory's extent plus a margin, and animate."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.contour import ContourSet
from matplotlib.patches import Polygon

from impc_framework import IterativeMPC, load_spec, simulate
from impc_framework.errors import SpecError
from impc_framework.viz.animation import animate_closed_loop
from impc_framework.viz.figures import plot_trajectories
from impc_framework.viz.plane import MARGIN, outside_axes

POINT = {
    "states": ["x", "y", "vx", "vy"],
    "inputs": ["ax", "ay"],
    "dt": 0.1,
    "integrator": "euler",
    "dynamics": {"x": "vx", "y": "vy", "vx": "ax", "vy": "ay"},
    "input_bounds": {"lower": [-2, -2], "upper": [2, 2]},
}


def _run(spec, steps):
    return simulate(IterativeMPC(spec, "clarabel"), steps=steps)


def _legend(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_halfspace_is_clipped_to_the_trajectory_extent_plus_margin():
    # Before: the floor's rectangle reached y = -45 and the axes ±40.
    spec = load_spec(
        {
            "name": "floor",
            "system": POINT,
            "barriers": [
                {
                    "type": "halfspace",
                    "name": "floor",
                    "normal": [0.2, 1],
                    "offset": -0.5,
                    "position": ["x", "y"],
                },
            ],
            "mpc": {"horizon": 8, "mcbf": 2, "target": [2, 0, 0, 0]},
            "simulation": {"initial_state": [-2, 0, 0, 0], "steps": 6},
        }
    )
    traj = _run(spec, 6)
    fig = plot_trajectories(spec, [("run", traj)], predictions=[0, 3])
    ax = fig.axes[0]
    points = np.vstack(
        [traj.states[:, :2], spec.mpc.target[None, :2]] + [traj.results[t].X[:, :2] for t in (0, 3)]
    )
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = MARGIN * max(float((hi - lo).max()), 1.0)
    assert ax.get_xlim() == pytest.approx((lo[0] - pad, hi[0] + pad))
    assert ax.get_ylim() == pytest.approx((lo[1] - pad, hi[1] + pad))
    (polygon,) = [p for p in ax.patches if isinstance(p, Polygon)]
    verts = polygon.get_xy()
    assert verts[:, 1].min() >= lo[1] - pad - 1e-9 and verts[:, 0].max() <= hi[0] + pad + 1e-9
    # The unsafe side: h = 0.2 x + y + 0.5 ≤ 0 at every vertex.
    assert np.all(verts @ [0.2, 1.0] + 0.5 <= 1e-9)
    assert "floor (halfspace)" in _legend(ax)
    assert any(label.startswith("predicted horizon at t = 0, 3") for label in _legend(ax))
    assert {"start", "target"} <= set(_legend(ax))


def test_expression_barrier_gets_its_contour_and_one_off_the_plane_its_sections():
    spec = load_spec(
        {
            "name": "mixed",
            "system": POINT,
            "barriers": [
                {"type": "expression", "name": "blob", "h": "(x^2)/1.5 + y^4 + 0.3*x*y - 0.5"},
                {"type": "expression", "name": "speed", "h": "4 - vx^2 - y^2"},
            ],
            "mpc": {"horizon": 8, "mcbf": 1, "target": [1.5, 0.2, 0, 0]},
            "simulation": {"initial_state": [-1.5, -0.2, 0, 0], "steps": 4},
        }
    )
    traj = _run(spec, 4)
    ax = plot_trajectories(spec, [("run", traj)]).axes[0]
    contours = [c for c in ax.collections if isinstance(c, ContourSet)]
    # The filled unsafe side and the h = 0 line of the one barrier of (x, y) only; speed's
    # sections (|y| ≥ √(4 − vx²) at the run's vx) lie outside the view.
    assert len(contours) == 2
    (line,) = [c for c in contours if not c.filled]
    assert list(line.levels) == [0.0] and len(line.allsegs[0]) >= 1
    segment = np.vstack(line.allsegs[0])
    h = segment[:, 0] ** 2 / 1.5 + segment[:, 1] ** 4 + 0.3 * segment.prod(axis=1) - 0.5
    assert np.abs(h).max() < 0.05
    labels = _legend(ax)
    assert "blob (expression, h = 0)" in labels
    assert "speed (expression, section at the run's vx)" in labels


def test_every_barrier_of_a_spec_has_a_legend_entry(tmp_path):
    from tests.conftest import SPECS

    spec = load_spec(SPECS / "double_integrator.yaml")
    traj = _run(spec, 2)
    ax = plot_trajectories(spec, [("run", traj)], tmp_path / "p.png").axes[0]
    labels = _legend(ax)
    for barrier in spec.model.barriers:
        assert f"{barrier.name} ({barrier.kind})" in labels
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_animate_writes_a_gif_with_one_frame_per_state(tmp_path, unicycle):
    from PIL import Image

    traj = _run(unicycle, 3)
    path = animate_closed_loop(unicycle, traj, tmp_path / "loop.gif", dpi=50)
    assert path.stat().st_size > 1_000
    with Image.open(path) as gif:
        assert gif.n_frames == len(traj.states)
    with pytest.raises(SpecError, match="animate"):
        animate_closed_loop(unicycle, traj, tmp_path / "loop.avi")


def test_cli_animate_writes_a_non_empty_gif(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "run.gif"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "impc_framework",
            "simulate",
            "unicycle",
            "--steps",
            "3",
            "--animate",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    assert out.stat().st_size > 1_000


def test_animation_moves_a_moving_obstacle_in_every_frame(tmp_path):
    """The disc's grey pixels (face 0.75) of each GIF frame: their centre rises by the
    disc's speed (0.8 m/s) every frame while the disc is in view; nothing grey stays put
    but the legend's swatch."""
    from PIL import Image

    from tests.conftest import SPECS

    spec = load_spec(SPECS.parent.parent / "examples" / "moving_obstacle.yaml")
    traj = _run(spec, 30)
    path = animate_closed_loop(spec, traj, tmp_path / "moving.gif", dpi=60)
    with Image.open(path) as gif:
        frames = []
        for k in range(gif.n_frames):
            gif.seek(k)
            frames.append(np.asarray(gif.convert("RGB"), dtype=int))
    grey = [(np.abs(f - 191).max(axis=2) <= 8) for f in frames]
    still = np.logical_and.reduce(grey)
    rows = np.array([np.nonzero(g & ~still)[0].mean() for g in grey])
    sizes = np.array([(g & ~still).sum() for g in grey])
    whole = sizes >= 0.95 * sizes.max()
    assert whole.sum() >= 10
    # Image rows grow downwards: the disc rises at a constant number of pixels per frame.
    pairs = whole[:-1] & whole[1:]
    steps = np.diff(rows)[pairs]
    assert pairs.sum() >= 8 and np.all(steps < 0)
    np.testing.assert_allclose(steps, np.median(steps), atol=1.5)


POINT3 = {
    "states": ["x", "y", "z", "vx", "vy", "vz"],
    "inputs": ["ax", "ay", "az"],
    "dt": 0.1,
    "integrator": "euler",
    "dynamics": {"x": "vx", "y": "vy", "z": "vz", "vx": "ax", "vy": "ay", "vz": "az"},
    "input_bounds": {"lower": [-2, -2, -2], "upper": [2, 2, 2]},
}


def _sphere_run():
    spec = load_spec(
        {
            "name": "sphere",
            "system": POINT3,
            "barriers": [{"type": "expression", "name": "ball", "h": "x^2 + y^2 + z^2 - 0.64"}],
            "mpc": {"horizon": 8, "mcbf": 2, "target": [1.5, 0.3, -0.6, 0, 0, 0]},
            "simulation": {"initial_state": [-1.5, -0.2, 0.45, 0, 0, 0], "steps": 10},
        }
    )
    return spec, _run(spec, 10)


def test_a_sphere_is_drawn_on_x_y_as_its_circles_at_the_runs_z():
    spec, traj = _sphere_run()
    ax = plot_trajectories(spec, [("run", traj)]).axes[0]
    assert "ball (expression, section at the run's z)" in _legend(ax)
    lines = [c for c in ax.collections if isinstance(c, ContourSet) and not c.filled]
    assert len(lines) >= 2
    zs = traj.states[:, 2]
    radii = []
    for line in lines:
        points = np.vstack(line.allsegs[0])
        r = np.hypot(points[:, 0], points[:, 1])
        assert r.std() < 0.02  # one circle per instant ...
        radii.append(r.mean())
    # ... of radius √(0.64 − z²) at the z of a state of the run.
    for r in radii:
        assert np.min(np.abs(np.sqrt(0.64 - zs**2) - r)) < 0.02
    assert np.ptp(radii) > 0.01  # the run climbs: the sections shrink


def test_plane_chooses_the_drawn_states_and_refuses_anything_else():
    from impc_framework.viz.plane import position_plane, resolve_plane

    spec, traj = _sphere_run()
    assert resolve_plane(spec, None) == position_plane(spec) == (0, 1)
    assert resolve_plane(spec, ("x", "z")) == resolve_plane(spec, (0, 2)) == (0, 2)
    ax = plot_trajectories(spec, [("run", traj)], plane=("z", "vx")).axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("z", "vx")
    (path,) = [line for line in ax.lines if line.get_label() == "run"]
    np.testing.assert_allclose(path.get_xydata(), traj.states[:, [2, 3]])
    for bad in (("x", "x"), ("x",), ("x", "w"), (0, 6), (True, 1), "x,z", ("x", "y", "z")):
        with pytest.raises(SpecError, match="^plane: must be two distinct states"):
            resolve_plane(spec, bad)


def test_a_moving_obstacles_labels_stay_in_the_axes_and_its_markers_in_the_legend():
    from tests.conftest import SPECS

    spec = load_spec(SPECS.parent.parent / "examples" / "moving_obstacle.yaml")
    traj = _run(spec, 40)
    fig = plot_trajectories(spec, [("run", traj)])
    ax = fig.axes[0]
    labels = [t for t in ax.texts if t.get_text().startswith("t = ")]
    assert len(labels) == 4
    assert outside_axes(fig, texts=True) == []
    # The black dots: one legend entry for all four.
    dots = [line for line in ax.lines if line.get_marker() == "o"]
    assert len(dots) == 4 and "run at the drawn instants" in _legend(ax)
