"""``impc study SPEC``: the solver comparison study of any spec, as a report folder.

One :class:`StudyPlan` (made and checked by :func:`plan_study` before any work) says what is
compared: QP solver plugins × accuracy tiers × horizons × methods on a seeded sample of safe
initial states. :func:`run_study` sweeps those one-time-step trials into the resumable store
(:func:`~impc_framework.bench.run_sweep`) and runs the notebooks of :data:`SPEC_REPORT` with
:func:`~impc_framework.reporting.report.run_report`, the machinery of the paper's report: the spec's
closed loop per plugin and method (``studies/spec_closed_loops.ipynb``) and the sweep's cells
(``studies/spec_solver_sweep.ipynb``). The notebooks rebuild the plan from their parameters
(:func:`StudyPlan.from_parameters`) and read every number they print from the store or from
the closed loops they run.
"""

from __future__ import annotations

import hashlib
import shlex
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from impc_framework.bench.grid import BENCH_METHODS, Grid, SpecSource
from impc_framework.bench.sampling import StateSet
from impc_framework.config import ACCURACY_PROFILES, ACCURACY_TIERS
from impc_framework.errors import SpecError
from impc_framework.reporting.report import ReportDefinition, ReportResult, Study, run_report
from impc_framework.solvers import get_solver, solver_names
from impc_framework.viz.plane import resolve_plane

DEFAULT_METHODS = ("impc", "nmpc")
FULL_HORIZONS = (4, 8, 12, 16, 20, 24)
FULL_STATES = 100
QUICK_STATES = 6
# Every parameter of the study's notebooks beside ``out_dir``, ``quick``, ``store``, ``seed``.
_PLAN_PARAMETERS = ("spec", "solvers", "accuracy", "horizons", "methods", "states", "states_file")
PARAMETERS = ("out_dir", "quick", "store", "seed", *_PLAN_PARAMETERS, "plane")

SPEC_REPORT = ReportDefinition(
    name="study",
    title="Solver study of {spec}",
    intro_file="study_intro.md",
    provenance_first=True,
    quick_note=(
        "the spec's tier, two horizons and six states, for CI: a check that the study runs, "
        "not a measurement to quote; the full run is the command without `--quick`."
    ),
    studies=(
        Study(
            "spec_closed_loops",
            "Closed loops — every plugin and method from the spec's initial state",
            ("study_closed_loops", "study_barrier_values"),
            ("study_closed_loops",),
            PARAMETERS,
        ),
        Study(
            "spec_solver_sweep",
            "Solvers compared — one time step from sampled safe states",
            ("study_time_distribution", "study_time_vs_horizon", "study_agreement"),
            ("study_cells", "study_fastest", "study_agreement"),
            PARAMETERS,
        ),
    ),
)


def _file_hash(origin: str) -> str:
    """SHA-256 of the spec file's bytes, or ``""`` for a built-in."""
    path = Path(origin)
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else ""


