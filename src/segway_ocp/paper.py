"""``python -m segway_ocp.paper``: the seed paper's Figs. 3-10 recomputed from segway_ocp's model, and a report
that checks every claim of its Section 6 against them.

Conventions: SPEC section 1. Speeds are m/s in the library and km/h where the seed uses km/h (its Figs. 4-7).

What is run (all on the chosen problem, ``paper`` by default: the seed's vehicle and its own road table)
--------------------------------------------------------------------------------------------------------
- Fig. 3: road profiles with the seed's Gd(n0) values A 16, "D" 256, "H" 4096 (x 1e-6 m^3).
- Figs. 4-7: the closed loop (the LQR of ``segway_ocp.lqr`` when installed, else the PD balance law) at 10, 20,
  30 and 40 km/h on the seed's class H road from a 5 deg tilt (in the model the road cannot excite pitch at
  theta = 0, and the seed's Fig. 4 starts with an overshoot), next to runs from upright on the same road (to
  separate the tilt's transient from the road's response) and class A and D runs at 30 km/h; one
  ``simulate_batch``. Time responses, FFT amplitude spectra (the seed's Eq. 26), triangular-kernel densities
  (Eqs. 29-31) and sliding-window density waterfalls of y.
- Fig. 8: the stability indicator of ``analysis.stability_indicator`` against speed for Delta = -1, 0, 1, the
  seed's Lyapunov function V = T + U and its rate along the runs, and the closed loop's Lyapunov exponents on a
  sine road (wavelength 1/n0 = 10 m, amplitude 5 cm).
- Fig. 9: the Lorenz-84 model the seed names (classical parameters) beside Lorenz-63, with the seed's ranges.
- Fig. 10: Lorenz-84 bifurcation diagrams over the seed's ranges of a, b, F, G (others classical), one batched
  map per parameter, and the vehicle's own diagram: peaks of y and theta against speed on the sine road.

Outputs in ``--out`` (default results/paper): ``fig03_roads.png`` ... ``fig10_lorenz84_bifurcation.png``,
``fig09b_lorenz63.png``, ``fig10b_segway_speed.png``, ``REPORT.md`` and ``paper.json`` (every number of the
report, the claims with their verdicts, settings and run times). All writes are atomic.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Settings", "FULL", "QUICK", "SEED_CLASSES", "run", "main"]

#: the seed's road table (Section 6): its label -> Gd(n0) [m^3]; by ISO 8608 these are classes A, C and E
SEED_CLASSES = {"A": 16e-6, "D": 256e-6, "H": 4096e-6}
SPEEDS_KMH = (10.0, 20.0, 30.0, 40.0)
THETA0_DEG = 5.0
SEED_SADDLE_NODE = 18.5        # [m/s], Fig. 8a
SEED_CRITICAL = 19.165         # [m/s], Fig. 8b
SINE_AMPLITUDE = 0.05          # [m]
SINE_WAVELENGTH = 10.0         # [m] = 1 / n0
FIG10_RANGES = {"a": (8.0, 40.0), "b": (0.5, 3.0), "F": (1.0, 1.5), "G": (-2.8, 2.8)}
PLOT_LENGTH = 100.0            # road length shown in Fig. 3 [m]
# ten speeds, as many as the Figs. 4-7 batch has runs, so that both batches share one compiled loop [m/s]
INDICATOR_SPEEDS = (0.0, 2.5, 5.0, 7.5, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0)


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
                lyap_speeds=(10 / 3.6, 20 / 3.6, 30 / 3.6, 40 / 3.6, SEED_SADDLE_NODE, SEED_CRITICAL, 30.0),
                lyap_total=40.0, lyap_align=10.0, sweep_speeds=24, sweep_duration=60.0, sweep_transient=30.0,
                lorenz_values=200, lorenz_transient=200.0, lorenz_total=400.0, l84_lyap_total=1100.0,
                road_seeds=5, max_road_length=math.inf)
QUICK = Settings(name="quick", duration=20.0, kde_window=4.0, kde_step=2.0,
                 indicator_speeds=INDICATOR_SPEEDS, indicator_duration=10.0,
                 lyap_speeds=(SEED_CRITICAL,), lyap_total=15.0, lyap_align=5.0, sweep_speeds=6,
                 sweep_duration=12.0, sweep_transient=6.0, lorenz_values=40, lorenz_transient=60.0,
                 lorenz_total=120.0, l84_lyap_total=300.0, road_seeds=3, max_road_length=200.0)


# ----------------------------------------------------------------------------------------------------------------
# small helpers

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


def _seed_road(problem, label: str, length: float, seed: int):
    """The seed's road ``label`` with the problem's spectrum settings (its own table when it has the value)."""
    from .road import Road, class_table

    gd0 = SEED_CLASSES[label]
    table = class_table(problem)
    if table.get(label) == gd0:
        return Road.iso8608(label, length, seed=seed, problem=problem)
    rs = problem.road
    return Road.spectrum(gd0, length, seed, n0=rs.n0, w=rs.w, band=(rs.n_min, rs.n_max),
                         label=f"seed class {label}, Gd(n0) = {gd0:.3e} m^3, seed {seed}", meta={"class": label})


def _iso_class(gd0: float) -> str:
    """The ISO 8608 class whose geometric-mean Gd(n0) is gd0 (or the nearest in log scale)."""
    from .road import ISO8608_CLASSES

    return min(ISO8608_CLASSES, key=lambda c: abs(math.log(ISO8608_CLASSES[c] / gd0)))


def _spearman(x, y) -> float:
    from scipy.stats import spearmanr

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


def _clean(obj):
    """JSON-ready: arrays to lists, numpy scalars to Python, non-finite floats to None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def _fmt(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if v == 0.0:
        return "0"
    if 1e-3 <= abs(v) < 1e4:
        return f"{v:.{digits}g}"
    return f"{v:.{digits - 1}e}"


class _Stages:
    """A tqdm bar over the report's stages, shown on a terminal only."""

    def __init__(self, names, enabled: bool):
        self.names = list(names)
        self.bar = None
        self.wall = {}
        self._t = None
        self._name = None
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=len(self.names), desc="paper", unit="stage", leave=False)

    def start(self, name: str) -> None:
        self._close_stage()
        self._name, self._t = name, time.perf_counter()
        if self.bar is not None:
            self.bar.set_postfix_str(name)

    def _close_stage(self):
        if self._name is not None:
            self.wall[self._name] = time.perf_counter() - self._t
            if self.bar is not None:
                self.bar.update(1)
        self._name = None

    def close(self) -> None:
        self._close_stage()
        if self.bar is not None:
            self.bar.close()


# ----------------------------------------------------------------------------------------------------------------
# computations

def _roads(problem, settings: Settings, seed: int) -> dict:
    out = {"classes": {}, "n_seeds": settings.road_seeds}
    for label, gd0 in SEED_CLASSES.items():
        maxima = []
        for s in range(seed, seed + settings.road_seeds):
            r = _seed_road(problem, label, PLOT_LENGTH, s)
            maxima.append(float(np.max(np.abs(r.height(np.arange(0.0, PLOT_LENGTH, r.ds))))))
        road = _seed_road(problem, label, PLOT_LENGTH, seed)
        s_plot = np.arange(0.0, PLOT_LENGTH, road.ds)
        rs = problem.road
        # band RMS of the spectrum: sqrt(int Gd dn) = sqrt(Gd0 n0^2 (1/n_min - 1/n_max)) for w = 2
        band_rms = math.sqrt(gd0 * rs.n0 ** rs.w * (rs.n_min ** (1 - rs.w) - rs.n_max ** (1 - rs.w)) / (rs.w - 1)) \
            if rs.w != 1 else math.nan
        out["classes"][label] = {"Gd_n0_m3": gd0, "iso_class": _iso_class(gd0), "s": s_plot,
                                 "h": road.height(s_plot), "max_abs_100m_m": maxima[0],
                                 "max_abs_100m_range_m": [min(maxima), max(maxima)],
                                 "rms_period_m": road.rms(), "band_rms_m": band_rms}
    return out


def _class_h_road(problem, settings: Settings, seed: int):
    """One class H road long enough for the Figs. 4-7 runs and the indicator's (shared compiled loop)."""
    length = max(max(SPEEDS_KMH) / 3.6 * settings.duration,
                 max(settings.indicator_speeds) * settings.indicator_duration) * 1.05 + 20.0
    # the compiled loop embeds the road table, so a shorter (repeating) road builds faster
    length = min(length, settings.max_road_length)
    return _seed_road(problem, "H", 10.0 * math.ceil(length / 10.0), seed)


