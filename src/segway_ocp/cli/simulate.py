"""``python -m segway_ocp.simulate``: a closed- or open-loop run over a road (RK4 or CVODES)."""

from __future__ import annotations

import math

from . import common as cli
from .export import add_animate, check_animate, write_animation

PROG = "python -m segway_ocp.simulate"
INTEGRATORS = ("rk4", "cvodes")  #: as ``simulate.INTEGRATORS`` (a test keeps them equal; no casadi for --help)


def simulate(*args, **kwargs):
    """``segway_ocp.simulate.simulate``, imported on first use (casadi loads in seconds; --help does not wait)."""
    from ..simulate import simulate as run

    return run(*args, **kwargs)


def _parser() -> cli.ArgParser:
    parser = cli.ArgParser(prog=PROG, description="Simulate the vehicle over a road (RK4 or CVODES).")
    cli.add_common(parser, duration=10.0)
    parser.add_argument("--integrator", default="rk4", choices=INTEGRATORS, help="integrator (default rk4)")
    cli.add_dt(parser)
    parser.add_argument("--controller", default=cli.DEFAULT_CONTROLLER, choices=cli.CONTROLLERS,
                        help=f"feedback law (default {cli.DEFAULT_CONTROLLER})")
    add_animate(parser)
    return parser


def _check(args):
    """Every check before the work: ``(problem, road text, road, out folder, stem)``; UsageError naming the flag."""
    problem, road_cls, out = cli.check_run_flags(args, "simulate")
    if args.sensors is not None and args.integrator == "cvodes":
        raise cli.UsageError(f"--sensing {args.sensing} is not allowed with --integrator cvodes; the estimator "
                             "lives in the compiled sample: expected --integrator rk4")
    if args.controller == "lqr":
        cli.check_lqr(args, problem, [args.speed])
    road = cli.make_road(problem, road_cls, args)
    stem = cli.output_stem(out, problem=problem, road=road_cls, speed_kmh=args.speed, seed=args.seed,
                           controller=args.controller, duration_s=args.duration, dt_s=args.dt,
                           integrator=args.integrator, theta0=args.theta0, sensing=cli.sensing_name(args),
                           run=args)
    check_animate(args, stem)
    return problem, road_cls, road, out, stem


@cli.job_main(PROG)
def main(argv=None) -> int:
    """Parse ``argv``, run one simulation, save it and print the summary (or the JSON record); exit status."""
    args, checked = cli.parse_checked(_parser(), argv, _check, header=lambda a: cli.run_line(
        "simulate", a, controller=a.controller, integrator=a.integrator, dt=f"{cli.exact_text(a.dt)} s"))
    if args is None:
        return checked
    problem, road_cls, road, out, stem = checked
    v = args.speed / 3.6
    ctrl = cli.make_controller(args.controller, problem, v, dt=args.dt)
    with cli.Progress(args.duration, enabled=not args.json) as bar:
        res = simulate(problem, road, duration=args.duration, speed=v, dt=args.dt, integrator=args.integrator,
                       controller=ctrl, x0=cli.initial_state(args), progress=bar.update,
                       compute_delay=args.compute_delay, sensing=args.sensors, seed=args.seed,
                       config={"road": road_cls, "seed": args.seed, "problem": problem.name,
                               "controller": args.controller, "speed_kmh": args.speed,
                               "theta0_deg": args.theta0})
    title = (f"simulate: {problem.name}, road {road_cls}, {args.speed:g} km/h, {args.controller}, "
             f"theta0 {args.theta0:g} deg")
    overrides = {"theta0_deg": args.theta0, "theta0_rad": math.radians(args.theta0)}
    if args.animate is not None:
        overrides["animation"] = str(write_animation(res, args, stem, problem=problem, road=road, title=title))
    cli.finish(res, stem, args, title=title, record_overrides=overrides)
    return 0
