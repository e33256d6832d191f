"""The highest curb each controller survives at 5, 10, 15, 20 km/h (search on the height, 0.005 m grid).

    python benchmarks/curb_limits.py                         # transporter, gradient law, lqr, nmpc, nmpc-nopreview
    python benchmarks/curb_limits.py --road bump:0.5         # a bump 0.5 m long instead
    python benchmarks/curb_limits.py --problem my.toml --controllers lqr

Each run starts upright (theta0 = 0, SPEC section 3a's start state) on a flat road with the obstacle at 10 m and
lasts until 5 s after the wheel reaches it (``analysis.obstacles``); the survived height and the next grid
height (which falls) are both run; 8 heights per batch on the compiled loop. The same as
``python -m segway_ocp.stability --road curb --controller ...``; this script adds the run count and wall time per
controller.
"""

from __future__ import annotations

import argparse
import sys
import time


def main(argv=None) -> int:
    from segway_ocp.analysis.obstacles import ObstacleSpec, obstacle_limits
    from segway_ocp.problem import load_problem

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", default="transporter")
    parser.add_argument("--controllers", default="lqr,nmpc,nmpc-nopreview")
    parser.add_argument("--road", default="curb", help="curb or bump:L")
    parser.add_argument("--speeds", default="5,10,15,20", help="km/h, comma list")
    parser.add_argument("--after", type=float, default=5.0, help="seconds after the obstacle (default 5)")
    args = parser.parse_args(argv)
    problem = load_problem(args.problem)
    kind, length = ("bump", float(args.road.split(":")[1])) if args.road.startswith("bump:") else ("curb", None)
    speeds = tuple(float(v) for v in args.speeds.split(","))
    table, info = {}, {}
    for c in args.controllers.split(","):
        spec = ObstacleSpec(problem=problem, controller=c, kind=kind, length=length, speeds_kmh=speeds,
                            after_s=args.after)
        t0 = time.perf_counter()
        table[c] = obstacle_limits(spec)
        info[c] = (time.perf_counter() - t0, sum(len(b.evaluations) for b in table[c].values()))
    what = kind if length is None else f"bump {length:g} m long"
    print(f"highest {what} survived [m]: {problem.name}, road_force {problem.contact.road_force}, theta0 0, "
          f"{args.after:g} s after the obstacle, resolution 0.005 m ('>=': survived the whole range)")
    print("  km/h " + "".join(f"{c:>16}" for c in table))
    for v in speeds:
        cells = [(">=" if table[c][v].status.name == "ABOVE_RANGE" else "") + f"{table[c][v].highest:g}"
                 for c in table]
        print(f"  {v:<4g} " + "".join(f"{x:>16}" for x in cells))
    print("  runs " + "".join(f"{info[c][1]:>16}" for c in table))
    print("  wall " + "".join(f"{info[c][0]:>14.1f} s" for c in table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
