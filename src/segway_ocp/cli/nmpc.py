"""``python -m segway_ocp.nmpc``: the NMPC over a road, beside the DLQR on the same road from the same start."""

from __future__ import annotations

import math
import sys
import time

from typing import TYPE_CHECKING

from ..problem import NMPC_DT_RANGE, NMPC_HORIZON_RANGE
from . import common as cli
from .export import (add_animate, add_export_c, check_animate, check_export_c, export_nmpc_from_args, nmpc_overlays,
                     write_animation)

if TYPE_CHECKING:
    from ..nmpc import NMPCOptions

__all__ = ["main"]

PROG = "python -m segway_ocp.nmpc"
_PLANT_DT = 1e-3  # plant RK4 step [s]
MODES = ("rti", "converged", "ipopt")  #: as ``nmpc.MODES`` (a test keeps them equal; no casadi for --help)
N_SUB = 4  #: ``NMPCOptions().n_sub``, the default RK4 steps per shooting interval (a test keeps them equal)


def _parser():
    parser = cli.ArgParser(prog=PROG,
                           description="NMPC computing tau and tau_w over a previewed ISO 8608 road, closed loop "
                                       "on the switching-contact plant (1 ms RK4), beside the DLQR.")
    cli.add_common(parser, duration=20.0)
    parser.add_argument("--mode", default="rti", choices=MODES,
                        help="rti: one Gauss-Newton SQP step per sample (default); converged: SQP to tolerance; "
                             "ipopt: the same OCP on IPOPT (reference: not real time)")
    parser.add_argument("--horizon", type=int, default=None, limits=cli.Limits(*NMPC_HORIZON_RANGE),
                        help="shooting intervals N (default: the problem's)")
    parser.add_argument("--dt", type=float, default=None, limits=cli.Limits(*NMPC_DT_RANGE, unit="s"),
                        help="NMPC sample time [s] (default: the problem's; a "
                        "multiple of the 1 ms plant step)")
    parser.add_argument("--n-sub", type=int, default=N_SUB, limits=cli.Limits(1, 20),
                        help=f"RK4 steps per shooting interval (default {N_SUB})")
    parser.add_argument("--no-compare", action="store_true", help="skip the DLQR run beside the NMPC's")
    parser.add_argument("--no-jit", action="store_true",
                        help="run on CasADi's virtual machine, no gcc (5-10x slower; for debugging)")
    add_export_c(parser)
    add_animate(parser)
    return parser


def _options(args, problem) -> NMPCOptions:
    """The NMPC options from the flags; raises UsageError naming the flag."""
    from ..nmpc import NMPCOptions

    if args.horizon is not None and not (2 <= args.horizon <= 400):
        raise cli.UsageError(f"--horizon {args.horizon} is not allowed; expected an integer in [2, 400]")
    if args.dt is not None and not (math.isfinite(args.dt) and 0.001 <= args.dt <= 0.2
                                    and abs(round(args.dt / 1e-3) * 1e-3 - args.dt) < 1e-12):
        raise cli.UsageError(f"--dt {args.dt:g} is not allowed; expected a multiple of 0.001 s in [0.001, 0.2]")
    if not (1 <= args.n_sub <= 20):
        raise cli.UsageError(f"--n-sub {args.n_sub} is not allowed; expected an integer in [1, 20]")
    try:
        opts = NMPCOptions.from_problem(problem, horizon=args.horizon, dt=args.dt, n_sub=args.n_sub, mode=args.mode,
                                        jit=not args.no_jit)
    except ValueError as exc:
        raise cli.UsageError(f"--problem {args.problem}: nmpc settings: {exc}") from None
    if getattr(args, "sensors", None) is not None:  # the preview from the scanner, as far as it reaches
        from ..sensors import scanner_reach

        opts = opts.replace(preview_reach=scanner_reach(args.sensors, args.speed / 3.6))
    cli.check_run_length(args, opts.dt, int(round(opts.dt / _PLANT_DT)))
    return opts


def _stem(out, args, problem, opts):
    """Output name from what was run: problem, road, speed, seed, mode, duration, dt, horizon, n_sub, theta0
    (and the digest of every flag, ``cli.output_stem``)."""
    return cli.output_stem(out, problem=problem, road=args.road, speed_kmh=args.speed, seed=args.seed,
                           controller=f"nmpc-{opts.mode}", duration_s=args.duration, dt_s=opts.dt,
                           horizon=opts.horizon, n_sub=opts.n_sub, theta0=args.theta0,
                           sensing=cli.sensing_name(args), run=args)


