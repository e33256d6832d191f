"""What the slip law in the NMPC's prediction costs per step and how many of its QPs certify, in one run.

    python benchmarks/slip_prediction.py [--cases F:10:1,G:12:1,G:12:2,F:20:2] [--duration 6] [--micro 0,5,8]

On the slip transporter (``problems/transporter_slip.toml``), RTI, for each case (class:km/h:seed) a closed-loop
run of the NMPC predicting the slip model with ``ocp.micro_steps`` RK4 steps per prediction step (the default),
with the other counts in ``--micro`` (0: skipped; the experiment behind the default), with the rolling
prediction (``nmpc-rolling``), and the rolling transporter's NMPC on the same road: the RTI step's median and p99
[ms], the solves that did not certify, fell or not. The step ratios are taken inside this one run; absolute times
depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from segway_ocp import Road, clear_caches, load_problem  # noqa: E402
from segway_ocp.nmpc import build_nmpc, run_nmpc  # noqa: E402
from segway_ocp.nmpc import ocp as ocp_mod  # noqa: E402


def one(problem, cls: str, kmh: float, seed: int, duration: float, **opts) -> dict:
    v = kmh / 3.6
    nm = build_nmpc(problem, v, mode="rti", **opts)
    road = Road.from_spec(cls, max(200.0, 3 * v * duration), seed, problem=problem)
    run_nmpc(problem, road, duration=0.1, speed=v, nmpc=nm)  # the loop's library built before the timed run
    res = run_nmpc(problem, road, duration=duration, speed=v, nmpc=nm)
    st = res.stats
    return {"n_micro": nm.n_micro, "nx": nm.nx, "median": st["step_ms_median"], "p99": st["step_ms_p99"],
            "failed": int(st.get("solver_failures") or 0), "samples": int(np.asarray(res.extra["status"]).size),
            "fell": bool(res.fell)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="F:10:1,G:12:1,G:12:2,F:20:2")
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--micro", default="0", help="other micro-step counts to try, comma-separated (0: none)")
    args = ap.parse_args()
    slip, rolling = load_problem("transporter_slip"), load_problem("transporter")
    default = ocp_mod.micro_steps
    extra = [int(m) for m in args.micro.split(",") if int(m) > 0]
    print("case | variant | RK4 per 5 ms | states | step median / p99 [ms] | x rolling | not certified | fell")
    for case in args.cases.split(","):
        cls, kmh, seed = case.split(":")
        rows = [("rolling transporter", one(rolling, cls, float(kmh), int(seed), args.duration))]
        rows.append(("slip, predicts slip", one(slip, cls, float(kmh), int(seed), args.duration)))
        for m in extra:
            ocp_mod.micro_steps = lambda problem, dt, n_sub=4, _m=m: _m  # noqa: E731 - the experiment
            clear_caches()  # the DLQR designs and builds are cached by what the default decides
            try:
                rows.append((f"slip, predicts slip ({m} micro)", one(slip, cls, float(kmh), int(seed), args.duration)))
            finally:
                ocp_mod.micro_steps = default
                clear_caches()
        rows.append(("slip, predicts rolling", one(slip, cls, float(kmh), int(seed), args.duration,
                                                   prediction="rolling")))
        base = rows[0][1]["median"]
        for name, r in rows:
            print(f"{cls} {kmh} km/h seed {seed} | {name} | {r['n_micro']} | {r['nx']} | {r['median']:.2f} / "
                  f"{r['p99']:.2f} | {r['median'] / base:.1f} | {r['failed']} of {r['samples']} | {r['fell']}",
                  flush=True)


if __name__ == "__main__":
    main()
