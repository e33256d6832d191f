"""Statistics of a stability map: P(fall) with its Wilson interval, critical speeds, per-cell means, the CSV.

A map is an ``xarray.Dataset`` of per-run variables over (class, speed [km/h], seed) (``analysis.stability``).
``summarize`` adds the ``CELL_VARIABLES`` over (class, speed) and ``critical_speed_kmh`` over class:

- P(fall) = falls / runs per cell, with the Wilson score 95 % interval;
- the critical speed of a class: the lowest speed of the sweep with P(fall) > ``threshold`` (NaN when none is);
- means over the runs of a cell; the comfort means over the runs whose comfort was computed (upright runs);
- the solver's health: failed solves summed over the cell's runs, the fallback and iteration-cap fractions
  averaged, and the runs that diverged.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from . import comfort

__all__ = ["CELL_VARIABLES", "Z95", "wilson_interval", "critical_speeds", "summarize", "summary_csv",
           "exact_number"]

Z95 = 1.959963984540054  # standard normal quantile of 0.975

#: per-cell variables (dims class, speed) added by ``summarize``: name -> (unit, description)
CELL_VARIABLES = {
    "n_runs": ("-", "runs in the cell"),
    "n_fell": ("-", "runs that fell"),
    "p_fall": ("-", "P(fall) = n_fell / n_runs"),
    "p_fall_lo": ("-", "Wilson 95 % interval, lower end"),
    "p_fall_hi": ("-", "Wilson 95 % interval, upper end"),
    "t_fall_median_s": ("s", "median fall time of the runs that fell"),
    "max_abs_theta_deg_mean": ("deg", "mean over runs of max |pitch|"),
    "rms_tau_mean": ("N m", "mean RMS body torque"),
    "rms_tau_w_mean": ("N m", "mean RMS wheel torque"),
    "saturated_fraction_mean": ("-", "mean saturated fraction"),
    "flight_fraction_mean": ("-", "mean flight fraction"),
    "lift_offs_mean": ("-", "mean number of lift-offs"),
    "dlc_mean": ("-", "mean dynamic load coefficient"),
    "aw_z_mean": ("m/s^2", "mean a_w vertical (Wk) over upright runs"),
    "aw_x_mean": ("m/s^2", "mean a_w fore-aft (Wd) over upright runs"),
    "a_v_mean": ("m/s^2", "mean vibration total value over upright runs"),
    "comfort_band_of_mean": ("-", "index into COMFORT_LABELS of a_v_mean; -1 undefined"),
    "n_diverged": ("-", "runs that diverged (counted in n_fell too)"),
    "solver_failures_total": ("-", "failed solves of all runs of the cell; 0 without a solver"),
    "fallback_fraction_mean": ("-", "mean share of samples whose input came from a fallback"),
    "max_iter_fraction_mean": ("-", "mean share of samples whose solve stopped at its iteration cap"),
}


def wilson_interval(k, n, z: float = Z95):
    """Wilson score interval of a binomial proportion k / n (arrays broadcast).

    Parameters
    ----------
    k, n : array_like
        Successes and trials [-].
    z : float
        Standard normal quantile (default that of 0.975: a 95 % interval).

    Returns
    -------
    (lo, hi) : ndarray
        lo, hi = (p + z^2 / 2n -+ z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n), p = k / n, in [0, 1].
    """
    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    p = k / n
    denom = 1.0 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


def critical_speeds(p_fall: np.ndarray, speeds_kmh: Sequence[float], threshold: float) -> np.ndarray:
    """Per row (class) the lowest speed [km/h] with P(fall) > ``threshold``; NaN where none is.

    Parameters
    ----------
    p_fall : ndarray (classes, speeds)
        P(fall) per cell [-].
    speeds_kmh : sequence of float
        The speeds of the columns [km/h], increasing.
    threshold : float
        P(fall) above which a speed is critical [-].
    """
    p = np.asarray(p_fall, dtype=float)
    above = p > threshold
    first = np.argmax(above, axis=-1)
    v = np.asarray(speeds_kmh, dtype=float)[first]
    return np.where(above.any(axis=-1), v, np.nan)


def _nanmean(a, axis):
    a = np.asarray(a, dtype=float)
    n = np.sum(np.isfinite(a), axis=axis)
    s = np.nansum(a, axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.where(n > 0, n, 1), np.nan)


def _nanmedian(a, axis):
    a = np.moveaxis(np.asarray(a, dtype=float), axis, -1)
    out = np.full(a.shape[:-1], np.nan)
    for idx in np.ndindex(*out.shape):
        row = a[idx]
        row = row[np.isfinite(row)]
        if row.size:
            out[idx] = np.median(row)
    return out


def summarize(ds, threshold: float = 0.05):
    """Add the ``CELL_VARIABLES`` (class, speed) and ``critical_speed_kmh`` (class) to a sweep Dataset.

    Parameters
    ----------
    ds : xarray.Dataset
        Per-run variables over (class, speed, seed), modified in place.
    threshold : float
        P(fall) above which a speed is critical [-].

    Returns
    -------
    xarray.Dataset
        ``ds``.
    """
    fell = ds["fell"].values
    n = np.full(fell.shape[:2], fell.shape[2], dtype=np.int32)
    k = fell.sum(axis=2).astype(np.int32)
    lo, hi = wilson_interval(k, n)
    cell = {"n_runs": n, "n_fell": k, "p_fall": k / n, "p_fall_lo": lo, "p_fall_hi": hi,
            "t_fall_median_s": _nanmedian(ds["t_fall_s"].values, 2)}
    for name in ("max_abs_theta_deg", "rms_tau", "rms_tau_w", "saturated_fraction", "flight_fraction",
                 "lift_offs", "dlc", "aw_z", "aw_x", "a_v", "fallback_fraction", "max_iter_fraction"):
        cell[f"{name}_mean"] = _nanmean(ds[name].values, 2)
    cell["n_diverged"] = (ds["run_status"].values == 2).sum(axis=2).astype(np.int32)
    cell["solver_failures_total"] = ds["solver_failures"].values.sum(axis=2).astype(np.int64)
    av = cell["a_v_mean"]
    band = np.full(av.shape, -1, dtype=np.int8)
    ok = np.isfinite(av)
    if ok.any():
        band[ok] = [comfort.COMFORT_LABELS.index(b) for b in np.atleast_1d(comfort.comfort_band(av[ok]))]
    cell["comfort_band_of_mean"] = band
    for name, values in cell.items():
        unit, desc = CELL_VARIABLES[name]
        ds[name] = (("class", "speed"), np.asarray(values), {"units": unit, "long_name": desc})
    ds["critical_speed_kmh"] = (("class",), critical_speeds(ds["p_fall"].values, ds["speed"].values, threshold),
                                {"units": "km/h", "long_name": f"lowest speed with P(fall) > {threshold:g}; "
                                                               "NaN: none in the sweep"})
    ds.attrs["threshold"] = float(threshold)
    return ds


def summary_csv(ds) -> str:
    """One row per cell: class, speed [km/h] and the ``CELL_VARIABLES`` (comfort band as its label)."""
    cols = list(CELL_VARIABLES)
    lines = ["class,speed_kmh," + ",".join(cols) + ",comfort_band,critical_speed_kmh"]
    crit = ds["critical_speed_kmh"].values
    for i, c in enumerate(ds["class"].values):
        for j, v in enumerate(ds["speed"].values):
            vals = [_csv_number(ds[name].values[i, j]) for name in cols]
            b = int(ds["comfort_band_of_mean"].values[i, j])
            vals.append(f'"{comfort.COMFORT_LABELS[b]}"' if b >= 0 else "")
            vals.append(_csv_number(crit[i]))
            lines.append(f"{c},{exact_number(v)}," + ",".join(vals))
    return "\n".join(lines) + "\n"


def exact_number(x: float) -> str:
    """``x`` (any unit, e.g. a speed [km/h]) as short text that reads back as the same float: ``%g`` when that
    is exact, else ``repr``."""
    x = float(x)
    short = f"{x:g}"
    return short if float(short) == x else repr(x)


def _csv_number(x) -> str:
    if isinstance(x, (np.integer, int)):
        return str(int(x))
    x = float(x)
    return "" if not math.isfinite(x) else f"{x:.6g}"
