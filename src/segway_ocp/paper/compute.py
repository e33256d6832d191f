"""The runs and numbers behind the paper report: the seed's Figs. 3-10 recomputed on a problem's vehicle.

Every physical constant comes from the problem that is run (``paper`` by default, the seed's vehicle and road
table); the seed's published numbers come from :data:`seed.SEED`. Each stage returns its results (arrays for the
figures, numbers for the report); :func:`collect_numbers` gathers the numbers into one JSON-ready dict, which is
all that :mod:`.claims` judges.

- Fig. 3: road profiles with the seed's Gd(n0) values A 16, "D" 256, "H" 4096 (x 1e-6 m^3).
- Figs. 4-7: the closed loop (the LQR, ``analysis.closed_loop.default_controller_factory``) at the seed's four
  speeds on its class H road from a 5 deg tilt (at theta = 0 the road cannot excite pitch in this model), next to
  runs from upright on the same road and class A and D runs at 30 km/h; one ``simulate_batch``.
- Fig. 8: the stability indicator against speed, V = T + U along a run, closed-loop Lyapunov exponents on a sine
  road (wavelength 1/n0 = 10 m, amplitude 5 cm).
- Figs. 9-10: textbook Lorenz-84 (and Lorenz-63) over the seed's ranges; the vehicle's own speed sweep.
- The cross-check case: the run ``python -m segway_ocp.lqr`` makes by default (class H, 30 km/h, 20 s, LQR, the
  5 deg tilt), so that the report and that command can be compared number for number.

Every run starts at SPEC section 3a's start state ``controllers.start_state`` = [0, 0, theta0, v, 0, 0].
Units: SI; speeds in m/s unless a key says ``kmh``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import spearmanr

from ..analysis.bifurcation import bifurcation_peaks, distinct_values, speed_sweep_peaks
from ..analysis.closed_loop import closed_loop_lyapunov, speed_controllers
from ..analysis.kde import kde, kde_waterfall
from ..analysis.lorenz84 import LORENZ84_CLASSICAL, lorenz63, lorenz84, simulate_autonomous, table1_parameters
from ..analysis.lyapunov import lyapunov_exponents
from ..analysis.spectra import amplitude_spectrum
from ..analysis.stability_indicator import StabilityIndicator, stability_indicator
from ..controllers import batch_runs, start_state
from ..linear import critical_speed, linearize
from ..lqr import lqr_controller
from ..problem import Problem
from ..road import ISO8608_CLASSES, Road, class_table
from ..simulate import simulate, simulate_batch
from .seed import SEED

__all__ = ["Settings", "FULL", "QUICK", "THETA0_DEG", "CROSS_CHECK", "road_force", "seed_road", "road_numbers",
           "linear_numbers", "class_h_road", "main_runs", "response_numbers", "indicator", "lyapunov_rows",
           "lorenz", "fig10_trends", "speed_sweep", "cross_check", "collect_numbers", "spearman"]

THETA0_DEG = 5.0               # initial tilt of the closed-loop runs [deg] (the seed states none)
SINE_AMPLITUDE = 0.05          # sine road of Figs. 8d and 10b [m]
SINE_WAVELENGTH = 10.0         # [m] = 1 / n0 of the seed
PLOT_LENGTH = 100.0            # road length shown in Fig. 3 [m]
# ten speeds, as many as the Figs. 4-7 batch has runs, so that both batches share one compiled loop [m/s]
INDICATOR_SPEEDS = (0.0, 2.5, 5.0, 7.5, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0)
#: The run ``python -m segway_ocp.lqr --problem P`` makes with its defaults (the report prints its y RMS)
CROSS_CHECK = {"road": "H", "speed_kmh": 30.0, "duration_s": 20.0, "dt_s": 1e-3, "theta0_deg": THETA0_DEG}


@dataclass(frozen=True)
class Settings:
    """How much is computed (``--quick`` or full); lengths in seconds of simulated time unless noted."""

    name: str
    duration: float                 # Figs. 4-7 runs
    kde_window: float               # waterfall window
    kde_step: float                 # waterfall step
    indicator_speeds: tuple         # [m/s]
    indicator_duration: float
    lyap_speeds: tuple              # [m/s]
    lyap_total: float
    lyap_align: float
    sweep_speeds: int               # number of speeds of the vehicle's bifurcation diagram
    sweep_duration: float
    sweep_transient: float
    lorenz_values: int              # parameter values per Fig. 10 panel
    lorenz_transient: float         # [time units]
    lorenz_total: float             # [time units]
    l84_lyap_total: float           # [time units]
    road_seeds: int                 # realisations for the Fig. 3 amplitudes
    max_road_length: float          # [m]: the class H road of Figs. 4-8 repeats beyond this period


FULL = Settings(name="full", duration=120.0, kde_window=5.0, kde_step=2.5,
                indicator_speeds=INDICATOR_SPEEDS, indicator_duration=30.0,
                lyap_speeds=(10 / 3.6, 20 / 3.6, 30 / 3.6, 40 / 3.6, SEED["saddle_node_m_s"], SEED["critical_m_s"],
                             30.0),
                lyap_total=40.0, lyap_align=10.0, sweep_speeds=24, sweep_duration=60.0, sweep_transient=30.0,
                lorenz_values=200, lorenz_transient=200.0, lorenz_total=400.0, l84_lyap_total=1100.0,
                road_seeds=5, max_road_length=math.inf)
QUICK = Settings(name="quick", duration=20.0, kde_window=4.0, kde_step=2.0,
                 indicator_speeds=INDICATOR_SPEEDS, indicator_duration=10.0,
                 lyap_speeds=(SEED["critical_m_s"],), lyap_total=15.0, lyap_align=5.0, sweep_speeds=6,
                 sweep_duration=12.0, sweep_transient=6.0, lorenz_values=40, lorenz_transient=60.0,
                 lorenz_total=120.0, l84_lyap_total=300.0, road_seeds=3, max_road_length=200.0)


# ----------------------------------------------------------------------------------------------------------------
# small helpers

def road_force(problem: Problem) -> str:
    """The tyre-force law the problem uses (``problem.contact.road_force``, SPEC section 2a)."""
    return problem.contact.road_force


def spearman(x, y) -> float:
    """Spearman rank correlation of the finite pairs; nan for fewer than 3 or a constant y."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if np.count_nonzero(ok) < 3 or np.ptp(y[ok]) == 0:
        return math.nan
    return float(spearmanr(x[ok], y[ok]).statistic)


