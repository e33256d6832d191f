"""Animation of a run: the road, the wheel and the body to scale, the tyre force, the NMPC's preview and plan.

The drawing's frame is the model's (SPEC section 1): x forward, y up, in metres, one scale on both axes. The
wheel's undeformed tyre touches y, so its centre is at (x, y + r) and the body's point mass at
(x + L sin theta, y + r + L cos theta); the road is drawn at yr(s). With the static compression d0 taken up at
y = yr, a gap between the tyre and the road shows compression below the static one (lift-off when it reaches
d0) and an overlap more compression than static.

Frames are chosen by ``frame_indices``: real-time playback at ``fps`` when the run is short, otherwise
``max_seconds x fps`` frames evenly spread over the run (the time label says how fast it plays). The camera
follows the wheel, with a fixed vertical window for the whole run (``camera_window``).
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Callable

import matplotlib.animation as mpl_animation
import numpy as np
from matplotlib.patches import Circle

from ..problem import Problem
from ..results import SimResult
from .common import STYLE, plt

__all__ = ["animate_run", "frame_indices", "vehicle_geometry", "camera_window", "nmpc_overlays", "FRAME_PX"]

FRAME_PX = (640, 360)  #: frame size [px] (width, height)
_DPI = 100
_WHEEL_COLOR = "#1f3fff"
_BODY_COLOR = "#202020"
_FORCE_COLOR = "#e03020"


def vehicle_geometry(x: np.ndarray, r: float, L: float) -> dict:
    """Wheel centre, tyre bottom and body point of states ``x`` (6,) or (6, n) in the drawing's frame [m].

    Returns
    -------
    dict
        ``wheel`` (x, y + r), ``contact`` (x, y) and ``body`` (x + L sin theta, y + r + L cos theta), each a
        pair of floats or of (n,) arrays.
    """
    x = np.asarray(x, dtype=float)
    s, y, th = x[0], x[1], x[2]
    return {"wheel": (s, y + r), "contact": (s, y), "body": (s + L * np.sin(th), y + r + L * np.cos(th))}


def frame_indices(t: np.ndarray, fps: float, max_seconds: float) -> np.ndarray:
    """Samples shown as frames: min(n, floor(T fps) + 1, max(2, round(max_seconds fps))) evenly spread indices.

    ``T = t[-1] - t[0]`` [s]; the first and the last sample are always shown (one frame for a single sample).
    """
    t = np.asarray(t, dtype=float)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps = {fps!r} is not allowed; expected a frame rate > 0 [1/s]")
    if not (math.isfinite(max_seconds) and max_seconds > 0):
        raise ValueError(f"max_seconds = {max_seconds!r} is not allowed; expected a duration > 0 [s]")
    n = t.size
    if n <= 1:
        return np.zeros(min(n, 1), dtype=int)
    count = min(n, int(math.floor((t[-1] - t[0]) * fps + 1e-9)) + 1, max(2, int(round(max_seconds * fps))))
    count = max(count, 2)
    return np.round(np.linspace(0, n - 1, count)).astype(int)


def camera_window(res: SimResult, i: int, problem: Problem) -> tuple[float, float, float, float]:
    """Axes limits (x_lo, x_hi, y_lo, y_hi) [m] of frame sample ``i``: equal scale, the wheel 40 % from the left.

    The vertical window is the same for the whole run: the lowest road or tyre point minus 0.4 (r + L) up to
    2.2 (r + L) above it (more if the run needs it); the width follows from the frame's aspect ratio.
    """
    v = problem.vehicle
    size = v.r + v.L
    lo = float(min(np.min(res.road[0]), np.min(res.x[1]))) - 0.4 * size
    hi = float(np.max(res.x[1] + v.r + v.L * np.cos(res.x[2]))) + 0.3 * size
    height = max(2.2 * size, hi - lo)
    width = height * FRAME_PX[0] / FRAME_PX[1]
    xc = float(res.x[0, i])
    return xc - 0.4 * width, xc + 0.6 * width, lo, lo + height


def _road_profile(res: SimResult, road) -> tuple[np.ndarray, np.ndarray]:
    """The road along the travelled path: from ``road`` when given, else the samples under the wheel."""
    if road is not None:
        s = np.linspace(np.min(res.x[0]) - 5.0, np.max(res.x[0]) + 5.0, 4000)
        return s, np.asarray(road.height(s))
    order = np.argsort(res.x[0], kind="stable")
    return res.x[0, order], res.road[0, order]


def _check_inputs(res: SimResult, preview, predicted) -> None:
    n = res.t.size
    if n == 0:
        raise ValueError("res has no samples; nothing to animate")
    if preview is not None and (np.ndim(preview) != 3 or np.shape(preview)[:2] != (n, 2)):
        raise ValueError(f"preview has shape {np.shape(preview)}; expected ({n}, 2, M): per sample the previewed "
                         "positions s [m] and heights yr [m]")
    if predicted is not None and (np.ndim(predicted) != 3 or np.shape(predicted)[:2] != (n, 6)):
        raise ValueError(f"predicted has shape {np.shape(predicted)}; expected ({n}, 6, N + 1): per sample the "
                         "planned states")


class _Scene:
    """The artists of one animation, updated per frame."""

    def __init__(self, ax, res: SimResult, problem: Problem, road, with_preview: bool, with_plan: bool):
        v = problem.vehicle
        self.res, self.problem, self.ax = res, problem, ax
        self.load = (v.m + v.mw) * v.g  # static wheel load [N]: its arrow is 0.5 L long
        self.force_scale = 0.5 * v.L / self.load
        s, h = _road_profile(res, road)
        ax.fill_between(s, h, np.min(h) - 10 * (v.r + v.L), color="0.85", lw=0)
        ax.plot(s, h, color="0.35", lw=1.2)
        self.preview_line = ax.plot([], [], color="C2", lw=2.0, alpha=0.8, label="previewed road")[0] \
            if with_preview else None
        self.plan_line = ax.plot([], [], color="C1", lw=1.2, ls="--", label="predicted body")[0] \
            if with_plan else None
        self.wheel = Circle((0, 0), v.r, facecolor=_WHEEL_COLOR, edgecolor="none", zorder=4)
        ax.add_patch(self.wheel)
        self.spoke = ax.plot([], [], color="white", lw=1.0, zorder=4.5)[0]  # shows the wheel's rotation
        self.rod = ax.plot([], [], color=_BODY_COLOR, lw=2.5, zorder=5)[0]
        self.mass = ax.plot([], [], "o", color=_BODY_COLOR, ms=9, zorder=6)[0]
        self.arrow = None
        self.force_text = ax.text(0, 0, "", color=_FORCE_COLOR, fontsize=8, zorder=7)
        self.label = ax.text(0.02, 0.95, "", transform=ax.transAxes, va="top", fontsize=9, zorder=8)
        if with_preview or with_plan:
            ax.legend(loc="upper right", fontsize=7)

    def draw(self, i: int, preview, predicted) -> None:
        res, v = self.res, self.problem.vehicle
        g = vehicle_geometry(res.x[:, i], v.r, v.L)
        self.ax.set_xlim(*camera_window(res, i, self.problem)[:2])
        self.wheel.center = g["wheel"]
        phi = -res.x[0, i] / v.r  # rolling angle [rad]
        self.spoke.set_data([g["wheel"][0], g["wheel"][0] + v.r * np.sin(phi)],
                            [g["wheel"][1], g["wheel"][1] + v.r * np.cos(phi)])
        self.rod.set_data([g["wheel"][0], g["body"][0]], [g["wheel"][1], g["body"][1]])
        self.mass.set_data([g["body"][0]], [g["body"][1]])
        if self.arrow is not None:
            self.arrow.remove()
        F = float(res.F_c[i])
        self.arrow = self.ax.annotate("", xy=(g["contact"][0], g["contact"][1] + self.force_scale * F),
                                      xytext=g["contact"], zorder=7,
                                      arrowprops={"arrowstyle": "-|>", "color": _FORCE_COLOR, "lw": 1.5})
        self.force_text.set_position((g["contact"][0] + 1.5 * v.r, g["contact"][1] + 0.5 * self.force_scale * F))
        self.force_text.set_text(f"F_c = {F:.0f} N")
        if self.preview_line is not None:
            self.preview_line.set_data(preview[i, 0], preview[i, 1])
        if self.plan_line is not None:
            body = vehicle_geometry(predicted[i], v.r, v.L)["body"]
            self.plan_line.set_data(body[0], body[1])
        self.label.set_text(f"t = {res.t[i]:5.2f} s   v = {3.6 * res.x[3, i]:5.1f} km/h")


def _writer(path: Path, fps: float):
    if path.suffix.lower() == ".gif":
        return mpl_animation.PillowWriter(fps=fps)
    if path.suffix.lower() == ".mp4":
        if shutil.which("ffmpeg") is None:
            raise ValueError(f"path = {str(path)!r}: an MP4 needs ffmpeg on PATH, which is absent; use a .gif")
        return mpl_animation.FFMpegWriter(fps=fps)
    raise ValueError(f"path = {str(path)!r} is not allowed; expected a file ending .gif or .mp4")


def animate_run(res: SimResult, path, *, problem: Problem, fps: float = 20.0, max_seconds: float = 8.0,
                road=None, preview: np.ndarray | None = None, predicted: np.ndarray | None = None,
                title: str = "", progress: Callable[[int, int], None] | None = None) -> Path:
    """Write an animation of ``res`` (GIF with Pillow, or MP4 with ffmpeg when ``path`` ends .mp4).

    Parameters
    ----------
    res : SimResult
        The run (states, tyre force, road under the wheel).
    path : path
        Output file, ``.gif`` or ``.mp4``; written to a temporary name and renamed when complete.
    problem : Problem
        Supplies r and L (drawn to scale) and the static load (the force arrow is 0.5 L at (m + mw) g).
    fps : float
        Frame rate [1/s].
    max_seconds : float
        Longest animation [s]; longer runs are subsampled (``frame_indices``).
    road : Road, optional
        The road to draw; default the heights under the wheel along the travelled path.
    preview : (n, 2, M) array, optional
        Per sample the NMPC's previewed road: positions s [m] (row 0) and heights yr [m] (row 1).
    predicted : (n, 6, N + 1) array, optional
        Per sample the NMPC's planned states; the planned body point is drawn.
    title : str
        Figure title (problem, road, speed, controller).
    progress : callable, optional
        Called as ``progress(frames_done, frames_total)`` after each frame.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    writer = _writer(path, fps)
    _check_inputs(res, preview, predicted)
    frames = frame_indices(res.t, fps, max_seconds)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    with plt.rc_context(STYLE):
        fig = plt.figure(figsize=(FRAME_PX[0] / _DPI, FRAME_PX[1] / _DPI), dpi=_DPI)
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_ylim(*camera_window(res, 0, problem)[2:])
        ax.set_xticks([])
        ax.set_yticks([])
        ax.grid(False)
        if title:
            ax.text(0.02, 0.86, title, transform=ax.transAxes, va="top", fontsize=7, color="0.3")
        scene = _Scene(ax, res, problem, road, preview is not None, predicted is not None)
        try:
            with writer.saving(fig, str(tmp), _DPI):
                for done, i in enumerate(frames, start=1):
                    scene.draw(int(i), preview, predicted)
                    writer.grab_frame()
                    if progress is not None:
                        progress(done, frames.size)
            tmp.replace(path)
        finally:
            plt.close(fig)
            if tmp.exists():
                tmp.unlink()
    return path


def nmpc_overlays(res, nm, road, speed: float):
    """The NMPC's previewed road and predicted states per sample, for ``animate_run``.

    ``speed`` is the reference speed [m/s]. The preview is recomputed from the recorded states (it depends
    on x[0] only); the predicted states come from ``res.extra["plan"]`` (n, n_plan) when the run recorded its
    plans, else None.

    Returns
    -------
    (preview (n, 2, M), predicted (n, 6, N + 1) or None)
    """
    times = nm.preview_times()
    n = res.t.size
    preview = np.empty((n, 2, times.size))
    for i in range(n):
        preview[i, 0] = res.x[0, i] + speed * times
        preview[i, 1] = nm.preview(road, res.x[0, i], speed)[0]
    plans = res.extra.get("plan")
    predicted = None
    if plans is not None and np.ndim(plans) == 2 and len(plans) >= n - 1:
        rows = [nm.states(plans[min(i, len(plans) - 1)]) for i in range(n)]
        predicted = np.stack(rows)
    return preview, predicted
