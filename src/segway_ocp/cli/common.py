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
import functools
import math
import os
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..registry import CONTROLLERS as _REGISTRY
from ..problem import ProblemError, load_problem
from . import flags as _flags
from .flags import EXIT_INTERRUPTED, EXIT_USAGE, MAX_SEED, ArgParser, Limits, UsageError, fail, refuse_unused
from .outputs import (NAME_ROOM, exact_text, guarded_run, noted_interrupts, path_limits, print_interrupted,
                      quiet_finalizers, run_identity, running, written)

if TYPE_CHECKING:
    from ..road import Road

# casadi, scipy, matplotlib and the model are imported inside the functions that need them, so that --help and
# a bad flag answer at once (the imports take seconds)

__all__ = ["UsageError", "ArgParser", "add_common", "parse", "announce", "run_line", "sweep_line", "fail", "resolve_problem_and_road", "make_road",
           "add_dt", "check_dt", "check_theta0", "check_run_length", "check_out", "initial_state",
           "make_controller", "Progress", "output_stem", "job_main", "finish", "print_table",
           "print_json", "status_line", "CONTROLLERS", "DEFAULT_CONTROLLER", "MAX_ROAD_LENGTH", "EXIT_USAGE",
           "EXIT_INTERRUPTED", "noted_interrupts", "print_interrupted", "quiet_finalizers", "refuse_unused", "written",
           "guarded_run", "exact_text", "Limits", "MAX_SEED", "SEED_LIMITS", "SPEED_LIMITS", "THETA0_LIMITS"]

#: names accepted by ``--controller`` of simulate: the registry's static laws
CONTROLLERS = tuple(name for name, entry in _REGISTRY.items() if entry.shared)
DEFAULT_CONTROLLER = "lqr"  #: simulate's default feedback law
MAX_ROAD_LENGTH = 2000.0  # [m]: longer runs drive round the periodic profile again (its table is compiled in)
_LONG_RUN = 200_000  # samples beyond which saving and plotting say so on stderr [-]


SPEED_LIMITS = Limits(0, 200, unit="km/h")  #: --speed of every job
THETA0_LIMITS = Limits(-180, 180, open_lo=True, open_hi=True, unit="deg")  #: --theta0 (the fall angle is checked too)
SEED_LIMITS = Limits(0, MAX_SEED)  #: --seed and --first-seed


def add_common(parser: argparse.ArgumentParser, *, duration: float = 10.0, road: str = "H",
               speed: float = 30.0, problem: str = "paper") -> None:
    """--problem, --road, --speed [km/h], --duration [s], --theta0 [deg], --seed, --out, --json."""
    parser.add_argument("--problem", default=problem, help=f"problem name under problems/ or a TOML path "
                        f"(default {problem})")
    parser.add_argument("--road", default=road, help=f"ISO 8608 road class from the problem's table, or an "
                        f"obstacle bump:H:L, curb:H, pothole:D:L [m] (default {road})")
    parser.add_argument("--speed", type=float, default=speed, limits=SPEED_LIMITS,
                        help=f"forward speed [km/h] (default {speed:g})")
    parser.add_argument("--duration", type=float, default=duration, limits=Limits(0, 3600, open_lo=True, unit="s"),
                        help=f"simulated time [s] (default {duration:g})")
    parser.add_argument("--theta0", type=float, default=5.0, limits=THETA0_LIMITS,
                        help="initial pitch [deg], the disturbance to reject, inside the problem's fall angle "
                             "(default 5; every run starts at [0, 0, theta0, v, 0, 0], SPEC 3a)")
    parser.add_argument("--seed", type=int, default=0, limits=SEED_LIMITS,
                        help="road realisation seed, an integer >= 0 (default 0)")
    parser.add_argument("--compute-delay", type=int, default=0, limits=Limits(0, 1, unit="samples"),
                        help="samples between the state an input is computed from and the sample it is applied in "
                             "(0 or 1; deterministic, the same in every driver; default 0)")
    parser.add_argument("--sensing", default="ideal",
                        help="what the controller reads: ideal (the exact state) or a sensor set, a bundled name "
                             "(default, ride_height, ideal_scanner, clean_scanner) or a .toml file: an EKF's estimate "
                             "from the IMU and the wheel encoder, the NMPC's preview from the scanner, the noise drawn "
                             "from --seed (default ideal)")
    parser.add_argument("--out", default=None, help="output folder (default results/<job>/)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON record on the last line of standard output (no progress bar)")


