"""``python -m segway_ocp.stability``: stability maps over road class x speed x road seed, in-process or on Dask.

Outputs (in ``--out``, default results/stability/) are named by what was run: problem, controller, classes,
speed range, seeds, duration and a digest of every setting (``output_stem``), so sweeps of different classes
or speeds into one folder never overwrite each other. Finished cells are checkpointed under
``<out>/checkpoints/<key>/`` (``analysis.checkpoints``); rerunning the same command resumes, saying how many
cells it read from there, and its progress counts only the cells it runs. Ctrl-C stops: one line, exit status
130, finished cells kept, temporary files removed.

``--controller lqr,nmpc,nmpc-nopreview`` computes each controller's map on the same roads and seeds
(``analysis.stability_compare``; checkpoints per controller, class and speed) and writes them as one NetCDF with
a ``controller`` dimension, one CSV, one JSON and one figure (the maps side by side, the P(fall) difference to
the first controller, the critical speed per class of each). ``--road curb`` or ``--road bump:L`` computes the
obstacle map instead (``analysis.obstacles``): the highest obstacle each controller survives per speed, by a
search on the height grid (``--resolution``, default 0.005 m; 8 heights per batch on the compiled loop), from
theta0 = 0 unless ``--theta0`` is given; it runs in this process (``--scheduler`` is not used for it).
"""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path

import numpy as np

from ..problem import ProblemError, load_problem
from ..registry import CONTROLLERS  # the one registry (it imports no numerics)
from . import common as cli
from .stability_obstacles import obstacle_main as _obstacle_main, obstacle_specs as _obstacle_specs
from .sweep_args import PROG, exact_number, parse_classes, parse_speeds, variation_args

# the analysis (casadi, scipy, xarray, dask) is imported inside the functions: --help and a bad flag answer at once

__all__ = ["parse_speeds", "parse_classes", "output_stem", "main", "MAX_SEEDS", "MAX_RUN_SECONDS_PER_CELL"]

MAX_SEEDS = 200  # road seeds per cell (one batch of runs on the compiled loop, a road table column each)
MAX_RUN_SECONDS_PER_CELL = 4000.0  # seeds x duration [s]: a cell's trajectories are held in memory at once
#: flags only the ISO map uses, and only the obstacle map (``--road``) uses (dests): the other refuses them
ISO_ONLY = ("classes", "seeds", "first_seed", "duration", "settle", "threshold", "scheduler", "workers", "timeout",
            "fresh", "vary", "perturb", "redesign", "compute_delay")
OBSTACLE_ONLY = ("resolution", "h_max", "after", "noise_seed")


def output_stem(out, spec, controller: str | None = None, vary: tuple | None = None):
    """The outputs' path stem in ``out``: what was run, and a digest of every setting (two sweeps, two names).

    ``cli.common.output_stem`` with the classes (a range like ``A-H`` when contiguous), the speed range, the
    seeds and a 10-digit digest of ``spec.describe()`` (exact speeds, seeds, theta0, settle, threshold), e.g.
    ``transporter_lqr_20s_dt0p001_classes-A-H_speeds-5-40kmh_seeds-0-19_id-1a2b3c4d5e``; ``controller``
    replaces the spec's (maps of several controllers: ``lqr-nmpc-nmpc-nopreview``). ``vary`` (name, values) and
    the spec's perturbations add ``vary-<name>-<values>`` and ``perturb-<name>``. The name's digest
    (``cli.output_stem``) covers the problem's file text too: a copy that kept the bundled name is another map.
    """
    from ..road import class_table

    table = sorted(class_table(spec.problem))
    idx = [table.index(c) for c in spec.classes]
    contiguous = len(idx) > 1 and idx == list(range(idx[0], idx[0] + len(idx)))
    classes = f"{spec.classes[0]}-{spec.classes[-1]}" if contiguous else "".join(spec.classes)
    v = spec.speeds_kmh
    speeds = exact_number(v[0]) if len(v) == 1 else f"{exact_number(v[0])}-{exact_number(v[-1])}"
    s = spec.seeds
    seeds = f"{s[0]}-{s[-1]}" if s == tuple(range(s[0], s[-1] + 1)) else f"{len(s)}of{s[0]}-{s[-1]}"
    what = {k: val for k, val in spec.describe().items() if k != "key"}
    what["controller"] = controller or spec.controller
    extra = {}
    if vary is not None:
        what["vary"] = [vary[0], list(vary[1])]
        if vary[0] == "sensing":  # every set's numbers, not only its name: an edited file is another map
            from ..sensors import load_sensing  # noqa: PLC0415

            what["sensing_sets"] = [repr(load_sensing(v)) for v in vary[1]]
        extra["vary"] = vary[0] + "-" + "-".join(Path(v).stem if isinstance(v, str) else exact_number(v)
                                                 for v in vary[1])  # a sensor file by its name, not its path
    if spec.sensing != "ideal":
        extra["sensing"] = cli.sensing_part(spec.sensing)
    if spec.compute_delay:
        extra["delay"] = spec.compute_delay
    if spec.perturb:
        extra["perturb"] = "-".join(p.name for p in spec.perturb) + ("-redesign" if spec.redesign else "")
    return cli.output_stem(out, problem=spec.problem, controller=controller or spec.controller,
                           duration_s=spec.duration,
                           dt_s=spec.dt, classes=classes, speeds=speeds.replace(".", "p") + "kmh", seeds=seeds,
                           **extra, run=what)


