"""segway_ocp's NMPC beside IPOPT, do-mpc, rockit and the LQR, like for like, on scenarios where bounds and preview matter.

    python benchmarks/bench_nmpc.py --classes F H --speeds 20 --obstacles curb:0.04 --duration 4
    python benchmarks/bench_nmpc.py --quick                 # one class (F), 15 km/h, 3 s: a smoke run
    options: --problem transporter --classes D E F G H --speeds 10 20 --duration 5 --seed 0 --theta0 5
             --no-dompc --no-rockit --dompc-solver mumps|spral --rockit-solver fatrop|ipopt --no-jit-refs
             --check-stride 5 --anchor-duration S --json PATH

Like for like: every controller solves the same OCP (``nmpc.build_nmpc``'s: model.ode(problem, "smooth"),
N = 40, dt = 0.02 s, 4 RK4 steps per interval with the road held at each step's midpoint, the [nmpc] weights,
DLQR terminal cost, torque box, soft-theta penalty, our preview samples; see benchmarks/anchors/ for do-mpc and
rockit) from the one start state ``controllers.start_state(v, theta0)``, in one closed loop on the
switching-contact plant (1 ms RK4, input held over dt), over the same samples (the anchors run the whole
duration unless ``--anchor-duration`` says otherwise). The converged NLP solves (ours ``converged``, IPOPT on our
OCP, do-mpc's IPOPT, rockit's fatrop) share the NLP tolerance and iteration cap (``anchors.common.NLP_TOL``,
``NLP_MAX_ITER``) and one warm start (``anchors.common.warm_plan``: the previous plan shifted by one sample with a
DLQR step appended, primal only), and each runs with its own compile option: ours the compiled library, IPOPT on
our OCP and rockit CasADi's nlpsol JIT (``--no-jit-refs``: the VM), do-mpc on the VM (its ``compile_nlp`` is
not usable here; the output says so). The speed ratio is ours converged against each of them (``x conv``),
over the same samples; ours RTI (one QP per sample) is a different method and is set against the QP plugins
in ``benchmarks/bench_rti_qp.py``.

Controllers: ours RTI, ours converged, ours RTI with no preview (the library's ablation, defined once:
``run_nmpc(..., preview=False)``, the road ahead flat at the height under the wheel now, the maps'
``nmpc-nopreview``), IPOPT on our OCP (``mode="ipopt"``, no deadline), do-mpc, rockit, and the DLQR designed at
dt (``lqr.lqr_controller(..., dt=dt)``, clipped to the box).

Per run: samples, whole-step median / p99 / max [ms] (what the loop waits for, samples after the first; ours:
the whole compiled closed-loop sample call, the plant's RK4 steps over dt included), the solver call alone
(median; ours only for IPOPT), fallbacks, solver failures, overruns (> dt), closed-loop cost (SPEC section 6, one
evaluator, ``anchors.common.closed_loop_cost``), fell, max |theta|, the share of samples with an input at its
bound, ours' status counts. Ratios are taken inside one run (the machine is shared; absolute times are only
indicative). A reference that failed is reported as failed.

The objective check: on each sample of the IPOPT loop (every ``--check-stride``-th), ours converged and IPOPT
both solve the sample's OCP from the same DLQR guess; on samples where IPOPT's plan has an input at its bound,
the relative objective gap (one evaluator, ``anchors.common.ocp_objective``) must be <= 1e-6. Samples whose
IPOPT solve failed are counted and left out of the gap (a failed solve is no reference).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from anchors import common  # noqa: E402
from segway_ocp import Road, load_problem  # noqa: E402
from segway_ocp import nmpc as nm_mod  # noqa: E402
from segway_ocp.controllers import start_state  # noqa: E402
from segway_ocp.lqr import lqr_controller  # noqa: E402

OURS = ("rti", "converged", "nopreview", "ipopt")
#: "no preview" is the library's ablation, defined once: ``run_nmpc(..., preview=False)``, the controller told
#: that the road ahead is flat at the height under the wheel now (the maps' ``nmpc-nopreview``)
LABELS = {"rti": "ours RTI", "converged": "ours converged", "nopreview": "ours RTI, no preview",
          "ipopt": "IPOPT (our OCP)", "dompc": "do-mpc", "rockit": "rockit", "lqr": "DLQR"}
NLP_REFS = ("ipopt", "dompc", "rockit")  # the converged NLP solves ours converged is set against


def make_road(problem, spec: str, length: float, seed: int):
    """An ISO class letter or an obstacle spec ("curb:0.04"); None when this code cannot build it."""
    if hasattr(Road, "from_spec"):
        return Road.from_spec(spec, length, seed, problem=problem)
    if len(spec) == 1:
        return Road.iso8608(spec, length, seed=seed, problem=problem)
    return None


def from_sim(name, res) -> common.LoopResult:
    """Our run_nmpc SimResult as a LoopResult (its own step timing, fallbacks and failure counts).

    ``step_ms``: each compiled closed-loop sample call (the NMPC's step and the plant's RK4 steps over dt);
    ``solve_ms``: each IPOPT solve (mode ipopt), NaN otherwise."""
    st = res.stats
    step_ms = np.asarray(res.extra["step_ms"], float)  # the whole compiled sample call (plant steps included)
    solve_ms = np.asarray(res.extra.get("solve_ms", np.full(step_ms.size, np.nan)), float)  # IPOPT only
    return common.LoopResult(name=name, X=res.x, U=res.u[:, :-1], step_ms=step_ms, solve_ms=solve_ms,
                             fell=bool(res.fell),
                             failures=int(st.get("solver_failures", 0)), fallbacks=int(st.get("fallbacks", 0)),
                             overruns=int(st.get("overruns", 0)),
                             extra={"statuses": {k: v for k, v in (st.get("statuses") or {}).items() if v}})


def lqr_step(problem, speed, dt, lim):
    ctrl = lqr_controller(problem, speed, dt=dt)
    fn, c = ctrl.fn, ctrl.c

    def step(k, x, u_prev):
        t0 = time.perf_counter()
        x_ref = np.array([speed * k * dt, 0.0, 0.0, speed, 0.0, 0.0])  # sample.reference
        u = np.clip(np.asarray(fn(x, x_ref, c)).ravel(), -lim, lim)
        return u, 1e3 * (time.perf_counter() - t0), True

    return step


def summarise(r: common.LoopResult, d: common.OCPData, speed: float) -> dict:
    ms = r.step_ms[1:] if r.step_ms.size > 1 else r.step_ms
    sv = r.solve_ms[1:] if r.solve_ms.size > 1 else r.solve_ms
    q = lambda f, a: float(f(a)) if a.size and np.all(np.isfinite(a)) else None  # noqa: E731
    U = r.U
    return {"controller": r.name, "failed": r.failed or None, "samples": int(U.shape[1]),
            "step_ms_median": q(np.median, ms), "step_ms_p99": q(lambda a: np.percentile(a, 99), ms),
            "step_ms_max": q(np.max, ms), "solve_ms_median": q(np.median, sv), "fallbacks": r.fallbacks,
            "solver_failures": r.failures, "overruns": int(np.sum(ms > 1e3 * d.dt)),
            "closed_loop_cost": common.closed_loop_cost(d, r.X, U, speed) if U.size else None,
            "fell": bool(r.fell), "max_abs_theta_deg": float(np.degrees(np.max(np.abs(r.X[2])))),
            "torque_rms": float(np.sqrt(np.mean(np.sum(U**2, axis=0)))) if U.size else None,
            "statuses": (r.extra or {}).get("statuses"),
            "saturated_fraction": float(np.mean(np.any(np.abs(U) >= d.lim[:, None] * (1 - 1e-6), axis=0)))
            if U.size else None}


def objective_check(built, d, road, speed, ipopt_run: common.LoopResult, stride: int) -> dict:
    """Ours converged vs IPOPT on the samples of the IPOPT loop (same OCP, same guess): objective gaps."""
    conv, ipo = built["converged"], built["ipopt"]
    X, U = ipopt_run.X, ipopt_run.U
    rows = []
    for k in range(0, U.shape[1], stride):
        x = X[:, k]
        ref = np.array([speed * k * d.dt, speed])
        pv = d.preview(road, x[0], speed)
        u_prev = U[:, k - 1] if k else np.zeros(2)
        guess = np.asarray(conv.initial(x, ref, pv)).ravel()
        out = {}
        for name, nm in (("converged", conv), ("ipopt", ipo)):
            plan, status = solve_once(nm, x, ref, pv, guess, u_prev)
            out[name] = (status, ocp_obj(d, nm, plan, ref, speed, u_prev), nm.inputs(plan))
        active = bool(np.any(np.abs(out["ipopt"][2]) >= d.lim[:, None] * (1 - 1e-6)))
        ji, jc = out["ipopt"][1], out["converged"][1]
        rows.append({"k": k, "active": active, "gap": (jc - ji) / max(abs(ji), 1e-12),
                     "status_conv": out["converged"][0], "status_ipopt": out["ipopt"][0]})
    act = [r for r in rows if r["active"]]
    good = [r for r in act if r["status_ipopt"] == 0]  # a failed IPOPT solve is no reference
    gaps = np.array([r["gap"] for r in good])
    return {"samples": len(rows), "active_samples": len(act), "active_ipopt_ok": len(good),
            "max_rel_gap": float(np.max(gaps)) if good else None,
            "min_rel_gap": float(np.min(gaps)) if good else None,
            "over_1e-6": int(np.sum(gaps > 1e-6)) if good else 0,
            "conv_not_ok": sum(r["status_conv"] != 0 for r in good),
            "ipopt_not_ok": len(act) - len(good)}


def solve_once(nm, x, ref, pv, guess, u_prev):
    """One solve of a built NMPC -> (plan, status code; 0 = success): a tuple (u0, plan, status, info) from
    the single-module nmpc, a dict of named outputs from the nmpc package."""
    out = nm.solve(x, ref, pv, guess, np.asarray(u_prev, float))
    if isinstance(out, dict):
        return np.asarray(out["plan_out"], float).ravel(), int(out["status"])
    return np.asarray(out[1], float).ravel(), int(out[2])


def ocp_obj(d, nm, plan, ref, speed, u_prev) -> float:
    return common.ocp_objective(d, nm.states(plan), nm.inputs(plan), float(ref[0]), speed, u_prev)


def build_all(p, args, speeds):
    """Our three builds and the anchors, each once, each with its own compile option (``args.jit_refs``: CasADi's
    nlpsol JIT for IPOPT on our OCP and rockit; do-mpc's is not used, ``dompc_ocp.COMPILE``); build times and
    what was compiled printed (no preview is a run flag of the RTI build)."""
    built, notes, compiled = {}, [], {}
    ipopt_opts = {"ipopt.tol": common.NLP_TOL, "ipopt.max_iter": common.NLP_MAX_ITER,
                  **common.nlpsol_jit(args.jit_refs)}
    for mode in ("rti", "converged", "ipopt"):
        t0 = time.perf_counter()
        built[mode] = nm_mod.build_nmpc(p, speeds[0], mode=mode, **({"ipopt_options": ipopt_opts}
                                                                    if mode == "ipopt" else {}))
        notes.append(f"build {mode} {time.perf_counter() - t0:.1f} s")
    jit_txt = "CasADi nlpsol JIT (gcc " + " ".join(common.NLPSOL_JIT["jit_options"]["flags"]) + ")"
    for mode in ("rti", "converged"):
        compiled[mode] = ("our compiled library (gcc -O2 -march=native): the whole closed-loop sample" if
                          built[mode].compiled else "NOT compiled: CasADi's VM (gcc failed or jit off)")
    compiled["nopreview"] = compiled["rti"]
    compiled["ipopt"] = (jit_txt + "; called from the loop through a casadi.Callback") if args.jit_refs else "VM"
    compiled["lqr"] = "CasADi VM (one 2x6 gain)"
    d = common.ocp_data(built["rti"])
    anchors = {}
    if not args.no_dompc:
        anchors["dompc"] = _anchor("dompc", d, args, notes)
        from anchors import dompc_ocp
        compiled["dompc"] = dompc_ocp.COMPILE
    if not args.no_rockit:
        anchors["rockit"] = _anchor("rockit", d, args, notes)
        compiled["rockit"] = jit_txt if args.jit_refs else "VM (SX expanded)"
    return built, d, anchors, notes, compiled


def _anchor(name, d, args, notes):
    """Build one anchor; a failure to build is kept as its message (reported, never replaced)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if name == "dompc":
            from anchors import dompc_ocp as mod
            opt = {"linear_solver": args.dompc_solver}
        else:
            from anchors import rockit_ocp as mod
            opt = {"solver": args.rockit_solver, "jit": args.jit_refs}
        why = mod.available()
        if not why and getattr(d.problem, "motor", None) is not None:
            why = "not set up: the anchors do not carry the motor's envelope rows of this problem"
        if why:
            notes.append(f"{name}: {why}")
            return why
        t0 = time.perf_counter()
        try:
            loop = mod.build(d, **opt)
        except Exception as exc:  # noqa: BLE001 - reported as failed
            msg = f"{name} failed to build: {type(exc).__name__}: {str(exc).splitlines()[0][:160]}"
            notes.append(msg)
            return msg
        notes.append(f"build {name} ({', '.join(f'{k}={v}' for k, v in opt.items())}) "
                     f"{time.perf_counter() - t0:.1f} s")
        return loop


def run_scenario(p, spec, v_kmh, args, built, d, anchors):
    v = v_kmh / 3.6
    road = make_road(p, spec, v * args.duration * 1.2 + 30.0, args.seed)
    if road is None:
        return None
    x0 = start_state(v, math.radians(args.theta0))
    rows, runs = {}, {}
    for key in OURS:
        res = nm_mod.run_nmpc(p, road, duration=args.duration, speed=v, x0=x0,
                              nmpc=built["rti" if key == "nopreview" else key], preview=key != "nopreview",
                              deadline=None if key == "ipopt" else "dt")
        runs[key] = from_sim(LABELS[key], res)
    runs["lqr"] = common.run_loop(LABELS["lqr"], d, road, v, x0, args.duration, lqr_step(p, v, d.dt, d.lim))
    t_anchor = args.duration if args.anchor_duration is None else min(args.anchor_duration, args.duration)
    for key, loop in anchors.items():
        if isinstance(loop, str):
            runs[key] = common.LoopResult(name=LABELS[key], X=x0.reshape(6, 1), U=np.zeros((2, 0)),
                                          step_ms=np.zeros(0), solve_ms=np.zeros(0), fell=False, failed=loop)
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            runs[key] = common.run_loop(LABELS[key], d, road, v, x0, t_anchor, loop(road, v))
    conv = runs["converged"]
    for key, r in runs.items():
        rows[key] = summarise(r, d, v)
        m = min(r.step_ms.size, conv.step_ms.size)  # both over the samples both ran (a loop may fall earlier)
        if m > 1:  # the like-for-like ratio: this controller's median / ours converged's, the same samples
            rows[key]["conv_step_ms_median_same_samples"] = float(np.median(conv.step_ms[1:m]))
            rows[key]["step_ms_median_same_samples"] = float(np.median(r.step_ms[1:m]))
        m = r.step_ms.size
        if key in anchors and m and m < runs["ipopt"].U.shape[1]:  # IPOPT's cost over the same samples
            ri = runs["ipopt"]
            rows[key]["ipopt_cost_same_samples"] = common.closed_loop_cost(d, ri.X[:, :m + 1], ri.U[:, :m], v)
    check = objective_check(built, d, road, v, runs["ipopt"], args.check_stride)
    return {"road": spec, "speed_kmh": v_kmh, "rows": rows, "objective_check": check}


def fmt(x, f="{:.3f}"):
    return "-" if x is None else f.format(x)


def print_scenario(sc):
    rows = sc["rows"]
    ci = rows["ipopt"]["closed_loop_cost"] if not rows["ipopt"]["fell"] else None
    print(f"\n== road {sc['road']}, {sc['speed_kmh']:g} km/h ==")
    hdr = (f"{'controller':<22} {'n':>4} {'med ms':>8} {'p99 ms':>8} {'max ms':>8} {'solve':>8} {'fb':>4} "
           f"{'fail':>4} {'>dt':>4} {'cost':>9} {'cost/IPOPT':>10} {'fell':>5} {'max|th|':>7} {'sat':>5} "
           f"{'x conv':>8}  statuses")
    print(hdr)
    print("-" * len(hdr))
    for key, r in rows.items():
        if r["failed"]:
            print(f"{r['controller']:<22} FAILED: {r['failed']}")
            continue
        c_ref = r.get("ipopt_cost_same_samples", ci)
        ratio = (r["closed_loop_cost"] / c_ref) if (c_ref and not r["fell"]) else None
        t_ref = r.get("conv_step_ms_median_same_samples")
        t_own = r.get("step_ms_median_same_samples")
        slow = (t_own / t_ref) if (t_ref and t_own) else None
        st = ",".join(f"{k}:{v}" for k, v in (r.get("statuses") or {}).items()) or "-"
        print(f"{r['controller']:<22} {r['samples']:>4d} {fmt(r['step_ms_median']):>8} {fmt(r['step_ms_p99']):>8} "
              f"{fmt(r['step_ms_max']):>8} {fmt(r['solve_ms_median']):>8} {r['fallbacks']:>4d} "
              f"{r['solver_failures']:>4d} {r['overruns']:>4d} {fmt(r['closed_loop_cost'], '{:.4g}'):>9} "
              f"{fmt(ratio, '{:.4f}'):>10} {str(r['fell']):>5} {r['max_abs_theta_deg']:>7.2f} "
              f"{fmt(r['saturated_fraction'], '{:.2f}'):>5} {fmt(slow, '{:.1f}x'):>8}  {st}")
    c = sc["objective_check"]
    print(f"objective check (converged vs IPOPT, same guess): {c['samples']} samples, {c['active_samples']} with "
          f"a bound active, {c.get('active_ipopt_ok', '?')} of them with IPOPT ok; on those: rel. gap max "
          f"{fmt(c['max_rel_gap'], '{:.2e}')}, min {fmt(c['min_rel_gap'], '{:.2e}')}, "
          f"{c['over_1e-6']} over 1e-6; not ok: converged {c['conv_not_ok']}, IPOPT {c['ipopt_not_ok']}")


def goals(scen: list[dict], dt_ms: float) -> list[tuple[str, bool | None, str]]:
    """Issue 21's figures (goal or measured only), each (text, met (None: no goal or not measured), figures)."""
    out = []
    R = lambda key: [s["rows"][key] for s in scen]  # noqa: E731
    ok = lambda rs: [r for r in rs if not r["failed"] and r["step_ms_median"] is not None]  # noqa: E731
    chk = [s["objective_check"] for s in scen]
    n_act = sum(c.get("active_ipopt_ok", c["active_samples"]) for c in chk)
    worst = max((c["max_rel_gap"] for c in chk if c["max_rel_gap"] is not None), default=None)
    bad = sum(c["over_1e-6"] + c["conv_not_ok"] for c in chk)
    out.append(("converged objective within 1e-6 of IPOPT on every active-bound sample",
                (bad == 0) if n_act else None, f"{n_act} active samples with IPOPT ok, {bad} over 1e-6 or "
                f"converged not ok, worst gap {fmt(worst, '{:.2e}')}"))
    rti = ok(R("rti"))
    mx = max(r["step_ms_max"] for r in rti)
    out.append(("RTI: no step over dt", mx <= dt_ms, f"max step {mx:.3f} ms (dt {dt_ms:g} ms)"))
    for key in NLP_REFS:  # like for like: ours converged against each converged NLP solve, same samples
        sp = [s["rows"][key]["step_ms_median_same_samples"] / s["rows"][key]["conv_step_ms_median_same_samples"]
              for s in scen if key in s["rows"] and not s["rows"][key]["failed"]
              and s["rows"][key].get("step_ms_median_same_samples")
              and s["rows"][key].get("conv_step_ms_median_same_samples")]
        failed = [s for s in scen if s["rows"][key]["failed"]] if all(key in s["rows"] for s in scen) else scen
        txt = (f"min {min(sp):.0f}x, median {np.median(sp):.0f}x, max {max(sp):.0f}x over {len(sp)} runs"
               if sp else "not measured")
        if failed:
            txt += f"; {len(failed)} runs failed or not run"
        out.append((f"{LABELS[key]} median step / ours converged's (measured, no goal)", None, txt))
    falls = {k: sum(r["fell"] for r in R(k)) for k in ("rti", "nopreview", "lqr")}
    out.append(("with preview the NMPC falls in fewer runs than without and than the LQR",
                falls["rti"] < falls["nopreview"] and falls["rti"] < falls["lqr"],
                f"falls: RTI {falls['rti']}, RTI no preview {falls['nopreview']}, DLQR {falls['lqr']} "
                f"of {len(scen)} runs"))
    return out


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="transporter")
    ap.add_argument("--classes", nargs="+", default=list("DEFGH"))
    ap.add_argument("--obstacles", nargs="*", default=["curb:0.04"], help="obstacle specs (skipped when the "
                    "code cannot build them)")
    ap.add_argument("--speeds", nargs="+", type=float, default=[10.0, 20.0], help="[km/h]")
    ap.add_argument("--duration", type=float, default=5.0, help="[s] per run")
    ap.add_argument("--anchor-duration", type=float, default=None, help="[s] do-mpc and rockit run the first "
                    "this many seconds of each scenario (default: the whole --duration, as every other controller); "
                    "every ratio is against ours converged over the same samples")
    ap.add_argument("--no-jit-refs", dest="jit_refs", action="store_false", help="IPOPT on our OCP and rockit "
                    "on CasADi's VM instead of CasADi's nlpsol JIT")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--theta0", type=float, default=5.0, help="start tilt [deg]")
    ap.add_argument("--quick", action="store_true", help="class F only, 15 km/h, 3 s, no obstacle")
    ap.add_argument("--no-dompc", action="store_true")
    ap.add_argument("--no-rockit", action="store_true")
    ap.add_argument("--dompc-solver", default="mumps", choices=("mumps", "spral"))
    ap.add_argument("--rockit-solver", default="fatrop", choices=("fatrop", "ipopt"))
    ap.add_argument("--check-stride", type=int, default=5, help="objective check on every n-th sample")
    ap.add_argument("--json", default=None, help="write every figure to this file")
    args = ap.parse_args(argv)
    if args.quick:
        args.classes, args.speeds, args.duration, args.obstacles = ["F"], [15.0], 3.0, []
    for name, val, lo in (("--duration", args.duration, 0.1), ("--check-stride", args.check_stride, 1)):
        if not (math.isfinite(val) and val >= lo):
            ap.error(f"{name} {val} is not allowed; expected a number >= {lo}")
    if any(not (1.0 <= s <= 60.0) for s in args.speeds):
        ap.error(f"--speeds {args.speeds} is not allowed; expected speeds in [1, 60] km/h")
    return args


