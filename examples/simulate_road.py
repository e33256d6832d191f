"""Simulate the transporter with its LQR over an ISO 8608 class-D road, plot the run and animate it.

    python examples/simulate_road.py [OUT_DIR]

Writes OUT_DIR/simulate_D.png (the run against time), OUT_DIR/simulate_D.gif (the animation) and
OUT_DIR/simulate_D.npz/.json (the result, loadable with ``segway_ocp.results.load_result``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from segway_ocp import Road, load_problem
from segway_ocp.controllers import start_state
from segway_ocp.lqr import design_lqr
from segway_ocp.plots import plot_run
from segway_ocp.plots.animation import animate_run
from segway_ocp.results import save_result
from segway_ocp.simulate import simulate


def main(out_dir="results/examples", quick: bool = False) -> dict:
    problem = load_problem("transporter")
    speed = 15 / 3.6  # [m/s]
    duration = 1.0 if quick else 10.0  # [s]
    road = Road.iso8608("D", length=speed * duration + 20, seed=1, problem=problem)
    res = simulate(problem, road, duration=duration, speed=speed, controller=design_lqr(problem, speed).controller(),
                   x0=start_state(speed, theta0=0.05))
    print(res.message)
    for key, value in res.metrics().items():
        print(f"  {key}: {value}")
    out = Path(out_dir)
    title = "transporter, ISO 8608 class D, 15 km/h, LQR"
    png = plot_run(res, out / "simulate_D.png")
    gif = animate_run(res, out / "simulate_D.gif", problem=problem, road=road, title=title,
                      max_seconds=1.0 if quick else 8.0, fps=10 if quick else 20)
    stem = save_result(res, out / "simulate_D")
    print(f"wrote {png}, {gif}, {stem[0]}")
    return {"result": res, "png": png, "gif": gif}


if __name__ == "__main__":
    main(*sys.argv[1:2])