def _main_runs(problem, settings: Settings, road, controller_factory) -> dict:
    """Figs. 4-7: one batch of the 4 speeds (tilted and upright) on class H, and A and D at 30 km/h."""
    from .analysis.stability_indicator import _controllers, start_state
    from .simulate import simulate_batch

    speeds = np.array(SPEEDS_KMH) / 3.6
    base, ctrls = _controllers(problem, speeds, controller_factory)
    th0 = math.radians(THETA0_DEG)
    runs = []

    def add(v, c, theta, scale, tag):
        run = {"road": 0, "speed": float(v), "scale": scale, "x0": start_state(road, v, theta, scale),
               "config": {"tag": tag}}
        if c is not None:
            run["c"] = c.c
        runs.append(run)

    for v, c in zip(speeds, ctrls):
        add(v, c, th0, 1.0, "tilt")
    for v, c in zip(speeds, ctrls):
        add(v, c, 0.0, 1.0, "upright")
    for label in ("A", "D"):
        add(speeds[2], ctrls[2], th0, math.sqrt(SEED_CLASSES[label] / SEED_CLASSES["H"]), f"class {label}")
    res = simulate_batch(problem, [road], duration=settings.duration, runs=runs, dt=1e-3, controller=base)
    n = len(speeds)
    return {"speeds": speeds, "road": road, "tilt": res[:n], "upright": res[n:2 * n],
            "classes": {"A": res[2 * n], "D": res[2 * n + 1], "H": res[2]},
            "controller": "open loop" if base is None else base.name}


def _response_numbers(problem, runs: dict, settings: Settings) -> dict:
    """Numbers of Figs. 4-7 from the main runs."""
    from .analysis.kde import kde, kde_waterfall
    from .analysis.spectra import amplitude_spectrum

    out = {"per_speed": []}
    t_steady = min(10.0, 0.5 * settings.duration)
    th_ref = runs["tilt"][0].x[2]
    for v, tilt, up in zip(runs["speeds"], runs["tilt"], runs["upright"]):
        t = tilt.t
        fs = 1.0 / (t[1] - t[0])
        y, th = tilt.x[1], tilt.x[2]
        dy = y - up.x[1]
        steady = t >= t_steady
        early = t <= min(10.0, t[-1])
        # y: Hann window, since the record is dominated by sub-0.1 Hz motion whose rectangular-window leakage
        # (1/f side lobes) would swamp 2-25 Hz; the plain DFT is kept to show that leakage. theta: a transient
        # that has died out by the end of the record needs no window.
        sy = amplitude_spectrum(y, fs, window="hann")
        sy_plain = amplitude_spectrum(y, fs)
        sth = amplitude_spectrum(th, fs)
        f = sy.freq

        def band(spec, lo, hi):
            sel = (f >= lo) & (f <= hi)
            k = int(np.argmax(spec.amplitude[sel]))
            return float(f[sel][k]), float(spec.amplitude[sel][k]), float(np.sqrt(np.sum(spec.amplitude[sel] ** 2)))

        def dominant(spec):
            k = 1 + int(np.argmax(spec.amplitude[1:]))
            return float(f[k]), float(spec.amplitude[k])

        fy, ay = dominant(sy)
        fth, ath = dominant(sth)
        yb = band(sy, 2.0, 25.0)
        yb_plain = band(sy_plain, 2.0, 25.0)
        yhb = band(sy, 12.0, 25.0)
        thb = band(sth, 2.0, 5.0)
        # -3 dB corner of the theta spectrum (a decaying transient has a low-pass spectrum, not a peak)
        below = np.flatnonzero((f > 0) & (sth.amplitude < sth.amplitude[1:].max() / math.sqrt(2.0)))
        th_corner = float(f[below[0]]) if below.size else math.nan
        grid = np.linspace(y.min() - 0.05 * np.ptp(y) - 1e-6, y.max() + 0.05 * np.ptp(y) + 1e-6, 1500)
        dens = kde(y, grid)
        wf = kde_waterfall(y, t, window_s=settings.kde_window, step_s=settings.kde_step, grid=grid)
        n_early = min(th.size, th_ref.size, int(round(3.0 * fs)))
        out["per_speed"].append({
            "speed_m_s": float(v), "speed_kmh": float(v) * 3.6, "fell": bool(tilt.fell),
            "y_max_abs_m": float(np.max(np.abs(y))), "y_rms_steady_m": float(np.sqrt(np.mean(y[steady] ** 2))),
            "y_std_m": float(np.std(y)),
            "tilt_dy_max_early_m": float(np.max(np.abs(dy[early]))),
            "tilt_dy_max_last10s_m": float(np.max(np.abs(dy[t >= t[-1] - 10.0]))),
            "theta_settling_s": _settling_time(t, th),
            "theta_max_abs_steady_rad": float(np.max(np.abs(th[steady]))),
            "theta_early_diff_rel": float(np.max(np.abs(th[:n_early] - th_ref[:n_early])) / abs(th[0])),
            "fft_y_dominant_hz": fy, "fft_y_dominant_amp_m": ay,
            "fft_y_2_25_peak_hz": yb[0], "fft_y_2_25_peak_amp_m": yb[1], "fft_y_12_25_rss_m": yhb[2],
            "fft_y_2_25_peak_amp_plain_dft_m": yb_plain[1],
            "fft_theta_dominant_hz": fth, "fft_theta_dominant_amp_rad": ath, "fft_theta_corner_hz": th_corner,
            "fft_theta_2_5_peak_amp_rad": thb[1], "fft_resolution_hz": float(f[1]),
            "kde_peak_density_per_m": float(np.max(dens.density)), "kde_bandwidth_m": dens.bandwidth,
            "waterfall_max_density_per_m": float(np.max(wf.density)),
            "_spec_y": sy, "_spec_th": sth, "_kde": dens, "_wf": wf, "_dy": dy,
        })
    cls = {}
    for label, r in runs["classes"].items():
        steady = r.t >= t_steady
        cls[label] = {"y_rms_steady_m": float(np.sqrt(np.mean(r.x[1, steady] ** 2))),
                      "theta_max_abs_steady_rad": float(np.max(np.abs(r.x[2, steady])))}
    out["classes_30kmh"] = cls
    v = problem.vehicle
    M = v.m + v.mw
    out["y_mode_hz"] = math.sqrt(v.k / M) / (2 * math.pi)
    out["y_mode_zeta"] = v.c / (2 * math.sqrt(v.k * M))
    out["y_mode_time_constant_s"] = 2 * M / v.c
    return out


def _indicator(problem, settings: Settings, road, controller_factory) -> dict:
    from .analysis.stability_indicator import stability_indicator

    speeds = np.array(settings.indicator_speeds, dtype=float)
    si = stability_indicator(problem, road, speeds, duration=settings.indicator_duration,
                             theta0_deg=THETA0_DEG, controller=controller_factory)
    return {"result": si, "road": road.label}


def _lyapunov_segway(problem, settings: Settings, controller_factory) -> dict:
    from .analysis.stability_indicator import closed_loop_lyapunov
    from .road import Road

    road = Road.sine(SINE_AMPLITUDE, SINE_WAVELENGTH, 100.0)
    rows = []
    for v in settings.lyap_speeds:
        r = closed_loop_lyapunov(problem, road, float(v), controller=controller_factory,
                                 t_total=settings.lyap_total, t_align=settings.lyap_align)
        rows.append(r)
    return {"road": road.label, "results": rows}


def _linear_numbers(problem) -> dict:
    from .linear import critical_speed, linearize

    lin0, lin40 = linearize(problem, 0.0), linearize(problem, 40.0)
    modes = {m.label: m for m in lin0.modes}
    v = problem.vehicle
    return {"A_diff_0_40": float(np.max(np.abs(lin0.A - lin40.A))),
            "B_diff_0_40": float(np.max(np.abs(lin0.B - lin40.B))),
            "eigenvalues": lin0.eigenvalues,
            "v_cri_y_m_s": critical_speed(modes["y"].omega, problem.road.n0) if "y" in modes else math.nan,
            "v_cri_theta_m_s": critical_speed(modes["theta"].omega, problem.road.n0) if "theta" in modes
            else math.nan,
            "theta_unstable_rate": modes["theta"].omega if "theta" in modes else math.nan,
            "sqrt_k_Iw_2pi_hz": math.sqrt(v.k / v.Iw) / (2 * math.pi)}


