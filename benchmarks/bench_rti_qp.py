"""Ours RTI (the hand-written Riccati QP) against RTIs built from CasADi's QP plugins, on the same linearisation.

    python benchmarks/bench_rti_qp.py --classes F H --speeds 20 --obstacles curb:0.04 --duration 4
    options: --problem transporter --seed 0 --theta0 5 --plugins hpipm daqp osqp --codegen --json PATH

What is compared. Every sample's QP is the one our RTI solves: the Gauss-Newton QP of the OCP at the warm start
(``nmpc.ocp.OCP.qp_data`` at our shifted plan, the same Function our solve is built from), in the step of the
augmented stage state z_k = (dx_k, du_{k-1}) and the input step du_k. For CasADi's ``conic`` it is written once
as a sparse QP in w = [z_0, du_0, z_1, du_1, ..., z_N] with the rows in HPIPM's order (per stage the shooting gap
A_k z_k + B_k du_k - z_{k+1} = -c_k, then the stage's general rows), z_0 fixed by its bounds, the input box as
bounds; the matrices come from one compiled Function (our library's gcc flags). An RTI with a plugin is then:
that Function, the plugin's solve, plan + step (the full step, inputs clipped to the box's round-off, as ours).

Per scenario, one closed loop per driver (ours, then each plugin: its own plan applied, its own linearisations,
so each has its own closed-loop cost); on every sample of every loop all the RTIs solve that sample's QP (the same
data) and are timed. The first sample is ours' converged solve for every loop (the same start; not in the
figures). A failed RTI solve replays the shifted plan's first input (its plan kept), as our controller does for
up to five samples. Figures: whole RTI solve median / p99 [ms] over the samples after the first (ours: the
compiled solve Function, linearisation + Riccati QP + update; a plugin: the compiled linearisation + the plugin
call + the update), the QP alone (a plugin: its call; ours: its RTI less the same linearisation alone, compiled
the same way), status counts, the QP objective's gap to ours' (relative), max |du - du_ours| [N m], the
plugins' constraint violation, the share of samples with an input of ours' QP solution at its bound, and per
driver the closed-loop cost (SPEC section 6), fell, failed solves.

Code generation (``--codegen``, opt-in): each plugin's whole RTI (linearisation, plugin call, update) as one
generated C Function linked against the plugin's library; where CasADi or gcc refuse, the output says so. On
the machine it was written on all three generated, compiled and loaded, and the first call crashed the process
(segmentation fault, not investigated), so by default the plugins run through their CasADi call (the solver's
compiled C inside, a Python call around it, the QP data from the compiled Function). Tolerances: ours 1e-8 (``qp_tol``); the
plugins are asked for 1e-8 in their own measures (``PLUGINS``). Ratios are taken inside one run (the machine is
shared: absolute times are only indicative).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import casadi as ca
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from anchors import common  # noqa: E402
from segway_ocp import Road, load_problem  # noqa: E402
from segway_ocp import nmpc as nm_mod  # noqa: E402
from segway_ocp._casadi import compile_library, dense_call  # noqa: E402
from segway_ocp.controllers import start_state  # noqa: E402
from segway_ocp.nmpc.build import prediction_problem  # noqa: E402
from segway_ocp.nmpc.ocp import NU, NX, OCP  # noqa: E402

NZ = NX + NU  # the augmented stage state (dx, du_prev)
TOL = 1e-8
#: each plugin's options (tolerance 1e-8 in its own measures) and the libraries its generated code links
PLUGINS = {
    "hpipm": ({"hpipm": {"mode": "robust", "iter_max": 100, "res_g_max": TOL, "res_b_max": TOL, "res_d_max": TOL,
                         "res_m_max": TOL}}, ["hpipm", "blasfeo"]),
    "daqp": ({"daqp": {"primal_tol": TOL, "dual_tol": TOL}}, ["daqp"]),
    "osqp": ({"osqp": {"eps_abs": TOL, "eps_rel": TOL, "max_iter": 20000, "polish": True, "verbose": False},
              "warm_start_primal": True}, ["osqp"]),
}


def qp_functions(nm):
    """Two Functions of (x0, ref, preview, plan, u_prev), compiled into one library as ours: ``lin`` (the
    Riccati QP's data, what our RTI computes before its QP) and ``asm`` (the same QP as conic's H, g, A, lba,
    uba, lbx, ubx; module notes)."""
    ocp = OCP(prediction_problem(nm.problem), nm.options, {"K": nm.K, "P": nm.P})
    syms = ocp.symbols()
    data, _, _, _ = ocp.qp_data(*syms)
    keys = [k for k in data if k != "u_init"]
    lin = ca.Function("bench_qp_lin", list(syms), [data[k] for k in keys])
    asm = ca.Function("bench_qp_asm", list(syms), list(_assemble(ocp, data)),
                      ["x0", "ref", "preview", "plan", "u_prev"], ["h", "g", "a", "lba", "uba", "lbx", "ubx"])
    (lin_c, asm_c), compiled = compile_library([lin, asm], prefix="bench_rti_qp")
    return ocp, dense_call(lin_c), asm_c, asm, compiled  # lin called as ours is (dense outputs, no DM built)


def _assemble(ocp, data):
    """The RTI QP as conic's data in w = [z_0, du_0, ..., z_N] (module notes)."""
    N, nc = ocp.N, ocp.nc
    nw = N * (NZ + NU) + NZ
    blocks, grads, rows, lba, uba = [], [], [], [], []
    for k in range(N):
        Q, S = data["Q"][:, k * NZ:(k + 1) * NZ], data["S"][:, k * NZ:(k + 1) * NZ]
        blocks.append(ca.blockcat([[Q, S.T], [S, data["R"][:, k * NU:(k + 1) * NU]]]))
        grads += [data["q"][:, k], data["r"][:, k]]
        off = k * (NZ + NU)
        rows.append(ca.horzcat(ca.MX(NZ, off), data["A"][:, k * NZ:(k + 1) * NZ], data["B"][:, k * NU:(k + 1) * NU],
                               ca.MX(-ca.DM.eye(NZ)), ca.MX(NZ, nw - off - 2 * NZ - NU)))
        lba.append(-data["c"][:, k])
        uba.append(-data["c"][:, k])
        if nc:  # the stage's general rows C z + D du <= d
            rows.append(ca.horzcat(ca.MX(nc, off), data["C"][:, k * NZ:(k + 1) * NZ],
                                   data["D"][:, k * NU:(k + 1) * NU], ca.MX(nc, nw - off - NZ - NU)))
            lba.append(-ca.inf * ca.MX.ones(nc))
            uba.append(data["d"][:, k])
    blocks.append(data["QN"])
    grads.append(data["qN"])
    inf = ca.inf * ca.MX.ones(NZ)
    lbx = [data["x0"]] + sum(([data["lb"][:, k], -inf] for k in range(N)), [])
    ubx = [data["x0"]] + sum(([data["ub"][:, k], inf] for k in range(N)), [])
    return (ca.diagcat(*blocks), ca.vertcat(*grads), ca.vertcat(*rows), ca.vertcat(*lba), ca.vertcat(*uba),
            ca.vertcat(*lbx), ca.vertcat(*ubx))


