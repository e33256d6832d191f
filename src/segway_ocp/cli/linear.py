"""``python -m segway_ocp.linear``: eigenvalues, natural frequencies and critical speeds (and the LQR modes)."""

from __future__ import annotations

from . import common as cli

PROG = "python -m segway_ocp.linear"
CONTACT_MODES = ("switching", "smooth")  #: as ``model.CONTACT_MODES`` (a test keeps them equal; no casadi for --help)


def linearize(*args, **kwargs):
    """``segway_ocp.linear.linearize``, imported on first use (casadi loads in seconds; --help does not wait)."""
    from ..linear import linearize as lin

    return lin(*args, **kwargs)


def _parser() -> cli.ArgParser:
    parser = cli.ArgParser(prog=PROG, description="Linearise about upright (moving at --speed on a flat road): "
                           "eigenvalues, natural frequencies, critical speeds, and the LQR closed loop.")
    parser.add_argument("--problem", default="paper", help="problem name under problems/ or a TOML path "
                        "(default paper)")
    parser.add_argument("--speed", type=float, default=30.0, limits=cli.SPEED_LIMITS,
                        help="forward speed of the operating point [km/h] "
                        "(default 30)")
    parser.add_argument("--contact", default="switching", choices=CONTACT_MODES,
                        help="tyre law (default switching)")
    parser.add_argument("--no-lqr", action="store_true", help="skip the closed-loop (LQR) modes")
    parser.add_argument("--out", default=None, help="output folder (default results/linear/)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON record on the last line of standard output")
    return parser


def _check(args):
    problem = cli.problem_from_args(args)
    if not args.no_lqr:
        cli.check_lqr(args, problem, [args.speed])
    out = cli.check_out(args, "linear")
    stem = cli.output_stem(out, problem=problem, speed_kmh=args.speed, contact=args.contact,
                           lqr="no" if args.no_lqr else None, run=args)
    return problem, stem


@cli.job_main(PROG)
def main(argv=None) -> int:
    """Parse ``argv``, linearise, write the tables and the pole map, print them (or the JSON record)."""
    args, checked = cli.parse_checked(_parser(), argv, _check, header=lambda a: (
        f"linear: problem {a.problem}, {cli.exact_text(a.speed)} km/h, {a.contact} contact"
        f"{', no LQR' if a.no_lqr else ''}"))
    if args is None:
        return checked
    from ..linear import markdown, report
    from ..lqr import design_lqr
    from ..plots.linear import plot_poles
    from ..results import write_text_atomic

    problem, stem = checked
    v = args.speed / 3.6
    lin = linearize(problem, v, contact=args.contact)
    design = None if args.no_lqr else design_lqr(problem, v, contact=args.contact)
    md_path = stem.with_suffix(".md")
    text = markdown(problem, lin, design)
    write_text_atomic(md_path, text)
    png = plot_poles(lin, stem.with_name(stem.name + "_poles.png"), design=design)
    rec = report(problem, lin, design)
    rec["speed_kmh"] = args.speed  # as given, not round-tripped through m/s
    rec["files"] = [str(md_path), str(png)]
    if args.json:
        cli.print_json(rec)
    else:
        print(text)
        print(f"files: {md_path}, {png}")
    return 0
