"""Deadlocks: a scene suite where local MPC stops in front of an obstacle, with and without escape.

Every scene is the paper's unicycle (N = 24, m_cbf = 2, γ = 0.4) driving 6 m along a line at
angle ``α`` through the origin, start at rest facing the target, with obstacles placed so that
the straight path is blocked and the plain MPC converges to "stop in front" (docs/deadlocks.md):

- ``square``/``rectangle``/``hexagon``: a convex polygon with a face square to the path, of a
  sampled size, turned with the path;
- ``wall``: a thin rectangle across the path (0.2–0.4 m deep, 1.6–3 m wide);
- ``circle``: a circle whose centre lies exactly on the start–target line (the symmetric case);
- ``gap``: a square on the line and a second one beside it, leaving a gap of 1.0–1.4 m.

Sizes and angles are drawn from a generator seeded with ``--seed``; every scene is checked to
have a collision-free route (a polyline around the obstacles, ``h ≥ 0.1`` on 400 points of it)
before it is run. Each scene runs ``--steps`` closed-loop steps for every method, without and
with ``mpc.escape: true``; "reached" is a final distance ≤ 0.3 m, "unsafe" any plant state with
true ``h < −1e-9``.

Time when not stalled: on the steps before the escape first triggers the two controllers see
the same states, so they are stepped interleaved (off, on, off, on …) from the same state and
their per-step CPU times compared (median of the ratios, per method), and likewise on the
paper's case, which never stalls (``--repeats`` runs). ``--timing-only`` repeats just this
measurement and writes its ratios into the ``--json`` record, keeping its closed loops.

Usage::

    python benchmarks/deadlock.py [--quick] [--methods impc nmpc] [--json out.json]
        [--table out.txt] [--timing-only]
"""

from __future__ import annotations

import argparse
import copy
import json
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from impc_framework.closedloop.factory import make_controller
from impc_framework.closedloop.loop import simulate
from impc_framework.closedloop.summary import summarize_run
from impc_framework.model.spec import Spec, load_spec, read_spec
from impc_framework.provenance import machine, now, versions

REACH = 0.3
UNSAFE_TOL = 1e-9
ROUTE_CLEARANCE = 0.1
LENGTH = 3.0  # start and target at ∓LENGTH along the path
TEST_REPEATS = 100


@dataclass(frozen=True)
class Scene:
    """One scene: obstacles as spec barriers (in the path's frame, turned by ``angle``)."""

    name: str
    kind: str
    angle: float
    barriers: tuple[dict[str, Any], ...]

    def rotate(self, p: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.angle), np.sin(self.angle)
        return np.asarray(p, dtype=float) @ np.array([[c, s], [-s, c]])

    def spec(self, steps: int, escape: bool) -> Spec:
        data, _ = read_spec("unicycle")
        data = copy.deepcopy(data)
        data["name"] = self.name
        data["barriers"] = list(self.barriers)
        start, target = self.rotate([-LENGTH, 0.0]), self.rotate([LENGTH, 0.0])
        data["mpc"]["target"] = [*target.tolist(), self.angle, 0.0]
        data["mpc"]["escape"] = escape
        data["simulation"] = {"initial_state": [*start.tolist(), self.angle, 0.0], "steps": steps}
        return load_spec(data)


def _box(scene_rotate, centre: tuple[float, float], depth: float, width: float) -> dict:
    cx, cy = centre
    corners = [
        (cx - depth / 2, cy - width / 2),
        (cx + depth / 2, cy - width / 2),
        (cx + depth / 2, cy + width / 2),
        (cx - depth / 2, cy + width / 2),
    ]
    return {"vertices": scene_rotate(np.array(corners)).round(6).tolist()}


