"""Road profiles: ISO 8608 random roads by harmonic synthesis, and simple test roads.

A road is a function of distance s [m]. It is stored as heights and slopes on a uniform periodic grid
(``ds`` apart, period ``period``) and read by linear interpolation of both tables, the same way in numpy
(``height``, ``slope``) and in CasADi (``casadi_function``, and the parametric interpolant the simulator uses),
so the plant, the analyses and the NMPC preview see one and the same road.

Notes
-----
ISO 8608 displacement PSD (SPEC section 3): Gd(n) = Gd(n0) (n / n0)^-w over n_min <= n <= n_max.
Synthesis: yr(s) = sum_k sqrt(2 Gd(n_k) dn) cos(2 pi n_k s + phi_k) with n_k = k / period, dn = 1 / period and
independent uniform phases phi_k drawn from ``numpy.random.default_rng(seed)``. On the grid this sum is evaluated
exactly by one inverse real FFT (and its derivative, the slope, by another), so a profile of 10^5 points costs
milliseconds. Each harmonic has variance Gd(n_k) dn, so the one-sided PSD of the profile is Gd.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .problem import Problem

__all__ = ["ISO8608_CLASSES", "ISO8608_N0", "ISO8608_W", "ISO8608_BAND", "Road", "class_table",
           "RoadError", "DEFAULT_DS", "road_bank"]

#: the standard's geometric-mean Gd(n0) per class [m^3] (SPEC section 3)
ISO8608_CLASSES = {c: 16e-6 * 4**i for i, c in enumerate("ABCDEFGH")}
ISO8608_N0 = 0.1  # [cycles/m]
ISO8608_W = 2.0
ISO8608_BAND = (0.011, 2.83)  # [cycles/m]
DEFAULT_DS = 0.01  # grid step [m]: 35 points per shortest ISO wavelength (0.35 m)


class RoadError(ValueError):
    """An invalid road request (class, length, step, seed)."""


def class_table(problem: Problem | None) -> dict[str, float]:
    """Gd(n0) per class [m^3] for a problem: its own table if it has one, else the standard's."""
    if problem is not None and problem.road.classes is not None:
        return dict(problem.road.classes)
    return dict(ISO8608_CLASSES)