def _parser():
    parser = cli.ArgParser(prog=PROG, description="Stability maps over road class x speed x road seed (P(fall), "
                                                  "critical speeds, ISO 2631-1 comfort, lift-off), in-process or "
                                                  "on Dask.")
    parser.add_argument("--problem", default="transporter",
                        help="problem name under problems/ or a TOML path (default transporter)")
    parser.add_argument("--controller", default="lqr",
                        help=f"feedback law, or several comma-separated (maps side by side, the first the "
                             f"reference of the differences): {', '.join(CONTROLLERS)} (default lqr)")
    parser.add_argument("--road", default=None,
                        help="obstacle map instead of the ISO map: 'curb' or 'bump:L' (L the bump length [m]): "
                             "the highest obstacle survived per speed, by bisection on the height")
    parser.add_argument("--resolution", type=float, default=0.005, limits=cli.Limits(0, 1, open_lo=True, unit="m"),
                        help="obstacle height resolution [m] (default 0.005)")
    parser.add_argument("--h-max", type=float, default=0.3, limits=cli.Limits(0, 1, open_lo=True, unit="m"),
                        help="largest obstacle height searched [m] (default 0.3)")
    parser.add_argument("--after", type=float, default=5.0, limits=cli.Limits(0, 600, open_lo=True, unit="s"),
                        help="obstacle map: simulated time after the wheel reaches the obstacle [s] (default 5)")
    parser.add_argument("--noise-seed", type=int, default=None, limits=cli.SEED_LIMITS,
                        help="obstacle map with --sensing: the seed of the sensors' noise and the scan (default 0)")
    parser.add_argument("--classes", default=None,
                        help="road classes, a range like A-H or a list like A,C,H (default: all of the problem's)")
    parser.add_argument("--speeds", default=None,
                        help="speeds [km/h]: START:STOP:STEP with STOP included, or a list (default 5:40:5; with "
                             "--road 5:20:5)")
    parser.add_argument("--seeds", type=int, default=20, limits=cli.Limits(1, MAX_SEEDS),
                        help="road seeds per cell, 1-200, seeds x duration <= 4000 s (default 20)")
    parser.add_argument("--first-seed", type=int, default=0, limits=cli.SEED_LIMITS,
                        help="first road seed, >= 0 (default 0)")
    parser.add_argument("--duration", type=float, default=20.0, limits=cli.Limits(1, 3600, unit="s"),
                        help="simulated time per run [s] (default 20)")
    parser.add_argument("--dt", type=float, default=1e-3, limits=cli.Limits(0, 0.005, open_lo=True, unit="s"),
                        help="plant RK4 step [s], at most 0.005; with nmpc it must divide the NMPC sample time "
                             "(default 0.001)")
    parser.add_argument("--theta0", type=float, default=None, limits=cli.THETA0_LIMITS,
                        help="initial pitch [deg] (default 5 for the ISO maps, 0 with --road)")
    parser.add_argument("--settle", type=float, default=None, limits=cli.Limits(0, 3600, unit="s"),
                        help="start of each run left out of the comfort measures [s] (default min(3, duration - 1))")
    parser.add_argument("--threshold", type=float, default=0.05, limits=cli.Limits(0, 1, open_hi=True),
                        help="P(fall) above which a speed is critical (default 0.05)")
    parser.add_argument("--scheduler", default=None,
                        help="'local' for a LocalCluster on this machine, or a Dask scheduler ADDRESS "
                             "(tcp://host:port); default: in-process")
    parser.add_argument("--workers", type=int, default=None, limits=cli.Limits(1, 1024),
                        help="worker processes of --scheduler local, one thread each (default: one per core)")
    parser.add_argument("--timeout", type=float, default=5.0, limits=cli.Limits(0, 3600, open_lo=True, unit="s"),
                        help="seconds to wait for --scheduler ADDRESS (default 5)")
    parser.add_argument("--vary", default=None, action="append", metavar="NAME=V1,V2,...",
                        help="a map axis over one problem parameter by its dotted name, e.g. contact.mu=0.2,0.5,0.8 "
                             "(each value a problem of its own: every controller designed on it)")
    parser.add_argument("--perturb", default=None, action="append", metavar="NAME=uniform:LO:HI",
                        help="a plant parameter drawn per road seed, e.g. vehicle.m=uniform:65:135 (repeatable); "
                             "the controllers keep their nominal design (mismatch)")
    parser.add_argument("--redesign", action="store_true",
                        help="with --perturb: design each run's controller on its drawn vehicle (lqr, pd only)")
    parser.add_argument("--sensing", default=None, metavar="ideal|NAME|FILE[,...]",
                        help="what every controller reads: ideal (the exact state; default) or a sensor set (a "
                             "bundled name: default, ride_height, ideal_scanner, clean_scanner; or a .toml file): an "
                             "EKF's estimate, the noise drawn from each run's road seed; several, comma-separated: a "
                             "map axis 'sensing' (the obstacle map takes one)")
    parser.add_argument("--compute-delay", type=int, default=None, limits=cli.Limits(0, 1, unit="samples"),
                        help="samples between the state an input is computed from and the sample it is applied in "
                             "(0 or 1, the same in every driver; default 0)")
    parser.add_argument("--out", default=None, help="output folder (default results/stability/)")
    parser.add_argument("--fresh", action="store_true",
                        help="compute every cell anew, not reading the checkpoints of earlier runs (nothing is "
                             "deleted: they are overwritten cell by cell as the new ones finish)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON record on the last line of standard output (no progress bar)")
    return parser