@dataclass(frozen=True)
class StudyPlan:
    """What one study compares; made by :func:`plan_study`, which checks every field.

    The sweep keeps the spec's order m_cbf and its first decay rate for every order (the
    bench's cells).

    Parameters
    ----------
    spec : str
        The spec file or built-in name.
    solvers : tuple of str
        The iMPC's QP plugins.
    accuracy : tuple of str
        The iMPC's accuracy tiers (or profiles).
    horizons : tuple of int
        Horizons N, ascending.
    methods : tuple of str
        Among :data:`~impc_framework.bench.grid.BENCH_METHODS`.
    states : int or None
        Number of states sampled with ``seed`` (:meth:`StateSet.sample`); ``None`` with a
        ``states_file``.
    states_file : str or None
        A CSV of initial states (:meth:`StateSet.from_csv`).
    seed : int
        The sampler's seed, also the report's.
    quick : bool
        A quick run.
    plane : (str, str) or None
        The two states the figures draw; ``None`` for the default plane.
    """

    spec: str
    solvers: tuple[str, ...]
    accuracy: tuple[str, ...]
    horizons: tuple[int, ...]
    methods: tuple[str, ...]
    states: int | None
    states_file: str | None
    seed: int
    quick: bool
    plane: tuple[str, str] | None

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, Any]) -> StudyPlan:
        """Rebuild the plan a notebook's parameters describe (as :meth:`parameters` wrote them).

        Parameters
        ----------
        parameters : mapping
            The notebook's parameters: every field, ``plane`` as ``"a,b"`` or ``None``.

        Returns
        -------
        StudyPlan
            The plan, checked again by :func:`plan_study`.

        Raises
        ------
        SpecError
            As :func:`plan_study`.
        SolverNotFound
            As :func:`plan_study`.
        """
        plane = parameters.get("plane")
        return plan_study(
            **{k: parameters[k] for k in _PLAN_PARAMETERS},
            seed=parameters["seed"],
            quick=parameters["quick"],
            plane=plane.split(",") if plane else None,
        )

    def parameters(self) -> dict[str, Any]:
        """Give the notebooks' parameters (papermill takes JSON-able values only).

        Returns
        -------
        dict
            Every field; tuples as lists, ``plane`` as ``"a,b"``, the spec and states files
            as absolute paths (a notebook runs in the report folder).
        """
        given = asdict(self)
        for key in ("spec", "states_file"):
            if given[key] is not None and Path(given[key]).is_file():
                given[key] = str(Path(given[key]).resolve())
        given["plane"] = ",".join(self.plane) if self.plane else None
        return {k: list(v) if isinstance(v, tuple) else v for k, v in given.items()}

    @property
    def source(self) -> SpecSource:
        """The spec as plain data (:meth:`SpecSource.read` of :attr:`spec`)."""
        return SpecSource.read(self.spec)

    def state_set(self) -> StateSet:
        """Make the study's initial states (the bench's sampler, or the CSV file).

        Returns
        -------
        StateSet
            The states ``(S, n)``.

        Raises
        ------
        SpecError
            As :meth:`StateSet.sample` or :meth:`StateSet.from_csv`.
        """
        model = self.source.load().model
        if self.states_file is not None:
            return StateSet.from_csv(self.states_file, model)
        return StateSet.sample(model, self.states, self.seed)

    def grids(self) -> list[Grid]:
        """Make one grid per accuracy tier; the NMPC cells (no tier) in the first only.

        Returns
        -------
        list of Grid
            Each with the plan's solvers and horizons, the spec's order and first decay rate.
        """
        spec = self.source.load()
        nmpc = [m for m in self.methods if m != "impc"]
        grids = []
        for k, tier in enumerate(self.accuracy):
            methods = (["impc"] if "impc" in self.methods else []) + (nmpc if k == 0 else [])
            if methods:
                grids.append(
                    Grid(
                        methods=tuple(methods),
                        solvers=self.solvers,
                        horizons=self.horizons,
                        mcbfs=(spec.mpc.mcbf,),
                        gammas=(spec.mpc.gamma[0],),
                        accuracy=tier,
                    )
                )
        return grids

    def config_ids(self) -> list[str]:
        """List the store's configuration ids of every cell of the study.

        Returns
        -------
        list of str
            :meth:`BenchConfig.config_id` of every cell of :meth:`grids`, grid by grid.
        """
        source = self.source
        base = source.load()
        return [c.config_id(source.hash) for g in self.grids() for c in g.configs(base)]

    def trials(self, store: str | Path) -> pd.DataFrame:
        """Read the study's trials of ``store``: its cells, its states.

        Parameters
        ----------
        store : str or Path
            The benchmark store.

        Returns
        -------
        DataFrame
            :func:`~impc_framework.bench.load_trials` rows (decoded) of the study's
            configurations and state indices, with ``tier`` (the accuracy, ``NMPC`` for an
            NMPC cell) and ``plugin`` (the solver, ``nmpc-<solver>`` for an NMPC cell).

        Raises
        ------
        StoreError
            As :func:`~impc_framework.bench.load_trials`.
        """
        from impc_framework.bench import load_trials

        df = load_trials(store)
        count = len(self.state_set().states)
        df = df[df.config_id.isin(self.config_ids()) & (df.state_index < count)].copy()
        df["tier"] = df.accuracy.where(df.method == "impc", "NMPC")
        df["plugin"] = df.solver.where(df.method == "impc", "nmpc-" + df.solver)
        return df.reset_index(drop=True)

    def spec_facts(self) -> dict[str, str]:
        """Give the spec's provenance: name, file, SHA-256 of the file and hash of its document.

        Returns
        -------
        dict of str to str
            ``spec``, ``spec_file``, ``spec_file_sha256`` (``(built-in)`` when the origin is
            not a file) and ``spec_hash`` (:attr:`SpecSource.hash`).
        """
        source = self.source
        return {
            "spec": source.load().name,
            "spec_file": source.origin,
            "spec_file_sha256": _file_hash(source.origin) or "(built-in)",
            "spec_hash": source.hash,
        }

    def command(self, out: str | Path, store: str | Path | None) -> str:
        """Write the ``impc study`` command that regenerates this study into ``out``.

        Parameters
        ----------
        out : str or Path
            The report folder.
        store : str or Path or None
            The store, when not the default.

        Returns
        -------
        str
            The shell-quoted command.
        """
        words = ["impc", "study", self.spec, "--out", str(out)]
        words += ["--solvers", ",".join(self.solvers), "--accuracy", ",".join(self.accuracy)]
        words += ["--horizons", ",".join(map(str, self.horizons))]
        words += ["--methods", ",".join(self.methods), "--seed", str(self.seed)]
        if self.states_file is not None:
            words += ["--states-file", self.states_file]
        else:
            words += ["--states", str(self.states)]
        if self.plane:
            words += ["--plane", ",".join(self.plane)]
        if store is not None:
            words += ["--store", str(store)]
        return shlex.join(words) + (" --quick" if self.quick else "")


