"""The closed loop as an animation: the path so far and the predicted horizon of every step.

GIFs are written by matplotlib's Pillow writer (no ffmpeg needed); MP4 needs ffmpeg on the
``PATH``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from impc_framework.closedloop.loop import Trajectory
from impc_framework.errors import SpecError
from impc_framework.model.spec import Spec
from impc_framework.viz.agents import agent_frames
from impc_framework.viz.figures import draw_closed_loops
from impc_framework.viz.plane import changes_along_a_run, draw_section, resolve_plane

WRITERS = {".gif": "pillow", ".mp4": "ffmpeg"}
_FRAME_GRID = 120  # raster of a section redrawn in every frame (the static plot's is finer)


def animation_writer(path: str | Path) -> str:
    """Name the matplotlib writer for ``path`` by its suffix; checked before a run is started.

    Parameters
    ----------
    path : str or Path
        The animation file to be written (``.gif`` or ``.mp4``, any case).

    Returns
    -------
    str
        ``"pillow"`` for a GIF, ``"ffmpeg"`` for an MP4.

    Raises
    ------
    SpecError
        Field ``--animate``: for a suffix other than ``.gif``/``.mp4``, or ``.mp4`` without
        ffmpeg.
    """
    from matplotlib import animation

    writer = WRITERS.get(Path(path).suffix.lower())
    if writer is None:
        raise SpecError("--animate", str(path), f"must end in {' or '.join(WRITERS)}")
    if not animation.writers.is_available(writer):
        raise SpecError("--animate", str(path), f"needs the {writer} writer; use a .gif")
    return writer


def animate_closed_loop(
    spec: Spec,
    traj: Trajectory,
    path: str | Path,
    *,
    fps: int = 10,
    dpi: int = 100,
    plane: tuple[str, str] | tuple[int, int] | None = None,
) -> Path:
    """Write ``traj`` as an animation to ``path`` (``.gif`` or ``.mp4``), one frame per step.

    Frame ``t`` shows the plant's path up to ``x_t``, the nominal trajectory ``X: (N+1, n)``
    the controller predicted at step ``t`` (its last iterate), and every barrier that moves or
    depends on states off the plane as it is at ``t`` (its section through ``x_t``), over the
    same static barriers, start and target as
    :func:`~impc_framework.viz.figures.plot_trajectories`. A spec with ``agents`` is drawn
    agent by agent (:func:`~impc_framework.viz.agents.agent_frames`).

    The static part is drawn once; a GIF's frames redraw only what changes on a copy of it
    (blitting) and go to Pillow directly, an MP4's through matplotlib's ffmpeg writer.

    Parameters
    ----------
    spec : Spec
        The spec ``traj`` was run with.
    traj : Trajectory
        The closed loop: ``states : (T+1, n)``, one :class:`StepResult` per attempted step.
        A completed run has one frame per state (the last shows the final state), a stopped
        one a frame per attempted step.
    path : str or Path
        The file written (its folder is created); the suffix picks the writer
        (:func:`animation_writer`).
    fps : int
        Frames per second.
    dpi : int
        Resolution of the 7.5 × 4.5 inch figure.
    plane : (str, str) or (int, int), optional
        The two states drawn, as :func:`~impc_framework.viz.plane.resolve_plane` takes them;
        default :func:`~impc_framework.viz.plane.position_plane`.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    SpecError
        As :func:`animation_writer`, or for a bad ``plane``
        (:func:`~impc_framework.viz.plane.resolve_plane`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    path = Path(path)
    writer_name = animation_writer(path)
    i, j = resolve_plane(spec, plane)
    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=dpi)
    # The whole path, faint, fixes the view and the legend; the frames draw over it.
    box = draw_closed_loops(
        ax,
        spec,
        [("closed loop", traj, {"color": "tab:blue", "alpha": 0.25})],
        predictions=range(len(traj.results)),
        plane=(i, j),
        instants=0,
    )
    for line in [line for line in ax.lines if line.get_gid() == "prediction"]:
        line.remove()
    (done,) = ax.plot([], [], color="tab:blue", lw=2.0, zorder=6)
    (now,) = ax.plot([], [], "o", color="tab:blue", ms=7, mec="k", zorder=7)
    (plan,) = ax.plot([], [], "--.", color="tab:purple", lw=1.2, ms=4, zorder=6, label="prediction")
    title = ax.set_title(" ")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    fig.tight_layout()
    dt = spec.model.system.dt
    T = len(traj.results)
    n = traj.states.shape[1]
    times = traj.times if traj.times.size else np.zeros(1)
    params = (
        traj.parameters
        if traj.parameters.size
        else np.tile(spec.model.world.defaults, (times.size, 1))
    )
    changing = [b for b in spec.model.barriers if changes_along_a_run(b, (i, j))]
    style = {"facecolor": "0.75", "edgecolor": "0.25", "zorder": 1}
    dynamic: list = []

    def frame(t: int) -> list:
        for artist in dynamic[len((done, now, plan, title)) :]:
            artist.remove()
        done.set_data(traj.states[: t + 1, i], traj.states[: t + 1, j])
        now.set_data([traj.states[t, i]], [traj.states[t, j]])
        X = traj.results[t].X if t < T else np.empty((0, n))
        X = X if np.isfinite(X).all() else np.empty((0, n))
        plan.set_data(X[:, i], X[:, j])
        status = traj.results[t].status.value if t < T else traj.status
        title.set_text(f"{spec.name}: t = {t} ({t * dt:.1f} s), step {status}")
        # The final state (after the last step) sees the world of the last step's time + dt.
        k = min(t, times.size - 1)
        when = times[k] + (t - k) * dt
        sections = [
            artist
            for barrier in changing
            for artist in draw_section(
                ax, barrier, (i, j), box, when, params[k], traj.states[t], style, _FRAME_GRID
            )
        ]
        dynamic[:] = [done, now, plan, title, *sections]
        return dynamic

    if spec.agents is not None:
        frame = agent_frames(ax, spec, traj, title)  # every agent instead of agent 1

    frames = max(len(traj.states) if traj.status == "completed" else T, 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    if writer_name == "pillow":
        _write_gif(fig, frame, frames, path, fps)
    else:
        anim = animation.FuncAnimation(fig, frame, frames=frames, blit=False)
        anim.save(path, writer=writer_name, fps=fps, dpi=dpi)
    plt.close(fig)
    return path


def _write_gif(fig, frame, frames: int, path: Path, fps: int) -> None:
    """Render ``frame(t)``'s artists over one drawing of the rest and save them as a GIF."""
    from PIL import Image

    canvas = fig.canvas
    # What the frames change stays out of the background they are drawn on.
    for artist in frame(0):
        artist.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    rgb = []
    for t in range(frames):
        canvas.restore_region(background)
        for artist in sorted(frame(t), key=lambda a: a.get_zorder()):
            artist.axes.draw_artist(artist)
        rgb.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    # One palette for every frame, from the first, middle and last: mapping a frame onto it
    # takes a twentieth of the time of quantizing each frame anew (Pillow's default).
    sample = Image.fromarray(np.vstack([rgb[0], rgb[len(rgb) // 2], rgb[-1]]))
    palette = sample.quantize(method=Image.Quantize.FASTOCTREE)
    images = [Image.fromarray(a).quantize(palette=palette, dither=Image.Dither.NONE) for a in rgb]
    images[0].save(
        path, format="GIF", save_all=True, append_images=images[1:], duration=1000 // fps, loop=0
    )
