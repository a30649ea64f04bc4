"""Resource limits, decided before any work starts: each one names itself and how to raise it.

A spec is untrusted data, so its size, node count, nesting depth, expression length, horizon
and the number of states of a store are bounded (docs/choices.md, "Resource limits"). Each
:class:`Limit` has a default generous for hand-written models and an environment variable that
raises it; it is read when checked, so a test or a session can change it without reloading
anything.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from impc_framework.errors import LimitError


@dataclass(frozen=True)
class Limit:
    """One resource limit: its environment variable, its default and what it bounds.

    Parameters
    ----------
    variable : str
        The environment variable that sets the limit (``IMPC_MAX_HORIZON``).
    default : int
        The limit when the variable is not set.
    what : str
        What is bounded, as the error message names it (``"horizon N"``).
    """

    variable: str
    default: int
    what: str

    @property
    def value(self) -> int:
        """The limit in force: the environment variable when set to a positive integer.

        Raises
        ------
        LimitError
            When the variable is set to anything but a positive integer.
        """
        raw = os.environ.get(self.variable)
        if raw is None:
            return self.default
        try:
            value = int(raw)
        except ValueError:
            raise LimitError(self.variable, raw, "must be a positive integer") from None
        if value < 1:
            raise LimitError(self.variable, raw, "must be a positive integer")
        return value

    def check(self, amount: int, field: str, value: object = None) -> None:
        """Raise :class:`LimitError`, naming the limit and its variable, when ``amount`` exceeds it.

        Parameters
        ----------
        amount : int
            The size to check against the limit in force (:attr:`value`).
        field : str
            The spec field or argument the amount belongs to, named by the error.
        value : object, optional
            What the error shows as the offending value; ``amount`` when ``None``.

        Raises
        ------
        LimitError
            When ``amount`` exceeds the limit, or the limit's environment variable is not a
            positive integer.
        """
        limit = self.value
        if amount > limit:
            raise LimitError(
                field,
                amount if value is None else value,
                f"{self.what} {amount} exceeds the limit of {limit} "
                f"(set the environment variable {self.variable} to raise it)",
            )


SPEC_BYTES = Limit("IMPC_MAX_SPEC_BYTES", 1 << 20, "spec file size in bytes")
# Nodes of the document after expanding every YAML alias: a billion-laughs file is a few
# hundred bytes and expands to 10⁹ nodes; the shipped specs have about a hundred.
SPEC_NODES = Limit("IMPC_MAX_SPEC_NODES", 100_000, "number of values after expanding aliases")
SPEC_DEPTH = Limit("IMPC_MAX_SPEC_DEPTH", 32, "nesting depth of the document")
EXPRESSION_CHARS = Limit(
    "IMPC_MAX_EXPRESSION_CHARS", 10_000, "expression too long: its length in characters"
)
# The CFTOC's data grow with N (and a dense fallback with N²): N = 10⁶ asked for 7 TiB.
HORIZON = Limit("IMPC_MAX_HORIZON", 1000, "horizon N")
# States of one store (a sweep's sample or an import's indices): the paper used 1000.
STATES = Limit("IMPC_MAX_STATES", 1_000_000, "number of states")
