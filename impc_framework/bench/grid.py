"""Configurations of a sweep: methods × solvers × horizons × orders × decay rates (Tables I, II)."""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from impc_framework.closedloop.factory import METHODS, NMPC_METHODS
from impc_framework.config import CONVERGENCE_POLICIES, DYNAMICS_LINEARIZATIONS
from impc_framework.errors import SpecError
from impc_framework.model.spec import Spec, load_spec, read_spec

# The NMPC baseline solves its NLP with IPOPT (``nmpc``, ``nmpc-ipopt``) or FATROP
# (``nmpc-fatrop``) whatever QP solvers are swept, and neither the stopping test of Algorithm 1
# nor the QP accuracy tier applies to it: its cells say so.
NMPC_SOLVER = NMPC_METHODS["nmpc"]
NMPC_VARIANT = "clean"
IMPC_PAPER_LINEARIZATION = "previous-iterate"
NOT_APPLICABLE = "-"
BENCH_METHODS = ("impc", *NMPC_METHODS)

PAPER_HORIZONS = (4, 8, 12, 16, 20, 24)
PAPER_MCBF = (1, 2)
PAPER_GAMMA = (0.4, 0.6)
# ``impc bench --quick``: a smoke test of the whole pipeline in seconds.
QUICK_HORIZONS = (4, 12)
QUICK_MCBF = (2,)
QUICK_GAMMA = (0.4,)


@dataclass(frozen=True)
class BenchConfig:
    """One cell of the sweep; ``gamma`` is used for every order (the paper's γ₁ = γ₂).

    Parameters
    ----------
    method : str
        ``impc`` or ``nmpc``.
    solver : str
        The iMPC's QP solver plugin; an NMPC cell's NLP solver (``ipopt`` or ``fatrop``).
    horizon : int
        Horizon N.
    mcbf : int
        Order m_cbf of the DHOCBF constraints.
    gamma : float
        Decay rate of every order.
    policy : str
        The iMPC's convergence policy; ``-`` for an NMPC cell.
    accuracy : str
        The iMPC's accuracy tier or profile; ``-`` for an NMPC cell.
    variant : str, optional
        An NMPC cell's formulation. An iMPC cell's dynamics linearization: ``None`` for
        Eq. (16b) as printed (``previous-iterate``, which every store written before the
        default became ``sqp`` holds), else the linearization's name.
    """

    method: str
    solver: str
    horizon: int
    mcbf: int
    gamma: float
    policy: str
    accuracy: str
    variant: str | None = None

    @property
    def nlp_solver(self) -> str | None:
        """The NLP solver of an NMPC cell (``None`` for iMPC)."""
        return self.solver if self.method == "nmpc" else None

    @property
    def linearization(self) -> str | None:
        """The iMPC cell's dynamics linearization (``None`` for an NMPC cell)."""
        if self.method != "impc":
            return None
        return self.variant or IMPC_PAPER_LINEARIZATION

    def controller_options(self) -> dict[str, Any]:
        """Give the keyword arguments of :func:`make_controller` beyond the method and QP solver.

        Returns
        -------
        dict
            ``nlp_solver`` and ``variant`` (default ``clean``) for an NMPC cell; empty for iMPC.
        """
        if self.method != "nmpc":
            return {}
        return {"nlp_solver": self.solver, "variant": self.variant or NMPC_VARIANT}

    def overrides(self) -> dict[str, Any]:
        """Give the keyword arguments of :func:`load_spec` that make the spec this cell.

        Returns
        -------
        dict
            ``horizon``, ``mcbf``, ``gamma``; for an iMPC cell also ``convergence``
            (its policy), ``accuracy``, ``solver`` and ``linearization``.
        """
        cell: dict[str, Any] = {"horizon": self.horizon, "mcbf": self.mcbf, "gamma": self.gamma}
        if self.method == "impc":
            cell |= {
                "convergence": {"policy": self.policy},
                "accuracy": self.accuracy,
                "solver": self.solver,
                "linearization": self.linearization,
            }
        return cell

    def config_id(self, spec_hash: str) -> str:
        """Make the cell's readable id, unique per spec content.

        Parameters
        ----------
        spec_hash : str
            :attr:`SpecSource.hash` of the swept spec.

        Returns
        -------
        str
            ``<method>-<solver>/N<horizon>/m<mcbf>/g<gamma>/<policy>/<accuracy>[/<variant>]/
            <hash>``, e.g. ``impc-osqp/N24/m2/g0.4/paper/low/<hash>``; the variant only when it
            is set and not the NMPC's default ``clean``.
        """
        # The default variant adds nothing, so ids of stores written before it was recorded hold.
        variant = f"/{self.variant}" if self.variant not in (None, NMPC_VARIANT) else ""
        return (
            f"{self.method}-{self.solver}/N{self.horizon}/m{self.mcbf}/g{self.gamma:g}/"
            f"{self.policy}/{self.accuracy}{variant}/{spec_hash}"
        )


