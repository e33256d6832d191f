"""The seed's claims as a table of small checks, each judging its own numbers.

A :class:`Check` reads the few numbers its verdict rests on from the report's numbers (``facts``, a plain dict
of floats, lists and strings), and decides on those alone (``agrees``), against the seed's published values in
:data:`seed.SEED`. Its text (``ours``, ``why``) is written from the same facts. So a verdict can be checked by
feeding ``agrees`` facts that agree and facts that differ, and every number in the report's table is the one the
verdict used. ``CHECKS`` holds them in the seed's order; :func:`evaluate` turns them into the report's rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from .compute import spearman
from .seed import SEED

__all__ = ["Check", "CHECKS", "evaluate", "fmt"]

Facts = Mapping


@dataclass(frozen=True)
class Check:
    """One claim of the seed and how it is judged.

    Attributes
    ----------
    where, claim, seed : str
        Where the seed makes the claim, the claim, and the seed's number or statement.
    facts : callable
        ``facts(numbers) -> dict``: the numbers the verdict rests on, read from the report's numbers.
    agrees : callable
        ``agrees(facts) -> bool``: the verdict rule, on the facts alone (True: reproduced).
    ours, why : callable
        ``(facts) -> str``: what segway_ocp finds, and why it agrees or differs.
    """

    where: str
    claim: str
    seed: str
    facts: Callable[[Mapping], dict]
    agrees: Callable[[Facts], bool]
    ours: Callable[[Facts], str]
    why: Callable[[Facts], str]

    def verdict(self, facts: Facts) -> str:
        """``"reproduced"`` if the facts agree with the seed, else ``"differs"``."""
        return "reproduced" if bool(self.agrees(facts)) else "differs"

    def evaluate(self, numbers: Mapping) -> dict:
        """The report's row: where, claim, seed, ours, verdict, why, and the facts used."""
        f = self.facts(numbers)
        return {"where": self.where, "claim": self.claim, "seed": self.seed, "ours": self.ours(f),
                "verdict": self.verdict(f), "why": self.why(f), "facts": f}


def evaluate(numbers: Mapping) -> list[dict]:
    """Every check of :data:`CHECKS` on the report's numbers, in order."""
    return [c.evaluate(numbers) for c in CHECKS]


