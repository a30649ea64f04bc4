"""The repository's scripts (benchmarks/, docs/hooks.py) as modules: they are not packages."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parent.parent


def load_script(relative: str, name: str) -> ModuleType:
    """The script at ``ROOT / relative``, imported once as the module ``name``.

    It is registered in ``sys.modules`` before it runs, so that its dataclasses resolve their
    annotations there.
    """
    if name not in sys.modules:
        module_spec = importlib.util.spec_from_file_location(name, ROOT / relative)
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[name] = module
        module_spec.loader.exec_module(module)
    return sys.modules[name]