def make_conic(name, asm, N, nc):
    """The plugin's conic on the assembly's sparsity (hpipm told the stage structure)."""
    opts, _ = PLUGINS[name]
    opts = {**opts, "error_on_fail": False, "print_time": False}
    if name == "hpipm":
        opts.update({"N": N, "nx": [NZ] * (N + 1), "nu": [NU] * N + [0], "ng": [nc] * N + [0]})
    return ca.conic("bench_" + name, name, {"h": asm.sparsity_out(0), "a": asm.sparsity_out(2)}, opts)


def w_to_plan(nm, plan, w):
    """plan + the QP's step w (the full step, inputs clipped to the box's round-off) -> the new plan."""
    N, lim = nm.horizon, np.asarray(nm.limits, float)
    blk = np.asarray(w, float).ravel()
    Z = np.column_stack([blk[k * (NZ + NU):k * (NZ + NU) + NZ] for k in range(N)] + [blk[-NZ:]])
    DU = np.column_stack([blk[k * (NZ + NU) + NZ:(k + 1) * (NZ + NU)] for k in range(N)])
    X, U = nm.states(plan) + Z[:NX], np.clip(nm.inputs(plan) + DU, -lim[:, None], lim[:, None])
    return np.concatenate([X.ravel(order="F"), U.ravel(order="F")])