def parse(parser: argparse.ArgumentParser, argv):
    """``flags.parse``: the namespace, or None after a one-line error (``--help`` exits 0)."""
    return _flags.parse(parser, argv)


def work_starts() -> None:
    """Called by a job once its checks passed: from here on a Ctrl-C that CasADi swallows is remembered
    (``Written.note_interrupts``; casadi is imported here at the latest, so a bad flag never waits for it)."""
    if running():
        written().note_interrupts()


def announce(args, text: str) -> None:
    """The job's first line of output: what is being run, on stdout, as soon as the flags are read (before
    casadi, scipy and python-control load and before the checks that need them), so that a job answers at once.
    Not with ``--json`` (its standard output is the record)."""
    if not getattr(args, "json", False):
        print(text, flush=True)


def run_line(job: str, args, **more) -> str:
    """``announce``'s text for a closed-loop job: ``<job>: problem P, road R, V km/h, D s, seed S, theta0 T deg``
    from the common flags [km/h, s, deg] (as given), then ``more`` as ``key value`` (None left out)."""
    parts = [f"problem {args.problem}", f"road {args.road}", f"{exact_text(args.speed)} km/h",
             f"{exact_text(args.duration)} s", f"seed {args.seed}", f"theta0 {exact_text(args.theta0)} deg"]
    parts += [f"{k.replace('_', ' ')} {v}" for k, v in more.items() if v is not None]
    parts += [f"sensing {args.sensing}"] if getattr(args, "sensing", "ideal") != "ideal" else []
    parts += [f"compute delay {args.compute_delay}"] if getattr(args, "compute_delay", 0) else []
    return f"{job}: " + ", ".join(parts)


def sweep_line(args) -> str:
    """``announce``'s text for the stability job, from its flags as given (before the analysis is imported)."""
    head = f"stability: problem {args.problem}, controller {args.controller}"
    tail = f", sensing {args.sensing}" if getattr(args, "sensing", None) not in (None, "ideal") else ""
    if args.road is not None:
        return f"{head}, obstacle {args.road}, speeds {args.speeds or 'default'} km/h{tail}"
    return (f"{head}, classes {args.classes or 'all'}, speeds {args.speeds or '5:40:5'} km/h, {args.seeds} seeds x "
            f"{exact_text(args.duration)} s{tail}")


def parse_checked(parser: argparse.ArgumentParser, argv, check, header=None):
    """Parse ``argv``, print ``header(args)`` (``announce``: the first line, before the heavy imports) and run
    ``check(args)`` (the flags' checks, before any work).

    Returns ``(args, check(args))``, or ``(None, 2)`` after printing the one-line error of a bad flag.
    """
    args = parse(parser, argv)
    if args is None:
        return None, EXIT_USAGE
    if header is not None:
        announce(args, header(args))
    try:
        checked = check(args)
    except UsageError as exc:
        written().remove()  # a folder a check created (--out) goes again when a later check fails
        return None, fail(parser, exc)
    work_starts()
    return args, checked


def sensing_from_args(args):
    """The ``sensors.Sensing`` ``--sensing`` names (None: ideal), also kept as ``args.sensors``; raises UsageError
    naming the flag."""
    from ..sensors import load_sensing  # noqa: PLC0415

    try:
        args.sensors = load_sensing(args.sensing)
    except ProblemError as exc:
        raise UsageError(f"--sensing: {exc}") from None
    return args.sensors


def sensing_name(args):
    """The output name's ``sensing`` part of a job's ``--sensing`` (``sensing_part``)."""
    return sensing_part(args.sensing)


def sensing_part(text: str):
    """A sensor set in an output name: None for ideal (the names of every run before sensing), else its name or its
    file's stem (never its path)."""
    return None if text == "ideal" else Path(text).stem


def check_run_flags(args, job: str):
    """The checks of a closed-loop job with an RK4 step --dt [s]: ``(problem, road, out folder)``."""
    problem, road = resolve_problem_and_road(args)
    sensing_from_args(args)
    check_dt(args)
    check_run_length(args, args.dt)
    return problem, road, check_out(args, job)


