"""How fast two arithmetically equivalent simulators drift apart on a rough road (the README's rounding note).

The LQR on the transporter, class F, 15 km/h, seed 4, 5 deg tilt: ``simulate`` with the road read from a table
(the default) and with the road embedded in the graph (``road_as_data=False``). Prints max |x_a - x_b| over
the state at a few times and whether each run fell.

    python benchmarks/rounding_divergence.py [--seed 4] [--duration 20]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from segway_ocp import Road, load_problem
from segway_ocp.controllers import linear_feedback, start_state
from segway_ocp.lqr import design_lqr
from segway_ocp.simulate import simulate


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=4, help="road seed (default 4)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated time [s] (default 20, as the map)")
    args = ap.parse_args(argv)
    pb = load_problem("transporter")
    v = 15 / 3.6
    K = np.array(design_lqr(pb, v).K)
    road = Road.iso8608("F", 25 / 3.6 * 20 + 10, seed=args.seed, problem=pb)  # the default map's road length
    runs = [simulate(pb, road, duration=args.duration, speed=v, controller=linear_feedback(K, name="LQR"),
                     x0=start_state(v, math.radians(5)), road_as_data=flag) for flag in (True, False)]
    a, b = runs
    m = min(a.x.shape[1], b.x.shape[1])
    d = np.abs(a.x[:, :m] - b.x[:, :m]).max(axis=0)
    print(f"class F, 15 km/h, seed {args.seed}: flight fraction {np.mean(a.F_c <= 0):.2f}; fell: table "
          f"{a.fell} (t_end {a.t_end:.3f} s), embedded {b.fell} (t_end {b.t_end:.3f} s)")
    for t in (0.5, 1, 2, 4, 6, 8, 10, 12, 14, 16):
        i = int(round(t / 1e-3))
        if i < m:
            print(f"  t = {t:4g} s   max |x_table - x_embedded| = {d[i]:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
