"""The closed loop as an animation: the path so far and the predicted horizon of every step.

GIFs are written by matplotlib's Pillow writer (no ffmpeg needed); MP4 needs ffmpeg on the
``PATH``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from impc_framework.agent_drawing import agent_frames
from impc_framework.errors import SpecError
from impc_framework.model.spec import Spec
from impc_framework.plotting import draw_closed_loops, position_plane
from impc_framework.simulate import Trajectory

WRITERS = {".gif": "pillow", ".mp4": "ffmpeg"}


def animation_writer(path: str | Path) -> str:
    """The matplotlib writer for ``path`` by its suffix; checked before a run is started.

    Raises
    ------
    SpecError
        For a suffix other than ``.gif``/``.mp4``, or ``.mp4`` without ffmpeg.
    """
    from matplotlib import animation

    writer = WRITERS.get(Path(path).suffix.lower())
    if writer is None:
        raise SpecError("--animate", str(path), f"must end in {' or '.join(WRITERS)}")
    if not animation.writers.is_available(writer):
        raise SpecError("--animate", str(path), f"needs the {writer} writer; use a .gif")
    return writer


def animate_closed_loop(
    spec: Spec, traj: Trajectory, path: str | Path, *, fps: int = 10, dpi: int = 100
) -> Path:
    """Write ``traj`` as an animation to ``path`` (``.gif`` or ``.mp4``), one frame per step.

    Frame ``t`` shows the plant's path up to ``x_t`` and the nominal trajectory ``X: (N+1, n)``
    the controller predicted at step ``t`` (its last iterate), over the same barriers, start
    and target as :func:`~impc_framework.plotting.plot_trajectories`.

    Raises
    ------
    SpecError
        As :func:`animation_writer`.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    path = Path(path)
    writer_name = animation_writer(path)
    i, j = position_plane(spec)
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    # The whole path, faint, fixes the view and the legend; the frames draw over it.
    draw_closed_loops(
        ax,
        spec,
        [("closed loop", traj, {"color": "tab:blue", "alpha": 0.25})],
        predictions=range(len(traj.results)),
    )
    for line in [line for line in ax.lines if line.get_gid() == "prediction"]:
        line.remove()
    (done,) = ax.plot([], [], color="tab:blue", lw=2.0, zorder=6)
    (now,) = ax.plot([], [], "o", color="tab:blue", ms=7, mec="k", zorder=7)
    (plan,) = ax.plot([], [], "--.", color="tab:purple", lw=1.2, ms=4, zorder=6, label="prediction")
    title = ax.set_title("")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    fig.tight_layout()
    dt = spec.model.system.dt
    T = len(traj.results)

    def frame(t: int):
        done.set_data(traj.states[: t + 1, i], traj.states[: t + 1, j])
        now.set_data([traj.states[t, i]], [traj.states[t, j]])
        X = traj.results[t].X if t < T else np.empty((0, traj.states.shape[1]))
        X = X if np.isfinite(X).all() else np.empty((0, traj.states.shape[1]))
        plan.set_data(X[:, i], X[:, j])
        status = traj.results[t].status.value if t < T else traj.status
        title.set_text(f"{spec.name}: t = {t} ({t * dt:.1f} s), step {status}")
        return done, now, plan, title

    if spec.agents is not None:
        frame = agent_frames(ax, spec, traj, title)  # every agent instead of agent 1

    frames = len(traj.states) if traj.status == "completed" else T
    anim = animation.FuncAnimation(fig, frame, frames=max(frames, 1), blit=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path, writer=writer_name, fps=fps, dpi=dpi)
    plt.close(fig)
    return path
