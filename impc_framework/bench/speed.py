"""The speed benchmark: iMPC schemes and solvers against the NMPC, side by side in one run.

Two protocols per horizon N, every contender interleaved in a seeded order: ``cold`` (one
time step from a fresh controller on each of the paper's benchmark states, and the quality of
its plan on the true dynamics) and ``loop`` (the paper's closed loop, ``repeats`` times). The
time of one QP iteration of an iMPC contender is split into ``linearize``, ``map``,
``solver`` and ``glue``. Contenders are the rows of :data:`CONTENDERS`; acados runs in a
worker process in its own environment (docs/choices.md, "The speed benchmark").

:func:`run` makes the record (``impc bench-speed --json``); the report
(``studies/speed_benchmark.ipynb``) reads it back through :func:`load_record`,
:func:`summary_frame`, :func:`speedup_frame`, :func:`printed_table` and :func:`check_targets`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from impc_framework.closedloop.factory import make_controller
from impc_framework.closedloop.loop import simulate
from impc_framework.data import data_path
from impc_framework.errors import SpecError, StoreError
from impc_framework.model.spec import Spec, load_spec
from impc_framework.provenance import machine, now, versions

HORIZONS = (12, 24, 48, 96)
PROTOCOLS = ("cold", "loop")
# ``impc bench-speed --quick`` and the report's quick study: one horizon, a few states.
QUICK_HORIZONS, QUICK_COUNT, QUICK_REPEATS = (24,), 10, 1
# The committed full record the report reads, relative to the repository root.
RECORD = Path("benchmarks") / "results" / "speed.json"
RECORD_COMMAND = f"impc bench-speed --json {RECORD.as_posix()}"
RECORD_KEYS = (
    "spec",
    "count",
    "repeats",
    "seed",
    "accuracy",
    "contenders",
    "versions",
    "machine",
    "created_at",
    "horizons",
)


@dataclass(frozen=True)
class Contender:
    """One column of the benchmark: a method with its solver and configuration.

    Parameters
    ----------
    label : str
        The contender's name in the record and tables (``"impc tr piqp"``).
    method : str
        ``impc``, ``nmpc`` or ``acados``.
    solver : str, optional
        The iMPC's QP solver plugin (``None`` for the NMPC and acados).
    mpc : mapping
        Overrides of the spec's ``mpc`` section (``linearization``, ``globalization``, …).
    options : mapping
        Keyword arguments of the controller (``nlp_solver``, ``jit``, ``variant``, …).
    protocols : tuple of str
        The protocols it runs, among :data:`PROTOCOLS`.
    """

    label: str
    method: str
    solver: str | None = None
    mpc: Mapping[str, Any] = field(default_factory=dict)
    options: Mapping[str, Any] = field(default_factory=dict)
    protocols: tuple[str, ...] = PROTOCOLS


PAPER = {"linearization": "previous-iterate"}
TRUST_REGION = {"linearization": "sqp", "globalization": "trust-region"}
RTI = {**TRUST_REGION, "convergence": {"qps_per_step": 1}}

# The first NMPC row is the reference of every ratio; a baseline is one more row. FATROP runs
# without JIT here (its C compile takes 10-50 s per horizon; benchmarks/nlp_baselines.py
# measures JIT apart).
CONTENDERS: tuple[Contender, ...] = (
    Contender("nmpc ipopt", "nmpc"),
    Contender("nmpc fatrop", "nmpc", options={"nlp_solver": "fatrop"}),
    # The strongest NMPC a user could pick: FATROP with the NLP's functions compiled to C
    # (22 % faster at N = 24, benchmarks/nlp_baselines.py); its compile is outside the timing.
    Contender("nmpc fatrop jit", "nmpc", options={"nlp_solver": "fatrop", "jit": True}),
    Contender("impc paper osqp", "impc", "osqp", PAPER),
    Contender("impc paper piqp", "impc", "piqp", PAPER),
    Contender("impc tr osqp", "impc", "osqp", TRUST_REGION),
    Contender("impc tr piqp", "impc", "piqp", TRUST_REGION),
    Contender("impc tr-rti piqp", "impc", "piqp", RTI, protocols=("loop",)),
    # The compiled per-iteration path (impc_framework/cftoc/compiled.py); DAQP (its ω slacks
    # soft rows) loses to PIQP 1.1-1.4x at N = 24, 2x at 48 and 6x at 96
    # (benchmarks/qp_path.py), so it is measured there, not here.
    Contender("impc tr piqp compiled", "impc", "piqp", {**TRUST_REGION, "path": "compiled"}),
    Contender(
        "impc tr-rti piqp compiled",
        "impc",
        "piqp",
        {**RTI, "path": "compiled"},
        protocols=("loop",),
    ),
    # Algorithm 1 as generated C (control/generated.py): DAQP on the condensed QP, the scheme
    # and the merit in one C call per step; its build is outside the timing.
    Contender("impc tr generated", "impc", "daqp", {**TRUST_REGION, "path": "generated"}),
    Contender(
        "impc tr-rti generated",
        "impc",
        "daqp",
        {**RTI, "path": "generated"},
        protocols=("loop",),
    ),
    Contender(
        "impc paper-rti piqp",
        "impc",
        "piqp",
        {**PAPER, "convergence": {"qps_per_step": 1}},
        protocols=("loop",),
    ),
    # acados on the same stage-wise NLP, in its own environment (benchmarks/acados/setup.sh);
    # skipped, with that command, where it is not built.
    Contender("acados sqp", "acados", options={"variant": "sqp"}),
    Contender("acados rti-1", "acados", options={"variant": "rti-1"}),
    Contender("acados rti-3", "acados", options={"variant": "rti-3"}),
)


def plan_quality(spec: Spec, x0: np.ndarray, U: np.ndarray) -> tuple[float, float]:
    """Price inputs rolled out from ``x0`` on the true dynamics: tracking cost and ``min h``.

    The cost is Eq. (16a)'s (``Q``, ``R``, ``P``; no slack term, so every method's plan is
    priced by the same function).

    Parameters
    ----------
    spec : Spec
        Its model's dynamics and barriers, its ``mpc`` weights, target and input reference.
    x0 : (n,) ndarray
        The initial state.
    U : (N, q) ndarray
        The plan's inputs.

    Returns
    -------
    tuple of float
        ``(cost, min h)``: ``min h`` over every barrier and the ``N + 1`` rolled-out states
        (``inf`` without barriers).
    """
    cfg, model = spec.mpc, spec.model
    X = model.system.rollout(x0, U)
    dx, du = X - cfg.target, U - cfg.input_ref
    cost = (
        np.einsum("ki,ij,kj->", dx[:-1], cfg.Q, dx[:-1])
        + dx[-1] @ cfg.P @ dx[-1]
        + np.einsum("ki,ij,kj->", du, cfg.R, du)
    )
    h = model.barrier_values(X)
    return float(cost), float(h.min()) if h.size else float("inf")


def _split(results: Sequence[Any]) -> dict[str, float]:
    """Mean per-QP ms of linearize / map / solver / glue over the results' iterations."""
    parts = {"linearize": [], "map": [], "solver": [], "glue": []}
    for r in results:
        t = r.timings
        solver = np.nan_to_num(t.solver, nan=0.0)
        parts["linearize"].append(t.linearize)
        parts["map"].append(t.update)
        parts["solver"].append(solver)
        parts["glue"].append(t.total - t.linearize - t.update - solver)
    return {
        k: 1e3 * float(np.concatenate(v).mean()) if v else float("nan") for k, v in parts.items()
    }