def plan_to_w(nm, plan, new_plan):
    """The step (new_plan - plan) written as the QP's w (z_k = (dx_k, du_{k-1}), du_{-1} = 0)."""
    N = nm.horizon
    DX, DU = nm.states(new_plan) - nm.states(plan), nm.inputs(new_plan) - nm.inputs(plan)
    DUp = np.hstack([np.zeros((NU, 1)), DU])
    parts = []
    for k in range(N):
        parts += [DX[:, k], DUp[:, k], DU[:, k]]
    return np.concatenate(parts + [DX[:, N], DUp[:, N]])


def codegen(name, asm_raw, conic, nm):
    """One generated C Function (x0, ref, preview, plan, u_prev) -> w: the assembly and the plugin's call, linked
    against the plugin's library; (Function, '') or (None, why not)."""
    syms = [ca.MX.sym(asm_raw.name_in(i), asm_raw.sparsity_in(i)) for i in range(asm_raw.n_in())]
    h, g, a, lba, uba, lbx, ubx = asm_raw(*syms)
    w = conic(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)["x"]
    fn = ca.Function("bench_cg_" + name, syms, [w])
    libdir = os.path.dirname(ca.__file__)
    folder = tempfile.mkdtemp(prefix="bench_cg_")
    try:
        gen = ca.CodeGenerator("cg.c", {"with_header": False})
        gen.add(fn)
        gen.generate(folder + os.sep)
    except Exception as exc:  # noqa: BLE001 - CasADi refused: reported
        return None, f"CasADi does not generate code for it ({str(exc).splitlines()[-1][:100]})"
    libs = [f"-l{x}" for x in PLUGINS[name][1]]
    cmd = ["gcc", "-O2", "-march=native", "-shared", "-fPIC", "-I" + os.path.join(libdir, "include"),
           "-o", os.path.join(folder, "cg.so"), os.path.join(folder, "cg.c"), "-L" + libdir, *libs,
           "-Wl,-rpath," + libdir, "-lm"]
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode:
        first = next((ln for ln in run.stderr.splitlines() if "error" in ln), run.stderr[:100])
        return None, f"gcc failed on the generated code ({first.split(folder)[-1][:120]})"
    try:
        ext = ca.external(fn.name(), os.path.join(folder, "cg.so"))
    except Exception as exc:  # noqa: BLE001
        return None, f"the generated library does not load ({str(exc).splitlines()[-1][:100]})"
    return ext, ""


