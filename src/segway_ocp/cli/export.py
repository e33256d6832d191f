"""Command-line pieces for deployment: ``--animate`` and ``--export-c`` for the closed-loop jobs.

The job CLIs (``simulate``, ``lqr``, ``nmpc``) add the flags with ``add_animate`` / ``add_export_c`` and call
``write_animation`` after a run and ``export_lqr_from_args`` / ``export_nmpc_from_args`` when ``--export-c``
is given. Progress of the animation goes to stderr (silent with ``--json``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

from .common import UsageError, written

__all__ = ["add_animate", "add_export_c", "animation_path", "check_animate", "check_export_c", "write_animation",
           "nmpc_overlays", "export_lqr_from_args", "export_nmpc_from_args"]

#: the first words of the README.txt an export writes: a folder holding it is an earlier export (replaced)
EXPORT_MARK = "Standalone C of a segway_ocp controller"


def nmpc_overlays(*args, **kwargs):
    """``plots.animation.nmpc_overlays`` (imported on first use: matplotlib and casadi load slowly)."""
    from ..plots.animation import nmpc_overlays as overlays

    return overlays(*args, **kwargs)


def _writable_place(path: Path) -> str | None:
    """Why a file or folder cannot be created at ``path`` (None: it can): the nearest existing ancestor must be
    a writable folder."""
    q = path.absolute().parent
    while not q.exists() and q != q.parent:
        q = q.parent
    if not q.is_dir():
        return f"{str(q)!r} is not a folder"
    if not os.access(q, os.W_OK | os.X_OK):
        return f"the folder {str(q)!r} is not writable"
    return None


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


def check_animate(args, stem: Path) -> Path | None:
    """``--animate``'s file, checked before the work (suffix, not a folder, a writable place, ffmpeg for MP4):
    the path, or None without the flag; UsageError naming the flag otherwise."""
    if args.animate is None:
        return None
    text = args.animate
    if text and (text.endswith(("/", os.sep)) or Path(text).is_dir()):
        raise UsageError(f"--animate {text!r} is not allowed; it is a folder (expected a file path ending .gif "
                         "or .mp4, or no value for <results stem>.gif)")
    path = animation_path(args, stem)
    if path.exists() and not path.is_file():
        raise UsageError(f"--animate {text!r} is not allowed; it exists and is not a file")
    why = _writable_place(path)
    if why:
        raise UsageError(f"--animate {text!r} is not allowed; it cannot be written ({why})")
    if path.suffix.lower() == ".mp4" and shutil.which("ffmpeg") is None:
        raise UsageError(f"--animate {text!r} is not allowed; an MP4 needs ffmpeg on PATH, which is not found "
                         "(expected a path ending .gif, or install ffmpeg)")
    written().path(path)
    return path


def check_export_c(args) -> Path | None:
    """``--export-c DIR`` checked before the work: DIR is new, empty or an earlier export (its README.txt says
    so), never a file or a folder of the user's own sources (their Makefile would be overwritten); None without
    the flag, UsageError naming the flag otherwise."""
    if args.export_c is None:
        return None
    text = args.export_c
    d = Path(text)
    if d.exists() and not d.is_dir():
        raise UsageError(f"--export-c {text!r} is not allowed; it exists and is not a folder (expected a new or "
                         "empty folder, or an earlier export)")
    if d.is_dir():
        names = sorted(p.name for p in d.iterdir())
        readme = d / "README.txt"
        earlier = readme.is_file() and readme.read_text(encoding="utf-8", errors="replace").startswith(EXPORT_MARK)
        if names and not earlier:
            raise UsageError(f"--export-c {text!r} is not allowed; the folder holds files that are not a segway_ocp "
                             f"export ({', '.join(names[:3])}{', ...' if len(names) > 3 else ''}), which it would "
                             "overwrite (expected a new or empty folder, or an earlier export)")
        if not os.access(d, os.W_OK | os.X_OK):
            raise UsageError(f"--export-c {text!r} is not allowed; the folder is not writable")
    else:
        why = _writable_place(d / "x")
        if why:
            raise UsageError(f"--export-c {text!r} is not allowed; it cannot be created ({why})")
    written().new_dir(d)
    return d


def _stderr_progress(done: int, total: int) -> None:
    """Frames drawn: one line rewritten on a terminal; to a file or a pipe a line per tenth (no '\\r' piles)."""
    if sys.stderr.isatty():
        print(f"\ranimation: frame {done}/{total}", end="\n" if done == total else "", file=sys.stderr, flush=True)
        written().midline = done != total
    elif done == total or done % max(1, total // 10) == 0:
        print(f"animation: frame {done}/{total}", file=sys.stderr, flush=True)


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


def _applied(res):
    """The inputs a run applied at its samples, (samples, 2) [N m] (``SimResult.u`` holds the last one over the
    final state): what ``make run`` compares the C loop's with."""
    return None if res is None or res.t.size < 2 else res.u[:, :res.t.size - 1].T


def export_lqr_from_args(args, problem, road, design, x0=None, res=None) -> Path:
    """``--export-c DIR`` of the lqr job: ``design``'s gain and its closed loop over ``road``, sampled at --dt.

    ``x0`` is the start state of the loop [SI: m, m, rad, m/s, m/s, rad/s]; only its tilt is used. ``res``: the
    run whose inputs ``make run`` compares the C loop's with.
    """
    from ..export import export_lqr

    theta0 = 0.0 if x0 is None else float(x0[2])
    return export_lqr(problem, design.speed, args.export_c, args.dt, road=road, design=design, theta0=theta0,
                      duration=args.duration, compute_delay=args.compute_delay, reference=_applied(res),
                      sensing=getattr(args, "sensors", None), seed=args.seed)


def export_nmpc_from_args(args, nm, road, speed: float, x0=None, res=None) -> Path:
    """``--export-c DIR`` of the nmpc job: the RTI step, its helpers and its closed loop.

    ``speed`` is the reference speed [m/s], ``x0`` the start state of the loop [SI] (default upright), ``res``
    the run whose inputs ``make run`` compares the C loop's with.
    """
    from ..export import export_nmpc

    return export_nmpc(nm, args.export_c, road=road, speed=speed, x0=x0, duration=args.duration,
                       compute_delay=args.compute_delay, reference=_applied(res),
                       sensing=getattr(args, "sensors", None), seed=args.seed)

