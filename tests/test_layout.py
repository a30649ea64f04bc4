"""The package's layout: one folder per layer, imports pointing down only, old paths forwarded.

The import graph is read from the source with :mod:`ast` (every ``import`` and ``from …
import``, lazy ones inside functions and ``TYPE_CHECKING`` blocks included), never from what
Python happened to load.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import impc_framework
from impc_framework.model import load_spec
from impc_framework.model.barriers import SHAPES, Shape

PACKAGE = Path(impc_framework.__file__).resolve().parent

# Every module's layer, lowest first. A module may import its own layer and the ones below.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "provenance", "data"),
    ("validate", "limits", "fileio"),
    ("config", "boundary"),
    ("model", "solvers", "codegen"),
    ("cftoc",),
    ("control",),
    ("baselines",),
    ("closedloop",),
    ("viz", "bench"),
    ("reporting",),
    ("cli", "__main__", "__init__"),
)
RANK = {name: rank for rank, names in enumerate(LAYERS) for name in names}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _unit(module: str) -> str:
    """The layer key of a module: its folder under the package, or its own name on top."""
    parts = module.split(".")
    return "__init__" if len(parts) == 1 else parts[1]


def _imports(path: Path) -> set[str]:
    """Every ``impc_framework`` name a file imports: modules, and ``module.name`` for each
    name taken from a module (which may itself be a module: ``from impc_framework import
    validate``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                parts = _module_name(path).split(".")
                keep = len(parts) - node.level + (path.name == "__init__.py")
                module = ".".join([*parts[:keep], *([module] if module else [])])
            found |= {f"{module}.{alias.name}" for alias in node.names}
    return {m for m in found if m.split(".")[0] == "impc_framework"}


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        # A name taken from a module (``from x import f``) is an arrow to that module.
        targets = {m if m in modules else m.rpartition(".")[0] for m in _imports(path)}
        graph[name] = (targets & set(modules)) - {name}
    return graph


def test_every_module_has_a_layer():
    units = {_unit(m) for m in _graph()}
    assert units <= set(RANK), f"modules without a layer in LAYERS: {sorted(units - set(RANK))}"


def test_no_module_imports_a_higher_layer():
    upward = [
        f"{module} → {target}"
        for module, targets in _graph().items()
        for target in targets
        # A package's __init__ re-exports its own modules; the root exports the public API.
        if module != "impc_framework" and RANK[_unit(target)] > RANK[_unit(module)]
    ]
    assert not upward, "imports that run up a layer:\n" + "\n".join(sorted(upward))


def test_the_import_graph_has_no_circle():
    graph = _graph()
    # Within a package, its __init__ importing its modules is not a circle back to it.
    edges = {
        m: {t for t in ts if not (t != "impc_framework" and m.startswith(t + "."))}
        for m, ts in graph.items()
        if m != "impc_framework"
    }
    seen, stack, circles = set(), [], []

    def visit(node: str) -> None:
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if nxt in stack:
                circles.append(" → ".join([*stack[stack.index(nxt) :], nxt]))
            elif nxt not in seen:
                visit(nxt)
        stack.pop()
        seen.add(node)

    for node in sorted(edges):
        if node not in seen:
            visit(node)
    assert not circles, "import circles:\n" + "\n".join(circles)


def test_at_most_ten_modules_stand_at_the_top_level():
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= 10, top


def test_the_layer_table_catches_an_upward_import(tmp_path):
    # The check itself can fail: model importing control is an upward arrow.
    source = tmp_path / "probe.py"
    source.write_text("from impc_framework.control.controller import IterativeMPC\n")
    assert _imports(source) == {"impc_framework.control.controller.IterativeMPC"}
    assert RANK[_unit("impc_framework.control.controller")] > RANK[_unit("impc_framework.model")]


_FORWARDING = """
import json, warnings
warnings.simplefilter("always")
import importlib
import impc_framework
old, new = {old!r}, {new!r}
with warnings.catch_warnings(record=True) as first:
    module = importlib.import_module(old)
with warnings.catch_warnings(record=True) as again:
    importlib.import_module(old)
targets = [importlib.import_module(n) for n in new]
same = all(
    getattr(module, k) is getattr(t, k)
    for t in targets for k in vars(t) if not k.startswith("_")
    if hasattr(module, k)
)
covered = all(hasattr(module, k) for t in targets for k in vars(t) if not k.startswith("_"))
print(json.dumps({{
    "warned": [str(w.message) for w in first if w.category is DeprecationWarning],
    "again": len(again),
    "same": same,
    "covered": covered,
    "identical": len(targets) == 1 and module is targets[0],
}}))
"""


@pytest.mark.parametrize("old", sorted(impc_framework.MOVED_MODULES))
def test_an_old_module_path_warns_once_and_gives_the_same_objects(old):
    new = [f"impc_framework.{n}" for n in impc_framework.MOVED_MODULES[old]]
    code = _FORWARDING.format(old=f"impc_framework.{old}", new=new)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    result = json.loads(out.stdout)
    assert len(result["warned"]) == 1 and " and ".join(new) in result["warned"][0]
    assert result["again"] == 0 and result["same"] and result["covered"]
    assert result["identical"] == (len(new) == 1)


def test_a_name_the_package_no_longer_exports_warns_once_and_is_the_same_object():
    code = (
        "import warnings; warnings.simplefilter('always')\n"
        "import impc_framework\n"
        "from impc_framework.cftoc import CFTOC\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    a = impc_framework.CFTOC; b = impc_framework.CFTOC\n"
        "print(len(w), a is CFTOC is b, 'impc_framework.cftoc.CFTOC' in str(w[0].message))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["1", "True", "True"]


def test_the_function_simulate_survives_the_old_module_path_simulate():
    import importlib
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        importlib.import_module("impc_framework.simulate")
    assert callable(impc_framework.simulate)
    assert impc_framework.simulate is sys.modules["impc_framework.closedloop.loop"].simulate


def test_the_exports_are_what_the_api_page_renders():
    page = (PACKAGE.parent / "docs" / "api.md").read_text()
    prefix = "::: impc_framework."
    rendered = {
        line[len(prefix) :].strip() for line in page.splitlines() if line.startswith(prefix)
    }
    assert rendered == set(impc_framework.__all__) - {"__version__"}


# One spec entry per shape kind, with distinct numbers so that a swapped field shows.
_SHAPE_ENTRIES = {
    "circle": {"center": [1.5, -0.5], "radius": 0.7},
    "ellipse": {"center": [1.0, 0.5], "semi_axes": [0.9, 0.4], "angle": 0.3},
    "halfspace": {"normal": [0.6, 0.8], "offset": -2.2},
    "polygon": {"vertices": [[0.5, -0.5], [1.5, -0.4], [1.2, 0.6], [0.4, 0.4]]},
}


def test_the_shape_table_is_every_shape_class():
    assert set(SHAPES) == set(_SHAPE_ENTRIES)
    assert all(issubclass(cls, Shape) and cls.kind == kind for kind, cls in SHAPES.items())


@pytest.mark.parametrize("kind", sorted(_SHAPE_ENTRIES))
def test_every_shape_round_trips_from_spec_to_object_to_drawing(kind):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import patches

    from impc_framework.viz.plane import draw_section

    entry = {"type": kind, "name": "thing", "position": ["x", "y"], **_SHAPE_ENTRIES[kind]}
    spec = load_spec(
        {
            "name": "shapes",
            "system": {
                "states": ["x", "y"],
                "inputs": ["ux", "uy"],
                "dt": 0.1,
                "integrator": "discrete",
                "dynamics": {"x": "x + 0.1*ux", "y": "y + 0.1*uy"},
            },
            "barriers": [entry],
            "mpc": {"horizon": 4, "mcbf": 1, "gamma": 0.5},
            "simulation": {"initial_state": [-3.0, 0.0], "steps": 1},
        }
    )
    (barrier,) = spec.model.barriers
    assert type(barrier) is SHAPES[kind]
    described = barrier.describe()
    for key, value in _SHAPE_ENTRIES[kind].items():
        assert np.allclose(described[key], value), key
    fig, ax = plt.subplots()
    box = (-3.0, 3.0, -3.0, 3.0)
    (drawn,) = draw_section(ax, barrier, (0, 1), box, 0.0, None, np.zeros(2), {})
    geometry = {key: value[0] for key, value in barrier.geometry(np.zeros(1)).items()}
    name, _, _ = barrier.outline(geometry, box)
    assert isinstance(drawn, getattr(patches, name))
    # The patch's outline is the barrier's boundary (a half-plane's, clipped to the box, also
    # runs along the box's edges, on the unsafe side).
    # Bézier curves as line segments, in display coordinates: back to data ones.
    points = ax.transData.inverted().transform(drawn.get_verts())
    h = barrier.values(points, 0.0)
    if kind == "halfspace":
        assert h.max() < 1e-9 and np.sum(np.abs(h) < 1e-9) >= 2
    else:
        assert np.max(np.abs(h)) < 1e-2
    plt.close(fig)