_SPEC_FLAGS = {"duration": "--duration", "dt": "--dt", "theta0_deg": "--theta0", "settle_s": "--settle",
               "threshold": "--threshold", "redesign": "--redesign", "sensing": "--sensing"}


def _sensing_values(args) -> tuple:
    """``--sensing A[,B,...]``: one sensor set, or several as a map axis (``args.vary_values`` = ("sensing",
    names)); each checked in one line before any work."""
    items = tuple(x.strip() for x in (args.sensing or "ideal").split(","))
    if not all(items) or len(set(items)) != len(items):
        raise cli.UsageError(f"--sensing {args.sensing!r} is not allowed; expected distinct sensor sets (ideal, a "
                             "bundled name or a .toml file), comma-separated, none empty")
    if len(items) > 1 and args.vary_values is not None:
        raise cli.UsageError(f"--sensing {args.sensing} is not allowed with --vary: one map axis; expected one "
                             "sensor set")
    from ..sensors import load_sensing  # noqa: PLC0415

    for x in items:
        try:
            load_sensing(x)
        except ProblemError as exc:
            raise cli.UsageError(f"--sensing: {exc}") from None
    if len(items) > 1:
        args.vary_values = ("sensing", items)
    return items


def _check_counts(args) -> None:
    # a cell is one batch holding every seed's road and trajectory in memory: bound it (about 0.5 GB)
    if not 1 <= args.seeds <= MAX_SEEDS:
        raise cli.UsageError(f"--seeds {args.seeds} is not allowed; expected an integer in [1, {MAX_SEEDS}]")
    if math.isfinite(args.duration) and args.seeds * args.duration > MAX_RUN_SECONDS_PER_CELL:
        raise cli.UsageError(f"--seeds {args.seeds} with --duration {args.duration:g} is not allowed; expected "
                             f"seeds x duration <= {MAX_RUN_SECONDS_PER_CELL:g} s per cell")
    if not 0 <= args.first_seed <= cli.MAX_SEED - args.seeds + 1:
        raise cli.UsageError(f"--first-seed {args.first_seed} with --seeds {args.seeds} is not allowed; expected "
                             f"an integer in [0, {cli.MAX_SEED - args.seeds + 1}] (the last seed at most "
                             f"{cli.MAX_SEED})")
    if args.workers is not None and args.workers < 1:
        raise cli.UsageError(f"--workers {args.workers} is not allowed; expected an integer >= 1")
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise cli.UsageError(f"--timeout {args.timeout:g} is not allowed; expected seconds > 0")


