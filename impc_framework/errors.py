"""The framework's exceptions: one base, and a type for each kind of thing that went wrong.

Each carries the one-line format ``field: what is wrong (got value)`` where a field is to blame.
"""

from __future__ import annotations

_MAX_SHOWN = 200


class ImpcError(Exception):
    """Base of every exception the framework raises on purpose.

    Catch it to handle at once every error the framework raises on purpose: bad input
    (:class:`SpecError`), exceeded limits (:class:`LimitError`), unusable stored results
    (:class:`StoreError`) and missing solvers (:class:`SolverNotFound`).
    """


class _FieldError(ImpcError):
    """An error about one named field or path and the value it held.

    Parameters
    ----------
    field : str
        The field, argument or path to blame.
    value : object
        What it held; shown by its ``repr`` on one line, cut to 200 characters.
    message : str
        What is wrong.
    """

    def __init__(self, field: str, value: object, message: str) -> None:
        self.field, self.value = field, value
        shown = " ".join(repr(value).split())  # NumPy's repr of a matrix spans lines
        # A hostile value (a 1 MB expression) must not turn the one-line message into a page.
        if len(shown) > _MAX_SHOWN:
            shown = shown[: _MAX_SHOWN - 1] + "…"
        super().__init__(f"{field}: {message} (got {shown})")


class SpecError(_FieldError, ValueError):
    """Bad user input: names the spec field (or argument) and the offending value.

    Also a :class:`ValueError`, so code that catches that keeps working.

    Parameters
    ----------
    field : str
        The spec field or argument, dotted (``mpc.gamma[1]``).
    value : object
        What it held.
    message : str
        What is wrong, and what would be valid.
    """


class LimitError(_FieldError, ValueError):
    """A resource limit exceeded: names the field, the amount, the limit and how to raise it.

    Raised by :meth:`impc_framework.limits.Limit.check` (and when a limit's environment variable
    is not a positive integer); the message names the environment variable that raises the
    limit. Also a :class:`ValueError`.

    Parameters
    ----------
    field : str
        The spec field or argument whose size is too large (or the environment variable).
    value : object
        The amount, or the value that carries it.
    message : str
        The quantity, its amount, the limit and the variable that raises it.
    """


class StoreError(_FieldError, ValueError):
    """Stored results that cannot be used: a store, an exported table or a benchmark record.

    Names the path (or column) and what is wrong: not SQLite, another schema, corrupt rows,
    locked, another state set. Also a :class:`ValueError`.

    Parameters
    ----------
    field : str
        The path of the store or file, or the column at fault.
    value : object
        What was found there.
    message : str
        What is wrong.
    """


class SolverNotFound(ImpcError, LookupError):
    """A solver name that no installed plugin provides, or whose package is missing.

    Also a :class:`LookupError`; constructed like any exception, with the message.
    """


class CompilerNotFound(ImpcError, RuntimeError):
    """No C compiler for the generated controller (``mpc.path: generated``).

    The message says what to install, or which compiler failed and how.
    """
