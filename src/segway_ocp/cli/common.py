"""Shared command-line pieces: common flags, one-line errors (exit status 2), checks made before the work,
output names, progress, Ctrl-C handling, summaries and the strict JSON record.

Every job's ``main`` follows the same steps::

    @cli.job_main(PROG)                       # Ctrl-C: one line, exit 130; temporaries removed
    def main(argv=None) -> int:
        parser = cli.ArgParser(prog=PROG, ...)
        cli.add_common(parser); ...
        args = cli.parse(parser, argv)        # None after a one-line error
        try:
            problem, road = cli.resolve_problem_and_road(args)    # --problem, --road, --speed, --theta0, ...
            cli.check_run_length(args, sample_time)               # --duration vs one sample, step bound
            out = cli.check_out(args, JOB)                        # --out usable, BEFORE the work
        except cli.UsageError as exc:
            return cli.fail(parser, exc)
        ...
        stem = cli.output_stem(out, problem=..., road=..., speed_kmh=..., seed=..., controller=..., ...)
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import gc
import math
import os
import re
import signal
import sys
import threading
from pathlib import Path

import numpy as np

from .._casadi import INTERRUPT, check_interrupt
from ..controllers import start_state
from ..registry import CONTROLLERS as _REGISTRY
from ..registry import make as _make_controller
from ..plots import plot_run
from ..problem import ProblemError, load_problem
from ..results import closed_loop_record, save_result, strict_json
from ..road import Road, RoadError, parse_road_spec
from ..simulate import MAX_SAMPLES, MAX_STEPS, check_run_length as _check_samples

__all__ = ["UsageError", "ArgParser", "add_common", "parse", "fail", "resolve_problem_and_road", "make_road",
           "add_dt", "check_dt", "check_theta0", "check_run_length", "check_out", "initial_state",
           "make_controller", "Progress", "output_stem", "job_main", "finish", "print_table",
           "print_json", "status_line", "CONTROLLERS", "DEFAULT_CONTROLLER", "MAX_ROAD_LENGTH", "EXIT_USAGE",
           "EXIT_INTERRUPTED", "noted_interrupts"]

#: names accepted by ``--controller`` of simulate: the registry's static laws
CONTROLLERS = tuple(name for name, entry in _REGISTRY.items() if entry.shared)
DEFAULT_CONTROLLER = "lqr"  #: simulate's default feedback law
MAX_ROAD_LENGTH = 2000.0  # [m]: longer runs drive round the periodic profile again (its table is compiled in)
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
_LONG_RUN = 200_000  # samples beyond which saving and plotting say so on stderr [-]


class UsageError(Exception):
    """A bad command-line value; reported as one line with exit status 2."""


class ArgParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (``prog: error: ...``) and raise ``UsageError``."""

    def error(self, message):  # noqa: D401 - argparse API
        """Raise UsageError(message) instead of printing the usage and exiting.

        A value of the wrong type (argparse's "argument --speed: invalid float value: 'abc'") is said as every
        other bad value is: the flag, the value and what is allowed (the flag's help).
        """
        bad = re.fullmatch(r"argument (\S+): invalid (float|int) value: (.*)", message)
        if bad:
            flag, kind, value = bad.groups()
            what = "a number" if kind == "float" else "an integer"
            helps = [a.help for a in self._actions if flag in a.option_strings and a.help]
            raise UsageError(f"{flag} {value} is not allowed; expected {what}" + (f": {helps[0]}" if helps else ""))
        raise UsageError(message)


def add_common(parser: argparse.ArgumentParser, *, duration: float = 10.0, road: str = "H",
               speed: float = 30.0, problem: str = "paper") -> None:
    """--problem, --road, --speed [km/h], --duration [s], --theta0 [deg], --seed, --out, --json."""
    parser.add_argument("--problem", default=problem, help=f"problem name under problems/ or a TOML path "
                        f"(default {problem})")
    parser.add_argument("--road", default=road, help=f"ISO 8608 road class from the problem's table, or an "
                        f"obstacle bump:H:L, curb:H, pothole:D:L [m] (default {road})")
    parser.add_argument("--speed", type=float, default=speed, help=f"forward speed [km/h] (default {speed:g})")
    parser.add_argument("--duration", type=float, default=duration,
                        help=f"simulated time [s] (default {duration:g})")
    parser.add_argument("--theta0", type=float, default=5.0,
                        help="initial pitch [deg], the disturbance to reject, inside the problem's fall angle "
                             "(default 5; every run starts at [0, 0, theta0, v, 0, 0], SPEC 3a)")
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
    return EXIT_USAGE


