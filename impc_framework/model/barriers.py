"""Barrier functions ``h(x, t) ≥ 0``, their relative degree (Def. 1) and their linearizations.

Every barrier linearizes to an affine ``ψ̃_0(x) = G · x[idx] + e`` at each nominal state
(Eq. (19) for the circle's tangent half-plane), vectorized over the whole horizon. A barrier
may depend on time ``t`` and on run-time parameters ``p`` (:class:`World`): prediction step
``k`` of the step taken at time ``t`` is linearized with the geometry at ``t + k·Δt``.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping, Sequence
from functools import cached_property
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from impc_framework.errors import SpecError
from impc_framework.model.system import System
from impc_framework.model.world import World, evaluate_over_time
from impc_framework.validate import MAX_MAGNITUDE

LINEARIZATIONS = ("tangent", "taylor")

#: Every barrier shape by its spec ``type``, filled as each :class:`Shape` subclass is defined:
#: the spec loader and the figures dispatch from it, so a new shape is one class.
SHAPES: dict[str, type[Shape]] = {}

# Newton steps of the ellipse's nearest boundary point: enough from any position the box
# allows (the numerical solve stops early; the symbolic one of the merit runs them all).
_NEWTON_STEPS = 60

# The NMPC's smooth polygon barrier gives up at most this fraction of the polygon's size
# (circumradius about the centroid) of clearance; see :attr:`Polygon.nlp_expr`.
POLYGON_SMOOTHING_MARGIN = 0.02


def _position_indices(system: System, position: Sequence[str], field: str) -> np.ndarray:
    unknown = [p for p in position if p not in system.states]
    if unknown or not position:
        raise SpecError(field, list(position), f"must name states among {list(system.states)}")
    return np.array([system.states.index(p) for p in position], dtype=int)


def _entry(value: object, field: str, message: str) -> ca.SX:
    """One geometry number: a finite real or a CasADi expression of ``t`` and the parameters."""
    if isinstance(value, ca.SX):
        if value.numel() != 1:
            raise SpecError(field, str(value), message)
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value):
        raise SpecError(field, value, message)
    return ca.SX(float(value))


def _entries(values: object, size: int, field: str) -> ca.SX:
    """A geometry vector of ``size`` entries (see :func:`_entry`) as a CasADi column."""
    message = f"must be {size} finite numbers (or expressions of t and the parameters)"
    if isinstance(values, np.ndarray):
        values = values.tolist()
    if not isinstance(values, Sequence) or isinstance(values, str) or len(values) != size:
        raise SpecError(field, values, message)
    return ca.vertcat(*(_entry(v, field, message) for v in values))


def _shown(value: object) -> object:
    """A JSON-ready form of a geometry entry: the number, or the expression's text."""
    if isinstance(value, ca.SX):
        return float(value) if value.is_constant() else str(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Sequence) and not isinstance(value, str):
        return [_shown(v) for v in value]
    return value


