"""The converged-mode SQP on rough roads (README, issue 21 item 1): the share of samples that end at the iteration
cap, and each converged sample's objective against IPOPT started from that sample's plan, in one run.

    python benchmarks/converged_cap.py [--cases 4]

Cases (transporter, gradient law, 4 s closed loops of ``nmpc.run_nmpc`` in mode ``converged``): class G at 12 km/h
seed 0 from 3 deg and seed 1 from 0 deg; class F at 20 km/h seed 0 from 3 deg and at 30 km/h seed 2 from 0 deg.
Per converged sample, IPOPT (``nmpc.ipopt.IpoptSolve``, the same OCP instance) starts at the sample's own plan:
if the plan is a local optimum IPOPT finds nothing lower; the largest relative gap is printed. Run it on the
commit before the line search for the full-step figures.
"""

from __future__ import annotations

import argparse
import math
import time

import casadi as ca
import numpy as np

from segway_ocp import Road, load_problem
from segway_ocp.controllers import start_state
from segway_ocp.nmpc import build_nmpc, run_nmpc
from segway_ocp.nmpc.ipopt import IpoptSolve
from segway_ocp.nmpc.ocp import OCP
from segway_ocp.nmpc.status import SolveStatus

CASES = (("G", 12.0, 0, 3.0), ("G", 12.0, 1, 0.0), ("F", 20.0, 0, 3.0), ("F", 30.0, 2, 0.0))


def case(p, cls: str, v_kmh: float, seed: int, theta0_deg: float) -> str:
    """One case's line: samples at the cap, other failures, and the converged samples against IPOPT."""
    v = v_kmh / 3.6
    road = Road.iso8608(cls, 10 + 6 * v, seed=seed, problem=p)
    t0 = time.perf_counter()
    nm = build_nmpc(p, v, mode="converged", jit=True)
    res = run_nmpc(p, road, duration=4.0, speed=v, x0=start_state(v, math.radians(theta0_deg)), nmpc=nm)
    ocp = OCP(p, nm.options, {"K": nm.K, "P": nm.P})
    syms = ocp.symbols()
    f = ca.Function("f", list(syms), [ocp.objective_and_gaps(*syms[1:])[0]])
    ip = IpoptSolve(ocp)
    st = np.asarray(res.extra["status"]).astype(int)
    gaps = []
    for k in np.flatnonzero(st == SolveStatus.SUCCESS):
        x0, ref = res.x[:6, k], np.array([v * k * nm.options.dt, v])
        pv, up = nm.preview(road, x0[0], v), (res.u[:, k - 1] if k else np.zeros(2))
        plan = np.asarray(res.extra["plan"][k]).ravel()
        r = ip(x0, ref, pv, plan, up)
        if r["status"] == SolveStatus.SUCCESS:
            gaps.append((float(f(x0, ref, pv, plan, up)) - r["objective"]) / max(1.0, abs(r["objective"])))
    gaps = np.array(gaps)
    return (f"{cls} {v_kmh:g} km/h seed {seed} theta0 {theta0_deg:g}: {st.size} samples, at the cap "
            f"{np.mean(st == SolveStatus.MAX_ITER):.1%}, other failures {np.mean((st != 0) & (st != 1)):.1%}, "
            f"fell {res.fell}; {gaps.size} converged samples against IPOPT: largest relative gap "
            f"{gaps.max() if gaps.size else math.nan:.2e} [{time.perf_counter() - t0:.0f} s]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=len(CASES))
    args = ap.parse_args()
    p = load_problem("transporter")
    for c in CASES[:args.cases]:
        print(case(p, *c), flush=True)


if __name__ == "__main__":
    main()
