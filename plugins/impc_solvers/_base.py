"""The skeleton the plugins share: availability, version, accuracy tiers, recorded settings."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as dist_version
from typing import Any, ClassVar

from impc_framework.config import ACCURACY_TIERS
from impc_framework.errors import SpecError
from impc_framework.solvers import SolverSettings


class PluginBase:
    """Common parts of a :class:`impc_framework.solvers.SolverPlugin`.

    Subclasses set the class attributes and implement ``tier_options`` (the solver's own
    option names for a tolerance), ``setup`` and, when CVXPY names options differently,
    ``cvxpy_options``.
    """

    name: ClassVar[str]
    module: ClassVar[str]
    distribution: ClassVar[str]
    cvxpy_name: ClassVar[str]
    supports_warm_start: ClassVar[bool] = True
    supports_update: ClassVar[bool] = True
    defaults: ClassVar[Mapping[str, Any]] = {}

    @property
    def install_hint(self) -> str:
        return f"pip install 'impc-solvers[{self.name}]'  (the {self.distribution} package)"

    def available(self) -> bool:
        try:
            importlib.import_module(self.module)
        except ImportError:
            return False
        return True

    def version(self) -> str:
        try:
            return dist_version(self.distribution)
        except PackageNotFoundError:
            return "not installed"

    def tier_options(self, tolerance: float) -> dict[str, Any]:
        raise NotImplementedError

    def settings(self, accuracy: str, overrides: Mapping[str, Any] | None = None) -> SolverSettings:
        if accuracy not in ACCURACY_TIERS:
            raise SpecError("accuracy", accuracy, f"must be one of {list(ACCURACY_TIERS)}")
        options = {**self.defaults, **self.tier_options(ACCURACY_TIERS[accuracy]),
                   **dict(overrides or {})}
        return SolverSettings(self.name, accuracy, options)

    def cvxpy_options(self, settings: SolverSettings) -> dict[str, Any]:
        return dict(settings.options)

    def describe(self) -> dict[str, Any]:
        """Name, version, capabilities and default settings, for ``impc solvers``."""
        return {
            "name": self.name,
            "version": self.version(),
            "available": self.available(),
            "cvxpy_name": self.cvxpy_name,
            "supports_warm_start": self.supports_warm_start,
            "supports_update": self.supports_update,
            "settings": {tier: dict(self.settings(tier).options) for tier in ACCURACY_TIERS},
        }
