"""The command line's one error boundary: an exception of bad input or environment → one line.

:func:`error_line` turns an :class:`~impc_framework.errors.ImpcError`, an ``OSError``, a
``sqlite3.DatabaseError``, undecodable text, a too-deep nesting or a ``MemoryError`` into one
line (exit code :data:`BAD_INPUT`); anything else is a bug and keeps its traceback
(docs/choices.md, "One error boundary").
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
    """The one-line message for an exception of bad input or environment; ``None`` for a bug.

    Parameters
    ----------
    exc : BaseException
        The exception that reached the command line.

    Returns
    -------
    str or None
        The message: the exception's own for an :class:`~impc_framework.errors.ImpcError`, the
        path and reason for an ``OSError``, and a fixed sentence for undecodable text, a
        broken SQLite store, a ``RecursionError`` or a ``MemoryError`` (naming the horizon
        limit). ``None`` for any other exception, which is a bug.
    """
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