def _spec_from_args(args):
    from ..analysis.stability import SweepSpec
    from ..analysis.stability_compare import compare_specs

    try:
        problem = load_problem(args.problem)
    except ProblemError as exc:
        raise cli.UsageError(f"--problem: {exc}") from None
    classes = parse_classes(args.classes, problem)
    speeds = parse_speeds("5:40:5" if args.speeds is None else args.speeds)
    _check_counts(args)
    perturb, args.vary_values = variation_args(args, problem)
    sensing = _sensing_values(args)
    try:
        spec = SweepSpec(problem=problem, controller=args.controllers[0], classes=classes, speeds_kmh=speeds,
                         seeds=tuple(range(args.first_seed, args.first_seed + args.seeds)),
                         duration=args.duration, dt=args.dt, theta0_deg=5.0 if args.theta0 is None else args.theta0,
                         settle_s=min(3.0, args.duration - 1.0) if args.settle is None else args.settle,
                         threshold=args.threshold, perturb=perturb, redesign=args.redesign,
                         sensing=sensing[0], compute_delay=args.compute_delay or 0)
        compare_specs(spec, args.controllers)  # every controller's spec is valid before any work
    except ValueError as exc:
        msg = str(exc)
        for field, flag in _SPEC_FLAGS.items():
            if msg.startswith(field + " ="):
                msg = flag + msg[len(field) + 2:]
        raise cli.UsageError(re.sub(r"with controller '([a-z-]+)'", r"with --controller \1", msg)) from None
    if any(c not in ("pd", "open") for c in args.controllers):
        cli.check_lqr(args, problem, speeds)
    cli.check_road_table(args, problem, classes[0], spec.road_length, spec.seeds[0])
    return spec


def _client(args):
    """The Dask client of ``--scheduler`` (None: in-process); raises UsageError if it cannot connect."""
    from ..analysis.stability import connect, local_client

    if args.scheduler is None:
        return None
    if args.scheduler == "local":
        from .._casadi import usable_cores

        return local_client(args.workers or usable_cores())
    try:
        return connect(args.scheduler, args.timeout)
    except ConnectionError as exc:
        raise cli.UsageError(f"--scheduler: {exc}") from None


def _close(client, args) -> None:
    if client is None:
        return
    cluster = getattr(client, "cluster", None)
    client.close()
    if cluster is not None and args.scheduler == "local":
        cluster.close()


def _print_tables(ds, spec, file=None) -> None:
    file = file or sys.stdout
    speeds = ds["speed"].values
    head = "class " + "".join(f"{exact_number(v):>9}" for v in speeds)
    print(f"P(fall) [%], {len(spec.seeds)} seeds per cell, speed [km/h]:", file=file)
    print("  " + head, file=file)
    for i, c in enumerate(ds["class"].values):
        print(f"  {c:<5} " + "".join(f"{100 * p:9.0f}" for p in ds["p_fall"].values[i]), file=file)
    print("mean a_v (ISO 2631-1 total value, upright runs) [m/s^2]:", file=file)
    print("  " + head, file=file)
    for i, c in enumerate(ds["class"].values):
        row = "".join(f"{a:9.3g}" if math.isfinite(a) else f"{'no value':>9}" for a in ds["a_v_mean"].values[i])
        print(f"  {c:<5} " + row, file=file)
    print(f"critical speed (lowest with P(fall) > {spec.threshold:g}) [km/h]:", file=file)
    for c, v in zip(ds["class"].values, ds["critical_speed_kmh"].values):
        print(f"  {c:<5} " + (f"{v:g}" if math.isfinite(v) else f"none up to {speeds[-1]:g}"), file=file)


