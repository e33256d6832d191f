"""Amplitude spectra of sampled signals (the seed's Eqs. 26-27) and the road's spatial-to-temporal frequency map.

The spectrum is the plain DFT :math:`X_k = \\sum_{n=0}^{N-1} x_n e^{-i 2\\pi k n / N}` at
:math:`f_k = k f_s / N` (the seed's Eq. 26), scaled so that it reads physical amplitudes: a sinusoid
:math:`A \\cos(2\\pi f_k t + \\varphi)` at a bin frequency reads A at :math:`f_k`, a constant c reads c at 0 Hz.
Signals are arrays shaped (signals, time); the spectrum is taken along the last axis.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["AmplitudeSpectrum", "amplitude_spectrum", "road_temporal_frequency"]

_WINDOWS = (None, "hann")


@dataclass(frozen=True)
class AmplitudeSpectrum:
    """One-sided amplitude spectrum.

    Attributes
    ----------
    freq : numpy.ndarray, shape (N // 2 + 1,)
        Frequencies :math:`k f_s / N` [Hz].
    amplitude : numpy.ndarray, shape (..., N // 2 + 1)
        Amplitude at each frequency [unit of the signal].
    fs : float
        Sampling frequency [Hz].
    window : str or None
        Window used ("hann" or None for rectangular).
    """

    freq: np.ndarray
    amplitude: np.ndarray
    fs: float
    window: str | None


def amplitude_spectrum(x, fs: float, *, window: str | None = None, detrend: bool | str = True) -> AmplitudeSpectrum:
    """One-sided, amplitude-correct DFT spectrum of uniformly sampled signals.

    Parameters
    ----------
    x : array_like, shape (time,) or (signals, time)
        Samples at the rate ``fs``; the spectrum is taken along the last axis (at least 2 samples).
    fs : float
        Sampling frequency [Hz], > 0.
    window : {None, "hann"}, optional
        None (default) for the plain DFT of the seed's Eq. 26; "hann" for a periodic Hann window, with the
        coherent gain (the window's mean, 1/2) divided out so that sinusoid amplitudes are preserved.
    detrend : {True, False, "constant", "linear"}, optional
        Remove the mean (True or "constant", default), a least-squares line ("linear"), or nothing (False)
        before the transform.

    Returns
    -------
    AmplitudeSpectrum
        ``freq`` [Hz] and ``amplitude`` [unit of x], shape (..., N // 2 + 1).

    Notes
    -----
    With :math:`w_n` the window (1 for none) and :math:`X_k` the DFT of :math:`w_n x_n`,

    .. math::

        A_0 = \\frac{|X_0|}{\\sum w_n}, \\quad A_k = \\frac{2 |X_k|}{\\sum w_n} \\ (0 < k < N/2), \\quad
        A_{N/2} = \\frac{|X_{N/2}|}{\\sum w_n} \\ (N \\text{ even}).

    Without a window Parseval's theorem reads
    :math:`\\overline{x^2} = A_0^2 + \\tfrac12 \\sum_{0<k<N/2} A_k^2 + A_{N/2}^2`.
    """
    fs = float(fs)
    if not math.isfinite(fs) or fs <= 0.0:
        raise ValueError(f"fs must be a finite sampling frequency > 0 [Hz], got {fs!r}")
    if window not in _WINDOWS:
        raise ValueError(f"window must be None or 'hann', got {window!r}")
    if not (detrend is True or detrend is False or detrend in ("constant", "linear")):
        raise ValueError(f"detrend must be True, False, 'constant' or 'linear', got {detrend!r}")
    x = np.asarray(x, dtype=float)
    if x.ndim not in (1, 2) or x.shape[-1] < 2:
        raise ValueError(f"x must be shaped (time,) or (signals, time) with at least 2 samples, got {x.shape}")
    n = x.shape[-1]
    if detrend is True or detrend == "constant":
        x = x - x.mean(axis=-1, keepdims=True)
    elif detrend == "linear":
        t = np.arange(n) - (n - 1) / 2.0
        slope = (x @ t) / (t @ t)
        x = x - x.mean(axis=-1, keepdims=True) - np.multiply.outer(slope, t)
    if window == "hann":
        # Periodic Hann window: its DFT leaks a bin-centred sinusoid into exactly the two neighbouring bins.
        w = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(n) / n)
    else:
        w = np.ones(n)
    X = np.fft.rfft(x * w, axis=-1)
    amplitude = np.abs(X) * (2.0 / w.sum())
    amplitude[..., 0] /= 2.0
    if n % 2 == 0:
        amplitude[..., -1] /= 2.0
    return AmplitudeSpectrum(freq=np.fft.rfftfreq(n, d=1.0 / fs), amplitude=amplitude, fs=fs, window=window)


def road_temporal_frequency(n_spatial, speed: float) -> np.ndarray:
    """Temporal frequency at which a wheel moving at ``speed`` meets a road's spatial frequency.

    Parameters
    ----------
    n_spatial : array_like
        Spatial frequency [cycles/m].
    speed : float
        Forward speed [m/s] (not km/h).

    Returns
    -------
    numpy.ndarray
        :math:`f = n v` [Hz], with the shape of ``n_spatial``.
    """
    speed = float(speed)
    if not math.isfinite(speed) or speed < 0.0:
        raise ValueError(f"speed must be a finite number >= 0 [m/s], got {speed!r}")
    return np.asarray(n_spatial, dtype=float) * speed