def _lorenz(settings: Settings) -> dict:
    from .analysis.bifurcation import bifurcation_peaks
    from .analysis.lorenz84 import LORENZ84_CLASSICAL, lorenz63, lorenz84, simulate_autonomous, table1_parameters
    from .analysis.lyapunov import lyapunov_exponents

    dt = 0.01
    n_tr, n_keep = int(100 / dt), int(50 / dt)
    l84 = simulate_autonomous(lorenz84(), [1.0, 0.0, 0.0], dt, n_tr + n_keep)[:, n_tr:]
    l63 = simulate_autonomous(lorenz63(), [1.0, 1.0, 1.0], dt, n_tr + n_keep)[:, n_tr:]
    t = np.arange(n_keep + 1) * dt
    spec84 = lyapunov_exponents(lorenz84(), [1.0, 0.0, 0.0], dt=0.01, t_transient=100.0,
                                t_total=settings.l84_lyap_total, renorm_every=5)
    sweeps = {}
    f = lorenz84(parametric=True)
    for i, (name, (lo, hi)) in enumerate(FIG10_RANGES.items()):
        sweeps[name] = bifurcation_peaks(f, [1.0, 0.0, 0.0], np.linspace(lo, hi, settings.lorenz_values),
                                         param_index=i, base_params=LORENZ84_CLASSICAL, dt=0.02,
                                         t_transient=settings.lorenz_transient, t_total=settings.lorenz_total,
                                         output=2)
    return {"t": t, "l84": l84, "l63": l63, "l84_exponents": spec84.exponents, "sweeps": sweeps,
            "table1": {r: table1_parameters(m=1.2, mw=0.2, Iw=0.02e-3, r=0.032, L=1.0, c=0.01, g=9.81, k=0.29,
                                            tau_w=0.0, tau=0.0, Fy=0.0, yr=0.0, ydot_r=0.0, reading=r)
                       for r in ("dimensionless", "literal")}}


def _table1_problem(problem) -> dict:
    from .analysis.lorenz84 import table1_parameters

    v = problem.vehicle
    return {r: table1_parameters(m=v.m, mw=v.mw, Iw=v.Iw, r=v.r, L=v.L, c=v.c, g=v.g, k=v.k, tau_w=0.0, tau=0.0,
                                 Fy=0.0, yr=0.0, ydot_r=0.0, reading=r) for r in ("dimensionless", "literal")}


def _fig10_trends(sweeps: dict) -> dict:
    from .analysis.bifurcation import distinct_values

    out = {}
    for name, r in sweeps.items():
        vals = r.param_values
        final = r.final if r.final is not None else np.full(vals.size, np.nan)
        mx = np.array([p.max() if p.size else f for p, f in zip(r.peaks, final)])
        mean = np.array([p.mean() if p.size else f for p, f in zip(r.peaks, final)])
        ptp = np.array([np.ptp(p) if p.size else 0.0 for p in r.peaks])
        periods = np.array([distinct_values(p, tol=1e-3).size if p.size else 0 for p in r.peaks])
        chaotic = periods > 16
        changes = int(np.count_nonzero(np.diff(np.minimum(periods, 17)) != 0))
        rng = np.nanmax(mx) - np.nanmin(mx)
        jumps = int(np.count_nonzero(np.abs(np.diff(mx)) > 0.1 * rng)) if rng > 0 else 0
        half = vals.size // 2
        top = int(np.nanargmax(mx))
        zero = int(np.argmin(np.abs(vals)))
        out[name] = {"spearman_max": _spearman(vals, mx), "spearman_mean": _spearman(vals, mean),
                     "argmax": float(vals[top]), "spearman_max_above_argmax": _spearman(vals[top:], mx[top:]),
                     "mean_at_zero": float(mean[zero]), "mean_abs_max": float(np.nanmax(np.abs(mean))),
                     "chaotic_fraction": float(np.mean(chaotic)), "settled_fraction": float(np.mean(periods == 0)),
                     "period_changes": changes, "jumps": jumps,
                     "scatter_low": float(np.mean(ptp[:half])), "scatter_high": float(np.mean(ptp[half:])),
                     "mean_negative_fraction": float(np.mean(mean[vals > 0.2] < 0)) if np.any(vals > 0.2) else math.nan,
                     "mean_positive_fraction_below": float(np.mean(mean[vals < -0.2] > 0)) if np.any(vals < -0.2)
                     else math.nan,
                     "max_range": [float(np.nanmin(mx)), float(np.nanmax(mx))]}
    return out


def _speed_sweep(problem, settings: Settings, controller_factory):
    from .analysis.bifurcation import speed_sweep_peaks
    from .road import Road

    road = Road.sine(SINE_AMPLITUDE, SINE_WAVELENGTH, 100.0)
    speeds = np.linspace(0.5, 40.0, settings.sweep_speeds)
    return speed_sweep_peaks(problem, road, speeds, controller=controller_factory, theta0_deg=THETA0_DEG,
                             duration=settings.sweep_duration, t_transient=settings.sweep_transient)


# ----------------------------------------------------------------------------------------------------------------
# figures

def _plt():
    from . import plots

    return plots.plt, plots.STYLE, plots.save_figure


def _fig3(roads, out):
    plt, STYLE, save = _plt()
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(3, 1, figsize=(7.5, 6.5), sharex=True)
        for a, (label, d) in zip(ax, roads["classes"].items()):
            a.plot(d["s"], 1e3 * d["h"], lw=0.8, label=f"seed class {label}: Gd(n0) = {d['Gd_n0_m3'] * 1e6:g}e-6 m^3 "
                                                     f"(ISO 8608 class {d['iso_class']})")
            a.set_ylabel("elevation yr [mm]")
            a.legend(loc="upper right")
        ax[-1].set_xlabel("distance s [m]")
        ax[0].set_title("Fig. 3: ISO 8608 road profiles with the seed's Gd(n0) (harmonic synthesis, seed 0)")
        return save(fig, out / "fig03_roads.png")


def _fig4(runs, out):
    plt, STYLE, save = _plt()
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
        for a in ax.ravel():
            a.set_xlabel("time t [s]")
            a.legend(loc="upper right")
        fig.suptitle(f"Fig. 4: closed-loop response ({runs['controller']}), "
                     f"problem {runs['tilt'][0].config['problem']}")
        fig.tight_layout()
        return save(fig, out / "fig04_time_response.png")


def _fig5(runs, nums, out):
    plt, STYLE, save = _plt()
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for v, d in zip(runs["speeds"], nums["per_speed"]):
            lab = f"{3.6 * v:g} km/h"
            for a, spec, scale in ((ax[0], d["_spec_y"], 1.0), (ax[1], d["_spec_th"], 1.0)):
                f, A = spec.freq[1:], spec.amplitude[1:]
                a.loglog(*_log_envelope(f, scale * A), label=lab)
        ax[0].axvspan(2, 25, color="0.85", zorder=0, label="seed's band 2-25 Hz")
        ax[1].axvspan(2, 5, color="0.85", zorder=0, label="seed's band 2-5 Hz")
        ax[0].axhline(11e-3, color="k", ls="--", lw=0.8, label="seed's peak 11e-3 m")
        ax[1].axhline(0.04, color="k", ls="--", lw=0.8, label="seed's peak 0.04 rad")
        ax[0].set_ylabel("amplitude of y [m]")
        ax[1].set_ylabel("amplitude of theta [rad]")
        ax[0].set_title("(a) y: one-sided DFT amplitude (seed Eq. 26), Hann window")
        ax[1].set_title("(b) theta: plain DFT (a decaying transient)")
        for a in ax:
            a.set_xlabel("frequency [Hz]")
            a.set_xlim(1e-2, 100)
            a.legend(loc="lower left")
        fig.suptitle("Fig. 5: amplitude spectra of the closed-loop response on class H")
        fig.tight_layout()
        return save(fig, out / "fig05_fft.png")


def _fig6(runs, nums, out):
    plt, STYLE, save = _plt()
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
        fig.suptitle("Fig. 6: kernel density of y over the whole run (seed Eqs. 29-31)")
        fig.tight_layout()
        return save(fig, out / "fig06_kde.png")


