"""C text from NumPy data: constant arrays whose values are exactly the Python ones."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

_PER_LINE = 8


def c_double(value: float) -> str:
    """One double as a C literal that reads back to the same bits.

    Hexadecimal floating point; ``INFINITY`` or ``NAN`` where not finite.

    Parameters
    ----------
    value : float

    Returns
    -------
    str
    """
    value = float(value)
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    return value.hex()


def c_array(name: str, values: Iterable[float] | np.ndarray, kind: str = "double") -> str:
    """``static const <kind> name[] = {…};``, for the values of an array.

    An empty array gets one zero entry (C has no empty array).

    Parameters
    ----------
    name : str
        The C identifier.
    values : iterable of numbers
        Flattened in C order.
    kind : {"double", "int"}

    Returns
    -------
    str
    """
    flat = np.asarray(list(values) if not isinstance(values, np.ndarray) else values).ravel()
    if kind == "int":
        items = [str(int(v)) for v in flat]
    else:
        items = [c_double(v) for v in flat]
    if not items:
        items = ["0"]
    lines = [", ".join(items[i : i + _PER_LINE]) for i in range(0, len(items), _PER_LINE)]
    body = ",\n    ".join(lines)
    return f"static const {kind} {name}[] = {{\n    {body}\n}};\n"