def main(argv=None) -> int:
    args = parse(argv)
    t_all = time.perf_counter()
    p = load_problem(args.problem)
    speeds = [s / 3.6 for s in args.speeds]
    built, d, anchors, notes, compiled = build_all(p, args, speeds)
    law = getattr(getattr(p, "contact", None), "road_force", "vertical (this code has no road_force)")
    print(f"problem {p.name} (road force: {law}); N = {d.N}, dt = {d.dt:g} s, RK4 {d.n_sub} x "
          f"{1e3 * d.dt / d.n_sub:g} ms per interval; start state start_state(v, {args.theta0:g} deg); "
          f"{args.duration:g} s runs, seed {args.seed}")
    print("; ".join(notes))
    print(f"same for every NLP solve: NLP tolerance {common.NLP_TOL:g} (IPOPT's and fatrop's tol; ours converged: "
          f"its KKT test 1e-8 (1 + |f|) or its step test), at most {common.NLP_MAX_ITER} iterations (ours: 20 SQP), "
          "warm start = the previous plan shifted by one sample with a DLQR step appended (primal only)")
    print("compiled:")
    for key, txt in compiled.items():
        print(f"  {LABELS[key]:<22} {txt}")
    scen, skipped = [], []
    for spec in list(args.classes) + list(args.obstacles):
        for v_kmh in args.speeds:
            sc = run_scenario(p, spec, v_kmh, args, built, d, anchors)
            if sc is None:
                skipped.append(spec)
                break
            print_scenario(sc)
            sys.stdout.flush()
            scen.append(sc)
    if skipped:
        print(f"\nnot run (this code cannot build the road): {', '.join(skipped)}")
    print("\n== issue 21 figures, ratios within this run ==")
    gl = goals(scen, 1e3 * d.dt)
    for text, met, fig in gl:
        print(f"  [{'MET' if met else ('-' if met is None else 'NOT MET')}] {text}: {fig}")
    print("columns: n = samples run; med/p99/max = whole controller step (what the loop waits for; ours: the "
          "whole compiled closed-loop sample, the plant's RK4 steps included), samples after the first; solve = "
          "the solver call alone (ours: IPOPT only); fb = fallback samples; fail = samples whose solve did not "
          "report success (rockit: its plan not feasible, its flag is not exposed); sat = share of samples with "
          "an applied input at its bound; cost = SPEC 6 closed-loop cost (dt-weighted OCP stage cost), cost/IPOPT "
          "against IPOPT's over the same samples; x conv = median step / ours converged's over the same samples; "
          "statuses = ours' SolveStatus counts. "
          f"wall {time.perf_counter() - t_all:.0f} s")
    if args.json:
        rec = {"problem": p.name, "road_force": str(law), "args": vars(args), "notes": notes, "compiled": compiled,
               "scenarios": scen,
               "goals": [{"goal": t, "met": m, "measured": f} for t, m, f in gl]}
        folder = os.path.dirname(os.path.abspath(args.json))
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(rec, fh, indent=1, default=float)
        os.replace(tmp, args.json)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