def _fig7(runs, nums, out, settings):
    plt, STYLE, save = _plt()
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(2, 2, figsize=(10, 7))
        for i, (a, v, d) in enumerate(zip(ax.ravel(), runs["speeds"], nums["per_speed"])):
            wf = d["_wf"]
            pc = a.pcolormesh(wf.t_centres, 1e3 * wf.grid, wf.density.T, shading="nearest", cmap="viridis")
            fig.colorbar(pc, ax=a, label="density [1/m]")
            a.set_title(f"({'abcd'[i]}) {3.6 * v:g} km/h: max {d['waterfall_max_density_per_m']:.3g} 1/m")
            a.set_xlabel("window centre t [s]")
            a.set_ylabel("y [mm]")
        fig.suptitle(f"Fig. 7: density waterfall of y ({settings.kde_window:g} s windows every "
                     f"{settings.kde_step:g} s)")
        fig.tight_layout()
        return save(fig, out / "fig07_kde_waterfall.png")


def _fig8(ind, lyap, runs, problem, out):
    from .analysis.stability_indicator import lyapunov_function

    plt, STYLE, save = _plt()
    si = ind["result"]
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(2, 2, figsize=(10, 7))
        a = ax[0, 0]
        for i, d in enumerate(si.deltas):
            a.plot(si.speeds, si.sigma[i], "o-", ms=3, label=f"Delta = {d:g} (theta0 = {si.theta0_deg[i]:g} deg)")
        a.axhline(0.0, color="k", lw=0.8)
        a.axvline(SEED_SADDLE_NODE, color="C3", ls="--", lw=0.8, label="seed's saddle-node 18.5 m/s")
        a.set_xlabel("speed v [m/s]")
        a.set_ylabel("indicator sigma [1/s]")
        a.set_title("(a) stability indicator (growth rate of the perturbation)")
        a.legend(loc="lower right")
        a = ax[0, 1]
        j = int(np.flatnonzero(si.deltas == 0.0)[0]) if np.any(si.deltas == 0.0) else 0
        a.semilogy(si.speeds, si.vdot_max[j], "o-", ms=3, label="max dV/dt [W]")
        a.semilogy(si.speeds, si.energy_injected[j], "s-", ms=3, label="energy injected, int max(dV/dt, 0) dt [J]")
        a.axvline(SEED_CRITICAL, color="C3", ls="--", lw=0.8, label="seed's critical 19.165 m/s")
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
        a.axvline(SEED_CRITICAL, color="C3", ls="--", lw=0.8)
        a.set_xlabel("speed v [m/s]")
        a.set_ylabel("Lyapunov exponent [1/s]")
        a.set_title("(d) closed-loop Lyapunov exponents, sine road")
        a.legend(loc="lower right", ncol=2)
        fig.suptitle(f"Fig. 8: stability against speed ({si.controller}; class H for a-c)")
        fig.tight_layout()
        return save(fig, out / "fig08_stability.png")


def _fig9(lor, out):
    plt, STYLE, save = _plt()
    paths = []
    for key, name, fname, ranges in (("l84", "Lorenz-84 (a, b, F, G) = (0.25, 4, 8, 1)", "fig09_lorenz84.png", True),
                                     ("l63", "Lorenz-63 (10, 28, 8/3)", "fig09b_lorenz63.png", True)):
        X = lor[key]
        t = lor["t"]
        with plt.rc_context(STYLE):
            fig, ax = plt.subplots(2, 2, figsize=(10, 6.5))
            ax[0, 0].plot(t, X[1], label="y")
            ax[0, 0].axhspan(-20, 30, color="C3", alpha=0.1, label="seed's y range -20 to 30")
            ax[0, 0].set_ylabel("y [-]")
            ax[0, 1].plot(t, X[2], color="C1", label="z (the seed's theta)")
            ax[0, 1].axhspan(8, 50, color="C3", alpha=0.1, label="seed's theta range 8 to 50")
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
            paths.append(save(fig, out / fname))
    return paths


def _fig10(lor, out):
    plt, STYLE, save = _plt()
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
        return save(fig, out / "fig10_lorenz84_bifurcation.png")


def _fig10b(sweep, out):
    plt, STYLE, save = _plt()
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        sx, sy = sweep.points("y")
        ax[0].plot(sx, 1e3 * sy, ".", ms=2, label=f"peaks of y after {sweep.t_transient:g} s")
        ax[0].set_ylabel("peak y [mm]")
        ax[1].semilogy(sweep.speeds, np.maximum(sweep.max_abs["theta"], 1e-16), "o-", ms=3,
                       label=f"max |theta| after {sweep.t_transient:g} s")
        ax[1].set_ylabel("max |theta| [rad]")
        ax[1].set_ylim(1e-16, 1.0)
        for a in ax:
            a.set_xlabel("speed v [m/s]")
            a.legend(loc="upper right")
        fig.suptitle(f"Fig. 10b: the vehicle's own bifurcation diagram against speed ({sweep.controller}, "
                     f"{sweep.road})")
        fig.tight_layout()
        return save(fig, out / "fig10b_segway_speed.png")


# ----------------------------------------------------------------------------------------------------------------
# the claims

