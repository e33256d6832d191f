"""How fast two arithmetically equivalent simulators drift apart on a rough road (the README's rounding note).

The LQR on the transporter, class F, 15 km/h, seed 4, 5 deg tilt, through the one closed-loop sample
(``sample.build_loop``) twice: compiled (gcc with ``sample.LOOP_CFLAGS``, -O3 -march=native, which may contract
multiply-adds to FMA) and on CasADi's VM (``jit=False``: every operation rounded on its own). Prints max
|x_a - x_b| over the state at a few times and whether each run fell.

    python benchmarks/rounding_divergence.py [--seed 4] [--duration 20]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from segway_ocp import Road, load_problem
from segway_ocp.controllers import Run, linear_feedback
from segway_ocp.loop import road_table
from segway_ocp.lqr import design_lqr
from segway_ocp.sample import LOOP_CFLAGS, assemble, build_loop


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=4, help="road seed (default 4)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated time [s] (default 20, as the map)")
    args = ap.parse_args(argv)
    pb = load_problem("transporter")
    v = 15 / 3.6
    ctrl = linear_feedback(np.array(design_lqr(pb, v).K), name="LQR").loop_controller()
    road = Road.iso8608("F", 25 / 3.6 * 20 + 10, seed=args.seed, problem=pb)  # the default map's road length
    tab = road_table([road])
    run = Run(speed=v, theta0=math.radians(5))
    res = []
    for jit in (True, False):
        loop = build_loop(pb, ctrl, capacity=tab.capacity, jit=jit)
        res.append((loop.compiled, assemble(loop, tab, loop.run(tab, [run], duration=args.duration, threads=1), 0,
                                            args.duration)))
    (ca_, a), (cb_, b) = res
    if not ca_ or cb_:
        print(f"warning: compiled {ca_} / VM compiled {cb_}: the two runs are not compiled vs VM")
    m = min(a.x.shape[1], b.x.shape[1])
    d = np.abs(a.x[:, :m] - b.x[:, :m]).max(axis=0)
    print(f"class F, 15 km/h, seed {args.seed}: flight fraction {np.mean(a.F_c <= 0):.2f}; fell: compiled "
          f"({' '.join(LOOP_CFLAGS[:2])}) {a.fell} (t_end {a.t_end:.3f} s), CasADi VM {b.fell} "
          f"(t_end {b.t_end:.3f} s)")
    for t in (0.5, 1, 2, 4, 6, 8, 10, 12, 14, 16):
        i = int(round(t / 1e-3))
        if i < m:
            print(f"  t = {t:4g} s   max |x_compiled - x_vm| = {d[i]:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
