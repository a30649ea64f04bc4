"""The command line's one error boundary: an exception of bad input or environment → one line.

Before this, 50 hostile inputs ended in a raw traceback: a read-only folder, a truncated store,
a UTF-16 spec, YAML nested 10⁵ deep. Every layer raises :class:`SpecError` where it knows the
field; what reaches the boundary unconverted (an ``OSError`` from a writer deep in pandas, a
``sqlite3.DatabaseError`` from a store that broke while read) is still bad input or a bad
environment, not a bug, and gets one line naming the path and exit code 2. Anything else is a
bug and keeps its traceback.
"""

from __future__ import annotations

import sqlite3

from impc_framework import limits
from impc_framework.errors import ImpcError

# Exit code of bad input (a usage error, as click's own): 1 stays "ran, but not completed".
BAD_INPUT = 2


def _os_error(exc: OSError) -> str:
    paths = " → ".join(repr(str(p)) for p in (exc.filename, exc.filename2) if p is not None)
    reason = exc.strerror or type(exc).__name__
    return f"{paths or 'file'}: {reason}" + (f" ({exc})" if not exc.strerror else "")


def error_line(exc: BaseException) -> str | None:
    """The one-line message for an exception of bad input or environment; ``None`` for a bug."""
    if isinstance(exc, ImpcError):
        return str(exc)
    if isinstance(exc, UnicodeDecodeError):
        return (
            f"input is not UTF-8 text ({exc.encoding} cannot decode byte "
            f"{exc.object[exc.start : exc.start + 1]!r} at position {exc.start})"
        )
    if isinstance(exc, OSError):
        return _os_error(exc)
    if isinstance(exc, sqlite3.DatabaseError):
        return f"store: not a usable SQLite store ({exc})"
    if isinstance(exc, RecursionError):
        return "input: nested too deeply to process (deeply nested YAML/TOML or expression)"
    if isinstance(exc, MemoryError):
        return (
            "out of memory: the problem is too large for this machine; lower the horizon "
            f"(limit {limits.HORIZON.value}, {limits.HORIZON.variable}) or the number of states"
        )
    return None