def _nested(a) -> list:
    return [[(float(x) if math.isfinite(x) else None) for x in row] for row in np.asarray(a, dtype=float)]


def _write_outputs(res, spec, out, scheduler: str | None) -> dict:
    """The map's NetCDF, CSV, PNG and JSON, each written atomically; returns the JSON record."""
    from ..analysis import checkpoints
    from ..analysis.stability_stats import summary_csv
    from ..plots.stability import plot_map
    from ..results import write_json_atomic, write_text_atomic

    ds = res.dataset
    stem = output_stem(out, spec)
    nc, csv, png, js = (stem.parent / f"{stem.name}{end}" for end in (".nc", "_summary.csv", ".png", ".json"))
    checkpoints.write_netcdf_atomic(ds, nc)
    write_text_atomic(csv, summary_csv(ds))
    plot_map(ds, png, title=_title(spec))
    crit = {str(c): (float(v) if math.isfinite(v) else None)
            for c, v in zip(ds["class"].values, ds["critical_speed_kmh"].values)}
    rec = {**spec.describe(), "runs": spec.n_runs, "cells_computed": len(res.computed),
           "cells_resumed": len(res.resumed), "scheduler": scheduler or "in-process",
           "critical_speed_kmh": crit, "p_fall": _nested(ds["p_fall"].values),
           "a_v_mean": _nested(ds["a_v_mean"].values), "aw_z_mean": _nested(ds["aw_z_mean"].values),
           "aw_x_mean": _nested(ds["aw_x_mean"].values), "messages": list(res.messages), "wall_s": res.wall_s,
           "files": [str(nc), str(csv), str(png)]}
    write_json_atomic(js, rec)
    return rec


def _title(spec) -> str:
    return (f"stability map: {spec.problem.name}, {spec.controller}, {len(spec.seeds)} seeds x "
            f"{spec.duration:g} s, theta0 {spec.theta0_deg:g} deg")


def _on_plan(bar, spec, label=None):
    """A sweep's ``on_plan``: one line saying how many cells were read from the checkpoints (none: no line), and
    their runs taken off the progress total, so that progress counts only the runs simulated. The arguments
    before the two counts name the sweep (the controller of a comparison, the value of ``--vary``): ``label``
    writes them (default: comma-separated)."""
    def plan(*what):
        *who, read, cells = what
        bar.skip(read * len(spec.seeds) * spec.duration)
        if not read:
            return
        head = ""
        if who:
            head = (label(*who) if label else ", ".join(map(str, who))) + ": "
        left = "nothing to run" if read == cells else f"{cells - read} to run"
        bar.note(f"{PROG}: {head}{read} of {cells} cell{'' if cells == 1 else 's'} read from the checkpoints; {left}")
    return plan


def _run(spec, args, out, cells: list):
    """Run the sweep and write its outputs; returns (SweepResult, JSON record)."""
    from ..analysis import checkpoints
    from ..analysis.stability import run_sweep

    for f in checkpoints.clean_stale_temporaries(out):  # a map write killed in an earlier run
        print(f"{PROG}: removed {f}, a temporary file left by an interrupted write", file=sys.stderr)
    client = _client(args)
    try:
        with cli.Progress(spec.n_runs * spec.duration, enabled=not args.json) as bar:
            res = run_sweep(spec, client=client, checkpoint=out / "checkpoints", resume=not args.fresh,
                            progress=bar.update, on_plan=_on_plan(bar, spec), on_cell=lambda *cell: cells.append(cell),
                            on_message=lambda msg: print(f"{PROG}: {msg}", file=sys.stderr))
    finally:
        _close(client, args)
    return res, _write_outputs(res, spec, out, args.scheduler)