class Barrier:
    """A safe set ``C(t) = {x : h(x, t, p) ≥ 0}`` with its linearization.

    Parameters
    ----------
    system : System
        The system whose state symbols ``h`` is written in.
    h : casadi.SX
        CasADi expression of the state symbols (and of ``world.t`` and ``world.p``).
    name : str
        Label used in reports and in the CasADi functions' names.
    linearization : {"tangent", "taylor"}
        ``tangent`` (supporting half-plane at the nearest boundary point; shapes only) or
        ``taylor`` (first-order expansion at the nominal state, for any ``h``).
    index : (L,) ndarray of int or None, optional
        The state indices of the linearization's gradient ``G``, in its column order (shapes
        pass their position's); ``None``: the states ``h`` structurally depends on.
    world : World or None, optional
        The time and parameter symbols ``h`` may use; a world without parameters by default.

    Raises
    ------
    SpecError
        For an unknown linearization, ``tangent`` on a barrier that is not a shape, or an
        ``h`` that depends on no state.
    """

    kind = "expression"

    def __init__(
        self,
        system: System,
        h: ca.SX,
        *,
        name: str,
        linearization: str,
        index: np.ndarray | None = None,
        world: World | None = None,
    ) -> None:
        if linearization not in LINEARIZATIONS:
            raise SpecError(
                f"barriers.{name}.linearization",
                linearization,
                f"must be one of {', '.join(LINEARIZATIONS)}",
            )
        if linearization == "tangent" and type(self) is Barrier:
            raise SpecError(
                f"barriers.{name}.linearization",
                linearization,
                "a tangent half-plane needs a shape (circle, ellipse, halfspace, polygon); "
                "use taylor",
            )
        self.system = system
        self.world = world if world is not None else World()
        self.expr = h
        self.name = name
        self.linearization = linearization
        w = self.world
        self.h = ca.Function(f"h_{name}", [system.x, w.t, w.p], [h])
        grad = ca.jacobian(h, system.x)
        # Shapes pass their position indices, in the order of their center/normal.
        self.index = (
            np.asarray(grad.sparsity().get_triplet()[1], dtype=int)
            if index is None
            else np.asarray(index, dtype=int)
        )
        if self.index.size == 0:
            raise SpecError(f"barriers.{name}.h", str(h), "does not depend on any state")
        grad_nz = ca.vertcat(*(grad[0, int(j)] for j in self.index))
        self._taylor = ca.Function(f"taylor_{name}", [system.x, w.t, w.p], [h, grad_nz])
        self._taylor_maps: dict[int, ca.Function] = {}
        self._value_maps: dict[int, ca.Function] = {}

    @cached_property
    def time_varying(self) -> bool:
        """Whether ``h`` depends on time or on a run-time parameter."""
        return self.world.depends(self.expr)

    @property
    def nlp_expr(self) -> ca.SX:
        """The ``h`` the NMPC baseline uses: ``h`` itself unless a shape needs a smooth one."""
        return self.expr

    @cached_property
    def self_linearization(self) -> ca.SX:
        """``ψ̃_0(x | x)``: :meth:`linearize`'s affine function taken at ``x`` and evaluated there.

        An expression of the state, ``world.t`` and ``world.p``. A Taylor expansion at its own
        point is ``h``; shapes with a tangent half-plane override it. The trust region's merit
        is built from it (one CasADi call per merit).
        """
        return self.expr

    def plane_expr(self) -> tuple[ca.SX, ca.SX]:
        """:meth:`linearize` as expressions of the nominal state, time and parameters.

        ``G`` and ``e`` of ``ψ̃_0(x) = G · x[index] + e`` at the nominal state ``system.x``, in
        the symbols of the state, ``world.t`` and ``world.p`` (what the generated controller
        evaluates).

        Returns
        -------
        G : (len(index), 1) SX
        e : (1, 1) SX
        """
        x = self.system.x
        G = ca.vertcat(*(ca.jacobian(self.expr, x[int(j)]) for j in self.index))
        return G, self.expr - ca.dot(G, x[self.index.tolist()])

    def _world_args(
        self, K: int, times: np.ndarray | float | None, params: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Times ``(1, K)`` and parameters ``(n_p, K)`` for a mapped CasADi call."""
        t = np.zeros(K) if times is None else np.broadcast_to(np.asarray(times, float), (K,))
        p = self.world.defaults if params is None else np.asarray(params, dtype=float)
        P = np.tile(p.reshape(-1, 1), (1, K)) if p.ndim == 1 else p.T
        return t[None, :], P

    def values(
        self,
        X: np.ndarray,
        times: np.ndarray | float | None = None,
        params: np.ndarray | None = None,
    ) -> np.ndarray:
        """True ``h(x_k, t_k, p)`` at states ``X: (K, n)`` → ``(K,)``.

        Parameters
        ----------
        X : (K, n) ndarray
            The states (one ``(n,)`` state is ``K = 1``).
        times : float, (K,) ndarray or None, optional
            One time or one per state, in s; ``None`` is 0.
        params : (n_p,) or (K, n_p) ndarray or None, optional
            One parameter vector or one row per state; ``None``: the world's defaults.

        Returns
        -------
        (K,) ndarray
            ``h`` at each state.
        """
        X = np.atleast_2d(X)
        K = X.shape[0]
        if K not in self._value_maps:
            self._value_maps[K] = self.h.map(K)
        return np.asarray(self._value_maps[K](X.T, *self._world_args(K, times, params))).ravel()

    def linearize(
        self,
        Xbar: np.ndarray,
        times: np.ndarray | None = None,
        params: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Affine ``ψ̃_0(x) = G[k] · x[index] + e[k]`` at each nominal state ``Xbar: (K, n)``.

        The first-order Taylor expansion of ``h`` at ``x̄_k``, with the world at
        ``times[k]``; shapes with ``tangent`` linearize to a supporting half-plane instead.

        Parameters
        ----------
        Xbar : (K, n) ndarray
            The nominal states.
        times : (K,) ndarray or None, optional
            The time of each row, in s; ``None`` is 0.
        params : (n_p,) or (K, n_p) ndarray or None, optional
            One parameter vector or one row per state; ``None``: the world's defaults.

        Returns
        -------
        G : (K, L) ndarray
            The gradient rows, ``L = len(index)``, columns in the order of :attr:`index`.
        e : (K,) ndarray
            The offsets.
        """
        K = Xbar.shape[0]
        if K not in self._taylor_maps:
            self._taylor_maps[K] = self._taylor.map(K)
        hval, grad = self._taylor_maps[K](Xbar.T, *self._world_args(K, times, params))
        G = np.asarray(grad).T
        e = np.asarray(hval).ravel() - np.einsum("kl,kl->k", G, Xbar[:, self.index])
        return G, e

    def describe(self) -> dict[str, object]:
        """A JSON-ready description for reports.

        Returns
        -------
        dict of str to object
            ``type``, ``name``, ``h`` (the expression's text), ``linearization`` and
            ``time_varying``; shapes add their geometry (numbers at ``t = 0``, or the
            expressions as written when it moves) and ``position``.
        """
        return {
            "type": self.kind,
            "name": self.name,
            "h": str(self.expr),
            "linearization": self.linearization,
            "time_varying": self.time_varying,
        }


class Shape(Barrier):
    """A barrier given by geometry numbers that may be expressions of ``t`` and parameters.

    Subclasses pass their geometry as CasADi columns (``fields``) and implement
    :meth:`_expression` (the symbolic ``h``), :meth:`_invalid` (which evaluated geometries
    are invalid) and :meth:`_supporting` (the half-planes at nominal positions). Geometry that
    moves is checked every time it is evaluated, constant geometry once. A subclass that sets
    ``kind`` is registered in :data:`SHAPES` under it.

    Parameters
    ----------
    system : System
        The system whose states hold the position.
    position : sequence of str
        The states of the position ``p`` the geometry is drawn in, in the order of its
        coordinates.
    fields : Mapping[str, casadi.SX]
        The geometry by spec key, each a CasADi column of numbers or expressions of ``t`` and
        the parameters.
    raw : Mapping[str, object]
        The geometry as given, by the same keys, for error messages and :meth:`describe`.
    name : str
        Label used in reports.
    linearization : {"tangent", "taylor"}
        ``tangent``: the supporting half-plane at the boundary point nearest the nominal
        position (Eq. (19) for the circle); ``taylor``: the first-order expansion of ``h``.
    world : World or None
        The time and parameter symbols the geometry may use; ``None`` for a world without
        parameters.

    Raises
    ------
    SpecError
        For a position that names no state or an unknown one, or geometry that is invalid at
        ``t = 0`` with the default parameters (including numbers beyond ±1e15).
    """

    _scalars: tuple[str, ...] = ()  # fields that are one number, evaluated as ``(K,)``
    #: Geometry keys of the spec's barrier entry, each a keyword of the constructor.
    spec_keys: ClassVar[tuple[str, ...]] = ()
    #: Geometry keys that may be left out (the constructor's default applies).
    optional_keys: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "kind" in cls.__dict__:
            SHAPES[cls.kind] = cls

    def __init__(
        self,
        system: System,
        position: Sequence[str],
        fields: Mapping[str, ca.SX],
        raw: Mapping[str, object],
        *,
        name: str,
        linearization: str,
        world: World | None,
    ) -> None:
        world = world if world is not None else World()
        idx = _position_indices(system, position, f"barriers.{name}.position")
        self.position = tuple(position)
        self._raw = dict(raw)
        self._fields = {key: (value.numel(), value) for key, value in fields.items()}
        flat = ca.vertcat(*fields.values())
        self._geometry_fn = world.function(f"geometry_{name}", [flat])
        self.geometry_varies = world.depends(flat)
        self._geometry_maps: dict[int, object] = {}
        # The last evaluation, by its arguments: the iterations of one time step all ask for
        # the same times and parameters.
        self._last: tuple[bytes, dict[str, np.ndarray]] | None = None
        self.name = name
        self._static = {k: v[0] for k, v in self.geometry(np.zeros(1), world.defaults).items()}
        h = self._expression(fields, system.x[idx.tolist()])
        super().__init__(system, h, name=name, linearization=linearization, index=idx, world=world)

    def geometry(
        self, times: np.ndarray, params: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """The geometry at ``times: (K,)``: each field as an array ``(K, *field shape)``.

        Parameters
        ----------
        times : (K,) ndarray
            The times, in s (a scalar is one time).
        params : (n_p,) or (K, n_p) ndarray or None, optional
            One parameter vector or one row per time; ``None``: the world's defaults.

        Returns
        -------
        dict of str to ndarray
            Each field by spec key: ``(K,)`` for a number (a radius, an offset, an angle),
            ``(K, L)`` for a vector, ``(K, M, 2)`` for a polygon's vertices
            (counter-clockwise). Constant geometry is broadcast (read-only).

        Raises
        ------
        SpecError
            Naming the field and the first time at which the geometry is invalid (or beyond
            ±1e15).
        """
        times = np.atleast_1d(np.asarray(times, dtype=float))
        K = times.size
        if not self.geometry_varies and hasattr(self, "_static"):
            return {k: np.broadcast_to(v, (K, *np.shape(v))) for k, v in self._static.items()}
        params = self.world.defaults if params is None else np.asarray(params, dtype=float)
        memo = times.tobytes() + b"|" + params.tobytes()
        if self._last is not None and self._last[0] == memo:
            return self._last[1]
        (flat,) = evaluate_over_time(self._geometry_fn, times, params, self._geometry_maps)
        out, start = {}, 0
        for key, (size, _) in self._fields.items():
            out[key] = self._shape_field(key, flat[:, start : start + size])
            start += size
        bad, key, message = self._invalid(out)
        for field, values in out.items():
            # A centre at 1e200 squares to h = inf, which every comparison then called safe.
            huge = ~(np.abs(values.reshape(K, -1)) <= MAX_MAGNITUDE).all(axis=1)
            if huge.any() and not np.any(bad):
                bad, key, message = huge, field, f"must be finite and within ±{MAX_MAGNITUDE:g}"
        if np.any(bad):
            # At construction (the static geometry) no time is named: the spec is wrong as is.
            when = (f" at t = {times[np.argmax(bad)]:g}" if hasattr(self, "_static") else "") + (
                f" with parameters {params.tolist()}" if params.size else ""
            )
            raise self._fail(key, self._raw[key], message + when)
        self._last = (memo, out)
        return out

    def _shape_field(self, key: str, column: np.ndarray) -> np.ndarray:
        """A field's ``(K, size)`` block in its own shape; scalars become ``(K,)``."""
        return column[:, 0] if column.shape[1] == 1 and key in self._scalars else column

    def _invalid(self, geometry: Mapping[str, np.ndarray]) -> tuple[np.ndarray, str, str]:
        """Which of ``K`` evaluated geometries are invalid ``(K,)``, the field to blame, why."""
        raise NotImplementedError

    def _expression(self, fields: Mapping[str, ca.SX], p: ca.SX) -> ca.SX:
        raise NotImplementedError

    def _supporting(
        self, P: np.ndarray, geometry: Mapping[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """``G: (K, L)``, ``e: (K,)`` at positions ``P: (K, L)``; each geometry field is
        one per row ``(K, …)`` or one for all rows (its own shape)."""
        raise NotImplementedError

    @cached_property
    def self_linearization(self) -> ca.SX:
        if self.linearization == "taylor":
            return self.expr
        fields = {key: value for key, (_, value) in self._fields.items()}
        return self._supporting_at_itself(fields, self.system.x[self.index.tolist()])

    def _supporting_at_itself(self, fields: Mapping[str, ca.SX], p: ca.SX) -> ca.SX:
        """The supporting half-plane at the position ``p`` evaluated at ``p``; ``h`` itself
        for shapes whose half-plane there passes through ``h(p)`` (halfspace, polygon)."""
        return self.expr

    def plane_expr(self) -> tuple[ca.SX, ca.SX]:
        if self.linearization == "taylor":
            return super().plane_expr()
        fields = {key: value for key, (_, value) in self._fields.items()}
        return self._supporting_expr(fields, self.system.x[self.index.tolist()])

    def _supporting_expr(self, fields: Mapping[str, ca.SX], p: ca.SX) -> tuple[ca.SX, ca.SX]:
        """:meth:`_supporting` at one symbolic position ``p``: ``(G, e)`` as SX."""
        raise NotImplementedError

    def outline(
        self, geometry: Mapping[str, np.ndarray], box: tuple[float, float, float, float]
    ) -> tuple[str, tuple, dict[str, Any]] | None:
        """How the unsafe set of one instant's ``geometry`` is drawn in its plane.

        The plane is that of :attr:`position`.

        Parameters
        ----------
        geometry : Mapping[str, ndarray]
            One instant's geometry: each field of :meth:`geometry` at one row.
        box : tuple of (float, float, float, float)
            The view ``(x_min, x_max, y_min, y_max)``; an unbounded set is clipped to it.

        Returns
        -------
        tuple of (str, tuple, dict) or None
            ``(name, args, kwargs)`` of the matplotlib patch
            (``matplotlib.patches.<name>(*args, **kwargs)``), or ``None`` when nothing of it
            lies in ``box``.
        """
        raise NotImplementedError

    def extent(self, geometry: Mapping[str, np.ndarray]) -> np.ndarray | None:
        """Corners ``(2, 2)`` (min, max) of the unsafe set's bounding box in its plane.

        The plane is that of :attr:`position`.

        Parameters
        ----------
        geometry : Mapping[str, ndarray]
            One instant's geometry (see :meth:`outline`).

        Returns
        -------
        (2, 2) ndarray or None
            Row 0 the lower corner, row 1 the upper; ``None`` for an unbounded set.
        """
        return None

    def anchor(self, geometry: Mapping[str, np.ndarray]) -> np.ndarray | None:
        """Where a label of the drawn set goes: its centre.

        Parameters
        ----------
        geometry : Mapping[str, ndarray]
            One instant's geometry (see :meth:`outline`).

        Returns
        -------
        (2,) ndarray or None
            The centre (a polygon's: the mean of its vertices); ``None`` for a set without
            one (a half-plane).
        """
        return None

    def _fail(self, key: str, value: object, message: str) -> SpecError:
        return SpecError(f"barriers.{self.name}.{key}", _shown(value), message)

    def linearize(
        self,
        Xbar: np.ndarray,
        times: np.ndarray | None = None,
        params: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Supporting half-planes at the nominal positions, each row's geometry at its time.

        With ``linearization: taylor`` this is :meth:`Barrier.linearize`. Constant geometry
        ignores ``times`` and ``params``.

        Parameters
        ----------
        Xbar : (K, n) ndarray
            The nominal states.
        times : (K,) ndarray or None, optional
            The time of each row, in s; ``None`` is 0.
        params : (n_p,) or (K, n_p) ndarray or None, optional
            One parameter vector or one row per state; ``None``: the world's defaults.

        Returns
        -------
        G : (K, L) ndarray
            The half-planes' normals (scaled), ``L = len(position)``.
        e : (K,) ndarray
            Their offsets: ``ψ̃_0(x) = G[k] · x[index] + e[k]``.

        Raises
        ------
        SpecError
            When moving geometry is invalid at one of the times.
        """
        if self.linearization == "taylor":
            return super().linearize(Xbar, times, params)
        if not self.geometry_varies:
            # Unbatched constant geometry: the supporting maps broadcast it (hot loop).
            return self._supporting(Xbar[:, self.index], self._static)
        times = np.zeros(Xbar.shape[0]) if times is None else times
        return self._supporting(Xbar[:, self.index], self.geometry(times, params))

    def describe(self) -> dict[str, object]:
        geometry = {
            key: (np.asarray(value).tolist() if not self.geometry_varies else _shown(raw))
            for (key, value), raw in zip(
                self._static.items(), (self._raw[k] for k in self._static), strict=True
            )
        }
        return {**super().describe(), **geometry, "position": list(self.position)}


class Circle(Shape):
    """``h = ‖p − c‖² − r²``: outside a disc (or ball) of radius ``r`` around ``c``.

    Its tangent linearization is Eq. (19): the half-plane through the boundary point nearest
    the nominal position.

    Parameters
    ----------
    system : System
        The system whose states hold the position.
    center : sequence of (float or casadi.SX)
        The centre ``c``, one entry per coordinate of ``position``; numbers or expressions
        of ``t`` and the parameters.
    radius : float or casadi.SX
        The radius ``r`` > 0, a number or an expression.
    position : sequence of str
        The states of the position ``p`` (any number of them).
    name : str
        Label used in reports.
    linearization : {"tangent", "taylor"}, optional
        The tangent half-plane (Eq. (19)), or the Taylor expansion of ``h``.
    world : World or None, optional
        The symbols the geometry may use.

    Raises
    ------
    SpecError
        For a centre of the wrong length, a radius that is not positive, or non-finite
        geometry.
    """

    kind = "circle"
    spec_keys = ("center", "radius")
    _scalars = ("radius",)

    def __init__(
        self,
        system: System,
        center: Sequence[float | ca.SX],
        radius: float | ca.SX,
        position: Sequence[str],
        *,
        name: str,
        linearization: str = "tangent",
        world: World | None = None,
    ) -> None:
        fields = {
            "center": _entries(center, len(position), f"barriers.{name}.center"),
            "radius": _entry(radius, f"barriers.{name}.radius", "must be a positive number"),
        }
        super().__init__(
            system,
            position,
            fields,
            {"center": center, "radius": radius},
            name=name,
            linearization=linearization,
            world=world,
        )

    @property
    def center(self) -> np.ndarray:
        """The centre at ``t = 0`` with the default parameters."""
        return np.asarray(self._static["center"])

    @property
    def radius(self) -> float:
        """The radius at ``t = 0`` with the default parameters."""
        return float(self._static["radius"])

    def _invalid(self, geometry: Mapping[str, np.ndarray]) -> tuple[np.ndarray, str, str]:
        return ~(geometry["radius"] > 0), "radius", "must be a positive number"

    def outline(
        self, geometry: Mapping[str, np.ndarray], box: tuple[float, float, float, float]
    ) -> tuple[str, tuple, dict[str, Any]] | None:
        return "Circle", (geometry["center"], geometry["radius"]), {}

    def extent(self, geometry: Mapping[str, np.ndarray]) -> np.ndarray | None:
        half = np.full(2, geometry["radius"])
        return np.vstack([geometry["center"] - half, geometry["center"] + half])

    def anchor(self, geometry: Mapping[str, np.ndarray]) -> np.ndarray | None:
        return np.asarray(geometry["center"])

    def _expression(self, fields: Mapping[str, ca.SX], p: ca.SX) -> ca.SX:
        d = p - fields["center"]
        return ca.dot(d, d) - fields["radius"] ** 2

    def _supporting_at_itself(self, fields: Mapping[str, ca.SX], p: ca.SX) -> ca.SX:
        """Eq. (19) at its own point: ``r (‖p − c‖ − r)`` (``−r²`` at the centre too)."""
        r = fields["radius"]
        return r * (ca.norm_2(p - fields["center"]) - r)

    def _supporting_expr(self, fields: Mapping[str, ca.SX], p: ca.SX) -> tuple[ca.SX, ca.SX]:
        C, r = fields["center"], fields["radius"]
        d = p - C
        norm = ca.norm_2(d)
        centre = norm <= 1e-12
        d = ca.if_else(centre, ca.DM.eye(p.numel())[:, 0], d)
        G = r * d / ca.if_else(centre, 1.0, norm)
        return G, -ca.dot(G, C) - r**2

    def _supporting(
        self, P: np.ndarray, geometry: Mapping[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (19): ``(p̃ − c)ᵀ(p − c) − r²`` with ``p̃`` the boundary point nearest ``p̄``."""
        C, r = geometry["center"], geometry["radius"]
        d = P - C
        # einsum and a test before any np.where: this runs at every iteration (12 → 5 µs).
        norm = np.sqrt(np.einsum("kl,kl->k", d, d))[:, None]
        if norm.min(initial=np.inf) <= 1e-12:
            # At the centre every direction is nearest; any fixed one gives a valid half-plane.
            d = np.where(norm > 1e-12, d, np.eye(1, d.shape[1]))
            norm = np.where(norm > 1e-12, norm, 1.0)
        if C.ndim == 1:  # one circle for all rows: the products are plain matrix ones
            G = r * d / norm
            return G, -(G @ C) - r**2
        G = r[:, None] * d / norm
        return G, -np.einsum("kl,kl->k", G, C) - r**2


def _rotations(angle: np.ndarray | float) -> np.ndarray:
    """World → body rotations ``(K, 2, 2)`` for angles ``(K,)`` (rad), ``(2, 2)`` for one."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


class Ellipse(Shape):
    """``h = (d₁/a)² + (d₂/b)² − 1`` with ``d = R(−angle)(p − c)``: outside an ellipse.

    Its tangent linearization is the half-plane ``∇h(p̃)ᵀ(p − p̃) / 2`` at the boundary point
    ``p̃`` nearest the nominal position (:meth:`nearest_boundary_point`).

    Parameters
    ----------
    system : System
        The system whose states hold the position.
    center : sequence of (float or casadi.SX)
        The centre ``c``, two entries.
    semi_axes : sequence of (float or casadi.SX)
        The semi-axes ``(a, b)`` > 0, along the ellipse's own axes.
    position : sequence of str
        The two states of the position ``p``.
    angle : float or casadi.SX, optional
        The rotation of the first axis from the first coordinate, in rad.
    name : str
        Label used in reports.
    linearization : {"tangent", "taylor"}, optional
        The tangent half-plane, or the Taylor expansion of ``h``.
    world : World or None, optional
        The symbols the geometry may use.

    Raises
    ------
    SpecError
        For a position of other than 2 states, entries of the wrong length, a semi-axis
        that is not positive, or non-finite geometry.
    """

    kind = "ellipse"
    spec_keys = ("center", "semi_axes", "angle")
    optional_keys = ("angle",)
    _scalars = ("angle",)

    def __init__(
        self,
        system: System,
        center: Sequence[float | ca.SX],
        semi_axes: Sequence[float | ca.SX],
        position: Sequence[str],
        *,
        angle: float | ca.SX = 0.0,
        name: str,
        linearization: str = "tangent",
        world: World | None = None,
    ) -> None:
        if len(position) != 2:
            raise SpecError(f"barriers.{name}.position", list(position), "an ellipse needs 2")
        fields = {
            "center": _entries(center, 2, f"barriers.{name}.center"),
            "semi_axes": _entries(semi_axes, 2, f"barriers.{name}.semi_axes"),
            "angle": _entry(angle, f"barriers.{name}.angle", "must be a number (rad)"),
        }
        super().__init__(
            system,
            position,
            fields,
            {"center": center, "semi_axes": semi_axes, "angle": angle},
            name=name,
            linearization=linearization,
            world=world,
        )

    @property
    def center(self) -> np.ndarray:
        """The centre at ``t = 0`` with the default parameters."""
        return np.asarray(self._static["center"])

    @property
    def semi_axes(self) -> np.ndarray:
        """The semi-axes at ``t = 0`` with the default parameters."""
        return np.asarray(self._static["semi_axes"])

    @property
    def angle(self) -> float:
        """The angle (rad) at ``t = 0`` with the default parameters."""
        return float(self._static["angle"])

    def _invalid(self, geometry: Mapping[str, np.ndarray]) -> tuple[np.ndarray, str, str]:
        return np.any(geometry["semi_axes"] <= 0, axis=1), "semi_axes", "must be positive"

    def outline(
        self, geometry: Mapping[str, np.ndarray], box: tuple[float, float, float, float]
    ) -> tuple[str, tuple, dict[str, Any]] | None:
        a, b = geometry["semi_axes"]
        return (
            "Ellipse",
            (geometry["center"], 2 * a, 2 * b),
            {"angle": np.degrees(geometry["angle"])},
        )

    def extent(self, geometry: Mapping[str, np.ndarray]) -> np.ndarray | None:
        a, b = geometry["semi_axes"]
        c, s = np.cos(geometry["angle"]), np.sin(geometry["angle"])
        half = np.hypot([a * c, a * s], [b * s, b * c])
        return np.vstack([geometry["center"] - half, geometry["center"] + half])

    def anchor(self, geometry: Mapping[str, np.ndarray]) -> np.ndarray | None:
        return np.asarray(geometry["center"])

    def _expression(self, fields: Mapping[str, ca.SX], p: ca.SX) -> ca.SX:
        c, s = ca.cos(fields["angle"]), ca.sin(fields["angle"])
        d = p - fields["center"]
        local = ca.vertcat(c * d[0] + s * d[1], -s * d[0] + c * d[1])
        a = fields["semi_axes"]
        return (local[0] / a[0]) ** 2 + (local[1] / a[1]) ** 2 - 1

    def nearest_boundary_point(
        self, P: np.ndarray, geometry: Mapping[str, np.ndarray] | None = None
    ) -> np.ndarray:
        """Boundary points nearest to positions ``P: (K, 2)``, by a safeguarded Newton solve.

        In the ellipse frame the nearest point is ``a_i² y_i / (t + a_i²)`` where ``t`` solves
        ``Σ (a_i y_i / (t + a_i²))² = 1``, a convex decreasing function of ``t > −min a_i²``
        (at most 60 Newton steps, each kept above that pole).

        Parameters
        ----------
        P : (K, 2) ndarray
            The positions.
        geometry : Mapping[str, ndarray] or None, optional
            Each row's ellipse, as :meth:`geometry` returns it, or one ellipse for all rows;
            ``None``: the one at ``t = 0`` with the default parameters.

        Returns
        -------
        (K, 2) ndarray
            The nearest boundary points.
        """
        geometry = geometry or self._static
        C, axes = geometry["center"], geometry["semi_axes"]
        rot = _rotations(geometry["angle"])
        Y = (rot @ (P - C)[..., None])[..., 0]
        a2 = axes**2
        Y = np.where(np.linalg.norm(Y, axis=1, keepdims=True) > 1e-12, Y, [1e-12, 0.0])
        lower = -a2.min(axis=-1)
        t = np.zeros(Y.shape[0])
        for _ in range(_NEWTON_STEPS):
            r = axes * Y / (t[:, None] + a2)
            F = np.sum(r**2, axis=1) - 1.0
            dF = -2.0 * np.sum(r**2 / (t[:, None] + a2), axis=1)
            step = F / dF
            t_new = t - step
            # Newton may jump past the pole at −min a²; stay halfway to it instead.
            t = np.where(t_new > lower, t_new, 0.5 * (t + lower))
            if np.all(np.abs(step) < 1e-13 * (1.0 + np.abs(t))):
                break
        local = a2 * Y / (t[:, None] + a2)
        return (np.swapaxes(rot, -1, -2) @ local[..., None])[..., 0] + C

    @staticmethod
    def _nearest_local(fields: Mapping[str, ca.SX], p: ca.SX) -> tuple[ca.SX, ca.SX]:
        """``(p − c)`` and its nearest boundary point, both in the ellipse frame:
        :meth:`nearest_boundary_point`'s safeguarded Newton solve, unrolled for all its steps
        (converged steps change nothing)."""
        c, s = ca.cos(fields["angle"]), ca.sin(fields["angle"])
        d = p - fields["center"]
        y = ca.vertcat(c * d[0] + s * d[1], -s * d[0] + c * d[1])
        Y = ca.if_else(ca.norm_2(y) > 1e-12, y, ca.DM([1e-12, 0.0]))
        axes = fields["semi_axes"]
        a2 = axes**2
        lower = -ca.fmin(a2[0], a2[1])
        t = ca.SX(0.0)
        for _ in range(_NEWTON_STEPS):
            r = axes * Y / (t + a2)
            F = ca.sumsqr(r) - 1.0
            dF = -2.0 * ca.sum1(r**2 / (t + a2))
            t_new = t - F / dF
            t = ca.if_else(t_new > lower, t_new, 0.5 * (t + lower))
        return y, a2 * Y / (t + a2)

    def _supporting_at_itself(self, fields: Mapping[str, ca.SX], p: ca.SX) -> ca.SX:
        """``∇h(p̃)ᵀ(p − p̃) / 2`` at ``p`` (:meth:`_nearest_local`)."""
        y, local = self._nearest_local(fields, p)
        return ca.dot(local / fields["semi_axes"] ** 2, y - local)

    def _supporting_expr(self, fields: Mapping[str, ca.SX], p: ca.SX) -> tuple[ca.SX, ca.SX]:
        _, local = self._nearest_local(fields, p)
        c, s = ca.cos(fields["angle"]), ca.sin(fields["angle"])
        g = local / fields["semi_axes"] ** 2
        G = ca.vertcat(c * g[0] - s * g[1], s * g[0] + c * g[1])
        tilde = ca.vertcat(c * local[0] - s * local[1], s * local[0] + c * local[1])
        return G, -ca.dot(G, tilde + fields["center"])

    def _supporting(
        self, P: np.ndarray, geometry: Mapping[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Supporting half-plane ``∇h(p̃)ᵀ(p − p̃) / 2`` at the nearest boundary point ``p̃``."""
        tilde = self.nearest_boundary_point(P, geometry)
        rot = _rotations(geometry["angle"])
        local = (rot @ (tilde - geometry["center"])[..., None])[..., 0]
        G = (np.swapaxes(rot, -1, -2) @ (local / geometry["semi_axes"] ** 2)[..., None])[..., 0]
        return G, -np.sum(G * tilde, axis=1)


def clip_halfplane(
    box: tuple[float, float, float, float], normal: np.ndarray, offset: float
) -> np.ndarray:
    """The polygon ``{p ∈ box : normal·p − offset ≤ 0}`` (the unsafe side), ``(V, 2)``.

    One Sutherland–Hodgman pass of the box's corners against the line ``h = 0``.

    Parameters
    ----------
    box : tuple of (float, float, float, float)
        ``(x_min, x_max, y_min, y_max)``.
    normal : (2,) ndarray
        The half-plane's normal ``n`` (pointing to the safe side).
    offset : float
        Its offset: ``h = n · p − offset``.

    Returns
    -------
    (V, 2) ndarray
        The vertices in the box's order (counter-clockwise); ``V < 3`` when the unsafe side
        misses the box.
    """
    x0, x1, y0, y1 = box
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    h = corners @ normal - offset
    out = []
    for k in range(4):
        p, q, hp, hq = corners[k], corners[(k + 1) % 4], h[k], h[(k + 1) % 4]
        if hp <= 0:
            out.append(p)
        if (hp < 0 < hq) or (hq < 0 < hp):
            out.append(p + (q - p) * hp / (hp - hq))
    return np.array(out).reshape(-1, 2)


class Halfspace(Shape):
    """``h = normal · p − offset``: already affine, so every linearization is exact.

    Parameters
    ----------
    system : System
        The system whose states hold the position.
    normal : sequence of (float or casadi.SX)
        The normal ``n``, one entry per coordinate of ``position``, not zero; it points to
        the safe side.
    offset : float or casadi.SX
        The offset.
    position : sequence of str
        The states of the position ``p`` (any number of them).
    name : str
        Label used in reports.
    linearization : {"tangent", "taylor"}, optional
        Either gives ``h`` itself.
    world : World or None, optional
        The symbols the geometry may use.

    Raises
    ------
    SpecError
        For a normal of the wrong length or zero, or non-finite geometry.
    """

    kind = "halfspace"
    spec_keys = ("normal", "offset")
    _scalars = ("offset",)

    def __init__(
        self,
        system: System,
        normal: Sequence[float | ca.SX],
        offset: float | ca.SX,
        position: Sequence[str],
        *,
        name: str,
        linearization: str = "tangent",
        world: World | None = None,
    ) -> None:
        fields = {
            "normal": _entries(normal, len(position), f"barriers.{name}.normal"),
            "offset": _entry(offset, f"barriers.{name}.offset", "must be a number"),
        }
        super().__init__(
            system,
            position,
            fields,
            {"normal": normal, "offset": offset},
            name=name,
            linearization=linearization,
            world=world,
        )

    @property
    def normal(self) -> np.ndarray:
        """The normal at ``t = 0`` with the default parameters."""
        return np.asarray(self._static["normal"])

    @property
    def offset(self) -> float:
        """The offset at ``t = 0`` with the default parameters."""
        return float(self._static["offset"])

    def _invalid(self, geometry: Mapping[str, np.ndarray]) -> tuple[np.ndarray, str, str]:
        return ~np.any(geometry["normal"] != 0, axis=1), "normal", "must not be zero"

    def outline(
        self, geometry: Mapping[str, np.ndarray], box: tuple[float, float, float, float]
    ) -> tuple[str, tuple, dict[str, Any]] | None:
        polygon = clip_halfplane(box, geometry["normal"], geometry["offset"])
        return None if len(polygon) < 3 else ("Polygon", (polygon,), {"closed": True})

    def _expression(self, fields: Mapping[str, ca.SX], p: ca.SX) -> ca.SX:
        return ca.dot(fields["normal"], p) - fields["offset"]

    def _supporting_expr(self, fields: Mapping[str, ca.SX], p: ca.SX) -> tuple[ca.SX, ca.SX]:
        return fields["normal"], -fields["offset"]

    def _supporting(
        self, P: np.ndarray, geometry: Mapping[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        K = P.shape[0]
        normal = np.broadcast_to(geometry["normal"], (K, P.shape[1]))
        return normal.copy(), -np.broadcast_to(geometry["offset"], (K,)).astype(float)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The z-component of the cross product of 2-D vectors along the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def polygon_projection(P: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest boundary points, signed distances and supporting normals of convex polygons.

    Parameters
    ----------
    P : (K, 2) ndarray
        Positions.
    V : (K, M, 2) or (M, 2) ndarray
        Each row's polygon, or one for all rows, vertices counter-clockwise.

    Returns
    -------
    nearest : (K, 2) ndarray
        The boundary point nearest each position.
    distance : (K,) ndarray
        Signed distance, positive outside.
    normal : (K, 2) ndarray
        Unit outward normal of a supporting line through ``nearest``: the direction from
        ``nearest`` to an outside position, else the outward normal of the nearest edge.
    """
    P = np.atleast_2d(np.asarray(P, dtype=float))
    V = np.broadcast_to(V, (P.shape[0], *np.shape(V)[-2:]))
    E = np.roll(V, -1, axis=1) - V
    W = P[:, None, :] - V
    along = np.clip(np.sum(W * E, axis=2) / np.sum(E * E, axis=2), 0.0, 1.0)
    feet = V + along[..., None] * E
    gaps = np.linalg.norm(P[:, None, :] - feet, axis=2)
    edge = np.argmin(gaps, axis=1)
    rows = np.arange(P.shape[0])
    nearest = feet[rows, edge]
    outward = np.stack([E[..., 1], -E[..., 0]], axis=-1) / np.linalg.norm(E, axis=2)[..., None]
    side = np.sum(outward * W, axis=2)
    outside = side.max(axis=1) > 0
    gap = gaps[rows, edge]
    distance = np.where(outside, gap, side.max(axis=1))
    away = (P - nearest) / np.where(gap > 1e-12, gap, 1.0)[:, None]
    normal = np.where((outside & (gap > 1e-12))[:, None], away, outward[rows, edge])
    return nearest, distance, normal


class Polygon(Shape):
    """Outside a convex polygon: ``h`` is the signed distance to its boundary (positive outside).

    The linearization is the supporting half-plane ``n · (p − p̃)`` at the boundary point
    ``p̃`` nearest the nominal position, as the circle's tangent line of Eq. (19)
    generalizes; it equals ``h`` at the nominal position and lies below it everywhere
    (``h`` is convex outside and the half-plane supports the polygon).

    Parameters
    ----------
    system : System
        The system whose states hold the position.
    vertices : sequence of [x, y] pairs of (float or casadi.SX)
        At least 3 corners, in either orientation (the one at ``t = 0`` decides for all
        times); numbers or expressions of ``t`` and the parameters. They must stay a convex
        polygon without repeated or collinear points (checked whenever they are evaluated).
    position : sequence of str
        The two states of the position ``p``.
    name : str
        Label used in reports.
    linearization : {"tangent", "taylor"}, optional
        The supporting half-plane, or the Taylor expansion of ``h``.
    world : World or None, optional
        The symbols the geometry may use.

    Raises
    ------
    SpecError
        For a position of other than 2 states, fewer than 3 vertices, a vertex that is not a
        pair of finite numbers or expressions, or corners that are not a convex polygon.
    """

    kind = "polygon"
    spec_keys = ("vertices",)

    def __init__(
        self,
        system: System,
        vertices: Sequence[Sequence[float | ca.SX]],
        position: Sequence[str],
        *,
        name: str,
        linearization: str = "tangent",
        world: World | None = None,
    ) -> None:
        field = f"barriers.{name}.vertices"
        if len(position) != 2:
            raise SpecError(f"barriers.{name}.position", list(position), "a polygon needs 2")
        if (
            not isinstance(vertices, Sequence | np.ndarray)
            or isinstance(vertices, str)
            or len(vertices) < 3
        ):
            raise SpecError(field, _shown(vertices), "must be a list of at least 3 [x, y] points")
        points = [_entries(v, 2, f"{field}[{i}]") for i, v in enumerate(vertices)]
        world = world if world is not None else World()
        # The orientation at t = 0 decides for all times: a polygon that turns itself
        # inside out on the way is invalid then (no longer convex in that order).
        V0 = np.asarray(world.function("corners", [ca.vertcat(*points)])(0.0, world.defaults))
        V0 = V0.reshape(-1, 2)
        self._ccw = bool(np.sum(_cross(V0, np.roll(V0, -1, axis=0))) >= 0)
        super().__init__(
            system,
            position,
            {"vertices": ca.vertcat(*points)},
            {"vertices": vertices},
            name=name,
            linearization=linearization,
            world=world,
        )

    def _shape_field(self, key: str, column: np.ndarray) -> np.ndarray:
        V = column.reshape(column.shape[0], -1, 2)
        return V if self._ccw else V[:, ::-1]

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "h": "signed distance to the polygon (positive outside)"}

    @property
    def vertices(self) -> np.ndarray:
        """Vertices ``(M, 2)`` at ``t = 0`` with the default parameters, counter-clockwise."""
        return np.asarray(self._static["vertices"])

    def _invalid(self, geometry: Mapping[str, np.ndarray]) -> tuple[np.ndarray, str, str]:
        V = geometry["vertices"]  # (K, M, 2), counter-clockwise when valid
        E = np.roll(V, -1, axis=1) - V
        turns = _cross(E, np.roll(E, -1, axis=1))
        scale = np.max(np.abs(V - V.mean(axis=1, keepdims=True)), axis=(1, 2)) ** 2
        bad = np.any(np.linalg.norm(E, axis=2) ** 2 <= 1e-24 * scale[:, None], axis=1) | np.any(
            turns <= 1e-12 * scale[:, None], axis=1
        )
        return (
            bad,
            "vertices",
            "must be the corners of a convex polygon in order, without repeated or collinear "
            "points",
        )

    def outline(
        self, geometry: Mapping[str, np.ndarray], box: tuple[float, float, float, float]
    ) -> tuple[str, tuple, dict[str, Any]] | None:
        return "Polygon", (geometry["vertices"],), {"closed": True}

    def extent(self, geometry: Mapping[str, np.ndarray]) -> np.ndarray | None:
        V = geometry["vertices"]
        return np.vstack([V.min(axis=0), V.max(axis=0)])

    def anchor(self, geometry: Mapping[str, np.ndarray]) -> np.ndarray | None:
        return geometry["vertices"].mean(axis=0)

    def _edges(self, fields: Mapping[str, ca.SX]) -> list[tuple[ca.SX, ca.SX]]:
        """Vertex pairs ``(a, b)`` of each edge, counter-clockwise."""
        flat = fields["vertices"]
        corners = [flat[2 * i : 2 * i + 2] for i in range(flat.numel() // 2)]
        if not self._ccw:
            corners = corners[::-1]
        return [(corners[i], corners[(i + 1) % len(corners)]) for i in range(len(corners))]

    @staticmethod
    def _side(a: ca.SX, b: ca.SX, p: ca.SX) -> ca.SX:
        """Signed distance of ``p`` to the line through edge ``a → b`` (positive outside)."""
        e = b - a
        return ((p[0] - a[0]) * e[1] - (p[1] - a[1]) * e[0]) / ca.norm_2(e)

    def _expression(self, fields: Mapping[str, ca.SX], p: ca.SX) -> ca.SX:
        sides, gaps = [], []
        for a, b in self._edges(fields):
            e = b - a
            along = ca.fmin(ca.fmax(ca.dot(p - a, e) / ca.dot(e, e), 0), 1)
            gaps.append(ca.sumsqr(p - (a + along * e)))
            sides.append(self._side(a, b, p))
        side, gap = sides[0], gaps[0]
        for s, g in zip(sides[1:], gaps[1:], strict=True):
            side, gap = ca.fmax(side, s), ca.fmin(gap, g)
        # Outside: distance to the nearest edge; inside: minus the distance to the nearest
        # edge's line, which for a convex polygon is the largest (least negative) side value.
        return ca.if_else(side > 0, ca.sqrt(gap), side)

    def _supporting_expr(self, fields: Mapping[str, ca.SX], p: ca.SX) -> tuple[ca.SX, ca.SX]:
        """:func:`polygon_projection` for one position: the nearest edge (the first of equal
        gaps), its foot and the supporting normal there."""
        best = None
        side = None
        for a, b in self._edges(fields):
            e = b - a
            along = ca.fmin(ca.fmax(ca.dot(p - a, e) / ca.dot(e, e), 0), 1)
            foot = a + along * e
            gap = ca.norm_2(p - foot)
            outward = ca.vertcat(e[1], -e[0]) / ca.norm_2(e)
            s = ca.dot(outward, p - a)
            side = s if side is None else ca.fmax(side, s)
            if best is None:
                best = (gap, foot, outward)
            else:
                closer = gap < best[0]
                best = tuple(
                    ca.if_else(closer, new, old)
                    for new, old in zip((gap, foot, outward), best, strict=True)
                )
        gap, nearest, outward = best
        away = (p - nearest) / ca.if_else(gap > 1e-12, gap, 1.0)
        normal = ca.if_else(ca.logic_and(side > 0, gap > 1e-12), away, outward)
        return normal, -ca.dot(normal, nearest)

    def _supporting(
        self, P: np.ndarray, geometry: Mapping[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """``n · (p − p̃)``: the supporting line at the nearest boundary point ``p̃``."""
        nearest, _, normal = polygon_projection(P, geometry["vertices"])
        return normal, -np.einsum("kl,kl->k", normal, nearest)

    @cached_property
    def nlp_expr(self) -> ca.SX:
        """A smooth, conservative barrier for the NMPC baseline.

        ``h_s = LSE_κ(s_1..s_M) − log(M)/κ`` of the edge functions ``s_i`` (signed distance
        to edge i's line, positive outside), with ``LSE_κ(s) = max s + log Σ exp(κ(s_i −
        max s))/κ``. Since ``max s ≤ LSE_κ(s) ≤ max s + log(M)/κ``, ``h_s ≥ 0`` implies
        ``max_i s_i ≥ 0``, i.e. the position is outside the polygon: the smooth set is
        inside the safe set and gives up at most ``log(M)/κ`` of clearance. ``κ`` is chosen
        so that this margin is :data:`POLYGON_SMOOTHING_MARGIN` of the polygon's size at
        ``t = 0``. (The max inside the LSE cancels analytically, so ``h_s`` stays smooth.)
        """
        flat = self._fields["vertices"][1]
        p = self.system.x[self.index.tolist()]
        sides = [self._side(a, b, p) for a, b in self._edges({"vertices": flat})]
        V = self.vertices
        size = float(np.max(np.linalg.norm(V - V.mean(axis=0), axis=1)))
        kappa = np.log(len(sides)) / (POLYGON_SMOOTHING_MARGIN * size)
        top = sides[0]
        for s in sides[1:]:
            top = ca.fmax(top, s)
        total = sum(ca.exp(kappa * (s - top)) for s in sides)
        return top + ca.log(total) / kappa - np.log(len(sides)) / kappa


def _identically_zero(expr: ca.SX, args: Sequence[ca.SX], rng: np.random.Generator) -> bool:
    """Structurally zero, or zero at random points (CasADi does not simplify everything)."""
    if expr.nnz() == 0:
        return True
    fn = ca.Function("probe", list(args), [expr])
    for _ in range(8):
        values = [rng.uniform(-2.0, 2.0, a.shape) for a in args]
        # NaN (log, sqrt off their domain) proves nothing, so it counts as "not zero".
        if not np.all(np.abs(np.asarray(fn(*values))) <= 1e-10):
            return False
    return True


def relative_degree(
    system: System, h: ca.SX, *, field: str = "barrier", world: World | None = None
) -> int:
    """Relative degree of ``h(x, t)`` w.r.t. the discrete system (Def. 1).

    The smallest ``m`` with ``∂h(f̄^{m−1}(f(x, u)), t + m·Δt)/∂u ≢ 0``, where
    ``f̄(x) = f(x, 0)``: step ``m`` of the chain sees the world ``m`` steps later, and time and
    the parameters are probed as free values like the state. A derivative counts as zero when
    it is structurally zero or vanishes (to 1e-10) at 8 random points.

    Parameters
    ----------
    system : System
        The discrete-time system (its integrator matters: docs/choices.md, "Relative degree
        is that of the discrete-time model").
    h : casadi.SX
        The barrier, an expression of the state symbols, ``world.t`` and ``world.p``.
    field : str, optional
        The spec field of the barrier, for the error.
    world : World or None, optional
        The symbols of time and the parameters ``h`` may use.

    Returns
    -------
    int
        The relative degree ``m ≥ 1``.

    Raises
    ------
    SpecError
        When ``u`` never appears within ``2n + 2`` steps.
    """
    world = world if world is not None else World()
    rng = np.random.default_rng(0)
    zero_u = ca.DM.zeros(system.q)
    propagated = system.f(system.x, system.u)
    limit = 2 * system.n + 2
    args = [system.x, system.u, world.t, world.p]
    for degree in range(1, limit + 1):
        hk = ca.substitute([h], [system.x, world.t], [propagated, world.t + degree * system.dt])[0]
        if not _identically_zero(ca.jacobian(hk, system.u), args, rng):
            return degree
        propagated = system.f(propagated, zero_u)
    raise SpecError(field, str(h), f"the inputs never enter h within {limit} steps")


class Model:
    """A system with its barriers and their relative degrees: everything the MPC layers read.

    Parameters
    ----------
    system : System
        The dynamics and bounds.
    barriers : sequence of Barrier
        Any number of barriers, with distinct names; each must have a finite relative degree.
    declared_degrees : sequence of (int or None) or None, optional
        Optional declared relative degree per barrier (``None`` entries are not checked);
        a declared value that disagrees with Def. 1 is an error.
    name : str, optional
        Label for reports.
    world : World or None, optional
        Time and run-time parameters the barriers (and references) may use; every barrier
        must share it or use none of its parameters.

    Raises
    ------
    SpecError
        For repeated barrier names, a barrier with parameters of another world, a barrier
        whose relative degree is not finite, or a declared degree that disagrees.
    """

    def __init__(
        self,
        system: System,
        barriers: Sequence[Barrier],
        *,
        declared_degrees: Sequence[int | None] | None = None,
        name: str = "model",
        world: World | None = None,
    ) -> None:
        self.system = system
        self.barriers = tuple(barriers)
        self.name = name
        self.world = world if world is not None else World()
        names = [b.name for b in self.barriers]
        if len(set(names)) != len(names):
            raise SpecError("barriers", names, "barrier names must be unique")
        foreign = [b.name for b in self.barriers if b.world is not self.world and b.world.size]
        if foreign:
            raise SpecError("barriers", foreign, "use parameters of another world than the model's")
        declared = list(declared_degrees or [None] * len(self.barriers))
        degrees = []
        for barrier, want in zip(self.barriers, declared, strict=True):
            got = relative_degree(
                system, barrier.expr, field=f"barriers.{barrier.name}", world=barrier.world
            )
            if want is not None and want != got:
                raise SpecError(
                    f"barriers.{barrier.name}.relative_degree",
                    want,
                    f"disagrees with the relative degree computed from the dynamics ({got})",
                )
            degrees.append(got)
        self.relative_degrees = tuple(degrees)

    @cached_property
    def min_relative_degree(self) -> int:
        """The smallest relative degree over all barriers (bounds ``m_cbf``)."""
        return min(self.relative_degrees) if self.relative_degrees else 0

    def barrier_values(
        self,
        X: np.ndarray,
        times: np.ndarray | float | None = None,
        params: np.ndarray | None = None,
    ) -> np.ndarray:
        """True ``h(x_k, t_k, p)`` of every barrier at states ``X: (K, n)`` → ``(K, n_barriers)``.

        Parameters
        ----------
        X : (K, n) ndarray
            The states (one ``(n,)`` state is ``K = 1``).
        times : float, (K,) ndarray or None, optional
            One time or one per state, in s; ``None`` is 0.
        params : (n_p,) or (K, n_p) ndarray or None, optional
            The model world's parameters; a barrier of another world (without parameters)
            gets its own defaults. ``None``: the world's defaults.

        Returns
        -------
        (K, n_barriers) ndarray
            ``h`` of each barrier (columns in the order of :attr:`barriers`).
        """
        X = np.atleast_2d(X)
        if not self.barriers:
            return np.zeros((X.shape[0], 0))
        own = None if params is None else np.asarray(params, dtype=float)
        return np.column_stack(
            [b.values(X, times, own if b.world is self.world else None) for b in self.barriers]
        )
