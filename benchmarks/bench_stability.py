"""Benchmark of the stability sweep's simulation paths and of Dask's overhead, in one run.

    python benchmarks/bench_stability.py            # about 2-4 minutes on 2 cores
    python benchmarks/bench_stability.py --full     # also the default LQR map (8 x 8 x 20 x 20 s) in-process

Figures (closed-loop simulated seconds per wall second, transporter, LQR, class D road,
20 km/h, 5 deg initial tilt, RK4 at 1 ms, switching contact):

1. batched: ``simulate.simulate_batch``, all seeds of a cell in one compiled CasADi map (compile reported apart);
2. loop: ``simulate.simulate`` once per run in a Python loop (each run's road is a new profile, so each call
   compiles its own loop: reported with and without that compile);
3. solve_ivp: scipy's RK45 on the same CasADi ``ode`` (called per right-hand side), the road read with numpy,
   the same feedback evaluated continuously (no zero-order hold), rtol 1e-6, atol 1e-8;
4. Dask overhead: the same small sweep in-process and on a LocalCluster of 1 and 2 worker processes (one thread
   each; every batch's map runs on threads), cold (cluster start-up and the workers' compiles included) and
   warm (a second sweep on the running cluster); wall time and CPU time of all processes (client, scheduler,
   workers and their gcc children).

The machine may be shared: the load average before and after is printed with the figures.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import shutil
import sys
import tempfile
import time

import numpy as np


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _controller(problem, speed):
    from segway_ocp.controllers import linear_feedback
    from segway_ocp.lqr import design_lqr

    return linear_feedback(design_lqr(problem, speed).K, speed, name="LQR"), "lqr"


def bench_paths(n_runs: int, duration: float, n_loop: int, ivp_duration: float) -> dict:
    from scipy.integrate import solve_ivp

    from segway_ocp import load_problem, ode
    from segway_ocp import simulate as sim
    from segway_ocp.analysis import stability as st
    from segway_ocp.controllers import batch_runs
    from segway_ocp.road import Road

    p = load_problem("transporter")
    v = 20.0 / 3.6
    ctrl, name = _controller(p, v)
    spec = st.SweepSpec(problem=p, controller=name, classes=("D",), speeds_kmh=(20.0,),
                        seeds=tuple(range(n_runs)), duration=duration, settle_s=min(3.0, duration - 1.0))
    roads, a = st.sweep_roads(spec, "D")
    runs = batch_runs([v] * n_runs, theta0=math.radians(spec.theta0_deg), controllers=[ctrl] * n_runs,
                      road=list(range(n_runs)), scale=a)
    out = {"controller": name, "runs": n_runs, "duration_s": duration}

    # 1. batched (first call compiles; the second is timed)
    t0 = time.perf_counter()
    res = sim.simulate_batch(p, roads, duration=duration, runs=runs, controller=ctrl)
    out["batched_first_call_s"] = time.perf_counter() - t0
    out["batched_compile_s"] = res[0].stats["build_s"]
    t0 = time.perf_counter()
    res = sim.simulate_batch(p, roads, duration=duration, runs=runs, controller=ctrl)
    wall = time.perf_counter() - t0
    out["batched_sim_s_per_s"] = n_runs * duration / wall
    out["batched_fell"] = int(sum(r.fell for r in res))
    t0 = time.perf_counter()
    [st.run_record(spec, r) for r in res]
    out["records_s_per_run"] = (time.perf_counter() - t0) / n_runs

    # 2. plain loop over runs with simulate()
    walls, builds, gap = [], [], 0.0
    for j in range(n_loop):
        scaled = Road(s=roads[j].s, heights=a * roads[j].heights, slopes=a * roads[j].slopes)
        t0 = time.perf_counter()
        r = sim.simulate(p, scaled, duration=duration, speed=v, controller=ctrl, x0=runs[j].x0)
        walls.append(time.perf_counter() - t0)
        builds.append(r.stats.get("build_s", 0.0))
        n = min(r.x.shape[1], res[j].x.shape[1])
        gap = max(gap, float(np.max(np.abs(np.degrees(r.x[2, :n] - res[j].x[2, :n])))))
    out["loop_runs"] = n_loop
    out["loop_sim_s_per_s"] = n_loop * duration / sum(walls)
    out["loop_sim_s_per_s_without_compile"] = n_loop * duration / (sum(walls) - sum(builds))
    # the batch scales the road inside the compiled loop, the loop's road is scaled beforehand: equal to rounding
    out["loop_max_theta_gap_deg"] = gap

    # 3. scipy solve_ivp on the same model
    f = ode(p)
    lim = p.limits.u_max
    K = np.reshape(ctrl.c[:12], (2, 6), order="F")
    rd = Road(s=roads[0].s, heights=a * roads[0].heights, slopes=a * roads[0].slopes)

    def rhs(t, x):
        xref = np.array([v * t, 0, 0, v, 0, 0])
        u = np.clip(-K @ (x - xref), -lim, lim)
        return np.asarray(f(x, u, np.array([rd.height(x[0]), rd.slope(x[0])]))).ravel()

    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, ivp_duration), runs[0].x0, method="RK45", rtol=1e-6, atol=1e-8)
    wall = time.perf_counter() - t0
    out["ivp_duration_s"] = ivp_duration
    out["ivp_sim_s_per_s"] = ivp_duration / wall
    out["ivp_rhs_evaluations"] = int(sol.nfev)
    out["ivp_success"] = bool(sol.success)
    return out


def _cpu() -> float:
    """CPU seconds of this process and its finished children (gcc of the JIT compiles) [s]."""
    return sum(os.times()[:4])


def bench_dask(n_seeds: int, duration: float) -> dict:
    """The same sweep in-process and on LocalClusters: wall time and CPU time (all processes) of each.

    CPU time is the fairer figure on a shared machine: other jobs stretch the wall time, not the work done.
    """
    from segway_ocp import load_problem
    from segway_ocp import simulate as sim
    from segway_ocp.analysis import stability as st

    p = load_problem("transporter")
    name = "lqr"
    spec = st.SweepSpec(problem=p, controller=name, classes=("A", "D", "G", "H"),
                        speeds_kmh=(10.0, 20.0, 30.0, 40.0), seeds=tuple(range(n_seeds)), duration=duration,
                        settle_s=min(3.0, duration - 1.0))
    out = {"cells": len(spec.classes) * len(spec.speeds_kmh), "seeds": n_seeds, "duration_s": duration}
    sim._CHUNKS.clear()  # cold: this process compiles the batch loop again, as a worker must
    st._ROADS.clear()  # and builds the road bank again
    for kind in ("cold", "warm"):
        c0, t0 = _cpu(), time.perf_counter()
        ref = st.run_sweep(spec)
        out[f"inprocess_{kind}_s"] = time.perf_counter() - t0
        out[f"inprocess_{kind}_cpu_s"] = _cpu() - c0
    for workers in (1, 2):
        c0, t0 = _cpu(), time.perf_counter()
        client = st.local_client(workers)
        try:
            for kind in ("cold", "warm"):
                if kind == "warm":
                    c0, t0 = _cpu(), time.perf_counter()
                w0 = sum(client.run(_cpu).values())
                res = st.run_sweep(spec, client=client)
                out[f"dask{workers}_{kind}_s"] = time.perf_counter() - t0
                out[f"dask{workers}_{kind}_cpu_s"] = _cpu() - c0 + sum(client.run(_cpu).values()) - w0
                out[f"dask{workers}_{kind}_identical"] = bool(res.dataset.identical(ref.dataset))
        finally:
            client.close()
            client.cluster.close()
        for kind in ("cold", "warm"):
            for what in ("s", "cpu_s"):
                out[f"dask{workers}_{kind}_{what}_overhead"] = (out[f"dask{workers}_{kind}_{what}"]
                                                                 / out[f"inprocess_{kind}_{what}"] - 1.0)
    return out


def bench_full() -> dict:
    """The default map through the CLI path (in-process), timed end to end (checkpoints in a temp folder)."""
    from segway_ocp.cli.stability import main as stability_main

    folder = tempfile.mkdtemp(prefix="bench_stability_")
    try:
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            code = stability_main(["--out", folder, "--json"])
        wall = time.perf_counter() - t0
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return {"exit": code, "wall_s": wall, "runs": 8 * 8 * 20, "sim_s_per_s": 8 * 8 * 20 * 20.0 / wall}


def scaling(dk: dict) -> dict:
    """Ratios of the Dask sweep: wall(1 worker) / wall(2 workers) cold and warm, and a per-cell model
    T(N) = start-up + cells x per-cell / N fitted on the single worker (start-up = cold - warm: the worker's
    start and its compiles, once per worker), extrapolated to the default map (64 cells of 20 seeds x 20 s)."""
    cells = dk["cells"]
    per_cell = dk["dask1_warm_s"] / cells
    startup = max(dk["dask1_cold_s"] - dk["dask1_warm_s"], 0.0)
    scale = (20 * 20.0) / (dk["seeds"] * dk["duration_s"])  # a default cell's closed-loop time over this one's
    model = {n: startup + 64 * per_cell * scale / n for n in (1, 2, 8, 32, 128)}
    return {"speedup_2_over_1_cold": dk["dask1_cold_s"] / dk["dask2_cold_s"],
            "speedup_2_over_1_warm": dk["dask1_warm_s"] / dk["dask2_warm_s"],
            "per_cell_s": per_cell, "startup_s": startup,
            "predicted_2_workers_s": startup + cells * per_cell / 2, "default_map_s": model}


def _print_scaling(dk: dict) -> None:
    sc = scaling(dk)
    print(f"  1 -> 2 workers: wall falls by {sc['speedup_2_over_1_cold']:.2f}x cold, "
          f"{sc['speedup_2_over_1_warm']:.2f}x warm (ideal 2); model start-up {sc['startup_s']:.1f} s + "
          f"{sc['per_cell_s']:.2f} s per cell per worker predicts {sc['predicted_2_workers_s']:.1f} s on 2 "
          f"(measured {dk['dask2_cold_s']:.1f} s cold)")
    print("  extrapolated, the default LQR map (64 cells x 20 seeds x 20 s) on N such workers: " + ", ".join(
        f"N={n}: {t:.0f} s" for n, t in sc["default_map_s"].items()) + " (per-cell cost times cells / N, "
        "plus each worker's start-up and compiles once; no scheduler limits modelled)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="runs in the batched figure (default 20)")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated time per run [s] (default 20)")
    parser.add_argument("--loop-runs", type=int, default=3, help="runs in the plain loop (default 3)")
    parser.add_argument("--ivp-duration", type=float, default=1.0, help="solve_ivp simulated time [s] (default 1)")
    parser.add_argument("--dask-seeds", type=int, default=20, help="seeds of the Dask sweep (default 20)")
    parser.add_argument("--dask-duration", type=float, default=5.0, help="run length of the Dask sweep [s]")
    parser.add_argument("--full", action="store_true", help="also time the default 8 x 8 x 20 x 20 s LQR map")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON line")
    args = parser.parse_args(argv)
    rec = {"cores": len(os.sched_getaffinity(0)), "load_before": _load()}
    rec["paths"] = bench_paths(args.runs, args.duration, args.loop_runs, args.ivp_duration)
    rec["dask"] = bench_dask(args.dask_seeds, args.dask_duration)
    rec["scaling"] = scaling(rec["dask"])
    if args.full:
        rec["full_map"] = bench_full()
    rec["load_after"] = _load()
    if args.json:
        print(json.dumps(rec))
        return 0
    pth, dk = rec["paths"], rec["dask"]
    print(f"stability benchmark: {rec['cores']} cores, load average before {rec['load_before']}, "
          f"after {rec['load_after']}")
    print(f"closed loop ({pth['controller']}, transporter, class D, 20 km/h, RK4 1 ms), simulated s per wall s:")
    print(f"  batched map ({pth['runs']} runs x {pth['duration_s']:g} s)    {pth['batched_sim_s_per_s']:10.1f}"
          f"   (compile {pth['batched_compile_s']:.1f} s once; records {1e3 * pth['records_s_per_run']:.1f} ms/run)")
    print(f"  Python loop of simulate() ({pth['loop_runs']} runs)     {pth['loop_sim_s_per_s']:10.1f}"
          f"   ({pth['loop_sim_s_per_s_without_compile']:.1f} without the per-road compile; "
          f"max |theta| gap to batched {pth['loop_max_theta_gap_deg']:.1e} deg)")
    print(f"  scipy solve_ivp RK45 ({pth['ivp_duration_s']:g} s)            {pth['ivp_sim_s_per_s']:10.3f}"
          f"   ({pth['ivp_rhs_evaluations']} right-hand sides)")
    print(f"  batched / loop = {pth['batched_sim_s_per_s'] / pth['loop_sim_s_per_s']:.1f}x, "
          f"batched / solve_ivp = {pth['batched_sim_s_per_s'] / pth['ivp_sim_s_per_s']:.0f}x")
    print(f"Dask overhead, sweep of {dk['cells']} cells x {dk['seeds']} seeds x {dk['duration_s']:g} s:")
    print("  (wall time; CPU time of all processes in brackets, the fairer figure on a shared machine)")
    print(f"  in-process          cold {dk['inprocess_cold_s']:6.1f} s [{dk['inprocess_cold_cpu_s']:6.1f} s]"
          f"   warm {dk['inprocess_warm_s']:6.1f} s [{dk['inprocess_warm_cpu_s']:6.1f} s]")
    for w in (1, 2):
        row = []
        for kind in ("cold", "warm"):
            row.append(f"{kind} {dk[f'dask{w}_{kind}_s']:6.1f} s ({100 * dk[f'dask{w}_{kind}_s_overhead']:+.0f} %) "
                       f"[{dk[f'dask{w}_{kind}_cpu_s']:6.1f} s ({100 * dk[f'dask{w}_{kind}_cpu_s_overhead']:+.0f} %)]")
        same = dk[f"dask{w}_cold_identical"] and dk[f"dask{w}_warm_identical"]
        print(f"  LocalCluster {w} wkr  " + "   ".join(row) + f"   identical: {same}")
    _print_scaling(dk)
    if "full_map" in rec:
        fm = rec["full_map"]
        print(f"default map (8 classes x 8 speeds x 20 seeds x 20 s, in-process, CLI end to end): "
              f"{fm['wall_s']:.1f} s ({fm['sim_s_per_s']:.0f} simulated s per s; goal <= 60 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
