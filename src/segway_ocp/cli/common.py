"""Shared command-line pieces: common flags, one-line errors (exit status 2), progress, output and summaries."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from ..problem import ProblemError, load_problem
from ..road import Road, RoadError, class_table

__all__ = ["UsageError", "ArgParser", "add_common", "parse", "fail", "resolve_problem_and_road", "make_road",
           "add_dt", "check_dt", "initial_state", "controller_choices", "default_controller", "make_controller", "Progress", "out_dir", "finish",
           "print_table"]


class UsageError(Exception):
    """A bad command-line value; reported as one line with exit status 2."""


class ArgParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (``prog: error: ...``) and raise ``UsageError``."""

    def error(self, message):  # noqa: D401 - argparse API
        raise UsageError(message)


def add_common(parser: argparse.ArgumentParser, *, duration: float = 10.0, road: str = "H",
               speed: float = 30.0, problem: str = "paper") -> None:
    """--problem, --road, --speed [km/h], --duration [s], --seed, --out, --json."""
    parser.add_argument("--problem", default=problem, help=f"problem name under problems/ or a TOML path "
                        f"(default {problem})")
    parser.add_argument("--road", default=road, help=f"ISO 8608 road class A-H from the problem's table "
                        f"(default {road})")
    parser.add_argument("--speed", type=float, default=speed, help=f"forward speed [km/h] (default {speed:g})")
    parser.add_argument("--duration", type=float, default=duration,
                        help=f"simulated time [s] (default {duration:g})")
    parser.add_argument("--theta0", type=float, default=5.0,
                        help="initial pitch [deg], the disturbance to reject (default 5; upright on any road "
                             "stays exactly upright in this model, the road acting on pitch only through it)")
    parser.add_argument("--seed", type=int, default=0, help="road realisation seed, an integer >= 0 (default 0)")
    parser.add_argument("--out", default=None, help="output folder (default results/<job>/)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON record on the last line of standard output (no progress bar)")


def parse(parser: argparse.ArgumentParser, argv):
    """Parse; returns the namespace, or None after printing a one-line error. ``--help`` exits 0."""
    try:
        return parser.parse_args(argv)
    except UsageError as exc:
        fail(parser, exc)
        return None


def fail(parser: argparse.ArgumentParser, exc) -> int:
    """Print ``prog: error: message`` on one line to stderr; return exit status 2."""
    msg = " ".join(str(exc).split())
    print(f"{parser.prog}: error: {msg}", file=sys.stderr)
    return 2


def resolve_problem_and_road(args):
    """Load the problem and check the common numeric flags; raises UsageError with a one-line message."""
    try:
        problem = load_problem(args.problem)
    except ProblemError as exc:
        raise UsageError(f"--problem: {exc}") from None
    table = class_table(problem)
    cls = str(args.road).upper()
    if cls not in table:
        raise UsageError(f"--road {args.road!r} is not allowed; problem {problem.name!r} has classes "
                         f"{', '.join(sorted(table))}")
    if not (math.isfinite(args.speed) and 0 <= args.speed <= 200):
        raise UsageError(f"--speed {args.speed:g} is not allowed; expected a speed in [0, 200] km/h")
    if not (math.isfinite(args.duration) and 0 < args.duration <= 3600):
        raise UsageError(f"--duration {args.duration:g} is not allowed; expected a time in (0, 3600] s")
    if not (math.isfinite(args.theta0) and abs(args.theta0) < 90):
        raise UsageError(f"--theta0 {args.theta0:g} is not allowed; expected a pitch in (-90, 90) deg")
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed} is not allowed; expected an integer >= 0")
    return problem, cls


def add_dt(parser: argparse.ArgumentParser) -> None:
    """--dt: the RK4 step and sample period [s]."""
    parser.add_argument("--dt", type=float, default=1e-3, help="RK4 step and sample period [s] (default 0.001)")


def check_dt(args) -> None:
    """Raise UsageError unless 0 < --dt <= 0.05 s."""
    if not (math.isfinite(args.dt) and 0 < args.dt <= 0.05):
        raise UsageError(f"--dt {args.dt:g} is not allowed; expected a step in (0, 0.05] s")


def initial_state(args, road=None) -> np.ndarray:
    """[0, yr(0), theta0, v, yr'(0) v, 0] from --theta0 [deg] and --speed [km/h].

    The tyre starts at its static compression on the road under the wheel (y = ydot = 0 without a road), so
    the run does not begin with a spurious impact.
    """
    v = args.speed / 3.6
    x0 = np.array([0.0, 0.0, math.radians(args.theta0), v, 0.0, 0.0])
    if road is not None:
        x0[1], x0[4] = float(road.height(0.0)), float(road.slope(0.0)) * v
    return x0