def _settling_time(t, y, frac: float = 0.05) -> float:
    """First time after which |y| stays below frac * |y(0)| [s] (nan if it never does)."""
    bound = frac * abs(y[0])
    above = np.flatnonzero(np.abs(y) > bound)
    if above.size == 0:
        return 0.0
    k = int(above[-1]) + 1
    return float(t[k]) if k < t.size else math.nan


def _iso_class(gd0: float) -> str:
    """The ISO 8608 class whose geometric-mean Gd(n0) is gd0 (or the nearest in log scale)."""
    return min(ISO8608_CLASSES, key=lambda c: abs(math.log(ISO8608_CLASSES[c] / gd0)))


def seed_road(problem: Problem, label: str, length: float, seed: int) -> Road:
    """The seed's road ``label``, ``length`` [m] long, with the problem's spectrum settings.

    The problem's own class table is used when it holds the seed's value (the ``paper`` problem does).
    """
    gd0 = SEED["road_gd0_m3"][label]
    if class_table(problem).get(label) == gd0:
        return Road.iso8608(label, length, seed=seed, problem=problem)
    rs = problem.road
    return Road.spectrum(gd0, length, seed, n0=rs.n0, w=rs.w, band=(rs.n_min, rs.n_max),
                         label=f"seed class {label}, Gd(n0) = {gd0:.3e} m^3, seed {seed}", meta={"class": label})


# ----------------------------------------------------------------------------------------------------------------
# Fig. 3 and the linearisation

