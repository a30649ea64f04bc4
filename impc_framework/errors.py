"""Errors that tell the user which field was wrong, what it held and what would be valid."""

from __future__ import annotations

_MAX_SHOWN = 200


class SpecError(ValueError):
    """Bad user input: names the spec field and the offending value."""

    def __init__(self, field: str, value: object, message: str) -> None:
        self.field, self.value = field, value
        shown = " ".join(repr(value).split())  # NumPy's repr of a matrix spans lines
        # A hostile value (a 1 MB expression) must not turn the one-line message into a page.
        if len(shown) > _MAX_SHOWN:
            shown = shown[: _MAX_SHOWN - 1] + "…"
        super().__init__(f"{field}: {message} (got {shown})")


class SolverNotFound(LookupError):
    """A solver name that no installed plugin provides, or whose package is missing."""
