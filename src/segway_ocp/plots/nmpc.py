"""Figures of an NMPC run: states, torques, the previewed road, the solve-time histogram.

Each is built by a ``build_*`` function (returns the ``Figure``, titled by ``common.run_title``) and written by
``plot_nmpc``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import STYLE, fell_note, plt, run_title, save_figure

__all__ = ["plot_nmpc", "build_nmpc_figures"]

_SUFFIXES = ("states", "torques", "preview", "times")


def build_nmpc_figures(res, road, *, nmpc=None) -> dict:
    """The four figures of ``plot_nmpc``, not saved: ``{"states": Figure, "torques": ..., "preview": ...,
    "times": ...}``.

    Parameters
    ----------
    res : SimResult
        An NMPC closed-loop run (``config`` with problem, road, speed_kmh, controller; ``extra`` with
        ``solve_ms`` [ms] and ``fallback``).
    road : Road
        The road driven (heights [m] against position [m]).
    nmpc : NMPC, optional
        The controller (horizon and sample time draw the previewed road).
    """
    return {"states": _states(res), "torques": _torques(res), "preview": _preview(res, road, nmpc),
            "times": _solve_times(res)}


def plot_nmpc(res, road, stem, *, nmpc=None) -> list:
    """PNGs of a run: ``<stem>_states.png``, ``_torques.png``, ``_preview.png``, ``_times.png``.

    Parameters
    ----------
    res, road, nmpc
        As ``build_nmpc_figures``.
    stem : path-like
        Output stem.

    Returns
    -------
    list of Path
    """
    stem = Path(stem)
    figs = build_nmpc_figures(res, road, nmpc=nmpc)
    return [save_figure(figs[k], stem.with_name(f"{stem.name}_{k}.png")) for k in _SUFFIXES]


def _states(res):
    t = res.t
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(4, 1, figsize=(7.5, 7.5), sharex=True)
        v = res.config.get("speed_m_s", 0.0)
        ax[0].plot(t, np.degrees(res.x[2]), color="C1")
        ax[0].set_ylabel("pitch θ [deg]")
        ax[1].plot(t, 3.6 * res.x[3], color="C0", label="speed ẋ")
        ax[1].axhline(3.6 * v, color="0.4", ls="--", lw=0.8, label="requested")
        ax[1].set_ylabel("speed [km/h]")
        ax[1].legend(loc="upper right")
        ax[2].plot(t, 1e3 * res.x[1], color="C2", label="wheel y")
        ax[2].plot(t, 1e3 * res.road[0], color="0.5", lw=0.8, label="road under the wheel")
        ax[2].set_ylabel("height [mm]")
        ax[2].legend(loc="upper right")
        ax[3].plot(t, np.degrees(res.x[5]), color="C3")
        ax[3].set_ylabel("pitch rate θ̇ [deg/s]")
        ax[3].set_xlabel("time t [s]")
        fig.suptitle(run_title(res.config, "states") + fell_note(res))
        fig.align_ylabels(ax)
        fig.tight_layout()
    return fig


def _torques(res):
    t = res.t
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(2, 1, figsize=(7.5, 5), sharex=True)
        lim = [res.config.get("tau_max"), res.config.get("tau_w_max")]
        for i, (name, c) in enumerate((("body torque τ", "C0"), ("wheel torque τw", "C1"))):
            ax[i].step(t, res.u[i], where="post", color=c)
            if lim[i]:
                for sgn in (-1, 1):
                    ax[i].axhline(sgn * lim[i], color="C3", ls="--", lw=0.8, label="limit" if sgn > 0 else None)
                ax[i].legend(loc="upper right")
            ax[i].set_ylabel(f"{name} [N m]")
        fb = res.extra.get("fallback")
        if fb is not None and np.any(fb):
            for i in range(2):
                ax[i].plot(t[:-1][fb > 0], res.u[i, :-1][fb > 0], "kx", ms=4, label="fallback")
                ax[i].legend(loc="upper right")
        ax[1].set_xlabel("time t [s]")
        fig.suptitle(run_title(res.config, "torques") + fell_note(res))
        fig.align_ylabels(ax)
        fig.tight_layout()
    return fig


def _preview(res, road, nmpc):
    v = res.config.get("speed_m_s", 0.0)
    t = res.t
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(7.5, 4.4))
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
        ax.set_ylabel("road height yr [mm]")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=4, frameon=False)
        sensed = " (sensed: the true road drawn; the NMPC read its scan from the estimated position)" \
            if res.config.get("sensing") else ""
        fig.suptitle(run_title(res.config, "previewed road") + fell_note(res) + sensed)
        fig.tight_layout()
    return fig


def _solve_times(res):
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(7.5, 3.8))
        solve = "solve_ms" in res.extra  # IPOPT's solves are timed; a compiled sample as a whole (step_ms)
        ms = np.asarray(res.extra.get("solve_ms", res.extra.get("step_ms", np.zeros(0))), dtype=float)
        ms = ms[1:] if ms.size > 1 else ms
        if ms.size:
            ax.hist(ms, bins=np.geomspace(max(ms.min(), 1e-6), max(ms.max(), 2e-6), 61), color="C0")
            for q, ls in ((50, "-"), (95, "--")):
                ax.axvline(np.percentile(ms, q), color="C3", ls=ls, lw=1, label=f"p{q} {np.percentile(ms, q):.3f} ms")
            ax.axvline(ms.max(), color="k", ls=":", lw=1, label=f"max {ms.max():.3f} ms")
            ax.set_xscale("log")
            ax.legend(loc="upper right")
        dt_ms = 1e3 * res.config.get("sample_s", 0)
        what = "solve time" if solve else "time of the whole sample (preview, solve, checks, plant)"
        ax.set_xlabel(f"{what} [ms] (sample time {dt_ms:g} ms)")
        ax.set_ylabel("samples [1]")
        fig.suptitle(run_title(res.config, "solve times"))
        fig.tight_layout()
    return fig
