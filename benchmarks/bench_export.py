"""C step time of the exported controllers beside the Python call's, in one run.

    PYTHONPATH=src python benchmarks/bench_export.py [--nmpc]

For each controller: the exported C step (``driver bench``: the step evaluated REPS times on each of the
recorded inputs, static work arrays) and the same CasADi Function called from Python on the same inputs,
through ``Function.__call__`` (DM conversions) and through ``_casadi.dense_call`` (buffers). The ratio is
Python / C: the cost of the call from Python. ``--nmpc`` adds the NMPC RTI step (JIT-compiled in Python with -O3
-march=native, the C with the Makefile's -O2; several minutes of gcc).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from segway_ocp._casadi import dense_call, rk4
from segway_ocp.controllers import start_state
from segway_ocp.export import ExportMeta, export_c, export_lqr, lqr_step_function, write_records
from segway_ocp.lqr import design_lqr
from segway_ocp.model import ode
from segway_ocp.problem import load_problem


def _c_ns(out: Path, records, reps: int) -> float:
    subprocess.run(["make", "-s", "-C", str(out)], check=True)
    write_records(out / "bench.bin", records)
    run = subprocess.run([str(out / "driver"), "bench", str(out / "bench.bin"), str(len(records)), str(reps)],
                         capture_output=True, text=True, check=True)
    return float(run.stdout.split()[1])


def _py_ns(call, records, reps: int) -> float:
    t0 = time.perf_counter()
    for rec in records:
        for _ in range(reps):
            call(*rec)
    return 1e9 * (time.perf_counter() - t0) / (len(records) * reps)


def _row(name, fn, out, records, reps_c, reps_py):
    c = _c_ns(out, records, reps_c)
    py = _py_ns(fn, records, reps_py)
    buf = _py_ns(dense_call(fn), records, reps_py)
    print(f"{name:<28} {c / 1e3:10.3f} {py / 1e3:12.3f} {buf / 1e3:14.3f} {py / c:10.1f} {buf / c:10.1f}")


def _nmpc_row(problem, tmp: Path) -> None:
    """The RTI step (N from the problem) in C beside the JIT-compiled Function the Python loop calls."""
    from segway_ocp.export import export_nmpc
    from segway_ocp.nmpc import build_nmpc
    from segway_ocp.road import Road

    v = 10 / 3.6
    nm = build_nmpc(problem, v, jit=True)
    road = Road.iso8608("C", 100.0, seed=1)
    out = export_nmpc(nm, tmp / "nmpc", road=road, speed=v)
    recs = []
    for k, th in enumerate(np.linspace(-0.1, 0.1, 5)):
        x = start_state(v, th)
        ref = np.array([0.0, v])
        pv = nm.preview(road, x[0], v)
        recs.append((x, ref, pv, np.asarray(nm.initial(x, ref, pv)).ravel(), np.zeros(2)))
    solve = getattr(nm.solve, "fn", nm.solve)  # the compiled Function behind a solve callable
    _row(f"NMPC RTI step (N = {nm.horizon})", solve, out, recs, 200, 50)


def main() -> int:
    problem = load_problem("transporter")
    rng = np.random.default_rng(0)
    states = [start_state(5.0, th) + rng.normal(0, 1e-3, 6) for th in rng.uniform(-0.2, 0.2, 20)]
    print(f"{'step':<28} {'C [us]':>10} {'Python [us]':>12} {'dense_call [us]':>14} {'Python/C':>10} "
          f"{'dense/C':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        step = lqr_step_function(problem, design_lqr(problem, 5.0))
        out = export_lqr(problem, 5.0, tmp / "lqr", 1e-3)
        _row("LQR u = clip(-K (x - x_ref))", step, out, [(0.01 * i, x) for i, x in enumerate(states)], 20000, 500)
        plant = rk4(ode(problem), 1e-3, 20, name="plant_rk4")
        out = export_c(plant, tmp / "rk4", meta=ExportMeta(dt=0.02, u_max=(1.0, 1.0), description="RK4"))
        recs = [(x, np.array([1.0, -2.0]), np.array([0.0, 0.0])) for x in states]
        _row("RK4 plant, 20 steps", plant, out, recs, 2000, 200)
        if "--nmpc" in sys.argv[1:]:
            _nmpc_row(problem, tmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())
