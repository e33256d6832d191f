"""Why ``converged``'s closed loop can cost more than IPOPT's: bench_nmpc's class-F scenario, in one run.

    python benchmarks/converged_loop.py [--class F] [--speed 20] [--seed 0] [--theta0 5] [--duration 4]
                                        [--caps 20,60]

The transporter from ``--theta0`` deg on an ISO road at ``--speed`` km/h (bench_nmpc's roads and start): the
NMPC in mode ``converged`` at each SQP cap of ``--caps``, and IPOPT on the same OCP (tolerance and iteration cap
of ``anchors.common``). Printed per controller: the SPEC section 6 closed-loop cost (``closed_loop_cost``) and
its ratio to IPOPT's, whether the run fell, the samples whose solve failed (with the fallback each took: 1 the
shifted plan, 2 the DLQR), and the cost accumulated by each half second.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from anchors import common  # noqa: E402
from segway_ocp import Road, load_problem  # noqa: E402
from segway_ocp.controllers import start_state  # noqa: E402
from segway_ocp.nmpc import build_nmpc, run_nmpc  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--class", dest="cls", default="F")
    ap.add_argument("--speed", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--theta0", type=float, default=5.0)
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--caps", default="20,60")
    args = ap.parse_args()
    p = load_problem("transporter")
    v = args.speed / 3.6
    road = Road.from_spec(args.cls, v * args.duration * 1.2 + 30.0, args.seed, problem=p)
    x0 = start_state(v, math.radians(args.theta0))
    runs = [(f"converged, cap {c}", {"mode": "converged", "max_iter": int(c)}) for c in args.caps.split(",")]
    runs.append(("IPOPT", {"mode": "ipopt", "ipopt_options": {"ipopt.tol": common.NLP_TOL,
                                                              "ipopt.max_iter": common.NLP_MAX_ITER,
                                                              **common.nlpsol_jit(True)}}))
    results = {}
    for name, kw in runs:
        nm = build_nmpc(p, v, **kw)
        results[name] = run_nmpc(p, road, duration=args.duration, speed=v, x0=x0, nmpc=nm)
    ref = results["IPOPT"].stats["closed_loop_cost"]
    print(f"transporter, class {args.cls}, {args.speed:g} km/h, seed {args.seed}, {args.theta0:g} deg, "
          f"{args.duration:g} s")
    for name, res in results.items():
        st, ex = res.stats, res.extra
        status, fb = np.asarray(ex["status"]), np.asarray(ex["fallback"])
        bad = np.flatnonzero(status != 0)
        cost = st["closed_loop_cost"]
        half = int(round(0.5 / 0.02))
        steps = np.asarray(ex.get("step_ms", []))
        print(f"{name}: cost {cost:.4g} ({cost / ref:.2f} x IPOPT's), fell {res.fell}, "
              f"{bad.size} failed solves of {status.size}, step median {np.median(steps):.2f} ms")
        if bad.size:
            print("  failed samples (fallback): " + ", ".join(f"{k} ({int(fb[k])})" for k in bad))
        ell = _stage_costs(p, res, v)
        print("  cost by 0.5 s: " + ", ".join(f"{c:.4g}" for c in np.cumsum(ell)[half - 1::half]))


def _stage_costs(p, res, v: float) -> np.ndarray:
    """dt l_k per sample, the terms of ``closed_loop_cost`` (the NMPC's stage cost on the run)."""
    from segway_ocp.nmpc.ocp import stage_cost

    n = res.t.size - 1
    u = res.u[:, :n]
    up = np.hstack([np.zeros((2, 1)), u[:, :-1]])
    xr = np.vstack([v * res.t[:n], np.zeros(n), np.zeros(n), np.full(n, v), np.zeros(n), np.zeros(n)])
    h = float(res.t[1] - res.t[0])
    return h * np.asarray(stage_cost(p).map(n)(res.x[:6, :n], up, u, xr)).ravel()


if __name__ == "__main__":
    main()
