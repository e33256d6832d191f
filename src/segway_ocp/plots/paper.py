"""Figures of the paper report (the seed's Figs. 3-10 recomputed): one function per figure, each saving a PNG.

Inputs are the stage results of ``paper.compute``; every function returns the path(s) it wrote (atomically,
through ``plots.common.save_figure``). Headless (Agg), never shown.
"""

from __future__ import annotations

import numpy as np

from ..analysis.stability_indicator import lyapunov_function
from ..paper.seed import SEED
from .common import STYLE, plt, save_figure

__all__ = ["fig3", "fig4", "fig5", "fig6", "fig7", "fig8", "fig9", "fig10", "fig10b"]


def _thin(*arrays, n: int = 4000):
    """Every k-th sample so that at most about n points are drawn."""
    step = max(1, arrays[0].size // n)
    return [a[..., ::step] for a in arrays]


def _log_envelope(f, A, n: int = 1500):
    """(f, A) reduced to the maximum of A in each of n log-spaced frequency bins (f > 0), for log-log plots."""
    f, A = np.asarray(f), np.asarray(A)
    if f.size <= n:
        return f, A
    edges = np.unique(np.searchsorted(f, np.geomspace(f[0], f[-1], n + 1)))
    edges = edges[edges < f.size]
    idx = np.array([lo + int(np.argmax(A[lo:hi])) for lo, hi in zip(edges, np.append(edges[1:], f.size))
                    if hi > lo])
    return f[idx], A[idx]


def _road_name(road) -> str:
    """The road's class (``meta["class"]``) or, failing that, its label."""
    meta = getattr(road, "meta", None) or {}
    return str(meta.get("class", getattr(road, "label", road)))


def _speeds_kmh(speeds_m_s) -> str:
    return ", ".join(f"{3.6 * v:.4g}" for v in speeds_m_s) + " km/h"


def _runs_title(what: str, runs: dict) -> str:
    """``"<what>: problem P, road R, speeds a, b, c km/h, controller C"`` for a batch of runs (``main_runs``)."""
    first = runs["tilt"][0].config
    road = first.get("road") or _road_name(runs.get("road"))
    return (f"{what}: problem {first.get('problem', '?')}, road {road}, speeds {_speeds_kmh(runs['speeds'])}, "
            f"controller {runs['controller']}")


def _finish(fig, axes, xlabel: str, title: str, path):
    """Label every panel's x axis, add legends and the title, save."""
    for a in axes:
        a.set_xlabel(xlabel)
        a.legend(loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


def fig3(roads, out):
    """Fig. 3: the seed classes' road profiles, elevation [mm] against distance [m] (``compute.road_numbers``)."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(3, 1, figsize=(7.5, 6.5), sharex=True)
        for a, (label, d) in zip(ax, roads["classes"].items()):
            a.plot(d["s"], 1e3 * d["h"], lw=0.8, label=f"seed class {label}: Gd(n0) = {d['Gd_n0_m3'] * 1e6:g}e-6 m^3 "
                                                     f"(ISO 8608 class {d['iso_class']})")
            a.set_ylabel("elevation yr [mm]")
            a.legend(loc="upper right")
        ax[-1].set_xlabel("distance s [m]")
        fig.suptitle("Fig. 3: ISO 8608 road profiles with the seed's Gd(n0) (harmonic synthesis, "
                     f"seed {roads['seed']})")
        fig.tight_layout()
        return save_figure(fig, out / "fig03_roads.png")


def fig4(runs, out):
    """Fig. 4: y [mm] and theta [deg] against time [s], tilted and the tilt's part (``compute.main_runs``)."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(2, 2, figsize=(10, 6.5))
        for v, tilt, up in zip(runs["speeds"], runs["tilt"], runs["upright"]):
            lab = f"{3.6 * v:g} km/h"
            t, y, th = _thin(tilt.t, tilt.x[1], tilt.x[2])
            ax[0, 0].plot(t, 1e3 * y, label=lab)
            ax[1, 0].plot(t, np.degrees(th), label=lab)
            early = tilt.t <= min(10.0, tilt.t[-1])
            te, dy = _thin(tilt.t[early], tilt.x[1, early] - up.x[1, early])
            ax[0, 1].plot(te, 1e3 * dy, label=lab)
            e3 = tilt.t <= min(3.0, tilt.t[-1])
            ax[1, 1].plot(tilt.t[e3], np.degrees(tilt.x[2, e3]), label=lab)
        ax[0, 0].set_title("(a) y on class H (tilted start, 5 deg)")
        ax[0, 0].set_ylabel("y [mm]")
        ax[0, 1].set_title("(a') the tilt's part: y(tilted) - y(upright)")
        ax[0, 1].set_ylabel("y difference [mm]")
        ax[1, 0].set_title("(b) pitch theta")
        ax[1, 0].set_ylabel("theta [deg]")
        ax[1, 1].set_title("(b') pitch, first 3 s")
        ax[1, 1].set_ylabel("theta [deg]")
        return _finish(fig, ax.ravel(), "time t [s]", _runs_title("Fig. 4: closed-loop response", runs),
                       out / "fig04_time_response.png")


def fig5(runs, nums, out):
    """Fig. 5: amplitude spectra of y [m] and theta [rad] against frequency [Hz]."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for v, d in zip(runs["speeds"], nums["per_speed"]):
            lab = f"{3.6 * v:g} km/h"
            for a, spec, scale in ((ax[0], d["_spec_y"], 1.0), (ax[1], d["_spec_th"], 1.0)):
                f, A = spec.freq[1:], spec.amplitude[1:]
                a.loglog(*_log_envelope(f, scale * A), label=lab)
        ax[0].axvspan(*SEED["fig5_y_band_hz"], color="0.85", zorder=0, label="seed's band 2-25 Hz")
        ax[1].axvspan(*SEED["fig5_theta_band_hz"], color="0.85", zorder=0, label="seed's band 2-5 Hz")
        ax[0].axhline(SEED["fig5_y_peak_m"], color="k", ls="--", lw=0.8, label="seed's peak 11e-3 m")
        ax[1].axhline(SEED["fig5_theta_peak_high_rad"], color="k", ls="--", lw=0.8, label="seed's peak 0.04 rad")
        ax[0].set_ylabel("amplitude of y [m]")
        ax[1].set_ylabel("amplitude of theta [rad]")
        ax[0].set_title("(a) y: one-sided DFT amplitude (seed Eq. 26), Hann window")
        ax[1].set_title("(b) theta: plain DFT (a decaying transient)")
        for a in ax:
            a.set_xlabel("frequency [Hz]")
            a.set_xlim(1e-2, 100)
            a.legend(loc="lower left")
        fig.suptitle(_runs_title("Fig. 5: amplitude spectra", runs))
        fig.tight_layout()
        return save_figure(fig, out / "fig05_fft.png")


def fig6(runs, nums, out):
    """Fig. 6: kernel density of y [1/m] against y [mm], one panel per speed."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(2, 2, figsize=(10, 6.5))
        for a, v, d in zip(ax.ravel(), runs["speeds"], nums["per_speed"]):
            k = d["_kde"]
            a.plot(1e3 * k.grid, k.density, label=f"triangular kernel, h = {1e3 * k.bandwidth:.3g} mm")
            a.set_title(f"({'abcd'[list(runs['speeds']).index(v)]}) {3.6 * v:g} km/h: peak "
                        f"{d['kde_peak_density_per_m']:.3g} 1/m")
            a.set_xlabel("y [mm]")
            a.set_ylabel("density [1/m]")
            a.legend(loc="upper right")
        fig.suptitle(_runs_title("Fig. 6: kernel density of y (seed Eqs. 29-31)", runs))
        fig.tight_layout()
        return save_figure(fig, out / "fig06_kde.png")


def fig7(runs, nums, out, settings):
    """Fig. 7: sliding-window density of y [1/m] against window centre [s] and y [mm]."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(2, 2, figsize=(10, 7))
        for i, (a, v, d) in enumerate(zip(ax.ravel(), runs["speeds"], nums["per_speed"])):
            wf = d["_wf"]
            pc = a.pcolormesh(wf.t_centres, 1e3 * wf.grid, wf.density.T, shading="nearest", cmap="viridis")
            fig.colorbar(pc, ax=a, label="density [1/m]")
            a.set_title(f"({'abcd'[i]}) {3.6 * v:g} km/h: max {d['waterfall_max_density_per_m']:.3g} 1/m")
            a.set_xlabel("window centre t [s]")
            a.set_ylabel("y [mm]")
        fig.suptitle(_runs_title(f"Fig. 7: density waterfall of y ({settings.kde_window:g} s windows every "
                                 f"{settings.kde_step:g} s)", runs))
        fig.tight_layout()
        return save_figure(fig, out / "fig07_kde_waterfall.png")


def fig8(si, lyap, runs, problem, out):
    """Fig. 8: indicator sigma [1/s], max dV/dt [W], V along a run [J], Lyapunov exponents [1/s]."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(2, 2, figsize=(10, 7))
        a = ax[0, 0]
        for i, d in enumerate(si.deltas):
            a.plot(si.speeds, si.sigma[i], "o-", ms=3, label=f"Delta = {d:g} (theta0 = {si.theta0_deg[i]:g} deg)")
        a.axhline(0.0, color="k", lw=0.8)
        a.axvline(SEED["saddle_node_m_s"], color="C3", ls="--", lw=0.8, label="seed's saddle-node 18.5 m/s")
        a.set_xlabel("speed v [m/s]")
        a.set_ylabel("indicator sigma [1/s]")
        a.set_title("(a) stability indicator (growth rate of the perturbation)")
        a.legend(loc="lower right")
        a = ax[0, 1]
        j = int(np.flatnonzero(si.deltas == 0.0)[0]) if np.any(si.deltas == 0.0) else 0
        a.semilogy(si.speeds, si.vdot_max[j], "o-", ms=3, label="max dV/dt [W]")
        a.semilogy(si.speeds, si.energy_injected[j], "s-", ms=3, label="energy injected, int max(dV/dt, 0) dt [J]")
        a.axvline(SEED["critical_m_s"], color="C3", ls="--", lw=0.8, label="seed's critical 19.165 m/s")
        a.set_xlabel("speed v [m/s]")
        a.set_ylabel("max dV/dt [W], energy [J]")
        a.set_title("(b) the seed's criterion dV/dt <= 0 fails in stable runs")
        a.legend(loc="lower right")
        a = ax[1, 0]
        res = runs["tilt"][2]
        tr = lyapunov_function(problem, res, every=10)
        keep = tr.t <= min(10.0, tr.t[-1])
        a.plot(tr.t[keep], tr.V[keep] - tr.V[0], color="C0", label="V - V(0)")
        a.set_ylabel("V - V(0) [J]", color="C0")
        b = a.twinx()
        b.plot(tr.t[keep], tr.Vdot[keep], color="C1", lw=0.6, label="dV/dt")
        b.set_yscale("symlog", linthresh=1.0)
        b.set_ylabel("dV/dt [W]", color="C1")
        a.set_xlabel("time t [s]")
        a.set_title(f"(c) V = T + U along the {3.6 * runs['speeds'][2]:g} km/h run")
        lines = a.get_lines() + b.get_lines()
        a.legend(lines, [ln.get_label() for ln in lines], loc="upper right")
        a = ax[1, 1]
        sp = np.array([r.speed for r in lyap["results"]])
        ex = np.array([r.exponents for r in lyap["results"]])
        lin = np.array([r.linear_real_parts for r in lyap["results"]])
        order = np.argsort(sp)
        for i in range(ex.shape[1]):
            a.plot(sp[order], ex[order, i], "o-", ms=3, label=f"lambda{i + 1}")
        a.plot(sp[order], lin[order, 0], "k+", ms=8, label="linear closed loop, Re")
        a.set_yscale("symlog", linthresh=1e-2)
        a.axhline(0.0, color="k", lw=0.8)
        a.axvline(SEED["critical_m_s"], color="C3", ls="--", lw=0.8)
        a.set_xlabel("speed v [m/s]")
        a.set_ylabel("Lyapunov exponent [1/s]")
        a.set_title("(d) closed-loop Lyapunov exponents, sine road")
        a.legend(loc="lower right", ncol=2)
        fig.suptitle(f"Fig. 8: stability against speed: problem {problem.name}, road {_road_name(runs['road'])} "
                     f"(a-c), sine (d), speeds {si.speeds[0]:.3g}-{si.speeds[-1]:.3g} m/s "
                     f"({_speeds_kmh([si.speeds[0]])[:-5]}-{_speeds_kmh([si.speeds[-1]])}), controller {si.controller}")
        fig.tight_layout()
        return save_figure(fig, out / "fig08_stability.png")


def fig9(lor, out):
    """Fig. 9: Lorenz-84 and Lorenz-63 trajectories (dimensionless); returns both paths."""
    paths = []
    for key, name, fname, ranges in (("l84", "Lorenz-84 (a, b, F, G) = (0.25, 4, 8, 1)", "fig09_lorenz84.png", True),
                                     ("l63", "Lorenz-63 (10, 28, 8/3)", "fig09b_lorenz63.png", True)):
        X = lor[key]
        t = lor["t"]
        with plt.rc_context(STYLE):
            fig, ax = plt.subplots(2, 2, figsize=(10, 6.5))
            ax[0, 0].plot(t, X[1], label="y")
            ax[0, 0].axhspan(*SEED["fig9_y_range"], color="C3", alpha=0.1, label="seed's y range -20 to 30")
            ax[0, 0].set_ylabel("y [-]")
            ax[0, 1].plot(t, X[2], color="C1", label="z (the seed's theta)")
            ax[0, 1].axhspan(*SEED["fig9_theta_range"], color="C3", alpha=0.1, label="seed's theta range 8 to 50")
            ax[0, 1].set_ylabel("z [-]")
            for a in ax[0]:
                a.set_xlabel("time [-] (dimensionless)")
                a.legend(loc="upper right")
            ax[1, 0].plot(X[0], X[1], lw=0.4, label="y against x")
            ax[1, 0].set_xlabel("x [-]")
            ax[1, 0].set_ylabel("y [-]")
            ax[1, 1].plot(X[0], X[2], lw=0.4, color="C1", label="z against x")
            ax[1, 1].set_xlabel("x [-]")
            ax[1, 1].set_ylabel("z [-]")
            for a in ax[1]:
                a.legend(loc="upper right")
            fig.suptitle(f"Fig. 9: {name}, 50 time units after a transient of 100")
            fig.tight_layout()
            paths.append(save_figure(fig, out / fname))
    return paths


def fig10(lor, out):
    """Fig. 10: Lorenz-84 bifurcation diagrams, peaks of z over the seed's ranges of a, b, F, G."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(2, 2, figsize=(10, 7))
        for a, (name, r) in zip(ax.ravel(), lor["sweeps"].items()):
            px, py = r.plot_points()
            a.plot(px, py, ".", ms=1.0, color="k", alpha=0.6, label="peaks of z (Zpeak) after the transient")
            a.set_xlabel(f"{name} [-]")
            a.set_ylabel("Zpeak [-]")
            a.set_title(f"({'abcd'['abFG'.index(name)]}) sweep of {name}, others (0.25, 4, 8, 1)")
            a.legend(loc="best", markerscale=8)
        fig.suptitle("Fig. 10: Lorenz-84 bifurcation diagrams over the seed's ranges")
        fig.tight_layout()
        return save_figure(fig, out / "fig10_lorenz84_bifurcation.png")


def fig10b(sweep, out):
    """Fig. 10b: peaks of y [mm] and max |theta| [rad] against speed [m/s] on the sine road."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        sx, sy = sweep.points("y")
        ax[0].plot(sx, 1e3 * sy, ".", ms=2, label=f"peaks of y after {sweep.t_transient:g} s")
        ax[0].set_ylabel("peak y [mm]")
        ax[1].semilogy(sweep.speeds, np.maximum(sweep.max_abs["theta"], 1e-16), "o-", ms=3,
                       label=f"max |theta| after {sweep.t_transient:g} s")
        ax[1].set_ylabel("max |theta| [rad]")
        ax[1].set_ylim(1e-16, 1.0)
        return _finish(fig, ax, "speed v [m/s]", f"Fig. 10b: bifurcation diagram against speed: road {sweep.road}, "
                       f"speeds {_speeds_kmh([sweep.speeds[0]])[:-5]}-{_speeds_kmh([sweep.speeds[-1]])}, "
                       f"controller {sweep.controller}", out / "fig10b_segway_speed.png")
