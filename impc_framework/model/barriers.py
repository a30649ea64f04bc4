"""Barrier functions ``h(x) ≥ 0``, their relative degree (Def. 1) and their linearizations.

Every barrier linearizes to an affine ``ψ̃_0(x) = G · x[idx] + e`` at each nominal state
(Eq. (19) for the circle's tangent half-plane), vectorized over the whole horizon.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property

import casadi as ca
import numpy as np

from impc_framework.errors import SpecError
from impc_framework.model.system import System

LINEARIZATIONS = ("tangent", "taylor")


def _position_indices(system: System, position: Sequence[str], field: str) -> np.ndarray:
    unknown = [p for p in position if p not in system.states]
    if unknown or not position:
        raise SpecError(field, list(position), f"must name states among {list(system.states)}")
    return np.array([system.states.index(p) for p in position], dtype=int)


def _vector(values: Sequence[float], size: int, field: str) -> np.ndarray:
    try:
        array = np.asarray(values, dtype=float).ravel()
    except (TypeError, ValueError) as exc:
        raise SpecError(field, values, "must be a list of numbers") from exc
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise SpecError(field, values, f"must be {size} finite numbers")
    return array


class Barrier:
    """A safe set ``C = {x : h(x) ≥ 0}`` with its linearization.

    Parameters
    ----------
    system
        The system whose state symbols ``h`` is written in.
    h
        CasADi expression of the state symbols.
    name
        Label used in reports.
    linearization
        ``tangent`` (supporting half-plane at the nearest boundary point; shapes only) or
        ``taylor`` (first-order expansion at the nominal state, for any ``h``).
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
                "a tangent half-plane needs a shape (circle, ellipse, halfspace); use taylor",
            )
        self.system = system
        self.expr = h
        self.name = name
        self.linearization = linearization
        self.h = ca.Function(f"h_{name}", [system.x], [h])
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
        self._taylor = ca.Function(f"taylor_{name}", [system.x], [h, grad_nz])
        self._taylor_maps: dict[int, ca.Function] = {}

    def values(self, X: np.ndarray) -> np.ndarray:
        """True ``h`` at states ``X: (K, n)`` → ``(K,)``."""
        X = np.atleast_2d(X)
        return np.asarray(self.h.map(X.shape[0])(X.T)).ravel()

    def linearize(self, Xbar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Affine ``ψ̃_0(x) = G[k] · x[index] + e[k]`` at each nominal state ``Xbar: (K, n)``.

        Returns ``G: (K, len(index))`` and ``e: (K,)``.
        """
        K = Xbar.shape[0]
        if K not in self._taylor_maps:
            self._taylor_maps[K] = self._taylor.map(K)
        hval, grad = self._taylor_maps[K](Xbar.T)
        G = np.asarray(grad).T
        e = np.asarray(hval).ravel() - np.einsum("kl,kl->k", G, Xbar[:, self.index])
        return G, e

    def describe(self) -> dict[str, object]:
        """A JSON-ready description for reports."""
        return {
            "type": self.kind,
            "name": self.name,
            "h": str(self.expr),
            "linearization": self.linearization,
        }


class Circle(Barrier):
    """``h = ‖p − c‖² − r²``: outside a disc (or ball) of radius ``r`` around ``c``."""

    kind = "circle"

    def __init__(
        self,
        system: System,
        center: Sequence[float],
        radius: float,
        position: Sequence[str],
        *,
        name: str,
        linearization: str = "tangent",
    ) -> None:
        idx = _position_indices(system, position, f"barriers.{name}.position")
        self.center = _vector(center, idx.size, f"barriers.{name}.center")
        if not (isinstance(radius, int | float) and np.isfinite(radius) and radius > 0):
            raise SpecError(f"barriers.{name}.radius", radius, "must be a positive number")
        self.radius = float(radius)
        self.position = tuple(position)
        d = system.x[idx.tolist()] - ca.DM(self.center)
        super().__init__(
            system, ca.dot(d, d) - self.radius**2, name=name, linearization=linearization, index=idx
        )

    def linearize(self, Xbar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (19): ``(p̃ − c)ᵀ(p − c) − r²`` with ``p̃`` the boundary point nearest ``p̄``."""
        if self.linearization == "taylor":
            return super().linearize(Xbar)
        d = Xbar[:, self.index] - self.center
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        # At the centre every direction is nearest; any fixed one gives a valid half-plane.
        d = np.where(norm > 1e-12, d, np.eye(1, d.shape[1]))
        norm = np.where(norm > 1e-12, norm, 1.0)
        G = self.radius * d / norm
        return G, -G @ self.center - self.radius**2

    def describe(self) -> dict[str, object]:
        return {
            **super().describe(),
            "center": self.center.tolist(),
            "radius": self.radius,
            "position": list(self.position),
        }


class Ellipse(Barrier):
    """``h = (d₁/a)² + (d₂/b)² − 1`` with ``d = R(−angle)(p − c)``: outside an ellipse."""

    kind = "ellipse"

    def __init__(
        self,
        system: System,
        center: Sequence[float],
        semi_axes: Sequence[float],
        position: Sequence[str],
        *,
        angle: float = 0.0,
        name: str,
        linearization: str = "tangent",
    ) -> None:
        idx = _position_indices(system, position, f"barriers.{name}.position")
        if idx.size != 2:
            raise SpecError(f"barriers.{name}.position", list(position), "an ellipse needs 2")
        self.center = _vector(center, 2, f"barriers.{name}.center")
        self.semi_axes = _vector(semi_axes, 2, f"barriers.{name}.semi_axes")
        if np.any(self.semi_axes <= 0):
            raise SpecError(f"barriers.{name}.semi_axes", semi_axes, "must be positive")
        if not (isinstance(angle, int | float) and np.isfinite(angle)):
            raise SpecError(f"barriers.{name}.angle", angle, "must be a number (rad)")
        self.angle = float(angle)
        self.position = tuple(position)
        c, s = np.cos(self.angle), np.sin(self.angle)
        self._rot = np.array([[c, s], [-s, c]])  # world → ellipse frame
        local = ca.DM(self._rot) @ (system.x[idx.tolist()] - ca.DM(self.center))
        h = (local[0] / self.semi_axes[0]) ** 2 + (local[1] / self.semi_axes[1]) ** 2 - 1
        super().__init__(system, h, name=name, linearization=linearization, index=idx)

    def nearest_boundary_point(self, P: np.ndarray) -> np.ndarray:
        """Boundary points nearest to positions ``P: (K, 2)``, by a safeguarded Newton solve.

        In the ellipse frame the nearest point is ``a_i² y_i / (t + a_i²)`` where ``t`` solves
        ``Σ (a_i y_i / (t + a_i²))² = 1``, a convex decreasing function of ``t > −min a_i²``.
        """
        Y = (P - self.center) @ self._rot.T
        a2 = self.semi_axes**2
        Y = np.where(np.linalg.norm(Y, axis=1, keepdims=True) > 1e-12, Y, [1e-12, 0.0])
        lower = -a2.min()
        t = np.zeros(Y.shape[0])
        for _ in range(60):
            r = self.semi_axes * Y / (t[:, None] + a2)
            F = np.sum(r**2, axis=1) - 1.0
            dF = -2.0 * np.sum(r**2 / (t[:, None] + a2), axis=1)
            step = F / dF
            t_new = t - step
            # Newton may jump past the pole at −min a²; stay halfway to it instead.
            t = np.where(t_new > lower, t_new, 0.5 * (t + lower))
            if np.all(np.abs(step) < 1e-13 * (1.0 + np.abs(t))):
                break
        local = a2 * Y / (t[:, None] + a2)
        return local @ self._rot + self.center

    def linearize(self, Xbar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Supporting half-plane ``∇h(p̃)ᵀ(p − p̃) / 2`` at the nearest boundary point ``p̃``."""
        if self.linearization == "taylor":
            return super().linearize(Xbar)
        tilde = self.nearest_boundary_point(Xbar[:, self.index])
        local = (tilde - self.center) @ self._rot.T
        G = (local / self.semi_axes**2) @ self._rot
        return G, -np.einsum("kl,kl->k", G, tilde)

    def describe(self) -> dict[str, object]:
        return {
            **super().describe(),
            "center": self.center.tolist(),
            "semi_axes": self.semi_axes.tolist(),
            "angle": self.angle,
            "position": list(self.position),
        }


class Halfspace(Barrier):
    """``h = normal · p − offset``: already affine, so every linearization is exact."""

    kind = "halfspace"

    def __init__(
        self,
        system: System,
        normal: Sequence[float],
        offset: float,
        position: Sequence[str],
        *,
        name: str,
        linearization: str = "tangent",
    ) -> None:
        idx = _position_indices(system, position, f"barriers.{name}.position")
        self.normal = _vector(normal, idx.size, f"barriers.{name}.normal")
        if not np.any(self.normal):
            raise SpecError(f"barriers.{name}.normal", normal, "must not be zero")
        if not (isinstance(offset, int | float) and np.isfinite(offset)):
            raise SpecError(f"barriers.{name}.offset", offset, "must be a number")
        self.offset = float(offset)
        self.position = tuple(position)
        h = ca.dot(ca.DM(self.normal), system.x[idx.tolist()]) - self.offset
        super().__init__(system, h, name=name, linearization=linearization, index=idx)

    def linearize(self, Xbar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.tile(self.normal, (Xbar.shape[0], 1)), np.full(Xbar.shape[0], -self.offset)

    def describe(self) -> dict[str, object]:
        return {
            **super().describe(),
            "normal": self.normal.tolist(),
            "offset": self.offset,
            "position": list(self.position),
        }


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


def relative_degree(system: System, h: ca.SX, *, field: str = "barrier") -> int:
    """Relative degree of ``h`` w.r.t. the discrete system (Def. 1).

    The smallest ``m`` with ``∂h(f̄^{m−1}(f(x, u)))/∂u ≢ 0``, where ``f̄(x) = f(x, 0)``.
    Raises :class:`SpecError` when ``u`` never appears within ``2n + 2`` steps.
    """
    rng = np.random.default_rng(0)
    zero_u = ca.DM.zeros(system.q)
    propagated = system.f(system.x, system.u)
    limit = 2 * system.n + 2
    for degree in range(1, limit + 1):
        hk = ca.substitute(h, system.x, propagated)
        if not _identically_zero(ca.jacobian(hk, system.u), [system.x, system.u], rng):
            return degree
        propagated = system.f(propagated, zero_u)
    raise SpecError(field, str(h), f"the inputs never enter h within {limit} steps")


class Model:
    """A system with its barriers and their relative degrees: everything the MPC layers read.

    Parameters
    ----------
    system
        The dynamics and bounds.
    barriers
        Any number of barriers; each must have a finite relative degree.
    declared_degrees
        Optional declared relative degree per barrier (``None`` entries are not checked);
        a declared value that disagrees with Def. 1 is an error.
    name
        Label for reports.
    """

    def __init__(
        self,
        system: System,
        barriers: Sequence[Barrier],
        *,
        declared_degrees: Sequence[int | None] | None = None,
        name: str = "model",
    ) -> None:
        self.system = system
        self.barriers = tuple(barriers)
        self.name = name
        names = [b.name for b in self.barriers]
        if len(set(names)) != len(names):
            raise SpecError("barriers", names, "barrier names must be unique")
        declared = list(declared_degrees or [None] * len(self.barriers))
        degrees = []
        for barrier, want in zip(self.barriers, declared, strict=True):
            got = relative_degree(system, barrier.expr, field=f"barriers.{barrier.name}")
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

    def barrier_values(self, X: np.ndarray) -> np.ndarray:
        """True ``h`` of every barrier at states ``X: (K, n)`` → ``(K, n_barriers)``."""
        X = np.atleast_2d(X)
        if not self.barriers:
            return np.zeros((X.shape[0], 0))
        return np.column_stack([b.values(X) for b in self.barriers])
