"""The largest speed at which the LQR keeps each problem upright, per road class.

    python benchmarks/lqr_speed_limits.py [--seeds 5] [--duration 20] [--theta0 5 10]

For each problem and class: 20 s runs (switching contact, RK4 at 1 ms, continuous LQR of the problem's weights)
from a tilt of --theta0 degrees at 10, 20, ..., 200 km/h on --seeds road realisations; a speed counts as upright
when no seed falls. One compiled loop, batches of ``BLOCK`` speeds (``simulate_batch``); the roads of one seed
differ between classes only by their amplitude factor.
"""

from __future__ import annotations

import argparse

import numpy as np

from segway_ocp import Road, load_problem
from segway_ocp.lqr import design_lqr
from segway_ocp.road import class_table
from segway_ocp.controllers import batch_runs, linear_feedback
from segway_ocp.simulate import simulate_batch

SPEEDS_KMH = np.arange(10, 201, 10)
BLOCK = 4  #: speeds per batch


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--theta0", type=float, nargs="+", default=[5.0, 10.0])
    args = ap.parse_args(argv)
    for name in ("paper", "transporter"):
        p = load_problem(name)
        table = class_table(p)
        ref = min(table, key=table.get)
        length = SPEEDS_KMH[-1] / 3.6 * args.duration + 30.0
        roads = [Road.iso8608(ref, length, seed=s, problem=p) for s in range(args.seeds)]
        K = design_lqr(p, 0.0).K  # A and B do not depend on the speed
        ctrl = linear_feedback(K, name="LQR")
        for th0 in args.theta0:
            row = []
            for cls in sorted(table):
                a = float(np.sqrt(table[cls] / table[ref]))
                # every run starts at controllers.start_state (SPEC 3a); the reference speed is the run's
                # speed. A few speeds per batch, only the falls kept: the arrays stay well under 1 GB.
                fell = np.zeros(len(SPEEDS_KMH), bool)
                for j0 in range(0, len(SPEEDS_KMH), BLOCK):
                    block = SPEEDS_KMH[j0:j0 + BLOCK]
                    speeds = [v_kmh / 3.6 for v_kmh in block for _ in roads]
                    runs = batch_runs(speeds, theta0=np.radians(th0), road=list(range(len(roads))) * len(block),
                                      scale=a)
                    res = simulate_batch(p, roads, duration=args.duration, runs=runs, controller=ctrl)
                    fell[j0:j0 + len(block)] = np.array([r.fell for r in res]).reshape(len(block),
                                                                                     args.seeds).any(axis=1)
                    del res
                ok = SPEEDS_KMH[~fell]
                first_fall = SPEEDS_KMH[fell][0] if fell.any() else None
                best = ok[ok < first_fall].max() if first_fall is not None and (ok < first_fall).any() else (
                    None if first_fall is not None else SPEEDS_KMH[-1])
                label = f">={best}" if first_fall is None else (str(best) if best is not None else "<10")
                row.append(f"{cls} {label}")
            print(f"{name}, theta0 {th0:g} deg, {args.seeds} seeds x {args.duration:g} s: largest upright speed "
                  f"[km/h]: " + ", ".join(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
