"""Docstrings: a one-line summary on every public module, class and function, and a numpy
``Parameters`` section naming every argument (``Returns`` where something is returned).

Public: not starting with ``_``, in a module whose name does not start with ``_``; methods
count when defined on a public class. The CLI's commands need a summary only (their
docstrings are their ``--help``). Overrides may inherit their docstring
(:func:`inspect.getdoc`). Module docstrings say what the module holds; the history and
measurements behind it live in docs/choices.md, so they stay short.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re

import pytest

import impc_framework

MAX_MODULE_DOC_LINES = 15
# A command's docstring is its ``--help`` text, its options documented by their own help.
SUMMARY_ONLY = ("impc_framework.cli.",)
_SECTION = re.compile(r"^(\w[\w ]*)\n-{3,}$", re.M)


def _modules() -> list:
    names = [
        info.name
        for info in pkgutil.walk_packages(impc_framework.__path__, "impc_framework.")
        if not any(part.startswith("_") for part in info.name.split("."))
    ]
    return [impc_framework, *(importlib.import_module(n) for n in sorted(names))]


def _public(module) -> list[tuple[str, object]]:
    """``(qualified name, object)`` of the public functions, classes and methods defined in
    ``module``."""
    found = []
    for name, obj in vars(module).items():
        if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
            continue
        if inspect.isfunction(obj):
            found.append((f"{module.__name__}.{name}", obj))
        elif inspect.isclass(obj):
            found.append((f"{module.__name__}.{name}", obj))
            for attr, member in vars(obj).items():
                if attr.startswith("_"):
                    continue
                target = (
                    member.__func__ if isinstance(member, classmethod | staticmethod) else member
                )
                if inspect.isfunction(target):
                    found.append((f"{module.__name__}.{name}.{attr}", target))
    return found


def _parameters(obj) -> list[str]:
    try:
        signature = inspect.signature(obj.__init__ if inspect.isclass(obj) else obj)
    except (TypeError, ValueError):
        return []
    return [
        p.name
        for p in signature.parameters.values()
        if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    ]


def _doc(qualname: str, obj) -> str | None:
    if inspect.isclass(obj):
        return inspect.getdoc(obj)
    owner_name, _, attr = qualname.rpartition(".")
    module_name, _, cls_name = owner_name.rpartition(".")
    module = importlib.import_module(module_name) if module_name else None
    owner = getattr(module, cls_name, None) if module is not None else None
    if inspect.isclass(owner):
        # An override documented on a base class inherits that docstring.
        for base in owner.__mro__:
            member = vars(base).get(attr)
            if member is not None and getattr(member, "__doc__", None):
                return inspect.cleandoc(member.__doc__)
        return None
    return inspect.getdoc(obj)


def _problems(qualname: str, obj) -> list[str]:
    doc = _doc(qualname, obj)
    if not doc or not doc.strip():
        return ["no docstring"]
    problems = []
    summary = doc.strip().split("\n\n")[0]
    if "\n" in summary.strip():
        problems.append("summary is not one line")
    if qualname.startswith(SUMMARY_ONLY):
        return problems
    params = _parameters(obj)
    sections = dict.fromkeys(_SECTION.findall(doc))
    if params:
        if "Parameters" not in sections:
            problems.append(f"no Parameters section (parameters {params})")
        else:
            body = doc.split("Parameters\n----------", 1)[1]
            body = _SECTION.split(body)[0]
            missing = [p for p in params if not re.search(rf"^{p}\b", body, re.M)]
            missing = [
                p for p in missing if not re.search(rf"^[\w, ]*\b{p}\b[\w, ]*(:.*)?$", body, re.M)
            ]
            if missing:
                problems.append(f"Parameters does not name {missing}")
    if inspect.isfunction(obj):
        returns = inspect.signature(obj).return_annotation
        if returns not in (inspect.Signature.empty, None, "None") and not (
            "Returns" in sections or "Yields" in sections
        ):
            problems.append("no Returns section")
    return problems


def _everything() -> list[tuple[str, object]]:
    return [item for module in _modules() for item in _public(module)]


def test_every_public_function_and_class_has_a_numpy_docstring():
    bad = {name: p for name, obj in _everything() if (p := _problems(name, obj))}
    listing = "\n".join(f"{name}: {'; '.join(p)}" for name, p in sorted(bad.items()))
    assert not bad, f"{len(bad)} public names without a complete docstring:\n{listing}"


@pytest.mark.parametrize("module", _modules(), ids=lambda m: m.__name__)
def test_module_docstrings_are_short(module):
    doc = inspect.getdoc(module) or ""
    assert doc.strip(), f"{module.__name__} has no docstring"
    assert len(doc.splitlines()) <= MAX_MODULE_DOC_LINES, (
        f"{module.__name__}: {len(doc.splitlines())} lines; history and measurements go to "
        "docs/choices.md"
    )
