"""``python -m segway_ocp.paper``: the seed paper's Figs. 3-10 recomputed from the model, and REPORT.md.

Runs the stages of ``paper.compute`` on the chosen problem (``--problem``, default ``paper``; every constant comes
from it, including its tyre-force law ``[contact] road_force``), draws each stage's figures
(``plots.paper``), judges the seed's claims (``paper.claims``) and writes ``fig03_roads.png`` ...
``fig10b_segway_speed.png``, ``REPORT.md`` and ``paper.json`` (every number, the claims with their verdicts and
the facts behind them, settings and run times) into a folder of ``--out`` (default results/paper) named by what
was run: ``<problem>_seed<seed>_mode-quick|full_id-<digest>`` (``cli.output_stem``: the digest covers the problem
file's text and every flag), so two different runs never write into one folder.

A run writes into a hidden temporary folder beside it and renames it into place when every file is written: an
interrupted or failed run leaves nothing of its own behind (its temporary folder is removed; one left by a
killed process is removed at the next start), and the folder of an earlier identical run stays whole until the
new one replaces it.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from dataclasses import asdict
from pathlib import Path
from types import SimpleNamespace

from ..problem import Problem
from . import common as cli

__all__ = ["build_parser", "run", "main"]

PROG = "python -m segway_ocp.paper"
STAGES = ("roads", "responses", "indicator", "lyapunov", "lorenz", "speed sweep", "cross-check", "report")


class _Stages:
    """Wall time per stage; a tqdm bar over the stages on a terminal, one line per stage to a file or a pipe."""

    def __init__(self, enabled: bool):
        self.bar = None
        self.lines = enabled and not sys.stderr.isatty()
        self.wall: dict[str, float] = {}
        self._name, self._t = None, 0.0
        if enabled and not self.lines:
            from tqdm import tqdm

            self.bar = tqdm(total=len(STAGES), desc="paper", unit="stage", leave=False)
            cli.written().midline = True  # the bar's line is open: a message starts a new one

    def start(self, name: str) -> None:
        self._close_stage()
        self._name, self._t = name, time.perf_counter()
        if self.bar is not None:
            self.bar.set_postfix_str(name)
        elif self.lines:
            print(f"paper: stage {STAGES.index(name) + 1} of {len(STAGES)}: {name}", file=sys.stderr, flush=True)

    def _close_stage(self) -> None:
        if self._name is not None:
            self.wall[self._name] = time.perf_counter() - self._t
            if self.bar is not None:
                self.bar.update(1)
        self._name = None

    def close(self) -> None:
        self._close_stage()
        if self.bar is not None:
            self.bar.close()
            self.bar = None
            cli.written().midline = False


def _cross_check_road(problem: Problem, seed: int):
    """The road ``python -m segway_ocp.lqr`` builds for the cross-check case (its own ``make_road``)."""
    from ..paper import compute

    c = compute.CROSS_CHECK
    args = SimpleNamespace(speed=c["speed_kmh"], duration=c["duration_s"], seed=seed, road=c["road"])
    return cli.make_road(problem, c["road"], args)


def _stages(problem: Problem, settings, seed: int, factory, out: Path, st: _Stages) -> tuple[dict, list]:
    """Every stage with its figures; returns the report's numbers and the figure paths."""
    from ..paper import compute
    from ..plots import paper as figures

    st.start("roads")
    roads = compute.road_numbers(problem, settings, seed)
    lin = compute.linear_numbers(problem)
    files = [figures.fig3(roads, out)]
    st.start("responses")
    road_h = compute.class_h_road(problem, settings, seed)
    runs = compute.main_runs(problem, settings, road_h, factory)
    resp = compute.response_numbers(runs, settings)
    files += [figures.fig4(runs, out), figures.fig5(runs, resp, out), figures.fig6(runs, resp, out),
              figures.fig7(runs, resp, out, settings)]
    st.start("indicator")
    si = compute.indicator(problem, settings, road_h, factory)
    st.start("lyapunov")
    lyap = compute.lyapunov_rows(problem, settings, factory)
    files.append(figures.fig8(si, lyap, runs, problem, out))
    st.start("lorenz")
    lor = compute.lorenz(settings)
    files += figures.fig9(lor, out) + [figures.fig10(lor, out)]
    st.start("speed sweep")
    sweep = compute.speed_sweep(problem, settings, factory)
    files.append(figures.fig10b(sweep, out))
    st.start("cross-check")
    check = compute.cross_check(problem, _cross_check_road(problem, seed), seed)
    nums = compute.collect_numbers(problem, roads=roads, lin=lin, resp=resp, controller=runs["controller"], si=si,
                                   lyap=lyap, lor=lor, sweep=sweep, check=check)
    return nums, files


def run(problem: Problem, out, *, settings=None, seed: int = 0, progress: bool = True, controller=None) -> dict:
    """Compute everything, write the figures, REPORT.md and paper.json into ``out``; return the summary.

    Parameters
    ----------
    problem : Problem
    out : path-like
        Output folder (created).
    settings : compute.Settings
        ``compute.FULL`` (default) or ``compute.QUICK``.
    seed : int
        Road realisation seed.
    progress : bool
        Show a progress bar on a terminal.
    controller : callable, optional
        ``(problem, speed [m/s]) -> Controller``; default the LQR (``closed_loop.default_controller_factory``).

    Returns
    -------
    dict
        ``problem``, ``settings``, ``seed``, ``counts``, ``claims`` (rows with verdicts and facts), ``files``,
        ``timings_s`` [s] and ``numbers``.
    """
    from ..analysis.closed_loop import default_controller_factory
    from ..paper import claims, compute, report
    from ..results import json_safe, write_json_atomic, write_text_atomic

    settings = compute.FULL if settings is None else settings
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    factory = default_controller_factory() if controller is None else controller
    st = _Stages(progress)
    try:
        nums, files = _stages(problem, settings, seed, factory, out, st)
        st.start("report")
        rows = claims.evaluate(nums)
        names = [Path(f).name for f in files]
        timings = dict(st.wall)
        timings["report"] = 0.0
        write_text_atomic(out / "REPORT.md", report.markdown(nums, settings, rows, timings, names))
        st.close()
        summary = {"problem": problem.name, "settings": asdict(settings), "seed": seed, "counts": report.counts(rows),
                   "claims": rows, "files": names + ["REPORT.md", "paper.json"], "timings_s": dict(st.wall),
                   "numbers": nums}
        write_json_atomic(out / "paper.json", json_safe(summary))
    finally:
        st.close()
    return summary