def agreement_tolerance(tier: str) -> float:
    """Give the largest ``|Δu₀|∞`` between plugins that still agree at ``tier``: √ε of the tier.

    A solution accurate to ε moves the input by about √ε near a weakly active constraint
    (0.03 at ``low``, 0.001 at ``mid``, 3e-5 at ``high``).

    Parameters
    ----------
    tier : str
        An accuracy tier or profile.

    Returns
    -------
    float
        √ε of the tier; NaN for a profile, which belongs to one solver and has no other
        plugin to agree with.
    """
    return float(np.sqrt(ACCURACY_TIERS.get(tier, np.nan)))


def input_spread(trials: pd.DataFrame) -> pd.DataFrame:
    """Measure how far the plugins' first inputs lie apart, per tier, horizon and state.

    Parameters
    ----------
    trials : DataFrame
        iMPC rows of :meth:`StudyPlan.trials` (``tier``, ``horizon``, ``state_index``, ``u0``).

    Returns
    -------
    DataFrame
        One row per ``(tier, horizon, state_index)``: ``spread`` the max over the input's
        components of (max − min) across the plugins that applied an input (NaN with fewer
        than two), and ``status_disagrees``: some plugin applied an input and another did
        not.
    """
    rows = []
    for (tier, N, i), group in trials.groupby(["tier", "horizon", "state_index"], sort=True):
        applied = [np.asarray(u, dtype=float) for u in group.u0 if u is not None]
        spread = float(np.ptp(np.vstack(applied), axis=0).max()) if len(applied) > 1 else np.nan
        disagrees = 0 < len(applied) < len(group)
        rows.append((tier, N, i, spread, disagrees))
    return pd.DataFrame(
        rows, columns=["tier", "horizon", "state_index", "spread", "status_disagrees"]
    )


def _integers(values: Sequence[Any], field: str) -> tuple[int, ...]:
    out = []
    for v in values:
        if isinstance(v, bool) or not float(v).is_integer() or int(v) < 1:
            raise SpecError(field, v, "must be an integer ≥ 1")
        out.append(int(v))
    return tuple(dict.fromkeys(out))


