"""Run the NMPC (real-time iteration) on the transporter over a 4 cm curb, animate it, export it as C.

    python examples/run_nmpc.py [OUT_DIR]

Prints the run's figures and solve times, writes OUT_DIR/nmpc.gif (with the previewed road and the predicted
body path of every frame's sample) and the controller as standalone C in OUT_DIR/nmpc_c
(``make -C OUT_DIR/nmpc_c run`` runs the same closed loop in C).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from segway_ocp import Road, load_problem
from segway_ocp.controllers import start_state
from segway_ocp.export import export_nmpc
from segway_ocp.nmpc import build_nmpc, run_nmpc
from segway_ocp.plots.animation import animate_run, nmpc_overlays


def main(out_dir="results/examples", quick: bool = False, export: bool = True) -> dict:
    problem = load_problem("transporter")
    speed = 10 / 3.6  # [m/s]
    duration = 0.6 if quick else 6.0  # [s]; the curb is 10 m ahead (3.6 s at 10 km/h): quick runs stop before
    horizon = 10 if quick else None  # shooting intervals (None: the problem's)
    road = Road.obstacle("curb:0.04", problem=problem, length=speed * duration + 30)
    nm = build_nmpc(problem, speed, horizon=horizon, jit=not quick)
    x0 = start_state(speed, theta0=0.05)
    res = run_nmpc(problem, road, duration=duration, speed=speed, x0=x0, nmpc=nm)
    print(res.message)
    print(f"  max |theta| = {np.degrees(np.max(np.abs(res.x[2]))):.2f} deg, median sample "
          f"{res.stats['step_ms_median']:.3f} ms, fallbacks {res.stats['fallbacks']}")
    # the previewed road of every sample (and the predicted states, when the run recorded its plans)
    preview, predicted = nmpc_overlays(res, nm, road, speed)
    out = Path(out_dir)
    gif = animate_run(res, out / "nmpc.gif", problem=problem, road=road, preview=preview, predicted=predicted,
                      title="transporter, curb 4 cm, 10 km/h, NMPC (RTI)", max_seconds=1.0 if quick else 8.0,
                      fps=10 if quick else 20)
    c_dir = export_nmpc(nm, out / "nmpc_c", road=road, speed=speed, x0=x0, duration=duration) if export else None
    print(f"wrote {gif}" + (f", C in {c_dir}" if c_dir else ""))
    return {"result": res, "gif": gif, "c_dir": c_dir}


if __name__ == "__main__":
    main(*sys.argv[1:2])