def scenes(seed: int) -> list[Scene]:
    """The suite: 21 scenes whose sizes and angles come from ``seed``."""
    rng = np.random.default_rng(seed)
    out: list[Scene] = []

    def add(kind: str, make) -> None:
        angle = float(rng.uniform(-np.pi, np.pi))
        probe = Scene("", kind, angle, ())
        barriers = make(probe.rotate)
        for i, b in enumerate(barriers):
            b.setdefault("type", "polygon")
            b["name"] = f"o{i}"
            b["position"] = ["x", "y"]
        out.append(Scene(f"{kind}-{len(out):02d}", kind, angle, tuple(barriers)))

    for _ in range(4):
        half = float(rng.uniform(0.4, 1.2))
        add("square", lambda r, h=half: [_box(r, (0.0, 0.0), 2 * h, 2 * h)])
    for _ in range(3):
        depth, width = float(rng.uniform(0.6, 1.2)), float(rng.uniform(1.6, 2.6))
        add("rectangle", lambda r, d=depth, w=width: [_box(r, (0.0, 0.0), d, w)])
    for _ in range(2):
        radius = float(rng.uniform(0.6, 1.1))
        # Vertices at 30° + k·60°: a face (not a vertex) square to the path.
        a = np.pi / 3 * np.arange(6) + np.pi / 6
        hexagon = radius * np.column_stack([np.cos(a), np.sin(a)])
        add("hexagon", lambda r, v=hexagon: [{"vertices": r(v).round(6).tolist()}])
    for _ in range(4):
        depth, width = float(rng.uniform(0.2, 0.4)), float(rng.uniform(1.6, 3.0))
        add("wall", lambda r, d=depth, w=width: [_box(r, (0.0, 0.0), d, w)])
    for _ in range(4):
        radius = float(rng.uniform(0.5, 1.5))

        def circle(r, rad=radius):
            return [{"type": "circle", "center": [0.0, 0.0], "radius": round(rad, 6)}]

        add("circle", circle)
    for _ in range(4):
        half, gap = float(rng.uniform(0.5, 0.8)), float(rng.uniform(1.0, 1.4))
        side = float(rng.choice([-1.0, 1.0]))
        add(
            "gap",
            lambda r, h=half, g=gap, s=side: [
                _box(r, (0.0, 0.0), 2 * h, 2 * h),
                _box(r, (0.0, s * (2 * h + g)), 2 * h, 2 * h),
            ],
        )
    return out


def route_clearance(scene: Scene, spec: Spec) -> float:
    """Least ``h`` along a polyline around the obstacles (a known collision-free route)."""
    model = spec.model
    extent = 0.0
    for b in scene.barriers:
        if "vertices" in b:
            local = _unrotate(scene, np.array(b["vertices"]))
            extent = max(extent, float(np.max(np.abs(local[:, 1]))))
        else:
            extent = max(extent, b["radius"])
    # Pass on the side away from any second obstacle (its centre is on the other side).
    side = 1.0
    for b in scene.barriers[1:]:
        side = -float(np.sign(_unrotate(scene, np.array(b["vertices"])).mean(axis=0)[1]))
    lateral = side * (extent + 0.6)
    waypoints = np.array(
        [[-LENGTH, 0.0], [-1.8, lateral], [1.8, lateral], [LENGTH, 0.0]], dtype=float
    )
    s = np.linspace(0.0, 1.0, 400)
    seg = np.minimum((s * 3).astype(int), 2)
    frac = s * 3 - seg
    path = waypoints[seg] + (waypoints[seg + 1] - waypoints[seg]) * frac[:, None]
    world = scene.rotate(path)
    states = np.column_stack([world, np.zeros((len(s), 2))])
    return float(model.barrier_values(states).min())


def _unrotate(scene: Scene, pts: np.ndarray) -> np.ndarray:
    c, s = np.cos(scene.angle), np.sin(scene.angle)
    return pts @ np.array([[c, -s], [s, c]])


def _controller(spec: Spec, method: str):
    return make_controller(spec, method, spec.solver if method == "impc" else None)


