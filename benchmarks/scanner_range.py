"""The scanner's range at which the NMPC's preview stops paying, on class F (README, "What the controller knows").

    python benchmarks/scanner_range.py [--ranges 0.5,1,2,3,6] [--first-seed 0] [--seeds 20] [--out DIR]

Writes one sensor file per range (``problems/sensors/ride_height.toml`` with ``[scanner] range`` replaced) into
``DIR/sensors``, runs ``stability --problem transporter --controller nmpc --classes F --speeds 10,20,30,40
--sensing <the files>`` into ``DIR`` (resumable: the same command again reads its checkpoints) and prints the
falls per range and speed with their Wilson 95 % intervals.
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import io
import math
import re
import sys
from pathlib import Path

import xarray as xr

from segway_ocp.analysis.stability_stats import wilson_interval
from segway_ocp.cli import stability
from segway_ocp.sensors import sensing_dir


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _ranges(text: str) -> list[float]:
    try:
        out = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--ranges {text!r}: expected comma-separated distances [m]") from None
    if not out or any(not (math.isfinite(r) and 0 < r <= 100) for r in out):
        raise argparse.ArgumentTypeError(f"--ranges {text!r}: expected distances in (0, 100] m")
    return out


def sensor_files(ranges, folder: Path) -> list[Path]:
    """``ride_height.toml`` with its scanner's range set to each of ``ranges`` [m], written into ``folder``."""
    base = (sensing_dir() / "ride_height.toml").read_text()
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for r in ranges:
        tag = f"{r:g}".replace(".", "p")
        text = re.sub(r"(?m)^(\[scanner\]\n)range = [0-9.]+", rf"\g<1>range = {r!r}", base)
        text = text.replace('name = "ride_height"', f'name = "ride_height_range{tag}"')
        path = folder / f"ride_height_range{tag}.toml"
        path.write_text(text)
        files.append(path)
    return files


def main(argv=None) -> int:
    parser = _Parser(prog="scanner_range.py", description=__doc__.splitlines()[0])
    parser.add_argument("--ranges", type=_ranges, default=[0.5, 1.0, 2.0, 3.0, 6.0])
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", default="results/scanner_range")
    args = parser.parse_args(argv)
    out = Path(args.out)
    files = sensor_files(args.ranges, out / "sensors")
    with contextlib.redirect_stdout(io.StringIO()):  # its JSON record is in the output folder
        code = stability.main(["--problem", "transporter", "--controller", "nmpc", "--classes", "F", "--speeds",
                               "10,20,30,40", "--seeds", str(args.seeds), "--first-seed", str(args.first_seed),
                               "--sensing", ",".join(str(f) for f in files), "--out", str(out), "--json"])
    if code != 0:
        return code
    last = args.first_seed + args.seeds - 1
    stem = f"seeds-{args.first_seed}-{last}"
    nc = max((f for f in glob.glob(str(out / "*.nc")) if stem + "_" in f), key=lambda f: Path(f).stat().st_mtime)
    ds = xr.open_dataset(nc)
    if "sensing" not in ds.dims:  # one range: a map of one sensor set
        ds = ds.expand_dims(sensing=[str(files[0])])
    print(f"falls of {args.seeds} (seeds from {args.first_seed}), NMPC, ride-height sensors, class F")
    print("range [m]  " + "".join(f"{int(v):>18} km/h" for v in ds["speed"].values))
    for r, f in zip(args.ranges, files):
        fell = ds["fell"].sel(sensing=str(f), **{"class": "F"}).sum("seed").values.astype(int)
        cells = []
        for k in fell:
            lo, hi = wilson_interval(int(k), args.seeds)
            cells.append(f"{k:>3}/{args.seeds} ({100 * lo:.0f}-{100 * hi:.0f} %)")
        print(f"{r:<10g} " + "".join(f"{c:>23}" for c in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