def build_parser() -> cli.ArgParser:
    """The job's flags: --problem, --out, --quick, --seed, --json."""
    parser = cli.ArgParser(prog=PROG,
                           description="Regenerate the seed paper's Figs. 3-10 from segway_ocp's model and write "
                                       "REPORT.md, a table of the seed's claims with verdicts.")
    parser.add_argument("--problem", default="paper", help="problem name under problems/ or a TOML path "
                        "(default paper: the seed's vehicle and road table; its [contact] road_force is used)")
    parser.add_argument("--out", default=None, help="output folder (default results/paper)")
    parser.add_argument("--quick", action="store_true", help="short runs and coarse sweeps (about 15 s)")
    parser.add_argument("--seed", type=int, default=0, limits=cli.SEED_LIMITS,
                        help="road realisation seed, an integer >= 0 (default 0)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON summary on the last line of standard output (no progress bar)")
    return parser


def run_folder(out: Path, problem: Problem, args) -> Path:
    """The folder of this run inside ``out``, named by what was run (problem identity, seed, quick or full)."""
    return cli.output_stem(out, problem=problem, seed=args.seed, mode="quick" if args.quick else "full", run=args)


def _staged(folder: Path) -> Path:
    """A new hidden temporary folder beside ``folder`` (``results.temporary_name``), removed whole if the run
    fails or is interrupted; the stale ones of killed processes are removed first."""
    from ..analysis.checkpoints import clean_stale_temporaries
    from ..results import temporary_name

    clean_stale_temporaries(folder.parent)
    tmp = temporary_name(folder)
    cli.written().new_dir(tmp)
    tmp.mkdir()
    return tmp


def _publish(tmp: Path, folder: Path) -> None:
    """Move the finished temporary folder to ``folder``, replacing an earlier identical run's folder."""
    from ..results import temporary_name

    old = None
    if folder.exists():
        old = temporary_name(folder)
        os.replace(folder, old)
    os.replace(tmp, folder)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _check(args):
    """The flags' checks: ``(problem, out folder)``; raises UsageError naming the flag."""
    from ..paper import compute

    problem = cli.problem_from_args(args)
    if problem.contact.slip or problem.motor is not None:  # the seed's analyses: a rolling wheel, no envelope
        what = "traction = 'slip'" if problem.contact.slip else "a [motor] envelope"
        raise cli.UsageError(f"--problem {args.problem}: has {what}; the seed paper's analyses are defined on its "
                             "rolling-wheel model without a motor envelope (use --problem paper or transporter)")
    c = compute.CROSS_CHECK
    try:  # the lqr cross-check drives on one of the problem's classes: said now, not after a minute of work
        _cross_check_road(problem, args.seed)
    except cli.UsageError as exc:
        raise cli.UsageError(f"--problem {args.problem}: the paper's cross-check needs its road class {c['road']} "
                             f"at {c['speed_kmh']:g} km/h ({exc})") from None
    cli.check_lqr(args, problem, sorted({0.0, c["speed_kmh"]}))
    return problem, cli.check_out(args, "paper")


@cli.job_main(PROG)
def main(argv=None) -> int:
    """``python -m segway_ocp.paper [--problem paper] [--out results/paper] [--quick] [--seed 0] [--json]``."""
    args, checked = cli.parse_checked(build_parser(), argv, _check, header=lambda a: (
        f"paper: problem {a.problem}, {'quick' if a.quick else 'full'} run, seed {a.seed}"))
    if args is None:
        return checked
    problem, base = checked
    from ..paper import compute

    t0 = time.perf_counter()
    out = run_folder(base, problem, args)
    tmp = _staged(out)
    summary = run(problem, tmp, settings=compute.QUICK if args.quick else compute.FULL, seed=args.seed,
                  progress=not args.json)
    _publish(tmp, out)
    wall = time.perf_counter() - t0
    x = summary["numbers"]["cross_check"]
    rec = {"problem": problem.name, "quick": bool(args.quick), "seed": args.seed, "counts": summary["counts"],
           "road_force": summary["numbers"]["problem"]["road_force"], "cross_check_y_rms_m": x["y_rms_m"],
           "folder": str(out), "files": [str(out / f) for f in summary["files"]], "wall_s": wall}
    if args.json:
        cli.print_json(rec)
    else:
        cli.print_table([("claims reproduced", summary["counts"]["reproduced"]),
                         ("claims that differ", summary["counts"]["differs"]),
                         ("road force", rec["road_force"]),
                         (f"y RMS, lqr case (class {x['road']}, {x['speed_kmh']:g} km/h, {x['duration_s']:g} s) [m]",
                          f"{x['y_rms_m']:.6g}"),
                         ("report", str(out / "REPORT.md")), ("wall [s]", wall)],
                        title=f"paper: {problem.name} ({'quick' if args.quick else 'full'})")
    return 0
