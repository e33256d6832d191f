"""Figures the README quotes from stability maps' NetCDF files (``python -m segway_ocp.stability ...`` writes
them), so every pooled count, interval and breakdown comes from a command.

    python benchmarks/map_figures.py falls  FILE... --controller lqr --class F --speeds 10
    python benchmarks/map_figures.py riders FILE... --controller nmpc --class E --speeds 30,40 --param vehicle.m \\
        --split 85
    python benchmarks/map_figures.py flight FILE... --class G --speeds 5,20
    python benchmarks/map_figures.py rk4    FILE...
    python benchmarks/map_figures.py row    FILE... --controller nmpc --class F

``falls``: the falls of the cells (class, speeds) per file and pooled over the files, with 95 % Wilson intervals.
``riders``: of a perturbed map (``--perturb``), the falls of the runs whose drawn ``--param`` is below / at or
above ``--split``. ``flight``: the median and range of ``flight_fraction`` per controller, speed and file.
``rk4``: the largest ``slip_rk4_outside`` per controller, class and speed. ``row``: the falls at every speed of
one class per file and pooled over the files (95 % Wilson intervals), with the solver failures of the cells where
the map has them. A file without a ``controller`` dimension is the map of the one controller in its spec.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import xarray as xr

from segway_ocp.analysis.stability_stats import wilson_interval


def _maps(path: str) -> dict:
    ds = xr.load_dataset(path)
    if "controller" in ds.dims:
        return {str(c): ds.sel(controller=c) for c in ds["controller"].values}
    return {json.loads(ds.attrs["spec"])["controller"]: ds}


def _pct(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} = {100 * k / n:.0f} % ({100 * lo:.0f}-{100 * hi:.0f})"


def _cells(d, cls: str, speeds):
    return d["fell"].sel({"class": cls, "speed": list(speeds)}).values.astype(bool)


def falls(args) -> None:
    tot = [0, 0]
    for f in args.files:
        fell = _cells(_maps(f)[args.controller], args.cls, args.speeds)
        tot[0] += int(fell.sum())
        tot[1] += fell.size
        print(f"  {f}: {_pct(int(fell.sum()), fell.size)}")
    print(f"  pooled: {_pct(*tot)}")


def riders(args) -> None:
    for f in args.files:
        d = _maps(f)[args.controller]
        m = d[args.param].values
        fell = _cells(d, args.cls, args.speeds)  # (speeds, seeds)
        light, heavy = fell[:, m < args.split], fell[:, m >= args.split]
        print(f"  {f}: {args.param} < {args.split:g}: {int(light.sum())} of {light.size} fell; "
              f">= {args.split:g}: {int(heavy.sum())} of {heavy.size}")


def flight(args) -> None:
    for f in args.files:
        for c, d in _maps(f).items():
            for v in args.speeds:
                x = d["flight_fraction"].sel({"class": args.cls, "speed": v}).values
                print(f"  {f}: {c} {v:g} km/h: median {np.median(x):.2f} [{x.min():.2f}-{x.max():.2f}]")


def rk4(args) -> None:
    for f in args.files:
        for c, d in _maps(f).items():
            r = d["slip_rk4_outside"].max("seed")
            for cls in d["class"].values:
                row = " ".join(f"{v:g} km/h {100 * float(r.sel({'class': cls, 'speed': v})):.2f} %"
                               for v in d["speed"].values)
                print(f"  {f}: {c} {cls}: {row}")


def row(args) -> None:
    pooled = {}
    for f in args.files:
        d = _maps(f).get(args.controller)
        if d is None:
            print(f"  {f}: no {args.controller!r} in it")
            continue
        cells = []
        for v in d["speed"].values:
            fell = _cells(d, args.cls, [v])
            k, n = int(fell.sum()), fell.size
            pooled.setdefault(float(v), [0, 0])
            pooled[float(v)][0] += k
            pooled[float(v)][1] += n
            sf = ""
            if "solver_failures" in d:
                sf = f", {int(d['solver_failures'].sel({'class': args.cls, 'speed': v}).sum())} failed solves"
            cells.append(f"{v:g}: {k}/{n}{sf}")
        print(f"  {f}: {args.controller} {args.cls}: " + "; ".join(cells))
    print(f"  pooled {args.controller} {args.cls}: " + "; ".join(f"{v:g} km/h {_pct(*kn)}" for v, kn in pooled.items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("falls", "riders", "flight", "rk4", "row"))
    ap.add_argument("files", nargs="+")
    ap.add_argument("--controller", default="lqr")
    ap.add_argument("--class", dest="cls", default="F")
    ap.add_argument("--speeds", type=lambda t: [float(x) for x in t.split(",")], default=[10.0])
    ap.add_argument("--param", default="vehicle.m")
    ap.add_argument("--split", type=float, default=85.0)
    args = ap.parse_args()
    {"falls": falls, "riders": riders, "flight": flight, "rk4": rk4, "row": row}[args.what](args)


if __name__ == "__main__":
    main()
