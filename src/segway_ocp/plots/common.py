"""Figures (the only module that imports matplotlib; headless Agg backend, never shown)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..results import SimResult, write_atomic  # noqa: E402

__all__ = ["plot_run", "save_figure", "STYLE"]

STYLE = {"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9, "axes.titlesize": 10,
         "legend.fontsize": 8, "lines.linewidth": 1.0}


def save_figure(fig, path) -> Path:
    """Save ``fig`` atomically (``results.write_atomic``: a unique temporary name, then a rename) and close it.

    The format follows the suffix of ``path`` (``.png``, ``.pdf``, ``.svg``).
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    try:
        write_atomic(path, lambda fh: fig.savefig(fh, format=fmt, bbox_inches="tight"))
    finally:
        plt.close(fig)
    return path


def plot_run(res: SimResult, path, *, title: str = "") -> Path:
    """Road [mm], vertical displacement [mm], pitch [deg], torques [N m] and tyre force [N] against time [s].

    Parameters
    ----------
    res : SimResult
    path : path-like
        PNG to write (atomically).
    title : str
        Figure title (default the road label); a fall is appended.
    """
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(5, 1, figsize=(7.5, 8.5), sharex=True)
        t = res.t
        ax[0].plot(t, 1e3 * res.road[0], color="0.3")
        ax[0].set_ylabel("road yr(x) [mm]")
        ax[1].plot(t, 1e3 * res.x[1], color="C0")
        ax[1].set_ylabel("y [mm]")
        ax[2].plot(t, np.degrees(res.x[2]), color="C1")
        ax[2].set_ylabel("theta [deg]")
        ax[3].step(t, res.u[0], where="post", label="tau (body)")
        ax[3].step(t, res.u[1], where="post", label="tau_w (wheel)")
        ax[3].set_ylabel("torque [N m]")
        ax[3].legend(loc="upper right")
        ax[4].plot(t, res.F_c, color="C2", label="tyre force")
        flight = ~res.contact
        if flight.any():
            ax[4].fill_between(t, 0, res.F_c.max() if res.F_c.size else 1, where=flight, color="C3", alpha=0.25,
                               step="post", label="flight")
        ax[4].set_ylabel("F_c [N]")
        ax[4].set_xlabel("time [s]")
        ax[4].legend(loc="upper right")
        head = title or res.config.get("road_label", "")
        if res.fell:
            head += f"  (FELL at {res.t_end:.2f} s)"
        ax[0].set_title(head)
        return save_figure(fig, path)
