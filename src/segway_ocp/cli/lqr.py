"""``python -m segway_ocp.lqr``: design the LQR (python-control) and simulate it on the switching-contact plant."""

from __future__ import annotations

import sys

from ..lqr import LQRDesign, design_dlqr, design_lqr
from ..model import INPUT_NAMES
from ..simulate import simulate
from . import common as cli
from .export import add_animate, add_export_c, export_lqr_from_args, write_animation

PROG = "python -m segway_ocp.lqr"
DESIGNS = ("continuous", "discrete")


def _design_rows(d: LQRDesign, h: float) -> list[tuple[str, str]]:
    def c(z):
        z = complex(z)
        return f"{z.real:.4g}" if abs(z.imag) < 1e-12 else f"{z.real:.4g}{z.imag:+.4g}j"

    rows = [("design", f"{'continuous' if d.dt is None else f'discrete, dt = {d.dt:g} s'} ({d.method})")]
    for i, name in enumerate(INPUT_NAMES):
        rows.append((f"K[{name}]", "  ".join(f"{k:.4g}" for k in d.K[i])))
    rows.append(("closed-loop eigenvalues", ", ".join(c(z) for z in d.closed_loop_eigenvalues)))
    for m in d.margins:
        rows.append((f"margins, {m.input} loop", m.describe()))
    rows.append(("Riccati residual (rel.)", f"{d.riccati_residual:.2e}"))
    rows.append((f"sampled loop, dt = {h:g} s", f"spectral radius {d.sampled_spectral_radius(h):.6f}"))
    return rows


def _parser() -> cli.ArgParser:
    parser = cli.ArgParser(prog=PROG, description="LQR about upright (python-control), simulated on the "
                           "switching-contact plant over a road from an initial tilt.")
    cli.add_common(parser, duration=20.0)
    cli.add_dt(parser)
    parser.add_argument("--design", default="continuous", choices=DESIGNS,
                        help="continuous LQR (control.lqr) or discrete LQR at --dt (control.dlqr) "
                             "(default continuous)")
    add_animate(parser)
    add_export_c(parser)
    return parser


@cli.job_main(PROG)
def main(argv=None) -> int:
    """Parse ``argv``, design, simulate, save and print the design and the run's summary; exit status."""
    args, checked = cli.parse_checked(_parser(), argv, lambda a: cli.check_run_flags(a, "lqr"))
    if args is None:
        return checked
    problem, road_cls, out = checked
    v = args.speed / 3.6
    d = design_lqr(problem, v) if args.design == "continuous" else design_dlqr(problem, args.dt, v)
    rho = d.sampled_spectral_radius(args.dt)
    if rho >= 1:
        print(f"{PROG}: warning: the continuous design sampled every {args.dt:g} s is unstable (spectral "
              f"radius {rho:.3g}); use --design discrete or a shorter --dt", file=sys.stderr)
    road = cli.make_road(problem, road_cls, args)
    with cli.Progress(args.duration, enabled=not args.json) as bar:
        res = simulate(problem, road, duration=args.duration, speed=v, dt=args.dt, controller=d.controller(),
                       x0=cli.initial_state(args), progress=bar.update,
                       config={"road": road_cls, "seed": args.seed, "problem": problem.name, "controller": "lqr",
                               "speed_kmh": args.speed, "theta0_deg": args.theta0, "lqr_design": args.design})
    if not args.json:
        cli.print_table(_design_rows(d, args.dt), title=f"LQR design: {problem.name}, {args.speed:g} km/h")
    stem = cli.output_stem(out, problem=problem.name, road=road_cls, speed_kmh=args.speed, seed=args.seed,
                           controller="lqr", duration_s=args.duration, dt_s=args.dt, design=args.design,
                           theta0=args.theta0)
    summary = d.as_dict()
    overrides = {"controller": "lqr", "theta0_deg": args.theta0, "lqr": {k: summary[k] for k in (
        "design", "dt_s", "method", "K", "closed_loop_eigenvalues", "margins", "riccati_residual")},
        "sampled_spectral_radius": rho}
    title = f"lqr: {problem.name}, road {road_cls}, {args.speed:g} km/h, theta0 {args.theta0:g} deg"
    if args.animate is not None:
        overrides["animation"] = str(write_animation(res, args, stem, problem=problem, road=road, title=title))
    if args.export_c:
        overrides["export_c"] = str(export_lqr_from_args(args, problem, road, d, x0=cli.initial_state(args)))
    cli.finish(res, stem, args, title=title, record_overrides=overrides)
    return 0
