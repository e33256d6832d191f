"""Per-sample solve time and closed-loop quality of segway_ocp's NMPC beside IPOPT and do-mpc, in one run.

    python benchmarks/bench_nmpc.py [--problem paper] [--road H] [--speed 30] [--duration 10] [--seed 0]
                                    [--sweep] [--no-dompc]

Scenario: one closed loop (switching-contact plant, 1 ms RK4, input held over the 20 ms sample), from a 5 deg
tilt; every controller solves the same OCP - same model (``model.ode(problem, "smooth")``), horizon N = 40,
dt = 0.02 s, 4 RK4 steps per interval, weights, DLQR terminal cost, soft-bound penalties, input bounds and road preview:
  1. segway_ocp NMPC, RTI: one Gauss-Newton step per sample (JIT-compiled Function);
  2. segway_ocp NMPC, converged: Gauss-Newton SQP to 1e-6;
  3. the same OCP (multiple shooting, same RK4 stages) on IPOPT, exact Hessian, converged to 1e-8;
  4. do-mpc 5.x with its defaults (orthogonal collocation, IPOPT), the same cost terms (lterm/mterm/rterm).
IPOPT and do-mpc run without deadline (a late solve is still applied): they are the references. Printed: solve
time per sample (median, p95, max, after the first sample), the closed-loop cost (the OCP's stage cost summed
over the run, ``nmpc.quality_metrics``), max |theta|, and ratios. ``--sweep`` adds every road class of the
problem for RTI / converged / IPOPT (cost ratios, samples over dt). do-mpc is not a dependency of segway_ocp;
install it to get its column (``pip install do-mpc``). The machine is shared: times are noisy, medians robust.
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import numpy as np

from segway_ocp import Road, load_problem, ode
from segway_ocp import nmpc as nm_mod
from segway_ocp.model import contact_force
from segway_ocp.results import SimResult
from segway_ocp.road import class_table
from segway_ocp.simulate import plant_step


def dompc_controller(problem, speed, road, *, design):
    """do-mpc (5.x, default collocation + IPOPT) on the same OCP; returns step(x, t) -> u, or None."""
    try:
        with warnings.catch_warnings():  # do-mpc announces its optional features on import
            warnings.simplefilter("ignore")
            import do_mpc
    except ImportError:
        return None
    import casadi as ca

    s = problem.nmpc
    N, dt = s.horizon, s.dt
    v = problem.vehicle
    W = (v.m + v.mw) * v.g
    th_soft = math.radians(s.theta_soft_deg)
    wc = design.options["contact_weight"]
    f = ode(problem, "smooth")
    model = do_mpc.model.Model("continuous")
    x = model.set_variable("_x", "x", shape=(6, 1))
    u = model.set_variable("_u", "u", shape=(2, 1))
    rd_mid = model.set_variable("_tvp", "road_mid", shape=(2, 1))
    rd_node = model.set_variable("_tvp", "road_node", shape=(2, 1))
    xr = model.set_variable("_tvp", "xref", shape=(6, 1))
    model.set_rhs("x", f(x, u, rd_mid))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = N
    mpc.settings.t_step = dt
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}
    Q, R, P = np.diag(s.q), np.diag(s.r), design.P
    e = x - xr

    def pen(xx, rd):
        F_lin = v.k * (rd[0] - xx[1] + v.static_deflection) + v.c * (rd[1] * xx[3] - xx[4])
        return (s.slack_weight * ca.fmax(ca.fabs(xx[2]) - th_soft, 0) ** 2
                + wc * ca.fmax(-F_lin / W, 0) ** 2)

    lterm = ca.bilin(Q, e, e) + ca.bilin(R, u, u) + pen(x, rd_node)
    mterm = ca.bilin(P, e, e) + pen(x, rd_node)
    mpc.set_objective(lterm=lterm, mterm=mterm)
    mpc.set_rterm(u=np.array(s.r_rate))
    lim = np.array([problem.limits.tau_max, problem.limits.tau_w_max])
    mpc.bounds["lower", "_u", "u"] = -lim
    mpc.bounds["upper", "_u", "u"] = lim
    tvp = mpc.get_tvp_template()
    state = {"x_pos": 0.0}

    def tvp_fun(t_now):
        t_now = float(np.asarray(t_now, dtype=float).ravel()[0])
        tk = dt * np.arange(N + 1)
        s_mid = state["x_pos"] + speed * (tk + 0.5 * dt)
        s_node = state["x_pos"] + speed * tk
        for k in range(N + 1):
            tvp["_tvp", k, "road_mid"] = np.array([road.height(s_mid[k]), road.slope(s_mid[k])])
            tvp["_tvp", k, "road_node"] = np.array([road.height(s_node[k]), road.slope(s_node[k])])
            tvp["_tvp", k, "xref"] = np.array([speed * (t_now + tk[k]), 0, 0, speed, 0, 0])
        return tvp

    mpc.set_tvp_fun(tvp_fun)
    mpc.setup()

    def step(xk, t, first):
        state["x_pos"] = float(xk[0])
        if first:
            mpc.x0 = xk
            mpc.u0 = np.zeros(2)
            mpc.set_initial_guess()
        return np.asarray(mpc.make_step(np.asarray(xk, float).reshape(6, 1))).ravel()

    return step


def run_dompc(problem, road, speed, x0, duration, design):
    step = dompc_controller(problem, speed, road, design=design)
    if step is None:
        return None
    h = problem.nmpc.dt
    n = int(round(duration / h))
    plant = plant_step(problem, road, 1e-3, int(round(h / 1e-3)))
    lim = np.array([problem.limits.tau_max, problem.limits.tau_w_max])
    X = [np.asarray(x0, float)]
    U, ms = [], []
    fell = False
    for k in range(n):
        t0 = time.perf_counter()
        u = np.clip(step(X[-1], k * h, k == 0), -lim, lim)
        ms.append(1e3 * (time.perf_counter() - t0))
        U.append(u)
        xn = np.asarray(plant(X[-1], u)).ravel()
        X.append(xn)
        if abs(xn[2]) > problem.limits.fall_angle or not np.all(np.isfinite(xn)):
            fell = True
            break
    X = np.array(X).T
    U = np.array(U).T
    t = np.arange(X.shape[1]) * h
    rd = np.vstack([road.height(X[0]), road.slope(X[0])])
    Fc = contact_force(problem, "switching")
    F = np.array([float(Fc(X[:, i], rd[:, i])) for i in range(X.shape[1])])
    uf = np.hstack([U, U[:, -1:]])
    res = SimResult(t=t, x=X, u=uf, road=rd, contact=F > 0, F_c=F, saturated=np.abs(uf) >= lim[:, None],
                    fell=fell, t_end=float(t[-1]), success=not fell, message="", config={"speed_m_s": speed},
                    stats={}, extra={"solve_ms": np.array(ms)})
    return res


def summary(res, problem):
    q = nm_mod.quality_metrics(res, problem)
    ms = res.extra["solve_ms"]
    ms = ms[1:] if ms.size > 1 else ms
    return {"median": float(np.median(ms)), "p95": float(np.percentile(ms, 95)), "max": float(np.max(ms)),
            "over_dt": int(np.sum(ms > 1e3 * problem.nmpc.dt)), "cost": q["cost"],
            "max_theta": q["max_abs_theta_deg"], "fell": q["fell"],
            "fallbacks": int(res.stats.get("fallbacks", 0) or 0)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="paper")
    ap.add_argument("--road", default="H")
    ap.add_argument("--speed", type=float, default=30.0, help="[km/h]")
    ap.add_argument("--duration", type=float, default=10.0, help="[s]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--theta0", type=float, default=5.0, help="[deg]")
    ap.add_argument("--sweep", action="store_true", help="also every road class: RTI / converged / IPOPT")
    ap.add_argument("--no-dompc", action="store_true", help="skip the do-mpc column")
    args = ap.parse_args(argv)
    p = load_problem(args.problem)
    v = args.speed / 3.6
    x0 = np.array([0, 0, math.radians(args.theta0), v, 0, 0])

    def road_of(cls):
        return Road.iso8608(cls, v * args.duration * 1.2 + 30, seed=args.seed, problem=p)

    builds = {}
    for mode in ("rti", "converged", "ipopt"):
        t0 = time.perf_counter()
        builds[mode] = nm_mod.build_nmpc(p, v, mode=mode)
        builds[mode + "_s"] = time.perf_counter() - t0
    print(f"scenario: {p.name}, class {args.road}, {args.speed:g} km/h, {args.duration:g} s, seed {args.seed}, "
          f"theta0 {args.theta0:g} deg; N = {p.nmpc.horizon}, dt = {p.nmpc.dt:g} s, RK4 {builds['rti'].n_sub} x "
          f"{1e3 * p.nmpc.dt / builds['rti'].n_sub:g} ms per interval; build (JIT) rti {builds['rti_s']:.1f} s, "
          f"converged {builds['converged_s']:.1f} s, ipopt {builds['ipopt_s']:.1f} s")
    road = road_of(args.road)
    rows = {}
    for mode, label in (("rti", "segway_ocp RTI"), ("converged", "segway_ocp converged"),
                        ("ipopt", "IPOPT (same OCP)")):
        res = nm_mod.run_nmpc(p, road, duration=args.duration, speed=v, x0=x0, nmpc=builds[mode],
                              deadline=None if mode == "ipopt" else "dt")
        rows[label] = summary(res, p)
    if args.no_dompc:
        print("do-mpc: skipped (--no-dompc)")
    else:
        t0 = time.perf_counter()
        res = run_dompc(p, road, v, x0, args.duration, builds["rti"])
        if res is None:
            print("do-mpc: not installed (pip install do-mpc), column skipped")
        else:
            rows["do-mpc 5.x (collocation)"] = summary(res, p)
            print(f"do-mpc run (setup + loop): {time.perf_counter() - t0:.1f} s")
    ref_t = rows.get("do-mpc 5.x (collocation)", rows["IPOPT (same OCP)"])["median"]
    ref_c = rows["IPOPT (same OCP)"]["cost"]
    hdr = (f"{'controller':<26} {'median ms':>10} {'p95 ms':>8} {'max ms':>8} {'>dt':>4} {'cost':>10} "
           f"{'max|th| deg':>11} {'fell':>5} {'fallbk':>6} {'speed-up':>9} {'cost/IPOPT':>10}")
    print(hdr)
    print("-" * len(hdr))
    for name, r in rows.items():
        print(f"{name:<26} {r['median']:>10.3f} {r['p95']:>8.3f} {r['max']:>8.3f} {r['over_dt']:>4d} "
              f"{r['cost']:>10.4g} {r['max_theta']:>11.3f} {str(r['fell']):>5} {r['fallbacks']:>6d} "
              f"{ref_t / r['median']:>8.1f}x {r['cost'] / ref_c:>10.7f}")
    print(f"speed-up: median solve time of {'do-mpc' if 'do-mpc 5.x (collocation)' in rows else 'IPOPT'} / "
          "this one's; cost/IPOPT: closed-loop cost over the converged IPOPT loop's")
    if args.sweep:
        print()
        hdr = (f"{'class':<5} {'rti med':>8} {'rti max':>8} {'conv med':>8} {'conv max':>8} {'ipopt med':>9} "
               f"{'>dt rti/conv':>12} {'cost rti/ipopt':>14} {'cost conv/ipopt':>15} {'fell r/c/i':>10} "
               f"{'fallbk r/c':>10}")
        print(hdr)
        print("-" * len(hdr))
        for cls in sorted(class_table(p)):
            rd = road_of(cls)
            out = {m: summary(nm_mod.run_nmpc(p, rd, duration=args.duration, speed=v, x0=x0, nmpc=builds[m],
                                              deadline=None if m == "ipopt" else "dt"), p)
                   for m in ("rti", "converged", "ipopt")}
            ci = out["ipopt"]["cost"]
            print(f"{cls:<5} {out['rti']['median']:>8.3f} {out['rti']['max']:>8.3f} {out['converged']['median']:>8.3f} "
                  f"{out['converged']['max']:>8.3f} {out['ipopt']['median']:>9.2f} "
                  f"{out['rti']['over_dt']:>5d}/{out['converged']['over_dt']:<6d} "
                  f"{out['rti']['cost'] / ci:>14.7f} {out['converged']['cost'] / ci:>15.7f} "
                  f"{'/'.join('y' if out[m]['fell'] else 'n' for m in ('rti', 'converged', 'ipopt')):>10} "
                  f"{out['rti']['fallbacks']:>5d}/{out['converged']['fallbacks']:<5d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