def fmt(v, digits: int = 3) -> str:
    """A number for the report: ``n/a`` for None or non-finite, 3 significant digits, exponent when extreme."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    v = float(v)
    if not math.isfinite(v):
        return "n/a"
    if v == 0.0:
        return "0"
    if 1e-3 <= abs(v) < 1e4:
        return f"{v:.{digits}g}"
    return f"{v:.{digits - 1}e}"


def _list(values) -> str:
    return ", ".join(fmt(v) for v in values)


def _per(n: Mapping) -> dict:
    """The per-speed response numbers keyed by speed in whole km/h."""
    return {round(d["speed_kmh"]): d for d in n["responses"]}


def _series(n: Mapping, key: str) -> list:
    per = _per(n)
    return [per[k][key] for k in sorted(per)]


def _kmh(n: Mapping) -> list:
    return sorted(_per(n))


def _speed(v) -> str:
    """A speed [m/s] for the report, or "none" when the model has none."""
    return "none" if v is None else f"{fmt(v)} m/s"


def _within(x, target, lo: float, hi: float) -> bool:
    """lo * target <= x <= hi * target (False for a non-finite x)."""
    return x is not None and math.isfinite(float(x)) and lo * target <= float(x) <= hi * target


CHECKS: list[Check] = []


def _add(*args) -> None:
    CHECKS.append(Check(*args))


# ----------------------------------------------------------------------------------------------------------------
# Fig. 3: road elevations and classes

def _fig3(label: str, text: str, lo: float, hi: float) -> None:
    target = SEED["fig3_elevation_m"][label]

    def facts(n):
        d = n["roads"][label]
        return {"max_abs_m": d["max_abs_100m_m"], "range_m": list(d["max_abs_100m_range_m"]),
                "n_seeds": n["road_seeds"], "seed": n["seed"], "band_rms_m": d["band_rms_m"],
                "gd0_m3": d["Gd_n0_m3"], "length_m": n["road_length_m"]}

    _add("Fig. 3", f"class {label} elevation", text, facts,
         lambda f: _within(f["max_abs_m"], target, lo, hi),
         lambda f: f"max abs yr over {f['length_m']:g} m: {fmt(f['max_abs_m'])} m (seed {f['seed']}; "
                   f"{fmt(f['range_m'][0])}-{fmt(f['range_m'][1])} m over {f['n_seeds']} seeds); band RMS "
                   f"{fmt(f['band_rms_m'])} m",
         lambda f: f"Gd(n0) = {f['gd0_m3'] * 1e6:g}e-6 m^3 as the seed states; the amplitude of a "
                   f"{f['length_m']:g} m stretch depends on the realisation (long wavelengths dominate for w = 2).")


_fig3("A", "within the order of 1e-3 m", 1.0, 10.0)
_fig3("D", "amplitudes approaching about 0.04 m", 0.5, 1.5)
_fig3("H", "up to 0.20 m", 0.5, 1.5)
_add("Fig. 3 / Section 6", "road classes are ISO 8608 A, D and H", "A 16, D 256, H 4096 (x 1e-6 m^3)",
     lambda n: {"iso": {k: d["iso_class"] for k, d in n["roads"].items()}},
     lambda f: all(iso == label for label, iso in f["iso"].items()),
     lambda f: "ISO 8608 classes of these values: " + ", ".join(f["iso"][k] for k in sorted(f["iso"])),
     lambda f: "ISO 8608 geometric means are A 16, B 64, C 256, D 1024, E 4096 (x 1e-6 m^3): the seed's D and H are "
               "the standard's C and E (SPEC section 3). The `paper` problem keeps the seed's table.")

# ----------------------------------------------------------------------------------------------------------------
# Fig. 4: time responses

_add("Fig. 4a", "initial transient of y", "about 3e-3 m",
     lambda n: {"dy_early_m": _series(n, "tilt_dy_max_early_m"), "speeds_kmh": _kmh(n), "theta0_deg": n["theta0_deg"]},
     lambda f: _within(float(np.median(f["dy_early_m"])), SEED["fig4_y_transient_m"], 0.5, 2.0),
     lambda f: f"y excited by the {f['theta0_deg']:g} deg tilt recovery: {fmt(min(f['dy_early_m']))}-"
               f"{fmt(max(f['dy_early_m']))} m ({f['speeds_kmh'][0]:g}-{f['speeds_kmh'][-1]:g} km/h)",
     lambda f: "the body's recovery from the tilt loads the tyre through the centripetal terms m L thetadot^2 (it "
               "scales with theta0^2); the seed does not state its initial condition, so the agreement holds for "
               f"the {f['theta0_deg']:g} deg start used here.")


def _decay_facts(n):
    per = _per(n)
    kept = [per[k]["tilt_dy_max_last10s_m"] / per[k]["tilt_dy_max_early_m"] for k in sorted(per)]
    return {"y_mode_hz": n["y_mode_hz"], "zeta": n["y_mode_zeta"], "time_constant_s": n["y_mode_time_constant_s"],
            "kept": kept, "duration_s": n["duration_s"], "k": n["problem"]["k"], "c": n["problem"]["c"]}


_add("Fig. 4a", "the transient decays within about the first second", "about 1 s", _decay_facts,
     lambda f: f["time_constant_s"] < 2.0 * SEED["fig4_y_decay_s"],
     lambda f: f"vertical mode {fmt(f['y_mode_hz'])} Hz, damping ratio {fmt(100 * f['zeta'])} %, decay time "
               f"constant {fmt(f['time_constant_s'])} s (linearisation); after {f['duration_s']:g} s the tilt's y "
               f"part keeps {fmt(100 * min(f['kept']))}-{fmt(100 * max(f['kept']))} % of its amplitude",
     lambda f: f"k = {f['k']:g} N/m and c = {f['c']:g} N s/m put the tyre mode at {fmt(f['y_mode_hz'])} Hz with "
               f"{fmt(100 * f['zeta'])} % damping (SPEC section 7 for the seed's numbers): its transients decay "
               f"with the time constant 2(m + mw)/c = {fmt(f['time_constant_s'])} s. The pitch transient is the "
               "controller's (next rows).")
_add("Fig. 4a", "steady y oscillation", "magnitudes below the order of 1e-3 m",
     lambda n: {"y_rms_steady_m": _series(n, "y_rms_steady_m"), "speeds_kmh": _kmh(n),
                "static_deflection_m": n["problem"]["static_deflection_m"], "y_mode_hz": n["y_mode_hz"]},
     lambda f: max(f["y_rms_steady_m"]) < 3.0 * SEED["fig4_y_steady_m"],
     lambda f: f"RMS of y after 10 s on class H: {_list(f['y_rms_steady_m'])} m at "
               f"{', '.join(f'{k:g}' for k in f['speeds_kmh'])} km/h",
     lambda f: f"the static tyre deflection (m + mw) g / k = {fmt(f['static_deflection_m'])} m and the "
               f"{fmt(f['y_mode_hz'])} Hz tyre mode let y follow the road's long wavelengths (centimetres to "
               "decimetres on class H); it is not a millimetre vibration.")
_add("Fig. 4a", "higher speeds give somewhat larger y amplitudes", "increasing with speed",
     lambda n: {"spearman": spearman(_kmh(n), _series(n, "y_rms_steady_m")),
                "excited_up_to_m_s": n["y_mode_hz"] / n["problem"]["n_min"]},
     lambda f: f["spearman"] > 0.5,
     lambda f: f"Spearman rank correlation of y RMS with speed: {fmt(f['spearman'])}",
     lambda f: "the road band n_min..n_max excites the vertical mode only up to f_y / n_min = "
               f"{fmt(f['excited_up_to_m_s'])} m/s; above that the response falls with speed.")
_add("Fig. 4b", "the early pitch transient is nearly identical across speeds", "nearly identical",
     lambda n: {"max_rel_diff": max(_series(n, "theta_early_diff_rel")), "A_diff": n["linear"]["A_diff_0_40"],
                "slowest_kmh": _kmh(n)[0]},
     lambda f: f["max_rel_diff"] < 0.05,
     lambda f: f"max |theta_v - theta_{f['slowest_kmh']:g} km/h| over the first 3 s: {fmt(100 * f['max_rel_diff'])} % "
               "of theta0",
     lambda f: f"A and B of the linearisation do not depend on the speed (max |A(0) - A(40 m/s)| = {fmt(f['A_diff'])});"
               " only the road input does.")
_add("Fig. 4", "the pitch transient decays in about a second", "about 1 s",
     lambda n: {"settling_s": _series(n, "theta_settling_s"), "controller": n["controller"]},
     lambda f: max(f["settling_s"]) < 2.0 * SEED["fig4_theta_decay_s"],
     lambda f: f"theta within 5 % of theta0 after {fmt(min(f['settling_s']))}-{fmt(max(f['settling_s']))} s "
               f"({f['controller']})",
     lambda f: "set by the controller's pitch poles (the seed names no controller).")
_add("Fig. 4b", "higher speeds sustain larger angular amplitudes", "sustained, growing with speed",
     lambda n: {"theta_max_steady_rad": _series(n, "theta_max_abs_steady_rad"), "speeds_kmh": _kmh(n),
                "road_force": n["problem"]["road_force"]},
     lambda f: max(f["theta_max_steady_rad"]) > 1e-3 and spearman(f["speeds_kmh"], f["theta_max_steady_rad"]) > 0.5,
     lambda f: f"max |theta| after 10 s: {_list(f['theta_max_steady_rad'])} rad (Spearman with speed "
               f"{fmt(spearman(f['speeds_kmh'], f['theta_max_steady_rad']))})",
     lambda f: "at theta = 0 the y-theta coupling -m L sin(theta) vanishes, so the road cannot excite pitch; the tilt "
               "decays and nothing sustains a pitch oscillation at any speed." if f["road_force"] == "vertical" else
               "with the gradient law the tyre force pushes the wheel back (-F_c yr'), which keeps a small forced "
               "pitch response; it is what the verdict compares.")

# ----------------------------------------------------------------------------------------------------------------
# Fig. 5: spectra

_Y_LO, _Y_HI = SEED["fig5_y_band_hz"]
_TH_LO, _TH_HI = SEED["fig5_theta_band_hz"]
_add("Fig. 5a", "resonant peaks of y between about 2 and 25 Hz", "2-25 Hz",
     lambda n: {"dominant_hz": _series(n, "fft_y_dominant_hz"), "y_mode_hz": n["y_mode_hz"]},
     lambda f: all(_Y_LO <= v <= _Y_HI for v in f["dominant_hz"]),
     lambda f: f"dominant y frequency {fmt(min(f['dominant_hz']))}-{fmt(max(f['dominant_hz']))} Hz (vertical mode "
               f"{fmt(f['y_mode_hz'])} Hz)",
     lambda f: f"the model's only vertical natural frequency is sqrt(k/(m + mw))/(2 pi) = {fmt(f['y_mode_hz'])} Hz; "
               "above it the response falls as 1/f^2; the spectrum's maximum sits at the mode or at the road's "
               "longest wavelengths.")


def _peak_facts(n):
    per = _per(n)
    fast = [k for k in (30, 40) if k in per]
    return {"speeds_kmh": fast, "hann_m": [per[k]["fft_y_2_25_peak_amp_m"] for k in fast],
            "plain_m": [per[k]["fft_y_2_25_peak_amp_plain_dft_m"] for k in fast],
            "overall_m": [per[k]["fft_y_dominant_amp_m"] for k in fast],
            "overall_hz": [per[k]["fft_y_dominant_hz"] for k in fast], "y_mode_hz": n["y_mode_hz"]}


_add("Fig. 5a", "largest y peaks at 30-40 km/h approach 11e-3 m", "11e-3 m in 2-25 Hz", _peak_facts,
     lambda f: _within(max(f["hann_m"]), SEED["fig5_y_peak_m"], 0.3, 3.0),
     lambda f: f"largest y amplitude in 2-25 Hz at {'/'.join(f'{k:g}' for k in f['speeds_kmh'])} km/h: "
               f"{' / '.join(fmt(v) for v in f['hann_m'])} m (Hann); the plain DFT reads "
               f"{' / '.join(fmt(v) for v in f['plain_m'])} m there, leakage of the overall peak "
               f"{' / '.join(fmt(v) for v in f['overall_m'])} m at {' / '.join(fmt(v) for v in f['overall_hz'])} Hz",
     lambda f: f"above the {fmt(f['y_mode_hz'])} Hz mode the tyre transmits only about k yr / (M (2 pi f)^2) of the "
               "road; a rectangular-window DFT of a record dominated by slow motion adds leakage (1/f side lobes) "
               "to 2-25 Hz, which the Hann window removes.")
_add("Fig. 5a inset", "more energy in 12-25 Hz at higher speeds", "increasing with speed",
     lambda n: {"rss_m": _series(n, "fft_y_12_25_rss_m"), "speeds_kmh": _kmh(n), "n_max": n["problem"]["n_max"]},
     lambda f: f["rss_m"][-1] > f["rss_m"][0],
     lambda f: f"RSS of the y spectrum over 12-25 Hz: {_list(f['rss_m'])} m at "
               f"{', '.join(f'{k:g}' for k in f['speeds_kmh'])} km/h",
     lambda f: f"the road band's upper edge n_max v moves up with speed ({f['n_max']:g} cycles/m x "
               f"{fmt(f['speeds_kmh'][-1] / 3.6)} m/s = {fmt(f['n_max'] * f['speeds_kmh'][-1] / 3.6)} Hz at "
               f"{f['speeds_kmh'][-1]:g} km/h): the trend holds, at amplitudes far below the seed's.")
_add("Fig. 5b", "dominant pitch frequencies 2-5 Hz", "2-5 Hz",
     lambda n: {"dominant_hz": _series(n, "fft_theta_dominant_hz"), "corner_hz": _series(n, "fft_theta_corner_hz"),
                "unstable_rate": n["linear"]["theta_unstable_rate"]},
     lambda f: all(_TH_LO <= v <= _TH_HI for v in f["dominant_hz"]),
     lambda f: f"no peak: the theta spectrum is largest at {fmt(min(f['dominant_hz']))}-{fmt(max(f['dominant_hz']))}"
               f" Hz (the lowest bin) and falls 3 dB by {fmt(min(f['corner_hz']))}-{fmt(max(f['corner_hz']))} Hz",
     lambda f: "theta is the decaying transient of the closed-loop pitch poles (well damped: a low-pass spectrum); "
               f"the open-loop pitch mode is unstable (|w| = {fmt(f['unstable_rate'])} 1/s), so there is no pitch "
               "natural frequency in 2-5 Hz either.")
_add("Fig. 5b", "pitch peaks 0.016 rad at low speed, almost 0.04 rad at 30-40 km/h", "0.016 -> 0.04 rad",
     lambda n: {"lowest_bin_rad": _series(n, "fft_theta_dominant_amp_rad"),
                "band_peak_rad": _series(n, "fft_theta_2_5_peak_amp_rad"), "speeds_kmh": _kmh(n)},
     lambda f: f["lowest_bin_rad"][-1] > 1.5 * f["lowest_bin_rad"][0]
     and _within(f["lowest_bin_rad"][0], SEED["fig5_theta_peak_low_rad"], 1 / 3, 3.0),
     lambda f: f"theta amplitude at the lowest bin {_list(f['lowest_bin_rad'])} rad, largest in 2-5 Hz "
               f"{_list(f['band_peak_rad'])} rad at {', '.join(f'{k:g}' for k in f['speeds_kmh'])} km/h",
     lambda f: "the same transient at every speed (speed does not enter the pitch dynamics at upright); the DFT "
               "amplitude of a transient scales with 1/(record length), so its absolute value is arbitrary.")

# ----------------------------------------------------------------------------------------------------------------
# Figs. 6-7: densities

_add("Fig. 6", "the density of y spreads out as speed rises (10 -> 40 km/h)", "wider at higher speed",
     lambda n: {"std_m": _series(n, "y_std_m"), "spearman": spearman(_kmh(n), _series(n, "y_std_m"))},
     lambda f: f["spearman"] > 0.5,
     lambda f: f"standard deviation of y: {_list(f['std_m'])} m (Spearman with speed {fmt(f['spearman'])})",
     lambda f: "follows the y amplitude (row 'higher speeds give larger y'): largest near the vertical-mode "
               "excitation, smaller at 30-40 km/h.")
_add("Fig. 7a", "maximum density about 900 at 10 km/h", "about 900",
     lambda n: {"waterfall_per_m": _per(n)[10]["waterfall_max_density_per_m"],
                "whole_run_per_m": _per(n)[10]["kde_peak_density_per_m"], "window_s": n["kde_window_s"]},
     lambda f: _within(f["waterfall_per_m"], SEED["fig7_density_10kmh"], 0.7, 1.3),
     lambda f: f"max density {fmt(f['waterfall_per_m'])} 1/m in {f['window_s']:g} s windows, "
               f"{fmt(f['whole_run_per_m'])} 1/m over the run",
     lambda f: "a density of 900 per metre means a spread of about 0.4 mm; y here moves centimetres to decimetres "
               "with the road, so densities are of order 1-100 per metre (the value also depends on the window, "
               "which the seed does not give).")
_add("Fig. 7b-c", "maxima under 900 at 20 km/h and about 820 at 30 km/h", "< 900, about 820",
     lambda n: {"at_20_per_m": _per(n)[20]["waterfall_max_density_per_m"],
                "at_30_per_m": _per(n)[30]["waterfall_max_density_per_m"]},
     lambda f: f["at_20_per_m"] < SEED["fig7_density_20kmh_max"]
     and _within(f["at_30_per_m"], SEED["fig7_density_30kmh"], 0.7, 1.3),
     lambda f: f"{fmt(f['at_20_per_m'])} and {fmt(f['at_30_per_m'])} 1/m",
     lambda f: "as above.")

# ----------------------------------------------------------------------------------------------------------------
# Fig. 8: stability against speed

_SADDLE, _CRITICAL = SEED["saddle_node_m_s"], SEED["critical_m_s"]


def _j0(si) -> int:
    """Index of the perturbation Delta = 0 (else the first)."""
    d = np.asarray(si["deltas"], float)
    return int(np.flatnonzero(d == 0.0)[0]) if np.any(d == 0.0) else 0


def _crossings(n) -> list:
    return sorted(float(v) for c in n["indicator"]["crossings"] for v in c)


def _largest(n) -> float:
    return max(float(r["exponents"][0]) for r in n["lyapunov"]["rows"])


def _nearest(values, target: float, rel: float):
    """The value nearest ``target`` if it lies within ``rel * target``, else None."""
    good = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not good:
        return None
    best = min(good, key=lambda v: abs(v - target))
    return best if abs(best - target) <= rel * target else None


def _critical_facts(n):
    rows = {round(float(r["speed_m_s"]), 3): r for r in n["lyapunov"]["rows"]}
    rc = rows.get(round(_CRITICAL, 3))
    si, lin = n["indicator"], n["linear"]
    at = float(rc["exponents"][0]) if rc else math.nan
    # speeds the model marks as critical: sign changes of sigma, the seed's Eq. 24 for the model's modes, and the
    # probed speed itself if the closed loop's largest exponent is positive there
    marked = _crossings(n) + [lin["v_cri_y_m_s"], lin["v_cri_theta_m_s"]] + ([_CRITICAL] if at > 0 else [])
    return {"crossings": _crossings(n), "speed_range": [float(si["speeds"][0]), float(si["speeds"][-1])],
            "largest": _largest(n), "at_critical": at, "spread_at_critical": float(rc["spread"][0]) if rc else math.nan,
            "sqrt_k_Iw_2pi_hz": lin["sqrt_k_Iw_2pi_hz"], "v_cri_y_m_s": lin["v_cri_y_m_s"],
            "v_cri_theta_m_s": lin["v_cri_theta_m_s"], "critical": _nearest(marked, _CRITICAL, 0.02)}


def _sigma_facts(n):
    si = n["indicator"]
    s0 = np.asarray(si["sigma"], float)[_j0(si)]
    speeds = np.asarray(si["speeds"], float)
    p = n["problem"]
    return {"sigma": s0.tolist(), "speeds": speeds.tolist(), "v_min": float(speeds[int(np.nanargmin(s0))]),
            "tyre_rate": p["c"] / (2 * (p["m"] + p["mw"]))}


_add("Fig. 8a", "the indicator falls from 0 to about 18.5 m/s and rises after", "minimum near 18.5 m/s", _sigma_facts,
     lambda f: abs(f["v_min"] - _SADDLE) < 5.0
     and np.nanmax(f["sigma"]) - np.nanmin(f["sigma"]) > 0.1 * abs(np.nanmean(f["sigma"])),
     lambda f: f"sigma (Delta = 0) from {fmt(np.nanmin(f['sigma']))} to {fmt(np.nanmax(f['sigma']))} 1/s over "
               f"{fmt(f['speeds'][0])}-{fmt(f['speeds'][-1])} m/s, lowest at {fmt(f['v_min'])} m/s",
     lambda f: "sigma is the slowest decay rate the perturbation excites; the tyre mode's is c/(2(m + mw)) = "
               f"{fmt(f['tyre_rate'])} 1/s. It does not depend on the speed because the upright linearisation "
               "does not (next row).")
_add("Fig. 8a", "saddle-node bifurcation at about 18.5 m/s (curves converge, stable -> unstable)", "18.5 m/s",
     lambda n: {"crossings": _crossings(n), "A_diff": n["linear"]["A_diff_0_40"],
                "saddle_node": _nearest(_crossings(n), _SADDLE, 0.1)},
     lambda f: f["saddle_node"] is not None,
     lambda f: "sign changes of sigma: " + ("none" if not f["crossings"] else _list(f["crossings"]) + " m/s")
               + f"; A, B independent of v (max diff {fmt(f['A_diff'])})",
     lambda f: "the upright equilibrium's linearisation does not depend on the speed (the road is an input), so no "
               "eigenvalue can cross zero as the speed changes: there is no saddle-node in speed in this model."
               if f["saddle_node"] is None else f"sigma changes sign at {fmt(f['saddle_node'])} m/s.")


def _energy_facts(n):
    si, p = n["indicator"], n["problem"]
    j = _j0(si)
    speeds = np.asarray(si["speeds"], float)
    pos = np.asarray(si["vdot_positive_fraction"], float)[j]
    return {"vdot_max_W": np.asarray(si["vdot_max"], float)[j].tolist(),
            "energy_J": np.asarray(si["energy_injected_J"], float)[j].tolist(),
            "positive_moving": pos[speeds > 0].tolist(), "slowest_m_s": float(speeds[0]),
            "lift_J": p["m"] * p["g"] * p["L"] * (1 - math.cos(math.radians(n["theta0_deg"])))}


_add("Fig. 8b / Eqs. 40-41", "V = T + U stays below a threshold (dV/dt <= 0) below 19.165 m/s",
     "dV/dt <= 0 for all t when stable", _energy_facts,
     lambda f: np.nanmax(f["vdot_max_W"]) <= 0.0,
     lambda f: f"in runs that are stable (sigma < 0, largest exponent < 0): max dV/dt {fmt(np.nanmin(f['vdot_max_W']))}"
               f"-{fmt(np.nanmax(f['vdot_max_W']))} W, energy injected {fmt(np.nanmin(f['energy_J']))}-"
               f"{fmt(np.nanmax(f['energy_J']))} J, dV/dt > 0 in {fmt(100 * np.nanmin(f['positive_moving']))}-"
               f"{fmt(100 * np.nanmax(f['positive_moving']))} % of the samples when moving; at every speed, at rest "
               "included",
     lambda f: "U = m g (y + L cos theta) is maximal at upright, so T + U has a saddle there and is no Lyapunov "
               "function of the inverted pendulum: the controller must inject energy to lift the body (at "
               f"{fmt(f['slowest_m_s'])} m/s {fmt(f['energy_J'][0])} J against m g L (1 - cos theta0) = "
               f"{fmt(f['lift_J'])} J) and, when moving, exchanges forward kinetic energy through tau_w xdot / r.")
_add("Fig. 8b", "critical velocity 19.165 m/s", "19.165 m/s", _critical_facts,
     lambda f: f["critical"] is not None,
     lambda f: f"sign changes of sigma in {fmt(f['speed_range'][0])}-{fmt(f['speed_range'][1])} m/s: "
               + ("none" if not f["crossings"] else _list(f["crossings"]) + " m/s")
               + f"; largest closed-loop Lyapunov exponent {fmt(f['largest'])} 1/s at most (at {_CRITICAL:g} m/s: "
               f"{fmt(f['at_critical'])} +- {fmt(f['spread_at_critical'])}); sqrt(k/Iw)/(2 pi) = "
               f"{fmt(f['sqrt_k_Iw_2pi_hz'], 5)} Hz; Eq. 24 gives {fmt(f['v_cri_y_m_s'])} m/s (y mode) and "
               f"{fmt(f['v_cri_theta_m_s'])} m/s (pitch)",
     lambda f: "19.165 is sqrt(k/Iw)/(2 pi) with the seed's numbers, a frequency in Hz (SPEC section 7); the seed's "
               "own Eq. 24 gives other speeds, and the model's closed loop has no critical speed."
               if f["critical"] is None else f"the model marks {fmt(f['critical'], 5)} m/s as critical.")
_add("Fig. 8", "19.165 m/s aligns precisely with the 18.5 m/s saddle-node", "the same threshold",
     lambda n: {"seed_gap": abs(_CRITICAL - _SADDLE) / _SADDLE,
                "saddle_node": _nearest(_crossings(n), _SADDLE, 0.1), "critical": _critical_facts(n)["critical"]},
     lambda f: f["saddle_node"] is not None and f["critical"] is not None
     and abs(f["saddle_node"] - f["critical"]) <= 0.01 * f["critical"],
     lambda f: f"the seed's 18.5 and 19.165 differ by {fmt(100 * f['seed_gap'], 2)} %; in the model: saddle-node "
               f"{_speed(f['saddle_node'])}, critical speed {_speed(f['critical'])}",
     lambda f: "two different numbers from two unstated computations; the model has neither."
               if f["saddle_node"] is None and f["critical"] is None else
               "the model's thresholds, where they exist, are compared within 1 %.")

# ----------------------------------------------------------------------------------------------------------------
# Fig. 9 and Table 1

_add("Fig. 9a", "y of the Lorenz-like system ranges from about -20 to 30", "-20 to 30",
     lambda n: {"l84_y": list(n["lorenz84_range"]["y"]), "l63_y": list(n["lorenz63_range"]["y"])},
     lambda f: f["l84_y"][0] < 0.5 * SEED["fig9_y_range"][0] and f["l84_y"][1] > 0.5 * SEED["fig9_y_range"][1],
     lambda f: f"Lorenz-84 (classical) y: {fmt(f['l84_y'][0])} to {fmt(f['l84_y'][1])}; Lorenz-63 y: "
               f"{fmt(f['l63_y'][0])} to {fmt(f['l63_y'][1])}",
     lambda f: "the seed names Lorenz-84 (a, b, F, G), whose attractor lives within a few units; the ranges fit "
               "Lorenz-63 (SPEC section 7).")
_add("Fig. 9b", "theta ranges from about 8 to 50", "8 to 50",
     lambda n: {"l84_z": list(n["lorenz84_range"]["z"]), "l63_z": list(n["lorenz63_range"]["z"])},
     lambda f: f["l84_z"][0] > 0.5 * SEED["fig9_theta_range"][0] and f["l84_z"][1] > 0.8 * SEED["fig9_theta_range"][1],
     lambda f: f"Lorenz-84 z: {fmt(f['l84_z'][0])} to {fmt(f['l84_z'][1])}; Lorenz-63 z: {fmt(f['l63_z'][0])} to "
               f"{fmt(f['l63_z'][1])}",
     lambda f: "as above: Lorenz-63's z range.")
_add("Fig. 9c-d", "two-lobed attractor: deterministic chaos of the Segway", "chaotic",
     lambda n: {"l84_lambda1": float(n["lorenz84_exponents"][0]), "largest": _largest(n)},
     lambda f: f["largest"] > 0.01,
     lambda f: f"Lorenz-84 is chaotic (lambda1 = {fmt(f['l84_lambda1'])}); the Segway's closed loop on a periodic road "
               f"has largest exponent {fmt(f['largest'])} 1/s",
     lambda f: "the seed derives no reduction of its equations to Lorenz-84; the vehicle model itself, closed loop, "
               "has an attracting periodic orbit (no positive exponent). The two-lobed shape is Lorenz-63's."
               if f["largest"] <= 0.01 else "the closed loop has a positive exponent: see Fig. 8d.")


def _in_fig10_ranges(t: Mapping) -> bool:
    (alo, ahi), (blo, bhi) = SEED["fig10_ranges"]["a"], SEED["fig10_ranges"]["b"]
    return alo <= t["a"] <= ahi and blo <= t["b"] <= bhi


_add("Table 1 / Fig. 10", "a, b, F, G from the vehicle's parameters lie in the swept ranges", "a 8-40, b 0.5-3",
     lambda n: {r: {"a": t["a"], "b": t["b"]} for r, t in n["table1"].items()},
     lambda f: any(_in_fig10_ranges(t) for t in f.values()),
     lambda f: f"Table 1 read dimensionless: a = {fmt(f['dimensionless']['a'])}, b = {fmt(f['dimensionless']['b'])}; "
               f"literal: a = {fmt(f['literal']['a'])}, b = {fmt(f['literal']['b'])}",
     lambda f: "the garbled formulas give values far outside the ranges under either reading "
               "(analysis.lorenz84.table1_parameters): Fig. 10 cannot be a sweep around the seed's vehicle.")

# ----------------------------------------------------------------------------------------------------------------
# Fig. 10: Lorenz-84 sweeps (others classical)

_add("Fig. 10a", "a in 8-40: regions of stability and instability, sudden transitions, several bifurcations",
     "several bifurcation points", lambda n: dict(n["fig10_trends"]["a"]),
     lambda f: f["period_changes"] >= 3 and f["jumps"] >= 2,
     lambda f: f"{f['period_changes']} changes of the number of distinct peaks, {f['jumps']} jumps > 10 % of the "
               f"range; Spearman(a, max peak) = {fmt(f['spearman_max'])}; chaotic share "
               f"{fmt(100 * f['chaotic_fraction'])} %",
     lambda f: "with F = 8, b = 4, G = 1 a large a damps x onto F: a smooth, nearly periodic branch growing with a.")
_add("Fig. 10b", "b in 0.5-3: max peak decreases gradually; dense banding (chaos, coexisting attractors)",
     "decreasing, banded", lambda n: dict(n["fig10_trends"]["b"]),
     lambda f: f["spearman_max"] < -0.3 and f["chaotic_fraction"] > 0.1,
     lambda f: f"Spearman(b, max peak) = {fmt(f['spearman_max'])}: the max peak rises to b = {fmt(f['argmax'])}, then "
               f"falls (Spearman above it {fmt(f['spearman_max_above_argmax'])}); chaotic share "
               f"{fmt(100 * f['chaotic_fraction'])} %; settled (fixed point) share "
               f"{fmt(100 * f['settled_fraction'])} %",
     lambda f: "the textbook Lorenz-84 has banded (chaotic) windows here, but its peaks decrease with b only above "
               "the maximum; below it the attractor is a fixed point or a small cycle whose peak grows with b.")
_add("Fig. 10c", "F in 1-1.5: mostly monotonic rise of Zpeak; scatter shrinks at higher F", "rising, less scatter",
     lambda n: dict(n["fig10_trends"]["F"]),
     lambda f: f["spearman_mean"] > 0.5,
     lambda f: f"Spearman(F, mean peak) = {fmt(f['spearman_mean'])}; mean peak-to-peak spread low/high half "
               f"{fmt(f['scatter_low'])} / {fmt(f['scatter_high'])}",
     lambda f: "Lorenz-84 here: a fixed point (its decaying transient gives the few peaks at low F), a Hopf "
               "bifurcation near F = 1.2, then a growing period-1 cycle; the rise holds, the scatter the seed "
               "describes is absent.")
_add("Fig. 10d", "G in -2.8-2.8: the amplitude declines steadily (a smooth trend) through a near-zero plateau at G = 0 "
     "to negative values", "smooth decrease through 0", lambda n: dict(n["fig10_trends"]["G"]),
     lambda f: f["spearman_mean"] < -0.5 and abs(f["mean_at_zero"]) < 0.25 * f["mean_abs_max"]
     and f["chaotic_fraction"] < 0.05,
     lambda f: f"Spearman(G, mean peak) = {fmt(f['spearman_mean'])}; mean peak {fmt(f['mean_at_zero'])} at G = 0 "
               f"(largest |mean peak| {fmt(f['mean_abs_max'])}); < 0 for {fmt(100 * f['mean_negative_fraction'])} % "
               f"of G > 0.2, > 0 for {fmt(100 * f['mean_positive_fraction_below'])} % of G < -0.2; chaotic share "
               f"{fmt(100 * f['chaotic_fraction'])} %",
     lambda f: "Lorenz-84 is symmetric under (y, z, G) -> (-y, -z, -G), so z tends to change sign with G, but not "
               "smoothly: chaotic bands near |G| = 1 and z well above 0 at G = 0.")

# ----------------------------------------------------------------------------------------------------------------
# abstract and conclusions


def _roughness_facts(n):
    cls, gd0 = n["classes_30kmh"], SEED["road_gd0_m3"]
    y = {k: cls[k]["y_rms_steady_m"] for k in ("A", "D", "H")}
    return {"y_rms_m": y, "ratio_H_A": y["H"] / y["A"], "sqrt_gd_ratio": math.sqrt(gd0["H"] / gd0["A"])}


_add("Conclusions", "rougher terrain increases the response", "rougher -> larger", _roughness_facts,
     lambda f: f["y_rms_m"]["H"] > f["y_rms_m"]["D"] > f["y_rms_m"]["A"],
     lambda f: f"y RMS at 30 km/h: A {fmt(f['y_rms_m']['A'])}, D {fmt(f['y_rms_m']['D'])}, "
               f"H {fmt(f['y_rms_m']['H'])} m "
               f"(H/A = {fmt(f['ratio_H_A'])}, sqrt(Gd ratio) = {fmt(f['sqrt_gd_ratio'])})",
     lambda f: "the road response is linear in the road height (classes of one seed differ by a factor only), plus "
               "the tilt's own transient (row 5); pitch stays unexcited on every class.")


def _chaos_facts(n):
    sw = n["speed_sweep"]
    return {"speeds": [float(sw["speeds"][0]), float(sw["speeds"][-1])], "t_transient_s": sw["t_transient_s"],
            "theta_max_rad": float(np.nanmax(np.asarray(sw["max_abs_theta"], float))), "largest": _largest(n)}


_add("Abstract / Conclusions", "critical velocities and parameter regions of transition to chaotic motion",
     "stable -> chaotic with speed", _chaos_facts,
     lambda f: f["theta_max_rad"] > 1e-3 or f["largest"] > 0.01,
     lambda f: f"speed sweep {fmt(f['speeds'][0])}-{fmt(f['speeds'][1])} m/s on the sine road: max |theta| after "
               f"{f['t_transient_s']:g} s at most {fmt(f['theta_max_rad'])} rad, largest Lyapunov exponent "
               f"{fmt(f['largest'])} 1/s",
     lambda f: "no exponent is positive and pitch stays below 1e-3 rad at every speed swept: the closed loop is "
               "asymptotically stable; y is the road-forced response of the tyre mode (a spread of peaks in Fig. 10b "
               "that has not died out is its slow transient, not chaos)."
               if f["largest"] < 0 and f["theta_max_rad"] < 1e-3 else
               "some speeds show a positive exponent or sustained pitch: see Figs. 8d and 10b.")