def _claims(problem, roads, resp, runs, ind, lyap, lin, lor, trends, sweep) -> list[dict]:
    rows = []

    def add(where, claim, seed, ours, ok, why):
        rows.append({"where": where, "claim": claim, "seed": seed, "ours": ours,
                     "verdict": "reproduced" if ok else "differs", "why": why})

    per = {round(d["speed_kmh"]): d for d in resp["per_speed"]}
    kmh = sorted(per)
    cl = roads["classes"]
    # --- Fig. 3
    for label, lo, hi, seedtxt in (("A", 1e-3, 1e-2, "within the order of 1e-3 m"),
                                    ("D", 0.02, 0.06, "amplitudes approaching about 0.04 m"),
                                    ("H", 0.10, 0.30, "up to 0.20 m")):
        d = cl[label]
        lo_r, hi_r = d["max_abs_100m_range_m"]
        add("Fig. 3", f"class {label} elevation", seedtxt,
            f"max abs yr over {PLOT_LENGTH:g} m: {_fmt(d['max_abs_100m_m'])} m (seed 0; {_fmt(lo_r)}-{_fmt(hi_r)} m "
            f"over {roads['n_seeds']} seeds); band RMS {_fmt(d['band_rms_m'])} m",
            lo <= d["max_abs_100m_m"] <= hi,
            f"Gd(n0) = {d['Gd_n0_m3'] * 1e6:g}e-6 m^3 as the seed states; the amplitude of a {PLOT_LENGTH:g} m "
            "stretch depends on the realisation (long wavelengths dominate for w = 2).")
    add("Fig. 3 / Section 6", "road classes are ISO 8608 A, D and H", "A 16, D 256, H 4096 (x 1e-6 m^3)",
        f"ISO 8608 classes of these values: {cl['A']['iso_class']}, {cl['D']['iso_class']}, {cl['H']['iso_class']}",
        (cl["D"]["iso_class"], cl["H"]["iso_class"]) == ("D", "H"),
        "ISO 8608 geometric means are A 16, B 64, C 256, D 1024, E 4096 (x 1e-6 m^3): the seed's D and H are the "
        "standard's C and E (SPEC section 3). The `paper` problem keeps the seed's table.")
    # --- Fig. 4
    dy = [per[k]["tilt_dy_max_early_m"] for k in kmh]
    add("Fig. 4a", "initial transient of y", "about 3e-3 m",
        f"y excited by the 5 deg tilt recovery: {_fmt(min(dy))}-{_fmt(max(dy))} m (10-40 km/h)",
        1.5e-3 <= float(np.median(dy)) <= 6e-3,
        "the body's recovery from the tilt loads the tyre through the centripetal terms m L thetadot^2 (it scales "
        "with theta0^2); the seed does not state its initial condition, so the agreement holds for the 5 deg "
        "start used here.")
    tc = resp["y_mode_time_constant_s"]
    last = [per[k]["tilt_dy_max_last10s_m"] / per[k]["tilt_dy_max_early_m"] for k in kmh]
    add("Fig. 4a", "the transient decays within about the first second", "about 1 s",
        f"vertical mode {_fmt(resp['y_mode_hz'])} Hz, damping ratio {_fmt(100 * resp['y_mode_zeta'])} %, decay "
        f"time constant 2(m + mw)/c = {_fmt(tc)} s; after {runs['tilt'][0].t[-1]:g} s the tilt's y part keeps "
        f"{_fmt(100 * min(last))}-{_fmt(100 * max(last))} % of its amplitude",
        tc < 2.0,
        f"k = {problem.vehicle.k:g} N/m and c = {problem.vehicle.c:g} N s/m put the tyre mode at "
        f"{_fmt(resp['y_mode_hz'])} Hz with {_fmt(100 * resp['y_mode_zeta'])} % damping (SPEC section 7 for the "
        f"seed's numbers): its transients decay with the time constant {_fmt(tc)} s. The pitch transient is the "
        "controller's (next rows).")
    ys = [per[k]["y_rms_steady_m"] for k in kmh]
    add("Fig. 4a", "steady y oscillation", "magnitudes below the order of 1e-3 m",
        f"RMS of y after 10 s on class H: {', '.join(_fmt(v) for v in ys)} m at "
        f"{', '.join(f'{k:g}' for k in kmh)} km/h",
        max(ys) < 3e-3,
        f"the static tyre deflection (m + mw) g / k = {_fmt(problem.vehicle.static_deflection)} m and the "
        f"{_fmt(resp['y_mode_hz'])} Hz tyre mode let y follow the road's long wavelengths (centimetres to "
        "decimetres on class H); it is not a millimetre vibration.")
    rho = _spearman(kmh, ys)
    add("Fig. 4a", "higher speeds give somewhat larger y amplitudes", "increasing with speed",
        f"Spearman rank correlation of y RMS with speed: {_fmt(rho)}", rho > 0.5,
        f"the road band n_min..n_max excites the vertical mode only up to f_y / n_min = "
        f"{_fmt(resp['y_mode_hz'] / problem.road.n_min)} m/s; above that the response falls with speed.")
    ed = [per[k]["theta_early_diff_rel"] for k in kmh]
    add("Fig. 4b", "the early pitch transient is nearly identical across speeds", "nearly identical",
        f"max |theta_v - theta_10 km/h| over the first 3 s: {_fmt(100 * max(ed))} % of theta0",
        max(ed) < 0.05,
        "A and B of the linearisation do not depend on the speed (max |A(0) - A(40 m/s)| = "
        f"{_fmt(lin['A_diff_0_40'])}); "
        "only the road input does.")
    st = [per[k]["theta_settling_s"] for k in kmh]
    add("Fig. 4", "the pitch transient decays in about a second", "about 1 s",
        f"theta within 5 % of theta0 after {_fmt(min(st))}-{_fmt(max(st))} s ({runs['controller']})",
        max(st) < 2.0, "set by the controller's pitch poles (the seed names no controller).")
    thm = [per[k]["theta_max_abs_steady_rad"] for k in kmh]
    add("Fig. 4b", "higher speeds sustain larger angular amplitudes", "sustained, growing with speed",
        f"max |theta| after 10 s: {', '.join(_fmt(v) for v in thm)} rad", max(thm) > 1e-3,
        "at theta = 0 the y-theta coupling -m L sin(theta) vanishes, so the road cannot excite pitch; the tilt "
        "decays and nothing sustains a pitch oscillation at any speed.")
    # --- Fig. 5
    fy = [per[k]["fft_y_dominant_hz"] for k in kmh]
    add("Fig. 5a", "resonant peaks of y between about 2 and 25 Hz", "2-25 Hz",
        f"dominant y frequency {_fmt(min(fy))}-{_fmt(max(fy))} Hz (vertical mode {_fmt(resp['y_mode_hz'])} Hz)",
        all(2.0 <= f <= 25.0 for f in fy),
        f"the model's only vertical natural frequency is sqrt(k/(m + mw))/(2 pi) = {_fmt(resp['y_mode_hz'])} Hz; "
        "above it the response falls as 1/f^2; the spectrum's maximum sits at the mode or at the road's longest "
        "wavelengths.")
    a25 = [per[k]["fft_y_2_25_peak_amp_m"] for k in (30, 40)]
    p25 = [per[k]["fft_y_2_25_peak_amp_plain_dft_m"] for k in (30, 40)]
    add("Fig. 5a", "largest y peaks at 30-40 km/h approach 11e-3 m", "11e-3 m in 2-25 Hz",
        f"largest y amplitude in 2-25 Hz at 30/40 km/h: {_fmt(a25[0])} / {_fmt(a25[1])} m (Hann); the plain DFT "
        f"reads {_fmt(p25[0])} / {_fmt(p25[1])} m there, leakage of the overall peak "
        f"{_fmt(per[30]['fft_y_dominant_amp_m'])} / {_fmt(per[40]['fft_y_dominant_amp_m'])} m at "
        f"{_fmt(per[30]['fft_y_dominant_hz'])} / {_fmt(per[40]['fft_y_dominant_hz'])} Hz",
        0.3 * 11e-3 <= max(a25) <= 3 * 11e-3,
        f"above the {_fmt(resp['y_mode_hz'])} Hz mode the tyre transmits only about k yr / (M (2 pi f)^2) of the "
        "road; a rectangular-window DFT of a record dominated by slow motion adds leakage (1/f side lobes) to "
        "2-25 Hz, which the Hann window removes.")
    hb = [per[k]["fft_y_12_25_rss_m"] for k in kmh]
    add("Fig. 5a inset", "more energy in 12-25 Hz at higher speeds", "increasing with speed",
        f"RSS of the y spectrum over 12-25 Hz: {', '.join(_fmt(v) for v in hb)} m at "
        f"{', '.join(f'{k:g}' for k in kmh)} km/h", hb[-1] > hb[0],
        f"the road band's upper edge n_max v moves up with speed ({problem.road.n_max:g} cycles/m x 11.1 m/s = "
        f"{_fmt(problem.road.n_max * 40 / 3.6)} Hz at 40 km/h): the trend holds, at amplitudes far below the "
        "seed's.")
    fth = [per[k]["fft_theta_dominant_hz"] for k in kmh]
    fco = [per[k]["fft_theta_corner_hz"] for k in kmh]
    add("Fig. 5b", "dominant pitch frequencies 2-5 Hz", "2-5 Hz",
        f"no peak: the theta spectrum is largest at the lowest bin ({_fmt(min(fth))} Hz) and falls 3 dB by "
        f"{_fmt(min(fco))}-{_fmt(max(fco))} Hz", all(2.0 <= f <= 5.0 for f in fth),
        "theta is the decaying transient of the closed-loop pitch poles (well damped: a low-pass spectrum); the "
        f"open-loop pitch mode is unstable (|w| = {_fmt(lin['theta_unstable_rate'])} 1/s), so there is no pitch "
        "natural frequency in 2-5 Hz either.")
    ath = [per[k]["fft_theta_dominant_amp_rad"] for k in kmh]
    a25t = [per[k]["fft_theta_2_5_peak_amp_rad"] for k in kmh]
    add("Fig. 5b", "pitch peaks 0.016 rad at low speed, almost 0.04 rad at 30-40 km/h", "0.016 -> 0.04 rad",
        f"theta amplitude at the lowest bin {', '.join(_fmt(v) for v in ath)} rad, largest in 2-5 Hz "
        f"{', '.join(_fmt(v) for v in a25t)} rad at {', '.join(f'{k:g}' for k in kmh)} km/h",
        ath[-1] > 1.5 * ath[0] and 0.005 <= ath[0] <= 0.05,
        "the same transient at every speed (speed does not enter the pitch dynamics at upright); the DFT "
        "amplitude of a transient scales with 1/(record length), so its absolute value is arbitrary.")
    # --- Figs. 6-7
    sd = [per[k]["y_std_m"] for k in kmh]
    add("Fig. 6", "the density of y spreads out as speed rises (10 -> 40 km/h)", "wider at higher speed",
        f"standard deviation of y: {', '.join(_fmt(v) for v in sd)} m", _spearman(kmh, sd) > 0.5,
        "follows the y amplitude (row 'higher speeds give larger y'): largest near the vertical-mode "
        "excitation, smaller at 30-40 km/h.")
    w10, w20, w30 = (per[k]["waterfall_max_density_per_m"] for k in (10, 20, 30))
    k10 = per[10]["kde_peak_density_per_m"]
    add("Fig. 7a", "maximum density about 900 at 10 km/h", "about 900",
        f"max density {_fmt(w10)} 1/m in {resp['kde_window']:g} s windows, {_fmt(k10)} 1/m over the run",
        0.7 * 900 <= w10 <= 1.3 * 900,
        "a density of 900 per metre means a spread of about 0.4 mm; y here moves centimetres to decimetres with "
        "the road, so densities are of order 1-100 per metre (the value also depends on the window, which the "
        "seed does not give).")
    add("Fig. 7b-c", "maxima under 900 at 20 km/h and about 820 at 30 km/h", "< 900, about 820",
        f"{_fmt(w20)} and {_fmt(w30)} 1/m", w20 < 900 and 0.7 * 820 <= w30 <= 1.3 * 820,
        "as above.")
    # --- Fig. 8
    si = ind["result"]
    j0 = int(np.flatnonzero(si.deltas == 0.0)[0]) if np.any(si.deltas == 0.0) else 0
    s0 = si.sigma[j0]
    vmin = float(si.speeds[int(np.nanargmin(s0))])
    add("Fig. 8a", "the indicator falls from 0 to about 18.5 m/s and rises after", "minimum near 18.5 m/s",
        f"sigma (Delta = 0) from {_fmt(np.nanmin(s0))} to {_fmt(np.nanmax(s0))} 1/s over "
        f"{_fmt(si.speeds[0])}-{_fmt(si.speeds[-1])} m/s, lowest at {_fmt(vmin)} m/s",
        abs(vmin - SEED_SADDLE_NODE) < 5.0 and np.nanmax(s0) - np.nanmin(s0) > 0.1 * abs(np.nanmean(s0)),
        f"sigma is the slowest decay rate the perturbation excites; the tyre mode's is c/(2(m + mw)) = "
        f"{_fmt(problem.vehicle.c / (2 * (problem.vehicle.m + problem.vehicle.mw)))} 1/s. It does not depend on "
        "the speed because the upright linearisation does not (next row).")
    cross = [c for c in si.crossings if c.size]
    add("Fig. 8a", "saddle-node bifurcation at about 18.5 m/s (curves converge, stable -> unstable)", "18.5 m/s",
        "sign changes of sigma: " + ("none" if not cross else ", ".join(_fmt(v) for c in cross for v in c) + " m/s")
        + f"; A, B independent of v (max diff {_fmt(lin['A_diff_0_40'])})", bool(cross),
        "the upright equilibrium's linearisation does not depend on the speed (the road is an input), so no "
        "eigenvalue can cross zero as the speed changes: there is no saddle-node in speed in this model.")
    pos = si.vdot_positive_fraction[j0]
    moving = si.speeds > 0
    add("Fig. 8b / Eqs. 40-41", "V = T + U stays below a threshold (dV/dt <= 0) below 19.165 m/s",
        "dV/dt <= 0 for all t when stable",
        f"in runs that are stable (sigma < 0, largest exponent < 0): max dV/dt {_fmt(np.nanmin(si.vdot_max[j0]))}-"
        f"{_fmt(np.nanmax(si.vdot_max[j0]))} W, energy injected {_fmt(np.nanmin(si.energy_injected[j0]))}-"
        f"{_fmt(np.nanmax(si.energy_injected[j0]))} J, dV/dt > 0 in {_fmt(100 * np.nanmin(pos[moving]))}-"
        f"{_fmt(100 * np.nanmax(pos[moving]))} % of the samples when moving; at every speed, at rest included",
        bool(np.nanmax(si.vdot_max[j0]) <= 0.0),
        "U = m g (y + L cos theta) is maximal at upright, so T + U has a saddle there and is no Lyapunov "
        "function of the inverted pendulum: the controller must inject energy to lift the body (at "
        f"{_fmt(si.speeds[0])} m/s {_fmt(si.energy_injected[j0][0])} J against m g L (1 - cos theta0) = "
        f"{_fmt(problem.vehicle.m * problem.vehicle.g * problem.vehicle.L * (1 - math.cos(math.radians(THETA0_DEG))))}"
        " J) and, when moving, exchanges forward kinetic energy through tau_w xdot / r.")
    lr = {round(r.speed, 3): r for r in lyap["results"]}
    rc = lr.get(round(SEED_CRITICAL, 3))
    largest = [r.largest for r in lyap["results"]]
    add("Fig. 8b", "critical velocity 19.165 m/s", "19.165 m/s",
        f"no sign change of sigma in {_fmt(si.speeds[0])}-{_fmt(si.speeds[-1])} m/s; largest closed-loop Lyapunov "
        f"exponent {_fmt(max(largest))} 1/s at most (at 19.165 m/s: {_fmt(rc.largest if rc else math.nan)} +- "
        f"{_fmt(rc.spread[0] if rc else math.nan)}); sqrt(k/Iw)/(2 pi) = {_fmt(lin['sqrt_k_Iw_2pi_hz'], 5)} Hz; "
        f"Eq. 24 gives {_fmt(lin['v_cri_y_m_s'])} m/s (y mode) and {_fmt(lin['v_cri_theta_m_s'])} m/s (pitch)",
        False,
        "19.165 is sqrt(k/Iw)/(2 pi) with the seed's numbers, a frequency in Hz (SPEC section 7); the seed's own "
        "Eq. 24 gives other speeds, and the model's closed loop has no critical speed.")
    add("Fig. 8", "19.165 m/s aligns precisely with the 18.5 m/s saddle-node", "the same threshold",
        "18.5 and 19.165 differ by 3.6 %; neither appears in the model", False,
        "two different numbers from two unstated computations.")
    # --- Fig. 9 and Table 1
    l84, l63 = lor["l84"], lor["l63"]
    add("Fig. 9a", "y of the Lorenz-like system ranges from about -20 to 30", "-20 to 30",
        f"Lorenz-84 (classical) y: {_fmt(l84[1].min())} to {_fmt(l84[1].max())}; Lorenz-63 y: "
        f"{_fmt(l63[1].min())} to {_fmt(l63[1].max())}", l84[1].min() < -10 and l84[1].max() > 15,
        "the seed names Lorenz-84 (a, b, F, G), whose attractor lives within a few units; the ranges fit "
        "Lorenz-63 (SPEC section 7).")
    add("Fig. 9b", "theta ranges from about 8 to 50", "8 to 50",
        f"Lorenz-84 z: {_fmt(l84[2].min())} to {_fmt(l84[2].max())}; Lorenz-63 z: {_fmt(l63[2].min())} to "
        f"{_fmt(l63[2].max())}", l84[2].min() > 4 and l84[2].max() > 40, "as above: Lorenz-63's z range.")
    ex84 = lor["l84_exponents"]
    add("Fig. 9c-d", "two-lobed attractor: deterministic chaos of the Segway", "chaotic",
        f"Lorenz-84 is chaotic (lambda1 = {_fmt(ex84[0])}); the Segway's closed loop on a periodic road has "
        f"largest exponent {_fmt(max(largest))} 1/s", max(largest) > 0.01,
        "the seed derives no reduction of its equations to Lorenz-84; the vehicle model itself, closed loop, "
        "has an attracting periodic orbit (no positive exponent). The two-lobed shape is Lorenz-63's.")
    t1 = _table1_problem(problem)
    dl, li = t1["dimensionless"], t1["literal"]
    add("Table 1 / Fig. 10", "a, b, F, G from the vehicle's parameters lie in the swept ranges",
        "a 8-40, b 0.5-3", f"Table 1 read dimensionless: a = {_fmt(dl.a)}, b = {_fmt(dl.b)}; literal: "
        f"a = {_fmt(li.a)}, b = {_fmt(li.b)}", 8 <= dl.a <= 40 and 0.5 <= dl.b <= 3,
        "the garbled formulas give values far outside the ranges under either reading "
        "(analysis.lorenz84.table1_parameters): Fig. 10 cannot be a sweep around the seed's vehicle.")
    # --- Fig. 10 trends (Lorenz-84, others classical)
    ta, tb, tf, tg = trends["a"], trends["b"], trends["F"], trends["G"]
    add("Fig. 10a", "a in 8-40: regions of stability and instability, sudden transitions, several bifurcations",
        "several bifurcation points", f"{ta['period_changes']} changes of the number of distinct peaks, "
        f"{ta['jumps']} jumps > 10 % of the range; Spearman(a, max peak) = {_fmt(ta['spearman_max'])}; chaotic "
        f"share {_fmt(100 * ta['chaotic_fraction'])} %",
        ta["period_changes"] >= 3 and ta["jumps"] >= 2,
        "with F = 8, b = 4, G = 1 a large a damps x onto F: a smooth, nearly periodic branch growing with a.")
    add("Fig. 10b", "b in 0.5-3: max peak decreases gradually; dense banding (chaos, coexisting attractors)",
        "decreasing, banded", f"Spearman(b, max peak) = {_fmt(tb['spearman_max'])}: the max peak rises to b = "
        f"{_fmt(tb['argmax'])}, then falls (Spearman above it {_fmt(tb['spearman_max_above_argmax'])}); chaotic "
        f"share {_fmt(100 * tb['chaotic_fraction'])} %; settled (fixed point) share "
        f"{_fmt(100 * tb['settled_fraction'])} %",
        tb["spearman_max"] < -0.3 and tb["chaotic_fraction"] > 0.1,
        "the textbook Lorenz-84 has banded (chaotic) windows here, but its peaks decrease with b only above the "
        "maximum; below it the attractor is a fixed point or a small cycle whose peak grows with b.")
    add("Fig. 10c", "F in 1-1.5: mostly monotonic rise of Zpeak; scatter shrinks at higher F",
        "rising, less scatter", f"Spearman(F, mean peak) = {_fmt(tf['spearman_mean'])}; mean peak-to-peak "
        f"spread low/high half {_fmt(tf['scatter_low'])} / {_fmt(tf['scatter_high'])}",
        tf["spearman_mean"] > 0.5,
        "Lorenz-84 here: a fixed point (its decaying transient gives the few peaks at low F), a Hopf bifurcation "
        "near F = 1.2, then a growing period-1 cycle; the rise holds, the scatter the seed describes is absent.")
    add("Fig. 10d", "G in -2.8-2.8: the amplitude declines steadily (a smooth trend) through a near-zero plateau "
                    "at G = 0 to negative values", "smooth decrease through 0",
        f"Spearman(G, mean peak) = {_fmt(tg['spearman_mean'])}; mean peak {_fmt(tg['mean_at_zero'])} at G = 0 "
        f"(largest |mean peak| {_fmt(tg['mean_abs_max'])}); < 0 for {_fmt(100 * tg['mean_negative_fraction'])} % "
        f"of G > 0.2, > 0 for {_fmt(100 * tg['mean_positive_fraction_below'])} % of G < -0.2; chaotic share "
        f"{_fmt(100 * tg['chaotic_fraction'])} %",
        tg["spearman_mean"] < -0.5 and abs(tg["mean_at_zero"]) < 0.25 * tg["mean_abs_max"]
        and tg["chaotic_fraction"] < 0.05,
        "Lorenz-84 is symmetric under (y, z, G) -> (-y, -z, -G), so z tends to change sign with G, but not "
        "smoothly: chaotic bands near |G| = 1 and z well above 0 at G = 0.")
    # --- abstract / conclusions
    cls = resp["classes_30kmh"]
    ratio = cls["H"]["y_rms_steady_m"] / cls["A"]["y_rms_steady_m"]
    add("Conclusions", "rougher terrain increases the response", "rougher -> larger",
        f"y RMS at 30 km/h: A {_fmt(cls['A']['y_rms_steady_m'])}, D {_fmt(cls['D']['y_rms_steady_m'])}, "
        f"H {_fmt(cls['H']['y_rms_steady_m'])} m (H/A = {_fmt(ratio)}, sqrt(Gd ratio) = 16)",
        cls["H"]["y_rms_steady_m"] > cls["D"]["y_rms_steady_m"] > cls["A"]["y_rms_steady_m"],
        "the road response is linear in the road height (classes of one seed differ by a factor only), plus the "
        "tilt's own transient (row 5; it dominates on class A); pitch stays unexcited on every class.")
    add("Abstract / Conclusions", "critical velocities and parameter regions of transition to chaotic motion",
        "stable -> chaotic with speed", f"speed sweep {_fmt(sweep.speeds[0])}-{_fmt(sweep.speeds[-1])} m/s on the "
        f"sine road: max |theta| after {sweep.t_transient:g} s at most {_fmt(np.nanmax(sweep.max_abs['theta']))} "
        f"rad, largest Lyapunov exponent {_fmt(max(largest))} 1/s",
        np.nanmax(sweep.max_abs["theta"]) > 1e-3 or max(largest) > 0.01,
        "no exponent is positive and pitch decays at every speed swept: the closed loop is asymptotically stable; "
        "y is the road-forced response of the tyre mode (a spread of peaks in Fig. 10b that has not died out is "
        "its slow transient, not chaos)." if max(largest) < 0 and np.nanmax(sweep.max_abs["theta"]) < 1e-3 else
        "some speeds show a positive exponent or sustained pitch: see Figs. 8d and 10b.")
    return rows


