"""RK4 steps per second of segway_ocp's simulator beside scipy's solve_ivp on the same ODE, in one run.

    python benchmarks/bench_simulate.py [--duration 20] [--batch 256] [--repeat 3]

Scenario: the paper problem on its class-H road at 30 km/h from a 5 deg tilt, PD balance law, 1 ms RK4 steps,
switching contact. Measured (excluding the one-off JIT compile, which is reported):
  1. segway_ocp single trajectory: compiled mapaccum chunks (JIT), Python loop over chunks only;
  2. segway_ocp batch: the same chunk mapped over runs on threads (CasADi map);
  3. segway_ocp with the CasADi VM instead of JIT;
  4. scipy.integrate.solve_ivp (RK45, rtol 1e-8) calling the compiled CasADi ode for its right-hand side,
     in "RK4-step equivalents" (its right-hand-side evaluations / 4).
Ratios are printed against solve_ivp. The machine is shared and noisy: take the best of --repeat runs.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.integrate

from segway_ocp import Road, load_problem, ode
from segway_ocp._casadi import jit_options
from segway_ocp.controllers import pd_balance, start_state
from segway_ocp.simulate import batch_runs, simulate, simulate_batch


def best(fn, repeat):
    times = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run (default 20)")
    ap.add_argument("--batch", type=int, default=256, help="runs in the batch (default 256)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions, best taken (default 3)")
    args = ap.parse_args(argv)

    p = load_problem("paper")
    v = 30 / 3.6
    dt = 1e-3
    T = args.duration
    n_steps = int(round(T / dt))
    road = Road.iso8608("H", v * T * 1.2 + 20, seed=0, problem=p)
    x0 = start_state(v, np.radians(5))
    ctrl = pd_balance(p, v)
    print(f"scenario: paper problem, class H, 30 km/h, {T:g} s, dt = {dt:g} s ({n_steps} RK4 steps per run), "
          f"JIT {'on (gcc)' if jit_options() else 'unavailable'}")

    first = simulate(p, road, duration=T, speed=v, controller=ctrl, x0=x0, dt=dt, chunk=2000)
    compile_s = first.stats.get("build_s", float("nan"))
    if not first.stats.get("compiled"):
        print("warning: the JIT build failed; the segway_ocp rows ran on CasADi's virtual machine")
    t_single, res = best(lambda: simulate(p, road, duration=T, speed=v, controller=ctrl, x0=x0, dt=dt,
                                          chunk=2000), args.repeat)
    assert res.success, res.message
    single = n_steps / t_single

    t_vm, _ = best(lambda: simulate(p, road, duration=T, speed=v, controller=ctrl, x0=x0, dt=dt, chunk=2000,
                                    jit=False), 1)
    vm = n_steps / t_vm

    nb = args.batch
    runs = batch_runs([v] * nb, theta0=[np.radians(5 * (i + 1) / nb) for i in range(nb)])
    tb0 = time.perf_counter()
    simulate_batch(p, [road], duration=min(T, 1.0), runs=runs, controller=ctrl, dt=dt, chunk=1000)
    batch_compile = time.perf_counter() - tb0
    t_batch, bres = best(lambda: simulate_batch(p, [road], duration=T, runs=runs, controller=ctrl, dt=dt,
                                                chunk=1000), args.repeat)
    assert all(r.success for r in bres)
    batch = nb * n_steps / t_batch
    np.testing.assert_allclose(bres[-1].x, res.x, rtol=1e-9, atol=1e-9)  # the batch's run nb equals the single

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
    ivp = sol.nfev / 4 / t_ivp
    err_ivp = np.max(np.abs(sol.y[2, -1] - res.x[2, -1]))

    print()
    print(f"{'method':<48} {'RK4 steps/s':>14} {'ratio vs solve_ivp':>20}")
    rows = [("segway_ocp single trajectory (mapaccum + JIT)", single),
            (f"segway_ocp batch of {nb} (map on threads + JIT)", batch),
            ("segway_ocp single trajectory (CasADi VM, no JIT)", vm),
            ("scipy solve_ivp RK45 (RHS evals / 4)", ivp)]
    for name, rate in rows:
        print(f"{name:<48} {rate:>14.3e} {rate / ivp:>20.1f}")
    print()
    print(f"one-off builds: single {compile_s:.2f} s, batch {batch_compile:.2f} s; solve_ivp: {sol.nfev} RHS "
          f"evaluations in {t_ivp:.2f} s, final pitch differs from RK4 by {err_ivp:.1e} rad")
    print(f"goals: single >= 7e6 steps/s -> {'met' if single >= 7e6 else 'NOT met'}; batch >= 1.5e7 -> "
          f"{'met' if batch >= 1.5e7 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
