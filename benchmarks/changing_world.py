"""What a changing world costs per iteration: the paper's problem, static against run-time.

The same QPs are solved twice, interleaved step by step in one process: once from the
shipped unicycle spec (constant circle and target), and once from a copy whose circle centre
and target are run-time parameters (``center: [ox, oy]``, ``target: [tx, ty, 0, 0]``) set to the
same values at every step. The plans agree; what differs is the work of a changing world:
the geometry evaluated per prediction step, the references written into the CFTOC's ``zr``
parameter, and the QP's ``q`` pushed to the solver at every iteration.

Printed: per-iteration time of each (median over steps, framework time = linearize + update
+ solve) and the ratio, and the largest difference between the two closed loops' states.

Usage::

    python benchmarks/changing_world.py [--solver piqp] [--horizon 24] [--repeats 3]
"""

from __future__ import annotations

import argparse
import copy

import numpy as np

from impc_framework.control.controller import IterativeMPC
from impc_framework.model.spec import load_spec, read_spec


def specs(horizon: int):
    """The shipped unicycle and its run-time-parameter twin."""
    data, _ = read_spec("unicycle")
    twin = copy.deepcopy(data)
    twin["parameters"] = {"ox": 0.0, "oy": 0.0, "tx": 3.0, "ty": 0.01}
    twin["barriers"][0]["center"] = ["ox", "oy"]
    twin["mpc"]["target"] = ["tx", "ty", 0, 0]
    return load_spec(data, horizon=horizon), load_spec(twin, horizon=horizon)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solver", default="piqp")
    parser.add_argument("--horizon", type=int, default=24)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    static_spec, world_spec = specs(args.horizon)
    assert world_spec.model.barriers[0].geometry_varies and world_spec.reference.varies
    per_iteration = {"static": [], "run-time": []}
    worst = 0.0
    for _ in range(args.repeats):
        runs = {
            "static": IterativeMPC(static_spec, args.solver),
            "run-time": IterativeMPC(world_spec, args.solver),
        }
        x = {name: static_spec.initial_state.copy() for name in runs}
        for k in range(static_spec.steps):
            t = k * static_spec.model.system.dt
            for name, ctrl in runs.items():  # interleaved: the same moment of the machine
                result = ctrl.step(x[name], t=t)
                per_iteration[name].append(np.median(result.timings.total))
                x[name] = static_spec.model.system.step(x[name], result.u)
            worst = max(worst, float(np.max(np.abs(x["static"] - x["run-time"]))))
    base = np.median(per_iteration["static"])
    print(
        f"unicycle, N = {args.horizon}, {args.solver}, {args.repeats} × {static_spec.steps} steps"
    )
    for name, values in per_iteration.items():
        median = np.median(values)
        print(f"  {name:9s} {1e3 * median:7.3f} ms per iteration   ratio {median / base:5.3f}")
    print(f"  largest state difference between the closed loops: {worst:.2e}")


if __name__ == "__main__":
    main()
