"""Validators shared by the spec loader, the configs and the controllers' ``step(x)``.

Each either returns the value in its one accepted form or raises a one-line
:class:`SpecError` naming the field and the value. None of them coerces: ``true`` is not 1,
``"1"`` is not 1.0, a list of three values for two orders is not truncated, and a state
``(1, n)`` or complex is not flattened or cast: each of those would silently change the model.
"""

from __future__ import annotations

import math
import numbers
import re
import unicodedata
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from impc_framework.errors import SpecError

# Beyond this size a number in the QP has no unit-scale digits left (double precision keeps
# about 16), and the solvers' scaling squares it: 1e15 leaves room for both.
MAX_MAGNITUDE = 1e15

# CasADi accepts only ASCII identifiers as function names, and barrier names become part of them.
_ASCII_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def number(
    value: Any,
    field: str,
    *,
    finite: bool = True,
    positive: bool = False,
    integer: bool = False,
) -> float:
    """A real number; never a bool, a numeric string or (by default) NaN/±inf.

    Parameters
    ----------
    value : Any
        The value to check: a Python or NumPy real (not a ``bool``).
    field : str
        The spec field or argument, for the error.
    finite : bool, optional
        Refuse NaN and ±inf.
    positive : bool, optional
        Ask for ``> 0``.
    integer : bool, optional
        Ask for a Python or NumPy integer (``24.0`` is refused); still returned as a float.

    Returns
    -------
    float
        ``value`` as a float.

    Raises
    ------
    SpecError
        When ``value`` is not of the kind asked for, not finite, or not positive.
    """
    kind = "an integer" if integer else "a number"
    if isinstance(value, bool | np.bool_) or not isinstance(
        value, numbers.Integral if integer else numbers.Real
    ):
        raise SpecError(field, value, f"must be {kind}, not {type(value).__name__}")
    result = float(value)
    if finite and not math.isfinite(result):
        raise SpecError(field, value, "must be finite")
    if positive and not result > 0:
        raise SpecError(field, value, f"must be {kind} > 0")
    return result


def integer(value: Any, field: str, *, minimum: int) -> int:
    """A Python/NumPy integer ``≥ minimum`` (not a bool, not ``24.0``).

    Parameters
    ----------
    value : Any
        The value to check.
    field : str
        The spec field or argument, for the error.
    minimum : int
        The smallest value accepted.

    Returns
    -------
    int
        ``value`` as a Python ``int``.

    Raises
    ------
    SpecError
        When ``value`` is not an integer, or is below ``minimum``.
    """
    number(value, field, integer=True)
    if value < minimum:
        raise SpecError(field, value, f"must be an integer ≥ {minimum}")
    return int(value)


def vector(value: Any, size: int, field: str, *, finite: bool = True) -> np.ndarray:
    """``(size,)`` floats from a scalar (every entry) or a list of exactly ``size`` numbers.

    Parameters
    ----------
    value : Any
        A real number, or a sequence or 1-D array of ``size`` real numbers.
    size : int
        The length of the result.
    field : str
        The spec field or argument; entries are named ``field[i]`` in errors.
    finite : bool, optional
        Refuse NaN and ±inf.

    Returns
    -------
    (size,) ndarray
        The values as floats.

    Raises
    ------
    SpecError
        When ``value`` is neither a number nor a sequence, has another length than ``size``,
        or holds an entry that :func:`number` refuses.
    """
    if isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_):
        return np.full(size, number(value, field, finite=finite))
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise SpecError(field, value, f"must be a number or a list of {size} numbers")
    if len(value) != size:
        raise SpecError(
            field, value, f"must be a number or a list of exactly {size} numbers, not {len(value)}"
        )
    return np.array([number(v, f"{field}[{i}]", finite=finite) for i, v in enumerate(value)])


