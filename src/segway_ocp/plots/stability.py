"""Figures of the stability maps: one map (P(fall), critical speed per class, comfort over speed x class), maps
of several controllers with their differences, and the obstacle limits against speed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.colors import LogNorm

from ..analysis.comfort import COMFORT_LIMITS
from .common import STYLE, plt, save_figure

__all__ = ["plot_map", "plot_compare", "plot_obstacle_limits", "plot_vary"]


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


def _finish_grid(fig, axes, speeds, classes, title, path) -> Path:
    """Speed [km/h] x class ticks and labels on the map panels, the title, and the PNG written."""
    for axis in axes:
        axis.set_xticks(range(len(speeds)), [f"{v:g}" for v in speeds])
        axis.set_yticks(range(len(classes)), classes)
        axis.set_xlabel("speed [km/h]")
        axis.set_ylabel("road class")
        axis.grid(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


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
        return _finish_grid(fig, (ax[0, 0], ax[1, 0], ax[1, 1]), speeds, classes, title, path)


def _diff_panel(ax, fig, d, name, ref) -> None:
    im = ax.imshow(d, origin="lower", cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
    for i in range(d.shape[0]):
        for j in range(d.shape[1]):
            ax.text(j, i, f"{100 * d[i, j]:+.0f}", ha="center", va="center", fontsize=7,
                    color="white" if abs(d[i, j]) > 0.6 else "black")
    fig.colorbar(im, ax=ax, label="difference in P(fall)")
    ax.set_title(f"P(fall) of {name} minus {ref} [points]")


def _critical_compare_panel(ax, ds, classes, speeds) -> None:
    y = np.arange(len(classes))
    n = len(ds["controller"].values)
    for k, c in enumerate(ds["controller"].values):
        crit = ds["critical_speed_kmh"].sel(controller=c).values
        off = (k - (n - 1) / 2) * 0.12
        shown = np.where(np.isfinite(crit), crit, speeds[-1] * 1.04)
        ax.plot(shown, y + off, "o-", color=f"C{k}", label=str(c))
        if (~np.isfinite(crit)).any():
            ax.plot(shown[~np.isfinite(crit)], (y + off)[~np.isfinite(crit)], ">", color=f"C{k}", ms=8)
    ax.set_yticks(y, classes)
    ax.set_xlim(0, speeds[-1] * 1.1 if speeds[-1] > 0 else 1)
    ax.set_xlabel(f"critical speed [km/h] (>: none up to {speeds[-1]:g})")
    ax.set_ylabel("road class")
    ax.legend(loc="lower left")
    ax.set_title("critical speed per class")


def plot_compare(ds, path, *, title: str = "") -> Path:
    """Maps of several controllers side by side (P(fall), box at the critical speed), the P(fall) difference
    of each to the first, and the critical speed per class of all, in one PNG.

    ``ds`` is ``analysis.stability_compare.run_maps(...).dataset`` (dims controller, class, speed [km/h], seed);
    ``path`` and ``title`` as for ``plot_map``. Returns ``path``.
    """
    names = [str(c) for c in ds["controller"].values]
    classes = [str(c) for c in ds["class"].values]
    speeds = ds["speed"].values
    thr = ds.attrs.get("threshold", 0.05)
    n = len(names)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(2, n, figsize=(5.2 * n, 8.5), squeeze=False)
        for k, c in enumerate(names):
            _p_fall_panel(ax[0, k], fig, ds.sel(controller=c), speeds, thr)
            ax[0, k].set_title(f"{c}: P(fall) [%] (box: critical speed)")
        for k, c in enumerate(names[1:]):
            _diff_panel(ax[1, k], fig, ds["p_fall_minus_ref"].sel(controller=c).values, c, names[0])
        _critical_compare_panel(ax[1, n - 1], ds, classes, speeds)
        return _finish_grid(fig, list(ax[0]) + list(ax[1, :n - 1]), speeds, classes, title, path)


def plot_obstacle_limits(limits: dict, path, *, title: str = "") -> Path:
    """The highest obstacle survived against speed, one line per controller (open marker: above the range).

    ``limits`` maps controller -> {speed [km/h]: ``analysis.obstacles.Bisection``}; ``path`` and ``title`` as
    for ``plot_map``. Returns ``path``.
    """
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for k, (name, per) in enumerate(limits.items()):
            v = np.array(list(per), dtype=float)
            h = np.array([b.highest for b in per.values()])
            lo = np.array([b.lowest_failing for b in per.values()])
            ax.plot(v, 100 * h, "o-", color=f"C{k}", label=f"{name}: highest survived")
            ok = np.isfinite(lo)
            ax.plot(v[ok], 100 * lo[ok], "x", color=f"C{k}", alpha=0.6)
            above = np.array([b.status.name == "ABOVE_RANGE" for b in per.values()])
            if above.any():
                ax.plot(v[above], 100 * h[above], "^", color=f"C{k}", ms=9, mfc="none")
        ax.set_xlabel("speed [km/h]")
        ax.set_ylabel("height [cm] (x: lowest that fails)")
        ax.set_ylim(bottom=0)
        ax.legend()
        if title:
            ax.set_title(title)
        fig.tight_layout()
        return save_figure(fig, path)


def plot_vary(ds, name: str, path, *, title: str = "") -> Path:
    """The critical speed per class against a varied parameter (``--vary``), one panel per controller (a
    triangle: none up to the sweep's fastest speed). ``ds`` has a dimension ``name``; returns ``path``."""
    ctrls = [str(c) for c in ds["controller"].values] if "controller" in ds.dims else [None]
    top = float(ds["speed"].values[-1])
    x = ds[name].values
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, len(ctrls), figsize=(5.5 * len(ctrls), 4.2), squeeze=False, sharey=True)
        for ax, c in zip(axes[0], ctrls):
            d = ds if c is None else ds.sel(controller=c)
            for k, cls in enumerate(d["class"].values):
                v = d["critical_speed_kmh"].sel({"class": cls}).values
                ok = np.isfinite(v)
                ax.plot(x, np.where(ok, v, top), "-", color=f"C{k}", alpha=0.5)
                ax.plot(x[ok], v[ok], "o", color=f"C{k}", label=f"class {cls}")
                ax.plot(x[~ok], np.full((~ok).sum(), top), "^", color=f"C{k}", mfc="none", ms=8)
            ax.set_xlabel(name)
            ax.set_title(c or str(ds.attrs.get("title", "")))
        axes[0, 0].set_ylabel("critical speed [km/h] (triangle: none in the sweep)")
        axes[0, -1].legend(fontsize=7)
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        return save_figure(fig, path)