def _stats(times_s: Sequence[float]) -> dict[str, float]:
    t = 1e3 * np.asarray(times_s, dtype=float)
    if t.size == 0:
        return {"mean_ms": float("nan"), "median_ms": float("nan"), "p90_ms": float("nan")}
    return {
        "mean_ms": float(t.mean()),
        "median_ms": float(np.median(t)),
        "p90_ms": float(np.percentile(t, 90)),
    }


def _native(wall_s: Sequence[float], native_s: Sequence[float]) -> dict[str, float]:
    """For a generated-C contender: the mean and median ms of each step inside C, and of the
    Python around it (the step's wall time less its C time); nothing for the others."""
    native = np.asarray(native_s, dtype=float)
    if native.size == 0 or not np.all(np.isfinite(native)):
        return {}
    python = np.asarray(wall_s, dtype=float) - native
    return {
        "native_mean_ms": 1e3 * float(native.mean()),
        "native_median_ms": 1e3 * float(np.median(native)),
        "python_mean_ms": 1e3 * float(python.mean()),
        "python_median_ms": 1e3 * float(np.median(python)),
    }


def _build(spec: Spec, contender: Contender, horizon: int) -> Any:
    overrides = dict(contender.mpc)
    if contender.method == "impc":
        overrides.setdefault("accuracy", spec.mpc.accuracy)
    tuned = load_spec(spec.source, horizon=horizon, **overrides)
    if contender.method == "acados":
        from impc_framework.baselines.acados import AcadosNMPC

        return AcadosNMPC(tuned, **contender.options)
    return make_controller(tuned, contender.method, contender.solver, **contender.options)