def job_main(prog: str):
    """Decorator for a job's ``main``: Ctrl-C prints one line and returns 130 (no traceback); an OSError one
    line naming the path and returns 2 (``guarded_run``).

    Files being written are temporaries of ``results.write_atomic``, which removes them on the interrupt; the
    finished files of the interrupted or failed run are removed too.
    """
    def wrap(main):
        @functools.wraps(main)
        def run(argv=None) -> int:
            failed: list = []
            with guarded_run(prog, failed) as record:
                code = main(argv)
                record.check_interrupt()
                return code
            return failed[0]
        return run
    return wrap


def _parse_road(problem, text: str) -> str:
    """The canonical road text: the class letter, or the obstacle spec as given (lower case)."""
    from ..road import RoadError, parse_road_spec

    if not str(text).isascii():  # float() reads other scripts' digits: curb:\u0660.\u0660\u0664 would be a curb
        raise UsageError(f"--road {text!r} is not allowed; expected ASCII text: an ISO class letter or bump:H:L, "
                         "curb:H, pothole:D:L [m] with digits 0-9")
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
    if not 0 <= args.seed <= MAX_SEED:
        raise UsageError(f"--seed {args.seed} is not allowed; expected an integer in [0, {MAX_SEED}]")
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
    from ..simulate import MAX_SAMPLES, MAX_STEPS, check_run_length as _check_samples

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


def check_lqr(args, problem, speeds_kmh) -> None:
    """UsageError unless the problem's vehicle and ``[lqr]`` weights give an LQR at every speed [km/h] the job
    balances at: the LQR is the balancing law (and the NMPC's terminal cost and fallback), so a vehicle without
    one is said here, in one line, not by a traceback after the work began."""
    from ..lqr import design_lqr

    for v in speeds_kmh:
        try:
            design_lqr(problem, float(v) / 3.6)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise UsageError(f"--problem {args.problem}: the vehicle has no stabilising LQR at {exact_text(v)} "
                             f"km/h with its [lqr] weights ({exc}); expected a vehicle the jobs can balance") from None


def check_road_table(args, problem, road_class: str, length: float, seed: int) -> None:
    """UsageError unless the problem's road of ``road_class``, ``length`` [m] long, can be built (the wheel's
    envelope needs r below half the road's period, the band below the grid's Nyquist frequency): a problem whose
    numbers pass the loader but not the road table is one line before the work, not a failed worker."""
    from ..road import Road, RoadError

    try:
        Road.from_spec(road_class, length, seed=seed, problem=problem)
    except RoadError as exc:
        raise UsageError(f"--problem {args.problem}: its class {road_class} road cannot be built for this vehicle "
                         f"(vehicle.r = {problem.vehicle.r:g} m): {exc}") from None


def add_dt(parser: argparse.ArgumentParser) -> None:
    """--dt: the RK4 step and sample period [s]."""
    parser.add_argument("--dt", type=float, default=1e-3, limits=Limits(0, 0.05, open_lo=True, unit="s"),
                        help="RK4 step and sample period [s] (default 0.001)")


def check_dt(args) -> None:
    """Raise UsageError unless 0 < --dt <= 0.05 s."""
    if not (math.isfinite(args.dt) and 0 < args.dt <= 0.05):
        raise UsageError(f"--dt {args.dt:g} is not allowed; expected a step in (0, 0.05] s")


def initial_state(args) -> np.ndarray:
    """``controllers.start_state`` from --speed [km/h] and --theta0 [deg].

    Every run starts at [0, 0, theta0, v, 0, 0] (SPEC section 3a); roads fade in over their lead-in.
    """
    from ..controllers import start_state

    return start_state(args.speed / 3.6, math.radians(args.theta0))


def make_road(problem, cls: str, args) -> Road:
    """The run's road: the distance travelled plus a margin, at most ``MAX_ROAD_LENGTH`` [m] (it repeats)."""
    from ..road import Road, RoadError

    length = min((args.speed / 3.6) * args.duration * 1.2 + 20.0, MAX_ROAD_LENGTH)
    try:
        return Road.from_spec(cls, length, seed=args.seed, problem=problem)
    except RoadError as exc:  # the text was checked (_parse_road): the problem's numbers make it unbuildable
        raise UsageError(f"--road {cls} cannot be built for --problem {getattr(args, 'problem', problem.name)} "
                         f"(vehicle.r = {problem.vehicle.r:g} m, road band [{problem.road.n_min:g}, "
                         f"{problem.road.n_max:g}] cycles/m): {exc}") from None


