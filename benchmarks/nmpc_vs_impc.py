"""One-step time of NMPC-DHOCBF (CasADi + IPOPT or FATROP, built once) against iMPC-DHOCBF.

The paper's Tables I–II compare the two on one time step from 1000 random states; its NMPC
rebuilt a YALMIP model inside the timed region. Here every controller is compiled once per
configuration, outside the timing, and the two methods run interleaved state by state in one
process, so that the ratios printed at the end are measured side by side.

A trial is one time step from a fresh controller state: ``.reset()`` (untimed), then a timed
``.step(x0)``. For iMPC the step includes setting up its QP solver, since ``reset`` drops the
persistent solver; NMPC has nothing to set up. Each controller runs one untimed warm-up step first.

Configurations (γ = 0.4, m_cbf = 2, the paper's Table I):

- ``impc paper-test``: the spec's iMPC with the default solver and tier (PIQP at ``mid``; OSQP
  at ``mid`` runs into its iteration limit on some of these QPs), the paper's text's stopping test;
- ``impc code-test``: the same with the authors' code's stopping test (``reference``);
- ``nmpc clean/rollout``: Eq. (8) as this framework builds it, warm guess = ``Ū = 0`` rollout;
- ``nmpc clean/zeros``: the same started from zeros;
- ``nmpc paper/zeros``: the released baseline's formulation and (absent) initial guess;
- ``nmpc-fatrop clean/rollout``: the clean formulation on FATROP (stage-wise form, JIT), the
  strongest NLP baseline here (its C compile is part of the build, never of a step).

Usage::

    python benchmarks/nmpc_vs_impc.py [--count 200] [--horizons 4 24] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path

import numpy as np

from impc_framework.baselines import NMPC
from impc_framework.control.controller import IterativeMPC
from impc_framework.data import data_path
from impc_framework.model.spec import load_spec
from impc_framework.provenance import machine, now, versions

STATES = data_path("initial_states_1000.csv")
REFERENCE = "impc paper-test"
# The same NLP on both NLP solvers, compared with each other as well.
IPOPT_BASELINE = "nmpc clean/rollout"
FATROP_BASELINE = "nmpc-fatrop clean/rollout"


def controllers(horizon: int) -> dict[str, object]:
    """Every configuration for one horizon, compiled here (outside any timing)."""
    spec = load_spec("unicycle", horizon=horizon, mcbf=2, gamma=0.4)
    code_test = load_spec(
        "unicycle", horizon=horizon, mcbf=2, gamma=0.4, convergence={"policy": "reference"}
    )
    return {
        REFERENCE: IterativeMPC(spec),
        "impc code-test": IterativeMPC(code_test),
        IPOPT_BASELINE: NMPC(spec, variant="clean", initial_guess="rollout"),
        "nmpc clean/zeros": NMPC(spec, variant="clean", initial_guess="zeros"),
        "nmpc paper/zeros": NMPC(spec, variant="paper", initial_guess="zeros"),
        FATROP_BASELINE: NMPC(spec, nlp_solver="fatrop", jit=True),
    }


def settings(controller) -> dict[str, object]:
    """The solver options a controller ran with (an iMPC plugin's, IPOPT's or FATROP's)."""
    options = controller.settings
    return dict(getattr(options, "options", options))


def trial(controller, x0: np.ndarray) -> dict[str, object]:
    """One time step from a fresh controller state."""
    controller.reset()
    start = time.perf_counter()
    result = controller.step(x0)
    wall = time.perf_counter() - start
    return {
        "wall_s": wall,
        "solver_s": float(np.nansum(result.timings.solver)),
        "status": result.status.value,
        "applied": result.status.applied,
        "iterations": result.iterations,
        "qp_iterations": int(np.sum(result.qp_iterations)),
        "u": result.u.tolist(),
    }


def summarize(rows: list[dict[str, object]]) -> dict[str, object]:
    wall = np.array([r["wall_s"] for r in rows])
    applied = np.array([r["applied"] for r in rows])
    return {
        "trials": len(rows),
        "mean_ms": 1e3 * wall.mean(),
        "median_ms": 1e3 * float(np.median(wall)),
        "mean_applied_ms": 1e3 * wall[applied].mean() if applied.any() else float("nan"),
        "solver_mean_ms": 1e3 * float(np.mean([r["solver_s"] for r in rows])),
        "mean_iterations": float(np.mean([r["iterations"] for r in rows])),
        "statuses": dict(Counter(r["status"] for r in rows)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=Path, default=STATES)
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--horizons", type=int, nargs="+", default=[4, 24])
    parser.add_argument("--json", type=Path, default=None, help="write every trial here")
    args = parser.parse_args()
    states = np.loadtxt(args.states, delimiter=",", skiprows=1)[: args.count]

    record: dict[str, object] = {
        "states": str(args.states),
        "count": len(states),
        "versions": versions(),
        "machine": machine(),
        "created_at": now(),
        "horizons": {},
    }
    print(f"{len(states)} states from {args.states}; one time step each, fresh controller")
    header = (
        f"{'N':>3}  {'configuration':<27}{'mean ms':>9}{'median ms':>11}"
        f"{'applied-only mean':>19}{'solver own ms':>15}{'iters':>7}  statuses"
    )
    print(header)
    for N in args.horizons:
        ctrls = controllers(N)
        compile_s = {name: c.compile_time_s for name, c in ctrls.items()}
        for c in ctrls.values():
            trial(c, states[0])
        rows: dict[str, list] = {name: [] for name in ctrls}
        for x0 in states:
            for name, c in ctrls.items():
                rows[name].append(trial(c, x0))
        summary = {name: summarize(r) for name, r in rows.items()}
        for name, s in summary.items():
            print(
                f"{N:>3}  {name:<27}{s['mean_ms']:>9.2f}{s['median_ms']:>11.2f}"
                f"{s['mean_applied_ms']:>19.2f}{s['solver_mean_ms']:>15.2f}"
                f"{s['mean_iterations']:>7.1f}  {s['statuses']}"
            )
        ref = summary[REFERENCE]
        for name, s in summary.items():
            if name != REFERENCE:
                print(
                    f"{N:>3}  ratio {name} / {REFERENCE}: mean "
                    f"{s['mean_ms'] / ref['mean_ms']:.2f}×, median "
                    f"{s['median_ms'] / ref['median_ms']:.2f}×"
                )
        ipopt, fatrop = summary[IPOPT_BASELINE], summary[FATROP_BASELINE]
        print(
            f"{N:>3}  ratio {IPOPT_BASELINE} / {FATROP_BASELINE}: mean "
            f"{ipopt['mean_ms'] / fatrop['mean_ms']:.2f}×, median "
            f"{ipopt['median_ms'] / fatrop['median_ms']:.2f}×"
        )
        record["horizons"][str(N)] = {
            "compile_s": compile_s,
            "summary": summary,
            "settings": {name: settings(c) for name, c in ctrls.items()},
            "trials": rows,
        }
    if args.json is not None:
        args.json.write_text(json.dumps(record, indent=1, default=float))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
