"""``python -m segway_ocp.linear``: eigenvalues, natural frequencies and critical speeds (and the LQR modes)."""

from __future__ import annotations

import math

from ..linear import linearize, markdown, report
from ..lqr import design_lqr
from ..model import CONTACT_MODES
from ..plots.linear import plot_poles
from ..results import write_text_atomic
from . import common as cli

PROG = "python -m segway_ocp.linear"


def _parser() -> cli.ArgParser:
    parser = cli.ArgParser(prog=PROG, description="Linearise about upright (moving at --speed on a flat road): "
                           "eigenvalues, natural frequencies, critical speeds, and the LQR closed loop.")
    parser.add_argument("--problem", default="paper", help="problem name under problems/ or a TOML path "
                        "(default paper)")
    parser.add_argument("--speed", type=float, default=30.0, help="forward speed of the operating point [km/h] "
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
    if not (math.isfinite(args.speed) and 0 <= args.speed <= 200):
        raise cli.UsageError(f"--speed {args.speed:g} is not allowed; expected a speed in [0, 200] km/h")
    return problem, cli.check_out(args, "linear")


@cli.job_main(PROG)
def main(argv=None) -> int:
    """Parse ``argv``, linearise, write the tables and the pole map, print them (or the JSON record)."""
    args, checked = cli.parse_checked(_parser(), argv, _check)
    if args is None:
        return checked
    problem, out = checked
    v = args.speed / 3.6
    lin = linearize(problem, v, contact=args.contact)
    design = None if args.no_lqr else design_lqr(problem, v, contact=args.contact)
    stem = cli.output_stem(out, problem=problem.name, speed_kmh=args.speed, contact=args.contact,
                           lqr="no" if args.no_lqr else None)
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
