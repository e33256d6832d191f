"""RK4 steps per second of segway_ocp's closed-loop sample beside a bare RK4 and scipy's solve_ivp, in one run.

    python benchmarks/bench_simulate.py [--duration 20] [--batch 256] [--batch-duration 5] [--repeat 3]
                                        [--loop-duration 10] [--no-nmpc]

Scenario: the paper problem on its class-H road at 30 km/h from a 5 deg tilt, PD balance law, 1 ms RK4 steps,
switching contact. Every segway_ocp row runs the one closed-loop sample (``sample.build_loop``); measured
(excluding the one-off build, reported apart):
  1. ``simulate``: one trajectory (``Loop.run`` on 1 thread plus the assembly of its ``SimResult``);
  2. ``Loop.run``, 1 run, 1 thread: the compiled chunk through its C entry point;
  3. ``Loop.run_each``: one call of the compiled sample per sample from Python, each call timed;
  4. the same loop on CasADi's VM (``jit=False``, ``Loop.run``);
  5. the bound: a bare RK4 of ``model.ode`` in one SX Function, the road at every stage from the same cubic
     spline arithmetic as the table (fixed coefficients: no table read, no law, no guards, no recording),
     ``mapaccum`` in C, called once per 1000 steps; and the C bound (issue 22): the same step's generated C
     called in a plain C loop (no Python, no CasADi runtime between steps), timed inside the C program;
  6. scipy.integrate.solve_ivp (RK45, rtol 1e-8) calling the CasADi ode for its right-hand side, in
     "RK4-step equivalents" (its right-hand-side evaluations / 4);
  7. a batch of --batch runs (``Loop.run``) on all usable cores against 1 thread, with the CPU time over the
     wall time (2.0 = both cores busy); --batch-duration simulated seconds per run (the batch's arrays:
     runs x 16 rows x samples x 8 bytes, about 160 MB for 256 runs of 5 s).
Then the closed-loop goals of issue 12 (simulated closed-loop seconds per wall second) on the transporter
problem's class-D roads at 15 km/h: the PD law (``Loop.run`` on all cores, and on 1 thread) and the NMPC (RTI,
the problem's N: ``Loop.run`` on all cores against ``Loop.run_each``, what ``run_nmpc`` does). A batch runs
whole chunks (the NMPC's: 100 samples, 2 s at 20 ms; a law's: 1000 samples, 1 s at 1 ms): run lengths that are
not a multiple of that understate the batch's rate.
Ratios are printed side by side in one run. The machine may be shared: take the best of --repeat runs;
absolute numbers are under whatever load there is.
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np
import scipy.integrate

from segway_ocp import Road, load_problem, ode
from segway_ocp import registry
from segway_ocp._casadi import compile_library, dense_call, jit_options, usable_cores
from segway_ocp.controllers import Run, pd_balance, start_state
from segway_ocp.loop import road_table
from segway_ocp.sample import LOOP_CFLAGS, build_loop
from segway_ocp.simulate import batch_runs, simulate


def best(fn, repeat, cpu=None):
    """(best wall time [s], last output); ``cpu`` (a list) gets the CPU/wall ratio of the best repetition."""
    times = []
    out = None
    for _ in range(repeat):
        out = None  # the previous repetition's arrays freed before the next one allocates its own
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append((time.perf_counter() - t0, time.process_time() - c0))
    wall, used = min(times)
    if cpu is not None:
        cpu.append(used / wall)
    return wall, out


def bare_rk4(p, dt, repeat):
    """The bound: RK4 steps/s of model.ode alone in one SX Function, mapaccum over 1000 steps, compiled."""
    f = ode(p, "switching")
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    c, ds = (1e-3, 2e-4, -3e-4, 1e-4), 0.01

    def road(s):  # loop.locate + loop.spline without the table: t in the interval, fixed coefficients
        t = s / ds - ca.floor(s / ds)
        return ca.vertcat(c[0] + t * (c[1] + t * (c[2] + t * c[3])), (c[1] + t * (2 * c[2] + 3 * t * c[3])) / ds)

    k1 = f(x, u, road(x[0]))
    k2 = f(x + 0.5 * dt * k1, u, road(x[0] + 0.5 * dt * k1[0]))
    k3 = f(x + 0.5 * dt * k2, u, road(x[0] + 0.5 * dt * k2[0]))
    k4 = f(x + dt * k3, u, road(x[0] + dt * k3[0]))
    step = ca.Function("bare_rk4", [x, u], [x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    X, U = ca.MX.sym("x", 6), ca.MX.sym("u", 2, 1000)
    acc = step.mapaccum("acc", 1000)
    (fn,), _ = compile_library([ca.Function("bare_rk4_chunk", [X, U], [acc(X, U)])], prefix="bench",
                               cflags=LOOP_CFLAGS)
    call, x0, uu = dense_call(fn), start_state(8.0, 0.01), np.zeros((2, 1000))

    def run():
        xx = x0
        for _ in range(20):
            xx = call(xx, uu)[0][:, -1]

    return 20000 / best(run, repeat)[0], bare_c_loop(step, repeat)


_C_MAIN = r"""
#include <stdio.h>
#include <string.h>
#include <time.h>
#include "bare.h"
int main(int argc, char** argv) {
  long n = atol(argv[1]);
  double x0[6] = {0.0, 0.0, 0.0873, 8.0, 0.0, 0.0}, x[6], y[6], u[2] = {0.0, 0.0};
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  bare_rk4_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  static casadi_int iw[4096];
  static double w[65536];
  const double* arg[2] = {x, u};
  double* res[1] = {y};
  double sink = 0.0;
  struct timespec a, b;
  memcpy(x, x0, sizeof x);
  clock_gettime(CLOCK_MONOTONIC, &a);
  for (long i = 0; i < n; ++i) {
    bare_rk4(arg, res, iw, w, 0);
    if ((i + 1) % 1000 == 0) { sink += y[2]; memcpy(x, x0, sizeof x); } else memcpy(x, y, sizeof x);
  }
  clock_gettime(CLOCK_MONOTONIC, &b);
  double s = (b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec);
  printf("%.9e %.17g\n", n / s, sink);
  return 0;
}
"""


def bare_c_loop(step: ca.Function, repeat: int, n: int = 2_000_000) -> float | None:
    """RK4 steps/s of CasADi's generated C of ``step`` (x[6], u[2]) -> x_next in a plain C loop (gcc with the
    loops' flags; 1000 steps from the start state, then again: the state stays in the run's range), the best
    of ``repeat``; None without gcc."""
    import shutil
    import subprocess
    import tempfile
    from pathlib import Path

    if shutil.which("gcc") is None:
        return None
    with tempfile.TemporaryDirectory(prefix="bench_c_") as tmp:
        gen = ca.CodeGenerator("bare.c", {"with_header": True})
        gen.add(step)
        gen.generate(tmp + "/")
        (Path(tmp) / "main.c").write_text(_C_MAIN)
        flags = [f for f in LOOP_CFLAGS if f not in ("-shared", "-fPIC")]
        exe = str(Path(tmp) / "bare")
        subprocess.run(["gcc", *flags, "-o", exe, "bare.c", "main.c", "-lm"], cwd=tmp, check=True,
                       capture_output=True)
        rates = [float(subprocess.run([exe, str(n)], capture_output=True, text=True, check=True).stdout.split()[0])
                 for _ in range(repeat)]
    return max(rates)


def single_rows(args, p, road, v, x0, ctrl, T, dt):
    """Rows 1-4 and the batch rows (RK4 steps/s), the trajectory they share, the builds [s]."""
    n_steps = int(round(T / dt))
    tab = road_table([road])
    lc = ctrl.loop_controller()
    tb = time.perf_counter()
    loop = build_loop(p, lc, capacity=tab.capacity, plant_dt=dt)
    loop_build = time.perf_counter() - tb
    run1 = [Run(speed=v, theta0=float(x0[2]))]
    res = simulate(p, road, duration=T, speed=v, controller=ctrl, x0=x0, dt=dt)  # warm (build cached)
    assert res.success, res.message
    t_sim, _ = best(lambda: simulate(p, road, duration=T, speed=v, controller=ctrl, x0=x0, dt=dt), args.repeat)
    t_run, b = best(lambda: loop.run(tab, run1, duration=T, threads=1), args.repeat)
    np.testing.assert_array_equal(b.x[0], res.x)  # the same trajectory, bit for bit
    t_each, be = best(lambda: loop.run_each(tab, run1[0], duration=T), args.repeat)
    np.testing.assert_array_equal(be.x[0], res.x)
    call_ms = float(np.median(be.step_ms))
    Tvm = min(T, 2.0)
    tb = time.perf_counter()
    vm = build_loop(p, lc, capacity=tab.capacity, plant_dt=dt, jit=False)
    vm_build = time.perf_counter() - tb
    t_vm, bv = best(lambda: vm.run(tab, run1, duration=Tvm, threads=1), 1)
    m = bv.x.shape[2]
    vm_err = float(np.max(np.abs(bv.x[0] - res.x[:, :m])))
    nb, Tb = args.batch, min(T, args.batch_duration)
    runs = batch_runs([v] * nb, theta0=[np.radians(5 * (i + 1) / nb) for i in range(nb)])
    cpu = []
    # only the sample counts kept: the batch's arrays are freed before the next repetition
    t_bn, ok = best(lambda: int(np.sum(loop.run(tab, runs, duration=Tb).samples)), args.repeat, cpu)
    t_b1, ok1 = best(lambda: int(np.sum(loop.run(tab, runs, duration=Tb, threads=1).samples)), args.repeat, cpu)
    assert ok == ok1 == nb * int(round(Tb / dt)), (ok, ok1)
    nc = usable_cores()
    rows = [("simulate (1 trajectory)", n_steps / t_sim),
            ("Loop.run, 1 run, 1 thread (C entry)", n_steps / t_run),
            (f"Loop.run_each (Python per sample; median call {1e3 * call_ms:.1f} us)", n_steps / t_each),
            (f"Loop.run on CasADi VM (jit=False, {Tvm:g} s)", int(round(Tvm / dt)) / t_vm),
            (f"batch {nb} x {Tb:g} s, {nc} threads (CPU/wall {cpu[0]:.2f})", ok / t_bn),
            (f"batch {nb} x {Tb:g} s, 1 thread (CPU/wall {cpu[1]:.2f})", ok1 / t_b1)]
    return rows, res, {"loop": loop_build, "vm": vm_build, "vm_err": vm_err,
                       "instructions": loop.sample.n_instructions()}


def ivp_row(p, road, v, x0, ctrl, T, res):
    """solve_ivp's RK4-step equivalents per second, and its final pitch against the RK4 run's [rad]."""
    f = ode(p, "switching")
    K = ctrl.c[:12].reshape(2, 6, order="F")
    lim = p.limits.u_max

    def rhs(t, x):
        xref = np.array([v * t, 0, 0, v, 0, 0])
        u = np.clip(-K @ (x - xref), -lim, lim)
        rd = [road.height(x[0]), road.slope(x[0])]
        return np.asarray(f(x, u, rd)).ravel()

    t_ivp, sol = best(lambda: scipy.integrate.solve_ivp(rhs, (0, T), x0, method="RK45", rtol=1e-8, atol=1e-10),
                      1)
    return sol.nfev / 4 / t_ivp, float(np.abs(sol.y[2, -1] - res.x[2, -1]))


def closed_loop_rows(args):
    """Simulated closed-loop seconds per wall second: the PD law and the NMPC through their one sample."""
    p = load_problem("transporter")
    v = 15 / 3.6
    T = args.loop_duration
    nr = 4 * usable_cores()
    roads = [Road.iso8608("D", 10 * v * T + 20, seed=s, problem=p) for s in range(nr)]
    tab = road_table(roads)
    runs = [Run(speed=v, road=i) for i in range(nr)]
    law = registry.loop("pd", p, v, capacity=tab.capacity)
    law.run(tab, runs[:1], duration=min(T, 0.1))  # warm
    t_law, bl = best(lambda: law.run(tab, runs, duration=T), args.repeat)
    t_law1, bl1 = best(lambda: law.run(tab, runs, duration=T, threads=1), args.repeat)
    rows = [(f"PD law: Loop.run, {nr} runs, {usable_cores()} threads", bl.simulated_s / t_law),
            (f"PD law: Loop.run, {nr} runs, 1 thread", bl1.simulated_s / t_law1)]
    if args.no_nmpc:
        return rows, None
    tb = time.perf_counter()
    nm_loop = registry.loop("nmpc", p, v, capacity=tab.capacity)
    build = time.perf_counter() - tb
    t_nm, bn = best(lambda: nm_loop.run(tab, runs, duration=T), 1)
    Tp = min(T, 2.0)
    t_each, be = best(lambda: nm_loop.run_each(tab, runs[0], duration=Tp), 1)
    step_ms = float(np.median(be.step_ms[0, 1:])) if be.step_ms.size > 1 else float("nan")
    rows += [(f"NMPC RTI: Loop.run_each (Python loop, 1 core; {step_ms:.3f} ms/sample)", be.simulated_s / t_each),
             (f"NMPC RTI: Loop.run ({nr} runs, {usable_cores()} threads)", bn.simulated_s / t_nm)]
    return rows, build


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of the one trajectory (20)")
    ap.add_argument("--batch", type=int, default=256, help="runs in the batch (default 256)")
    ap.add_argument("--batch-duration", type=float, default=5.0, help="simulated seconds per batch run (5)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions, best taken (default 3)")
    ap.add_argument("--loop-duration", type=float, default=10.0, help="closed-loop run length [s] (default 10)")
    ap.add_argument("--no-nmpc", action="store_true", help="skip the NMPC closed loop (its compile)")
    args = ap.parse_args(argv)

    p = load_problem("paper")
    v = 30 / 3.6
    dt = 1e-3
    T = args.duration
    road = Road.iso8608("H", v * T * 1.2 + 20, seed=0, problem=p)
    x0 = start_state(v, np.radians(5))
    ctrl = pd_balance(p)
    print(f"scenario: paper problem, class H, 30 km/h, {T:g} s, dt = {dt:g} s, JIT "
          f"{'on (gcc)' if jit_options() else 'unavailable'}; {usable_cores()} cores, shared (numbers under load)")
    rows, res, info = single_rows(args, p, road, v, x0, ctrl, T, dt)
    bound, c_loop = bare_rk4(p, dt, args.repeat)
    ivp, err_ivp = ivp_row(p, road, v, x0, ctrl, T, res)
    print(f"profile: ode {ode(p, 'switching').n_instructions()} SX instructions (4 per RK4 step); the sample "
          f"(law + RK4 step + input rule + guards) {info['instructions']} MX nodes")
    rows += [("bound: bare RK4 of model.ode, one SX Function", bound),
             ("scipy solve_ivp RK45 (RHS evals / 4)", ivp)]
    if c_loop is not None:
        rows.append(("C bound: the bare RK4's generated C in a plain C loop", c_loop))
    cb = c_loop or float("nan")
    print()
    print(f"{'method':<62} {'RK4 steps/s':>12} {'vs solve_ivp':>13} {'vs bound':>9} {'vs simulate':>12} "
          f"{'vs C bound':>11}")
    for name, rate in rows:
        print(f"{name:<62} {rate:>12.3e} {rate / ivp:>13.1f} {rate / bound:>9.2f} {rate / rows[0][1]:>12.2f} "
              f"{rate / cb:>11.2f}")
    print(f"goal (issue 22) one trajectory >= 5e6 RK4 steps/s and >= 0.8 x the C bound -> "
          f"{'met' if max(rows[0][1], rows[1][1]) >= max(5e6, 0.8 * cb) else 'NOT met'}")
    print(f"batch: {rows[4][1] / rows[5][1]:.2f}x on {usable_cores()} threads against 1")
    print(f"one-off builds: compiled loop {info['loop']:.2f} s (per capacity; 0 when cached), VM loop "
          f"{info['vm']:.2f} s; VM vs compiled max |dx| {info['vm_err']:.1e}; solve_ivp final pitch differs from "
          f"RK4 by {err_ivp:.1e} rad")
    single = max(rows[0][1], rows[1][1])
    print(f"goal single trajectory >= 7e6 RK4 steps/s -> {'met' if single >= 7e6 else 'NOT met'} ({single:.2e}; "
          f"the bare RK4 of model.ode alone: {bound:.2e} = {bound / 7e6:.0%} of the goal)")
    print()
    lrows, build = closed_loop_rows(args)
    print(f"closed loop (transporter, class D, 15 km/h, {args.loop_duration:g} s runs), simulated s per wall s:")
    for name, rate in lrows:
        print(f"  {name:<66} {rate:>10.1f}")
    cap = usable_cores() * bound * 1e-3  # plant steps of 1 ms per simulated second
    print(f"  PD {usable_cores()} threads / 1 thread: {lrows[0][1] / lrows[1][1]:.2f}x; goal LQR-type law >= 10,000 "
          f"-> {'met' if lrows[0][1] >= 1e4 else 'NOT met'} (bound: the bare RK4 on {usable_cores()} cores "
          f"{cap:,.0f} s/s)")
    if build is not None:
        print(f"  NMPC batch / run_each: {lrows[3][1] / lrows[2][1]:.2f}x; goal NMPC >= 200 -> "
              f"{'met' if lrows[3][1] >= 200 else 'NOT met'} (build {build:.1f} s, cached on disk)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