MAX_ROAD_LENGTH = 2000.0  # [m]: longer runs drive round the periodic profile again (its table is compiled in)


def make_road(problem, cls: str, args) -> Road:
    """The run's road: the distance travelled plus a margin, at most ``MAX_ROAD_LENGTH`` (the profile repeats)."""
    length = min((args.speed / 3.6) * args.duration * 1.2 + 20.0, MAX_ROAD_LENGTH)
    try:
        return Road.iso8608(cls, length, seed=args.seed, problem=problem)
    except RoadError as exc:  # pragma: no cover - the flags are checked before
        raise UsageError(str(exc)) from None


def controller_choices() -> list[str]:
    """Names accepted by ``--controller``."""
    return ["lqr", "pd", "open"]


def default_controller() -> str:
    """The default feedback law of ``simulate``."""
    return "lqr"


def make_controller(name: str, problem, speed: float, dt: float | None = None):
    """Build a named controller for ``problem`` at ``speed`` [m/s]; LQR is designed at the sample time ``dt``."""
    from ..controllers import pd_balance

    if name == "open":
        return None
    if name == "pd":
        return pd_balance(problem, speed)
    if name == "lqr":
        from ..lqr import lqr_controller

        return lqr_controller(problem, speed, dt=dt)  # discrete LQR at the sample time when dt is given
    raise UsageError(f"--controller {name!r} is not allowed; expected one of {', '.join(controller_choices())}")


class Progress:
    """A tqdm bar over simulated seconds, shown on a terminal and silent otherwise."""

    def __init__(self, total: float, *, enabled: bool = True, desc: str = "simulated s"):
        self.total = float(total)
        self.enabled = enabled and sys.stderr.isatty()
        self.bar = None
        self.desc = desc
        self.last = 0.0

    def __enter__(self):
        if self.enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, desc=self.desc, unit="s", leave=False,
                            bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]")
        return self

    def update(self, t: float) -> None:
        if self.bar is not None:
            t = min(float(t), self.total)
            self.bar.update(t - self.last)
            self.last = t

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.close()
        return False


def out_dir(args, job: str) -> Path:
    """``--out`` or results/<job>/, created."""
    p = Path(args.out) if args.out else Path("results") / job
    p.mkdir(parents=True, exist_ok=True)
    return p


def print_table(rows, *, title: str | None = None, file=None) -> None:
    """Print (name, value) rows as an aligned two-column table."""
    file = file or sys.stdout
    if title:
        print(title, file=file)
    w = max(len(str(r[0])) for r in rows)
    for name, val in rows:
        if isinstance(val, float):
            val = f"{val:.4g}"
        print(f"  {str(name):<{w}}  {val}", file=file)


def finish(res, stem: Path, args, *, title: str, record_overrides: dict | None = None,
           plot: bool = True, extra_rows=()) -> dict:
    """Save data (npz + json) and a PNG, print the summary table (plus ``extra_rows``) or the JSON record."""
    from ..results import closed_loop_record, save_result

    save_result(res, stem)
    png = None
    if plot:
        from ..plots import plot_run

        png = plot_run(res, stem.with_suffix(".png"), title=title)
    rec = closed_loop_record(res, **(record_overrides or {}))
    rec["files"] = [str(stem.with_suffix(".npz")), str(stem.with_suffix(".json"))] + ([str(png)] if png else [])
    if not args.json:
        rows = [("fell", rec["fell"]), ("t_end [s]", rec["t_end_s"]),
                ("max |theta| [deg]", rec["max_abs_theta_deg"]), ("rms theta [deg]", rec["rms_theta_deg"]),
                ("speed rms error [km/h]", rec["speed_rms_error_kmh"]), ("max |tau| [N m]", rec["max_abs_tau"]),
                ("max |tau_w| [N m]", rec["max_abs_tau_w"]), ("saturated fraction", rec["saturated_fraction"]),
                ("flight fraction", rec["flight_fraction"]), *extra_rows, ("wall [s]", rec["wall_s"]),
                ("message", rec["message"]), ("files", ", ".join(rec["files"]))]
        print_table(rows, title=title)
    else:
        print(json.dumps(rec, default=_default))
    return rec


def _default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)
