"""What the motor's envelope rows cost the NMPC's RTI step (README, "The wheel that slips, and the motor that runs
out"), side by side in one run.

    python benchmarks/motor_rows_step.py [--repeat 2]

The transporter from a 10 deg tilt at 25 km/h on class C (seed 0), 2 s, RTI, N = 40, JIT-compiled, through
``nmpc.run_nmpc``: once with the box alone and once with ``[motor] stall_torque = 200 N m, no_load_speed =
32 rad/s`` (the rows in the OCP; the plant holds the same envelope). Prints each whole-step median [ms] (the
compiled closed-loop sample, the plant's steps included), the ratio, and the share of samples whose tau_w sits on
the torque-speed line (the rows active). Best of --repeat runs; times are under whatever load there is.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from segway_ocp import Road, load_problem
from segway_ocp.controllers import start_state
from segway_ocp.nmpc import build_nmpc, run_nmpc
from segway_ocp.problem import Motor

MOTOR = Motor(stall_torque=200.0, no_load_speed=32.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    base = load_problem("transporter")
    v = 25 / 3.6
    road = Road.iso8608("C", 10 + 2 * v, seed=0, problem=base)
    med = {}
    for label, p in (("box", base), ("motor rows", base.replace(motor=MOTOR))):
        nm = build_nmpc(p, v, mode="rti", jit=True)
        best, res = math.inf, None
        for _ in range(args.repeat):
            res = run_nmpc(p, road, duration=2.0, speed=v, x0=start_state(v, math.radians(10.0)), nmpc=nm)
            best = min(best, float(res.stats["step_ms_median"]))
        med[label] = best
        on_line = ""
        if p.motor is not None:
            n = res.u.shape[1]
            wm = res.x[3, :n] / p.vehicle.r - res.x[5, :n]
            line = np.abs(res.u[1] + MOTOR.stall_torque / MOTOR.no_load_speed * wm - MOTOR.stall_torque) < 1e-6
            on_line = f", tau_w on the torque-speed line in {np.mean(line):.0%} of the samples"
        print(f"{label}: step median {best:.3f} ms, fell {res.fell}{on_line}")
    print(f"ratio motor rows / box: {med['motor rows'] / med['box']:.2f}")


if __name__ == "__main__":
    main()
