"""Frozen, validated configuration of the MPC: every default is written here once."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from impc_framework import limits, validate
from impc_framework.errors import SpecError

CONVERGENCE_POLICIES = ("paper", "reference")
DYNAMICS_LINEARIZATIONS = ("previous-iterate", "sqp")
# ``auto``: the trust region for the consistent (``sqp``) linearization, none for Eq. (16b).
GLOBALIZATIONS = ("auto", "none", "trust-region")
ACCURACY_TIERS = {"low": 1e-3, "mid": 1e-6, "high": 1e-9}
# Named solver profiles, accepted where a tier is, each belonging to one solver plugin (which
# defines the profile's options). ``paper-osqp``: the authors' OSQP (eps 1e-3, polishing off,
# set up anew at every iteration), for Tables I and II as the paper made them.
ACCURACY_PROFILES = {"paper-osqp": "osqp"}
# At ``mid`` every shipped plugin ends the paper's closed loop within 1e-3 of the others, and
# PIQP is the fastest of them there (tests/test_defaults.py, studies/solver_comparison.ipynb).
# The same solver at every horizon: PIQP was the fastest per QP at each N measured, on the
# fast and the compiled path alike (docs/choices.md, "QP solver and path per horizon").
DEFAULT_SOLVER = "piqp"
# ``compiled``: one CasADi call from (x(t), X̄, Ū) to the solver's data (cftoc/compiled.py),
# within the noise of ``fast`` per QP; ``generated``: the whole step in C; ``auto``:
# ``generated`` where a C compiler is found and the configuration allows it, else ``fast``
# (control/generated.py, ``auto_path``; docs/choices.md, "Generated C").
SOLVE_PATHS = ("auto", "fast", "cvxpy", "compiled", "generated")
# The QP solvers of the generated path, in C: DAQP on the condensed QP (the states eliminated,
# the ω slacks soft rows), and PIQP's C interface on the sparse QP.
GENERATED_SOLVERS = ("daqp", "piqp")
# The condensed QP's dense work grows with the cube of its inputs (N·q): past this many the
# sparse QP is faster (docs/choices.md, "QP solver and path per horizon").
CONDENSED_INPUT_LIMIT = 64


def generated_solver(horizon: int, inputs: int) -> str:
    """The generated path's QP solver for a horizon ``N`` of ``inputs`` (``q``) per stage.

    Parameters
    ----------
    horizon : int
    inputs : int

    Returns
    -------
    str
        ``daqp`` while ``N·q`` stays within :data:`CONDENSED_INPUT_LIMIT`, else ``piqp``.
    """
    return "daqp" if horizon * inputs <= CONDENSED_INPUT_LIMIT else "piqp"


def weight_matrix(value: Any, size: int, field_name: str) -> np.ndarray:
    """A cost weight from a scalar (``s·I``), a list (diagonal) or a list of lists (matrix).

    Parameters
    ----------
    value : Any
        A number, a list of ``size`` numbers (the diagonal) or a ``(size, size)`` nested list
        or array.
    size : int
        The matrix's order: ``n`` for ``Q`` and ``P``, ``q`` for ``R``.
    field_name : str
        The spec field (``mpc.Q``), for the error.

    Returns
    -------
    (size, size) ndarray
        The weight matrix.

    Raises
    ------
    SpecError
        Unless the result is a finite, symmetric (to 1e-12) positive semidefinite (to 1e-10)
        ``(size, size)`` matrix; also for booleans or strings among the entries.
    """
    validate.numeric_leaves(value, field_name)
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SpecError(field_name, value, "must be a number, a list or a matrix") from exc
    if array.ndim == 0:
        matrix = float(array) * np.eye(size)
    elif array.ndim == 1:
        if array.shape != (size,):
            raise SpecError(field_name, value, f"a diagonal needs {size} entries")
        matrix = np.diag(array)
    elif array.shape == (size, size):
        matrix = array
    else:
        raise SpecError(field_name, value, f"must be {size}×{size}")
    if not np.all(np.isfinite(matrix)):
        raise SpecError(field_name, value, "must be finite")
    if not np.allclose(matrix, matrix.T, atol=1e-12):
        raise SpecError(field_name, value, "must be symmetric")
    if size and np.linalg.eigvalsh(matrix).min() < -1e-10:
        raise SpecError(field_name, value, "must be positive semidefinite")
    return matrix


@dataclass(frozen=True)
class ConvergenceConfig:
    """Stopping test of Algorithm 1 (``mpc.convergence``).

    Parameters
    ----------
    policy : {"paper", "reference"}, optional
        ``paper``: ``e_abs = ‖X* − X̄‖ < abs`` OR ``e_abs / ‖X̄‖ < rel`` (the paper's text).
        ``reference``: ``‖X* − X̄‖/‖X̄‖ ≤ rel`` AND ``RMS(X* − X̄) ≤ abs`` (the authors' code);
        see docs/choices.md, "Convergence test".
    abs : float, optional
        The absolute tolerance, > 0.
    rel : float, optional
        The relative tolerance, > 0.
    max_iterations : int, optional
        QPs allowed in one time step, ≥ 1.
    qps_per_step : int or None, optional
        Real-time iteration (RTI, as acados' ``SQP_RTI``) when set: the first step after a
        reset iterates to the test above, every later step solves at most this many QPs,
        warm-started from the shifted previous solution. ``None`` iterates every step.

    Raises
    ------
    SpecError
        For an unknown policy, a tolerance that is not a number > 0, or a count that is not an
        integer ≥ 1.
    """

    policy: str = "paper"
    abs: float = 1e-4
    rel: float = 1e-2
    max_iterations: int = 1000
    qps_per_step: int | None = None

    def __post_init__(self) -> None:
        if self.policy not in CONVERGENCE_POLICIES:
            raise SpecError(
                "mpc.convergence.policy",
                self.policy,
                f"must be one of {', '.join(CONVERGENCE_POLICIES)}",
            )
        for name in ("abs", "rel"):
            validate.number(getattr(self, name), f"mpc.convergence.{name}", positive=True)
        validate.integer(self.max_iterations, "mpc.convergence.max_iterations", minimum=1)
        k = self.qps_per_step
        if k is not None:
            validate.integer(k, "mpc.convergence.qps_per_step", minimum=1)

    def budget(self, first_step: bool) -> int:
        """QPs allowed in a time step: ``max_iterations``, or ``qps_per_step`` under RTI.

        Parameters
        ----------
        first_step : bool
            Whether this is the first step after a reset, which always iterates to the test.

        Returns
        -------
        int
            ``max_iterations`` on the first step or without RTI, else the smaller of
            ``qps_per_step`` and ``max_iterations``.
        """
        if first_step or self.qps_per_step is None:
            return self.max_iterations
        return min(self.qps_per_step, self.max_iterations)

    def converged(self, delta: float, nominal: float, size: int) -> bool:
        """Apply the policy to ``‖X* − X̄‖`` (``delta``), ``‖X̄‖`` and the entry count.

        Parameters
        ----------
        delta : float
            ``‖X* − X̄‖``, the Euclidean norm of the change of the stacked plan.
        nominal : float
            ``‖X̄‖``, the norm of the previous iterate (floored at 1e-300 when divided by).
        size : int
            The number of entries of ``X*``, for the RMS of the ``reference`` policy.

        Returns
        -------
        bool
            Whether the iteration has converged.
        """
        rel = delta / max(nominal, 1e-300)
        if self.policy == "paper":
            return delta < self.abs or rel < self.rel
        return rel <= self.rel and delta / np.sqrt(size) <= self.abs


@dataclass(frozen=True)
class GlobalizationConfig:
    """How the iteration accepts a QP's step (see :mod:`impc_framework.control.iteration`).

    Parameters
    ----------
    method : {"auto", "none", "trust-region"}, optional
        ``none`` takes every QP solution (Algorithm 1, optionally damped); ``trust-region``
        bounds the inputs by ``|u_k − ū_k|∞ ≤ Δ`` and accepts a step when the ratio of the
        actual to the predicted decrease of the merit is at least ``accept``; ``auto`` is
        ``trust-region`` for ``linearization: sqp`` (undamped) and ``none`` for
        ``previous-iterate`` or a damped ``sqp``.
    radius : float, optional
        The first Δ of every time step, in the inputs' units; ≤ ``max_radius``.
    max_radius : float, optional
        The largest Δ (also the Δ of a retry after an infeasible QP).
    accept : float, optional
        The smallest ratio of actual to predicted decrease that accepts a step;
        ``0 < accept < expand``.
    expand : float, optional
        A ratio above it grows Δ; ``expand < 1``.
    shrink : float, optional
        A rejected step (ratio below ``accept``) shrinks Δ to ``shrink`` times the step;
        ``shrink < 1``.
    grow : float, optional
        A ratio above ``expand`` grows Δ to ``grow`` times the step; ``grow > 1``.
    backtracks : int, optional
        Before a rejected step costs a new QP, up to this many halvings of it are tried
        against the merit; the one accepted sets Δ. An integer ≥ 0.
    decrease : float, optional
        The step has converged when a QP predicts a decrease of the merit below ``decrease``
        times the merit (or when the convergence policy holds).

    Raises
    ------
    SpecError
        For an unknown method, a value that is not a finite number > 0, a negative or
        non-integer ``backtracks``, ``radius > max_radius``, or the orderings above violated.
    """

    method: str = "auto"
    radius: float = 2.0
    max_radius: float = 1e3
    accept: float = 0.1
    expand: float = 0.75
    shrink: float = 0.25
    grow: float = 2.0
    backtracks: int = 2
    # On the first 100 paper states at N = 24 (impc bench-speed): 1e-2 took 8.3 QPs per cold
    # step for 1.0018× the NMPC's cost, but 1.023× in the closed loop; 3e-3: 9.8 QPs,
    # 1.0007×, and 1.003× in the closed loop.
    decrease: float = 3e-3

    def __post_init__(self) -> None:
        if self.method not in GLOBALIZATIONS:
            raise SpecError(
                "mpc.globalization.method",
                self.method,
                f"must be one of {', '.join(GLOBALIZATIONS)}",
            )
        for name in ("radius", "max_radius", "accept", "expand", "shrink", "grow", "decrease"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise SpecError(f"mpc.globalization.{name}", value, "must be a number")
            if not (np.isfinite(value) and value > 0):
                raise SpecError(f"mpc.globalization.{name}", value, "must be finite and > 0")
        b = self.backtracks
        if isinstance(b, bool) or not isinstance(b, int) or b < 0:
            raise SpecError("mpc.globalization.backtracks", b, "must be an integer ≥ 0")
        if self.radius > self.max_radius:
            raise SpecError("mpc.globalization.radius", self.radius, "must not exceed max_radius")
        if not (self.accept < self.expand < 1.0):
            raise SpecError(
                "mpc.globalization.accept",
                (self.accept, self.expand),
                "needs 0 < accept < expand < 1",
            )
        if not (self.shrink < 1.0 < self.grow):
            raise SpecError(
                "mpc.globalization.shrink", (self.shrink, self.grow), "needs shrink < 1 < grow"
            )


@dataclass(frozen=True)
class ElasticConfig:
    """Elastic state box: ``x_lower − s ≤ x_k ≤ x_upper + s``, ``s ≥ 0``, cost ``weight · Σ s``.

    An exact (L1) penalty: a QP that is infeasible only because of the linearization becomes
    feasible, and a large enough ``weight`` keeps ``s = 0`` whenever the box can be met. The
    same weight prices a box violation in the trust region's merit.

    Parameters
    ----------
    weight : float, optional
        The price of a unit of box violation; finite and > 0.

    Raises
    ------
    SpecError
        When ``weight`` is not a finite number > 0.
    """

    weight: float = 1e4

    def __post_init__(self) -> None:
        w = self.weight
        if isinstance(w, bool) or not isinstance(w, int | float) or not (np.isfinite(w) and w > 0):
            raise SpecError("mpc.elastic.weight", w, "must be a finite number > 0")


ESCAPE_TRIGGERS = ("stalled", "always")
# Each seed is a full iteration from a cold guess on a stalled step: 64 bound a step's cost.
MAX_ESCAPE_SEEDS = 64


@dataclass(frozen=True)
class EscapeConfig:
    """The escape from deadlocks (:mod:`impc_framework.control.escape`), off unless ``mpc.escape``.

    Parameters
    ----------
    seeds : int, optional
        How many initial input sequences are tried besides the step's own plan (1 … 64).
    trigger : {"stalled", "always"}, optional
        ``stalled`` runs the escape on a step whose plan is stalled (the rule of
        :class:`~impc_framework.control.stall.StallTest` on the planned inputs and terminal
        state), ``always`` on every step.
    seed : int, optional
        The random seed (≥ 0) that makes the sampled sequences reproducible.

    Raises
    ------
    SpecError
        For ``seeds`` outside 1 … 64, an unknown trigger or a negative or non-integer seed.
    """

    seeds: int = 8
    trigger: str = "stalled"
    seed: int = 0

    def __post_init__(self) -> None:
        validate.integer(self.seeds, "mpc.escape.seeds", minimum=1)
        if self.seeds > MAX_ESCAPE_SEEDS:
            raise SpecError("mpc.escape.seeds", self.seeds, f"must be at most {MAX_ESCAPE_SEEDS}")
        validate.choice(self.trigger, ESCAPE_TRIGGERS, "mpc.escape.trigger")
        validate.integer(self.seed, "mpc.escape.seed", minimum=0)


@dataclass(frozen=True)
class MPCConfig:
    """Everything that defines one CFTOC (Eq. (16)) and the iteration around it.

    Built by the spec loader from ``mpc:``; every field is validated on construction.

    Parameters
    ----------
    horizon : int
        The horizon ``N``, ≥ 1 and within :data:`impc_framework.limits.HORIZON`.
    mcbf : int
        The DHOCBF order ``m_cbf`` (Def. 1's relative degree bounds it), ≥ 0.
    gamma : tuple of float
        ``(m_cbf,)`` decay rates ``γ_1 … γ_m``, each in (0, 1] (Eq. (14)).
    Q : (n, n) ndarray
        The stage state weight of Eq. (16a).
    R : (q, q) ndarray
        The input weight of Eq. (16a).
    P : (n, n) ndarray
        The terminal state weight of Eq. (16a).
    S : tuple of float
        ``(m_cbf,)`` nonnegative slack weights; the slacks of order ``i`` share ``S[i-1]``.
    target : (n,) ndarray
        The state reference of the cost.
    input_ref : (q,) ndarray
        The input reference of the cost.
    omega_ref : float, optional
        The reference ``ω_r`` of every relaxation slack.
    convergence : ConvergenceConfig, optional
        The stopping test of Algorithm 1.
    linearization : {"sqp", "previous-iterate"}, optional
        ``previous-iterate`` is Eq. (16b) as printed; ``sqp`` (the default, a deviation from
        the paper) linearizes around ``f(x̄_k, ū_k)`` (docs/choices.md, "Dynamics
        linearization").
    damping : float, optional
        The fraction of each QP's step taken, ``X̄ + damping·(X* − X̄)``, in (0, 1]; 1 means
        no damping. Not with ``globalization: trust-region``.
    globalization : GlobalizationConfig, optional
        How a QP's step is accepted.
    elastic : ElasticConfig, "auto" or None, optional
        The elastic state box; ``auto`` is elastic under the trust region and a hard box
        otherwise, ``None`` always a hard box.
    distance_states : tuple of int, optional
        Indices of the states whose distance to ``target`` the summaries report (all when
        empty).
    accuracy : str, optional
        A tier of :data:`ACCURACY_TIERS` (``low``, ``mid``, ``high``) or a profile of
        :data:`ACCURACY_PROFILES` (``paper-osqp``).
    path : {"fast", "cvxpy", "compiled"}, optional
        How each QP's data are built (docs/choices.md, "QP solver and path per horizon").
    escape : EscapeConfig or None, optional
        The escape from deadlocks; ``None`` (the default) is off.

    Raises
    ------
    SpecError
        When a field is out of its range or of the wrong kind, or fields disagree (a γ or an
        ``S`` per order, ``trust-region`` without ``sqp``, ``damping`` with the trust region,
        a ``target`` or ``input_ref`` of the wrong length).
    LimitError
        When ``horizon`` exceeds the horizon limit.
    """

    horizon: int
    mcbf: int
    gamma: tuple[float, ...]
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    S: tuple[float, ...]
    target: np.ndarray
    input_ref: np.ndarray
    omega_ref: float = 1.0
    convergence: ConvergenceConfig = field(default_factory=ConvergenceConfig)
    # The consistent linearization under the trust region (``globalization: auto``): plans at
    # the NMPC's cost; Eq. (16b) as printed stays one key away (README "Choices").
    linearization: str = "sqp"
    damping: float = 1.0
    globalization: GlobalizationConfig = field(default_factory=GlobalizationConfig)
    # ``auto``: elastic under the trust region (whose merit prices box violations alike), a
    # hard box for the paper's scheme.
    elastic: ElasticConfig | str | None = "auto"
    distance_states: tuple[int, ...] = ()
    # At ``low`` (1e-3) the plugins' closed loops differ by up to 0.04; at ``mid`` they agree
    # within 1e-3 and reproduce the authors' iteration counts (docs/choices.md, "Accuracy and
    # the default solver").
    accuracy: str = "mid"
    path: str = "auto"
    # Off: the paper's figures are made without it (docs/deadlocks.md).
    escape: EscapeConfig | None = None

    def __post_init__(self) -> None:
        validate.integer(self.horizon, "mpc.horizon", minimum=1)
        limits.HORIZON.check(self.horizon, "mpc.horizon")
        validate.integer(self.mcbf, "mpc.mcbf", minimum=0)
        if len(self.gamma) != self.mcbf:
            raise SpecError(
                "mpc.gamma", list(self.gamma), f"needs one value per order ({self.mcbf})"
            )
        for i, g in enumerate(self.gamma):
            if not (0.0 < validate.number(g, f"mpc.gamma[{i}]") <= 1.0):
                raise SpecError("mpc.gamma", list(self.gamma), "every γ must lie in (0, 1]")
        if len(self.S) != self.mcbf or any(not np.isfinite(s) or s < 0 for s in self.S):
            raise SpecError("mpc.S", list(self.S), f"needs {self.mcbf} nonnegative weights")
        if self.linearization not in DYNAMICS_LINEARIZATIONS:
            raise SpecError(
                "mpc.linearization",
                self.linearization,
                f"must be one of {', '.join(DYNAMICS_LINEARIZATIONS)}",
            )
        if not (0.0 < validate.number(self.damping, "mpc.damping") <= 1.0):
            raise SpecError("mpc.damping", self.damping, "must lie in (0, 1]; 1 means no damping")
        if self.globalization.method == "trust-region" and self.linearization != "sqp":
            raise SpecError(
                "mpc.globalization.method",
                "trust-region",
                "needs linearization: sqp (its merit is the rolled-out cost, which Eq. (16b)'s "
                "iterates do not model)",
            )
        if not (
            self.elastic is None
            or self.elastic == "auto"
            or isinstance(self.elastic, ElasticConfig)
        ):
            raise SpecError("mpc.elastic", self.elastic, "must be auto, off or {weight: …}")
        if self.globalization.method == "trust-region" and self.damping != 1.0:
            raise SpecError("mpc.damping", self.damping, "applies only to globalization: none")
        validate.choice(self.accuracy, [*ACCURACY_TIERS, *ACCURACY_PROFILES], "mpc.accuracy")
        validate.choice(self.path, SOLVE_PATHS, "mpc.path")
        if not (self.escape is None or isinstance(self.escape, EscapeConfig)):
            raise SpecError("mpc.escape", self.escape, "must be true, false or {seeds, …}")
        validate.number(self.omega_ref, "mpc.omega_ref")
        for name, size in (("target", self.Q.shape[0]), ("input_ref", self.R.shape[0])):
            validate.vector(list(getattr(self, name)), size, f"mpc.{name}")

    @property
    def scheme(self) -> str:
        """The globalization in effect: ``none`` or ``trust-region`` (``auto`` resolved)."""
        method = self.globalization.method
        if method == "auto":
            damped = self.damping != 1.0
            return "trust-region" if self.linearization == "sqp" and not damped else "none"
        return method

    @property
    def elastic_box(self) -> ElasticConfig | None:
        """The elastic state box in effect (``auto`` resolved), or None for a hard box."""
        if isinstance(self.elastic, str):
            return ElasticConfig() if self.scheme == "trust-region" else None
        return self.elastic

    @classmethod
    def default(cls, name: str) -> Any:
        """The default of a field, the one place it is written.

        Parameters
        ----------
        name : str
            A field of :class:`MPCConfig`.

        Returns
        -------
        Any
            Its default; ``dataclasses.MISSING`` for a field without one or with a default
            factory.
        """
        return cls.__dataclass_fields__[name].default

    def with_(self, **changes: Any) -> MPCConfig:
        """A copy with some fields changed (validated again).

        Parameters
        ----------
        **changes : Any
            New values by field name.

        Returns
        -------
        MPCConfig
            The copy.

        Raises
        ------
        SpecError
            When the copy does not validate.
        """
        return replace(self, **changes)


def gamma_tuple(value: float | Sequence[float], mcbf: int, field_name: str = "mpc.gamma") -> tuple:
    """One γ per order from a scalar (all orders) or a list of exactly ``mcbf`` numbers.

    A list of another length is an error, never truncated or repeated: with ``mcbf``
    overridden, pass the decay rates for the new order too (a scalar serves every order).

    Parameters
    ----------
    value : float or sequence of float
        The decay rate(s) of Eq. (14).
    mcbf : int
        The DHOCBF order ``m_cbf``.
    field_name : str, optional
        The spec field, for the error.

    Returns
    -------
    tuple of float
        ``(m_cbf,)`` decay rates; their range is checked by :class:`MPCConfig`.

    Raises
    ------
    SpecError
        When a list has another length than ``mcbf``, or holds a non-number.
    """
    return validate.per_order(value, mcbf, field_name)
