"""How the iteration scales with the number of agents: antipodal swaps of 2, 4, 8 and 16 robots.

Agents start on a circle of radius 3 m and swap to the opposite point (the ``antipodal``
generator with its seeded perturbation), keeping ``‖p_i − p_j‖ ≥ 2r = 0.6`` m pairwise: planar
double integrators (Euler, relative degree 2) in an empty plane, and the paper's unicycles
around a central pillar of radius 0.5 m. N = 24, m_cbf = 2, γ = 0.4 (the unicycle spec's).

Contenders, each on its own closed loop, stepped **interleaved** (at every time step each
contender takes its step in an order rotated per step): the default iMPC (PIQP, trust region),
the NMPC baseline on IPOPT and on FATROP with JIT up to ``--jit-max-agents`` (default 2; above
it FATROP runs without JIT: the C compile of the larger NLPs takes minutes on a loaded
machine). Per case and contender: build time (apart), time per closed-loop step (mean,
median, p90), QPs per step (iMPC) or NLP iterations per step, safety recomputed from the
states (least pairwise distance, least obstacle ``h``), success (every agent within 0.3 m of
its target at the end) and speed-ups over the iMPC on the steps both ran. The NMPC runs are
bounded (``--nmpc-steps``, ``--time-cap``): where they stop early, the record says so and
success is not judged. The growth exponent in the number of agents is a least-squares fit of
``log(median step time)`` on ``log(agents)``.

Usage::

    python benchmarks/agents.py [--quick] [--counts 2 4 8 16] [--contenders impc nmpc-ipopt]
                                [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from impc_framework.closedloop.factory import make_controller
from impc_framework.model.team import agents
from impc_framework.provenance import machine, now, versions

SEED = 0
SUCCESS_RADIUS = 0.3  # m: an agent "reached" its target within this distance
SEPARATION = 0.3  # m: the disc around each agent (pairs keep 0.6 m apart)
DOUBLE_INTEGRATOR = {
    "system": {
        "states": ["x", "y", "vx", "vy"],
        "inputs": ["ax", "ay"],
        "dt": 0.1,
        "integrator": "euler",
        "dynamics": {"x": "vx", "y": "vy", "vx": "ax", "vy": "ay"},
        "state_bounds": {"lower": [-10, -10, -3, -3], "upper": [10, 10, 3, 3]},
        "input_bounds": {"lower": [-3, -3], "upper": [3, 3]},
    },
    "mpc": {"horizon": 24, "mcbf": 2, "gamma": 0.4, "Q": [10, 10, 1, 1], "R": 1},
}
PILLAR = {
    "type": "circle",
    "name": "pillar",
    "center": [0, 0],
    "radius": 0.5,
    "position": ["x", "y"],
}
FAMILIES = {
    "double_integrator": (DOUBLE_INTEGRATOR, [], None),
    "unicycle": ("unicycle", [PILLAR], "theta"),
}
CONTENDERS = {
    "impc": ("impc", {}),
    "nmpc-ipopt": ("nmpc", {"nlp_solver": "ipopt"}),
    "nmpc-fatrop+jit": ("nmpc", {"nlp_solver": "fatrop", "jit": True}),
}


def swap(family: str, count: int, steps: int):
    """The antipodal swap of ``count`` agents of ``family`` (N = 24, m_cbf = 2)."""
    robot, barriers, heading = FAMILIES[family]
    return agents(
        robot,
        separation=SEPARATION,
        antipodal={
            "count": count,
            "radius": 3.0,
            "seed": SEED,
            **({"heading": heading} if heading else {}),
        },
        barriers=barriers,
        steps=steps,
        name=f"{family}_x{count}",
        horizon=24,
        mcbf=2,
    )


def _stats(times: list[float]) -> dict[str, float]:
    t = 1e3 * np.asarray(times)
    if not t.size:
        return {"mean_ms": float("nan"), "median_ms": float("nan"), "p90_ms": float("nan")}
    return {
        "mean_ms": float(t.mean()),
        "median_ms": float(np.median(t)),
        "p90_ms": float(np.percentile(t, 90)),
    }


def run_case(
    family: str,
    count: int,
    steps: int,
    nmpc_steps: int,
    cap: float,
    jit_max: int,
    contenders: list[str],
):
    """The closed loops of ``contenders`` (the iMPC first) on one swap, stepped interleaved;
    one record."""
    spec = swap(family, count, steps)
    team, system = spec.agents, spec.model.system
    obstacles = [k for k, b in enumerate(spec.model.barriers) if b.name not in team.pair_barriers]
    loops = {}
    for name in contenders:
        method, options = CONTENDERS[name]
        options = dict(options)
        label = name
        if options.get("jit") and count > jit_max:
            options["jit"], label = False, "nmpc-fatrop"
        start = time.perf_counter()
        controller = make_controller(spec, method, **options)
        loops[name] = {
            "label": label,
            "controller": controller,
            "build_s": time.perf_counter() - start,
            "limit": steps if method == "impc" else min(steps, nmpc_steps),
            "x": [spec.initial_state.copy()],
            "times": [],
            "iterations": [],
            "status": "completed",
            "stopped": None,
        }
        controller.reset()
    names = list(loops)
    for k in range(steps):
        order = names[k % len(names) :] + names[: k % len(names)]
        for name in order:
            loop = loops[name]
            if loop["stopped"] or k >= loop["limit"]:
                continue
            begin = time.perf_counter()
            result = loop["controller"].step(loop["x"][-1], t=k * system.dt)
            loop["times"].append(time.perf_counter() - begin)
            loop["iterations"].append(result.iterations)
            if not result.status.applied:
                loop["status"], loop["stopped"] = result.status.value, "failed step"
                continue
            loop["x"].append(system.step(loop["x"][-1], result.u))
            if sum(loop["times"]) > cap and name != "impc":
                loop["stopped"] = f"time cap {cap:g} s"
    rows = []
    base = loops["impc"]["times"]
    for name, loop in loops.items():
        X = np.array(loop["x"])
        H = spec.model.barrier_values(X)
        finals = team.final_distances(X[-1], spec.mpc.target)
        full = len(loop["times"]) == steps and loop["status"] == "completed"
        shared = min(len(base), len(loop["times"]))
        row = {
            "family": family,
            "agents": count,
            "contender": loop["label"],
            "build_s": loop["build_s"],
            "steps_run": len(loop["times"]),
            "steps_asked": steps,
            "stopped": loop["stopped"]
            or ("step limit" if not full and loop["status"] == "completed" else None),
            "status": loop["status"],
            **_stats(loop["times"]),
            "per_step_iterations": float(np.mean(loop["iterations"]))
            if loop["iterations"]
            else None,
            "min_pairwise_distance": team.min_pairwise_distance(X),
            "separation": team.separation,
            "min_obstacle_h": float(H[:, obstacles].min()) if obstacles else None,
            "safe": bool(team.min_pairwise_distance(X) >= team.separation and H.min() >= 0),
            "max_final_distance": max(finals),
            "success": bool(max(finals) <= SUCCESS_RADIUS) if full else None,
        }
        if name != "impc" and shared:
            mine, theirs = np.asarray(base[:shared]), np.asarray(loop["times"][:shared])
            row["speedup_of_impc"] = {
                "steps": shared,
                "mean": float(theirs.mean() / mine.mean()),
                "median": float(np.median(theirs) / np.median(mine)),
            }
        rows.append(row)
    return rows


def growth(rows: list[dict]) -> list[dict]:
    """Per family and contender: ``median step time ≈ c · agents^p``, least squares in logs."""
    fits = []
    keys = sorted({(r["family"], r["contender"]) for r in rows})
    for family, contender in keys:
        pts = [
            (r["agents"], r["median_ms"])
            for r in rows
            if r["family"] == family and r["contender"] == contender and np.isfinite(r["median_ms"])
        ]
        if len(pts) < 2:
            continue
        a, t = np.log(np.array(pts, dtype=float)).T
        slope, intercept = np.polyfit(a, t, 1)
        fit = slope * a + intercept
        r2 = 1 - np.sum((t - fit) ** 2) / max(np.sum((t - t.mean()) ** 2), 1e-300)
        fits.append(
            {
                "family": family,
                "contender": contender,
                "exponent": float(slope),
                "prefactor_ms": float(np.exp(intercept)),
                "r2": float(r2),
                "agents": [int(p[0]) for p in pts],
            }
        )
    return fits


def _write(args: argparse.Namespace, caps: list[int], rows: list[dict], argv) -> None:
    record = {
        "benchmark": "agents",
        "command": "python benchmarks/agents.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "seed": SEED,
        "settings": {
            "counts": args.counts,
            "families": args.families,
            "steps": args.steps,
            "nmpc_steps": caps,
            "time_cap_s": args.time_cap,
            "jit_max_agents": args.jit_max_agents,
            "contenders": args.contenders,
            "separation_radius": SEPARATION,
            "success_radius": SUCCESS_RADIUS,
            "horizon": 24,
            "mcbf": 2,
        },
        "rows": rows,
        "fits": growth(rows),
        "versions": versions(),
        "machine": machine(),
        # The 1/5/15-minute load when the record was written: a loaded 2-core machine slowed
        # the contenders unequally (IPOPT 1.7× at 8 unicycles beside one busy core, iMPC 1.1×).
        "load_average": list(os.getloadavg()),
        "created_at": now(),
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    tmp.replace(args.json)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 and 4 agents, 15 steps (CI)")
    parser.add_argument("--counts", type=int, nargs="+", default=[2, 4, 8, 16])
    parser.add_argument("--families", nargs="+", default=list(FAMILIES), choices=list(FAMILIES))
    parser.add_argument("--steps", type=int, default=80, help="closed-loop steps of the iMPC")
    parser.add_argument(
        "--nmpc-steps",
        type=int,
        nargs="+",
        default=[80, 40, 15, 4],
        help="NMPC steps per count (one number, or one per --counts entry)",
    )
    parser.add_argument("--time-cap", type=float, default=120.0, help="s of NMPC steps per case")
    parser.add_argument("--jit-max-agents", type=int, default=2)
    parser.add_argument(
        "--contenders",
        nargs="+",
        default=list(CONTENDERS),
        choices=list(CONTENDERS),
        help="closed loops to run (the iMPC always runs: speed-ups are over it)",
    )
    parser.add_argument("--json", type=Path, help="write the record here")
    args = parser.parse_args(argv)
    args.contenders = ["impc", *(c for c in args.contenders if c != "impc")]
    if args.quick:
        args.counts, args.steps, args.nmpc_steps, args.jit_max_agents = [2, 4], 15, [15], 0
    caps = args.nmpc_steps * len(args.counts) if len(args.nmpc_steps) == 1 else args.nmpc_steps
    if len(caps) != len(args.counts):
        parser.error("--nmpc-steps needs one number or one per --counts entry")
    rows = []
    for family in args.families:
        for count, nmpc_steps in zip(args.counts, caps, strict=True):
            for row in run_case(
                family,
                count,
                args.steps,
                nmpc_steps,
                args.time_cap,
                args.jit_max_agents,
                args.contenders,
            ):
                rows.append(row)
                speed = row.get("speedup_of_impc")
                print(
                    f"{family:18s} {count:3d} {row['contender']:16s} "
                    f"build {row['build_s']:7.1f} s  steps {row['steps_run']:3d}  "
                    f"mean {row['mean_ms']:9.1f}  median {row['median_ms']:9.1f} ms  "
                    f"it/step {row['per_step_iterations'] or 0:5.1f}  "
                    f"min dist {row['min_pairwise_distance']:.3f}  "
                    f"safe {row['safe']}  success {row['success']}"
                    + (
                        f"  ×{speed['mean']:.1f} mean ×{speed['median']:.1f} median"
                        if speed
                        else ""
                    ),
                    flush=True,
                )
            if args.json:  # after every case: an interrupted study keeps what it measured
                _write(args, caps, rows, argv)
    for fit in growth(rows):
        print(
            f"fit {fit['family']:18s} {fit['contender']:12s} time ∝ agents^{fit['exponent']:.2f} "
            f"(R² {fit['r2']:.3f}, agents {fit['agents']})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
