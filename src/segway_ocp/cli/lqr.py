"""``python -m segway_ocp.lqr``: design the LQR (python-control) and simulate it on the switching-contact plant."""

from __future__ import annotations

import sys

from . import common as cli
from .export import add_animate, add_export_c, check_animate, check_export_c, export_lqr_from_args, write_animation

PROG = "python -m segway_ocp.lqr"
DESIGNS = ("continuous", "discrete")


# the library is imported on first use (casadi and python-control load in seconds; --help does not wait)
def design_lqr(*args, **kwargs):
    """``segway_ocp.lqr.design_lqr``."""
    from ..lqr import design_lqr as design

    return design(*args, **kwargs)


def design_dlqr(*args, **kwargs):
    """``segway_ocp.lqr.design_dlqr``."""
    from ..lqr import design_dlqr as design

    return design(*args, **kwargs)


def simulate(*args, **kwargs):
    """``segway_ocp.simulate.simulate``."""
    from ..simulate import simulate as run

    return run(*args, **kwargs)


def _design_rows(d, h: float) -> list[tuple[str, str]]:
    from ..model import INPUT_NAMES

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


def _check(args):
    """Every check before the work: ``(problem, road text, road, out folder, stem)``; UsageError naming the flag."""
    problem, road_cls, out = cli.check_run_flags(args, "lqr")
    cli.check_lqr(args, problem, [args.speed])
    road = cli.make_road(problem, road_cls, args)
    stem = cli.output_stem(out, problem=problem, road=road_cls, speed_kmh=args.speed, seed=args.seed,
                           controller="lqr", duration_s=args.duration, dt_s=args.dt, design=args.design,
                           theta0=args.theta0, sensing=cli.sensing_name(args), run=args)
    check_animate(args, stem)
    check_export_c(args)

    return problem, road_cls, road, out, stem


@cli.job_main(PROG)
def main(argv=None) -> int:
    """Parse ``argv``, design, simulate, save and print the design and the run's summary; exit status."""
    args, checked = cli.parse_checked(_parser(), argv, _check, header=lambda a: cli.run_line(
        "lqr", a, design=a.design, dt=f"{cli.exact_text(a.dt)} s"))
    if args is None:
        return checked
    problem, road_cls, road, out, stem = checked
    v = args.speed / 3.6
    try:
        d = design_lqr(problem, v) if args.design == "continuous" else design_dlqr(problem, args.dt, v)
    except ValueError as exc:  # the discrete design at --dt (the continuous one was checked)
        raise cli.UsageError(f"--design {args.design} --dt {cli.exact_text(args.dt)}: no stabilising LQR for "
                             f"--problem {args.problem} ({exc})") from None
    rho = d.sampled_spectral_radius(args.dt)
    if rho >= 1:
        print(f"{PROG}: warning: the continuous design sampled every {args.dt:g} s is unstable (spectral "
              f"radius {rho:.3g}); use --design discrete or a shorter --dt", file=sys.stderr)
    with cli.Progress(args.duration, enabled=not args.json) as bar:
        res = simulate(problem, road, duration=args.duration, speed=v, dt=args.dt, controller=d.controller(),
                       compute_delay=args.compute_delay, sensing=args.sensors, seed=args.seed,
                       x0=cli.initial_state(args), progress=bar.update,
                       config={"road": road_cls, "seed": args.seed, "problem": problem.name, "controller": "lqr",
                               "speed_kmh": args.speed, "theta0_deg": args.theta0, "lqr_design": args.design})
    if not args.json:
        cli.print_table(_design_rows(d, args.dt), title=f"LQR design: {problem.name}, {args.speed:g} km/h")
    summary = d.as_dict()
    overrides = {"controller": "lqr", "theta0_deg": args.theta0, "lqr": {k: summary[k] for k in (
        "design", "dt_s", "method", "K", "closed_loop_eigenvalues", "margins", "riccati_residual")},
        "sampled_spectral_radius": rho}
    title = f"lqr: {problem.name}, road {road_cls}, {args.speed:g} km/h, theta0 {args.theta0:g} deg"
    if args.animate is not None:
        overrides["animation"] = str(write_animation(res, args, stem, problem=problem, road=road, title=title))
    if args.export_c is not None:
        overrides["export_c"] = str(export_lqr_from_args(args, problem, road, d, x0=cli.initial_state(args),
                                                         res=res))
    cli.finish(res, stem, args, title=title, record_overrides=overrides)
    return 0
