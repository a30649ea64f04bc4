"""Where a number came from: package versions, machine, date."""

from __future__ import annotations

import os
import platform
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version

PACKAGES = (
    "impc-framework",
    "impc-solvers",
    "cvxpy",
    "osqp",
    "clarabel",
    "piqp",
    "casadi",
    "numpy",
    "scipy",
    "dask",
    "distributed",
    "papermill",
    "pandas",
    "seaborn",
)


def versions() -> dict[str, str]:
    """Installed versions of the packages a result depends on (``python`` included).

    Returns
    -------
    dict of str to str
        ``python`` and each name of :data:`PACKAGES` mapped to its version, or to
        ``"not installed"``.
    """
    found = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = "not installed"
    return found


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict[str, object]:
    """Processor, core count, memory and OS of this machine.

    Returns
    -------
    dict of str to object
        ``cpu`` (the model name), ``cores``, ``memory_gib`` (physical memory in GiB, one
        decimal; ``None`` where the system does not tell), ``system`` (OS and release),
        ``machine`` (architecture) and ``hostname``.
    """
    memory = None
    try:
        memory = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (ValueError, OSError, AttributeError):
        pass
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "memory_gib": memory,
        "system": f"{platform.system()} {platform.release()}",
        "machine": platform.machine(),
        "hostname": platform.node(),
    }


def now() -> str:
    """UTC time stamp, ISO 8601.

    Returns
    -------
    str
        The current time in UTC to the second, e.g. ``2026-12-21T10:00:00+00:00``.
    """
    return datetime.now(UTC).isoformat(timespec="seconds")