@dataclass(frozen=True)
class SpecSource:
    """A spec as plain data, shipped to workers (local or remote) and hashed into config ids.

    Parameters
    ----------
    document : mapping
        The spec's document, as read from its file (before overrides).
    origin : str
        Where it came from: the file's path (a built-in's too), or ``<mapping>``.
    """

    document: Mapping[str, Any]
    origin: str

    @classmethod
    def read(cls, source: str | Mapping[str, Any]) -> SpecSource:
        """Read a spec from a .yaml/.toml path, a built-in name or a mapping (as :func:`load_spec`).

        Parameters
        ----------
        source : str or mapping
            The spec file, built-in name or document.

        Returns
        -------
        SpecSource
            Its document and origin.

        Raises
        ------
        SpecError
            For a spec that cannot be read (as :func:`read_spec`).
        LimitError
            For a file over a resource limit (:mod:`impc_framework.limits`).
        """
        document, origin = read_spec(source)
        return cls(document, origin)

    @property
    def hash(self) -> str:
        """Short SHA-256 of the canonical JSON of the document (not of its file path)."""
        text = json.dumps(self.document, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:10]

    def load(self, config: BenchConfig | None = None) -> Spec:
        """Load the spec, made into ``config``'s cell when one is given.

        Parameters
        ----------
        config : BenchConfig, optional
            The cell whose :meth:`BenchConfig.overrides` apply.

        Returns
        -------
        Spec
            The validated spec.

        Raises
        ------
        SpecError
            For a document or cell that is not a valid spec.
        """
        return load_spec(self.document, **(config.overrides() if config else {}))


@dataclass(frozen=True)
class Grid:
    """The cross product of a sweep; ``solvers`` apply to ``impc`` only.

    Parameters
    ----------
    methods : sequence of str
        Among :data:`BENCH_METHODS`: ``nmpc`` and ``nmpc-ipopt`` are the NMPC baseline on
        IPOPT (one cell), ``nmpc-fatrop`` on FATROP.
    solvers : sequence of str
        The iMPC's QP solver plugins.
    horizons : sequence of int
        Horizons N.
    mcbfs : sequence of int
        Orders m_cbf.
    gammas : sequence of float
        Decay rates (each used for every order).
    policy : str, optional
        The iMPC's convergence policy; the spec's when ``None``.
    accuracy : str, optional
        The iMPC's accuracy tier or profile; the spec's when ``None``.
    linearization : str, optional
        The iMPC's dynamics linearization; the spec's when ``None``.
    """

    methods: Sequence[str] = METHODS
    solvers: Sequence[str] = ("osqp",)
    horizons: Sequence[int] = PAPER_HORIZONS
    mcbfs: Sequence[int] = PAPER_MCBF
    gammas: Sequence[float] = PAPER_GAMMA
    policy: str | None = None
    accuracy: str | None = None
    linearization: str | None = None

    def configs(self, spec: Spec) -> list[BenchConfig]:
        """List every cell, in a fixed order, with the spec's policy and accuracy filled in (iMPC).

        Parameters
        ----------
        spec : Spec
            The swept spec, whose policy, accuracy and linearization fill in the defaults.

        Returns
        -------
        list of BenchConfig
            Method by method, then solver × horizon × order × decay rate; duplicates dropped.

        Raises
        ------
        SpecError
            For an empty list, an unknown method, policy or linearization; the cells
            themselves are validated when :func:`load_spec` builds them.
        """
        for field, values in (
            ("methods", self.methods),
            ("solvers", self.solvers),
            ("horizons", self.horizons),
            ("mcbf", self.mcbfs),
            ("gamma", self.gammas),
        ):
            if not values:
                raise SpecError(field, list(values), "needs at least one value")
        unknown = sorted(set(self.methods) - set(BENCH_METHODS))
        if unknown:
            raise SpecError("methods", unknown, f"must be among {', '.join(BENCH_METHODS)}")
        policy = self.policy or spec.mpc.convergence.policy
        if policy not in CONVERGENCE_POLICIES:
            raise SpecError("policy", policy, f"must be one of {', '.join(CONVERGENCE_POLICIES)}")
        accuracy = self.accuracy or spec.mpc.accuracy
        linearization = self.linearization or spec.mpc.linearization
        if linearization not in DYNAMICS_LINEARIZATIONS:
            raise SpecError(
                "linearization",
                linearization,
                f"must be one of {', '.join(DYNAMICS_LINEARIZATIONS)}",
            )
        impc_variant = None if linearization == IMPC_PAPER_LINEARIZATION else linearization
        cells = []
        for method in dict.fromkeys(self.methods):
            if method == "impc":
                solvers, tags = dict.fromkeys(self.solvers), (policy, accuracy)
                variant = impc_variant
            else:
                solvers, tags = (NMPC_METHODS[method],), (NOT_APPLICABLE, NOT_APPLICABLE)
                method, variant = "nmpc", NMPC_VARIANT
            for solver, N, m, g in itertools.product(
                solvers, self.horizons, self.mcbfs, self.gammas
            ):
                cells.append(BenchConfig(method, solver, N, m, float(g), *tags, variant))
        return list(dict.fromkeys(cells))