def road_numbers(problem: Problem, settings: Settings, seed: int) -> dict:
    """Fig. 3: per seed class its profile (``s``, ``h`` for the figure), amplitudes over 100 m and band RMS."""
    out = {"classes": {}, "n_seeds": settings.road_seeds, "length_m": PLOT_LENGTH, "seed": int(seed)}
    rs = problem.road
    for label, gd0 in SEED["road_gd0_m3"].items():
        maxima = []
        for s in range(seed, seed + settings.road_seeds):
            r = seed_road(problem, label, PLOT_LENGTH, s)
            maxima.append(float(np.max(np.abs(r.height(np.arange(0.0, PLOT_LENGTH, r.ds))))))
        road = seed_road(problem, label, PLOT_LENGTH, seed)
        s_plot = np.arange(0.0, PLOT_LENGTH, road.ds)
        # band RMS of the spectrum: sqrt(int Gd dn) over [n_min, n_max] for Gd = Gd0 (n / n0)^-w
        band_rms = math.sqrt(gd0 * rs.n0 ** rs.w * (rs.n_min ** (1 - rs.w) - rs.n_max ** (1 - rs.w)) / (rs.w - 1)) \
            if rs.w != 1 else math.sqrt(gd0 * rs.n0 * math.log(rs.n_max / rs.n_min))
        out["classes"][label] = {"Gd_n0_m3": gd0, "iso_class": _iso_class(gd0), "s": s_plot,
                                 "h": road.height(s_plot), "max_abs_100m_m": maxima[0],
                                 "max_abs_100m_range_m": [min(maxima), max(maxima)],
                                 "rms_period_m": road.rms(), "band_rms_m": band_rms}
    return out


def linear_numbers(problem: Problem) -> dict:
    """Upright linearisation: speed (in)dependence, the tyre mode, Eq. 24 speeds, sqrt(k / Iw) / (2 pi)."""
    lin0, lin40 = linearize(problem, 0.0), linearize(problem, 40.0)
    modes = {m.label: m for m in lin0.modes}
    v = problem.vehicle
    out = {"A_diff_0_40": float(np.max(np.abs(lin0.A - lin40.A))),
           "B_diff_0_40": float(np.max(np.abs(lin0.B - lin40.B))),
           "eigenvalues": lin0.eigenvalues,
           "v_cri_y_m_s": critical_speed(modes["y"].omega, problem.road.n0) if "y" in modes else math.nan,
           "v_cri_theta_m_s": critical_speed(modes["theta"].omega, problem.road.n0) if "theta" in modes
           else math.nan,
           "theta_unstable_rate": modes["theta"].omega if "theta" in modes else math.nan,
           "sqrt_k_Iw_2pi_hz": math.sqrt(v.k / v.Iw) / (2 * math.pi),
           "y_mode_hz": modes["y"].f_hz if "y" in modes else math.nan}
    # damping of the tyre mode from the eigenvalue pair of A nearest its natural frequency
    lam = np.asarray(lin0.eigenvalues, complex)
    pair = lam[np.abs(lam.imag) > 0]
    if pair.size and "y" in modes:
        z = pair[int(np.argmin(np.abs(np.abs(pair) - modes["y"].omega)))]
        out["y_mode_zeta"] = float(-z.real / abs(z))
        out["y_mode_time_constant_s"] = float(-1.0 / z.real) if z.real < 0 else math.inf
    else:
        out["y_mode_zeta"] = out["y_mode_time_constant_s"] = math.nan
    return out


# ----------------------------------------------------------------------------------------------------------------
# Figs. 4-7

def class_h_road(problem: Problem, settings: Settings, seed: int) -> Road:
    """One class H road long enough for the Figs. 4-7 runs and the indicator's (shared compiled loop)."""
    length = max(max(SEED["speeds_kmh"]) / 3.6 * settings.duration,
                 max(settings.indicator_speeds) * settings.indicator_duration) * 1.05 + 20.0
    # the compiled loop embeds the road table, so a shorter (repeating) road builds faster
    length = min(length, settings.max_road_length)
    return seed_road(problem, "H", 10.0 * math.ceil(length / 10.0), seed)


def main_runs(problem: Problem, settings: Settings, road: Road, controller_factory) -> dict:
    """Figs. 4-7: one batch of the seed's speeds (tilted and upright) on class H, and A and D at 30 km/h."""
    speeds = np.array(SEED["speeds_kmh"]) / 3.6
    base, ctrls = speed_controllers(problem, speeds, controller_factory)
    th0 = math.radians(THETA0_DEG)
    gd0 = SEED["road_gd0_m3"]
    i30 = SEED["speeds_kmh"].index(30.0)
    runs = batch_runs(speeds, theta0=th0, controllers=ctrls, config={"tag": "tilt"}) \
        + batch_runs(speeds, theta0=0.0, controllers=ctrls, config={"tag": "upright"})
    for label in ("A", "D"):
        runs += batch_runs(speeds[i30:i30 + 1], theta0=th0, controllers=ctrls[i30:i30 + 1],
                           scale=math.sqrt(gd0[label] / gd0["H"]), config={"tag": f"class {label}"})
    res = simulate_batch(problem, [road], duration=settings.duration, runs=runs, dt=1e-3, controller=base)
    n = len(speeds)
    return {"speeds": speeds, "road": road, "tilt": res[:n], "upright": res[n:2 * n],
            "classes": {"A": res[2 * n], "D": res[2 * n + 1], "H": res[i30]},
            "controller": "open loop" if base is None else base.name}