def make_controller(name: str, problem, speed: float, dt: float | None = None):
    """A registered static law (``CONTROLLERS``) for ``problem`` at ``speed`` [m/s]; the LQR is discrete at
    ``dt`` [s] when given."""
    if name not in CONTROLLERS:
        raise UsageError(f"--controller {name!r} is not allowed; expected one of {', '.join(CONTROLLERS)}")
    from ..registry import make  # noqa: PLC0415 - CasADi only once a controller is made

    return make(name, problem, speed, dt=dt)


class Progress:
    """Progress over simulated seconds on stderr: a tqdm bar on a terminal; to a file or a pipe one line per tenth
    of the total crossed, with the share reached (``progress: 4 of 20 simulated s (20 %)``, no '\\r'); nothing when
    disabled (``--json``). Runs that will not be simulated (read from checkpoints) are taken off the total
    (``skip``), so that the share is of the work this run does."""

    def __init__(self, total: float, *, enabled: bool = True, desc: str = "simulated s"):
        self.total = float(total)
        self.enabled = enabled
        self.bar = None
        self.desc = desc
        self.last = 0.0
        self.tenths = 0  # tenths of the total reported as lines

    def __enter__(self):
        if self.enabled and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, desc=self.desc, unit="s", leave=False,
                            bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]")
            written().midline = True  # the bar's line is open: a message starts a new one
        return self

    def update(self, t: float) -> None:
        """Advance to simulated time ``t`` [s]."""
        t = min(float(t), self.total)
        if self.bar is not None:
            self.bar.update(t - self.last)
            self.last = t
        elif self.enabled and self.total > 0 and math.isfinite(t):
            tenths = min(10, int(10.0 * t / self.total + 1e-9))
            if tenths > self.tenths:
                self.tenths = tenths
                # the share reached (a batch can cross several tenths at once: 4 of 24 s is 17 %, not 10 %)
                print(f"progress: {t:.4g} of {self.total:.4g} {self.desc} ({100 * t / self.total:.0f} %)",
                      file=sys.stderr, flush=True)

    def skip(self, seconds: float) -> None:
        """Take ``seconds`` [s] off the total: runs that will not be simulated (read from checkpoints)."""
        self.total = max(0.0, self.total - float(seconds))
        if self.bar is not None:
            self.bar.total = self.total
            self.bar.refresh()

    def note(self, text: str) -> None:
        """A line about the progress on stderr, above the bar on a terminal; nothing when disabled (``--json``:
        the record says it)."""
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)
        elif self.enabled:
            print(text, file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.close()
            self.bar = None
            if exc[0] is None:  # closed in the normal way (leave=False): the bar's line is cleared
                written().midline = False
        return False


def check_out(args, job: str) -> Path:
    """``--out`` (default results/<job>/) created and writable, checked before the work; UsageError otherwise.

    The folder's path leaves ``NAME_ROOM`` bytes for the names of the files inside it within the file system's
    path limit, so a long ``--out`` is refused here and not by the first write after the work.
    """
    p = Path(args.out) if args.out else Path("results") / job
    flag = f"--out {args.out!r}" if args.out else f"the output folder {str(p)!r}"
    path_max, name_max = path_limits(p)
    too_long = [part for part in p.parts if len(os.fsencode(part)) > name_max]
    if too_long or len(os.fsencode(str(p.absolute()))) + 1 + NAME_ROOM > path_max:
        what = (f"its part {too_long[0][:20]!r}... is longer than {name_max} bytes" if too_long else
                f"it is longer than {path_max - NAME_ROOM - 1} bytes (the path limit {path_max} less room for "
                "the file names)")
        raise UsageError(f"{flag[:60]}{'...' if len(flag) > 60 else ''} is not allowed; {what}")
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} is not allowed; it exists and is not a folder (expected a folder to write "
                         "results into)")
    top = p
    while not top.parent.exists() and top.parent != top:
        top = top.parent
    try:
        created = not p.exists()
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{flag} is not allowed; it cannot be created ({exc.strerror or exc})") from None
    if created:
        written().made_chain(top, p)
    if not os.access(p, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} is not allowed; the folder is not writable")
    written().folder(p)
    return p


