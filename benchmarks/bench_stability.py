"""Benchmark of the stability sweep per controller (its cell, the loop alone, with records) and of Dask.

    python benchmarks/bench_stability.py                  # about 3-5 minutes on 2 cores (LQR Dask sweep)
    python benchmarks/bench_stability.py --dask-controller nmpc   # the Dask sweep with the NMPC
    python benchmarks/bench_stability.py --full lqr,nmpc  # also time the default 8 x 8 x 20 x 20 s maps (CLI)

Figures (closed-loop simulated seconds per wall second, transporter, one cell: class D, 20 km/h, 5 deg initial
tilt, plant RK4 at 1 ms, switching contact), records included (fall, pitch, torques, saturation, flight,
DLC, ISO 2631-1 comfort):

1. per controller, side by side in one run: the sweep's cell (``analysis.stability.run_task``: all seeds as one
   batch through the one closed-loop sample, ``sample.Loop.run``; the first call, the compile or disk load,
   reported apart); the records alone (``stability_loop.batch_records``: the loop and the batched records); the
   loop alone as the map runs it (``stability_loop.loop_for``: with the NMPC, the plant at every RK4 step
   recorded inside its samples, ``record_steps``) and without the per-step plant records; and the per-run path
   that exists beside it: LQR ``simulate.simulate_batch`` then ``run_records.run_record`` per run, NMPC
   ``nmpc.run_nmpc`` per run (``Loop.run_each``: one compiled sample call per sample from Python, no records).
   Goals marked (LQR >= 10,000, NMPC >= 200 s/s, issue 12). A batch runs whole chunks (the NMPC's: 100
   samples, 2 s at 20 ms; a law's: 1000 samples, 1 s at 1 ms): a --duration that is not a multiple of that
   understates the batch rates against ``Loop.run_each``;
2. the default map (8 classes x 8 speeds x 20 seeds x 20 s) per controller, extrapolated from the measured cell
   (every cell assumed to cost what this one does; plus one compile per controller), and with
   ``--full`` timed end to end through the CLI;
3. Dask: the same small sweep in-process and on a LocalCluster of 1 and 2 worker processes, cold (an empty disk
   cache, ``SEGWAY_OCP_CACHE`` set to a fresh folder, and fresh in-memory caches: every compile included, the
   workers' start) and warm (a second sweep on the running cluster), side by side, the cluster's start-up
   (``local_client``) timed apart and also added; the goal (2 workers <= 10 % slower than in-process, cold)
   marked. The client compiles once before submitting
   (``stability.prepare_loops``); the workers load the libraries.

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

GOALS = {"lqr": 10_000.0, "nmpc": 200.0}  #: simulated s per wall s (issue 12)
MAP_RUNS, MAP_DURATION = 8 * 8 * 20, 20.0


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _mark(value: float, goal: float, higher: bool = True) -> str:
    ok = value >= goal if higher else value <= goal
    return "met" if ok else "NOT met"


def _forget() -> None:
    """Empty the in-memory caches of compiled code, roads and designs (a cold start in this process)."""
    import segway_ocp

    segway_ocp.clear_caches()


@contextlib.contextmanager
def _cold_cache():
    """A fresh, empty disk cache (``SEGWAY_OCP_CACHE``) and empty in-memory caches for the block."""
    old = os.environ.get("SEGWAY_OCP_CACHE")
    folder = tempfile.mkdtemp(prefix="bench_stability_cache_")
    os.environ["SEGWAY_OCP_CACHE"] = folder
    _forget()
    try:
        yield folder
    finally:
        if old is None:
            os.environ.pop("SEGWAY_OCP_CACHE", None)
        else:
            os.environ["SEGWAY_OCP_CACHE"] = old
        shutil.rmtree(folder, ignore_errors=True)


def _spec(controller: str, seeds: int, duration: float, **kw):
    from segway_ocp import load_problem
    from segway_ocp.analysis import stability as st

    return st.SweepSpec(problem=load_problem("transporter"), controller=controller, classes=kw.get("classes", ("D",)),
                        speeds_kmh=kw.get("speeds", (20.0,)), seeds=tuple(range(seeds)), duration=duration,
                        settle_s=min(3.0, duration - 1.0))


def _best(fn, repeat: int) -> float:
    """The best wall time of ``repeat`` calls of ``fn`` [s]."""
    walls = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
    return min(walls)


def bench_cell(controller: str, seeds: int, duration: float, repeat: int) -> dict:
    """The sweep's cell: first call (compile or disk load), then the best of ``repeat`` of the cell, the records
    alone, the loop alone as the map runs it and without the per-step plant records."""
    from segway_ocp import registry
    from segway_ocp.analysis import stability as st
    from segway_ocp.analysis import stability_loop as sl

    spec = _spec(controller, seeds, duration)
    task = st.Task("D", 20.0, spec.seeds)
    v = 20.0 / 3.6
    t0 = time.perf_counter()
    rec = st.run_task(spec, task)
    first = time.perf_counter() - t0
    tab, where = st.sweep_table(spec, ("D",))
    runs = st._task_runs(spec, task, where)
    loop = sl.loop_for(spec, tab.capacity, v)
    bare = registry.loop(controller, spec.problem, v, capacity=tab.capacity, plant_dt=spec.dt, jit=spec.jit,
                         record_steps=False)
    sim = seeds * duration
    out = {"first_call_s": first, "build_s": loop.build_s, "fell": int(rec["fell"].sum()),
           "comfort_computed": int((rec["comfort_status"] == 0).sum()),
           "sim_s_per_s": sim / _best(lambda: st.run_task(spec, task), repeat),
           "records_sim_s_per_s": sim / _best(lambda: sl.batch_records(spec, loop, tab, runs, duration), repeat)}
    walls = [loop.run(tab, runs, duration=duration).wall_s for _ in range(repeat)]
    out["loop_only_sim_s_per_s"] = sim / min(walls)
    if bare is loop or bare.sample is loop.sample:
        out["bare_loop_sim_s_per_s"] = out["loop_only_sim_s_per_s"]  # one plant step per sample: the same loop
        out["bare_is_same"] = True
    else:
        bare.run(tab, runs[:1], duration=min(duration, 1.0))  # warm
        out["bare_loop_sim_s_per_s"] = sim / min(bare.run(tab, runs, duration=duration).wall_s
                                                 for _ in range(repeat))
        out["bare_is_same"] = False
        out["bare_build_s"] = bare.build_s
    return out


def bench_per_run_lqr(seeds: int, duration: float, repeat: int) -> dict:
    """The per-run path of a law: ``simulate_batch`` over the cell's roads (SimResults), ``run_record`` per run."""
    from segway_ocp import registry
    from segway_ocp import simulate as sim
    from segway_ocp.analysis import stability as st
    from segway_ocp.controllers import batch_runs

    spec = _spec("lqr", seeds, duration)
    roads, a = st.sweep_roads(spec, "D")
    v = 20.0 / 3.6
    ctrl = registry.make("lqr", spec.problem, v)
    runs = batch_runs([v] * seeds, theta0=math.radians(spec.theta0_deg), road=list(range(seeds)), scale=a)

    def once():
        res = sim.simulate_batch(spec.problem, roads, duration=duration, runs=runs, controller=ctrl)
        return [st.run_record(spec, r) for r in res]

    t0 = time.perf_counter()
    once()
    first = time.perf_counter() - t0
    return {"first_call_s": first, "sim_s_per_s": seeds * duration / _best(once, repeat),
            "path": "simulate_batch + run_record per run"}


