"""ISO 2631-1 whole-body vibration: frequency weightings Wk and Wd and the ride-comfort measures built on them.

Conventions
-----------
- Accelerations in m/s^2, frequencies in Hz, times in s, the sampling rate ``fs`` in Hz.
- A record ``a`` is 1-D ``(time,)`` or 2-D ``(signals, time)``; time runs along the last axis. A measure drops
  the time axis: a float for a 1-D record, an array ``(signals,)`` for a 2-D one.
- ``weighting`` is ``"Wk"`` (vertical, z axis) or ``"Wd"`` (horizontal, x and y axes), the principal weightings of
  ISO 2631-1:1997 Table 3. Every value is for one axis: the multiplying factors k (ISO 2631-1 8.2.2) and the
  vector sum over axes are the caller's.
- The digital weighting filters start from rest (zero state), as a record that starts from rest would. Their
  start-up transient decays like exp(-t / 0.56 s) (the slowest mode, of the 0.4 Hz band-limiting high-pass:
  1 / (2 pi 0.4 Hz / sqrt 2) = 0.56 s); the measures take ``discard_s`` to leave the first seconds out.

Notes
-----
A weighting (ISO 2631-1:1997 Annex A, ISO 8041-1 Table 3) is the product of four analogue sections in s = j 2 pi f,
with w_i = 2 pi f_i::

    band-limiting high-pass  Hh(s) = s^2 / (s^2 + s w1 / Q1 + w1^2)                    Q1 = 1 / sqrt 2
    band-limiting low-pass   Hl(s) = w2^2 / (s^2 + s w2 / Q2 + w2^2)                   Q2 = 1 / sqrt 2
    a-v transition           Ht(s) = (1 + s / w3) / (1 + s / (Q4 w4) + s^2 / w4^2)
    upward step              Hs(s) = (1 + s / (Q5 w5) + s^2 / w5^2) / (1 + s / (Q6 w6) + s^2 / w6^2) (f5 / f6)^2

Wk: f1 0.4, f2 100, f3 = f4 12.5 Hz, Q4 0.63, f5 2.37 Hz, Q5 0.91, f6 3.35 Hz, Q6 0.91.
Wd: f1 0.4, f2 100, f3 = f4 2 Hz, Q4 0.63, no upward step.

The factor (f5 / f6)^2 makes the step go from 0.5 at low frequency to 1 at high frequency, which is the
normalisation of the standard: with it |Wk| peaks at 1.0545 near 6.2 Hz and |Wd(1 Hz)| = 1.0110, and both
weightings reproduce the design-goal factors of ISO 8041-1:2017 Annex B (Tables B.3 and B.8, 4 significant
figures, 0.1 Hz to 400 Hz) within their rounding. The other normalisations, (f6 / f5)^2 or 1, would double or
quadruple Wk.

Measures (ISO 2631-1 6.1, 6.3, 8; a_w(t) is the weighted acceleration, T the evaluated duration)::

    a_w   = ( 1/T int_0^T a_w(t)^2 dt )^(1/2)                       weighted r.m.s. [m/s^2]
    VDV   = ( int_0^T a_w(t)^4 dt )^(1/4)                           vibration dose value [m/s^1.75]
    MTVV  = max_t0 ( 1/tau int_(t0 - tau)^t0 a_w(t)^2 dt )^(1/2)    tau = 1 s, linear integration [m/s^2]
    CF    = max |a_w(t)| / a_w                                      crest factor [-]

Integrals are sums over samples times 1 / fs (rectangle rule).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from scipy import signal

from .._casadi import BoundedCache

__all__ = ["WEIGHTINGS", "FILTER_METHODS", "COMFORT_LABELS", "COMFORT_LIMITS", "weighting_response",
           "weighting_filter", "weighted_signal", "weighted_rms", "vdv", "mtvv", "crest_factor", "weighted_measures",
           "comfort_band"]

_Q_BUTTERWORTH = 1.0 / math.sqrt(2.0)  # quality factor of the 2nd-order Butterworth band limits [-]


@dataclass(frozen=True, kw_only=True)
class _Weighting:
    """Parameters of one weighting (ISO 2631-1 Table A.2, ISO 8041-1 Table 3); frequencies in Hz."""

    f1: float  # band-limiting high-pass corner [Hz]
    f2: float  # band-limiting low-pass corner [Hz]
    f3: float  # a-v transition zero [Hz]
    f4: float  # a-v transition pole pair [Hz]
    q4: float  # a-v transition pole quality factor [-]
    f5: float | None = None  # upward step zero pair [Hz]; None: no step
    q5: float | None = None  # upward step zero quality factor [-]
    f6: float | None = None  # upward step pole pair [Hz]
    q6: float | None = None  # upward step pole quality factor [-]


_PARAMETERS = MappingProxyType({
    "Wk": _Weighting(f1=0.4, f2=100.0, f3=12.5, f4=12.5, q4=0.63, f5=2.37, q5=0.91, f6=3.35, q6=0.91),
    "Wd": _Weighting(f1=0.4, f2=100.0, f3=2.0, f4=2.0, q4=0.63),
})

#: the weighting names accepted by every function of this module
WEIGHTINGS = tuple(_PARAMETERS)
#: the discretisations ``weighting_filter`` offers
FILTER_METHODS = ("matched", "bilinear")

#: ISO 2631-1:1997 Annex C reactions and their printed ranges of a_w [m/s^2] (``None``: open end)
_ANNEX_C = (
    ("not uncomfortable", None, 0.315),
    ("a little uncomfortable", 0.315, 0.63),
    ("fairly uncomfortable", 0.5, 1.0),
    ("uncomfortable", 0.8, 1.6),
    ("very uncomfortable", 1.25, 2.5),
    ("extremely uncomfortable", 2.0, None),
)
#: the Annex C labels from the least to the most severe
COMFORT_LABELS = tuple(label for label, _, _ in _ANNEX_C)
#: the band edges ``comfort_band`` uses [m/s^2]: each band's printed lower limit (0.315, 0.5, 0.8, 1.25, 2)
COMFORT_LIMITS = tuple(low for _, low, _ in _ANNEX_C[1:])


# ----------------------------------------------------------------------------------------------------------------
# argument checks


def _check_weighting(weighting) -> _Weighting:
    if not isinstance(weighting, str) or weighting not in _PARAMETERS:
        raise ValueError(f"weighting must be one of {', '.join(map(repr, WEIGHTINGS))}; got {weighting!r}")
    return _PARAMETERS[weighting]


def _check_method(method) -> str:
    if not isinstance(method, str) or method not in FILTER_METHODS:
        raise ValueError(f"method must be one of {', '.join(map(repr, FILTER_METHODS))}; got {method!r}")
    return method


def _check_positive(name: str, value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number; got {value!r}") from None
    if not (math.isfinite(x) and x > 0.0):
        raise ValueError(f"{name} must be finite and > 0; got {value!r}")
    return x


def _check_record(a) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"a must be a real numeric array; got dtype {arr.dtype}")
    if arr.ndim not in (1, 2) or arr.shape[-1] == 0:
        raise ValueError(f"a must be 1-D (time,) or 2-D (signals, time) with at least one sample; "
                         f"got shape {arr.shape}")
    arr = arr.astype(float, copy=False)
    n_bad = arr.size - np.count_nonzero(np.isfinite(arr))
    if n_bad:
        raise ValueError(f"a must be finite; it holds {n_bad} NaN or infinite value(s)")
    return arr


def _scalar_or_array(x: np.ndarray):
    return float(x) if np.ndim(x) == 0 else x


# ----------------------------------------------------------------------------------------------------------------
# analogue weighting


def _analogue_sections(p: _Weighting) -> tuple[tuple[np.ndarray, np.ndarray, float], ...]:
    """The weighting as 2nd-order analogue sections ``(b, a, f_pole)``.

    ``b`` and ``a`` are coefficients of s^2, s, 1 (highest power first); ``f_pole`` [Hz] is the natural
    frequency of the section's poles.
    """
    w1, w2, w3, w4 = (2.0 * math.pi * f for f in (p.f1, p.f2, p.f3, p.f4))
    q = _Q_BUTTERWORTH
    sections = [
        (np.array([1.0, 0.0, 0.0]), np.array([1.0, w1 / q, w1**2]), p.f1),
        (np.array([0.0, 0.0, w2**2]), np.array([1.0, w2 / q, w2**2]), p.f2),
        (np.array([0.0, 1.0 / w3, 1.0]), np.array([1.0 / w4**2, 1.0 / (p.q4 * w4), 1.0]), p.f4),
    ]
    if p.f5 is not None:
        w5, w6 = 2.0 * math.pi * p.f5, 2.0 * math.pi * p.f6
        gain = (p.f5 / p.f6) ** 2  # step from 0.5 at low to 1 at high frequency
        sections.append((gain * np.array([1.0 / w5**2, 1.0 / (p.q5 * w5), 1.0]),
                         np.array([1.0 / w6**2, 1.0 / (p.q6 * w6), 1.0]), p.f6))
    return tuple(sections)


def _section_response(b: np.ndarray, a: np.ndarray, f: np.ndarray) -> np.ndarray:
    s = 2j * math.pi * f
    return np.polyval(b, s) / np.polyval(a, s)


def weighting_response(f, weighting: str) -> np.ndarray:
    """Complex frequency response of the analogue ISO 2631-1 weighting.

    Parameters
    ----------
    f : array_like
        Frequencies [Hz], any shape, finite.
    weighting : {"Wk", "Wd"}
        The weighting.

    Returns
    -------
    ndarray of complex, shape of ``f``
        W(j 2 pi f) [-]: |W| is the weighting factor of ISO 2631-1 Table 3, ``numpy.angle`` its phase [rad].

    Raises
    ------
    ValueError
        Unknown ``weighting``, or non-finite ``f``.

    Notes
    -----
    W = Hh Hl Ht Hs with the sections and parameters of the module notes. Values: |Wk| peaks at 1.0545 at
    6.17 Hz; |Wd(1 Hz)| = 1.0110.
    """
    p = _check_weighting(weighting)
    f = np.asarray(f, dtype=float)
    if not np.all(np.isfinite(f)):
        raise ValueError("f must be finite")
    h = np.ones(f.shape, dtype=complex)
    for b, a, _ in _analogue_sections(p):
        h *= _section_response(b, a, f)
    return h


# ----------------------------------------------------------------------------------------------------------------
# digital weighting


def _bilinear_section(b: np.ndarray, a: np.ndarray, f_pole: float, fs: float) -> np.ndarray:
    """One section by the bilinear transform, pre-warped at f_pole (or at fs/4 if f_pole lies above it)."""
    f_warp = min(f_pole, fs / 4.0)  # tan() below has no value at Nyquist: f2 = 100 Hz is Nyquist at 200 Hz
    w_warp = 2.0 * math.pi * f_warp
    fs_warped = w_warp / (2.0 * math.tan(w_warp / (2.0 * fs)))  # s = 2 fs_warped (z - 1) / (z + 1)
    bz, az = signal.bilinear(b, a, fs=fs_warped)
    bz = np.concatenate([np.zeros(3 - bz.size), bz])  # scipy trims leading zeros of b
    return np.concatenate([bz, az]) / az[0]


def _matched_section(b: np.ndarray, a: np.ndarray, f_pole: float, fs: float) -> np.ndarray:
    """One section with the analogue poles and a numerator that matches |H| up to fs/4 (see weighting_filter)."""
    poles = np.roots(a)
    az = np.real(np.poly(np.exp(poles / fs)))  # impulse invariance of the poles: z = exp(s / fs)
    f_hi = fs / 4.0
    f_lo = min(f_pole, f_hi) / 30.0
    f = np.geomspace(f_lo, f_hi, 200)
    # target |B(e^{jwT})|^2 = |H_analogue|^2 |A(e^{jwT})|^2
    z1 = np.exp(-2j * math.pi * f / fs)
    a_mag = np.abs(az[0] + az[1] * z1 + az[2] * z1**2)
    target = (np.abs(_section_response(b, a, f)) * a_mag) ** 2
    phi1 = np.sin(math.pi * f / fs) ** 2
    phi0 = 1.0 - phi1
    if b[1] == 0.0 and b[2] == 0.0:  # numerator s^2: the band-limiting high-pass
        # keep the double zero at z = 1 (no DC through) and fit the gain, |1 - z^-1|^2 = 4 phi1
        gain = math.exp(np.mean(np.log(np.sqrt(target) / (4.0 * phi1))))
        return np.concatenate([gain * np.array([1.0, -2.0, 1.0]), az])
    # |B|^2 = B0 phi0 + B1 phi1 + B2 4 phi0 phi1 with B0 = B(1)^2, B1 = B(-1)^2, B2 = -4 b0 b2;
    # B0 keeps the analogue DC gain exactly, B1 and B2 by relative least squares on the grid
    b_dc = (b[2] / a[2]) * np.sum(az)
    m = np.stack([phi1, 4.0 * phi0 * phi1], axis=1) / target[:, None]
    rhs = 1.0 - b_dc**2 * phi0 / target
    big_b1, big_b2 = np.linalg.lstsq(m, rhs, rcond=None)[0]
    if big_b1 < 0.0:  # |B(-1)|^2 cannot be negative: refit with B1 = 0
        big_b1 = 0.0
        big_b2 = np.linalg.lstsq(m[:, 1:], rhs, rcond=None)[0][0]
    best = None
    for v in (math.sqrt(big_b1), -math.sqrt(big_b1)):  # B(-1) = b0 - b1 + b2 = +-sqrt(B1)
        half = (b_dc + v) / 2.0  # b0 + b2
        disc = half**2 + big_b2  # (b0 - b2)^2
        if disc < 0.0:
            continue
        r1, r2 = (half + math.sqrt(disc)) / 2.0, (half - math.sqrt(disc)) / 2.0
        b0, b2 = (r1, r2) if abs(r1) >= abs(r2) else (r2, r1)  # |b2 / b0| <= 1, the product of the zeros
        bz = np.array([b0, (b_dc - v) / 2.0, b2])
        radius = np.max(np.abs(np.roots(bz))) if b0 != 0.0 else 0.0
        if radius <= 1.0 + 1e-12 and (best is None or radius < best[0]):
            best = (radius, bz)
    if best is None:  # no minimum-phase factor of the fitted |B|^2: keep the bilinear section
        return _bilinear_section(b, a, f_pole, fs)
    return np.concatenate([best[1], az])


def weighting_filter(fs: float, weighting: str, *, method: str = "matched") -> np.ndarray:
    """Digital ISO 2631-1 weighting filter as second-order sections.

    Parameters
    ----------
    fs : float
        Sampling rate [Hz], > 0. The weightings extend to 80-100 Hz, so fs should be 200 Hz or more; the errors
        below are for fs >= 200 Hz.
    weighting : {"Wk", "Wd"}
        The weighting.
    method : {"matched", "bilinear"}, optional
        Discretisation of each analogue section (default ``"matched"``, see Notes).

    Returns
    -------
    ndarray (n_sections, 6)
        ``[b0, b1, b2, 1, a1, a2]`` per row, for ``scipy.signal.sosfilt``; 4 rows for Wk, 3 for Wd, in the order
        high-pass, low-pass, a-v transition, upward step.

    Raises
    ------
    ValueError
        Unknown ``weighting`` or ``method``, or ``fs`` not finite and > 0.

    Notes
    -----
    ``"bilinear"``: each section by s = w_p / tan(w_p / (2 fs)) (z - 1) / (z + 1), pre-warped at its pole
    frequency w_p / (2 pi) = f1, f2, f4, f6 (or at fs/4 if that is lower), exact there and at DC. The warp of
    the frequency axis (tan(pi f / fs) against pi f / fs) makes the high-frequency slopes of Ht and Hl too steep.
    Measured against ``weighting_response`` on 0.1 Hz - fs/4, the magnitude error of Wk and Wd reaches 21 %
    for fs = 200-400 Hz, 32 % at 500 Hz and 48 % at 1 kHz (there at 250 Hz, in the low-pass's stop band); on
    0.1-80 Hz it is 21 % (fs = 200 Hz), 9 % (400 Hz), 1.4 % (1 kHz), 0.35 % (2 kHz), 0.06 % (5 kHz); below 16 Hz
    at 1 kHz, 0.02 % (Wk) and 0.08 % (Wd). The phase error stays below 8.2 deg.

    ``"matched"``: each section keeps the analogue poles, mapped by z = exp(s / fs), and takes the minimum-phase
    numerator whose |B(e^{jwT})|^2, a quadratic in sin^2(w T / 2), has the analogue DC gain and fits
    |H(j w)|^2 |A(e^{jwT})|^2 in relative least squares on 200 log-spaced frequencies up to fs/4 (the
    high-pass keeps its double zero at z = 1 and fits only its gain). Measured on 0.1 Hz - fs/4 for fs from
    200 Hz to 100 kHz, the magnitude error of Wk and Wd is below 0.46 %; on 0.1-80 Hz below 0.16 % for
    fs >= 400 Hz and 0.06 % for fs >= 1 kHz; beyond fs/4 it grows (14 % at 0.4 fs). The phase differs from the
    analogue phase almost only by a pure time advance of 0.8-1.2 samples (the digital output leads by about
    one sample); what is left after removing that advance is below 3.3 deg up to fs/4, and below 0.1 deg on
    0.1-80 Hz for fs >= 1 kHz. A shift in time leaves a_w, VDV, MTVV and the crest factor unchanged.

    Both designs are deterministic and take about a millisecond.
    """
    fs = _check_positive("fs", fs)
    _check_weighting(weighting)
    method = _check_method(method)
    return _designed_filter(fs, weighting, method).copy()


_FILTERS = BoundedCache(32)  # designed sections per (fs, weighting, method)


def _designed_filter(fs: float, weighting: str, method: str) -> np.ndarray:
    """The designed sections, computed once per (fs, weighting, method); shared, so never modified (the public
    ``weighting_filter`` hands out copies)."""

    def design():
        p = _PARAMETERS[weighting]
        section = _matched_section if method == "matched" else _bilinear_section
        return np.array([section(b, a, f_pole, fs) for b, a, f_pole in _analogue_sections(p)])

    return _FILTERS.get((fs, weighting, method), design)


# ----------------------------------------------------------------------------------------------------------------
# weighted signal and measures


def weighted_signal(a, fs: float, weighting: str, *, method: str = "matched") -> np.ndarray:
    """Frequency-weighted acceleration.

    Parameters
    ----------
    a : array_like (time,) or (signals, time)
        Acceleration [m/s^2] sampled at ``fs``, finite.
    fs : float
        Sampling rate [Hz], > 0.
    weighting : {"Wk", "Wd"}
        The weighting.
    method : {"matched", "bilinear"}, optional
        Discretisation, see ``weighting_filter``.

    Returns
    -------
    ndarray, shape of ``a``
        a_w(t) [m/s^2], the output of ``weighting_filter(fs, weighting)`` started from rest.
    """
    arr = _check_record(a)
    fs = _check_positive("fs", fs)
    _check_weighting(weighting)
    sos = _designed_filter(fs, weighting, _check_method(method))
    return signal.sosfilt(sos, arr, axis=-1)


def _evaluated(a, fs, weighting, discard_s, method) -> tuple[np.ndarray, float]:
    """The weighted record with its first ``discard_s`` seconds removed, and fs."""
    fs = _check_positive("fs", fs)
    _check_weighting(weighting)
    arr = _check_record(a)
    try:
        discard = float(discard_s)
    except (TypeError, ValueError):
        raise TypeError(f"discard_s must be a real number; got {discard_s!r}") from None
    n_discard = round(discard * fs) if math.isfinite(discard) else -1
    if not (discard >= 0.0 and 0 <= n_discard < arr.shape[-1]):
        raise ValueError(f"discard_s must be >= 0 and shorter than the record ({arr.shape[-1] / fs:g} s); "
                         f"got {discard_s!r}")
    return weighted_signal(arr, fs, weighting, method=method)[..., n_discard:], fs


def weighted_rms(a, fs: float, weighting: str, *, discard_s: float = 0.0, method: str = "matched"):
    """Frequency-weighted r.m.s. acceleration a_w (ISO 2631-1 6.1).

    Parameters
    ----------
    a, fs, weighting
        As for ``weighted_signal``: acceleration [m/s^2], sampling rate [Hz], "Wk" or "Wd".
    discard_s : float, optional
        Length [s] of the start of the weighted record left out of the evaluation (the filter's start-up
        transient; 5 s leaves less than 1e-3 of it). Default 0: the whole record, as the standard evaluates it.
    method : {"matched", "bilinear"}, optional
        Discretisation, see ``weighting_filter``.

    Returns
    -------
    float or ndarray (signals,)
        a_w = (mean of a_w(t)^2)^(1/2) [m/s^2] over the evaluated samples.

    Raises
    ------
    ValueError
        Unknown ``weighting``/``method``, ``fs`` not > 0, non-finite ``a``, ``discard_s`` not in [0, T).
    """
    aw, _ = _evaluated(a, fs, weighting, discard_s, method)
    return _scalar_or_array(np.sqrt(np.mean(aw**2, axis=-1)))


def vdv(a, fs: float, weighting: str, *, discard_s: float = 0.0, method: str = "matched"):
    """Fourth-power vibration dose value (ISO 2631-1 6.3.2).

    ``a``, ``fs`` [Hz], ``weighting``, ``discard_s`` [s] and ``method`` as for ``weighted_rms``.

    Returns
    -------
    float or ndarray (signals,)
        VDV = (int a_w(t)^4 dt)^(1/4) [m/s^1.75], the integral a sum over the evaluated samples times 1 / fs.

    Notes
    -----
    For a_w(t) = A_w sin(2 pi f t) over a whole number of periods, T long: VDV = A_w (3 T / 8)^(1/4).
    """
    aw, fs = _evaluated(a, fs, weighting, discard_s, method)
    sq = aw * aw  # a_w^4 as (a_w^2)^2: numpy's general power is 80x slower than a product
    return _scalar_or_array((np.sum(sq * sq, axis=-1) / fs) ** 0.25)


def _windowed(a, fs, weighting, window_s, discard_s, method):
    """The evaluated weighted record, its rate [Hz] and the running window in samples (checked)."""
    window = _check_positive("window_s", window_s)
    aw, fs = _evaluated(a, fs, weighting, discard_s, method)
    n_win = max(1, round(window * fs))
    n = aw.shape[-1]
    if n_win > n:
        raise ValueError(f"window_s must not exceed the evaluated record ({n / fs:g} s); got {window_s!r}")
    return aw, fs, n_win


def mtvv(a, fs: float, weighting: str, window_s: float = 1.0, *, discard_s: float = 0.0,
         method: str = "matched"):
    """Maximum transient vibration value (ISO 2631-1 6.3.1).

    Parameters
    ----------
    a, fs, weighting
        As for ``weighted_rms``.
    window_s : float, optional
        Integration time tau [s] of the running r.m.s., > 0 and at most the evaluated duration; default 1 s as
        the standard recommends. It is rounded to a whole number of samples (at least one).
    discard_s, method
        As for ``weighted_rms``.

    Returns
    -------
    float or ndarray (signals,)
        MTVV = max over t0 of (1/tau int_(t0 - tau)^t0 a_w(t)^2 dt)^(1/2) [m/s^2], the running r.m.s. with
        linear (rectangular) integration, taken over every complete window inside the evaluated record.

    Raises
    ------
    ValueError
        As for ``weighted_rms``, and ``window_s`` not finite and > 0 or longer than the evaluated record.
    """
    aw, fs, n_win = _windowed(a, fs, weighting, window_s, discard_s, method)
    zeros = np.zeros(aw.shape[:-1] + (1,))
    energy = np.concatenate([zeros, np.cumsum(aw**2, axis=-1)], axis=-1)  # energy[k] = sum of the first k
    running_ms = (energy[..., n_win:] - energy[..., :-n_win]) / n_win
    # cumulative sums lose the last bits: a difference can come out a hair below zero
    return _scalar_or_array(np.sqrt(np.maximum(np.max(running_ms, axis=-1), 0.0)))


def crest_factor(a, fs: float, weighting: str, *, discard_s: float = 0.0, method: str = "matched"):
    """Crest factor of the weighted acceleration (ISO 2631-1 6.2.1).

    ``a``, ``fs`` [Hz], ``weighting``, ``discard_s`` [s] and ``method`` as for ``weighted_rms``.

    Returns
    -------
    float or ndarray (signals,)
        max |a_w(t)| / a_w [-] over the evaluated samples; NaN where a_w = 0. ISO 2631-1 takes the basic
        (r.m.s.) method as sufficient up to a crest factor of 9.
    """
    aw, _ = _evaluated(a, fs, weighting, discard_s, method)
    rms = np.sqrt(np.mean(aw**2, axis=-1))
    peak = np.max(np.abs(aw), axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(rms > 0.0, peak / np.where(rms > 0.0, rms, 1.0), np.nan)
    return _scalar_or_array(ratio)


def weighted_measures(a, fs: float, weighting: str, window_s: float = 1.0, *, discard_s: float = 0.0,
                      method: str = "matched") -> dict:
    """a_w, VDV, MTVV and the crest factor of one record from a single pass of the weighting filter.

    Parameters
    ----------
    a, fs, weighting, window_s, discard_s, method
        As for ``mtvv`` (``window_s`` is MTVV's integration time).

    Returns
    -------
    dict
        ``a_w`` [m/s^2], ``vdv`` [m/s^1.75], ``mtvv`` [m/s^2], ``crest_factor`` [-]: each a float for a 1-D
        record or an array (signals,) for a 2-D one, equal to what ``weighted_rms``, ``vdv``, ``mtvv`` and
        ``crest_factor`` return for the same arguments (the same weighted samples and formulas; one filtering
        instead of four).

    Raises
    ------
    ValueError
        As for ``mtvv``.
    """
    aw, fs, n_win = _windowed(a, fs, weighting, window_s, discard_s, method)
    sq = aw**2
    rms = np.sqrt(np.mean(sq, axis=-1))
    energy = np.zeros(aw.shape[:-1] + (aw.shape[-1] + 1,))
    np.cumsum(sq, axis=-1, out=energy[..., 1:])
    # max of (E[k + n] - E[k]) / n taken as max(E[k + n] - E[k]) / n: dividing by n > 0 keeps the order
    running_max = np.max(energy[..., n_win:] - energy[..., :-n_win], axis=-1) / n_win
    peak = np.max(np.abs(aw), axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        crest = np.where(rms > 0.0, peak / np.where(rms > 0.0, rms, 1.0), np.nan)
    return {"a_w": _scalar_or_array(rms),
            "vdv": _scalar_or_array((np.sum(sq * sq, axis=-1) / fs) ** 0.25),
            "mtvv": _scalar_or_array(np.sqrt(np.maximum(running_max, 0.0))),
            "crest_factor": _scalar_or_array(crest)}


def comfort_band(a_w):
    """Likely reaction to a weighted vibration value, per ISO 2631-1:1997 Annex C (public transport).

    Parameters
    ----------
    a_w : float or array_like
        Weighted r.m.s. acceleration [m/s^2], finite and >= 0 (for several axes, the vibration total value
        with its k factors, which the caller forms).

    Returns
    -------
    str or ndarray of str (shape of ``a_w``)
        One of ``COMFORT_LABELS``.

    Raises
    ------
    ValueError
        ``a_w`` negative or not finite.

    Notes
    -----
    Annex C prints overlapping ranges: < 0.315 not uncomfortable; 0.315-0.63 a little uncomfortable;
    0.5-1 fairly uncomfortable; 0.8-1.6 uncomfortable; 1.25-2.5 very uncomfortable; > 2 extremely
    uncomfortable [m/s^2]. In an overlap the more severe reaction is returned, i.e. each band starts at its
    printed lower limit and ends where the next one starts::

        [0, 0.315) [0.315, 0.5) [0.5, 0.8) [0.8, 1.25) [1.25, 2) [2, inf)

    so a value on a limit belongs to the band above it (0.315 is "a little uncomfortable").
    """
    x = np.asarray(a_w, dtype=float)
    if not np.all(np.isfinite(x)) or np.any(x < 0.0):
        bad = x[~(np.isfinite(x) & (x >= 0.0))] if x.ndim else x
        raise ValueError(f"a_w must be finite and >= 0; got {np.ravel(bad)[0]!r}")
    index = np.searchsorted(np.array(COMFORT_LIMITS), x, side="right")
    if index.ndim == 0:
        return COMFORT_LABELS[int(index)]
    return np.array(COMFORT_LABELS, dtype=object)[index]