def per_order(value: Any, orders: int, field: str) -> tuple[float, ...]:
    """One value per DHOCBF order from a scalar (every order) or a list of exactly ``orders``.

    Parameters
    ----------
    value : Any
        A real number, or a sequence of ``orders`` real numbers (e.g. ``mpc.gamma``).
    orders : int
        The number of DHOCBF orders, ``m_cbf``.
    field : str
        The spec field, for the error.

    Returns
    -------
    tuple of float
        ``orders`` values, the first for order 1.

    Raises
    ------
    SpecError
        When a sequence has another length than ``orders``, or holds a non-number.
    """
    if isinstance(value, Sequence | np.ndarray) and not isinstance(value, str | bytes):
        if len(value) != orders:
            raise SpecError(
                field,
                value,
                f"needs one value per DHOCBF order (m_cbf = {orders}), or one number for "
                f"every order; got {len(value)}",
            )
    return tuple(float(v) for v in vector(value, orders, field))


def numeric_leaves(value: Any, field: str) -> None:
    """Reject booleans and strings anywhere in a (nested) list of numbers, e.g. a weight matrix.

    NaN and ±inf are let through, and so is a NumPy array at any level (not looked into).

    Parameters
    ----------
    value : Any
        A number, or a list or tuple of them, nested to any depth.
    field : str
        The spec field; entries are named ``field[i][j]`` in errors.

    Raises
    ------
    SpecError
        At the first leaf that is not a real number (a bool, a string, a mapping…).
    """
    if isinstance(value, list | tuple):
        for i, item in enumerate(value):
            numeric_leaves(item, f"{field}[{i}]")
    elif not isinstance(value, np.ndarray):
        number(value, field, finite=False)


def no_booleans(value: Any, field: str) -> None:
    """Reject YAML/TOML booleans anywhere in a value (fields that also take expression strings).

    Parameters
    ----------
    value : Any
        A value, or a list or tuple of values nested to any depth; only booleans are refused.
    field : str
        The spec field; entries are named ``field[i]`` in errors.

    Raises
    ------
    SpecError
        At the first ``bool`` found.
    """
    if isinstance(value, bool | np.bool_):
        raise SpecError(field, value, "must be a number, not a boolean")
    if isinstance(value, list | tuple):
        for i, item in enumerate(value):
            no_booleans(item, f"{field}[{i}]")


