"""Which QP solver the generated path should use at which size: DAQP (condensed) or PIQP (sparse).

The paper's closed loop at each horizon N, and the 8-agent antipodal swap of double integrators
(`benchmarks/agents.py`'s), on the generated path with DAQP and with PIQP, and on the ``fast``
Python path with PIQP for reference: the closed loops interleaved (one of each per repeat, in an
order rotated per repeat), the time per step measured around ``step`` (its C part reported
apart). The record is the table behind ``config.generated_solver``'s rule (docs/choices.md,
"Generated C").

Usage::

    python benchmarks/generated_solvers.py [--horizons 8 12 24 32 48 64 96] [--repeats 3]
                                           [--agents 8] [--json out.json]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time
from pathlib import Path

import numpy as np

from impc_framework import IterativeMPC, load_spec, simulate
from impc_framework.config import generated_solver
from impc_framework.provenance import machine, now, versions


def _swap():
    """``benchmarks/agents.py``'s antipodal swap (the benchmark next door, loaded as a module)."""
    location = Path(__file__).resolve().parent / "agents.py"
    module_spec = importlib.util.spec_from_file_location("agents_benchmark", location)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module.swap


CONTENDERS = {
    "generated daqp": ("generated", "daqp"),
    "generated piqp": ("generated", "piqp"),
    "fast piqp": ("fast", "piqp"),
}


def _stats(times: list[float]) -> dict[str, float]:
    t = 1e3 * np.asarray(times)
    return {"mean_ms": float(t.mean()), "median_ms": float(np.median(t))}


def run_case(label: str, spec, repeats: int) -> dict:
    """The interleaved closed loops of every contender on ``spec``; one record."""
    controllers = {}
    for name, (path, solver) in CONTENDERS.items():
        start = time.perf_counter()
        controller = IterativeMPC(spec.with_mpc(path=path), solver)
        controller.step(spec.initial_state)  # every lazy part built before the timing
        controller.reset()
        controllers[name] = controller
        print(f"  {name}: built in {time.perf_counter() - start:.1f} s", flush=True)
    times = {name: [] for name in controllers}
    native = {name: [] for name in controllers}
    final = {}
    names = list(controllers)
    for r in range(repeats):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            traj = simulate(controllers[name])
            times[name].extend(res.time_s for res in traj.results)
            native[name].extend(res.native_time_s for res in traj.results)
            final[name] = traj
    reference = final["fast piqp"].states
    out = {"case": label, "rule": generated_solver(spec.mpc.horizon, spec.model.system.q)}
    for name in names:
        traj = final[name]
        same = traj.states.shape == reference.shape
        out[name] = {
            **_stats(times[name]),
            "native_mean_ms": 1e3 * float(np.nanmean(native[name]))
            if name != "fast piqp"
            else None,
            "status": traj.status,
            "qps_per_step": float(np.mean([res.iterations for res in traj.results])),
            "max_state_difference": float(np.max(np.abs(traj.states - reference)))
            if same
            else None,
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--horizons", type=int, nargs="+", default=[8, 12, 24, 32, 48, 64, 96])
    parser.add_argument("--agents", type=int, default=8, help="agents of the swap (0: none)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    record = {"versions": versions(), "machine": machine(), "created_at": now(), "cases": []}
    print(f"{machine()['cpu']}, {machine()['cores']} cores; {now()}")
    cases = [(f"unicycle N = {N}", load_spec("unicycle", horizon=N)) for N in args.horizons]
    if args.agents:
        swap = _swap()("double_integrator", args.agents, 60)
        cases.append((f"{args.agents} double integrators", swap))
    print(f"{'case':<26}" + "".join(f"{name + ' (ms)':>22}" for name in CONTENDERS) + "   rule")
    for label, spec in cases:
        row = run_case(label, spec, args.repeats)
        record["cases"].append(row)
        cells = "".join(
            f"{row[name]['mean_ms']:>12.3f}/{row[name]['median_ms']:<9.3f}" for name in CONTENDERS
        )
        print(f"{label:<26}{cells}   {row['rule']}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
