"""The highest speed each controller holds with the motor's envelope (README, "The wheel that slips, and the motor
that runs out"), in one run.

    python benchmarks/motor_limits.py [--controllers lqr,nmpc] [--first-seed 0] [--seeds 20] [--theta0 5]

The slip transporter (``problems/transporter_slip.toml``) with the motor of ``tests/test_motor.py``
(``[motor] stall_torque = 200 N m``, ``no_load_speed = 32 rad/s`` at the wheel: 27.6 km/h rolling), against the
same vehicle with the box |tau_w| <= 200 N m alone. Per controller and speed (10 to 30 km/h in 2.5 km/h steps),
from a tilt of ``--theta0`` deg (default 5), 10 s: one run on a flat road, and the class-C roads of ``--seeds`` seeds (the map's cells:
``analysis.stability.run_task``). A speed is held when the flat run stays upright, and on class C when P(fall)
<= 5 % (the maps' threshold). Prints the falls per speed and the highest speed held below the first that is not
(every speed below it held too), with the Wilson interval of the class-C count there.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from segway_ocp import load_problem
from segway_ocp.analysis import stability_loop as sl
from segway_ocp.analysis.stability import SweepSpec, Task, run_task, wilson_interval
from segway_ocp.controllers import Run
from segway_ocp.loop import road_table
from segway_ocp.problem import Motor
from segway_ocp.road import Road

SPEEDS = tuple(10.0 + 2.5 * k for k in range(9))
MOTOR = Motor(stall_torque=200.0, no_load_speed=32.0)


def falls(problem, controller: str, v_kmh: float, seeds, theta0: float) -> tuple[bool, int]:
    """(the flat run fell, falls on class C over ``seeds``) at ``v_kmh`` [km/h], 10 s from ``theta0`` [deg]."""
    spec = SweepSpec(problem=problem, controller=controller, classes=("C",), speeds_kmh=(v_kmh,), seeds=seeds,
                     duration=10.0, theta0_deg=theta0, settle_s=3.0)
    rec = run_task(spec, Task("C", v_kmh, seeds))
    flat = road_table([Road.flat(spec.road_length)])
    loop = sl.loop_for(spec, flat.capacity, v_kmh / 3.6)
    b = loop.run(flat, [Run(speed=v_kmh / 3.6, theta0=math.radians(theta0))], duration=10.0)
    return bool(b.status[0].stopped_early), int(np.sum(rec["fell"]))


def highest(held: dict) -> str:
    """The highest speed of the grid held with every slower one held too ('<10' if none, '>=30' if all)."""
    best = None
    for v in SPEEDS:
        if not held[v]:
            break
        best = v
    return "<10" if best is None else (f">={best:g}" if best == SPEEDS[-1] else f"{best:g}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="lqr,nmpc")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--theta0", type=float, default=5.0)
    args = ap.parse_args()
    seeds = tuple(range(args.first_seed, args.first_seed + args.seeds))
    base = load_problem("transporter_slip")
    cases = {"box": base, "motor": base.replace(motor=MOTOR)}
    print(f"transporter_slip, {args.theta0:g} deg tilt, 10 s; class C seeds {seeds[0]}-{seeds[-1]}; motor "
          f"{MOTOR.stall_torque:g} N m stall, {MOTOR.no_load_speed:g} rad/s no-load")
    print("falls per speed [km/h] " + " ".join(f"{v:>6g}" for v in SPEEDS))
    for c in args.controllers.split(","):
        for label, p in cases.items():
            t0 = time.perf_counter()
            res = {v: falls(p, c, v, seeds, args.theta0) for v in SPEEDS}
            flat = {v: not res[v][0] for v in SPEEDS}
            rough = {v: res[v][1] <= 0.05 * len(seeds) for v in SPEEDS}
            print(f"  {c:<5} {label:<5} flat  " + " ".join(f"{int(res[v][0]):>6d}" for v in SPEEDS)
                  + f"   highest held {highest(flat)} km/h")
            first_bad = next((v for v in SPEEDS if not rough[v]), None)
            ci = "" if first_bad is None else (
                " (at {:g}: {}/{}, 95 % interval {:.0f}-{:.0f} %)".format(
                    first_bad, res[first_bad][1], len(seeds),
                    *(100 * np.array(wilson_interval(res[first_bad][1], len(seeds))))))
            print(f"  {c:<5} {label:<5} C     " + " ".join(f"{res[v][1]:>6d}" for v in SPEEDS)
                  + f"   highest held {highest(rough)} km/h{ci}   [{time.perf_counter() - t0:.0f} s]")


if __name__ == "__main__":
    main()