def bench_per_run_nmpc(controller: str, runs: int, duration: float) -> dict:
    """The per-run path of the NMPC: ``Loop.run_each`` per run on the map's loop (what ``run_nmpc`` does: one
    compiled sample call per sample from Python, each timed; no records)."""
    from segway_ocp.analysis import stability as st
    from segway_ocp.analysis import stability_loop as sl

    spec = _spec(controller, runs, duration)
    task = st.Task("D", 20.0, spec.seeds)
    tab, where = st.sweep_table(spec, ("D",))
    loop = sl.loop_for(spec, tab.capacity, 20.0 / 3.6)
    todo = st._task_runs(spec, task, where)
    loop.run_each(tab, todo[0], duration=min(duration, 0.5))  # warm
    t0 = time.perf_counter()
    sims = sum(loop.run_each(tab, r, duration=duration).simulated_s for r in todo)
    return {"runs": runs, "sim_s_per_s": sims / (time.perf_counter() - t0), "path": "Loop.run_each per run"}


def extrapolate(rate: float, compile_s: float, compiles: int) -> float:
    """Wall time [s] of the default map at ``rate`` simulated s per s, plus ``compiles`` compiles."""
    return MAP_RUNS * MAP_DURATION / rate + compiles * compile_s


def bench_full(controller: str) -> dict:
    """The default map of one controller through the CLI (in-process), end to end, checkpoints in a temp folder."""
    from segway_ocp.cli.stability import main as stability_main

    folder = tempfile.mkdtemp(prefix="bench_stability_")
    try:
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            code = stability_main(["--controller", controller, "--out", folder, "--json"])
        wall = time.perf_counter() - t0
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return {"exit": code, "wall_s": wall, "sim_s_per_s": MAP_RUNS * MAP_DURATION / wall}


def _cpu() -> float:
    """CPU seconds of this process and its finished children (gcc) [s]."""
    return sum(os.times()[:4])