def _band(f, spec, lo: float, hi: float) -> tuple[float, float, float]:
    """(frequency, amplitude) of the largest bin in [lo, hi] Hz and the root-sum-square there."""
    sel = (f >= lo) & (f <= hi)
    k = int(np.argmax(spec.amplitude[sel]))
    return float(f[sel][k]), float(spec.amplitude[sel][k]), float(np.sqrt(np.sum(spec.amplitude[sel] ** 2)))


def _spectrum_numbers(y, th, fs: float) -> dict:
    """Figs. 5a-b: dominant frequencies, seed-band peaks, the pitch corner (the spectra under ``_spec_*``)."""
    # y: Hann window, since the record is dominated by sub-0.1 Hz motion whose rectangular-window leakage
    # (1/f side lobes) would swamp 2-25 Hz; the plain DFT is kept to show that leakage. theta: a transient
    # that has died out by the end of the record needs no window.
    sy, sy_plain = amplitude_spectrum(y, fs, window="hann"), amplitude_spectrum(y, fs)
    sth = amplitude_spectrum(th, fs)
    f = sy.freq
    ky, kth = 1 + int(np.argmax(sy.amplitude[1:])), 1 + int(np.argmax(sth.amplitude[1:]))
    yb, yb_plain = _band(f, sy, *SEED["fig5_y_band_hz"]), _band(f, sy_plain, *SEED["fig5_y_band_hz"])
    # -3 dB corner of the theta spectrum (a decaying transient has a low-pass spectrum, not a peak)
    below = np.flatnonzero((f > 0) & (sth.amplitude < sth.amplitude[1:].max() / math.sqrt(2.0)))
    return {"fft_y_dominant_hz": float(f[ky]), "fft_y_dominant_amp_m": float(sy.amplitude[ky]),
            "fft_y_2_25_peak_hz": yb[0], "fft_y_2_25_peak_amp_m": yb[1],
            "fft_y_12_25_rss_m": _band(f, sy, *SEED["fig5_y_inset_hz"])[2],
            "fft_y_2_25_peak_amp_plain_dft_m": yb_plain[1],
            "fft_theta_dominant_hz": float(f[kth]), "fft_theta_dominant_amp_rad": float(sth.amplitude[kth]),
            "fft_theta_corner_hz": float(f[below[0]]) if below.size else math.nan,
            "fft_theta_2_5_peak_amp_rad": _band(f, sth, *SEED["fig5_theta_band_hz"])[1],
            "fft_resolution_hz": float(f[1]), "_spec_y": sy, "_spec_th": sth}


def _speed_numbers(tilt, up, th_ref, settings: Settings) -> dict:
    """Figs. 4-7 numbers of one speed: y and theta figures, spectra, densities (arrays under ``_`` keys)."""
    t = tilt.t
    fs = 1.0 / (t[1] - t[0])
    y, th = tilt.x[1], tilt.x[2]
    dy = y - up.x[1]
    steady = t >= min(10.0, 0.5 * settings.duration)
    early = t <= min(10.0, t[-1])
    grid = np.linspace(y.min() - 0.05 * np.ptp(y) - 1e-6, y.max() + 0.05 * np.ptp(y) + 1e-6, 1500)
    dens = kde(y, grid)
    wf = kde_waterfall(y, t, window_s=settings.kde_window, step_s=settings.kde_step, grid=grid)
    n_early = min(th.size, th_ref.size, int(round(3.0 * fs)))
    v = float(tilt.config["speed_m_s"])
    return {"speed_m_s": v, "speed_kmh": v * 3.6, "fell": bool(tilt.fell),
            "y_max_abs_m": float(np.max(np.abs(y))), "y_rms_steady_m": float(np.sqrt(np.mean(y[steady] ** 2))),
            "y_std_m": float(np.std(y)),
            "tilt_dy_max_early_m": float(np.max(np.abs(dy[early]))),
            "tilt_dy_max_last10s_m": float(np.max(np.abs(dy[t >= t[-1] - 10.0]))),
            "theta_settling_s": _settling_time(t, th),
            "theta_max_abs_steady_rad": float(np.max(np.abs(th[steady]))),
            "theta_early_diff_rel": float(np.max(np.abs(th[:n_early] - th_ref[:n_early])) / abs(th[0])),
            **_spectrum_numbers(y, th, fs),
            "kde_peak_density_per_m": float(np.max(dens.density)), "kde_bandwidth_m": dens.bandwidth,
            "waterfall_max_density_per_m": float(np.max(wf.density)), "_kde": dens, "_wf": wf, "_dy": dy}


