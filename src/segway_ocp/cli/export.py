"""Command-line pieces for deployment: ``--animate`` and ``--export-c`` for the closed-loop jobs.

The job CLIs (``simulate``, ``lqr``, ``nmpc``) add the flags with ``add_animate`` / ``add_export_c`` and call
``write_animation`` after a run and ``export_lqr_from_args`` / ``export_nmpc_from_args`` when ``--export-c``
is given. Progress of the animation goes to stderr (silent with ``--json``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..export import export_lqr, export_nmpc
from ..plots.animation import nmpc_overlays
from .common import UsageError

__all__ = ["add_animate", "add_export_c", "animation_path", "write_animation", "nmpc_overlays",
           "export_lqr_from_args", "export_nmpc_from_args"]


def add_animate(parser: argparse.ArgumentParser) -> None:
    """``--animate [PATH]``: a GIF of the run (default next to the results; MP4 when PATH ends .mp4)."""
    parser.add_argument("--animate", nargs="?", const="", default=None, metavar="PATH",
                        help="write an animation of the run: a GIF (default <results stem>.gif), or an MP4 when "
                             "PATH ends .mp4 and ffmpeg is on PATH; a few seconds, subsampled to 20 fps")


def add_export_c(parser: argparse.ArgumentParser) -> None:
    """``--export-c DIR``: write the controller as standalone C into DIR and build nothing."""
    parser.add_argument("--export-c", default=None, metavar="DIR",
                        help="write the controller as standalone C into DIR (CasADi code generation, header "
                             "segway_controller.h, driver.c, Makefile: make -C DIR; make -C DIR run runs the "
                             "closed loop on this road)")


def animation_path(args, stem: Path) -> Path:
    """The file ``--animate`` asks for: its PATH, or ``stem.gif``."""
    path = Path(args.animate) if args.animate else Path(stem).with_suffix(".gif")
    if path.suffix.lower() not in (".gif", ".mp4"):
        raise UsageError(f"--animate {args.animate!r} is not allowed; expected a path ending .gif or .mp4")
    return path


def _stderr_progress(done: int, total: int) -> None:
    print(f"\ranimation: frame {done}/{total}", end="\n" if done == total else "", file=sys.stderr, flush=True)


def write_animation(res, args, stem: Path, *, problem, road=None, preview=None, predicted=None,
                    title: str = "") -> Path:
    """Write the animation of ``res`` when ``--animate`` was given (progress on stderr unless ``--json``)."""
    from ..plots.animation import animate_run

    path = animation_path(args, stem)
    try:
        return animate_run(res, path, problem=problem, road=road, preview=preview, predicted=predicted,
                           title=title, progress=None if args.json else _stderr_progress)
    except ValueError as exc:
        raise UsageError(f"--animate: {exc}") from None


def export_lqr_from_args(args, problem, road, design, x0=None) -> Path:
    """``--export-c DIR`` of the lqr job: ``design``'s gain and its closed loop over ``road``, sampled at --dt.

    ``x0`` is the start state of the loop [SI: m, m, rad, m/s, m/s, rad/s]; only its tilt is used.
    """
    theta0 = 0.0 if x0 is None else float(x0[2])
    return export_lqr(problem, design.speed, args.export_c, args.dt, road=road, design=design, theta0=theta0,
                      duration=args.duration)


def export_nmpc_from_args(args, nm, road, speed: float, x0=None) -> Path:
    """``--export-c DIR`` of the nmpc job: the RTI step, its helpers and its closed loop.

    ``speed`` is the reference speed [m/s], ``x0`` the start state of the loop [SI] (default upright).
    """
    return export_nmpc(nm, args.export_c, road=road, speed=speed, x0=x0, duration=args.duration)