def main(argv=None) -> int:
    """``python -m segway_ocp.stability``: a stability map (see the module notes and ``--help``).

    Exit status: 0 done, 2 bad arguments (one line on stderr), 130 interrupted (Ctrl-C; finished cells stay
    checkpointed).
    """
    failed: list = []
    with cli.guarded_run(PROG, failed):  # Ctrl-C at start-up, an OSError: one line (and 130 or 2)
        return _main(argv)
    return failed[0]


def _main(argv) -> int:
    """``main`` inside ``noted_interrupts`` (a Ctrl-C swallowed by CasADi still stops the sweep).

    Returns
    -------
    int
        0 done, 2 bad arguments (one line on stderr), 130 interrupted (Ctrl-C; finished cells checkpointed).
    """
    parser = _parser()
    args = cli.parse(parser, argv)
    if args is None:
        return 2
    cells: list = []
    where = None
    cli.announce(args, cli.sweep_line(args))
    try:
        args.controllers = _controllers(args.controller)
        if args.road is not None:
            cli.refuse_unused(args, parser, ISO_ONLY, "with --road (the obstacle map)")
            return _obstacle_main(args, _obstacle_specs(args))
        cli.refuse_unused(args, parser, OBSTACLE_ONLY, "without --road (only the obstacle map uses it)")
        spec = _spec_from_args(args)
        out = cli.check_out(args, "stability")
        cli.work_starts()
        where = out / "checkpoints"
        if args.vary_values is not None:
            return _vary_main(spec, args, out, cells)
        if len(args.controllers) > 1:
            return _compare_main(spec, args, out, cells)
        where = where / spec.key()
        res, rec = _run(spec, args, out, cells)
    except cli.UsageError as exc:
        return cli.fail(parser, exc)
    except KeyboardInterrupt:
        cli.quiet_finalizers()
        if args.road is not None:  # the obstacle search keeps no cells
            cli.print_interrupted(PROG)
            return cli.EXIT_INTERRUPTED
        if where is not None:  # a checkpoint write the interrupt cut short inside h5netcdf
            from ..analysis import checkpoints

            checkpoints.remove_own_temporaries(where)
        kept = f"; finished cells are checkpointed in {where} (run the same command to resume)" if where else ""
        n = len(cells)
        cli.print_interrupted(PROG, f" after {n} cell{'' if n == 1 else 's'} of this run{kept}")
        return cli.EXIT_INTERRUPTED
    if args.json:
        cli.print_json(rec)
    else:
        print(_title(spec))
        _print_tables(res.dataset, spec)
        print(f"cells computed {rec['cells_computed']}, resumed {rec['cells_resumed']}; wall {rec['wall_s']:.1f} s")
        print("files: " + ", ".join(rec["files"]))
    return 0


def _controllers(text: str) -> tuple:
    """``--controller``: one or more distinct names, comma-separated, none empty (``lqr,`` and ``lqr,,pd`` are
    refused: an empty item is a typo, not a request for fewer maps)."""
    items = [x.strip() for x in str(text).split(",")]
    if not all(items) or any(x not in CONTROLLERS for x in items) or len(set(items)) != len(items):
        raise cli.UsageError(f"--controller {text!r} is not allowed; expected one or more distinct names of "
                             f"{', '.join(CONTROLLERS)}, comma-separated, none empty")
    from ..analysis.stability_compare import parse_controllers

    try:
        return parse_controllers(text)
    except ValueError as exc:
        raise cli.UsageError("--" + str(exc).replace(" =", "", 1)) from None


