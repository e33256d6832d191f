"""Figure of a stability map: P(fall), critical speed per class, and comfort over speed x class."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.colors import LogNorm

from ..analysis.comfort import COMFORT_LIMITS
from .common import STYLE, plt, save_figure

__all__ = ["plot_map"]


def _p_fall_panel(ax, fig, ds, speeds, thr) -> None:
    p = ds["p_fall"].values
    im = ax.imshow(p, origin="lower", cmap="Reds", vmin=0, vmax=1, aspect="auto")
    crit = ds["critical_speed_kmh"].values
    for i in range(p.shape[0]):
        for j in range(p.shape[1]):
            ax.text(j, i, f"{100 * p[i, j]:.0f}", ha="center", va="center", fontsize=7,
                    color="white" if p[i, j] > 0.6 else "black")
        if np.isfinite(crit[i]):
            j = int(np.flatnonzero(speeds == crit[i])[0])
            ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=1.6, color="k"))
    fig.colorbar(im, ax=ax, label="P(fall)")
    ax.set_title(f"P(fall) [%], {int(ds['n_runs'].values.flat[0])} seeds per cell "
                 f"(box: critical speed, P > {thr:g})")


def _critical_panel(ax, ds, classes, speeds, thr) -> None:
    crit = ds["critical_speed_kmh"].values
    y = np.arange(len(classes))
    finite = np.isfinite(crit)
    ax.plot(crit[finite], y[finite], "o-", color="C3", label=f"lowest speed with P(fall) > {thr:g}")
    if (~finite).any():
        ax.plot(np.full((~finite).sum(), speeds[-1]), y[~finite], ">", color="C2", ms=8,
                label=f"none up to {speeds[-1]:g} km/h")
    ax.set_yticks(y, classes)
    ax.set_xlim(0, speeds[-1] * 1.08 if speeds[-1] > 0 else 1)
    ax.set_ylim(-0.5, len(classes) - 0.5)
    ax.set_xlabel("critical speed [km/h]")
    ax.set_ylabel("road class")
    ax.legend(loc="lower left")
    ax.set_title("critical speed per class")


def _comfort_panel(ax, fig, values, label) -> None:
    a = np.ma.masked_invalid(values)
    pos = a.compressed()
    pos = pos[pos > 0]
    norm = LogNorm(vmin=pos.min(), vmax=max(pos.max(), pos.min() * 1.01)) if pos.size else None
    im = ax.imshow(a, origin="lower", cmap="viridis", norm=norm, aspect="auto")
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            masked = np.ma.is_masked(a[i, j])
            bright = norm is not None and not masked and norm(a[i, j]) > 0.6
            ax.text(j, i, "no value" if masked else f"{a[i, j]:.2g}", ha="center", va="center", fontsize=6,
                    color="k" if bright or masked else "w")
    if pos.size:
        cb = fig.colorbar(im, ax=ax, label=label)
        for x in COMFORT_LIMITS:
            if norm.vmin <= x <= norm.vmax:
                cb.ax.axhline(x, color="w", lw=0.8)
    ax.set_title(f"mean {label.split(' [')[0]} of upright runs (lines: ISO 2631-1 Annex C limits)")


def plot_map(ds, path, *, title: str = "") -> Path:
    """P(fall), critical speed and comfort (a_w vertical and fore-aft) over speed x class, in one PNG.

    Parameters
    ----------
    ds : xarray.Dataset
        A summarised sweep (``analysis.stability.run_sweep(...).dataset``); speeds in km/h.
    path : path
        The PNG to write.
    title : str
        Figure title.

    Returns
    -------
    Path
        ``path``.
    """
    classes = [str(c) for c in ds["class"].values]
    speeds = ds["speed"].values
    thr = ds.attrs.get("threshold", 0.05)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(2, 2, figsize=(11, 8.5))
        _p_fall_panel(ax[0, 0], fig, ds, speeds, thr)
        _critical_panel(ax[0, 1], ds, classes, speeds, thr)
        _comfort_panel(ax[1, 0], fig, ds["aw_z_mean"].values, "a_w vertical (Wk) [m/s^2]")
        _comfort_panel(ax[1, 1], fig, ds["aw_x_mean"].values, "a_w fore-aft (Wd) [m/s^2]")
        for axis in (ax[0, 0], ax[1, 0], ax[1, 1]):
            axis.set_xticks(range(len(speeds)), [f"{v:g}" for v in speeds])
            axis.set_yticks(range(len(classes)), classes)
            axis.set_xlabel("speed [km/h]")
            axis.set_ylabel("road class")
            axis.grid(False)
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        return save_figure(fig, path)
