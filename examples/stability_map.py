"""A small stability map: P(fall) of the transporter's LQR over road class x speed, a few seeds each.

    python examples/stability_map.py [OUT_DIR]

Writes OUT_DIR/stability_map.nc (NetCDF: per-run variables over class x speed x seed, per-cell statistics,
the critical speed per class; open it with ``xarray.open_dataset``) and OUT_DIR/stability_map.png.
"""

from __future__ import annotations

import sys
from pathlib import Path

import xarray as xr

from segway_ocp import load_problem
from segway_ocp.analysis.checkpoints import write_netcdf_atomic
from segway_ocp.analysis.stability import SweepSpec, run_sweep
from segway_ocp.plots.stability import plot_map


def main(out_dir="results/examples", quick: bool = False) -> dict:
    problem = load_problem("transporter")
    spec = SweepSpec(problem=problem, controller="lqr", classes=("C", "E") if quick else ("C", "D", "E", "F"),
                     speeds_kmh=(10.0, 30.0) if quick else (5.0, 10.0, 20.0, 30.0, 40.0),
                     seeds=(0, 1) if quick else tuple(range(8)), duration=2.0 if quick else 20.0,
                     settle_s=0.5 if quick else 3.0, dt=2e-3 if quick else 1e-3, jit=not quick)
    sweep = run_sweep(spec)  # in this process; pass client=segway_ocp.analysis.stability.local_client() for Dask
    ds = sweep.dataset
    print(ds["p_fall"].to_pandas())
    print("critical speed [km/h] per class:", dict(zip(ds["class"].values.tolist(),
                                                       ds["critical_speed_kmh"].values.tolist())))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    nc = out / "stability_map.nc"
    write_netcdf_atomic(ds, nc)
    png = plot_map(ds, out / "stability_map.png", title=f"transporter, LQR, {len(spec.seeds)} seeds per cell")
    with xr.open_dataset(nc) as back:  # what a notebook does
        print(f"wrote {nc} ({dict(back.sizes)}) and {png}")
    return {"dataset": ds, "netcdf": nc, "png": png, "wall_s": sweep.wall_s}


if __name__ == "__main__":
    main(*sys.argv[1:2])