def overhead(off_spec: Spec, on_spec: Spec, method: str, repeats: int = 1) -> dict[str, Any]:
    """Per-step CPU times of the controller without and with escape, stepped interleaved (the
    order alternating) from the same states until the escape first triggers, ``repeats``
    times: the median of the per-step ratios and the ratio of the total times. CPU time
    (``time.process_time``), not wall time: on a shared machine a step's wall time is mostly
    the other processes' (medians of wall-time ratios over a scene's few steps before the
    escape ranged 0.8–5 at a load of 12 on 2 cores)."""
    off, on = _controller(off_spec, method), _controller(on_spec, method)
    system = off_spec.model.system
    ratios, total, plans = [], {"off": 0.0, "on": 0.0}, []
    for _ in range(repeats):
        off.reset()
        on.reset()
        x = off_spec.initial_state.copy()
        for k in range(off_spec.steps):
            timed = {}
            for name in ("off", "on") if k % 2 == 0 else ("on", "off"):
                start = time.process_time()
                result = (off if name == "off" else on).step(x, t=k * system.dt)
                timed[name] = (result, time.process_time() - start)
            (plain, a), (escaping, b) = timed["off"], timed["on"]
            if escaping.message.startswith("escape") or not plain.status.applied:
                break
            ratios.append(b / a)
            total["off"] += a
            total["on"] += b
            plans.append((escaping.X, escaping.U, k * system.dt))
            x = system.step(x, plain.u)
    # What the escape adds to a step that is not stalled, timed alone: its stall test.
    params = off_spec.model.world.resolve(None)
    start = time.process_time()
    for X, U, t in plans * TEST_REPEATS:
        on.escape.wanted(X, U, t, params)
    test_s = (time.process_time() - start) / max(1, len(plans) * TEST_REPEATS)
    return {
        "steps": len(ratios),
        "median_ratio": float(np.median(ratios)) if ratios else float("nan"),
        "total_ratio": total["on"] / total["off"] if ratios else float("nan"),
        "test_us": 1e6 * test_s,
        "test_share": test_s / (total["off"] / len(ratios)) if ratios else float("nan"),
    }


def run_scene(scene: Scene, method: str, escape: bool, steps: int) -> dict[str, Any]:
    """One closed loop: its summary's numbers and the path (x, y) for the gallery."""
    spec = scene.spec(steps, escape)
    ctrl = _controller(spec, method)
    start = time.perf_counter()
    traj = simulate(ctrl)
    wall = time.perf_counter() - start
    summary = summarize_run(spec, traj)
    escapes = [t for t, r in enumerate(traj.results) if r.message.startswith("escape")]
    chosen = [t for t, r in enumerate(traj.results) if "lowered" in r.message]
    step_times = np.array([r.time_s for r in traj.results])
    return {
        "scene": scene.name,
        "kind": scene.kind,
        "method": method,
        "escape": escape,
        "status": summary.status,
        "reached": bool(summary.final_distance <= REACH),
        "final_distance": summary.final_distance,
        "min_h": summary.min_h,
        "unsafe_steps": int(np.sum((traj.h < -UNSAFE_TOL).any(axis=1))),
        "stalled": summary.stalled,
        "escape_steps": escapes,
        "escaped_steps": chosen,
        "mean_step_s": float(step_times.mean()),
        "max_step_s": float(step_times.max()),
        "wall_s": wall,
        "path": traj.states[:, :2].round(4).tolist(),
    }