# ----------------------------------------------------------------------------------------------------------------
# the report

def _markdown(problem, settings, rows, nums, timings, files) -> str:
    n_ok = sum(r["verdict"] == "reproduced" for r in rows)
    n_diff = len(rows) - n_ok
    si = nums["indicator"]
    L = [f"# The seed paper's claims against segway_ocp ({problem.name} problem, {settings.name} run)", "",
         "Seed: Sozinando, Tchomeni & Alugongo, *Physics* 2025, 7(4), 46 (shared/seed). Regenerate with "
         f"`python -m segway_ocp.paper --problem {problem.name}{' --quick' if settings.name == 'quick' else ''}`.",
         "", f"**Verdicts: {n_ok} reproduced, {n_diff} differ** (of {len(rows)} claims).", "",
         f"Closed loop: {nums['controller']}; runs start from a {THETA0_DEG:g} deg tilt on the road with the tyre at "
         "its static compression (at theta = 0 the road cannot excite pitch in this model).", "",
         "| # | where | seed's claim | seed | segway_ocp | verdict | why |", "|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rows, 1):
        cells = [str(i), r["where"], r["claim"], r["seed"], r["ours"], f"**{r['verdict']}**", r["why"]]
        L.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    L += ["", "## Definitions", "",
          "- **Stability indicator** (`analysis.stability_indicator`): " + si["definition"],
          f"  Runs: {si['duration_s']:g} s, fitted window from {si['t_start_s']:g} s, road: {si['road']}.",
          "- **Lyapunov function**: V = T + U + tyre spring energy (`model.energy`), dV/dt by automatic "
          "differentiation along the run; in contact dV/dt = P_in - c delta_dot^2 + F_c yr' xdot.",
          "- **Lyapunov exponents**: Benettin's method (`analysis.lyapunov`) on the continuous closed loop with the "
          "clock as a state (`closed_loop_field`), road "
          f"{nums['lyapunov']['road']}; the clock's exact 0 is removed. The tangent frame is orthonormalised in the "
          "real modal coordinates of the closed loop linearised at upright, so even the lightly damped tyre pair "
          "converges within seconds; 'spread' is the range of lambda1's running estimate over the second half.",
          "- **Spectra**: one-sided, amplitude-correct DFT of the whole record (seed Eq. 26), mean removed; "
          "y with a Hann window (its record is dominated by sub-0.1 Hz motion, whose rectangular-window leakage "
          "would swamp 2-25 Hz), theta plain (a transient that has died out by the record's end).",
          f"- **Densities**: triangular kernel and Silverman's bandwidth (seed Eqs. 29-31); waterfall windows "
          f"{settings.kde_window:g} s every {settings.kde_step:g} s.",
          "- **Fig. 10**: textbook Lorenz-84, others at (0.25, 4, 8, 1), peaks of z after "
          f"{settings.lorenz_transient:g} time units ({settings.lorenz_values} values per panel); 'chaotic' means "
          "more than 16 distinct peak values.", "",
          "## Closed-loop Lyapunov exponents on the sine road [1/s]", "",
          "| speed [m/s] | exponents (descending) | spread of lambda1 | linearised closed loop, Re |",
          "|---|---|---|---|"]
    for r in nums["lyapunov"]["rows"]:
        L.append(f"| {r['speed_m_s']:.3g} | {', '.join(_fmt(v) for v in r['exponents'])} | "
                 f"{_fmt(r['spread'][0])} | {', '.join(_fmt(v) for v in r['linear_real_parts'])} |")
    L += ["", "## Stability indicator sigma [1/s] against speed", "",
          "| speed [m/s] | " + " | ".join(f"Delta = {d:g}" for d in si["deltas"])
          + " | max dV/dt [W] | energy injected [J] | dV/dt > 0 [% of samples] |",
          "|---" * (len(si["deltas"]) + 4) + "|"]
    j0 = list(si["deltas"]).index(0.0) if 0.0 in list(si["deltas"]) else 0
    for j, v in enumerate(si["speeds"]):
        L.append(f"| {v:g} | " + " | ".join(_fmt(si["sigma"][i][j], 4) for i in range(len(si["deltas"])))
                 + f" | {_fmt(si['vdot_max'][j0][j])} | {_fmt(si['energy_injected_J'][j0][j])}"
                 + f" | {_fmt(100 * si['vdot_positive_fraction'][j0][j])} |")
    L += ["", "## Figures", ""]
    for f in files:
        L.append(f"- `{f}`")
    total = sum(timings.values())
    L += ["", "## Run", "", f"Settings: {settings.name}. Wall time {total:.1f} s (each stage includes drawing its "
          "figures): " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()) + ".", ""]
    return "\n".join(L)


