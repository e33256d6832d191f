"""Figures of an NMPC run: states, torques, the previewed road, the solve-time histogram."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import STYLE, plt, save_figure

__all__ = ["plot_nmpc"]


def plot_nmpc(res, road, stem, *, title: str = "", nmpc=None) -> list:
    """PNGs of a run: states, torques, the previewed road, the solve-time histogram. Returns the paths."""
    stem = Path(stem)
    paths = []
    t = res.t
    head = title + (f"  (FELL at {res.t_end:.2f} s)" if res.fell else "")
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(4, 1, figsize=(7.5, 7.5), sharex=True)
        v = res.config.get("speed_m_s", 0.0)
        ax[0].plot(t, np.degrees(res.x[2]), color="C1")
        ax[0].set_ylabel("theta [deg]")
        ax[1].plot(t, 3.6 * res.x[3], color="C0", label="xdot")
        ax[1].axhline(3.6 * v, color="0.4", ls="--", lw=0.8, label="requested")
        ax[1].set_ylabel("speed [km/h]")
        ax[1].legend(loc="upper right")
        ax[2].plot(t, 1e3 * res.x[1], color="C2", label="y")
        ax[2].plot(t, 1e3 * res.road[0], color="0.5", lw=0.8, label="road under the wheel")
        ax[2].set_ylabel("[mm]")
        ax[2].legend(loc="upper right")
        ax[3].plot(t, np.degrees(res.x[5]), color="C3")
        ax[3].set_ylabel("thetadot [deg/s]")
        ax[3].set_xlabel("time [s]")
        ax[0].set_title(head)
        paths.append(save_figure(fig, stem.with_name(stem.name + "_states.png")))
        paths.append(_torques(res, t, head, stem))
        paths.append(_preview(res, road, t, head, stem, nmpc))
        paths.append(_solve_times(res, stem))
    return paths


def _torques(res, t, head, stem):
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(2, 1, figsize=(7.5, 5), sharex=True)
        lim = [res.config.get("tau_max"), res.config.get("tau_w_max")]
        for i, (name, c) in enumerate((("tau (body)", "C0"), ("tau_w (wheel)", "C1"))):
            ax[i].step(t, res.u[i], where="post", color=c)
            if lim[i]:
                for sgn in (-1, 1):
                    ax[i].axhline(sgn * lim[i], color="C3", ls="--", lw=0.8)
            ax[i].set_ylabel(f"{name} [N m]")
        fb = res.extra.get("fallback")
        if fb is not None and np.any(fb):
            for i in range(2):
                ax[i].plot(t[:-1][fb > 0], res.u[i, :-1][fb > 0], "kx", ms=4, label="fallback")
            ax[0].legend(loc="upper right")
        ax[1].set_xlabel("time [s]")
        ax[0].set_title(head)
        return save_figure(fig, stem.with_name(stem.name + "_torques.png"))


def _preview(res, road, t, head, stem, nmpc):
    v = res.config.get("speed_m_s", 0.0)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(7.5, 3.5))
        xs = res.x[0]
        s_lo, s_hi = float(np.min(xs)), float(np.max(xs))
        reach = (nmpc.horizon * nmpc.dt * v) if nmpc is not None else 0.0
        s = np.linspace(s_lo, s_hi + reach, 4000)
        ax.plot(s, 1e3 * road.height(s), color="0.6", lw=0.8, label="road")
        ax.plot(xs, 1e3 * res.road[0], color="C0", lw=1.2, label="under the wheel")
        if nmpc is not None and xs.size > 1:
            for j, k in enumerate(np.linspace(0, xs.size - 1, 5).astype(int)):
                sp = xs[k] + v * nmpc.preview_times()
                ax.plot(sp, 1e3 * road.height(sp), color=f"C{j + 1}", lw=2, alpha=0.7,
                        label=f"preview at t = {t[k]:.1f} s")
        ax.set_xlabel("position s [m]")
        ax.set_ylabel("road height [mm]")
        ax.set_title(head or "previewed road")
        ax.legend(loc="upper right", fontsize=7)
        return save_figure(fig, stem.with_name(stem.name + "_preview.png"))


def _solve_times(res, stem):
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ms = res.extra.get("solve_ms", np.zeros(0))
        ms = ms[1:] if ms.size > 1 else ms
        if ms.size:
            ax.hist(ms, bins=60, color="C0")
            for q, ls in ((50, "-"), (95, "--")):
                ax.axvline(np.percentile(ms, q), color="C3", ls=ls, lw=1, label=f"p{q} {np.percentile(ms, q):.3f} ms")
            ax.axvline(ms.max(), color="k", ls=":", lw=1, label=f"max {ms.max():.3f} ms")
            ax.set_xscale("log")
            ax.legend(loc="upper right")
        ax.set_xlabel("solve time [ms]")
        ax.set_ylabel("samples")
        ax.set_title(f"{res.config.get('controller', 'nmpc')}: solve time per sample (dt = "
                     f"{1e3 * res.config.get('sample_s', 0):g} ms)")
        return save_figure(fig, stem.with_name(stem.name + "_solve_ms.png"))
