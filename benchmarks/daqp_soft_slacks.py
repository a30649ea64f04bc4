"""DAQP on the condensed QP with the ω slacks eliminated into soft rows: exact, and how much
of DAQP's update it saves (a measurement for issue 18; not a solver path of the framework).

Each ω of a DHOCBF row appears in that row alone and in the cost ``S (ω − ω_r)²``. For a row
``a·u + κ ω ≥ L`` the optimal ω given ``u`` is ``ω_r`` when ``a·u + κ ω_r ≥ L`` and
``(L − a·u)/κ`` otherwise, so ω leaves the QP and the row becomes the soft row
``a·u ≥ L − κ ω_r`` whose violation ``v`` costs ``S v²/κ²`` — DAQP's soft constraint with
reciprocal weight ``ρ = κ²/(2S)`` (measured: the inputs then equal the full QP's to 1e-13).
The dense problem has half the variables, and DAQP's update (it refactors the Hessian and
rebuilds its constraint products every QP) shrinks accordingly.

The QPs are those of the paper's closed loop (unicycle, trust region, DAQP at ``high``), each
condensed by the DAQP plugin; per QP the update and solve are timed on the full condensed
problem and on the reduced one (CPU time, ``--calls`` calls, medians over the QPs).

Usage::

    python benchmarks/daqp_soft_slacks.py [--horizons 12,24,48] [--steps 20] [--calls 50]
"""

from __future__ import annotations

import argparse
import time

import daqp
import numpy as np

from impc_framework.controller import IterativeMPC
from impc_framework.model.spec import load_spec
from impc_framework.provenance import machine, now, versions
from impc_framework.simulate import simulate
from impc_framework.solvers import get_solver


def closed_loop_qps(horizon: int, steps: int) -> tuple[list, int]:
    """The hard-box QPs of the closed loop and the number of input variables."""
    controller = IterativeMPC(load_spec("unicycle", horizon=horizon, solver="daqp"))
    qps, solve_qp = [], controller.solve_qp

    def recording(x, Xbar, Ubar, lower=None, upper=None, elastic=False):
        out = solve_qp(x, Xbar, Ubar, lower, upper, elastic)
        if not elastic:
            qps.append(controller.cftoc.qp_data())
        return out

    controller.solve_qp = recording
    simulate(controller, steps=steps)
    return qps, controller.cftoc.layout.n_input_vars


def reduced(H, f, C, upper, lower, nu: int):
    """The condensed problem without the slacks: ``(H, f, C, upper, lower, sense, rho)``."""
    n_w = H.shape[0]
    slacks = slice(nu, n_w)
    if np.abs(H[:nu, slacks]).max(initial=0.0) > 0:
        raise ValueError("the slacks are coupled to the inputs in the cost")
    S = np.diag(H[slacks, slacks]) / 2.0  # the objective is ½ wᵀ H w + fᵀ w
    rows = np.flatnonzero(np.abs(C[:, slacks]).max(axis=1) > 0)
    kappa_all = C[rows][:, slacks]
    which = np.argmax(np.abs(kappa_all), axis=1)
    kappa = kappa_all[np.arange(which.size), which]
    omega_ref = -f[slacks][which] / (2.0 * S[which])
    row_lo, row_hi = lower[n_w:].copy(), upper[n_w:].copy()
    row_lo[rows] -= kappa * omega_ref
    row_hi[rows] -= kappa * omega_ref
    sense = np.zeros(nu + C.shape[0], dtype=np.int32)
    sense[nu + rows] = 8  # DAQP's soft constraint
    rho = np.full(sense.size, 1e-6)
    rho[nu + rows] = kappa**2 / (2.0 * S[which])
    bu, bl = np.concatenate([upper[:nu], row_hi]), np.concatenate([lower[:nu], row_lo])
    return H[:nu, :nu].copy(), f[:nu].copy(), C[:, :nu].copy(), bu, bl, sense, rho


def timed(data, sense, rho, calls: int) -> tuple[np.ndarray, float, float, int]:
    """The solution, CPU time per update and per solve of the same data again (the working
    set kept) in s, and the iterations of the first (cold) solve."""
    model = daqp.Model()
    model.setup(*data, sense)
    model.settings = {"primal_tol": 1e-9}
    if rho is not None:
        model.soft_weights(rho_l=rho, rho_u=rho)
    w, _, flag, info = model.solve()
    if flag not in (1, 2):
        raise RuntimeError(f"daqp exit flag {flag}")
    H, f, C, bu, bl = data
    start = time.process_time()
    for _ in range(calls):
        model.update(H=H, f=f, A=C, bupper=bu, blower=bl)
    update = (time.process_time() - start) / calls
    start = time.process_time()
    for _ in range(calls):
        model.solve()
    solve = (time.process_time() - start) / calls
    return np.array(w), update, solve, int(info["iterations"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", default="12,24,48")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--calls", type=int, default=50)
    args = parser.parse_args()
    print(f"{machine()['cpu']}, {machine()['cores']} cores; {now()}")
    print(", ".join(f"{k} {v}" for k, v in versions().items()))
    plugin = get_solver("daqp")
    for N in (int(h) for h in args.horizons.split(",")):
        qps, nu = closed_loop_qps(N, args.steps)
        rows: dict[str, list] = {"full": [], "soft": []}
        errors = []
        for qp in qps:
            s = plugin.setup(qp, plugin.settings("high"))._inner  # its condensed problem
            full = (s._H, s._f, s._C, s._upper, s._lower)
            *soft, sense, rho = reduced(*full, nu)
            w_full, *t_full = timed(full, np.zeros(s._upper.size, dtype=np.int32), None, args.calls)
            w_soft, *t_soft = timed(tuple(soft), sense, rho, args.calls)
            rows["full"].append(t_full)
            rows["soft"].append(t_soft)
            errors.append(float(np.abs(w_full[:nu] - w_soft).max()))
        for label, values in rows.items():
            update, solve, iterations = np.median(np.array(values), axis=0)
            print(
                f"N = {N} {label}: update {update * 1e6:.0f} µs, solve again {solve * 1e6:.0f} µs, "
                f"{iterations:.0f} iterations cold (medians over {len(values)} QPs)"
            )
        print(f"N = {N}: largest |u_full − u_soft| {max(errors):.1e}")


if __name__ == "__main__":
    main()
