"""Solver plugins, found only through the entry-point group ``impc_framework.solvers``."""

from __future__ import annotations

from functools import cache
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from impc_framework.config import ACCURACY_TIERS
from impc_framework.errors import SolverNotFound
from impc_framework.solvers.checks import CheckedPlugin, checked
from impc_framework.solvers.protocol import SolverPlugin

GROUP = "impc_framework.solvers"

# What to install for the solvers the project ships plugins for, when none is registered.
_KNOWN = {
    "osqp": "pip install -e ./plugins  (or: pip install 'impc-solvers[osqp]')",
    "clarabel": "pip install -e ./plugins  (or: pip install 'impc-solvers[clarabel]')",
    "piqp": "pip install -e ./plugins  (or: pip install 'impc-solvers[piqp]')",
}


@cache
def _entry_points() -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=GROUP)}


@cache
def _load(name: str) -> CheckedPlugin:
    plugin = _entry_points()[name].load()()
    if not isinstance(plugin, SolverPlugin):
        raise SolverNotFound(f"entry point {name!r} of {GROUP} does not implement SolverPlugin")
    return checked(plugin)


def refresh() -> None:
    """Forget discovered plugins (after installing one at run time).

    The entry points are read again, and every plugin loaded again, on the next look-up.
    """
    _entry_points.cache_clear()
    _load.cache_clear()


def solver_names() -> list[str]:
    """Names of every registered plugin, installed solver package or not.

    Returns
    -------
    list of str
        The entry-point names of the group :data:`GROUP`, sorted.
    """
    return sorted(_entry_points())


def get_solver(name: str) -> CheckedPlugin:
    """The plugin registered as ``name``, its solver package importable and every answer checked.

    Parameters
    ----------
    name : str
        The plugin's registry name (``piqp``).

    Returns
    -------
    CheckedPlugin
        The plugin behind the checks of every answer of its solvers
        (:class:`~impc_framework.solvers.checks.CheckedPlugin`); loaded once, until
        :func:`refresh`.

    Raises
    ------
    SolverNotFound
        Naming the registered plugins, or what to install: no plugin of that name, an entry
        point that does not implement ``SolverPlugin``, or a plugin whose package is missing.
    """
    if name not in _entry_points():
        hint = f"; install it with: {_KNOWN[name]}" if name in _KNOWN else ""
        raise SolverNotFound(
            f"solver: no plugin named {name!r} is registered (registered: "
            f"{', '.join(solver_names()) or 'none'}){hint}"
        )
    plugin = _load(name)
    if not plugin.available():
        raise SolverNotFound(
            f"solver: plugin {name!r} is registered but its package is missing; "
            f"install it with: {plugin.install_hint}"
        )
    return plugin


def describe(name: str) -> dict[str, Any]:
    """Name, version, capabilities and the options of every accuracy tier of a plugin.

    Works for any registered plugin, a broken one included (its error is reported).

    Parameters
    ----------
    name : str
        The plugin's registry name.

    Returns
    -------
    dict of str to Any
        ``name``, ``version``, ``available``, ``cvxpy_name``, ``supports_warm_start``,
        ``supports_update``, ``install_hint`` and ``settings`` (the options per tier); for
        a plugin that fails to load (or a name not registered), ``name``,
        ``available: False`` and ``error``.
    """
    try:
        plugin = _load(name)
    except Exception as exc:  # noqa: BLE001 - a broken third-party plugin must not hide others
        return {"name": name, "available": False, "error": f"{type(exc).__name__}: {exc}"}
    return {
        "name": plugin.name,
        "version": plugin.version(),
        "available": plugin.available(),
        "cvxpy_name": plugin.cvxpy_name,
        "supports_warm_start": plugin.supports_warm_start,
        "supports_update": plugin.supports_update,
        "install_hint": plugin.install_hint,
        "settings": {tier: dict(plugin.settings(tier).options) for tier in ACCURACY_TIERS},
    }