def _vary_main(spec, args, out, cells: list) -> int:
    """``--vary NAME=V1,...``: the map (one controller or several) at each value, stacked along NAME."""
    from ..analysis import checkpoints
    from ..analysis.stability_stats import summary_csv
    from ..analysis.stability_compare import run_varied
    from ..plots.stability import plot_vary
    from ..results import write_json_atomic, write_text_atomic

    name, values = args.vary_values
    for f in checkpoints.clean_stale_temporaries(out):
        print(f"{PROG}: removed {f}, a temporary file left by an interrupted write", file=sys.stderr)
    client = _client(args)
    n = len(args.controllers)
    try:
        with cli.Progress(spec.n_runs * spec.duration * n * len(values), enabled=not args.json) as bar:
            vr = run_varied(spec, args.controllers, name, values, client=client, checkpoint=out / "checkpoints",
                            resume=not args.fresh, progress=bar.update, on_cell=lambda *cell: cells.append(cell),
                            on_plan=_on_plan(bar, spec, lambda v, *c: ", ".join([f"{name}={exact_number(v)}", *c])),
                            on_message=lambda msg: print(f"{PROG}: {msg}", file=sys.stderr))
    finally:
        _close(client, args)
    ds, label = vr.dataset, "-".join(args.controllers)
    stem = output_stem(out, spec, controller=label, vary=(name, values))
    nc, csv, png, js = (stem.parent / f"{stem.name}{end}" for end in (".nc", "_summary.csv", ".png", ".json"))
    checkpoints.write_netcdf_atomic(ds, nc)
    rows, crit = [], {}
    for v in values:
        for c in args.controllers:
            d = ds.sel({name: v if isinstance(v, str) else float(v)})
            d = d.sel(controller=c) if n > 1 else d
            lines = summary_csv(d).splitlines()
            rows += ([f"{name},controller," + lines[0]] if not rows else []) + [
                f"{exact_number(v)},{c}," + x for x in lines[1:]]
            crit.setdefault(c, {})[exact_number(v)] = {
                str(k): (float(s) if math.isfinite(s) else None)
                for k, s in zip(d["class"].values, d["critical_speed_kmh"].values)}
    write_text_atomic(csv, "\n".join(rows) + "\n")
    plot_vary(ds, name, png, title=_title(spec).replace(f", {spec.controller},", f", {label}, {name} varied,"))
    sweeps = [list(r.results.values()) if n > 1 else [r] for r in vr.results]  # per value, per controller
    counts = {exact_number(v): {"computed": sum(len(r.computed) for r in rs),
                                "resumed": sum(len(r.resumed) for r in rs)} for v, rs in zip(values, sweeps)}
    rec = {**{k: v for k, v in spec.describe().items() if k not in ("key", "controller")}, "controllers":
           list(args.controllers), "vary": name, "values": list(values), "critical_speed_kmh": crit,
           "cells": counts, "keys": [s.key() for s in vr.specs], "wall_s": vr.wall_s,
           "files": [str(nc), str(csv), str(png), str(js)]}
    write_json_atomic(js, rec)
    if args.json:
        cli.print_json(rec)
        return 0
    speeds = ds["speed"].values
    print(f"critical speed [km/h] per class against {name} ('>{exact_number(speeds[-1])}': none in the sweep):")
    print(f"  {'class':<6}{'controller':<16}" + "".join(f" {exact_number(v):>9}" for v in values))
    for k in ds["class"].values:
        for c in args.controllers:
            cells_ = [crit[c][exact_number(v)][str(k)] for v in values]
            print(f"  {str(k):<6}{c:<16}" + "".join(
                f" {exact_number(x) if x is not None else '>' + exact_number(speeds[-1]):>9}" for x in cells_))
    print("cells computed / resumed per value: " + ", ".join(f"{v} {c['computed']} / {c['resumed']}"
                                                            for v, c in counts.items()))
    print(f"wall {vr.wall_s:.1f} s; files: " + ", ".join(rec["files"]))
    return 0


# ----------------------------------------------------------------------------------------------------------------
# maps of several controllers


def _compare_record(cmp, spec, files, scheduler) -> dict:
    ds = cmp.dataset
    per = {}
    for c in ds["controller"].values:
        d = ds.sel(controller=c)
        r = cmp.results[c]
        per[str(c)] = {"critical_speed_kmh": {str(k): (float(v) if math.isfinite(v) else None)
                                              for k, v in zip(d["class"].values, d["critical_speed_kmh"].values)},
                       "critical_speed_minus_ref_kmh": _nested([d["critical_speed_minus_ref_kmh"].values])[0],
                       "p_fall": _nested(d["p_fall"].values), "p_fall_minus_ref": _nested(d["p_fall_minus_ref"].values),
                       "a_v_mean": _nested(d["a_v_mean"].values), "aw_z_mean": _nested(d["aw_z_mean"].values),
                       "aw_x_mean": _nested(d["aw_x_mean"].values), "lift_offs_mean": _nested(d["lift_offs_mean"].values),
                       "cells_computed": len(r.computed), "cells_resumed": len(r.resumed), "wall_s": r.wall_s,
                       "messages": list(r.messages), "key": json.loads(r.dataset.attrs["spec"])["key"]}
    what = {k: v for k, v in spec.describe().items() if k not in ("key", "controller")}
    return {**what, "controllers": list(ds["controller"].values), "reference": str(ds["controller"].values[0]),
            "runs": spec.n_runs * len(per), "scheduler": scheduler or "in-process", "maps": per,
            "wall_s": cmp.wall_s, "files": [str(f) for f in files]}