class Variants:
    """Every RTI on one sample's data: ours, each plugin (its CasADi call), each plugin code-generated."""

    def __init__(self, nm, plugins, use_codegen: bool):
        self.nm = nm
        self.ocp, self.lin, self.asm, asm_raw, self.compiled = qp_functions(nm)
        self.conics, self.failed = {}, {}
        for p in plugins:  # a plugin that cannot be set up is reported as failed, never replaced
            try:
                self.conics[p] = make_conic(p, asm_raw, nm.horizon, self.ocp.nc)
            except Exception as exc:  # noqa: BLE001
                self.failed[p] = f"FAILED to set up: {' '.join(str(exc).split())[-160:]}"
        plugins = list(self.conics)
        self.cg, self.cg_why = {}, dict(self.failed)
        for p in plugins:
            fn, why = codegen(p, asm_raw, self.conics[p], nm) if use_codegen else (None, "not code-generated (--codegen not given: the generated code crashed on its first call here)")
            if fn is not None:
                self.cg[p] = fn
            self.cg_why[p] = why or "code-generated"
        self.names = ["ours"] + list(plugins) + [p + " (codegen)" for p in self.cg]

    def solve_all(self, xk, ref, pv, guess, u_prev) -> dict:
        """name -> (new plan, ok, whole ms, QP ms, w, violation); the linearisation alone timed as 'lin'."""
        nm, out = self.nm, {}
        t0 = time.perf_counter()
        o = nm.solve(xk, ref, pv, guess, u_prev)
        t_ours = 1e3 * (time.perf_counter() - t0)
        t0 = time.perf_counter()
        self.lin(xk, ref, pv, guess, u_prev)
        t_lin = 1e3 * (time.perf_counter() - t0)
        plan_o = np.asarray(o["plan_out"], float)
        out["ours"] = (plan_o, o["status"] == 0, t_ours, t_ours - t_lin, plan_to_w(nm, guess, plan_o), 0.0)
        t0 = time.perf_counter()
        qd = self.asm(xk, ref, pv, guess, u_prev)
        t_asm = 1e3 * (time.perf_counter() - t0)
        H, g, A, lba, uba, lbx, ubx = qd
        for p, S in self.conics.items():
            t0 = time.perf_counter()
            r = S(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=0)
            t_qp = 1e3 * (time.perf_counter() - t0)
            w = np.asarray(r["x"], float).ravel()
            t0 = time.perf_counter()
            new = w_to_plan(nm, guess, w)
            t_up = 1e3 * (time.perf_counter() - t0)
            ok = bool(S.stats().get("success", False)) and np.all(np.isfinite(w))
            out[p] = (new, ok, t_asm + t_qp + t_up, t_qp, w, _violation(qd, w))
        for p, fn in self.cg.items():
            t0 = time.perf_counter()
            w = np.asarray(fn(xk, ref, pv, guess, u_prev), float).ravel()
            new = w_to_plan(nm, guess, w)
            t = 1e3 * (time.perf_counter() - t0)
            out[p + " (codegen)"] = (new, out[p][1] and np.all(np.isfinite(w)), t, float("nan"), w, _violation(qd, w))
        out["lin"] = t_lin
        out["qp"] = qd
        return out


def _violation(qd, w) -> float:
    """Max violation of the QP's rows and bounds by w."""
    aw = np.asarray(ca.DM(qd[2]).full()) @ w
    lba, uba, lbx, ubx = (np.asarray(ca.DM(v).full()).ravel() for v in qd[3:])
    return float(max(np.max(np.maximum(lba - aw, 0), initial=0), np.max(np.maximum(aw - uba, 0), initial=0),
                     np.max(np.maximum(lbx - w, 0)), np.max(np.maximum(w - ubx, 0))))


def qp_objective(qd, w) -> float:
    """1/2 w' H w + g' w of the sample's QP."""
    H, g = np.asarray(ca.DM(qd[0]).full()), np.asarray(qd[1], float).ravel()
    return float(0.5 * w @ H @ w + g @ w)


def run_driver(var: Variants, d, road, v, x0, duration, driver: str):
    """One closed loop whose applied input is ``driver``'s RTI; every RTI solves each sample's QP (module notes).
    Returns (LoopResult, per-sample records)."""
    nm, recs, st = var.nm, [], {"plan": None}
    lim = np.asarray(nm.limits, float)

    def step(k, xk, u_prev):
        pv = d.preview(road, xk[0], v)
        ref = np.array([v * k * d.dt, v])
        guess = common.warm_plan(d, st["plan"], xk, ref[0], v, pv)
        if k == 0:  # the same converged start for every loop
            o = nm.first(xk, ref, pv, guess, u_prev)
            st["plan"] = np.asarray(o["plan_out"], float)
            return nm.inputs(st["plan"])[:, 0], float("nan"), o["status"] == 0
        out = var.solve_all(xk, ref, pv, guess, u_prev)
        rec = _record(var, out, lim)
        recs.append(rec)
        plan, ok = out[driver][0], out[driver][1]
        st["plan"] = plan if ok else guess  # a failed solve: the shifted plan is replayed
        return nm.inputs(st["plan"])[:, 0], out[driver][2], ok

    res = common.run_loop(driver, d, road, v, x0, duration, step)
    return res, recs