def _available(
    contenders: Sequence[Contender], log: Any, root: Path | None = None
) -> tuple[list[Contender], dict]:
    """The contenders that can run here (acados' env looked for under ``root``, default this
    checkout), and the skipped ones with the reason."""
    from impc_framework.baselines.acados import missing_reason

    needed = any(c.method == "acados" for c in contenders)
    reason = missing_reason(root) if needed else None
    skipped = {c.label: reason for c in contenders if c.method == "acados" and reason}
    for label in skipped:
        log(f"{label}: skipped, {reason}")
    return [c for c in contenders if c.label not in skipped], skipped


def _pipe_ms(ctrl: Any) -> dict[str, float]:
    """The mean pipe round trip beyond a worker's own step time (ms), for worker contenders."""
    pipe = getattr(ctrl, "pipe_s", None)
    return {"pipe_ms": 1e3 * float(np.mean(pipe))} if pipe else {}


def _cold_summary(rows: list[dict[str, Any]], ref: list[dict[str, Any]]) -> dict[str, Any]:
    applied = np.array([r["applied"] for r in rows])
    cost = np.array([r["cost"] for r in rows])
    ref_cost = np.array([r["cost"] for r in ref])
    both = applied & np.array([r["applied"] for r in ref])
    ratio = cost[both] / ref_cost[both]
    du0 = [np.max(np.abs(np.subtract(a["u0"], b["u0"]))) for a, b in zip(rows, ref, strict=True)]
    du0 = np.array(du0)[both]
    n = len(rows)
    return {
        **_stats([r["wall_s"] for r in rows]),
        **_native([r["wall_s"] for r in rows], [r.get("native_s", np.nan) for r in rows]),
        "qps_per_step": float(np.mean([r["iterations"] for r in rows])),
        "infeasible_pct": 100.0 * float(np.mean(~applied)),
        "jmax_pct": 100.0 * sum(r["status"] == "max_iterations" for r in rows) / n,
        "into_obstacle": int(sum(r["applied"] and r["min_h"] < 0 for r in rows)),
        "cost_ratio_median": float(np.median(ratio)) if ratio.size else float("nan"),
        "cost_ratio_p90": float(np.percentile(ratio, 90)) if ratio.size else float("nan"),
        "du0_median": float(np.median(du0)) if du0.size else float("nan"),
    }