def table(
    rows: list[dict[str, Any]],
    ratios: dict[str, list[float]],
    paper: dict[str, dict[str, Any]],
) -> str:
    """Text table: per method and escape, reach rate, unsafe runs, min h, time per step."""
    lines = [
        f"{'method':<12}{'escape':<8}{'reached':>10}{'stalled':>9}{'unsafe runs':>13}"
        f"{'min h':>12}{'mean ms/step':>14}{'max ms/step':>13}",
    ]
    for method in dict.fromkeys(r["method"] for r in rows):
        for escape in (False, True):
            sel = [r for r in rows if r["method"] == method and r["escape"] == escape]
            if not sel:
                continue
            reached = sum(r["reached"] for r in sel)
            lines.append(
                f"{method:<12}{'on' if escape else 'off':<8}"
                f"{f'{reached}/{len(sel)}':>10}"
                f"{sum(r['stalled'] for r in sel):>9}"
                f"{sum(r['unsafe_steps'] > 0 for r in sel):>13}"
                f"{min(r['min_h'] for r in sel):>12.3g}"
                f"{1e3 * np.mean([r['mean_step_s'] for r in sel]):>14.2f}"
                f"{1e3 * max(r['max_step_s'] for r in sel):>13.1f}"
            )
    lines += [
        "",
        "CPU time per step when not stalled, escape on / off, interleaved from the same states:",
        f"{'method':<12}{'scenes before 1st escape':>26}{'paper case (steps)':>26}"
        f"{'stall test alone':>26}",
    ]
    for method, values in ratios.items():
        case = paper[method]
        lines.append(
            f"{method:<12}{np.median(values):>26.3f}"
            f"{case['median_ratio']:>17.3f} ({case['steps']})"
            f"{case['test_us']:>12.1f} µs = {100 * case['test_share']:.2f} %"
        )
    lines += [
        "(median of the per-step ratios; per scene, then the median over scenes. Stall test",
        "alone: its CPU time per call on the paper case's plans, and its share of a step.)",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--methods", nargs="+", default=["impc", "nmpc"])
    parser.add_argument("--quick", action="store_true", help="4 scenes, iMPC only (for CI)")
    parser.add_argument("--repeats", type=int, default=3, help="runs of the paper's case")
    parser.add_argument(
        "--timing-only",
        action="store_true",
        help="only the interleaved timing; its ratios replace those of the --json record",
    )
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--table", type=Path, default=None)
    args = parser.parse_args()
    suite = scenes(args.seed)
    methods = args.methods
    if args.quick:
        suite = [suite[0], suite[7], suite[13], suite[17]]
        methods = ["impc"]
    previous = json.loads(args.json.read_text(encoding="utf-8")) if args.timing_only else None
    rows, ratios, routes = [], {m: [] for m in methods}, {}
    for scene in suite:
        clearance = route_clearance(scene, scene.spec(args.steps, False))
        if clearance < ROUTE_CLEARANCE:
            raise SystemExit(f"{scene.name}: its route clears the obstacles by {clearance:.3g}")
        routes[scene.name] = clearance
        for method in methods:
            for escape in (False, True) if previous is None else ():
                row = run_scene(scene, method, escape, args.steps)
                rows.append(row)
                print(
                    f"{scene.name:<14}{method:<12}{'on ' if escape else 'off'} "
                    f"reached {row['reached']!s:<6} d = {row['final_distance']:.3f} "
                    f"min h {row['min_h']:.3g}  {1e3 * row['mean_step_s']:.1f} ms/step",
                    flush=True,
                )
            pair = (scene.spec(args.steps, False), scene.spec(args.steps, True))
            ratios[method].append(overhead(*pair, method)["median_ratio"])
    if previous is not None:
        rows = [r for r in previous["runs"] if r["method"] in methods]
    # A scene that never stalls: the paper's case (its target 1 cm off the line), whole runs.
    paper = {
        m: overhead(load_spec("unicycle"), load_spec("unicycle", escape=True), m, args.repeats)
        for m in methods
    }
    text = table(rows, ratios, paper)
    print(text)
    if args.table:
        args.table.write_text(text + "\n", encoding="utf-8")
    if args.json:
        command = shlex.join(["python", "benchmarks/deadlock.py", *sys.argv[1:]])
        record = {
            "command": previous["command"] if previous else command,
            **({"timing_command": command} if previous else {}),
            "seed": args.seed,
            "steps": args.steps,
            "reach_m": REACH,
            "unsafe_tol": UNSAFE_TOL,
            "scenes": [
                {
                    "name": s.name,
                    "kind": s.kind,
                    "angle": s.angle,
                    "barriers": list(s.barriers),
                    "route_clearance": routes[s.name],
                    "start": s.rotate([-LENGTH, 0.0]).tolist(),
                    "target": s.rotate([LENGTH, 0.0]).tolist(),
                }
                for s in suite
            ],
            "runs": rows,
            "not_stalled_time_ratio": ratios,
            "paper_case_time_ratio": paper,
            "table": text,
            "versions": versions(),
            "machine": machine(),
            "created_at": previous["created_at"] if previous else now(),
            **({"timing_created_at": now()} if previous else {}),
        }
        args.json.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
