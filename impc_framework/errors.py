"""The framework's exceptions: one base, and a type for each kind of thing that went wrong.

Each carries the one-line format ``field: what is wrong (got value)`` where a field is to blame.
"""

from __future__ import annotations

_MAX_SHOWN = 200


class ImpcError(Exception):
    """Base of every exception the framework raises on purpose."""


class _FieldError(ImpcError):
    """An error about one named field or path and the value it held."""

    def __init__(self, field: str, value: object, message: str) -> None:
        self.field, self.value = field, value
        shown = " ".join(repr(value).split())  # NumPy's repr of a matrix spans lines
        # A hostile value (a 1 MB expression) must not turn the one-line message into a page.
        if len(shown) > _MAX_SHOWN:
            shown = shown[: _MAX_SHOWN - 1] + "…"
        super().__init__(f"{field}: {message} (got {shown})")


class SpecError(_FieldError, ValueError):
    """Bad user input: names the spec field (or argument) and the offending value.

    Parameters
    ----------
    field
        The spec field or argument, dotted (``mpc.gamma[1]``).
    value
        What it held.
    message
        What is wrong, and what would be valid.
    """


class LimitError(_FieldError, ValueError):
    """A resource limit exceeded: names the field, the amount, the limit and the environment
    variable that raises it (:mod:`impc_framework.limits`)."""


class StoreError(_FieldError, ValueError):
    """Stored results that cannot be used: a store, an exported table or a benchmark record;
    names the path (or column) and what is wrong (not SQLite, another schema, corrupt rows,
    locked, another state set)."""


class SolverNotFound(ImpcError, LookupError):
    """A solver name that no installed plugin provides, or whose package is missing."""


class CompilerNotFound(ImpcError, RuntimeError):
    """No C compiler for the generated controller (``mpc.path: generated``): the message
    says what to install, or which compiler failed and how."""