def run(
    spec: str = "unicycle",
    horizons: Sequence[int] = HORIZONS,
    count: int = 100,
    repeats: int = 3,
    seed: int = 0,
    contenders: Sequence[Contender] = CONTENDERS,
    protocols: Sequence[str] = PROTOCOLS,
    accuracy: str | None = None,
    log: Any = print,
) -> dict[str, Any]:
    """Run the protocols for every horizon and return the JSON-ready record.

    Contenders whose environment is missing (acados) are skipped, with the reason recorded;
    the first NMPC contender is the reference of every ratio. Each horizon's table is logged
    as it is done.

    Parameters
    ----------
    spec : str
        Spec file or built-in name.
    horizons : sequence of int
        Horizons N.
    count : int
        Benchmark states of the ``cold`` protocol: the first ``count`` of
        ``initial_states_1000.csv``, in ``1..1000``.
    repeats : int
        Closed loops per contender in the ``loop`` protocol.
    seed : int
        Seed of the contenders' interleaved order.
    contenders : sequence of Contender
        The columns; at least one NMPC among them.
    protocols : sequence of str
        Among :data:`PROTOCOLS`.
    accuracy : str, optional
        The iMPC's accuracy tier (the spec's when ``None``).
    log : callable
        Called with each line of progress and of the tables.

    Returns
    -------
    dict
        The record: the :data:`RECORD_KEYS`, ``states`` and ``skipped``, and per horizon
        (key ``str(N)``) the ``cold`` summaries with their ``cold_trials`` and the ``loop``
        summaries, per contender label.

    Raises
    ------
    SpecError
        For an unknown protocol, no NMPC contender, a count outside ``1..1000``, or a spec
        that does not load.
    """
    unknown = sorted(set(protocols) - set(PROTOCOLS))
    if unknown:
        raise SpecError("protocols", unknown, f"must be among {', '.join(PROTOCOLS)}")
    if not (1 <= count <= 1000):
        raise SpecError("count", count, "must lie in 1..1000 (the paper's states)")
    nmpcs = [c for c in contenders if c.method == "nmpc"]
    if not nmpcs:
        raise SpecError("contenders", [c.label for c in contenders], "need an NMPC reference")
    reference = nmpcs[0].label
    contenders, skipped = _available(contenders, log)
    base = load_spec(spec) if accuracy is None else load_spec(spec, accuracy=accuracy)
    states_file = data_path("initial_states_1000.csv")
    states = np.loadtxt(states_file, delimiter=",", skiprows=1)[:count]
    rng = np.random.default_rng(seed)
    record: dict[str, Any] = {
        "spec": base.source,
        "states": str(states_file),
        "count": len(states),
        "repeats": repeats,
        "seed": seed,
        "accuracy": base.mpc.accuracy,
        "contenders": [
            {"label": c.label, "method": c.method, "solver": c.solver, "mpc": dict(c.mpc)}
            for c in contenders
        ],
        "versions": versions(),
        "skipped": skipped,
        "machine": machine(),
        "created_at": now(),
        "horizons": {},
    }
    log(
        f"speed benchmark: {base.source}, accuracy {base.mpc.accuracy}, seed {seed}; "
        f"{machine()['cpu']}, {machine()['cores']} cores; {now()}"
    )
    log("versions: " + ", ".join(f"{k} {v}" for k, v in record["versions"].items()))
    for N in horizons:
        ctrls = {c.label: _build(base, c, N) for c in contenders}
        # A worker's environment has versions of its own.
        worker = {
            k: v for c in ctrls.values() for k, v in getattr(c, "worker_versions", {}).items()
        }
        if worker and not worker.items() <= record["versions"].items():
            record["versions"].update(worker)
            log("worker versions: " + ", ".join(f"{k} {v}" for k, v in worker.items()))
        out: dict[str, Any] = {}
        if "cold" in protocols:
            cold = [c for c in contenders if "cold" in c.protocols]
            rows: dict[str, list] = {c.label: [] for c in cold}
            splits: dict[str, list] = {c.label: [] for c in cold}
            for c in cold:
                ctrls[c.label].step(states[0])
                getattr(ctrls[c.label], "pipe_s", []).clear()
            for x0 in states:
                for i in rng.permutation(len(cold)):
                    c = cold[i]
                    ctrl = ctrls[c.label]
                    ctrl.reset()
                    start = time.perf_counter()
                    result = ctrl.step(x0)
                    wall = time.perf_counter() - start
                    if c.method == "acados":  # the worker's own step, not the pipe
                        wall = result.time_s
                    applied = result.status.applied
                    cost, min_h = plan_quality(base, x0, result.U) if applied else (np.nan, np.nan)
                    rows[c.label].append(
                        {
                            "wall_s": wall,
                            "native_s": getattr(result, "native_time_s", float("nan")),
                            "iterations": result.iterations,
                            "status": result.status.value,
                            "applied": applied,
                            "cost": cost,
                            "min_h": min_h,
                            "u0": result.u.tolist(),
                        }
                    )
                    if c.method == "impc":
                        splits[c.label].append(result)
            out["cold"] = {
                label: {
                    **_cold_summary(r, rows[reference]),
                    **_split(splits[label]),
                    **_pipe_ms(ctrls[label]),
                }
                for label, r in rows.items()
            }
            out["cold_trials"] = rows
            _print_table(log, N, "cold one step", out["cold"], reference, cold=True)
        if "loop" in protocols:
            loop = [c for c in contenders if "loop" in c.protocols]
            steps: dict[str, list] = {c.label: [] for c in loop}
            results: dict[str, list] = {c.label: [] for c in loop}
            trajs: dict[str, Any] = {}
            for c in loop:  # the pipe of the loop alone
                getattr(ctrls[c.label], "pipe_s", []).clear()
            for _ in range(repeats):
                for i in rng.permutation(len(loop)):
                    c = loop[i]
                    traj = simulate(ctrls[c.label])
                    trajs[c.label] = traj
                    steps[c.label].extend(r.time_s for r in traj.results)
                    results[c.label].extend(traj.results)
            ref_cost = _loop_cost(base, trajs[reference])
            out["loop"] = {}
            for c in loop:
                traj = trajs[c.label]
                out["loop"][c.label] = {
                    **_stats(steps[c.label]),
                    **_native(steps[c.label], [r.native_time_s for r in results[c.label]]),
                    "qps_per_step": float(np.mean([r.iterations for r in results[c.label]])),
                    "status": traj.status,
                    "min_h": traj.min_h,
                    "final_distance": traj.distance(base.mpc.target, base.mpc.distance_states),
                    "cost_ratio": _loop_cost(base, traj) / ref_cost,
                    **(_split(results[c.label]) if c.method == "impc" else {}),
                    **_pipe_ms(ctrls[c.label]),
                }
            _print_table(log, N, "closed loop, per step", out["loop"], reference, cold=False)
        record["horizons"][str(N)] = out
        for ctrl in ctrls.values():
            getattr(ctrl, "close", lambda: None)()
    return record


