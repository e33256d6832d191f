"""The highest curb each controller survives, sensed, over several noise seeds (README, "What the controller
knows").

    python benchmarks/curb_noise.py [--sensing default] [--noise-seeds 0:10] [--controllers lqr,nmpc,nmpc-nopreview]
                                    [--out DIR]

Runs ``stability --problem transporter --road curb --controller C --sensing S --noise-seed k`` for every seed k
(each one search, written into ``DIR``; a rerun recomputes, the searches keep no checkpoints) and prints per
controller and speed the lowest, median and highest of the highest curb survived over the seeds [m].
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys

import numpy as np

from segway_ocp.cli import stability


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _seeds(text: str) -> range:
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected FIRST:STOP (stop excluded), e.g. 0:10") from None
    if not 0 <= a < b:
        raise argparse.ArgumentTypeError(f"{text!r}: expected 0 <= FIRST < STOP")
    return range(a, b)


def main(argv=None) -> int:
    parser = _Parser(prog="curb_noise.py", description=__doc__.splitlines()[0])
    parser.add_argument("--sensing", default="default", help="the sensor set (default: default)")
    parser.add_argument("--noise-seeds", type=_seeds, default=range(0, 10), help="FIRST:STOP (default 0:10)")
    parser.add_argument("--controllers", default="lqr,nmpc,nmpc-nopreview")
    parser.add_argument("--out", default="results/curb_noise")
    args = parser.parse_args(argv)
    limits: dict = {}
    for k in args.noise_seeds:
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = stability.main(["--problem", "transporter", "--road", "curb", "--controller", args.controllers,
                                   "--sensing", args.sensing, "--noise-seed", str(k), "--out", args.out, "--json"])
        if code != 0:
            return code
        rec = json.loads(buf.getvalue().strip().splitlines()[-1])
        for c, per_speed in rec["limits"].items():
            for v, entry in per_speed.items():
                limits.setdefault(c, {}).setdefault(v, []).append(entry["highest_survived_m"])
        print(f"noise seed {k} done", file=sys.stderr)
    seeds = list(args.noise_seeds)
    print(f"highest curb survived [m], transporter, sensing {args.sensing}, noise seeds {seeds[0]}-{seeds[-1]}: "
          "lowest / median / highest")
    for c, per_speed in limits.items():
        for v, hs in per_speed.items():
            h = np.array(hs)
            print(f"  {c:<16} {v:>4} km/h  {h.min():.3f} / {np.median(h):.3f} / {h.max():.3f}   "
                  + " ".join(f"{x:.3f}" for x in h))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
