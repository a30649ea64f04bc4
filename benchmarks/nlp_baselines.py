"""The NMPC-DHOCBF baseline on IPOPT against FATROP (with and without JIT), built from one spec.

Two measurements, both printed as ratios measured side by side in one process:

1. **One time step** from each of the first ``--count`` paper states (the issue's table): a
   fresh controller (``reset``), so the initial guess is the ``u = 0`` rollout, then a timed
   ``step``. The three controllers run interleaved state by state, in an order shuffled per
   state with ``--seed``; each runs one untimed warm-up step first. Also printed: how many
   steps each applied, and where IPOPT and FATROP both applied an input, how far apart their
   ``u₀`` and costs are (a different cost means another local optimum).
2. **Closed loop** of the paper case (N = 24, m_cbf = 2, γ = 0.4, the spec's initial state
   and step count): per-step time (mean, median) of each controller, the closed loops run
   ``--repeats`` times in turn.

Compile times (CasADi build, and the C compile of JIT) are reported apart; no step includes them.

Usage::

    python benchmarks/nlp_baselines.py [--count 100] [--horizons 12 24 48] [--repeats 3]
        [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from impc_framework.baselines import NMPC
from impc_framework.closedloop.loop import simulate
from impc_framework.data import data_path
from impc_framework.model.spec import load_spec
from impc_framework.provenance import machine, now, versions

STATES = data_path("initial_states_1000.csv")
REFERENCE = "ipopt"
CONFIGS = {
    "ipopt": {"nlp_solver": "ipopt"},
    "fatrop+jit": {"nlp_solver": "fatrop", "jit": True},
    "fatrop": {"nlp_solver": "fatrop"},
}


def build(spec) -> tuple[dict[str, NMPC], dict[str, float]]:
    """Every controller of :data:`CONFIGS`, and its build time in s (outside any timing)."""
    controllers = {name: NMPC(spec, **options) for name, options in CONFIGS.items()}
    return controllers, {name: c.compile_time_s for name, c in controllers.items()}


def one_step(controller: NMPC, x0: np.ndarray) -> dict[str, object]:
    """One time step from a fresh controller state (guess: the ``u = 0`` rollout)."""
    controller.reset()
    start = time.perf_counter()
    result = controller.step(x0)
    wall = time.perf_counter() - start
    return {
        "wall_s": wall,
        "status": result.status.value,
        "applied": result.status.applied,
        "iterations": result.iterations,
        "u": result.u.tolist(),
        "cost": controller.objective(result) if result.status.applied else float("nan"),
    }


def agreement(a: list[dict], b: list[dict]) -> dict[str, object]:
    """Where both applied an input: ``|Δu₀|`` (max and at the median state), cost gaps."""
    both = [i for i, (p, q) in enumerate(zip(a, b, strict=True)) if p["applied"] and q["applied"]]
    du = np.array([np.max(np.abs(np.subtract(a[i]["u"], b[i]["u"]))) for i in both])
    dcost = np.array([abs(a[i]["cost"] - b[i]["cost"]) / max(1.0, abs(a[i]["cost"])) for i in both])
    other = [both[j] for j in np.flatnonzero(dcost > 1e-6)]
    return {
        "both_applied": len(both),
        "max_du0": float(du.max()) if du.size else float("nan"),
        "median_du0": float(np.median(du)) if du.size else float("nan"),
        "max_du0_same_cost": float(du[dcost <= 1e-6].max()) if np.any(dcost <= 1e-6) else 0.0,
        "other_optimum": other,
    }


def step_table(states: np.ndarray, horizons: list[int], seed: int) -> dict[str, object]:
    rng = np.random.default_rng(seed)
    record: dict[str, object] = {}
    print(f"\n1) one time step from the u = 0 rollout, {len(states)} paper states, interleaved")
    print(
        f"{'N':>3} {'IPOPT ms':>9} {'FATROP+JIT ms':>14} {'FATROP ms':>10} "
        f"{'ratio IPOPT/F+JIT':>18} {'ratio IPOPT/F':>14}  applied (I, F+J, F)"
    )
    for N in horizons:
        spec = load_spec("unicycle", horizon=N, mcbf=2, gamma=0.4)
        controllers, compile_s = build(spec)
        for c in controllers.values():
            one_step(c, states[0])
        rows: dict[str, list] = {name: [] for name in controllers}
        names = list(controllers)
        for x0 in states:
            for name in rng.permutation(names):
                rows[name].append(one_step(controllers[name], x0))
        median = {n: 1e3 * float(np.median([r["wall_s"] for r in rows[n]])) for n in names}
        applied = {n: sum(r["applied"] for r in rows[n]) for n in names}
        ref = median[REFERENCE]
        print(
            f"{N:>3} {ref:>9.2f} {median['fatrop+jit']:>14.2f} {median['fatrop']:>10.2f} "
            f"{ref / median['fatrop+jit']:>17.2f}× {ref / median['fatrop']:>13.2f}×  "
            f"{applied['ipopt']}, {applied['fatrop+jit']}, {applied['fatrop']}"
        )
        agree = agreement(rows["ipopt"], rows["fatrop+jit"])
        print(
            f"    IPOPT vs FATROP+JIT where both applied ({agree['both_applied']}): "
            f"median |Δu₀| {agree['median_du0']:.1e}, max |Δu₀| {agree['max_du0']:.3g}, "
            f"max |Δu₀| at equal cost {agree['max_du0_same_cost']:.1e}, "
            f"other local optimum at states {agree['other_optimum']}"
        )
        print(
            "    build s: "
            + ", ".join(f"{n} {s:.2f}" for n, s in compile_s.items())
            + f"  (JIT C compile {controllers['fatrop+jit'].solver_build_time_s:.2f} s)"
        )
        record[str(N)] = {
            "median_ms": median,
            "mean_ms": {n: 1e3 * float(np.mean([r["wall_s"] for r in rows[n]])) for n in names},
            "applied": applied,
            "agreement": agree,
            "compile_s": compile_s,
            "settings": {n: c.describe() for n, c in controllers.items()},
            "trials": rows,
        }
    return record


def closed_loop(repeats: int) -> dict[str, object]:
    spec = load_spec("unicycle", horizon=24, mcbf=2, gamma=0.4)
    controllers, _ = build(spec)
    times: dict[str, list[float]] = {name: [] for name in controllers}
    summary: dict[str, object] = {}
    for _ in range(repeats):
        for name, controller in controllers.items():
            traj = simulate(controller)
            times[name] += [r.time_s for r in traj.results]
            summary[name] = {"status": traj.status, "min_h": traj.min_h, "steps": len(traj.results)}
    print(
        f"\n2) closed loop, paper case N = 24, m_cbf = 2, γ = 0.4, "
        f"{summary[REFERENCE]['steps']} steps × {repeats} runs"
    )
    print(f"{'controller':<12}{'mean ms':>9}{'median ms':>11}{'ratio (median)':>16}  status, min h")
    ref = float(np.median(times[REFERENCE]))
    for name, t in times.items():
        med = float(np.median(t))
        summary[name] |= {"mean_ms": 1e3 * float(np.mean(t)), "median_ms": 1e3 * med}
        print(
            f"{name:<12}{1e3 * np.mean(t):>9.2f}{1e3 * med:>11.2f}{ref / med:>15.2f}×  "
            f"{summary[name]['status']}, {summary[name]['min_h']:.4f}"
        )
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=Path, default=STATES)
    parser.add_argument("--count", type=int, default=100)
    parser.add_argument("--horizons", type=int, nargs="+", default=[12, 24, 48])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0, help="seed of the per-state order")
    parser.add_argument("--json", type=Path, default=None, help="write every trial here")
    args = parser.parse_args()
    states = np.loadtxt(args.states, delimiter=",", skiprows=1)[: args.count]
    record = {
        "states": str(args.states),
        "count": len(states),
        "seed": args.seed,
        "versions": versions(),
        "machine": machine(),
        "created_at": now(),
        "one_step": step_table(states, args.horizons, args.seed),
        "closed_loop": closed_loop(args.repeats),
    }
    if args.json is not None:
        args.json.write_text(json.dumps(record, indent=1, default=float))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