def bench_dask(controller: str, n_seeds: int, duration: float) -> dict:
    """The same sweep in-process and on LocalClusters of 1 and 2 workers, cold (empty caches) and warm."""
    from segway_ocp.analysis import stability as st

    speeds = (10.0, 20.0, 30.0, 40.0) if controller in ("lqr", "pd") else (10.0, 20.0)
    spec = _spec(controller, n_seeds, duration, classes=("A", "D", "G", "H"), speeds=speeds)
    out = {"controller": controller, "cells": len(spec.classes) * len(speeds), "seeds": n_seeds,
           "duration_s": duration}
    with _cold_cache():
        for kind in ("cold", "warm"):
            c0, t0 = _cpu(), time.perf_counter()
            ref = st.run_sweep(spec)
            out[f"inprocess_{kind}_s"], out[f"inprocess_{kind}_cpu_s"] = time.perf_counter() - t0, _cpu() - c0
    for workers in (1, 2):
        with _cold_cache():  # the workers inherit the fresh SEGWAY_OCP_CACHE
            t_start = time.perf_counter()
            client = st.local_client(workers)
            out[f"dask{workers}_startup_s"] = time.perf_counter() - t_start
            try:
                for kind in ("cold", "warm"):
                    c0, t0 = _cpu(), time.perf_counter()
                    w0 = sum(client.run(_cpu).values())
                    res = st.run_sweep(spec, client=client)
                    out[f"dask{workers}_{kind}_s"] = time.perf_counter() - t0
                    out[f"dask{workers}_{kind}_cpu_s"] = _cpu() - c0 + sum(client.run(_cpu).values()) - w0
                    out[f"dask{workers}_{kind}_identical"] = bool(res.dataset.identical(ref.dataset))
            finally:
                client.close()
                client.cluster.close()
        out[f"dask{workers}_cold_with_startup_s"] = out[f"dask{workers}_cold_s"] + out[f"dask{workers}_startup_s"]
        out[f"dask{workers}_cold_with_startup_s_overhead"] = (out[f"dask{workers}_cold_with_startup_s"]
                                                              / out["inprocess_cold_s"] - 1.0)
        for kind in ("cold", "warm"):
            for what in ("s", "cpu_s"):
                out[f"dask{workers}_{kind}_{what}_overhead"] = (out[f"dask{workers}_{kind}_{what}"]
                                                                 / out[f"inprocess_{kind}_{what}"] - 1.0)
    return out