def _compare(problem, road, nm, v, x0, args):
    """The DLQR of the NMPC (its terminal-cost design, same sample time) on the same road from the same start."""
    from ..controllers import linear_feedback
    from ..nmpc import closed_loop_cost
    from ..results import closed_loop_record
    from ..simulate import simulate

    res = simulate(problem, road, duration=args.duration, speed=v, dt=_PLANT_DT, n_sub=int(round(nm.dt / _PLANT_DT)),
                   controller=linear_feedback(nm.K, name="DLQR"), x0=x0, compute_delay=args.compute_delay,
                   sensing=getattr(args, "sensors", None), seed=args.seed,
                   config={"road": args.road, "seed": args.seed, "speed_kmh": args.speed, "controller": "dlqr"})
    rec = closed_loop_record(res)
    rec["closed_loop_cost"] = closed_loop_cost(res, problem, speed=v)
    # the run alone: its loop's one-off compile (or the load of its cached library) is reported apart
    rec["setup_s"] = res.stats["setup_s"]
    rec["wall_s"] = res.stats["wall_s"] - res.stats["setup_s"]
    return rec


_ROWS = (("status", "status"), ("success", "success"), ("fell", "fell"), ("t_end [s]", "t_end_s"), ("max |theta| [deg]", "max_abs_theta_deg"),
         ("rms theta [deg]", "rms_theta_deg"), ("speed rms error [km/h]", "speed_rms_error_kmh"),
         ("max |tau| [N m]", "max_abs_tau"), ("max |tau_w| [N m]", "max_abs_tau_w"),
         ("saturated fraction", "saturated_fraction"), ("flight fraction", "flight_fraction"),
         ("closed-loop cost", "closed_loop_cost"), ("solve median [ms]", "solve_ms_median"),
         ("solve p95 [ms]", "solve_ms_p95"), ("step median [ms]", "step_ms_median"), ("step p99 [ms]", "step_ms_p99"),
         ("solver failures", "solver_failures"), ("fallbacks", "fallbacks"),
         ("fallback fraction", "fallback_fraction"), ("iteration-cap fraction", "max_iter_fraction"),
         ("overruns", "overruns"),
         ("compiled (JIT)", "compiled"), ("wall, the run alone [s]", "wall_s"),
         ("compile or load, once [s]", "setup_s"))


_SENSED = (("sensing", "sensing"), ("pitch estimate rms [deg]", "theta_estimate_rms_deg"),
           ("NIS mean (4 if consistent)", "nis_mean"))  # rows of a sensed run (--sensing)


def _fmt(v):
    if v is None:
        return "-"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _summary(title, rec, lqr):
    print(title)
    w = max(len(r[0]) for r in _ROWS + _SENSED)
    print(f"  {'':<{w}}  {'NMPC':>12}  {'DLQR' if lqr is not None else '':>12}")
    for name, key in _ROWS + (_SENSED if "nis_mean" in rec else ()):
        other = _fmt(lqr.get(key)) if lqr is not None else ""
        print(f"  {name:<{w}}  {_fmt(rec.get(key)):>12}  {other:>12}")
    print("  wall: the run alone; its one-off compile (or the load of the cached libraries) is the row below")
    if not rec["compiled"]:
        print("  note: the NMPC ran on CasADi's virtual machine (JIT compilation unavailable): 5-10x slower")
    print(f"  message: {rec['message']}")
    print(f"  files: {', '.join(rec['files'])}")
    if lqr is not None:
        print(f"  verdict: {verdict(rec, lqr)}")


def verdict(rec: dict, lqr: dict) -> str:
    """What the NMPC bought over the DLQR on this run, in words: falls, closed-loop cost ratio, max pitch."""
    if rec["fell"] != lqr["fell"]:
        head = "the NMPC kept the vehicle upright and the DLQR did not" if lqr["fell"] else \
            "the NMPC fell and the DLQR did not"
    else:
        head = "both fell" if rec["fell"] else "neither fell"
    a, b = rec.get("closed_loop_cost"), lqr.get("closed_loop_cost")
    cost = (f"closed-loop cost {a / b:.3g} x the DLQR's" if a is not None and b and math.isfinite(a / b)
            else "closed-loop costs not comparable")
    pitch = f"max pitch {rec['max_abs_theta_deg']:.3g} deg against {lqr['max_abs_theta_deg']:.3g} deg"
    return f"{head}; {cost}; {pitch}"


