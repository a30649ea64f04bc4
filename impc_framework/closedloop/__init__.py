"""A controller on a plant: the closed loop, its summary, and the controllers picked by name."""

from impc_framework.closedloop.factory import METHODS, NMPC_METHODS, make_controller
from impc_framework.closedloop.loop import Controller, Trajectory, simulate
from impc_framework.closedloop.summary import (
    RunSummary,
    SolverError,
    summarize_run,
    summary_table,
    trajectory_record,
)

__all__ = [
    "METHODS",
    "NMPC_METHODS",
    "Controller",
    "RunSummary",
    "SolverError",
    "Trajectory",
    "make_controller",
    "simulate",
    "summarize_run",
    "summary_table",
    "trajectory_record",
]
