"""Why the filter loses the slip vehicle (README, "The vehicle that slips, sensed"): the estimate's RMS error per
state on LQR runs of ``transporter_slip``, for the ride-height sensors, the same with a 20-bit encoder, and the
same with every noise and bias zero.

    python benchmarks/slip_sensing.py [--road F] [--speed 20] [--seeds 2] [--duration 10]

The two variants are written into a temporary folder from ``problems/sensors/ride_height.toml`` (only the lines
named changed). Prints, per sensor set and seed, how the run ended and the RMS error of each state's estimate
[m, rad, m/s, rad/s] over the run.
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
from segway_ocp.sensors import load_sensing, sensing_dir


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
    parser.add_argument("--road", default="F", help="ISO class (default F)")
    parser.add_argument("--speed", type=float, default=20.0, help="km/h (default 20)")
    parser.add_argument("--seeds", type=int, default=2, help="road and noise seeds 0..N-1 (default 2)")
    parser.add_argument("--duration", type=float, default=10.0, help="s (default 10)")
    args = parser.parse_args(argv)
    p = load_problem("transporter_slip")
    v = args.speed / 3.6
    tab = road_table([Road.iso8608(args.road, v * args.duration + 20.0, seed=k, problem=p)
                      for k in range(args.seeds)])
    ctrl = registry.make("lqr", p, v)
    names = state_names(p)
    print(f"transporter_slip, LQR, class {args.road}, {args.speed:g} km/h, {args.duration:g} s from 5 deg; RMS "
          f"estimate error per state ({', '.join(names)})")
    with tempfile.TemporaryDirectory() as tmp:
        for name, path in variants(Path(tmp)).items():
            loop = build_loop(p, ctrl, capacity=tab.capacity, sensing=load_sensing(path),
                              fall=p.limits.fall_angle)
            b = loop.run(tab, [Run(speed=v, theta0=math.radians(5.0), road=k, seed=k) for k in range(args.seeds)],
                         duration=args.duration)
            for k in range(args.seeds):
                m = int(b.samples[k])
                e = b.outputs["x_hat"][k][:, :m] - b.x[k, :, :m]
                rms = np.sqrt(np.mean(e**2, axis=1))
                print(f"  {name:<14} seed {k}: {b.status[k].name.lower():<9} " + " ".join(f"{r:8.4f}" for r in rms))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