def _record(var: Variants, out: dict, lim) -> dict:
    """One sample: per RTI its ms, QP ms, ok, QP objective gap to ours, max |du - du_ours|, violation."""
    qd = out["qp"]
    w0 = out["ours"][4]
    j0 = qp_objective(qd, w0)
    U0 = var.nm.inputs(out["ours"][0])
    rec = {"lin_ms": out["lin"], "active": bool(np.any(np.abs(U0) >= lim[:, None] * (1 - 1e-6)))}
    for name in var.names:
        plan, ok, ms, qp_ms, w, viol = out[name]
        du = float(np.max(np.abs(var.nm.inputs(plan) - U0)))
        gap = (qp_objective(qd, w) - j0) / max(abs(j0), 1e-12)
        rec[name] = {"ms": ms, "qp_ms": qp_ms, "ok": bool(ok), "gap": gap, "du": du, "viol": viol}
    return rec


def summarise(var: Variants, recs: list[dict]) -> dict:
    """Per RTI over the records (all loops of a scenario): time median / p99, QP median, fails, gaps."""
    q = lambda a, p: float(np.percentile(a, p)) if len(a) else None  # noqa: E731
    rows = {}
    for name in var.names:
        r = [x[name] for x in recs]
        ms, qp = np.array([x["ms"] for x in r]), np.array([x["qp_ms"] for x in r])
        rows[name] = {"samples": len(r), "ms_median": q(ms, 50), "ms_p99": q(ms, 99),
                      "qp_ms_median": q(qp[np.isfinite(qp)], 50), "qp_ms_p99": q(qp[np.isfinite(qp)], 99),
                      "not_ok": int(sum(not x["ok"] for x in r)),
                      "gap_max": max((x["gap"] for x in r), default=None),
                      "gap_min": min((x["gap"] for x in r), default=None),
                      "du_max": max((x["du"] for x in r), default=None),
                      "viol_max": max((x["viol"] for x in r), default=None)}
    rows["_"] = {"samples": len(recs), "active_share": float(np.mean([x["active"] for x in recs])) if recs else None,
                 "lin_ms_median": q(np.array([x["lin_ms"] for x in recs]), 50)}
    return rows


def scenario(p, spec, v_kmh, args, var, d):
    """All the loops of one scenario (one per driver) and their figures."""
    v = v_kmh / 3.6
    road = Road.from_spec(spec, v * args.duration * 1.2 + 30.0, args.seed, problem=p)
    x0 = start_state(v, math.radians(args.theta0))
    loops, recs = {}, []
    for driver in ["ours"] + list(var.conics):
        res, rr = run_driver(var, d, road, v, x0, args.duration, driver)
        recs += rr
        loops[driver] = {"samples": int(res.U.shape[1]), "fell": bool(res.fell), "failed": res.failed or None,
                         "not_ok": int(res.failures), "closed_loop_cost": common.closed_loop_cost(d, res.X, res.U, v)
                         if res.U.size else None}
    return {"road": spec, "speed_kmh": v_kmh, "rtis": summarise(var, recs), "loops": loops}


def fmt(x, f="{:.3f}"):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f.format(x)


