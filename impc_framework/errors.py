"""Errors that tell the user which field was wrong, what it held and what would be valid."""

from __future__ import annotations


class SpecError(ValueError):
    """Bad user input: names the spec field and the offending value."""

    def __init__(self, field: str, value: object, message: str) -> None:
        self.field, self.value = field, value
        super().__init__(f"{field}: {message} (got {value!r})")


class SolverNotFound(LookupError):
    """A solver name that no installed plugin provides, or whose package is missing."""
