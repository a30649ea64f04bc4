"""Reading a spec document (YAML or TOML) as untrusted data, with its limits checked first.

What this adds to ``yaml.safe_load`` / ``tomllib``: a size limit before reading, UTF-8 text or
one error, duplicate keys refused (YAML lets the last one win silently), only string keys,
numbers in exponent form without a dot or a sign (``1e4``, ``1.0e4``) read as numbers, as YAML
1.2 and TOML read them (PyYAML's YAML 1.1 rules make them text),
and a walk of the loaded document that counts every value as if each alias were expanded and
measures its depth, so a billion-laughs file or a cyclic alias is refused before any code
walks the document. See :mod:`impc_framework.limits`.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from impc_framework import limits
from impc_framework.errors import SpecError


class _StrictLoader(yaml.SafeLoader):
    """``SafeLoader`` that refuses duplicate and non-string keys in a mapping."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: dict[Any, yaml.Mark] = {}
        for key_node, _ in node.value:
            # Keys a merge (<<) brings in may be overridden on purpose; only written keys count.
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, str):
                raise yaml.constructor.ConstructorError(
                    None,
                    None,
                    f"mapping keys must be strings, found {key!r} (quote it)",
                    key_node.start_mark,
                )
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None,
                    None,
                    f"duplicate key {key!r} (first at line {seen[key].line + 1})",
                    key_node.start_mark,
                )
            seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


# YAML 1.2's floats with an exponent, which YAML 1.1 (PyYAML) reads as strings unless they have
# both a dot and a signed exponent: ``weight: 1.0e4`` would otherwise be refused as text.
_EXPONENT_FLOAT = re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$")
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", _EXPONENT_FLOAT, list("-+0123456789.")
)


def _not_plain_data(loader: yaml.SafeLoader, node: yaml.Node) -> None:
    raise yaml.constructor.ConstructorError(
        None,
        None,
        f"the tag {node.tag.replace('tag:yaml.org,2002:', '!!')} is not plain data; a spec "
        "holds text, numbers, booleans, lists and mappings only",
        node.start_mark,
    )


# SafeLoader also builds bytes (!!binary), sets, ordered pairs and dates: none is spec data
# (``name: !!binary aGVsbG8=`` became the title "b'hello'").
for _tag in ("binary", "set", "omap", "pairs", "timestamp"):
    _StrictLoader.add_constructor(f"tag:yaml.org,2002:{_tag}", _not_plain_data)


def _measure(data: Any, origin: str) -> None:
    """Count values with aliases expanded and check the depth, in time linear in the distinct
    objects (each shared object is measured once)."""
    max_nodes, max_depth = limits.SPEC_NODES.value, limits.SPEC_DEPTH.value
    sizes: dict[int, tuple[int, int]] = {}
    active: set[int] = set()

    def walk(value: Any, depth: int) -> tuple[int, int]:
        if not isinstance(value, Mapping | list):
            return 1, 0
        key = id(value)
        if key in active:
            raise SpecError(
                "spec", origin, "contains a cyclic alias (a value that contains itself)"
            )
        if key not in sizes:
            if depth > max_depth:
                limits.SPEC_DEPTH.check(depth, "spec", origin)
            active.add(key)
            children = value.values() if isinstance(value, Mapping) else value
            count, deepest = 1, 0
            for child in children:
                n, d = walk(child, depth + 1)
                count += n
                deepest = max(deepest, d + 1)
                if count > max_nodes:
                    limits.SPEC_NODES.check(count, "spec", origin)
            active.discard(key)
            sizes[key] = (count, deepest)
        return sizes[key]

    count, deepest = walk(data, 0)
    limits.SPEC_DEPTH.check(deepest, "spec", origin)
    limits.SPEC_NODES.check(count, "spec", origin)


def load_document(path: Path) -> Any:
    """The parsed document of a ``.yaml``/``.yml``/``.toml`` file, every limit checked.

    Parameters
    ----------
    path : pathlib.Path
        The file; a ``.toml`` suffix (any case) is read as TOML, anything else as YAML.

    Returns
    -------
    Any
        The document as plain data: mappings with string keys, lists, strings, numbers,
        booleans (and ``None`` in YAML).

    Raises
    ------
    SpecError
        Naming the path: unreadable (``OSError``), not UTF-8, malformed (duplicate or
        non-string keys and tags that are not plain data included), nested too deeply for the
        parser, or containing a cyclic alias.
    LimitError
        Naming the path: larger than :data:`~impc_framework.limits.SPEC_BYTES`, more values
        after alias expansion than :data:`~impc_framework.limits.SPEC_NODES`, or nested
        deeper than :data:`~impc_framework.limits.SPEC_DEPTH`.
    """
    kind = "TOML" if path.suffix.lower() == ".toml" else "YAML"
    try:
        size = path.stat().st_size
        limits.SPEC_BYTES.check(size, "spec", str(path))
        with path.open("rb") as fh:
            # Read one byte past the limit: a file that grows after stat() is still bounded.
            raw = fh.read(limits.SPEC_BYTES.value + 1)
    except OSError as exc:
        raise SpecError("spec", str(path), f"cannot read: {exc.strerror or exc}") from None
    limits.SPEC_BYTES.check(len(raw), "spec", str(path))
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SpecError(
            "spec", str(path), f"is not UTF-8 text (byte {exc.start}: {raw[exc.start]:#04x})"
        ) from None
    try:
        data = tomllib.loads(text) if kind == "TOML" else yaml.load(text, Loader=_StrictLoader)
    except (yaml.YAMLError, tomllib.TOMLDecodeError) as exc:
        detail = " ".join(str(exc).split())
        raise SpecError("spec", str(path), f"malformed {kind}: {detail}") from None
    except RecursionError:
        raise SpecError(
            "spec",
            str(path),
            f"malformed {kind}: nested too deeply to parse "
            f"(limit {limits.SPEC_DEPTH.value} levels, {limits.SPEC_DEPTH.variable})",
        ) from None
    _measure(data, str(path))
    return data


def check_keys(data: Any, allowed: set[str], field: str, required: Sequence[str] = ()) -> dict:
    """``data`` as a dict, if it is a mapping with only ``allowed`` keys and every ``required`` one.

    Parameters
    ----------
    data : Any
        A section of the document.
    allowed : set of str
        The keys it may have.
    field : str
        The section's spec field, for the error.
    required : sequence of str, optional
        The keys it must have.

    Returns
    -------
    dict
        A shallow copy of ``data``.

    Raises
    ------
    SpecError
        Naming ``field``, when ``data`` is not a mapping, has a key outside ``allowed``, or
        lacks a required key.
    """
    if not isinstance(data, Mapping):
        raise SpecError(field, data, "must be a mapping")
    unknown = sorted(set(data) - allowed, key=repr)
    if unknown:
        raise SpecError(field, unknown, f"unknown keys; allowed: {', '.join(sorted(allowed))}")
    missing = [k for k in required if k not in data]
    if missing:
        raise SpecError(field, sorted(data), f"missing required keys {missing}")
    return dict(data)