def plan_study(
    spec: str | Path,
    *,
    solvers: Sequence[str] | None = None,
    accuracy: Sequence[str] | None = None,
    horizons: Sequence[int] | None = None,
    methods: Sequence[str] | None = None,
    states: int | None = None,
    states_file: str | Path | None = None,
    seed: int = 0,
    quick: bool = False,
    plane: Sequence[str] | None = None,
) -> StudyPlan:
    """Check every argument of a study and fill in the defaults, before any work.

    Defaults: every installed QP plugin; the tiers ``low, mid, high`` (``quick``: the spec's);
    N ∈ {4, 8, …, 24} (``quick``: half the spec's horizon and the spec's); methods
    ``impc, nmpc``; 100 sampled states (``quick``: 6). Repeated values are dropped.

    Parameters
    ----------
    spec : str or Path
        The spec file or built-in name.
    solvers : sequence of str, optional
        QP solver plugins of the iMPC.
    accuracy : sequence of str, optional
        Accuracy tiers or profiles (a profile only with its own solver alone).
    horizons : sequence of int, optional
        Horizons N, each ≥ 1 and valid for the spec.
    methods : sequence of str, optional
        Among :data:`~impc_framework.bench.grid.BENCH_METHODS`.
    states : int, optional
        Number of sampled states.
    states_file : str or Path, optional
        A CSV of initial states instead (:meth:`StateSet.from_csv`).
    seed : int
        The sampler's seed, ≥ 0.
    quick : bool
        The quick defaults, for CI.
    plane : sequence of str, optional
        Two state names the figures draw.

    Returns
    -------
    StudyPlan
        The checked plan.

    Raises
    ------
    SpecError
        A spec that does not load, an unknown tier or method, a horizon, state count or seed
        that is not a positive integer, both ``states`` and ``states_file``, a states file
        that does not fit the spec, a ``plane`` that is not two distinct states.
    SolverNotFound
        An unknown solver plugin.
    """
    from impc_framework.model.spec import load_spec

    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SpecError("seed", seed, "must be an integer ≥ 0")
    source = SpecSource.read(str(spec))
    base = source.load()
    methods = tuple(dict.fromkeys(methods or DEFAULT_METHODS))
    unknown = [m for m in methods if m not in BENCH_METHODS]
    if unknown:
        raise SpecError("methods", ",".join(unknown), f"must be among {', '.join(BENCH_METHODS)}")
    solvers = tuple(dict.fromkeys(solvers or solver_names()))
    for name in solvers:
        get_solver(name)
    accuracy = tuple(dict.fromkeys(accuracy or ((base.mpc.accuracy,) if quick else ACCURACY_TIERS)))
    for tier in accuracy:
        if tier not in ACCURACY_TIERS and tier not in ACCURACY_PROFILES:
            known = ", ".join([*ACCURACY_TIERS, *ACCURACY_PROFILES])
            raise SpecError("accuracy", tier, f"must be among {known}")
        owner = ACCURACY_PROFILES.get(tier)
        if owner is not None and set(solvers) != {owner}:
            raise SpecError("accuracy", tier, f"is the profile of {owner}: use --solvers {owner}")
    N = base.mpc.horizon
    horizons = _integers(horizons or ((max(N // 2, 1), N) if quick else FULL_HORIZONS), "horizons")
    for n in horizons:
        load_spec(source.document, horizon=n)
    if states is not None and states_file is not None:
        raise SpecError("states", states, "give either --states COUNT or --states-file CSV")
    if states_file is None and states is None:
        states = QUICK_STATES if quick else FULL_STATES
    chosen_plane = None
    if plane is not None:
        chosen_plane = tuple(name.strip() for name in plane)
        resolve_plane(base, chosen_plane)
    plan = StudyPlan(
        spec=str(spec),
        solvers=solvers,
        accuracy=accuracy,
        horizons=tuple(sorted(horizons)),
        methods=methods,
        states=states,
        states_file=None if states_file is None else str(states_file),
        seed=seed,
        quick=quick,
        plane=chosen_plane,
    )
    plan.state_set()  # a bad count or file fails here, before any work
    return plan


def sweep_study(
    plan: StudyPlan,
    store: str | Path,
    log: Callable[[str], None] = print,
    progress: bool = False,
) -> int:
    """Sweep the plan's cells into ``store``, resuming, one sweep per grid.

    Parameters
    ----------
    plan : StudyPlan
        The study.
    store : str or Path
        The benchmark store.
    log : callable
        Called with one line per grid swept.
    progress : bool
        Show the sweeps' progress bars.

    Returns
    -------
    int
        How many trials were new.

    Raises
    ------
    StoreError
        As :func:`~impc_framework.bench.run_sweep`, for a store it refuses.
    """
    from impc_framework.bench import run_sweep

    states = plan.state_set()
    inserted = 0
    for grid in plan.grids():
        result = run_sweep(plan.spec, grid, states, store=store, progress=progress)
        inserted += result.inserted
        log(
            f"sweep ({grid.accuracy}): {result.inserted} new trials, "
            f"{result.skipped} already stored, {result.wall_time_s:.1f} s"
        )
    return inserted


@dataclass(frozen=True)
class StudyResult:
    """A finished study: the report and how many trials its sweep added to the store.

    Parameters
    ----------
    report : ReportResult
        The report written.
    store : Path
        The benchmark store.
    inserted : int
        Trials the sweep added.
    """

    report: ReportResult
    store: Path
    inserted: int


def run_study(
    plan: StudyPlan,
    out_dir: str | Path,
    *,
    store: str | Path | None = None,
    log: Callable[[str], None] = print,
    progress: bool = False,
) -> StudyResult:
    """Sweep ``plan`` into ``store`` and write the report into ``out_dir``.

    A second run with the same plan and store runs no trial again.

    Parameters
    ----------
    plan : StudyPlan
        The study (:func:`plan_study`).
    out_dir : str or Path
        The report folder; created as needed.
    store : str or Path, optional
        The benchmark store; default ``<out_dir>/bench.sqlite``.
    log : callable
        Called with each line of progress.
    progress : bool
        Show the sweeps' progress bars.

    Returns
    -------
    StudyResult
        The report, the store and how many trials were new.

    Raises
    ------
    StoreError
        As :func:`~impc_framework.bench.run_sweep`, for a store it refuses.
    SpecError
        As :func:`~impc_framework.reporting.report.run_report`.
    """
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    path = Path(store).resolve() if store is not None else out / "bench.sqlite"
    inserted = sweep_study(plan, path, log, progress)
    report = run_report(
        out,
        quick=plan.quick,
        store=path,
        seed=plan.seed,
        log=log,
        definition=SPEC_REPORT,
        parameters=plan.parameters(),
        command=plan.command(out_dir, store),
        facts=plan.spec_facts(),
    )
    return StudyResult(report, path, inserted)