@dataclass(frozen=True, eq=False)
class Road:
    """A road profile on a periodic uniform grid.

    Attributes
    ----------
    s : ndarray (n + 1,)
        Grid [m], ``s[0] = 0``, ``s[-1] = period``.
    heights, slopes : ndarray (n + 1,)
        yr [m] and d yr / ds [-] on the grid (``heights[-1] == heights[0]``).
    label : str
        Description, e.g. ``"ISO 8608 class H, Gd(n0) = 4.096e-03 m^3, seed 0"``.
    meta : dict
        Class, Gd(n0), w, band, seed, period.
    """

    s: np.ndarray
    heights: np.ndarray
    slopes: np.ndarray
    label: str = ""
    meta: dict = field(default_factory=dict)

    # ----------------------------------------------------------------------------------------------------------
    # construction

    @classmethod
    def iso8608(cls, road_class: str, length: float, seed: int = 0, *, problem: Problem | None = None,
                ds: float = DEFAULT_DS) -> "Road":
        """An ISO 8608 random road of class ``road_class`` ('A'-'H'), at least ``length`` metres long.

        The class table comes from ``problem`` (its own table, e.g. the seed's A/D/H for ``paper``) or the
        standard. The profile is periodic with period >= max(length, 1 / n_min); beyond it, it repeats.
        """
        table = class_table(problem)
        if not isinstance(road_class, str) or road_class.upper() not in table:
            where = f"problem {problem.name!r}" if problem is not None else "ISO 8608"
            raise RoadError(f"road class {road_class!r} is not allowed; {where} has classes "
                            f"{', '.join(sorted(table))}")
        road_class = road_class.upper()
        spec = problem.road if problem is not None else None
        n0 = spec.n0 if spec else ISO8608_N0
        w = spec.w if spec else ISO8608_W
        n_min, n_max = (spec.n_min, spec.n_max) if spec else ISO8608_BAND
        gd0 = table[road_class]
        return cls.spectrum(gd0, length, seed, n0=n0, w=w, band=(n_min, n_max), ds=ds,
                            label=f"ISO 8608 class {road_class}, Gd(n0) = {gd0:.3e} m^3, seed {seed}",
                            meta={"class": road_class})

    @classmethod
    def spectrum(cls, gd0: float, length: float, seed: int = 0, *, n0: float = ISO8608_N0,
                 w: float = ISO8608_W, band: tuple[float, float] = ISO8608_BAND, ds: float = DEFAULT_DS,
                 label: str = "", meta: dict | None = None) -> "Road":
        """A random road with PSD gd0 (n / n0)^-w over ``band`` (harmonic synthesis, module notes)."""
        _check_length(length, ds)
        if not (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0):
            raise RoadError(f"seed = {seed!r} is not allowed; expected an integer >= 0")
        if not (math.isfinite(gd0) and gd0 > 0):
            raise RoadError(f"Gd(n0) = {gd0!r} is not allowed; expected a finite number > 0 [m^3]")
        n_min, n_max = band
        if not (0 < n_min < n_max < 0.5 / ds):
            raise RoadError(f"band = {band!r} is not allowed; expected 0 < n_min < n_max < 1/(2 ds) = "
                            f"{0.5 / ds:g} cycles/m")
        period_min = max(float(length), 1.0 / n_min)
        n = int(math.ceil(period_min / ds))
        n += n % 2  # even number of grid intervals
        period = n * ds
        k = np.arange(n // 2 + 1)
        nk = k / period
        inband = (nk >= n_min) & (nk <= n_max)
        dn = 1.0 / period
        amp = np.zeros(k.size)
        amp[inband] = np.sqrt(2.0 * gd0 * (nk[inband] / n0) ** (-w) * dn)
        rng = np.random.default_rng(int(seed))
        phase = np.zeros(k.size)
        phase[inband] = rng.uniform(0.0, 2.0 * np.pi, size=int(inband.sum()))
        # y_j = sum_k amp_k cos(2 pi k j / n + phi_k) = irfft(X) with X_k = (n / 2) amp_k exp(i phi_k)
        X = 0.5 * n * amp * np.exp(1j * phase)
        h = np.fft.irfft(X, n=n)
        sl = np.fft.irfft(X * (2j * np.pi * nk), n=n)
        m = dict(meta or {})
        m.update({"Gd_n0_m3": gd0, "n0": n0, "w": w, "band": [n_min, n_max], "seed": int(seed),
                  "period_m": period, "ds_m": ds, "harmonics": int(inband.sum())})
        return cls._from_periodic(h, sl, ds, label or f"random road, Gd(n0) = {gd0:.3e} m^3, seed {seed}", m)

    @classmethod
    def flat(cls, length: float = 100.0, *, ds: float = DEFAULT_DS) -> "Road":
        """A flat road (yr = 0)."""
        _check_length(length, ds)
        n = int(math.ceil(length / ds))
        return cls._from_periodic(np.zeros(n), np.zeros(n), ds, "flat", {"period_m": n * ds, "ds_m": ds})

    @classmethod
    def sine(cls, amplitude: float, wavelength: float, length: float, *, ds: float = DEFAULT_DS) -> "Road":
        """yr = amplitude sin(2 pi s / wavelength); the period is rounded to whole wavelengths."""
        _check_length(length, ds)
        if not (math.isfinite(wavelength) and wavelength > 2 * ds):
            raise RoadError(f"wavelength = {wavelength!r} is not allowed; expected a number > 2 ds = {2 * ds:g} m")
        waves = max(1, int(round(length / wavelength)))
        n = int(round(waves * wavelength / ds))
        dsx = waves * wavelength / n
        s = np.arange(n) * dsx
        kx = 2 * np.pi / wavelength
        return cls._from_periodic(amplitude * np.sin(kx * s), amplitude * kx * np.cos(kx * s), dsx,
                                  f"sine, amplitude {amplitude:g} m, wavelength {wavelength:g} m",
                                  {"period_m": n * dsx, "ds_m": dsx})

    @classmethod
    def from_samples(cls, s: np.ndarray, heights: np.ndarray, *, label: str = "samples") -> "Road":
        """A road through given heights on a uniform grid; slopes of the piecewise-linear profile.

        The profile is taken as periodic over ``s[-1] - s[0]`` (make the ends meet for a smooth wrap).
        """
        s = np.asarray(s, dtype=float)
        h = np.asarray(heights, dtype=float)
        if s.ndim != 1 or s.shape != h.shape or s.size < 3:
            raise RoadError("from_samples needs 1-D s and heights of the same length >= 3")
        d = np.diff(s)
        if not (np.all(np.isfinite(h)) and np.all(d > 0) and np.allclose(d, d[0], rtol=1e-9)):
            raise RoadError("from_samples needs a uniform increasing grid s and finite heights")
        sl = np.gradient(h, d[0])
        return cls(s=s - s[0], heights=h.copy(), slopes=sl, label=label,
                   meta={"period_m": s[-1] - s[0], "ds_m": d[0]})

    @classmethod
    def _from_periodic(cls, h, sl, ds, label, meta) -> "Road":
        n = h.size
        s = np.arange(n + 1) * ds
        return cls(s=s, heights=np.append(h, h[0]), slopes=np.append(sl, sl[0]), label=label, meta=meta)

    # ----------------------------------------------------------------------------------------------------------
    # evaluation

    @property
    def period(self) -> float:
        """Period of the profile [m]."""
        return float(self.s[-1] - self.s[0])

    @property
    def ds(self) -> float:
        """Grid step [m]."""
        return float(self.s[1] - self.s[0])

    def _wrap(self, s):
        s = np.asarray(s, dtype=float)
        return np.mod(s, self.period)

    def height(self, s) -> np.ndarray:
        """Road height yr(s) [m], vectorised over s [m]."""
        return np.interp(self._wrap(s), self.s, self.heights)

    def slope(self, s) -> np.ndarray:
        """Road slope d yr / ds (s) [-], vectorised over s [m]."""
        return np.interp(self._wrap(s), self.s, self.slopes)

    def rms(self) -> float:
        """RMS height over one period [m]."""
        return float(np.sqrt(np.mean(self.heights[:-1] ** 2)))

    def grid_key(self) -> tuple:
        """Roads with equal keys share a grid and can be stacked in one ``road_bank``."""
        return (self.s.size, round(self.ds, 12))

    def casadi_function(self) -> ca.Function:
        """``road(s) -> [yr, yr']`` as a CasADi Function with this road's data embedded (periodic wrap).

        Usable inside symbolic expressions (SX or MX), e.g. for a preview at predicted positions.
        """
        bank = road_bank([self])
        s = ca.SX.sym("s")
        return ca.Function("road", [s], [bank(s, 0, 1)], ["s"], ["road"])


def road_bank(roads) -> ca.Function:
    """One CasADi lookup over several roads on a common grid: ``bank(s, j, a) -> a [yr, yr']`` of ``roads[j]``.

    The tables are embedded as constants (a linear interpolant with O(1) equidistant lookup), so a compiled
    simulator carries them without copying; ``j`` selects a road and ``a`` scales it. ISO 8608 roads of one
    seed differ between classes only by the factor sqrt(Gd_class / Gd_ref), so a bank of one class's roads
    serves every class through ``a``.
    """
    roads = list(roads)
    if not roads:
        raise RoadError("road_bank needs at least one road")
    key = roads[0].grid_key()
    if any(r.grid_key() != key for r in roads):
        raise RoadError("road_bank needs roads on a common grid (same length and ds)")
    npts, ds = roads[0].s.size, roads[0].ds
    period = (npts - 1) * ds
    tab = np.concatenate([np.column_stack([r.heights, r.slopes]) for r in roads]).ravel()
    grid = np.arange(npts * len(roads)) * ds
    interp = ca.interpolant("road_table", "linear", [grid], tab, {"lookup_mode": ["exact"]})
    s = ca.SX.sym("s")
    j = ca.SX.sym("j")
    a = ca.SX.sym("a")
    sw = s - period * ca.floor(s / period) + j * (npts * ds)
    return ca.Function("road_bank", [s, j, a], [a * interp(sw)], ["s", "j", "a"], ["road"])


def _check_length(length, ds):
    if isinstance(length, bool) or not isinstance(length, (int, float, np.floating)) or not (
            math.isfinite(length) and length > 0):
        raise RoadError(f"length = {length!r} is not allowed; expected a finite number > 0 [m]")
    if isinstance(ds, bool) or not isinstance(ds, (int, float, np.floating)) or not (
            math.isfinite(ds) and 0 < ds <= 0.1):
        raise RoadError(f"ds = {ds!r} is not allowed; expected a number in (0, 0.1] [m]")