def response_numbers(runs: dict, settings: Settings) -> dict:
    """Numbers of Figs. 4-7 from :func:`main_runs`: per speed, and y RMS / max |theta| per class at 30 km/h."""
    th_ref = runs["tilt"][0].x[2]
    out = {"per_speed": [_speed_numbers(tilt, up, th_ref, settings)
                         for tilt, up in zip(runs["tilt"], runs["upright"])],
           "kde_window": settings.kde_window, "duration_s": float(runs["tilt"][0].t[-1])}
    t_steady = min(10.0, 0.5 * settings.duration)
    cls = {}
    for label, r in runs["classes"].items():
        steady = r.t >= t_steady
        cls[label] = {"y_rms_steady_m": float(np.sqrt(np.mean(r.x[1, steady] ** 2))),
                      "theta_max_abs_steady_rad": float(np.max(np.abs(r.x[2, steady])))}
    out["classes_30kmh"] = cls
    return out


# ----------------------------------------------------------------------------------------------------------------
# Fig. 8

def indicator(problem: Problem, settings: Settings, road: Road, controller_factory) -> StabilityIndicator:
    """Fig. 8a-b: the stability indicator against speed on the class H road of Figs. 4-7."""
    return stability_indicator(problem, road, np.array(settings.indicator_speeds, dtype=float),
                               duration=settings.indicator_duration, theta0_deg=THETA0_DEG,
                               controller=controller_factory)


def lyapunov_rows(problem: Problem, settings: Settings, controller_factory) -> dict:
    """Fig. 8d: closed-loop Lyapunov exponents on the sine road at each of ``settings.lyap_speeds``."""
    road = Road.sine(SINE_AMPLITUDE, SINE_WAVELENGTH, 100.0)
    rows = [closed_loop_lyapunov(problem, road, float(v), controller=controller_factory,
                                 t_total=settings.lyap_total, t_align=settings.lyap_align)
            for v in settings.lyap_speeds]
    return {"road": road.label, "results": rows}


# ----------------------------------------------------------------------------------------------------------------
# Figs. 9-10 and Table 1

def table1(problem: Problem) -> dict:
    """The seed's Table 1 numbers a, b, F, G for the problem's vehicle under both readings (at rest, flat)."""
    v = problem.vehicle
    return {r: table1_parameters(m=v.m, mw=v.mw, Iw=v.Iw, r=v.r, L=v.L, c=v.c, g=v.g, k=v.k, tau_w=0.0, tau=0.0,
                                 Fy=0.0, yr=0.0, ydot_r=0.0, reading=r) for r in ("dimensionless", "literal")}


def lorenz(settings: Settings) -> dict:
    """Figs. 9-10: Lorenz-84 and Lorenz-63 trajectories, Lorenz-84's exponents, sweeps over the seed's ranges."""
    dt = 0.01
    n_tr, n_keep = int(100 / dt), int(50 / dt)
    l84 = simulate_autonomous(lorenz84(), [1.0, 0.0, 0.0], dt, n_tr + n_keep)[:, n_tr:]
    l63 = simulate_autonomous(lorenz63(), [1.0, 1.0, 1.0], dt, n_tr + n_keep)[:, n_tr:]
    spec84 = lyapunov_exponents(lorenz84(), [1.0, 0.0, 0.0], dt=0.01, t_transient=100.0,
                                t_total=settings.l84_lyap_total, renorm_every=5)
    f = lorenz84(parametric=True)
    sweeps = {name: bifurcation_peaks(f, [1.0, 0.0, 0.0], np.linspace(lo, hi, settings.lorenz_values),
                                      param_index=i, base_params=LORENZ84_CLASSICAL, dt=0.02,
                                      t_transient=settings.lorenz_transient, t_total=settings.lorenz_total,
                                      output=2)
              for i, (name, (lo, hi)) in enumerate(SEED["fig10_ranges"].items())}
    return {"t": np.arange(n_keep + 1) * dt, "l84": l84, "l63": l63, "l84_exponents": spec84.exponents,
            "sweeps": sweeps}


