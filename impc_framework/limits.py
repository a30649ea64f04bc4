"""Resource limits, decided before any work starts: each one names itself and how to raise it.

A spec is untrusted data. A 1 GB file, a YAML "billion laughs" of aliases, a document nested
ten thousand levels deep or a horizon of 10⁶ (a CFTOC that would need terabytes) must end in
one line naming the limit, not in a hung machine or a ``MemoryError`` deep inside CVXPY. Each
limit has a default generous for hand-written models and an environment variable that raises
it; it is read when checked, so a test or a session can change it without reloading anything.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from impc_framework.errors import LimitError


@dataclass(frozen=True)
class Limit:
    """One resource limit: its environment variable, its default and what it bounds."""

    variable: str
    default: int
    what: str

    @property
    def value(self) -> int:
        """The limit in force: the environment variable when set to a positive integer."""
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
        """Raise :class:`LimitError`, naming the limit and its variable, when ``amount`` exceeds
        it."""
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