def _write_compare(cmp, spec, out, scheduler) -> dict:
    from ..analysis import checkpoints
    from ..analysis.stability_stats import summary_csv
    from ..plots.stability import plot_compare
    from ..results import write_json_atomic, write_text_atomic

    ds = cmp.dataset
    label = "-".join(str(c) for c in ds["controller"].values)
    stem = output_stem(out, spec, controller=label)
    nc, csv, png, js = (stem.parent / f"{stem.name}{end}" for end in (".nc", "_summary.csv", ".png", ".json"))
    checkpoints.write_netcdf_atomic(ds, nc)
    rows = []
    for c in ds["controller"].values:
        lines = summary_csv(ds.sel(controller=c)).splitlines()
        rows += (["controller," + lines[0]] if not rows else []) + [f"{c}," + x for x in lines[1:]]
    write_text_atomic(csv, "\n".join(rows) + "\n")
    plot_compare(ds, png, title=_title(spec).replace(f", {spec.controller},", f", {label},"))
    rec = _compare_record(cmp, spec, [nc, csv, png], scheduler)
    write_json_atomic(js, rec)
    return rec


def _print_compare(ds, spec) -> None:
    ref = str(ds["controller"].values[0])
    for c in ds["controller"].values:
        print(f"== controller {c}")
        _print_tables(ds.sel(controller=c), spec)
    speeds = ds["speed"].values
    print(f"critical speed [km/h] per class ('>{exact_number(speeds[-1])}': none in the sweep), and minus {ref}:")
    print("  class " + "".join(f"{str(c):>16}" for c in ds["controller"].values))
    for i, k in enumerate(ds["class"].values):
        cells = []
        for c in ds["controller"].values:
            v = float(ds["critical_speed_kmh"].sel(controller=c).values[i])
            d = float(ds["critical_speed_minus_ref_kmh"].sel(controller=c).values[i])
            txt = exact_number(v) if math.isfinite(v) else f">{exact_number(speeds[-1])}"
            cells.append(txt + (f" ({d:+g})" if math.isfinite(d) and str(c) != ref else ""))
        print(f"  {k:<5} " + "".join(f"{x:>16}" for x in cells))


def _compare_main(spec, args, out, cells: list) -> int:
    from ..analysis import checkpoints
    from ..analysis.stability_compare import run_maps

    for f in checkpoints.clean_stale_temporaries(out):
        print(f"{PROG}: removed {f}, a temporary file left by an interrupted write", file=sys.stderr)
    client = _client(args)
    try:
        with cli.Progress(spec.n_runs * spec.duration * len(args.controllers), enabled=not args.json) as bar:
            cmp = run_maps(spec, args.controllers, client=client, checkpoint=out / "checkpoints",
                           resume=not args.fresh, progress=bar.update, on_plan=_on_plan(bar, spec),
                           on_cell=lambda *cell: cells.append(cell),
                           on_message=lambda msg: print(f"{PROG}: {msg}", file=sys.stderr))
    finally:
        _close(client, args)
    rec = _write_compare(cmp, spec, out, args.scheduler)
    if args.json:
        cli.print_json(rec)
        return 0
    _print_compare(cmp.dataset, spec)
    print("cells computed / resumed: " + ", ".join(f"{c} {m['cells_computed']} / {m['cells_resumed']}"
                                                   for c, m in rec["maps"].items()))
    print(f"wall {rec['wall_s']:.1f} s; files: " + ", ".join(rec["files"]))
    return 0