def _run(args, problem, opts, checked) -> int:
    from ..controllers import start_state
    from ..nmpc import build_nmpc, run_nmpc
    from ..plots.nmpc import plot_nmpc
    from ..results import closed_loop_record, save_result

    road, stem = checked
    v = args.speed / 3.6
    t0 = time.perf_counter()
    nm = build_nmpc(problem, v, options=opts,
                    on_compile=lambda: print("compiling the NMPC (once) ...", file=sys.stderr, flush=True))
    build_s = time.perf_counter() - t0
    x0 = start_state(v, math.radians(args.theta0))
    with cli.Progress(args.duration, enabled=not args.json) as bar:
        res = run_nmpc(problem, road, duration=args.duration, speed=v, x0=x0, nmpc=nm, progress=bar.update,
                       compute_delay=args.compute_delay, sensing=args.sensors, seed=args.seed,
                       deadline=None if opts.mode == "ipopt" else "dt",
                       config={"road": args.road, "seed": args.seed, "speed_kmh": args.speed,
                               "theta0_deg": args.theta0, "tau_max": problem.limits.tau_max,
                               "tau_w_max": problem.limits.tau_w_max})
    save_result(res, stem)
    pngs = plot_nmpc(res, road, stem, nmpc=nm)
    c_dir = export_nmpc_from_args(args, nm, road, v, x0, res=res) if args.export_c is not None else None
    st = res.stats
    keys = ("step_ms_median", "step_ms_p99", "fallbacks", "overruns", "closed_loop_cost", "solver_failures",
            "compiled", "first_step_ms", "real_time_factor", "fallback_plan", "fallback_lqr", "statuses")
    rec = closed_loop_record(res, mode=opts.mode, horizon=opts.horizon, nmpc_dt_s=opts.dt,
                             prediction_traction="slip" if nm.nx > 6 else "rolling",
                             prediction_micro_steps=nm.n_micro, **{k: st[k] for k in keys})
    rec["files"] = [str(stem) + ".npz", str(stem) + ".json"] + [str(p) for p in pngs]
    rec["setup_s"] = build_s + st["setup_s"]  # the NMPC's and its loop's builds; wall_s is the samples alone
    if args.animate is not None:
        preview, predicted = nmpc_overlays(res, nm, road, v)
        rec["files"].append(str(write_animation(res, args, stem, problem=problem, road=road, preview=preview,
                                                predicted=predicted, title=f"nmpc ({opts.mode}): {problem.name}, "
                                                f"{args.road}, {args.speed:g} km/h")))
    rec["export_c"] = str(c_dir) if c_dir else None
    if c_dir:
        rec["files"].append(str(c_dir))
    rec["y_rms_m"] = float(math.sqrt(float((res.x[1] ** 2).mean()))) if res.t.size else None
    rec["status_line"] = cli.status_line(rec)
    rec["lqr"] = None if args.no_compare else _compare(problem, road, nm, v, x0, args)
    if args.json:
        cli.print_json(rec)
    else:
        _summary(f"nmpc ({opts.mode}): {problem.name}, class {args.road}, {args.speed:g} km/h, "
                 f"{args.duration:g} s", rec, rec["lqr"])
        if problem.vehicle.static_deflection > problem.vehicle.r:  # the seed's k = 0.29 N/m: d0 of metres
            print(f"  note: the road barely reaches this vehicle (tyre k = {problem.vehicle.k:g} N/m, static "
                  f"deflection {problem.vehicle.static_deflection:.3g} m); where the preview matters: "
                  "python -m segway_ocp.nmpc --problem transporter --road F --speed 15")
    return 0


@cli.job_main(PROG)
def main(argv=None) -> int:
    """``python -m segway_ocp.nmpc``: the NMPC over a road (exit 0; 2 bad flags; 130 interrupted)."""
    parser = _parser()
    args = cli.parse(parser, argv)
    if args is None:
        return cli.EXIT_USAGE
    cli.announce(args, cli.run_line("nmpc", args, mode=args.mode, horizon=args.horizon,
                                    dt=None if args.dt is None else f"{cli.exact_text(args.dt)} s"))
    try:
        problem, args.road = cli.resolve_problem_and_road(args)
        cli.sensing_from_args(args)
        opts = _options(args, problem)
        cli.check_lqr(args, problem, [args.speed])  # the NMPC's terminal cost and fallback
        road = cli.make_road(problem, args.road, args)
        stem = _stem(cli.check_out(args, "nmpc"), args, problem, opts)
        check_animate(args, stem)
        check_export_c(args)
    except cli.UsageError as exc:
        return cli.fail(parser, exc)
    cli.work_starts()
    return _run(args, problem, opts, (road, stem))
