"""The ``impc`` command line: simulate, solvers (and bench, report)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from impc_framework.errors import SolverNotFound, SpecError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Iterative convex MPC with discrete-time high-order CBFs.")
console = Console()
err_console = Console(stderr=True)

# Options that take several numbers after one flag (``--gamma 0.4 0.4``).
_MULTI_VALUE = ("--gamma",)


def _fail(message: str) -> None:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code=2)


def trajectory_summary(spec, traj) -> dict:
    """The JSON record of a closed loop (``impc simulate --json``)."""
    from impc_framework.provenance import machine, now, versions

    dt = spec.model.system.dt
    steps = []
    for t, result in enumerate(traj.results):
        steps.append({
            "t": t,
            "time": round(t * dt, 10),
            "x": traj.states[t].tolist(),
            "u": result.u.tolist() if result.status.applied else None,
            "iterations": result.iterations,
            "status": result.status.value,
            "qp_status": result.qp_status,
            "time_s": result.time_s,
            "message": result.message,
        })
    return {
        "status": traj.status,
        "method": traj.method,
        "solver": traj.solver,
        "min_h": traj.min_h,
        "min_h_per_barrier": {b.name: float(traj.h[:, i].min())
                              for i, b in enumerate(spec.model.barriers)},
        "infeasible_steps": traj.infeasible_steps,
        "final_state": traj.states[-1].tolist(),
        "final_distance": traj.distance(spec.mpc.target, spec.mpc.distance_states),
        "total_iterations": int(sum(r.iterations for r in traj.results)),
        "steps": steps,
        "config": spec.resolved(),
        "versions": versions(),
        "machine": machine(),
        "created_at": now(),
    }


@app.command()
def simulate(
    spec: str = typer.Argument(..., help="A .yaml/.toml spec file or a built-in name (unicycle)."),
    solver: str = typer.Option(None, help="QP solver plugin (impc) — see `impc solvers`."),
    method: str = typer.Option("impc", help="impc (iterative convex) or nmpc (CasADi + IPOPT)."),
    horizon: int = typer.Option(None, help="Prediction horizon N."),
    mcbf: int = typer.Option(None, help="DHOCBF order m_cbf."),
    gamma: list[float] = typer.Option(None, help="Decay rates, one per order: --gamma 0.4 0.4"),
    steps: int = typer.Option(None, help="Closed-loop time steps."),
    policy: str = typer.Option(None, help="Convergence policy: paper or reference."),
    accuracy: str = typer.Option(None, help="Solver accuracy tier: low, mid or high."),
    path: str = typer.Option(None, help="fast (persistent solver) or cvxpy (problem.solve)."),
    linearization: str = typer.Option(None, help="previous-iterate (Eq. 16b) or sqp."),
    json_path: Path = typer.Option(None, "--json", help="Write the run as JSON here."),
    plot: Path = typer.Option(None, help="Write a PNG of the trajectory here."),
) -> None:
    """Run a closed loop on the true nonlinear plant and report safety and convergence."""
    from impc_framework.methods import make_controller
    from impc_framework.model.spec import load_spec
    from impc_framework.simulate import simulate as run

    overrides = {k: v for k, v in {"accuracy": accuracy, "path": path,
                                   "linearization": linearization}.items() if v is not None}
    if policy is not None:
        overrides["convergence"] = {"policy": policy}
    try:
        loaded = load_spec(spec, horizon=horizon, mcbf=mcbf, gamma=gamma or None,
                           solver=solver, **overrides)
        controller = make_controller(loaded, method, solver)
        traj = run(controller, steps=steps)
    except (SpecError, SolverNotFound) as exc:
        _fail(str(exc))
    summary = trajectory_summary(loaded, traj)
    table = Table(title=f"{loaded.name}: {method} ({traj.solver}), N = {loaded.mpc.horizon}, "
                        f"m_cbf = {loaded.mpc.mcbf}, γ = {list(loaded.mpc.gamma)}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_row("status", traj.status)
    table.add_row("steps run", str(len(traj.results)))
    table.add_row("min h on the plant", f"{traj.min_h:.4f}" + ("  (safe)" if traj.min_h >= 0
                                                               else "  (UNSAFE)"))
    table.add_row("infeasible steps", str(traj.infeasible_steps or "none"))
    table.add_row("final state", np.array2string(traj.states[-1], precision=3))
    table.add_row("final distance to target", f"{summary['final_distance']:.4f}")
    iters = [r.iterations for r in traj.results]
    table.add_row("iterations per step", f"mean {np.mean(iters):.1f}, max {max(iters)}")
    table.add_row("time per step", f"mean {1e3 * np.mean([r.time_s for r in traj.results]):.2f} ms")
    console.print(table)
    if json_path is not None:
        json_path.write_text(json.dumps(summary, indent=2))
        console.print(f"wrote {json_path}")
    if plot is not None:
        from impc_framework.plotting import plot_trajectories

        plot_trajectories(loaded, [(f"{method} ({traj.solver})", traj)], plot,
                          title=f"{loaded.name}, N = {loaded.mpc.horizon}")
        console.print(f"wrote {plot}")
    if traj.status != "completed":
        raise typer.Exit(code=1)


@app.command()
def solvers(json_out: bool = typer.Option(False, "--json", help="Print JSON instead.")) -> None:
    """List the solver plugins found through the entry-point group impc_framework.solvers."""
    from impc_framework.solvers import registry

    rows = []
    for name in registry.solver_names():
        try:
            rows.append(registry._load(name).describe())
        except Exception as exc:  # noqa: BLE001 - a broken third-party plugin must not hide others
            rows.append({"name": name, "available": False, "error": str(exc)})
    if json_out:
        console.print_json(json.dumps(rows))
        return
    table = Table(title=f"solver plugins ({registry.GROUP})")
    for col in ("name", "version", "available", "warm start", "update", "settings (low / mid / high)"):
        table.add_column(col)
    for row in rows:
        settings = row.get("settings", {})
        table.add_row(row["name"], row.get("version", "?"), str(row.get("available")),
                      str(row.get("supports_warm_start", "?")), str(row.get("supports_update", "?")),
                      "\n".join(f"{k}: {v}" for k, v in settings.items()) or row.get("error", ""))
    console.print(table)


def _expand_multi_value(argv: list[str]) -> list[str]:
    out, i = [], 0
    while i < len(argv):
        out.append(argv[i])
        if argv[i] in _MULTI_VALUE:
            j = i + 1
            values = []
            while j < len(argv) and not argv[j].startswith("--"):
                values.append(argv[j])
                j += 1
            out[-1:] = [tok for v in values for tok in (argv[i], v)] or [argv[i]]
            i = j
            continue
        i += 1
    return out


def main() -> None:
    """Entry point of the ``impc`` script."""
    app(args=_expand_multi_value(sys.argv[1:]), prog_name="impc")