def _loop_cost(spec: Spec, traj: Any) -> float:
    """Tracking cost of a closed loop's states and applied inputs (Eq. (16a)'s weights)."""
    cfg = spec.mpc
    dx, du = traj.states - cfg.target, traj.inputs - cfg.input_ref
    return float(np.einsum("ki,ij,kj->", dx, cfg.Q, dx) + np.einsum("ki,ij,kj->", du, cfg.R, du))


def _print_table(
    log: Any, N: int, title: str, summary: dict[str, dict], reference: str, *, cold: bool
) -> None:
    ref = summary[reference]
    log(f"\nN = {N}: {title} (speed-up = {reference} time / time)")
    quality = (
        "  infeas%  jmax%  obst  cost×(med/p90)  |Δu0|" if cold else "  status     min h  cost×"
    )
    log(
        f"{'contender':<18}{'mean':>8}{'median':>8}{'p90':>8}{'×mean':>7}{'×med':>7}"
        f"{'QPs':>7}  lin/map/solver/glue ms per QP" + quality
    )
    for label, s in summary.items():
        split = (
            f"pipe {s['pipe_ms']:.3f} ms per step"
            if "pipe_ms" in s
            else f"{s['linearize']:.3f}/{s['map']:.3f}/{s['solver']:.3f}/{s['glue']:.3f}"
            if "linearize" in s
            else "-"
        )
        head = (
            f"{label:<18}{s['mean_ms']:>8.2f}{s['median_ms']:>8.2f}{s['p90_ms']:>8.2f}"
            f"{ref['mean_ms'] / s['mean_ms']:>7.2f}{ref['median_ms'] / s['median_ms']:>7.2f}"
            f"{s['qps_per_step']:>7.1f}  {split:<29}"
        )
        if cold:
            tail = (
                f"{s['infeasible_pct']:>7.1f}{s['jmax_pct']:>7.1f}{s['into_obstacle']:>6d}"
                f"  {s['cost_ratio_median']:.4f}/{s['cost_ratio_p90']:.4f}"
                f"  {s['du0_median']:.3g}"
            )
        else:
            tail = f"  {s['status']:<10}{s['min_h']:>6.3f}  {s['cost_ratio']:.4f}"
        log(head + tail)