def parse_checked(parser: argparse.ArgumentParser, argv, check):
    """Parse ``argv`` and run ``check(args)`` (the flags' checks, before any work).

    Returns ``(args, check(args))``, or ``(None, 2)`` after printing the one-line error of a bad flag.
    """
    args = parse(parser, argv)
    if args is None:
        return None, EXIT_USAGE
    try:
        return args, check(args)
    except UsageError as exc:
        return None, fail(parser, exc)


def check_run_flags(args, job: str):
    """The checks of a closed-loop job with an RK4 step --dt [s]: ``(problem, road, out folder)``."""
    problem, road = resolve_problem_and_road(args)
    check_dt(args)
    check_run_length(args, args.dt)
    return problem, road, check_out(args, job)


def quiet_finalizers() -> None:
    """After an interrupt: finalizers of objects it left half-built (e.g. an h5netcdf file) may fail at exit;
    their "Exception ignored" tracebacks would break the one-line message, so they are not printed."""
    sys.unraisablehook = lambda unraisable: None
    gc.collect()


def _note_interrupt(signum, frame):
    INTERRUPT.set()
    raise KeyboardInterrupt


def _unraisable(unraisable) -> None:
    # a Ctrl-C that lands in a finalizer or weakref callback cannot propagate: it is noted, not printed
    if isinstance(unraisable.exc_value, KeyboardInterrupt) and INTERRUPT.is_set():
        return
    sys.__unraisablehook__(unraisable)


@contextlib.contextmanager
def noted_interrupts():
    """Within the block Ctrl-C raises KeyboardInterrupt as usual and is remembered (``_casadi.INTERRUPT``).

    CasADi may turn the KeyboardInterrupt into an error of its own; the library's ``check_interrupt`` (after
    each cell of a sweep, at the end of a job) raises it again. The job's front end owns the process's signal
    handling, so this is the only place that installs a SIGINT handler or an unraisable hook; only the main
    thread can, elsewhere the block changes nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    INTERRUPT.clear()
    old, old_hook = signal.signal(signal.SIGINT, _note_interrupt), sys.unraisablehook
    sys.unraisablehook = _unraisable
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        sys.unraisablehook = old_hook


def job_main(prog: str):
    """Decorator for a job's ``main``: Ctrl-C prints one line and returns 130 (no traceback).

    Files being written are temporaries of ``results.write_atomic``, which removes them on the interrupt.
    """
    def wrap(main):
        @functools.wraps(main)
        def run(argv=None) -> int:
            try:
                with noted_interrupts():
                    code = main(argv)
                    check_interrupt()
                return code
            except KeyboardInterrupt:
                quiet_finalizers()
                print(f"{prog}: interrupted", file=sys.stderr)
                return EXIT_INTERRUPTED
        return run
    return wrap


def _parse_road(problem, text: str) -> str:
    """The canonical road text: the class letter, or the obstacle spec as given (lower case)."""
    try:
        choice = parse_road_spec(text, problem)
    except RoadError as exc:
        raise UsageError(f"--road: {exc}") from None
    return choice.road_class if choice.kind == "iso" else str(text).strip().lower()


def problem_from_args(args):
    """The problem ``--problem`` names (a bundled name or a TOML path); raises UsageError naming the flag."""
    try:
        return load_problem(args.problem)
    except ProblemError as exc:
        raise UsageError(f"--problem: {exc}") from None


def resolve_problem_and_road(args):
    """Load the problem and check the common flags; raises UsageError with a one-line message.

    Returns
    -------
    (Problem, str)
        The problem and the canonical ``--road`` text (class letter or obstacle spec).
    """
    problem = problem_from_args(args)
    cls = _parse_road(problem, args.road)
    if not (math.isfinite(args.speed) and 0 <= args.speed <= 200):
        raise UsageError(f"--speed {args.speed:g} is not allowed; expected a speed in [0, 200] km/h")
    if not (math.isfinite(args.duration) and 0 < args.duration <= 3600):
        raise UsageError(f"--duration {args.duration:g} is not allowed; expected a time in (0, 3600] s")
    check_theta0(args, problem)
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed} is not allowed; expected an integer >= 0")
    return problem, cls


def check_theta0(args, problem) -> None:
    """Raise UsageError unless |--theta0| [deg] is finite and inside the problem's fall angle."""
    fall = problem.limits.fall_angle_deg
    if not (math.isfinite(args.theta0) and abs(args.theta0) < fall):
        raise UsageError(f"--theta0 {args.theta0:g} is not allowed; expected a pitch in (-{fall:g}, {fall:g}) deg "
                         f"(inside problem {problem.name!r}'s fall angle)")


