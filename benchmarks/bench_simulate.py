"""RK4 steps per second of segway_ocp's simulator beside scipy's solve_ivp on the same ODE, in one run.

    python benchmarks/bench_simulate.py [--duration 20] [--batch 256] [--repeat 3] [--no-nmpc]

Scenario: the paper problem on its class-H road at 30 km/h from a 5 deg tilt, PD balance law, 1 ms RK4 steps,
switching contact. Measured (excluding the one-off JIT compile, which is reported):
  1. segway_ocp single trajectory, previous path: ``simulate`` (compiled mapaccum chunks, the road embedded
     in a ``road_bank`` interpolant, one compile per road);
  2. the compiled loop (``nmpc.compiled_loop`` on ``loop.law_sample``): the road as a coefficient table input
     read by index arithmetic, unrolled chunks, one compile for every road, called through the chunk's C entry
     point (``loop.run_chunks``: each run reads its road column in place, runs on threads, outputs in place);
  3. batches of both (previous: CasADi map over runs on threads; now ``run_chunks`` threads), with the CPU
     time over the wall time of the batch (2.0 = both cores busy);
  3b. the bound: a bare RK4 of ``model.ode`` in one SX Function, the road at every stage from the same cubic
     spline arithmetic as the table (fixed coefficients: no table read, no function calls, no law, no
     recording), ``mapaccum`` in C, called once per 1000 steps;
  4. segway_ocp with the CasADi VM instead of JIT;
  5. scipy.integrate.solve_ivp (RK45, rtol 1e-8) calling the compiled CasADi ode for its right-hand side,
     in "RK4-step equivalents" (its right-hand-side evaluations / 4).
Then the closed-loop goals of issue 12 (simulated closed-loop seconds per wall second, all cores): the LQR/PD
loop (compiled loop vs ``simulate_batch``) and the NMPC (RTI, the problem's N; compiled loop vs the Python loop
``run_nmpc``) on the transporter problem's class-D roads at 15 km/h.
Ratios are printed against solve_ivp and against the previous path, in one run. The machine is shared and
noisy: take the best of --repeat runs; absolute numbers are under whatever load there is.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.integrate

import casadi as ca

from segway_ocp import Road, load_problem, ode
from segway_ocp._casadi import compile_library, dense_call, jit_options, usable_cores
from segway_ocp.controllers import Run, pd_balance, start_state
from segway_ocp.loop import LOOP_CFLAGS, law_sample, road_table
from segway_ocp.nmpc import run_nmpc
from segway_ocp.nmpc.compiled_loop import compiled_loop
from segway_ocp.road import road_bank
from segway_ocp.simulate import _sample_function, batch_runs, plant_step, simulate, simulate_batch


def best(fn, repeat, cpu=None):
    """(best wall time [s], last output); ``cpu`` (a list) gets the CPU/wall ratio of the best repetition."""
    times = []
    out = None
    for _ in range(repeat):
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

    return 20000 / best(run, repeat)[0]


def profile(p, road, ctrl, tab):
    """What one step costs: SX/MX instruction counts of the pieces."""
    f = ode(p, "switching")
    old = _sample_function(p, road_bank([road]), 1e-3, 1, "switching", ctrl, 1.0)
    new = law_sample(p, ctrl, 1e-3, 1, tab.capacity, 1.0)
    print(f"profile: ode {f.n_instructions()} SX instructions (its 3x3 solve included), 4 per RK4 step; "
          f"previous sample (RK4 step + PD + guards) {old.n_instructions()} SX instructions incl. 4 road_bank "
          f"interpolant calls ({road_bank([road]).n_instructions()} each + the interpolant's lookup); "
          f"table sample (law + RK4 step + guards): {new.n_instructions()} MX nodes calling 6 SX functions "
          f"(law, 4 stages, guards), 4 table reads of 4 numbers")


def single_rows(args, p, road, v, x0, ctrl, T, dt):
    n_steps = int(round(T / dt))
    first = simulate(p, road, duration=T, speed=v, controller=ctrl, x0=x0, dt=dt, chunk=2000, road_as_data=False)
    t_single, res = best(lambda: simulate(p, road, duration=T, speed=v, controller=ctrl, x0=x0, dt=dt,
                                          chunk=2000, road_as_data=False), args.repeat)
    assert res.success, res.message
    tab = road_table([road])
    tb = time.perf_counter()
    loop = compiled_loop(p, ctrl, roads=tab, plant_dt=dt)
    loop_build = time.perf_counter() - tb
    run1 = [Run(speed=v, theta0=float(x0[2]))]
    t_loop, b = best(lambda: loop.run(tab, run1, duration=T), args.repeat)
    np.testing.assert_allclose(b.x[0], res.x, rtol=0, atol=1e-9)  # the same trajectory
    t_vm, _ = best(lambda: simulate(p, road, duration=T, speed=v, controller=ctrl, x0=x0, dt=dt, chunk=2000,
                                    jit=False), 1)
    nb = args.batch
    runs = batch_runs([v] * nb, theta0=[np.radians(5 * (i + 1) / nb) for i in range(nb)])
    simulate_batch(p, [road], duration=min(T, 1.0), runs=runs, controller=ctrl, dt=dt, chunk=1000,
                   road_as_data=False)
    cpu = []
    t_batch, bres = best(lambda: simulate_batch(p, [road], duration=T, runs=runs, controller=ctrl, dt=dt,
                                                chunk=1000, road_as_data=False), args.repeat, cpu)
    assert all(r.success for r in bres)
    t_lb, lb = best(lambda: loop.run(tab, runs, duration=T), args.repeat, cpu)
    np.testing.assert_allclose(lb.x[-1], bres[-1].x, rtol=0, atol=1e-9)
    builds = (first.stats.get("build_s", float("nan")), loop_build)
    t_new, res_new = best(lambda: simulate(p, road, duration=T, speed=v, controller=ctrl, x0=x0, dt=dt),
                          args.repeat)
    np.testing.assert_allclose(res_new.x, res.x, rtol=0, atol=1e-9)
    return n_steps, [("previous: simulate (road_bank interpolant)", n_steps / t_single),
                     ("simulate now (road table input)", n_steps / t_new),
                     ("compiled loop, 1 run (road table input)", n_steps / t_loop),
                     (f"previous: simulate_batch of {nb} (map; CPU/wall {cpu[0]:.2f})", nb * n_steps / t_batch),
                     (f"compiled loop, {nb} runs (threads; CPU/wall {cpu[1]:.2f})", nb * n_steps / t_lb),
                     ("previous: simulate on CasADi VM (no JIT)", n_steps / t_vm),
                     ("bound: bare RK4 of model.ode, one SX Function", bare_rk4(p, dt, args.repeat))], res, builds


def ivp_row(p, road, v, x0, ctrl, T, res):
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
    return sol.nfev / 4 / t_ivp, np.max(np.abs(sol.y[2, -1] - res.x[2, -1]))


def closed_loop_rows(args):
    """Simulated closed-loop seconds per wall second: LQR/PD and NMPC, compiled loop vs the previous paths."""
    p = load_problem("transporter")
    v = 15 / 3.6
    nr = 4 * usable_cores()
    roads = [Road.iso8608("D", 10 * v * args.loop_duration + 20, seed=s, problem=p) for s in range(nr)]
    tab = road_table(roads)
    runs = [Run(speed=v, road=i) for i in range(nr)]
    ctrl = pd_balance(p)
    law = compiled_loop(p, ctrl, roads=tab)
    T = args.loop_duration
    t_law, _ = best(lambda: law.run(tab, runs, duration=T), args.repeat)
    sb_runs = batch_runs([v] * nr, road=list(range(nr)))
    # its compile (per road bank) not timed
    simulate_batch(p, roads, duration=T, runs=sb_runs, controller=ctrl, road_as_data=False)
    t_sb, _ = best(lambda: simulate_batch(p, roads, duration=T, runs=sb_runs, controller=ctrl, road_as_data=False),
                   args.repeat)
    rows = [("PD law: previous simulate_batch", nr * T / t_sb), ("PD law: compiled loop", nr * T / t_law)]
    if args.no_nmpc:
        return rows, None
    tb = time.perf_counter()
    nm_loop = compiled_loop(p, "nmpc", roads=tab, design_speed=v)
    build = time.perf_counter() - tb
    t_nm, bn = best(lambda: nm_loop.run(tab, runs, duration=T), 1)
    Tp = min(T, 2.0)
    plant = plant_step(p, roads[0], 1e-3, int(round(nm_loop.sample_time / 1e-3)))  # its compile not timed
    t_py, _ = best(lambda: run_nmpc(p, roads[0], duration=Tp, speed=v, nmpc=nm_loop.nmpc, plant=plant), 1)
    rows += [("NMPC RTI: previous run_nmpc (Python loop, 1 core)", Tp / t_py),
             (f"NMPC RTI: compiled loop ({nr} runs, threads)", bn.simulated_s / t_nm)]
    return rows, build
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run (default 20)")
    ap.add_argument("--batch", type=int, default=256, help="runs in the batch (default 256)")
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
    profile(p, road, ctrl, road_table([road]))
    n_steps, rows, res, builds = single_rows(args, p, road, v, x0, ctrl, T, dt)
    ivp, err_ivp = ivp_row(p, road, v, x0, ctrl, T, res)
    rows.append(("scipy solve_ivp RK45 (RHS evals / 4)", ivp))
    print()
    print(f"{'method':<50} {'RK4 steps/s':>12} {'vs solve_ivp':>13} {'vs previous':>12}")
    previous = {1: rows[0][1], 2: rows[0][1], 4: rows[3][1]}  # against the previous path above
    for i, (name, rate) in enumerate(rows):
        ratio = f"{rate / previous[i]:>12.2f}" if i in previous else f"{'':>12}"
        print(f"{name:<50} {rate:>12.3e} {rate / ivp:>13.1f} {ratio}")
    print(f"one-off builds: simulate {builds[0]:.2f} s (per road), compiled loop {builds[1]:.2f} s (per capacity); "
          f"solve_ivp final pitch differs from RK4 by {err_ivp:.1e} rad")
    single = max(rows[1][1], rows[2][1])
    print(f"goal single trajectory >= 7e6 RK4 steps/s -> {'met' if single >= 7e6 else 'NOT met'} ({single:.2e}; "
          f"the bare RK4 of model.ode alone: {rows[-2][1]:.2e} = {rows[-2][1] / 7e6:.0%} of the goal)")
    print()
    lrows, build = closed_loop_rows(args)
    print(f"closed loop (transporter, class D, 15 km/h, {args.loop_duration:g} s runs), simulated s per wall s:")
    for name, rate in lrows:
        print(f"  {name:<52} {rate:>10.1f}")
    bound = usable_cores() * rows[-2][1] * 1e-3  # plant steps of 1 ms per simulated second
    print(f"  PD compiled / previous: {lrows[1][1] / lrows[0][1]:.2f}x; goal LQR-type law >= 10,000 -> "
          f"{'met' if lrows[1][1] >= 1e4 else 'NOT met'} (bound: the bare RK4 on {usable_cores()} cores "
          f"{bound:,.0f} s/s)")
    if build is not None:
        print(f"  NMPC compiled / Python loop: {lrows[3][1] / lrows[2][1]:.2f}x; goal NMPC >= 200 -> "
              f"{'met' if lrows[3][1] >= 200 else 'NOT met'} (build {build:.1f} s, cached on disk)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
