"""The documentation site builds with warnings as errors, and what its pages claim holds."""

from __future__ import annotations

import re

import pytest

from impc_framework import load_spec
from impc_framework.model import spec as spec_module
from impc_framework.model.barriers import SHAPES
from tests.docsite import ROOT
from tests.scripts import load_script

REFERENCE = ROOT / "docs" / "spec-reference.md"
EXAMPLES = sorted(
    p for p in (ROOT / "examples").glob("*") if p.suffix in (".yaml", ".yml", ".toml")
)


def _double_integrator(integrator: str):
    return load_spec(
        {
            "system": {
                "states": ["p", "v"],
                "inputs": ["u"],
                "integrator": integrator,
                "dynamics": {"p": "v", "v": "u"},
            },
            "barriers": [{"type": "halfspace", "normal": [1], "offset": -1, "position": ["p"]}],
            "mpc": {"mcbf": 1},
        }
    )


def test_relative_degree_is_that_of_the_discrete_time_model():
    # The spec reference says: a position barrier of a double integrator has relative degree
    # 2 with euler and 1 with rk4.
    assert _double_integrator("euler").model.relative_degrees == (2,)
    assert _double_integrator("rk4").model.relative_degrees == (1,)
    text = REFERENCE.read_text()
    assert "with `euler`" in text and "relative degree **2**" in text
    assert "relative degree **1**" in text


def test_spec_reference_names_every_key():
    text = REFERENCE.read_text()
    keys = (
        spec_module._TOP_KEYS
        | spec_module._SYSTEM_KEYS
        | spec_module._MPC_KEYS
        | spec_module._COMMON_BARRIER_KEYS
        | {k for shape in SHAPES.values() for k in shape.spec_keys}
        | set(SHAPES)
        | {"expression", "h", "position"}
        | {"initial_state", "steps", "policy", "abs", "rel", "max_iterations"}
    )
    missing = sorted(k for k in keys if f"`{k}" not in text and f".{k}`" not in text)
    assert not missing, f"spec-reference.md does not document {missing}"
    assert "h = n · p − offset" in text


def test_yaml_and_toml_blocks_of_the_reference_agree(tmp_path):
    text = REFERENCE.read_text()
    blocks = {
        lang: "\n".join(line[4:] for line in body.splitlines())
        for lang, body in re.findall(r"    ```(yaml|toml)\n(.*?)\n    ```", text, re.S)
    }
    assert set(blocks) == {"yaml", "toml"}
    resolved = {}
    for lang, body in blocks.items():
        path = tmp_path / f"corridor.{lang}"
        path.write_text(body)
        resolved[lang] = {k: v for k, v in load_spec(path).resolved().items() if k != "source"}
    assert resolved["yaml"] == resolved["toml"]


def _typer_names(app, prefix: str = "") -> list[str]:
    """Command names as Typer registered them (independent of the page's own walk)."""
    names = [
        prefix + (c.name or c.callback.__name__.replace("_", "-")) for c in app.registered_commands
    ]
    for group in app.registered_groups:
        names += [prefix + group.name, *_typer_names(group.typer_instance, f"{group.name} ")]
    return names


def test_cli_reference_lists_every_command():
    from impc_framework.cli import app

    page = load_script("docs/hooks.py", "docs_hooks").cli_page()
    names = _typer_names(app)
    assert "bench-speed" in names and "bench summary" in names
    for name in names:
        assert f"## `impc {name}`" in page, name


@pytest.mark.slow
def test_site_builds_strict_with_cli_reference_and_gallery(docs_root):
    for page in ("index", "getting-started", "spec-reference", "gallery", "choices", "cli", "api"):
        assert (docs_root / f"{page}.html").is_file(), page
    gallery = (docs_root / "gallery.html").read_text()
    for example in EXAMPLES:
        image = docs_root / "gallery" / f"{example.stem}.png"
        assert image.stat().st_size > 10_000, example
        assert f'src="gallery/{example.stem}.png"' in gallery
        assert "UNSAFE" not in gallery
    cli = (docs_root / "cli.html").read_text()
    for flag in ("--fail-on-unsafe", "--fail-on-jmax", "--animate", "--horizons", "--quick"):
        assert flag in cli, flag
    assert "from spec, unicycle: 24" in cli
    api = (docs_root / "api.html").read_text()
    # Rendered from the docstrings, not written by hand.
    assert "summarize_run" in api and "Algorithm 1" in api and "ConvergenceConfig" in api
