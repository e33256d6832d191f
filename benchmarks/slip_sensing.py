"""Why the filter loses the slip vehicle (README, "The vehicle that slips, sensed"): the estimate's RMS error per
state on LQR runs of ``transporter_slip``, for the ride-height sensors, the same with a 20-bit encoder, and the
same with every noise and bias zero.

    python benchmarks/slip_sensing.py [--problem transporter_slip] [--sensing SETS] [--road F] [--speed 20]
                                      [--seeds 2] [--duration 10] [--theta0 5] [--length L] [--no-fall]

The two variants (``encoder_20bit``, ``noise_free``) are written into a temporary folder from
``problems/sensors/ride_height.toml`` (only the lines named changed); ``--sensing`` takes them and any set
``--sensing`` of the jobs takes. Prints, per sensor set and seed, how the run ended, the RMS error of each state's
estimate [m, rad, m/s, rad/s] over the run, the filter's mean NIS and the share of samples in flight.

The rolling figures of ``tests/test_sensed_loop.py`` (ride height on class F at 20 km/h)::

    python benchmarks/slip_sensing.py --problem transporter --sensing default,ride_height --seeds 4 \
        --theta0-rad 0.05 --length 200 --no-fall

and its gyro-bias figures (a flat road at 15 km/h, seeds 0-5)::

    python benchmarks/slip_sensing.py --problem transporter --sensing default --road C --speed 15 --seeds 6 \
        --theta0 0 --length 120 --flat
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

from segway_ocp import Road, load_problem, registry
from segway_ocp.controllers import Run
from segway_ocp.loop import road_table
from segway_ocp.model import state_names
from segway_ocp.sample import build_loop
from segway_ocp.sensors import load_sensing, noise_stream, sensing_dir


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def variants(folder: Path) -> dict:
    """name -> sensor file: ride_height, with a 2^20-count encoder, and with no noise or bias anywhere."""
    base = (sensing_dir() / "ride_height.toml").read_text()
    enc = re.sub(r"(?m)^counts_per_rev = 4096", "counts_per_rev = 1048576", base)
    quiet = re.sub(r"(?m)^(noise_density|bias_sigma|bias_walk|noise|dropout) = [0-9.e-]+", r"\1 = 0.0", enc)
    out = {"ride_height": sensing_dir() / "ride_height.toml"}
    for name, text in (("encoder_20bit", enc), ("noise_free", quiet)):
        path = folder / f"{name}.toml"
        path.write_text(text.replace('name = "ride_height"', f'name = "{name}"'))
        out[name] = path
    return out


def main(argv=None) -> int:
    parser = _Parser(prog="slip_sensing.py", description=__doc__.splitlines()[0])
    parser.add_argument("--problem", default="transporter_slip", help="problem (default transporter_slip)")
    parser.add_argument("--sensing", default="ride_height,encoder_20bit,noise_free",
                        help="sensor sets, comma-separated (default ride_height,encoder_20bit,noise_free)")
    parser.add_argument("--theta0", type=float, default=5.0, help="start tilt [deg] (default 5)")
    parser.add_argument("--theta0-rad", type=float, default=None,
                        help="start tilt [rad], in place of --theta0 (the tests' 0.05 exactly)")
    parser.add_argument("--length", type=float, default=None, help="road length [m] (default the run's + 20 m)")
    parser.add_argument("--no-fall", action="store_true", help="run on past the fall angle")
    parser.add_argument("--flat", action="store_true", help="the road's heights times 0 (a flat road)")
    parser.add_argument("--road", default="F", help="ISO class (default F)")
    parser.add_argument("--speed", type=float, default=20.0, help="km/h (default 20)")
    parser.add_argument("--seeds", type=int, default=2, help="road and noise seeds 0..N-1 (default 2)")
    parser.add_argument("--duration", type=float, default=10.0, help="s (default 10)")
    args = parser.parse_args(argv)
    p = load_problem(args.problem)
    v = args.speed / 3.6
    length = v * args.duration + 20.0 if args.length is None else args.length
    tab = road_table([Road.iso8608(args.road, length, seed=k, problem=p) for k in range(args.seeds)])
    ctrl = registry.make("lqr", p, v)
    names = state_names(p)
    print(f"{p.name}, LQR, class {args.road}, {args.speed:g} km/h, {args.duration:g} s from "
          + (f"{args.theta0:g} deg" if args.theta0_rad is None else f"{args.theta0_rad:g} rad") + "; "
          f"RMS estimate error per state ({', '.join(names)}), NIS mean, flight share")
    with tempfile.TemporaryDirectory() as tmp:
        made = variants(Path(tmp))
        for name in args.sensing.split(","):
            loop = build_loop(p, ctrl, capacity=tab.capacity, sensing=load_sensing(made.get(name, name)),
                              fall=math.inf if args.no_fall else p.limits.fall_angle)
            th = math.radians(args.theta0) if args.theta0_rad is None else args.theta0_rad
            runs = [Run(speed=v, theta0=th, road=k, seed=k, scale=0.0 if args.flat else 1.0)
                    for k in range(args.seeds)]
            b = loop.run(tab, runs, duration=args.duration)
            for k in range(args.seeds):
                m = int(b.samples[k])
                e = b.outputs["x_hat"][k][:, :m] - b.x[k, :, :m]
                rms = np.sqrt(np.mean(e**2, axis=1))
                nis, flight = np.mean(b.outputs["nis"][k][0, :m]), np.mean(b.outputs["F_c"][k][0, :m] <= 0)
                bias = noise_stream(k, m * loop.n_steps, loop.plant_dt, loop.sensing)["gyro_bias"]
                b_err = abs(b.outputs["gyro_bias_hat"][k][0, m - 1] - bias[-1])
                print(f"  {name:<14} seed {k}: {b.status[k].name.lower():<9} " + " ".join(f"{r:8.4f}" for r in rms)
                      + f"   NIS {nis:7.2f}   flight {flight:.2f}   gyro bias {math.degrees(bias[0]):+.3f} deg/s, "
                        f"its estimate off by {math.degrees(b_err):.4f} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
