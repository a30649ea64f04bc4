"""Figures and animations of closed loops in a plane of the state."""

from impc_framework.viz.agents import draw_agents
from impc_framework.viz.animation import animate_closed_loop
from impc_framework.viz.figures import draw_closed_loops, plot_trajectories
from impc_framework.viz.plane import draw_section, outside_axes, resolve_plane, view_box

__all__ = [
    "animate_closed_loop",
    "draw_agents",
    "draw_closed_loops",
    "draw_section",
    "outside_axes",
    "plot_trajectories",
    "resolve_plane",
    "view_box",
]