def _numbers_for_json(resp, ind, lyap, lin, lor, trends, roads, sweep, controller) -> dict:
    si = ind["result"]
    return {
        "controller": controller,
        "roads": {k: {kk: vv for kk, vv in d.items() if kk not in ("s", "h")} for k, d in roads["classes"].items()},
        "responses": [{k: v for k, v in d.items() if not k.startswith("_")} for d in resp["per_speed"]],
        "classes_30kmh": resp["classes_30kmh"], "y_mode_hz": resp["y_mode_hz"], "y_mode_zeta": resp["y_mode_zeta"],
        "y_mode_time_constant_s": resp["y_mode_time_constant_s"],
        "indicator": {"speeds": si.speeds, "deltas": si.deltas, "theta0_deg": si.theta0_deg, "sigma": si.sigma,
                      "mean_rate": si.mean_rate, "crossings": [c.tolist() for c in si.crossings],
                      "fell": si.fell, "vdot_max": si.vdot_max, "vdot_positive_fraction": si.vdot_positive_fraction,
                      "energy_injected_J": si.energy_injected,
                      "max_abs_dy_m": si.max_abs_dy, "definition": si.definition, "duration_s": si.duration,
                      "t_start_s": si.t_start, "road": si.road, "controller": si.controller},
        "lyapunov": {"road": lyap["road"],
                     "rows": [{"speed_m_s": r.speed, "exponents": r.exponents, "spread": r.spread,
                               "linear_real_parts": r.linear_real_parts, "dt_s": r.spectrum.dt,
                               "t_average_s": r.spectrum.t_average, "t_align_s": r.spectrum.t_align}
                              for r in lyap["results"]]},
        "linear": {k: v for k, v in lin.items() if k != "eigenvalues"},
        "linear_eigenvalues": [[float(z.real), float(z.imag)] for z in np.asarray(lin["eigenvalues"], complex)],
        "lorenz84_exponents": lor["l84_exponents"],
        "lorenz84_range": {"x": [lor["l84"][0].min(), lor["l84"][0].max()],
                           "y": [lor["l84"][1].min(), lor["l84"][1].max()],
                           "z": [lor["l84"][2].min(), lor["l84"][2].max()]},
        "lorenz63_range": {"x": [lor["l63"][0].min(), lor["l63"][0].max()],
                           "y": [lor["l63"][1].min(), lor["l63"][1].max()],
                           "z": [lor["l63"][2].min(), lor["l63"][2].max()]},
        "fig10_trends": trends,
        "speed_sweep": {"speeds": sweep.speeds, "max_abs_theta": sweep.max_abs["theta"],
                        "max_abs_y": sweep.max_abs["y"], "n_peaks_y": [p.size for p in sweep.peaks["y"]],
                        "road": sweep.road, "t_transient_s": sweep.t_transient, "duration_s": sweep.duration},
    }