def print_scenario(sc, var: Variants):
    r, lp = sc["rtis"], sc["loops"]
    print(f"\n== road {sc['road']}, {sc['speed_kmh']:g} km/h: {r['_']['samples']} samples (all loops), an input of "
          f"ours' QP solution at its bound on {100 * r['_']['active_share']:.0f} % of them; linearisation alone "
          f"{fmt(r['_']['lin_ms_median'])} ms (median) ==")
    hdr = (f"{'RTI':<18} {'med ms':>8} {'p99 ms':>8} {'QP med':>8} {'QP p99':>8} {'x ours':>7} {'not ok':>6} "
           f"{'QP obj gap max':>14} {'max|du-ours|':>12} {'viol max':>9} | {'own loop: cost':>14} {'fell':>5} "
           f"{'fails':>5}")
    print(hdr)
    print("-" * len(hdr))
    t0 = r["ours"]["ms_median"]
    for name in var.names:
        x = r[name]
        own = lp.get(name)
        tail = (f"{fmt(own['closed_loop_cost'], '{:.4g}'):>14} {str(own['fell']):>5} {own['not_ok']:>5d}" if own
                else f"{'-':>14} {'-':>5} {'-':>5}")
        print(f"{name:<18} {fmt(x['ms_median']):>8} {fmt(x['ms_p99']):>8} {fmt(x['qp_ms_median']):>8} "
              f"{fmt(x['qp_ms_p99']):>8} {fmt(x['ms_median'] / t0 if t0 else None, '{:.1f}x'):>7} {x['not_ok']:>6d} "
              f"{fmt(x['gap_max'], '{:.1e}'):>14} {fmt(x['du_max'], '{:.1e}'):>12} {fmt(x['viol_max'], '{:.1e}'):>9} "
              f"| {tail}")


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="transporter")
    ap.add_argument("--classes", nargs="+", default=["F", "H"])
    ap.add_argument("--obstacles", nargs="*", default=["curb:0.04"])
    ap.add_argument("--speeds", nargs="+", type=float, default=[20.0], help="[km/h]")
    ap.add_argument("--duration", type=float, default=4.0, help="[s] per loop")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--theta0", type=float, default=5.0, help="start tilt [deg]")
    ap.add_argument("--plugins", nargs="+", default=list(PLUGINS), choices=list(PLUGINS))
    ap.add_argument("--codegen", action="store_true", help="also run each plugin's whole RTI as generated C (on "
                    "this machine it generated, compiled and loaded for all three, then crashed the process with a "
                    "segmentation fault on the first call: opt-in until that is understood)")
    ap.add_argument("--json", default=None, help="write every figure to this file")
    args = ap.parse_args(argv)
    if not (math.isfinite(args.duration) and args.duration >= 0.1):
        ap.error(f"--duration {args.duration} is not allowed; expected a number >= 0.1")
    return args


def main(argv=None) -> int:
    args = parse(argv)
    t_all = time.perf_counter()
    p = load_problem(args.problem)
    nm = nm_mod.build_nmpc(p, args.speeds[0] / 3.6, mode="rti")
    var = Variants(nm, args.plugins, args.codegen)
    d = common.ocp_data(nm)
    print(f"problem {p.name}; N = {nm.horizon}, dt = {nm.dt:g} s; QP: {nm.horizon * (NZ + NU) + NZ} variables, "
          f"{nm.horizon * (NZ + var.ocp.nc)} rows; ours compiled: {nm.compiled}, the plugins' QP data compiled: "
          f"{var.compiled}; tolerance 1e-8 (each in its own measure); {args.duration:g} s loops, seed {args.seed}")
    for name in args.plugins:
        print(f"  {name}: {var.cg_why[name]}")
    scen = []
    for spec in list(args.classes) + list(args.obstacles):
        for v_kmh in args.speeds:
            sc = scenario(p, spec, v_kmh, args, var, d)
            print_scenario(sc, var)
            sys.stdout.flush()
            scen.append(sc)
    print("columns: med/p99 = the whole RTI solve [ms] over every sample of every loop of the scenario (the same "
          "QP data for every RTI); QP = the QP alone (ours: its RTI less the linearisation alone); x ours = median / "
          "ours'; not ok = solves not reporting success; QP obj gap = (J - J_ours) / |J_ours| of the QP objective; "
          "viol = max violation of the QP's rows and bounds; own loop = the closed loop that RTI drove (SPEC 6 "
          f"cost, fell, failed solves). wall {time.perf_counter() - t_all:.0f} s")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"problem": p.name, "args": vars(args), "codegen": var.cg_why, "scenarios": scen}, fh,
                      indent=1, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
