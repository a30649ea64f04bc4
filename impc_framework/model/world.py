"""Time and run-time parameters: what a changing world's expressions may depend on.

A spec may write barrier geometry, an ``expression`` barrier's ``h`` and the references
``mpc.target``/``mpc.input_ref`` as expressions of the time ``t`` (seconds since the start of
the run) and of named run-time ``parameters`` (values that arrive while running, e.g. from
perception). :class:`World` holds their CasADi symbols and defaults; :class:`Reference` the
time-varying target and input reference. Prediction step ``k`` of the step taken at time ``t``
sees the world at ``t + k·Δt``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from impc_framework.errors import SpecError
from impc_framework.model.documents import load_document

__all__ = ["TIME", "Reference", "World", "check_time", "read_parameters"]

TIME = "t"


class World:
    """The symbols of time and of the run-time parameters, with the parameters' defaults.

    Parameters
    ----------
    parameters : Mapping[str, float] or None, optional
        Parameter names and default values, in the order of the parameter vector ``p``;
        ``None`` for none (a world of time alone).

    Raises
    ------
    SpecError
        For a name that is not an identifier or is ``t``, or a default that is not a finite
        number.
    """

    def __init__(self, parameters: Mapping[str, float] | None = None) -> None:
        parameters = dict(parameters or {})
        for name, value in parameters.items():
            if not (isinstance(name, str) and name.isidentifier()) or name == TIME:
                raise SpecError(
                    "parameters", name, f"names must be identifiers other than {TIME!r}"
                )
            if (
                isinstance(value, bool)
                or not isinstance(value, numbers.Real)
                or not math.isfinite(value)
            ):
                raise SpecError(f"parameters.{name}", value, "default must be a finite number")
        self.names: tuple[str, ...] = tuple(parameters)
        self.defaults = np.array([float(v) for v in parameters.values()])
        self.t = ca.SX.sym(TIME)
        self.p = (
            ca.vertcat(*(ca.SX.sym(name) for name in self.names)) if self.names else ca.SX(0, 1)
        )
        self.symbols: dict[str, ca.SX] = {TIME: self.t}
        self.symbols.update({name: self.p[i] for i, name in enumerate(self.names)})

    @property
    def size(self) -> int:
        """Number of run-time parameters."""
        return len(self.names)

    def depends(self, expr: ca.SX) -> bool:
        """Whether ``expr`` depends on time or on a parameter.

        Parameters
        ----------
        expr : casadi.SX
            An expression in this world's symbols (and others).

        Returns
        -------
        bool
            ``True`` when ``expr`` depends on ``t`` or on an entry of ``p``.
        """
        return bool(ca.depends_on(ca.SX(expr), ca.vertcat(self.t, self.p)))

    def resolve(self, parameters: Mapping[str, float] | np.ndarray | None) -> np.ndarray:
        """The parameter vector ``p: (n_p,)``: the defaults, overridden by ``parameters``.

        Parameters
        ----------
        parameters : Mapping[str, float], (n_p,) ndarray or None
            A mapping of some declared names to finite numbers, or an already resolved vector
            of all of them (passed through after a shape check); ``None`` for the defaults.

        Returns
        -------
        (n_p,) ndarray
            The parameter values, a new array.

        Raises
        ------
        SpecError
            For an undeclared name, a value that is not a finite number, a vector of another
            size, or anything that is neither a mapping nor an array.
        """
        if parameters is None:
            return self.defaults.copy()
        if isinstance(parameters, np.ndarray):
            values = np.asarray(parameters, dtype=float).ravel()
            if values.shape != (self.size,) or not np.all(np.isfinite(values)):
                raise SpecError(
                    "parameters", parameters.tolist(), f"must be {self.size} finite numbers"
                )
            return values
        if not isinstance(parameters, Mapping):
            raise SpecError("parameters", parameters, "must be a mapping of name: number")
        values = self.defaults.copy()
        for name, value in parameters.items():
            if name not in self.names:
                raise SpecError(
                    "parameters",
                    name,
                    f"is not declared; declared parameters: {', '.join(self.names) or '(none)'}",
                )
            if (
                isinstance(value, bool)
                or not isinstance(value, numbers.Real)
                or not math.isfinite(value)
            ):
                raise SpecError(f"parameters.{name}", value, "must be a finite number")
            values[self.names.index(name)] = float(value)
        return values

    def function(self, name: str, outputs: Sequence[ca.SX]) -> ca.Function:
        """``(t, p) -> outputs``, a CasADi function of time and the parameters only.

        Parameters
        ----------
        name : str
            The CasADi function's name.
        outputs : sequence of casadi.SX
            Its outputs, expressions of ``t`` and ``p`` only.

        Returns
        -------
        casadi.Function
            ``(t: scalar, p: (n_p, 1)) -> outputs``.
        """
        return ca.Function(name, [self.t, self.p], [ca.SX(o) for o in outputs])


class _MappedBuffers:
    """``fn(t, p)`` mapped over ``K`` times, evaluated through fixed buffers: no conversion of
    arguments or results per call (the hot loop evaluates moving geometry every iteration)."""

    def __init__(self, fn: ca.Function, K: int) -> None:
        self._buffer, self._eval = fn.map(K).buffer()
        self.times = np.zeros(K)
        # C-ordered (K, rows) is CasADi's column-major (rows, K).
        self.params = np.zeros((K, fn.size1_in(1)))
        self.outputs = [np.zeros((K, fn.size1_out(i))) for i in range(fn.n_out())]
        self._buffer.set_arg(0, memoryview(self.times))
        self._buffer.set_arg(1, memoryview(self.params))
        for i, out in enumerate(self.outputs):
            self._buffer.set_res(i, memoryview(out))

    def __call__(self, times: np.ndarray, params: np.ndarray) -> list[np.ndarray]:
        self.times[:] = times
        self.params[:] = params
        self._eval()
        return [out.copy() for out in self.outputs]


def read_parameters(pairs: Sequence[str] = (), file: str | Path | None = None) -> dict[str, object]:
    """Run-time parameters given as text (``impc simulate --params FILE --param NAME=VALUE``).

    Names and values are checked later by :meth:`World.resolve`, as a spec's ``parameters``
    are.

    Parameters
    ----------
    pairs : sequence of str, optional
        ``NAME=VALUE`` each; they override the file's values.
    file : str, pathlib.Path or None, optional
        A mapping of name: number (``.yaml``/``.yml``, ``.toml`` or ``.json``, read with the
        spec files' limits).

    Returns
    -------
    dict of str to object
        The parameters by name: the file's values as loaded, the pairs' as floats.

    Raises
    ------
    SpecError
        ``params`` for an unreadable file or one that is not a mapping; ``param`` for a pair
        without ``=``; ``parameters.NAME`` for a value that is not a number.
    LimitError
        For a file beyond the spec files' limits.
    """
    given: dict[str, object] = {}
    if file is not None:
        try:
            data = load_document(Path(file))
        except SpecError as exc:
            # The same reason, named for this option instead of ``spec``.
            reason = str(exc).removeprefix(f"{exc.field}: ").rpartition(" (got ")[0]
            raise SpecError("params", str(file), reason) from None
        if not isinstance(data, Mapping):
            raise SpecError("params", str(file), "must hold a mapping of name: number")
        given.update(data)
    for pair in pairs:
        name, sep, text = pair.partition("=")
        if not sep or not name.strip():
            raise SpecError("param", pair, "must be NAME=VALUE, e.g. ox=0.4")
        try:
            given[name.strip()] = float(text)
        except ValueError:
            raise SpecError(f"parameters.{name.strip()}", text, "must be a finite number") from None
    return given


def check_time(t: object) -> float:
    """``t`` (s) as a float, checked to be a finite number.

    Parameters
    ----------
    t : object
        The time, in s.

    Returns
    -------
    float
        ``t``.

    Raises
    ------
    SpecError
        Naming ``t``, unless it is a finite real number (a ``bool`` is not).
    """
    if isinstance(t, bool) or not isinstance(t, numbers.Real) or not math.isfinite(t):
        raise SpecError("t", t, "must be a finite number of seconds")
    return float(t)


def evaluate_over_time(
    fn: ca.Function, times: np.ndarray, params: np.ndarray, cache: dict[int, object]
) -> list[np.ndarray]:
    """Evaluate ``fn(t, p)`` at every time of ``times: (K,)`` in one mapped call.

    Parameters
    ----------
    fn : casadi.Function
        A function ``(t, p) -> outputs`` (:meth:`World.function`).
    times : (K,) ndarray
        The times, in s (a scalar is one time).
    params : (n_p,) or (K, n_p) ndarray
        One parameter vector for all times, or one row per time.
    cache : dict of int to object
        Keeps the mapped function and its buffers per ``K``; pass the same dict on every call
        with the same ``fn``.

    Returns
    -------
    list of ndarray
        Per output of ``fn``, an array ``(K, rows)`` (a copy).
    """
    times = np.atleast_1d(np.asarray(times, dtype=float))
    K = times.size
    if K not in cache:
        cache[K] = _MappedBuffers(fn, K)
    return cache[K](times, np.asarray(params, dtype=float))


class Reference:
    """Target ``x_r(t, p)`` and input reference ``u_r(t, p)`` of the cost (Eq. (16a)).

    Parameters
    ----------
    world : World
        The symbols the expressions are written in.
    target : casadi.SX
        The target, a CasADi column ``(n, 1)`` of ``t`` and the parameters.
    input_ref : casadi.SX
        The input reference, a CasADi column ``(q, 1)`` of ``t`` and the parameters.
    text : Mapping[str, Sequence[object]] or None, optional
        The entries as the user wrote them (keys ``target`` and ``input_ref``), for reports
        (default: CasADi's printout).
    """

    def __init__(
        self,
        world: World,
        target: ca.SX,
        input_ref: ca.SX,
        text: Mapping[str, Sequence[object]] | None = None,
    ) -> None:
        self.world = world
        self.text = {
            key: [str(v) for v in values]
            for key, values in (
                text or {"target": ca.vertsplit(target), "input_ref": ca.vertsplit(input_ref)}
            ).items()
        }
        self.target_expr = ca.SX(target)
        self.input_ref_expr = ca.SX(input_ref)
        self.varies = world.depends(ca.vertcat(self.target_expr, self.input_ref_expr))
        self.fn = world.function("reference", [self.target_expr, self.input_ref_expr])
        self._maps: dict[int, object] = {}

    def evaluate(self, times: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``x_r: (K, n)`` and ``u_r: (K, q)`` at ``times: (K,)``.

        Parameters
        ----------
        times : (K,) ndarray
            The times, in s.
        params : (n_p,) or (K, n_p) ndarray
            One parameter vector for all times, or one row per time.

        Returns
        -------
        tuple of ((K, n) ndarray, (K, q) ndarray)
            The target and the input reference at each time.
        """
        target, input_ref = evaluate_over_time(self.fn, times, params, self._maps)
        return target, input_ref