def run(problem, out, *, settings: Settings = FULL, seed: int = 0, progress: bool = True,
        controller=None, parallel: bool = True) -> dict:
    """Compute everything, write the figures, REPORT.md and paper.json into ``out``; return the summary.

    Parameters
    ----------
    problem : Problem
    out : pathlib.Path
        Output folder (created).
    settings : Settings
        :data:`FULL` or :data:`QUICK`.
    seed : int
        Road realisation seed.
    progress : bool
        Show a progress bar on a terminal.
    controller : callable, optional
        ``(problem, speed) -> Controller``; default the LQR (``stability_indicator.default_controller_factory``).

    Returns
    -------
    dict
        ``claims`` (rows with verdicts), ``counts``, ``files``, ``timings`` [s] and ``numbers``.
    """
    from pathlib import Path

    from .analysis.stability_indicator import default_controller_factory
    from .results import write_json_atomic, write_text_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    factory = default_controller_factory() if controller is None else controller
    stages = _Stages(["roads", "responses", "indicator", "lyapunov", "lorenz", "speed sweep", "report"],
                     progress)
    files = []
    try:
        stages.start("roads")
        roads = _roads(problem, settings, seed)
        lin = _linear_numbers(problem)
        files.append(_fig3(roads, out))
        stages.start("responses")
        road_h = _class_h_road(problem, settings, seed)
        runs = _main_runs(problem, settings, road_h, factory)
        resp = _response_numbers(problem, runs, settings)
        resp["kde_window"] = settings.kde_window
        files.append(_fig4(runs, out))
        files.append(_fig5(runs, resp, out))
        files.append(_fig6(runs, resp, out))
        files.append(_fig7(runs, resp, out, settings))
        stages.start("indicator")
        ind = _indicator(problem, settings, road_h, factory)
        stages.start("lyapunov")
        lyap = _lyapunov_segway(problem, settings, factory)
        files.append(_fig8(ind, lyap, runs, problem, out))
        stages.start("lorenz")
        lor = _lorenz(settings)
        trends = _fig10_trends(lor["sweeps"])
        files.append(_fig9(lor, out))
        files.append(_fig10(lor, out))
        stages.start("speed sweep")
        sweep = _speed_sweep(problem, settings, factory)
        files.append(_fig10b(sweep, out))
        files = [f for item in files for f in (item if isinstance(item, list) else [item])]
        stages.start("report")
        rows = _claims(problem, roads, resp, runs, ind, lyap, lin, lor, trends, sweep)
        nums = _numbers_for_json(resp, ind, lyap, lin, lor, trends, roads, sweep, runs["controller"])
        names = [Path(f).name for f in files]
        counts = {"reproduced": sum(r["verdict"] == "reproduced" for r in rows),
                  "differs": sum(r["verdict"] == "differs" for r in rows)}
        timings = dict(stages.wall)
        timings["report"] = 0.0
        text = _markdown(problem, settings, rows, nums, timings, names)
        write_text_atomic(out / "REPORT.md", text)
        stages.close()
        timings = dict(stages.wall)
        summary = {"problem": problem.name, "settings": asdict(settings), "seed": seed, "counts": counts,
                   "claims": rows, "files": names + ["REPORT.md", "paper.json"], "timings_s": timings,
                   "numbers": nums}
        write_json_atomic(out / "paper.json", _clean(summary))
    finally:
        stages.close()
    return summary


# ----------------------------------------------------------------------------------------------------------------
# command line

def main(argv=None) -> int:
    """``python -m segway_ocp.paper [--problem paper] [--out results/paper] [--quick]``."""
    import json

    from .cli import common as cli
    from .problem import ProblemError, load_problem

    parser = cli.ArgParser(prog="python -m segway_ocp.paper",
                           description="Regenerate the seed paper's Figs. 3-10 from segway_ocp's model and write "
                                       "REPORT.md, a table of the seed's claims with verdicts.")
    parser.add_argument("--problem", default="paper", help="problem name under problems/ or a TOML path "
                        "(default paper: the seed's vehicle and road table)")
    parser.add_argument("--out", default=None, help="output folder (default results/paper)")
    parser.add_argument("--quick", action="store_true", help="short runs and coarse sweeps (a few seconds)")
    parser.add_argument("--seed", type=int, default=0, help="road realisation seed, an integer >= 0 (default 0)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON summary on the last line of standard output (no progress bar)")
    args = cli.parse(parser, argv)
    if args is None:
        return 2
    try:
        try:
            problem = load_problem(args.problem)
        except ProblemError as exc:
            raise cli.UsageError(f"--problem: {exc}") from None
        if args.seed < 0:
            raise cli.UsageError(f"--seed {args.seed} is not allowed; expected an integer >= 0")
    except cli.UsageError as exc:
        return cli.fail(parser, exc)
    out = cli.out_dir(args, "paper")
    t0 = time.perf_counter()
    summary = run(problem, out, settings=QUICK if args.quick else FULL, seed=args.seed, progress=not args.json)
    wall = time.perf_counter() - t0
    rec = {"problem": problem.name, "quick": bool(args.quick), "seed": args.seed, "counts": summary["counts"],
           "files": [str(out / f) for f in summary["files"]], "wall_s": wall}
    if args.json:
        print(json.dumps(rec))
    else:
        cli.print_table([("claims reproduced", summary["counts"]["reproduced"]),
                         ("claims that differ", summary["counts"]["differs"]),
                         ("report", str(out / "REPORT.md")), ("wall [s]", wall)],
                        title=f"paper: {problem.name} ({'quick' if args.quick else 'full'})")
    return 0


if __name__ == "__main__":
    # run the package's module, not a second copy of it under the name __main__
    from segway_ocp.paper import main as _main

    sys.exit(_main())