def _print(rec: dict) -> None:
    print(f"stability benchmark: {rec['cores']} cores, load average before {rec['load_before']}, "
          f"after {rec['load_after']}")
    print("1. the sweep's cell (transporter, class D, 20 km/h, RK4 1 ms, records included), simulated s per "
          "wall s, best of the repeats:")
    for c, row in rec["paths"].items():
        new, old = row["new"], row["old"]
        goal = GOALS["lqr" if c in ("lqr", "pd") else "nmpc"]
        cell = new["sim_s_per_s"]
        bare = ("the same loop" if new["bare_is_same"] else
                f"{new['bare_loop_sim_s_per_s']:9.1f} = x{new['bare_loop_sim_s_per_s'] / cell:.2f}")
        print(f"  {c:15s} cell (run_task) {cell:9.1f}   goal >= {goal:,.0f}: {_mark(cell, goal)}   first call "
              f"{new['first_call_s']:.1f} s")
        print(f"  {'':15s} records (batch_records) {new['records_sim_s_per_s']:9.1f} = "
              f"x{new['records_sim_s_per_s'] / cell:.2f};  loop alone {new['loop_only_sim_s_per_s']:9.1f} = "
              f"x{new['loop_only_sim_s_per_s'] / cell:.2f};  loop without step records {bare}")
        print(f"  {'':15s} {old['path']} {old['sim_s_per_s']:9.1f} = x{old['sim_s_per_s'] / cell:.3f} of the cell")
        print(f"  {'':15s} {row['runs']} runs x {row['duration_s']:g} s: {new['fell']} fell, comfort computed for "
              f"{new['comfort_computed']}")
    print("2. the default map (8 classes x 8 speeds x 20 seeds x 20 s):")
    for c, m in rec["maps"].items():
        goal = 60.0 if c in ("lqr", "pd") else 180.0
        txt = (f"  {c:15s} EXTRAPOLATED from the cell above: {m['extrapolated_s']:.0f} s "
               f"(+ {m['compiles']} compile(s) of {m['compile_s']:.1f} s each if cold)")
        if c not in ("lqr", "pd"):
            txt += f"; goal <= 180 s: {_mark(m['extrapolated_s'], goal, higher=False)}"
        print(txt)
    for c, m in rec.get("full_maps", {}).items():
        print(f"  {c:15s} MEASURED end to end (CLI, in-process): {m['wall_s']:.1f} s ({m['sim_s_per_s']:.0f} "
              f"simulated s per s), exit {m['exit']}")
    dk = rec.get("dask")
    if not dk:
        return
    print(f"3. Dask, {dk['controller']} sweep of {dk['cells']} cells x {dk['seeds']} seeds x {dk['duration_s']:g} s "
          "(wall time; CPU time of all processes in brackets):")
    print(f"  in-process          cold {dk['inprocess_cold_s']:6.1f} s [{dk['inprocess_cold_cpu_s']:6.1f} s]"
          f"   warm {dk['inprocess_warm_s']:6.1f} s [{dk['inprocess_warm_cpu_s']:6.1f} s]")
    for w in (1, 2):
        row = [f"{kind} {dk[f'dask{w}_{kind}_s']:6.1f} s ({100 * dk[f'dask{w}_{kind}_s_overhead']:+.0f} %) "
               f"[{dk[f'dask{w}_{kind}_cpu_s']:6.1f} s]" for kind in ("cold", "warm")]
        same = dk[f"dask{w}_cold_identical"] and dk[f"dask{w}_warm_identical"]
        print(f"  LocalCluster {w} wkr  " + "   ".join(row) + f"   identical to in-process: {same}; cluster "
              f"start-up {dk[f'dask{w}_startup_s']:.1f} s apart (cold with it "
              f"{dk[f'dask{w}_cold_with_startup_s']:.1f} s, "
              f"{100 * dk[f'dask{w}_cold_with_startup_s_overhead']:+.0f} %)")
    ov, ovs = dk["dask2_cold_s_overhead"], dk["dask2_cold_with_startup_s_overhead"]
    print(f"  goal: 2 workers cold <= 10 % slower than in-process cold: {100 * ov:+.0f} %, {_mark(-ov, -0.10)} "
          f"(the cluster started; with its start-up {100 * ovs:+.0f} %, {_mark(-ovs, -0.10)}); 1 -> 2 workers: "
          f"{dk['dask1_cold_s'] / dk['dask2_cold_s']:.2f}x cold, {dk['dask1_warm_s'] / dk['dask2_warm_s']:.2f}x warm")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="runs of the measured cell (default 20)")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated time per run [s] (default 20)")
    parser.add_argument("--repeat", type=int, default=3, help="timed repeats, the best kept (default 3)")
    parser.add_argument("--each-runs", "--old-nmpc-runs", dest="each_runs", type=int, default=2,
                        help="runs of the NMPC's per-run path, Loop.run_each (default 2)")
    parser.add_argument("--controllers", default="lqr,nmpc,nmpc-nopreview", help="controllers of figure 1")
    parser.add_argument("--dask-controller", default="lqr", help="controller of the Dask sweep (default lqr)")
    parser.add_argument("--dask-seeds", type=int, default=20, help="seeds of the Dask sweep (default 20)")
    parser.add_argument("--dask-duration", type=float, default=20.0,
                        help="run length of the Dask sweep [s] (default 20)")
    parser.add_argument("--no-dask", action="store_true", help="skip the Dask figures")
    parser.add_argument("--full", default="", help="also time the default maps of these controllers (comma list)")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON line")
    args = parser.parse_args(argv)
    rec = {"cores": len(os.sched_getaffinity(0)), "load_before": _load(), "paths": {}, "maps": {}}
    for c in [x for x in args.controllers.split(",") if x]:
        new = bench_cell(c, args.seeds, args.duration, args.repeat)
        if c in ("lqr", "pd"):
            old = (bench_per_run_lqr(args.seeds, args.duration, args.repeat) if c == "lqr" else
                   {"sim_s_per_s": math.nan, "path": "(none)"})
        else:
            old = bench_per_run_nmpc(c, args.each_runs, args.duration)
        rec["paths"][c] = {"new": new, "old": old, "runs": args.seeds, "duration_s": args.duration}
        # one graph for every speed (the loop is keyed on the controller's graph, not the speed): one compile
        rec["maps"][c] = {"extrapolated_s": extrapolate(new["sim_s_per_s"], 0.0, 0), "compiles": 1,
                          "compile_s": new["first_call_s"]}
    for c in [x for x in args.full.split(",") if x]:
        rec.setdefault("full_maps", {})[c] = bench_full(c)
    if not args.no_dask:
        rec["dask"] = bench_dask(args.dask_controller, args.dask_seeds, args.dask_duration)
    rec["load_after"] = _load()
    if args.json:
        print(json.dumps(rec))
        return 0
    _print(rec)
    return 0


if __name__ == "__main__":
    sys.exit(main())
