"""``python -m segway_ocp.stability --road curb|bump:L``: the obstacle map (``analysis.obstacles``), the highest
obstacle each controller survives per speed."""

from __future__ import annotations

import math
import re
import sys

from ..problem import ProblemError, load_problem
from . import common as cli
from .sweep_args import PROG, exact_number, parse_speeds

__all__ = ["obstacle_specs", "obstacle_main"]


def obstacle_specs(args) -> list:
    """The ``ObstacleSpec`` of each ``--controller`` from the flags (``UsageError``: one line)."""
    from ..analysis.obstacles import ObstacleSpec

    text = str(args.road).strip().lower()
    kind, length = (text if text == "curb" and text.isascii() else None), None
    if text.startswith("bump:") and text.isascii():  # float() reads other scripts' digits too
        kind = "bump"
        try:
            length = float(text.split(":", 1)[1])
        except ValueError:
            length = math.nan
    if kind is None or (length is not None and not (math.isfinite(length) and 0.05 <= length <= 50)):
        raise cli.UsageError(f"--road {args.road!r} is not allowed; expected 'curb' or 'bump:L' with L in "
                             "[0.05, 50] m (the heights are swept)")
    try:
        problem = load_problem(args.problem)
    except ProblemError as exc:
        raise cli.UsageError(f"--problem: {exc}") from None
    speeds = parse_speeds("5:20:5" if args.speeds is None else args.speeds)
    if args.noise_seed is not None and args.sensing in (None, "ideal"):
        raise cli.UsageError(f"--noise-seed {args.noise_seed} is not allowed without --sensing: an ideal run draws no "
                             "noise; expected --sensing NAME|FILE")
    if args.sensing is not None and "," in args.sensing:
        raise cli.UsageError(f"--sensing {args.sensing} is not allowed with --road: the obstacle map takes one "
                             "sensor set; expected one of ideal, a bundled name or a .toml file")
    if any(c not in ("pd", "open") for c in args.controllers):
        cli.check_lqr(args, problem, speeds)
    try:
        return [ObstacleSpec(problem=problem, controller=c, kind=kind, length=length, speeds_kmh=speeds,
                             after_s=args.after, dt=args.dt, theta0_deg=0.0 if args.theta0 is None else args.theta0,
                             resolution=args.resolution, h_max=args.h_max, sensing=args.sensing or "ideal",
                             noise_seed=args.noise_seed or 0)
                for c in args.controllers]
    except ValueError as exc:
        msg = str(exc)
        for field, flag in {"after_s": "--after", "h_max": "--h-max", "speeds_kmh": "--speeds",
                            "controller": "--controller", "resolution": "--resolution", "dt": "--dt",
                            "sensing": "--sensing"}.items():
            if msg.startswith(field + " ="):
                msg = flag + msg[len(field) + 2:]
        raise cli.UsageError(re.sub(r"with controller '([a-z-]+)'", r"with --controller \1", msg)) from None


def obstacle_main(args, specs) -> int:
    """``--road curb|bump:L``: the highest obstacle survived per speed and controller (a table, CSV, JSON, PNG)."""
    import time

    from ..analysis.obstacles import obstacle_limits

    out = cli.check_out(args, "stability")
    cli.work_starts()
    t0 = time.perf_counter()
    limits = {}
    for sp in specs:
        limits[sp.controller] = obstacle_limits(sp, progress=None if args.json else (
            lambda v, b, c=sp.controller: print(f"{PROG}: {c} {exact_number(v)} km/h: {b.highest:g} m "
                                                f"({b.status.message})", file=sys.stderr)))
    rec = _write_obstacles(specs, limits, out, time.perf_counter() - t0)
    if args.json:
        cli.print_json(rec)
        return 0
    sp = specs[0]
    print(f"highest {sp.kind}{'' if sp.length is None else f' ({sp.length:g} m long)'} survived [m], "
          f"{sp.problem.name} ({sp.problem.contact.road_force} law), theta0 {sp.theta0_deg:g} deg, "
          f"{sp.after_s:g} s after the obstacle, resolution {sp.resolution:g} m:")
    print("  km/h " + "".join(f"{s.controller:>16}" for s in specs))
    for v in sp.speeds_kmh:
        print(f"  {exact_number(v):<4} " + "".join(f"{_limit_text(limits[s.controller][v]):>16}" for s in specs))
    print(f"wall {rec['wall_s']:.1f} s; files: " + ", ".join(rec["files"]))
    return 0


def _limit_text(b) -> str:
    return f">={b.highest:g}" if b.status.name == "ABOVE_RANGE" else f"{b.highest:g}"


def _write_obstacles(specs, limits, out, wall) -> dict:
    from ..plots.stability import plot_obstacle_limits
    from ..results import write_json_atomic, write_text_atomic

    sp = specs[0]
    label = "-".join(s.controller for s in specs)
    road = sp.kind if sp.length is None else f"bump-L{cli.exact_text(sp.length)}"
    what = [s.describe() for s in specs]
    stem = cli.output_stem(out, problem=sp.problem, road=road, controller=label, dt_s=sp.dt,
                           after=f"{cli.exact_text(sp.after_s)}s", res=sp.resolution,
                           sensing=cli.sensing_part(sp.sensing),
                           noise_seed=sp.noise_seed if sp.sensing != "ideal" else None, run=what)
    csv, png, js = (stem.parent / f"{stem.name}{end}" for end in (".csv", ".png", ".json"))
    lines = ["controller,speed_kmh,highest_survived_m,lowest_failed_m,status,runs"]
    table = {}
    for s in specs:
        table[s.controller] = {}
        for v, b in limits[s.controller].items():
            lines.append(f"{s.controller},{exact_number(v)},{b.highest:g},"
                         f"{'' if not math.isfinite(b.lowest_failing) else f'{b.lowest_failing:g}'},"
                         f"{b.status.name.lower()},{len(b.evaluations)}")
            table[s.controller][exact_number(v)] = {
                "highest_survived_m": b.highest, "status": b.status.name.lower(),
                "lowest_failed_m": b.lowest_failing if math.isfinite(b.lowest_failing) else None,
                "evaluations": {f"{h:g}": ok for h, ok in sorted(b.evaluations.items())}}
    write_text_atomic(csv, "\n".join(lines) + "\n")
    plot_obstacle_limits(limits, png, title=f"highest {road} survived: {sp.problem.name} "
                                            f"({sp.problem.contact.road_force} law), theta0 {sp.theta0_deg:g} deg")
    rec = {"specs": [s.describe() for s in specs], "limits": table, "wall_s": wall,
           "files": [str(csv), str(png)]}
    write_json_atomic(js, rec)
    return rec