def check_run_length(args, sample_time: float, steps_per_sample: int = 1) -> int:
    """The number of samples of ``--duration`` at ``sample_time`` [s]; UsageError when below one or too many.

    A run holds at most ``simulate.MAX_SAMPLES`` samples and ``simulate.MAX_STEPS`` integration steps
    (``steps_per_sample`` per sample); the check runs before anything is allocated.
    """
    try:
        return _check_samples(args.duration, sample_time, steps_per_sample)
    except ValueError:
        n = int(round(args.duration / sample_time))
        if n < 1:
            raise UsageError(f"--duration {args.duration:g} is not allowed; it is shorter than one sample "
                             f"({sample_time:g} s)") from None
        raise UsageError(f"--duration {args.duration:g} is not allowed at a {sample_time:g} s sample: "
                         f"{n} samples, {n * steps_per_sample} steps; at most {MAX_SAMPLES} samples and "
                         f"{MAX_STEPS} steps") from None


def add_dt(parser: argparse.ArgumentParser) -> None:
    """--dt: the RK4 step and sample period [s]."""
    parser.add_argument("--dt", type=float, default=1e-3, help="RK4 step and sample period [s] (default 0.001)")


def check_dt(args) -> None:
    """Raise UsageError unless 0 < --dt <= 0.05 s."""
    if not (math.isfinite(args.dt) and 0 < args.dt <= 0.05):
        raise UsageError(f"--dt {args.dt:g} is not allowed; expected a step in (0, 0.05] s")


def initial_state(args) -> np.ndarray:
    """``controllers.start_state`` from --speed [km/h] and --theta0 [deg].

    Every run starts at [0, 0, theta0, v, 0, 0] (SPEC section 3a); roads fade in over their lead-in.
    """
    return start_state(args.speed / 3.6, math.radians(args.theta0))


def make_road(problem, cls: str, args) -> Road:
    """The run's road: the distance travelled plus a margin, at most ``MAX_ROAD_LENGTH`` [m] (it repeats)."""
    length = min((args.speed / 3.6) * args.duration * 1.2 + 20.0, MAX_ROAD_LENGTH)
    try:
        return Road.from_spec(cls, length, seed=args.seed, problem=problem)
    except RoadError as exc:
        raise UsageError(f"--road: {exc}") from None


def make_controller(name: str, problem, speed: float, dt: float | None = None):
    """A registered static law (``CONTROLLERS``) for ``problem`` at ``speed`` [m/s]; the LQR is discrete at
    ``dt`` [s] when given."""
    if name not in CONTROLLERS:
        raise UsageError(f"--controller {name!r} is not allowed; expected one of {', '.join(CONTROLLERS)}")
    return _make_controller(name, problem, speed, dt=dt)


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
        """Advance the bar to simulated time ``t`` [s]."""
        if self.bar is not None:
            t = min(float(t), self.total)
            self.bar.update(t - self.last)
            self.last = t

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.close()
        return False


def check_out(args, job: str) -> Path:
    """``--out`` (default results/<job>/) created and writable, checked before the work; UsageError otherwise."""
    p = Path(args.out) if args.out else Path("results") / job
    flag = f"--out {args.out!r}" if args.out else f"the output folder {str(p)!r}"
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} is not allowed; it exists and is not a folder (expected a folder to write "
                         "results into)")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{flag} is not allowed; it cannot be created ({exc.strerror or exc})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} is not allowed; the folder is not writable")
    return p


def _token(value) -> str:
    """A file-name token: a number as %g with its point written 'p' and its minus 'm' (-0.5 -> m0p5: no dot,
    so nothing is mistaken for a suffix), text with every run of characters outside [A-Za-z0-9+] as '-'."""
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return f"{float(value):g}".replace(".", "p").replace("-", "m")
    return re.sub(r"[^A-Za-z0-9+]+", "-", str(value)).strip("-") or "x"