def bounds(
    lower: np.ndarray | None, upper: np.ndarray | None, field: str
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """A box ``lower ≤ upper``, where ``−inf``/``+inf`` mean "no bound".

    So ``lower = +inf`` or ``upper = −inf`` would be an empty box (every point infeasible), and
    NaN is no bound at all: both are refused.

    Parameters
    ----------
    lower : (n,) ndarray or None
        The lower bounds; ``None`` for none.
    upper : (n,) ndarray or None
        The upper bounds; ``None`` for none.
    field : str
        The spec field of the box (``state_bounds``); a side is named ``field.lower``.

    Returns
    -------
    tuple of ((n,) ndarray or None, (n,) ndarray or None)
        ``(lower, upper)``, unchanged.

    Raises
    ------
    SpecError
        When a side contains NaN, ``lower`` contains ``+inf``, ``upper`` contains ``−inf``, or
        ``lower`` exceeds ``upper`` at some index.
    """
    for side, values, empty in (("lower", lower, np.inf), ("upper", upper, -np.inf)):
        if values is None:
            continue
        if np.isnan(values).any():
            raise SpecError(f"{field}.{side}", values.tolist(), "must not contain NaN")
        if (values == empty).any():
            raise SpecError(
                f"{field}.{side}", values.tolist(), f"{empty} makes the box empty; omit the bound"
            )
    if lower is not None and upper is not None and (lower > upper).any():
        i = int(np.flatnonzero(lower > upper)[0])
        raise SpecError(
            field,
            {"lower": lower.tolist(), "upper": upper.tolist()},
            f"lower exceeds upper at index {i}",
        )
    return lower, upper


def nfkc_normal(text: str, field: str) -> str:
    """Text that Unicode NFKC leaves unchanged.

    Python's parser (and with it every expression) folds identifiers by NFKC, so ``𝐱`` and
    ``x`` are one name there while distinct as written: ``x^2 + 𝐱^2`` would read as ``2*x^2``.

    Parameters
    ----------
    text : str
        A name or an expression.
    field : str
        The spec field, for the error.

    Returns
    -------
    str
        ``text``, unchanged.

    Raises
    ------
    SpecError
        When NFKC would change ``text``; the error names the first character it folds.
    """
    folded = unicodedata.normalize("NFKC", text)
    if folded != text:
        changed = next(
            (a for a, b in zip(text, folded, strict=False) if a != b), text[len(folded) :]
        )
        raise SpecError(
            field,
            text,
            f"contains {changed!r} (U+{ord(changed[0]):04X}), which Unicode NFKC folds "
            f"to another character; write the plain form",
        )
    return text


def names(values: Iterable[str], field: str, *, ascii_only: bool = False) -> list[str]:
    """Distinct identifiers in NFKC form (ASCII when they become CasADi function names).

    Parameters
    ----------
    values : iterable of str
        The names.
    field : str
        The spec field, for the error.
    ascii_only : bool, optional
        Ask for ASCII identifiers (letters, digits, ``_``, not starting with a digit), as
        CasADi accepts for function names.

    Returns
    -------
    list of str
        The names, in their order.

    Raises
    ------
    SpecError
        At the first name that is not a string, not NFKC-normal, not an identifier (of the
        kind asked for), or a repeat of an earlier one.
    """
    values = list(values)
    for v in values:
        if not isinstance(v, str):
            raise SpecError(field, v, "names must be strings")
        nfkc_normal(v, field)
        if not (_ASCII_IDENTIFIER.match(v) if ascii_only else v.isidentifier()):
            what = "ASCII identifiers (letters, digits, _)" if ascii_only else "identifiers"
            raise SpecError(field, v, f"names must be {what}")
    seen: set[str] = set()
    for v in values:
        if v in seen:
            raise SpecError(field, v, "names must be unique")
        seen.add(v)
    return values


def state(x: Any, n: int, field: str = "state") -> np.ndarray:
    """The state passed to ``step(x)``: ``(n,)`` finite reals, never flattened or cast.

    Parameters
    ----------
    x : array_like
        The state: integers or floats of shape ``(n,)``.
    n : int
        The number of states.
    field : str, optional
        The argument's name, for the error.

    Returns
    -------
    (n,) ndarray
        ``x`` as floats.

    Raises
    ------
    SpecError
        When ``x`` is not real (complex, string, boolean or object dtype), its shape is not
        ``(n,)`` (a 2-D array is not flattened), an entry is NaN or ±inf, or it is a masked
        array with a masked entry (``np.asarray`` would drop the mask and use the hidden
        value).
    """
    if np.ma.is_masked(x):
        raise SpecError(
            field,
            np.ma.getdata(x).tolist(),
            "is a masked array with masked entries; fill them"
            " explicitly (x.filled(value)) or pass a plain array",
        )
    array = np.asarray(x)
    if array.dtype.kind not in "iuf":
        raise SpecError(field, x, f"must be {n} real numbers, not dtype {array.dtype}")
    if array.shape != (n,):
        raise SpecError(field, x, f"must have shape ({n},), not {array.shape}")
    array = array.astype(float)
    if not np.all(np.isfinite(array)):
        raise SpecError(field, array.tolist(), f"must be {n} finite numbers")
    return array


def choice(value: Any, options: Iterable[str], field: str) -> str:
    """One of ``options`` (a list or a mapping as a value is an error, not a ``TypeError``).

    Parameters
    ----------
    value : Any
        The value to check.
    options : iterable of str
        The accepted strings.
    field : str
        The spec field, for the error (which lists the options).

    Returns
    -------
    str
        ``value``.

    Raises
    ------
    SpecError
        When ``value`` is not a string among ``options``.
    """
    options = tuple(options)
    if not isinstance(value, str) or value not in options:
        raise SpecError(field, value, f"must be one of {', '.join(options)}")
    return value