def _trend(r) -> dict:
    """Shape figures of one Fig. 10 panel: rank correlations, bifurcation counts, chaos and scatter shares."""
    vals = r.param_values
    final = r.final if r.final is not None else np.full(vals.size, np.nan)
    mx = np.array([p.max() if p.size else f for p, f in zip(r.peaks, final)])
    mean = np.array([p.mean() if p.size else f for p, f in zip(r.peaks, final)])
    ptp = np.array([np.ptp(p) if p.size else 0.0 for p in r.peaks])
    periods = np.array([distinct_values(p, tol=1e-3).size if p.size else 0 for p in r.peaks])
    rng = np.nanmax(mx) - np.nanmin(mx)
    half, top, zero = vals.size // 2, int(np.nanargmax(mx)), int(np.argmin(np.abs(vals)))
    pos, neg = vals > 0.2, vals < -0.2
    return {"spearman_max": spearman(vals, mx), "spearman_mean": spearman(vals, mean),
            "argmax": float(vals[top]), "spearman_max_above_argmax": spearman(vals[top:], mx[top:]),
            "mean_at_zero": float(mean[zero]), "mean_abs_max": float(np.nanmax(np.abs(mean))),
            "chaotic_fraction": float(np.mean(periods > 16)), "settled_fraction": float(np.mean(periods == 0)),
            "period_changes": int(np.count_nonzero(np.diff(np.minimum(periods, 17)) != 0)),
            "jumps": int(np.count_nonzero(np.abs(np.diff(mx)) > 0.1 * rng)) if rng > 0 else 0,
            "scatter_low": float(np.mean(ptp[:half])), "scatter_high": float(np.mean(ptp[half:])),
            "mean_negative_fraction": float(np.mean(mean[pos] < 0)) if np.any(pos) else math.nan,
            "mean_positive_fraction_below": float(np.mean(mean[neg] > 0)) if np.any(neg) else math.nan,
            "max_range": [float(np.nanmin(mx)), float(np.nanmax(mx))]}


def fig10_trends(sweeps: dict) -> dict:
    """:func:`_trend` of each Fig. 10 panel (a, b, F, G)."""
    return {name: _trend(r) for name, r in sweeps.items()}


def speed_sweep(problem: Problem, settings: Settings, controller_factory):
    """Fig. 10b: the vehicle's own bifurcation diagram, peaks of y and theta against speed on the sine road."""
    road = Road.sine(SINE_AMPLITUDE, SINE_WAVELENGTH, 100.0)
    speeds = np.linspace(0.5, 40.0, settings.sweep_speeds)
    return speed_sweep_peaks(problem, road, speeds, controller=controller_factory, theta0_deg=THETA0_DEG,
                             duration=settings.sweep_duration, t_transient=settings.sweep_transient)


# ----------------------------------------------------------------------------------------------------------------
# the cross-check case and the numbers of the report

def cross_check(problem: Problem, road: Road, seed: int) -> dict:
    """The run ``python -m segway_ocp.lqr --problem P --seed N`` makes with its defaults (:data:`CROSS_CHECK`).

    Parameters
    ----------
    problem : Problem
    road : Road
        The road that command builds (``cli.common.make_road`` for class H, 30 km/h, 20 s and ``seed``).
    seed : int
        Its realisation seed (recorded only).

    Returns
    -------
    dict
        The case and ``y_rms_m`` (RMS of y over every sample, start included) [m], ``max_abs_theta_deg``,
        ``fell`` and ``t_end_s``.
    """
    c = CROSS_CHECK
    v = c["speed_kmh"] / 3.6
    res = simulate(problem, road, duration=c["duration_s"], speed=v, dt=c["dt_s"],
                   controller=lqr_controller(problem, v), x0=start_state(v, math.radians(c["theta0_deg"])))
    return {**c, "problem": problem.name, "seed": int(seed), "controller": "LQR (continuous design)",
            "road_label": road.label, "y_rms_m": float(np.sqrt(np.mean(res.x[1] ** 2))),
            "max_abs_theta_deg": float(np.degrees(np.max(np.abs(res.x[2])))), "fell": bool(res.fell),
            "t_end_s": float(res.t_end)}


