"""Univariate kernel density estimation (the seed's Eqs. 29-31) and its sliding-window "waterfall" (Fig. 7).

.. math::

    \\hat f(x) = \\frac{1}{n h} \\sum_{i=1}^{n} K\\!\\left(\\frac{x - x_i}{h}\\right), \\qquad
    h = \\left(\\frac{4 \\sigma^5}{3 n}\\right)^{1/5}

with the seed's triangular kernel :math:`K(u) = 1 - |u|` for :math:`|u| < 1` (the extracted text lost the
absolute-value bars of its Eq. 31) or the Gaussian kernel. The bandwidth rule (the seed's Eq. 30) is Silverman's
rule of thumb, optimal for a Gaussian kernel and normal data; it is applied unchanged to the triangular kernel,
as the seed does. σ is the sample standard deviation (ddof = 1). The seed writes a product over d dimensions;
only d = 1 is used in it and here.

Both kernels are evaluated exactly with no n × m temporary: the triangular sum in closed form from sorted
samples and prefix sums, O((n + m) log n); the Gaussian sum in blocks of grid points over the samples within
8.5 h of the block (the tail beyond is below 1e-15 of the peak).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["KdeResult", "KdeWaterfall", "triangular_kernel", "gaussian_kernel", "silverman_bandwidth", "kde",
           "kde_waterfall"]

_KERNELS = ("triangular", "gaussian")
_GAUSS_CUTOFF = 8.5          # Gaussian kernel truncated at |u| > 8.5 (exp(-36) ~ 2e-16)
_BLOCK_ELEMENTS = 1 << 21    # grid points x samples evaluated at once by the Gaussian kernel


@dataclass(frozen=True)
class KdeResult:
    """A kernel density estimate on a grid.

    Attributes
    ----------
    grid : numpy.ndarray, shape (m,)
        Evaluation points [unit of the samples].
    density : numpy.ndarray, shape (m,)
        Estimated probability density [1/unit of the samples].
    bandwidth : float
        Bandwidth h used [unit of the samples].
    kernel : str
        "triangular" or "gaussian".
    n_samples : int
        Number of samples.
    """

    grid: np.ndarray
    density: np.ndarray
    bandwidth: float
    kernel: str
    n_samples: int


@dataclass(frozen=True)
class KdeWaterfall:
    """Densities over sliding time windows (the seed's Fig. 7).

    Attributes
    ----------
    t_centres : numpy.ndarray, shape (windows,)
        Centre time of each window [s].
    grid : numpy.ndarray, shape (m,)
        Evaluation points [unit of the signal].
    density : numpy.ndarray, shape (windows, m)
        Density of the signal's samples in each window [1/unit of the signal].
    bandwidth : numpy.ndarray, shape (windows,)
        Bandwidth used in each window [unit of the signal].
    window_s, step_s : float
        Window length and step between window starts [s].
    kernel : str
        "triangular" or "gaussian".
    """

    t_centres: np.ndarray
    grid: np.ndarray
    density: np.ndarray
    bandwidth: np.ndarray
    window_s: float
    step_s: float
    kernel: str


def triangular_kernel(u) -> np.ndarray:
    """The seed's triangular kernel K(u) = 1 - |u| for |u| < 1, else 0 (Eq. 31); it integrates to 1."""
    u = np.asarray(u, dtype=float)
    return np.maximum(0.0, 1.0 - np.abs(u))


def gaussian_kernel(u) -> np.ndarray:
    """The standard normal density K(u) = exp(-u^2/2) / sqrt(2 pi)."""
    u = np.asarray(u, dtype=float)
    return np.exp(-0.5 * u * u) / math.sqrt(2.0 * math.pi)


def _samples(samples, minimum: int = 2) -> np.ndarray:
    x = np.asarray(samples, dtype=float).reshape(-1)
    if x.size < minimum:
        raise ValueError(f"samples must hold at least {minimum} value(s), got {x.size}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"samples must be finite; {np.count_nonzero(~np.isfinite(x))} values are NaN or inf")
    return x


def silverman_bandwidth(samples) -> float:
    """Rule-of-thumb bandwidth h = (4 σ^5 / (3 n))^(1/5) ≈ 1.06 σ n^(-1/5) (the seed's Eq. 30).

    Parameters
    ----------
    samples : array_like
        At least 2 finite values, not all equal.

    Returns
    -------
    float
        h [unit of the samples], with σ the sample standard deviation (ddof = 1).
    """
    x = _samples(samples)
    sigma = float(np.std(x, ddof=1))
    if sigma == 0.0:
        raise ValueError("samples are all equal (standard deviation 0), so the rule-of-thumb bandwidth is 0; "
                         "pass bandwidth explicitly")
    return (4.0 * sigma**5 / (3.0 * x.size)) ** 0.2


def _triangular_sum(xs: np.ndarray, grid: np.ndarray, h: float) -> np.ndarray:
    """Σ_i K((g - x_i)/h) for the triangular kernel, exactly, from sorted samples ``xs``."""
    ref = xs[xs.size // 2]                      # centre the sums to limit cancellation
    u = (xs - ref) / h
    g = (grid - ref) / h
    prefix = np.concatenate([[0.0], np.cumsum(u)])
    lo = np.searchsorted(u, g - 1.0, side="left")
    mid = np.searchsorted(u, g, side="right")
    hi = np.searchsorted(u, g + 1.0, side="left")
    # Left of g: 1 - (g - u) = (1 - g) + u; right of g: 1 - (u - g) = (1 + g) - u.
    left = (mid - lo) * (1.0 - g) + (prefix[mid] - prefix[lo])
    right = (hi - mid) * (1.0 + g) - (prefix[hi] - prefix[mid])
    return np.maximum(0.0, left + right)


def _gaussian_sum(xs: np.ndarray, grid: np.ndarray, h: float) -> np.ndarray:
    """Σ_i K((g - x_i)/h) for the Gaussian kernel, in blocks, from sorted samples ``xs``."""
    order = np.argsort(grid)
    gs = grid[order]
    out = np.empty(gs.size)
    start = 0
    while start < gs.size:
        # Grow the block while grid points x samples-in-reach stays within the memory budget.
        lo = np.searchsorted(xs, gs[start] - _GAUSS_CUTOFF * h, side="left")
        hi = np.searchsorted(xs, gs[start] + _GAUSS_CUTOFF * h, side="right")
        stop = min(gs.size, start + max(1, _BLOCK_ELEMENTS // max(1, hi - lo)))
        hi = np.searchsorted(xs, gs[stop - 1] + _GAUSS_CUTOFF * h, side="right")
        while stop - start > 1 and (stop - start) * (hi - lo) > 2 * _BLOCK_ELEMENTS:
            stop = start + (stop - start) // 2
            hi = np.searchsorted(xs, gs[stop - 1] + _GAUSS_CUTOFF * h, side="right")
        u = (gs[start:stop, None] - xs[None, lo:hi]) / h
        out[start:stop] = np.exp(-0.5 * u * u).sum(axis=1) / math.sqrt(2.0 * math.pi)
        start = stop
    result = np.empty_like(out)
    result[order] = out
    return result


def kde(samples, grid, *, kernel: str = "triangular", bandwidth: float | None = None) -> KdeResult:
    """Kernel density estimate of univariate samples, evaluated on a grid.

    Parameters
    ----------
    samples : array_like, shape (n,)
        Data x_i (any shape; flattened), finite; n >= 2 (n >= 1 with an explicit bandwidth).
    grid : array_like, shape (m,)
        Points at which the density is evaluated [unit of the samples].
    kernel : {"triangular", "gaussian"}, optional
        The seed's triangular kernel (default) or the Gaussian kernel.
    bandwidth : float, optional
        h > 0 [unit of the samples]; default :func:`silverman_bandwidth` (the seed's Eq. 30).

    Returns
    -------
    KdeResult
        ``grid``, ``density`` (m,) [1/unit], the ``bandwidth`` used, ``kernel``, ``n_samples``.

    Notes
    -----
    :math:`\\hat f(x) = \\frac{1}{n h} \\sum_i K((x - x_i)/h)` integrates to 1 over the real line for
    either kernel.
    """
    if kernel not in _KERNELS:
        raise ValueError(f"kernel must be one of {_KERNELS}, got {kernel!r}")
    x = np.sort(_samples(samples, minimum=2 if bandwidth is None else 1))
    g = np.asarray(grid, dtype=float)
    if g.ndim != 1 or g.size == 0 or not np.all(np.isfinite(g)):
        raise ValueError(f"grid must be a non-empty 1-D array of finite values, got shape {g.shape}")
    if bandwidth is None:
        h = silverman_bandwidth(x)
    else:
        h = float(bandwidth)
        if not math.isfinite(h) or h <= 0.0:
            raise ValueError(f"bandwidth must be a finite number > 0, got {bandwidth!r}")
    total = _triangular_sum(x, g, h) if kernel == "triangular" else _gaussian_sum(x, g, h)
    return KdeResult(grid=g.copy(), density=total / (x.size * h), bandwidth=h, kernel=kernel, n_samples=x.size)


def kde_waterfall(signal, t, *, window_s: float, step_s: float, grid, kernel: str = "triangular",
                  bandwidth: float | None = None) -> KdeWaterfall:
    """Kernel density estimates of a signal over sliding time windows (the seed's Fig. 7 "waterfall").

    Parameters
    ----------
    signal : array_like, shape (time,)
        Samples of one signal.
    t : array_like, shape (time,)
        Sample times [s], strictly increasing (need not be uniform).
    window_s : float
        Window length [s], > 0 and at most the record length (see Notes).
    step_s : float
        Time between consecutive window starts [s], > 0 (windows overlap when step_s < window_s).
    grid : array_like, shape (m,)
        Points at which each density is evaluated [unit of the signal].
    kernel : {"triangular", "gaussian"}, optional
        Passed to :func:`kde`.
    bandwidth : float, optional
        Fixed bandwidth for all windows [unit of the signal]; default: the rule of thumb of each window.

    Returns
    -------
    KdeWaterfall
        ``t_centres`` (windows,), ``grid`` (m,), ``density`` (windows, m), ``bandwidth`` (windows,).

    Notes
    -----
    Window j holds the samples with :math:`t_0 + j\\,\\Delta \\le t < t_0 + j\\,\\Delta + W` (half-open, so
    a sample on a boundary belongs to one window of a non-overlapping tiling); windows run while they fit inside
    the record, which ends one sample interval after its last sample (N samples at 100 Hz span N/100 s).
    """
    y = np.asarray(signal, dtype=float)
    tt = np.asarray(t, dtype=float)
    if y.ndim != 1 or tt.shape != y.shape:
        raise ValueError(f"signal and t must be 1-D of equal length, got shapes {y.shape} and {tt.shape}")
    if y.size < 2 or not np.all(np.diff(tt) > 0.0):
        raise ValueError("t must be strictly increasing with at least 2 samples")
    # A record of N samples covers N sample intervals: it ends one interval after its last sample.
    span = float(tt[-1] - tt[0] + (tt[-1] - tt[-2]))
    window_s = float(window_s)
    if not math.isfinite(window_s) or not 0.0 < window_s <= span * (1.0 + 1e-12):
        raise ValueError(f"window_s must be > 0 and at most the record length {span} [s], got {window_s!r}")
    step_s = float(step_s)
    if not math.isfinite(step_s) or step_s <= 0.0:
        raise ValueError(f"step_s must be a finite number > 0 [s], got {step_s!r}")
    g = np.asarray(grid, dtype=float)
    n_windows = int(math.floor((span - window_s) / step_s + 1e-9)) + 1
    starts = tt[0] + step_s * np.arange(n_windows)
    lo = np.searchsorted(tt, starts, side="left")
    hi = np.searchsorted(tt, starts + window_s, side="left")
    density = np.empty((n_windows, g.size))
    widths = np.empty(n_windows)
    for j in range(n_windows):
        try:
            r = kde(y[lo[j]:hi[j]], g, kernel=kernel, bandwidth=bandwidth)
        except ValueError as err:
            raise ValueError(f"window {j} (t = {starts[j]:.6g} to {starts[j] + window_s:.6g} s): {err}") from err
        density[j] = r.density
        widths[j] = r.bandwidth
    return KdeWaterfall(t_centres=starts + window_s / 2.0, grid=r.grid, density=density, bandwidth=widths,
                        window_s=window_s, step_s=step_s, kernel=kernel)