def output_stem(out: Path, *, problem: str, road: str | None = None, speed_kmh: float | None = None,
                seed: int | None = None, controller: str | None = None, duration_s: float | None = None,
                dt_s: float | None = None, **settings) -> Path:
    """The output path stem naming what was run, always inside ``out``.

    ``<problem>_<road>_<speed>kmh_seed<seed>_<controller>_<duration>s_dt<dt>[_<key>-<value>...]``: entries
    given as None are left out, ``settings`` (e.g. ``horizon=40``, ``integrator="cvodes"``) follow in
    their keyword order. Every part is reduced to [A-Za-z0-9+-] (numbers write their point as 'p'), so no
    name (``../x``) leaves ``out`` and no part looks like a file suffix.
    """
    # (value, prefix, suffix, as a number): the fixed parts in their order
    fixed = ((road, "", "", False), (speed_kmh, "", "kmh", True), (seed, "seed", "", False),
             (controller, "", "", False), (duration_s, "", "s", True), (dt_s, "dt", "", True))
    parts = [_token(problem)]
    parts += [f"{pre}{_token(float(v) if num else v)}{suf}" for v, pre, suf, num in fixed if v is not None]
    parts += [f"{_token(k)}-{_token(v)}" for k, v in settings.items() if v is not None]
    stem = Path(out) / "_".join(parts)
    if stem.resolve().parent != Path(out).resolve():  # pragma: no cover - the tokens cannot hold separators
        raise UsageError(f"output name {stem.name!r} would leave {str(out)!r}")
    return stem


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


def print_json(record: dict) -> None:
    """Print the record as strict JSON (no NaN or Infinity) on one line of standard output."""
    print(strict_json(record))


def status_line(rec: dict) -> str:
    """How the code ran, for summaries: compiled or VM, and any hidden-failure counts."""
    parts = ["compiled (JIT)" if rec.get("compiled") else "CasADi VM (no JIT: slower)"]
    if rec.get("controller_bad_outputs"):
        parts.append(f"{rec['controller_bad_outputs']} samples with a non-finite controller output (zero torque)")
    if rec.get("event_cap_hits"):
        parts.append(f"{rec['event_cap_hits']} samples beyond the contact-event cap")
    return "; ".join(parts)


def _say(args, text: str) -> None:
    if not args.json:
        print(text, file=sys.stderr, flush=True)


def finish(res, stem: Path, args, *, title: str, record_overrides: dict | None = None,
           plot: bool = True, extra_rows=()) -> dict:
    """Save data (npz + json) and a PNG, print the summary table (plus ``extra_rows``) or the JSON record."""
    long_run = res.t.size > _LONG_RUN
    if long_run:
        _say(args, f"saving {res.t.size} samples to {stem}.npz ...")
    save_result(res, stem)
    png = None
    if plot:
        if long_run:
            _say(args, f"plotting {stem}.png ...")
        png = plot_run(res, stem.with_suffix(".png"))
    rec = closed_loop_record(res, **(record_overrides or {}))
    rec["files"] = [str(stem.with_suffix(".npz")), str(stem.with_suffix(".json"))] + ([str(png)] if png else [])
    if rec.get("compiled") is False and res.stats.get("jit_requested"):
        _say(args, "warning: the JIT build failed; the run used CasADi's virtual machine (5-10x slower)")
    if not args.json:
        rows = [("fell", rec["fell"]), ("t_end [s]", rec["t_end_s"]),
                ("max |theta| [deg]", rec["max_abs_theta_deg"]), ("rms theta [deg]", rec["rms_theta_deg"]),
                ("speed rms error [km/h]", rec["speed_rms_error_kmh"]), ("max |tau| [N m]", rec["max_abs_tau"]),
                ("max |tau_w| [N m]", rec["max_abs_tau_w"]), ("saturated fraction", rec["saturated_fraction"]),
                ("flight fraction", rec["flight_fraction"]), *extra_rows, ("ran on", status_line(rec)),
                ("wall [s]", rec["wall_s"]), ("message", rec["message"]), ("files", ", ".join(rec["files"]))]
        print_table(rows, title=title)
    else:
        print_json(rec)
    return rec