def _token(value) -> str:
    """A file-name token: a number at full precision (``exact_text``) with its point written 'p' and its minus
    'm' (-0.5 -> m0p5: no dot, so nothing is mistaken for a suffix), text with every run of characters outside
    [A-Za-z0-9+] as '-'."""
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return exact_text(value).replace(".", "p").replace("-", "m")
    return re.sub(r"[^A-Za-z0-9+]+", "-", str(value)).strip("-") or "x"


def output_stem(out: Path, *, problem, road: str | None = None, speed_kmh: float | None = None,
                seed: int | None = None, controller: str | None = None, duration_s: float | None = None,
                dt_s: float | None = None, run=None, **settings) -> Path:
    """The output path stem naming what was run, always inside ``out``.

    ``<problem>_<road>_<speed>kmh_seed<seed>_<controller>_<duration>s_dt<dt>[_<key>-<value>...]_id-<digest>``:
    entries given as None are left out, ``settings`` (e.g. ``horizon=40``, ``integrator="cvodes"``) follow in
    their keyword order, numbers at full precision (``exact_text``). ``problem`` is a Problem (or its name);
    the digest (``run_identity``) covers its file text, every part and ``run`` (the parsed flags), so two runs
    that differ in anything share no name, whatever the readable part shows. Every part is reduced to
    [A-Za-z0-9+-] (numbers write their point as 'p'), so no name (``../x``) leaves ``out`` and no part looks like
    a file suffix; a readable part too long for the file system is cut (the digest keeps names apart).
    """
    # (value, prefix, suffix, as a number): the fixed parts in their order
    fixed = ((road, "", "", False), (speed_kmh, "", "kmh", True), (seed, "seed", "", False),
             (controller, "", "", False), (duration_s, "", "s", True), (dt_s, "dt", "", True))
    name = str(getattr(problem, "name", problem))
    parts = [_token(name)]
    parts += [f"{pre}{_token(float(v) if num else v)}{suf}" for v, pre, suf, num in fixed if v is not None]
    parts += [f"{_token(k)}-{_token(v)}" for k, v in settings.items() if v is not None]
    ident = run_identity(problem, run, **{"fixed": [v for v, *_ in fixed], "settings": settings})
    readable = "_".join(parts)[:NAME_ROOM - 40]  # room for _id-<digest> and the longest suffix
    stem = Path(out) / f"{readable}_id-{ident}"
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
    from ..results import strict_json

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
    from ..plots import plot_run
    from ..results import closed_loop_record, save_result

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
    rec["files"] += [str(rec[k]) for k in ("animation", "export_c") if rec.get(k)]  # everything this run wrote
    # the vertical excursion the README and the paper's cross-check quote: RMS of y over every sample [m]
    rec["y_rms_m"] = float(np.sqrt(np.mean(np.square(res.x[1])))) if res.t.size else None
    if rec.get("compiled") is False and res.stats.get("jit_requested"):
        _say(args, "warning: the JIT build failed; the run used CasADi's virtual machine (5-10x slower)")
    if not args.json:
        rows = [("status", rec["status"]), ("success", rec["success"]), ("fell", rec["fell"]),
                ("t_end [s]", rec["t_end_s"]),
                ("max |theta| [deg]", rec["max_abs_theta_deg"]), ("rms theta [deg]", rec["rms_theta_deg"]),
                ("speed rms error [km/h]", rec["speed_rms_error_kmh"]), ("max |tau| [N m]", rec["max_abs_tau"]),
                ("max |tau_w| [N m]", rec["max_abs_tau_w"]), ("saturated fraction", rec["saturated_fraction"]),
                ("flight fraction", rec["flight_fraction"]), ("y rms [m]", rec["y_rms_m"]), *extra_rows,
                *([("sensing", rec["sensing"]), ("pitch estimate rms [deg]", rec["theta_estimate_rms_deg"]),
                   ("NIS mean (4 if consistent)", rec["nis_mean"])] if "nis_mean" in rec else []),
                ("ran on", status_line(rec)),
                ("wall [s]", rec["wall_s"]), ("message", rec["message"]), ("files", ", ".join(rec["files"]))]
        print_table(rows, title=title)
    else:
        print_json(rec)
    return rec