def quick_record(seed: int = 0, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the benchmark of ``impc bench-speed --quick`` and return its record.

    :data:`QUICK_COUNT` states at :data:`QUICK_HORIZONS`, :data:`QUICK_REPEATS` closed loop
    per contender, every contender, the unicycle spec.

    Parameters
    ----------
    seed : int
        Seed of the contenders' interleaved order.
    log : callable
        Called with each line of progress and of the tables.

    Returns
    -------
    dict
        The record, as :func:`run` returns it.
    """
    return run(
        horizons=QUICK_HORIZONS,
        count=QUICK_COUNT,
        repeats=QUICK_REPEATS,
        seed=seed,
        log=log,
    )


# --------------------------------------------------------------------------- reading a record

SPLIT = ("linearize", "map", "solver", "glue")
# The rows of the shipped default (``sqp`` under the trust region, generated C) and of the
# paper's scheme, and the horizon of the paper's benchmark, which the report's findings quote.
DEFAULT_CONTENDER, PAPER_CONTENDER = "impc tr generated", "impc paper piqp"
FINDING_HORIZON = 24
# The targets besides the speed-ups: the time of one QP of a cold step (all four parts of the
# split), the plans' and the closed loop's rolled-out cost relative to the NMPC's.
TARGET_QP_MS = 0.2
TARGET_COST_RATIO = 1.01
TARGET_JMAX_PCT = 2.0
TARGET_INFEASIBLE_POINTS = 1.0
# The contenders a speed-up is measured over: the NMPC baselines and acados.
BASELINE_METHODS = ("nmpc", "acados")


def baseline_name(label: str) -> str:
    """Name a baseline as the report does: ``"nmpc ipopt"`` → ``"IPOPT"``.

    ``"acados sqp"`` becomes ``"ACADOS SQP"``.

    Parameters
    ----------
    label : str
        The contender's label.

    Returns
    -------
    str
        The label without its ``nmpc`` prefix, in capitals.
    """
    return label.removeprefix("nmpc ").upper()


@dataclass(frozen=True)
class SpeedupTarget:
    """A speed target: the ``protocol``'s speed-up over ``baseline`` of at least ``factor``.

    Parameters
    ----------
    protocol : str
        ``cold`` or ``loop``.
    baseline : str
        Label of the NMPC contender the speed-up is over.
    factor : float
        The speed-up asked for.
    strict : bool
        Ask for more than ``factor`` instead of at least.
    """

    protocol: str
    baseline: str
    factor: float
    strict: bool = False

    @property
    def name(self) -> str:
        """The target as the report states it: ``"cold ≥ 5× IPOPT"``."""
        relation = ">" if self.strict else "≥"
        return f"{self.protocol} {relation} {self.factor:g}× {baseline_name(self.baseline)}"

    def met(self, speedup: float) -> bool:
        """Tell whether a measured speed-up meets the target.

        Parameters
        ----------
        speedup : float
            The baseline's time over the contender's.

        Returns
        -------
        bool
            ``speedup > factor`` when strict, else ``speedup >= factor``.
        """
        return speedup > self.factor if self.strict else speedup >= self.factor


SPEEDUP_TARGETS = (
    SpeedupTarget("loop", "acados rti-1", 2.0),
    SpeedupTarget("loop", "nmpc ipopt", 15.0),
    SpeedupTarget("loop", "nmpc fatrop jit", 5.0),
    SpeedupTarget("cold", "nmpc ipopt", 10.0),
    SpeedupTarget("cold", "nmpc fatrop jit", 4.0),
    SpeedupTarget("cold", "acados sqp", 8.0),
)


def default_record() -> Path:
    """Locate the committed record (:data:`RECORD`) of the source checkout this package runs from.

    Returns
    -------
    Path
        ``<checkout>/benchmarks/results/speed.json`` (it may not exist outside a checkout).
    """
    return Path(__file__).resolve().parents[2] / RECORD


def load_record(path: str | Path, protocols: Sequence[str] = PROTOCOLS) -> dict[str, Any]:
    """Read a record of ``impc bench-speed --json`` and check that it is one.

    Every horizon must hold each of ``protocols``, and every contender it summarizes must be
    listed in the record's ``contenders``, among them an NMPC (the reference of the ratios).

    Parameters
    ----------
    path : str or Path
        The JSON file.
    protocols : sequence of str
        The protocols every horizon must hold.

    Returns
    -------
    dict
        The record, as :func:`run` returned it.

    Raises
    ------
    StoreError
        Field ``record``, naming the path, what is wrong and the command that makes a record.
    """
    path = Path(path)
    remake = f"make it with `{RECORD_COMMAND}` (from the repository root)"
    if not path.is_file():
        raise StoreError("record", str(path), f"does not exist: {remake}")
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise StoreError("record", str(path), f"is not JSON ({exc}): {remake}") from None
    missing = [k for k in RECORD_KEYS if k not in record] if isinstance(record, dict) else []
    if not isinstance(record, dict) or missing:
        raise StoreError(
            "record",
            str(path),
            f"is not a record of `impc bench-speed --json` (misses {missing or RECORD_KEYS}): "
            + remake,
        )
    if not record["horizons"]:
        raise StoreError("record", str(path), f"holds no horizon: {remake}")
    listed = {c["label"]: c["method"] for c in record["contenders"]}
    if "nmpc" not in listed.values():
        raise StoreError("record", str(path), "lists no NMPC contender, the reference of ratios")
    for N, measured in record["horizons"].items():
        absent = [p for p in protocols if p not in measured]
        if absent:
            raise StoreError(
                "record", str(path), f"has no {'/'.join(absent)} protocol at N = {N}: {remake}"
            )
        unknown = sorted({c for p in PROTOCOLS for c in measured.get(p, {})} - set(listed))
        if unknown:
            raise StoreError(
                "record", str(path), f"measures contenders it does not list ({unknown}) at N = {N}"
            )
    return record


def summary_frame(record: Mapping[str, Any]) -> pd.DataFrame:
    """Flatten a record into one row per (N, protocol, contender) of its summaries.

    Parameters
    ----------
    record : mapping
        A record of :func:`run` (:func:`load_record`).

    Returns
    -------
    DataFrame
        ``N``, ``protocol``, ``contender``, ``method``, the contender's summary columns, the
        split as ``linearize_ms``, ``map_ms``, ``solver_ms``, ``glue_ms`` and their sum
        ``qp_ms`` (NaN where a part is missing, as for the NMPC), ``status`` (loop only);
        sorted by protocol, N and the contenders' order in the record.
    """
    methods = {c["label"]: c["method"] for c in record["contenders"]}
    rows = []
    for N, measured in record["horizons"].items():
        for protocol in PROTOCOLS:
            for label, s in measured.get(protocol, {}).items():
                row = {"N": int(N), "protocol": protocol, "contender": label}
                row["method"] = methods[label]
                row.update({k: v for k, v in s.items() if k not in SPLIT})
                row.update({f"{k}_ms": s.get(k, np.nan) for k in SPLIT})
                rows.append(row)
    frame = pd.DataFrame(rows)
    if "status" not in frame:
        frame["status"] = None
    parts = frame[[f"{k}_ms" for k in SPLIT]].astype(float)
    frame["qp_ms"] = parts.sum(axis=1, min_count=len(SPLIT))
    order = {label: i for i, label in enumerate(methods)}
    return frame.sort_values(
        ["protocol", "N", "contender"], key=lambda c: c.map(order) if c.name == "contender" else c
    ).reset_index(drop=True)


def speedup_frame(frame: pd.DataFrame) -> pd.DataFrame:
    """Compute the speed-up of every contender over every NMPC, per horizon and protocol.

    Parameters
    ----------
    frame : DataFrame
        Rows of :func:`summary_frame` (any subset).

    Returns
    -------
    DataFrame
        One row per (N, protocol, contender, baseline, statistic ∈ {median, mean}):
        ``speedup`` the baseline's time over the contender's, with the contender's
        ``method`` and ``status``.
    """
    rows = []
    for (N, protocol), cell in frame.groupby(["N", "protocol"], sort=False):
        for base in cell[cell.method.isin(BASELINE_METHODS)].itertuples():
            for statistic in ("median", "mean"):
                column = f"{statistic}_ms"
                for c in cell.itertuples():
                    rows.append(
                        {
                            "N": N,
                            "protocol": protocol,
                            "contender": c.contender,
                            "method": c.method,
                            "status": c.status,
                            "baseline": base.contender,
                            "statistic": statistic,
                            "speedup": getattr(base, column) / getattr(c, column),
                        }
                    )
    return pd.DataFrame(rows)


def printed_table(frame: pd.DataFrame, protocol: str) -> pd.DataFrame:
    """Make the ``protocol``'s table of ``impc bench-speed`` with readable names and units.

    Parameters
    ----------
    frame : DataFrame
        Rows of :func:`summary_frame`, with at least one NMPC contender for ``protocol``.
    protocol : str
        ``cold`` or ``loop``.

    Returns
    -------
    DataFrame
        One row per (N, contender): times (ms), speed-ups over each NMPC (mean and median),
        QPs per step, the per-QP split (ms) and the quality columns of the protocol (for
        ``cold`` infeasible and j_max shares, plans into an obstacle, cost ratios, input
        difference; for ``loop`` status, ``min h``, final distance, cost ratio), the cost
        columns named after the first NMPC of ``frame``.
    """
    part = frame[frame.protocol == protocol]
    ups = speedup_frame(part)
    table = part[["N", "contender", "mean_ms", "median_ms", "p90_ms"]].rename(
        columns={"mean_ms": "mean (ms)", "median_ms": "median (ms)", "p90_ms": "p90 (ms)"}
    )
    for baseline in dict.fromkeys(ups.baseline):
        for statistic in ("mean", "median"):
            sel = ups[(ups.baseline == baseline) & (ups.statistic == statistic)]
            name = f"× {baseline_name(baseline)} {statistic}"
            table[name] = part.merge(sel, on=["N", "contender"], how="left").speedup.to_numpy()
    table["QPs per step"] = part.qps_per_step
    for k in SPLIT:
        table[f"{k} (ms/QP)"] = part[f"{k}_ms"]
    reference = baseline_name(part[part.method == "nmpc"].contender.iloc[0])
    if protocol == "cold":
        table["infeasible (%)"] = part.infeasible_pct
        table["j_max (%)"] = part.jmax_pct
        table["into obstacle (plans)"] = part.into_obstacle.astype(int)
        table[f"cost × {reference} median"] = part.cost_ratio_median
        table[f"cost × {reference} p90"] = part.cost_ratio_p90
        table[f"median |u0 − u0,{reference}|∞"] = part.du0_median
    else:
        table["status"] = part.status
        table["min h"] = part.min_h
        table["final distance (m)"] = part.final_distance
        table[f"cost × {reference}"] = part.cost_ratio
    return table.reset_index(drop=True)


def check_targets(frame: pd.DataFrame, N: int, contender: str) -> pd.DataFrame:
    """Check the speed and quality targets for ``contender`` at horizon ``N``.

    The speed-ups of :data:`SPEEDUP_TARGETS` (median and mean), and from the ``cold``
    protocol: time per QP, plan cost against the NMPC, plans into an obstacle, share of
    states reaching j_max, QPs per step against the paper's scheme, infeasible share against
    IPOPT's NMPC. A target whose baseline is not in the record is left out.

    Parameters
    ----------
    frame : DataFrame
        Rows of :func:`summary_frame`.
    N : int
        The horizon.
    contender : str
        The contender's label.

    Returns
    -------
    DataFrame
        Columns ``target``, ``statistic``, ``measured`` and ``met``, one row per check.
    """
    ups = speedup_frame(frame[frame.N == N])
    ups = ups[ups.contender == contender]
    rows = []
    for target in SPEEDUP_TARGETS:
        for statistic in ("median", "mean"):
            sel = ups[
                (ups.protocol == target.protocol)
                & (ups.baseline == target.baseline)
                & (ups.statistic == statistic)
            ]
            if not sel.empty:
                value = float(sel.speedup.iloc[0])
                rows.append((target.name, f"{statistic} speed-up", value, target.met(value)))
    at = frame[(frame.N == N) & (frame.protocol == "cold")].set_index("contender")
    if contender in at.index:
        cold = at.loc[contender]
        qp = float(cold.qp_ms)
        rows.append((f"cold ≤ {TARGET_QP_MS:g} ms per QP", "mean per QP", qp, qp <= TARGET_QP_MS))
        ratio = float(cold.cost_ratio_median)
        rows.append(
            (
                f"plan cost ≤ {TARGET_COST_RATIO:g}× NMPC",
                "median ratio",
                ratio,
                ratio <= TARGET_COST_RATIO,
            )
        )
        obstacle, jmax = float(cold.into_obstacle), float(cold.jmax_pct)
        rows.append(("no plan rolls into an obstacle", "plans", obstacle, obstacle == 0))
        rows.append(
            (
                f"j_max on ≤ {TARGET_JMAX_PCT:g} % of states",
                "% of states",
                jmax,
                jmax <= TARGET_JMAX_PCT,
            )
        )
        if PAPER_CONTENDER in at.index:
            qps, paper = float(cold.qps_per_step), float(at.loc[PAPER_CONTENDER].qps_per_step)
            rows.append(("QPs per step ≤ the paper's scheme's", "mean QPs", qps, qps <= paper))
        if "nmpc ipopt" in at.index:
            infeasible = float(cold.infeasible_pct)
            limit = float(at.loc["nmpc ipopt"].infeasible_pct) + TARGET_INFEASIBLE_POINTS
            points = f"{TARGET_INFEASIBLE_POINTS:g} point" + (
                "" if TARGET_INFEASIBLE_POINTS == 1 else "s"
            )
            rows.append(
                (
                    f"infeasible ≤ the NMPC's + {points}",
                    "% of states",
                    infeasible,
                    infeasible <= limit,
                )
            )
    loops = frame[(frame.N == N) & (frame.protocol == "loop")].set_index("contender")
    if contender in loops.index:
        loop = loops.loc[contender]
        ratio, min_h = float(loop.cost_ratio), float(loop.min_h)
        rows.append(
            (
                f"closed loop cost ≤ {TARGET_COST_RATIO:g}× NMPC",
                "ratio",
                ratio,
                ratio <= TARGET_COST_RATIO,
            )
        )
        rows.append(("closed loop safe on the plant", "min h", min_h, min_h >= 0.0))
    return pd.DataFrame(rows, columns=["target", "statistic", "measured", "met"])