def problem_numbers(problem: Problem) -> dict:
    """The problem's constants the report quotes: vehicle, road spectrum and the tyre-force law."""
    v, rs = problem.vehicle, problem.road
    return {"name": problem.name, "m": v.m, "mw": v.mw, "Iw": v.Iw, "r": v.r, "L": v.L, "k": v.k, "c": v.c,
            "g": v.g, "static_deflection_m": v.static_deflection, "n0": rs.n0, "w": rs.w, "n_min": rs.n_min,
            "n_max": rs.n_max, "road_force": road_force(problem)}


def _indicator_numbers(si: StabilityIndicator) -> dict:
    return {"speeds": si.speeds, "deltas": si.deltas, "theta0_deg": si.theta0_deg, "sigma": si.sigma,
            "mean_rate": si.mean_rate, "crossings": [c.tolist() for c in si.crossings], "fell": si.fell,
            "vdot_max": si.vdot_max, "vdot_positive_fraction": si.vdot_positive_fraction,
            "energy_injected_J": si.energy_injected, "max_abs_dy_m": si.max_abs_dy, "definition": si.definition,
            "duration_s": si.duration, "t_start_s": si.t_start, "road": si.road, "controller": si.controller}


def _range(a) -> list:
    return [float(np.min(a)), float(np.max(a))]


def collect_numbers(problem: Problem, *, roads, lin, resp, controller, si, lyap, lor, sweep, check) -> dict:
    """Every number of the report in one dict (arrays as numpy; ``results.json_safe`` makes it strict JSON).

    The arguments are the stage results: :func:`road_numbers`, :func:`linear_numbers`, :func:`response_numbers`,
    the controller's name, :func:`indicator`, :func:`lyapunov_rows`, :func:`lorenz`, :func:`speed_sweep` and
    :func:`cross_check`. Units are in the keys (``_m``, ``_s``, ``_hz``, ...) or SI.
    """
    return {
        "problem": problem_numbers(problem), "controller": controller, "theta0_deg": THETA0_DEG,
        "seed": roads["seed"],
        "roads": {k: {kk: vv for kk, vv in d.items() if kk not in ("s", "h")} for k, d in roads["classes"].items()},
        "road_seeds": roads["n_seeds"], "road_length_m": roads["length_m"],
        "responses": [{k: v for k, v in d.items() if not k.startswith("_")} for d in resp["per_speed"]],
        "duration_s": resp["duration_s"], "kde_window_s": resp["kde_window"], "classes_30kmh": resp["classes_30kmh"],
        "y_mode_hz": lin["y_mode_hz"], "y_mode_zeta": lin["y_mode_zeta"],
        "y_mode_time_constant_s": lin["y_mode_time_constant_s"],
        "indicator": _indicator_numbers(si),
        "lyapunov": {"road": lyap["road"],
                     "rows": [{"speed_m_s": r.speed, "exponents": r.exponents, "spread": r.spread,
                               "linear_real_parts": r.linear_real_parts, "dt_s": r.spectrum.dt,
                               "t_average_s": r.spectrum.t_average, "t_align_s": r.spectrum.t_align}
                              for r in lyap["results"]]},
        "linear": {k: v for k, v in lin.items() if k != "eigenvalues"},
        "linear_eigenvalues": [[float(z.real), float(z.imag)] for z in np.asarray(lin["eigenvalues"], complex)],
        "lorenz84_exponents": lor["l84_exponents"],
        "lorenz84_range": {k: _range(lor["l84"][i]) for i, k in enumerate("xyz")},
        "lorenz63_range": {k: _range(lor["l63"][i]) for i, k in enumerate("xyz")},
        "fig10_trends": fig10_trends(lor["sweeps"]),
        "table1": {r: {"a": t.a, "b": t.b, "F": t.F, "G": t.G} for r, t in table1(problem).items()},
        "speed_sweep": {"speeds": sweep.speeds, "max_abs_theta": sweep.max_abs["theta"],
                        "max_abs_y": sweep.max_abs["y"], "n_peaks_y": [p.size for p in sweep.peaks["y"]],
                        "road": sweep.road, "t_transient_s": sweep.t_transient, "duration_s": sweep.duration},
        "cross_check": check,
    }
