"""Road profiles: ISO 8608 random roads by harmonic synthesis, obstacles, the wheel's envelope, test roads.

A road is a function of distance s [m]. It is stored as heights h_i and slopes m_i on a uniform periodic grid
(``ds`` apart, period ``period``) and read by one cubic Hermite spline through both: on [s_i, s_i+1] with
t = (s - s_i) / ds,

    yr(s)  = c0 + c1 t + c2 t^2 + c3 t^3,      yr'(s) = (c1 + 2 c2 t + 3 c3 t^2) / ds,
    c0 = h_i, c1 = ds m_i, c2 = 3 (h_i+1 - h_i) - ds (2 m_i + m_i+1), c3 = 2 (h_i - h_i+1) + ds (m_i + m_i+1).

The slope returned is the exact derivative of the height returned (so the ``gradient`` tyre law conserves
energy, ``model``), the profile is C1, exact for cubics, and the lookup is index arithmetic on the uniform grid
(i = floor(s / ds), no search). numpy (``height``, ``slope``) and CasADi (``casadi_function``, ``road_bank``,
which reads the per-interval coefficients c0..c3 through a linear interpolant evaluated at integer indices)
evaluate the same coefficients by the same formula, so the plant, the analyses and the NMPC preview see one
and the same road (to rounding).

Lead-in (SPEC section 3a). ISO and obstacle roads are faded in over the first ``lead_in`` metres (default 5 m)
by the raised-cosine window w(s) = (1 - cos(pi s / lead_in)) / 2, and, because the profile is periodic, faded
out the same way over the last ``lead_in`` metres, so height and slope are 0 at s = 0 and continuous across
the period (height w h, slope w' h + w h', exact at the nodes). A run can start at the flat-road
equilibrium x0 = [0, 0, theta0, v, 0, 0]. ``lead_in = 0`` disables the window (the raw profile).

Obstacles (SPEC section 3a), on a flat road: ``bump:H:L`` (raised cosine H (1 - cos(2 pi (s - s0) / L)) / 2),
``pothole:D:L`` (the same dip of depth D), ``curb:H`` (a step up of H at the grid node nearest s0, node
slopes 0, so the spline rises over one grid step). They start at s0 = lead_in + ``OBSTACLE_GAP`` (5 m), i.e.
at 10 m by default. Heights and depths are allowed in (0, 1] m, lengths in [0.05, 50] m (at least five grid
steps). A periodic grid cannot hold a curb that stays up for ever: the curb stays up to the fade-out, which
lowers it smoothly over the last ``lead_in`` metres of the period; make the road at least as long as the run.

Wheel envelope (SPEC section 3a), applied to every road built for a problem whose ``contact.road_force`` is
``gradient`` (``envelope=False`` skips it; the window is applied before and after it, so the enveloped road
is exactly flat at s = 0 and a curb comes down smoothly before its envelope is taken): the axle height of the lowest circle of radius r that clears the
profile, y_env(s) = max over |s' - s| <= r of [yr(s') + sqrt(r^2 - (s' - s)^2)] - r, evaluated at the grid
nodes for the piecewise-linear profile through the grid heights: the max over the grid vertices within r (a
circle on a corner, slope (s' - s) / sqrt(r^2 - (s' - s)^2)) and over the chords it can rest on (tangent to a
chord of slope m: height line(s) + r (sqrt(1 + m^2) - 1), slope m). The node slopes are those of the winning
contact (the envelope theorem), and the Hermite spline above interpolates them. Vectorised over the nodes, a
loop over the 2 r / ds window offsets. On a smooth road of slope m the envelope lies r (sqrt(1 + m^2) - 1)
above it (geometry, not error); a step of height h < r becomes the arc y = h - r + sqrt(r^2 - d^2) (d the
distance to the step) starting with the slope sqrt(2 r h - h^2) / (r - h).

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
from functools import cached_property

import casadi as ca
import numpy as np

from .problem import Problem

__all__ = ["ISO8608_CLASSES", "ISO8608_N0", "ISO8608_W", "ISO8608_BAND", "Road", "class_table",
           "RoadError", "DEFAULT_DS", "DEFAULT_LEAD_IN", "OBSTACLE_GAP", "OBSTACLE_KINDS", "RoadChoice",
           "parse_road_spec", "road_bank", "envelope"]

#: the standard's geometric-mean Gd(n0) per class [m^3] (SPEC section 3)
ISO8608_CLASSES = {c: 16e-6 * 4**i for i, c in enumerate("ABCDEFGH")}
ISO8608_N0 = 0.1  # [cycles/m]
ISO8608_W = 2.0
ISO8608_BAND = (0.011, 2.83)  # [cycles/m]
DEFAULT_DS = 0.01  # grid step [m]: 35 points per shortest ISO wavelength (0.35 m)
DEFAULT_LEAD_IN = 5.0  # raised-cosine fade-in (and fade-out) length [m] (SPEC section 3a)
OBSTACLE_GAP = 5.0  # flat road between the end of the lead-in and an obstacle [m]
OBSTACLE_KINDS = ("bump", "curb", "pothole")
OBSTACLE_HEIGHT_RANGE = (0.0, 1.0)  # (exclusive, inclusive) bounds of H and D [m]
OBSTACLE_LENGTH_RANGE = (0.05, 50.0)  # inclusive bounds of L [m]


class RoadError(ValueError):
    """An invalid road request (class, obstacle, length, step, seed)."""


def class_table(problem: Problem | None) -> dict[str, float]:
    """Gd(n0) per class [m^3] for a problem: its own table if it has one, else the standard's."""
    if problem is not None and problem.road.classes is not None:
        return dict(problem.road.classes)
    return dict(ISO8608_CLASSES)


# ---------------------------------------------------------------------------------------------------------------
# road specifications as text (shared by the command lines)

@dataclass(frozen=True)
class RoadChoice:
    """A parsed ``--road`` value: an ISO class or an obstacle.

    Attributes
    ----------
    kind : {"iso", "bump", "curb", "pothole"}
    road_class : str or None
        The class letter (``kind == "iso"``).
    height : float or None
        H of a bump or curb, D of a pothole [m] (positive).
    length : float or None
        L of a bump or pothole [m].
    text : str
        The text as given.
    """

    kind: str
    road_class: str | None = None
    height: float | None = None
    length: float | None = None
    text: str = ""

    @property
    def is_obstacle(self) -> bool:
        """True for bump, curb and pothole."""
        return self.kind in OBSTACLE_KINDS


def _road_spec_error(text, letters, problem=None) -> RoadError:
    lo, hi = OBSTACLE_LENGTH_RANGE
    cls = f"a class letter {letters[0]}-{letters[-1]}" if letters == "ABCDEFGH"[:len(letters)] and \
        len(letters) > 2 else f"a class letter ({', '.join(letters)})"
    if problem is not None:
        cls += f" of problem {problem.name!r}"
    return RoadError(f"road {text!r} is not allowed; expected {cls} or bump:H:L, curb:H, pothole:D:L with "
                     f"H, D in (0, {OBSTACLE_HEIGHT_RANGE[1]:g}] m and L in [{lo:g}, {hi:g}] m")


def parse_road_spec(text: str, problem: Problem | None = None) -> RoadChoice:
    """Parse a road given as text: an ISO class letter (``"F"``) or ``bump:H:L``, ``curb:H``, ``pothole:D:L``.

    Parameters
    ----------
    text : str
        The specification; H, D and L in metres (``"curb:0.05"``, ``"bump:0.1:2"``).
    problem : Problem, optional
        Its class table decides which letters are allowed (the standard's A-H without a problem).

    Returns
    -------
    RoadChoice

    Raises
    ------
    RoadError
        One line naming the text and the allowed forms.
    """
    letters = "".join(sorted(class_table(problem)))
    if not isinstance(text, str):
        raise _road_spec_error(text, letters, problem)
    t = text.strip()
    if len(t) == 1 and t.upper() in letters:
        return RoadChoice("iso", road_class=t.upper(), text=text)
    parts = t.lower().split(":")
    nargs = {"bump": 2, "pothole": 2, "curb": 1}
    if parts[0] not in nargs or len(parts) != 1 + nargs[parts[0]]:
        raise _road_spec_error(text, letters, problem)
    try:
        vals = [float(v) for v in parts[1:]]
    except ValueError:
        raise _road_spec_error(text, letters, problem) from None
    h = vals[0]
    if not (math.isfinite(h) and OBSTACLE_HEIGHT_RANGE[0] < h <= OBSTACLE_HEIGHT_RANGE[1]):
        raise _road_spec_error(text, letters, problem)
    length = None
    if len(vals) == 2:
        length = vals[1]
        if not (math.isfinite(length) and OBSTACLE_LENGTH_RANGE[0] <= length <= OBSTACLE_LENGTH_RANGE[1]):
            raise _road_spec_error(text, letters, problem)
    return RoadChoice(parts[0], height=h, length=length, text=text)


# ---------------------------------------------------------------------------------------------------------------
# grid helpers: lead-in window, wheel envelope

def _lead_in_window(s: np.ndarray, period: float, lead_in: float) -> tuple[np.ndarray, np.ndarray]:
    """Raised-cosine fade-in over [0, lead_in] and fade-out over [period - lead_in, period]: w(s), w'(s)."""
    w = np.ones_like(s)
    dw = np.zeros_like(s)
    a = s < lead_in
    w[a] = 0.5 * (1 - np.cos(np.pi * s[a] / lead_in))
    dw[a] = 0.5 * np.pi / lead_in * np.sin(np.pi * s[a] / lead_in)
    b = s > period - lead_in
    z = period - s[b]
    w[b] = 0.5 * (1 - np.cos(np.pi * z / lead_in))
    dw[b] = -0.5 * np.pi / lead_in * np.sin(np.pi * z / lead_in)
    return w, dw


def envelope(heights: np.ndarray, ds: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The wheel's envelope of a periodic profile at its grid nodes (module notes).

    Parameters
    ----------
    heights : ndarray (n,)
        Profile heights at s_i = i ds over one period (without the repeated end point) [m].
    ds : float
        Grid step [m].
    radius : float
        Wheel radius r [m].

    Returns
    -------
    y_env, slope : ndarray (n,)
        The lowest axle height (minus r) of a circle of radius r that clears the piecewise-linear profile [m],
        and its derivative d y_env / ds from the contact that decides it [-].
    """
    h = np.asarray(heights, dtype=float)
    r = float(radius)
    J = int(math.floor(r / ds))
    best = np.full(h.size, -np.inf)
    slope = np.zeros(h.size)
    chord = (np.roll(h, -1) - h) / ds  # slope of the chord from node k to node k + 1
    for j in range(-J - 1, J + 1):
        o = j * ds  # offset of node k = i + j from node i [m]
        hk = np.roll(h, -j)
        if abs(o) < r:  # the circle on the vertex k
            cand = hk + math.sqrt(r * r - o * o) - r
            win = cand > best
            best[win] = cand[win]
            slope[win] = o / math.sqrt(r * r - o * o)
        m = np.roll(chord, -j)  # the circle tangent to the chord k, if the tangent point lies on it
        tp = r * m / np.sqrt(1 + m * m)
        on = (tp >= o) & (tp <= o + ds)
        cand = np.where(on, hk - m * o + r * (np.sqrt(1 + m * m) - 1), -np.inf)
        win = cand > best
        best[win] = cand[win]
        slope[win] = m[win]
    return best, slope


# ---------------------------------------------------------------------------------------------------------------
# the road

@dataclass(frozen=True, eq=False)
class Road:
    """A road profile on a periodic uniform grid, read by a cubic Hermite spline (module notes).

    Attributes
    ----------
    s : ndarray (n + 1,)
        Grid [m], ``s[0] = 0``, ``s[-1] = period``.
    heights, slopes : ndarray (n + 1,)
        yr [m] and d yr / ds [-] at the grid nodes (``heights[-1] == heights[0]``).
    label : str
        Description, e.g. ``"ISO 8608 class H, Gd(n0) = 4.096e-03 m^3, seed 0"``.
    meta : dict
        Class or obstacle, Gd(n0), w, band, seed, period, lead-in, envelope radius.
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
                ds: float = DEFAULT_DS, lead_in: float = DEFAULT_LEAD_IN, envelope: bool | None = None) -> "Road":
        """An ISO 8608 random road of class ``road_class`` ('A'-'H'), at least ``length`` metres long.

        The class table comes from ``problem`` (its own table, e.g. the seed's A/D/H for ``paper``) or the
        standard. The profile is periodic with period >= max(length, 1 / n_min); beyond it, it repeats. It is
        faded in and out over ``lead_in`` metres [m] (0: the raw profile) and, for a problem whose road force
        is ``gradient``, replaced by the wheel's envelope (``envelope=False`` skips it; module notes).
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
        road = cls.spectrum(gd0, length, seed, n0=n0, w=w, band=(n_min, n_max), ds=ds, lead_in=0.0,
                            label=f"ISO 8608 class {road_class}, Gd(n0) = {gd0:.3e} m^3, seed {seed}",
                            meta={"class": road_class})
        _check_lead_in(lead_in, road.period)
        return road._finish(problem, envelope, lead_in)

    @classmethod
    def spectrum(cls, gd0: float, length: float, seed: int = 0, *, n0: float = ISO8608_N0,
                 w: float = ISO8608_W, band: tuple[float, float] = ISO8608_BAND, ds: float = DEFAULT_DS,
                 lead_in: float = DEFAULT_LEAD_IN, label: str = "", meta: dict | None = None) -> "Road":
        """A random road with PSD gd0 (n / n0)^-w over ``band`` (harmonic synthesis, module notes).

        ``gd0`` [m^3], ``length`` [m], ``n0`` and ``band`` [cycles/m], ``ds`` and ``lead_in`` [m].
        """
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
        _check_lead_in(lead_in, period)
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
        return cls._from_periodic(h, sl, ds, label or f"random road, Gd(n0) = {gd0:.3e} m^3, seed {seed}", m,
                                  lead_in=lead_in)

    @classmethod
    def obstacle(cls, spec: "str | RoadChoice", *, problem: Problem | None = None, length: float = 100.0,
                 ds: float = DEFAULT_DS, lead_in: float = DEFAULT_LEAD_IN, envelope: bool | None = None) -> "Road":
        """A discrete obstacle on a flat road: ``"bump:H:L"``, ``"curb:H"`` or ``"pothole:D:L"`` (metres).

        The obstacle starts at s0 = lead_in + ``OBSTACLE_GAP``; the road is at least ``length`` metres long
        and long enough to hold the obstacle and the fade-out [m]. Enveloped for ``gradient`` problems as
        ``iso8608`` is (module notes).
        """
        choice = spec if isinstance(spec, RoadChoice) else parse_road_spec(spec, problem)
        if not choice.is_obstacle:
            raise RoadError(f"road {choice.text!r} is not an obstacle; expected bump:H:L, curb:H or pothole:D:L")
        _check_length(length, ds)
        s0 = float(lead_in) + OBSTACLE_GAP
        extent = choice.length or ds
        n = int(math.ceil(max(float(length), s0 + extent + max(float(lead_in), 0.0) + OBSTACLE_GAP) / ds))
        period = n * ds
        _check_lead_in(lead_in, period)
        s = np.arange(n) * ds
        h = np.zeros(n)
        sl = np.zeros(n)
        H = choice.height
        if choice.kind == "curb":
            h[s >= s[int(round(s0 / ds))]] = H
            label = f"curb {H:g} m high at s = {s0:g} m"
        else:
            sign = 1.0 if choice.kind == "bump" else -1.0
            L = choice.length
            on = (s >= s0) & (s <= s0 + L)
            ph = 2 * np.pi * (s[on] - s0) / L
            h[on] = sign * 0.5 * H * (1 - np.cos(ph))
            sl[on] = sign * np.pi * H / L * np.sin(ph)
            what = "high" if sign > 0 else "deep"
            label = f"{choice.kind} {H:g} m {what}, {L:g} m long, at s = {s0:g} m"
        meta = {"obstacle": choice.kind, "height_m": H, "length_m": choice.length, "start_m": s0,
                "period_m": period, "ds_m": ds}
        road = cls._from_periodic(h, sl, ds, label, meta)
        return road._finish(problem, envelope, lead_in)

    @classmethod
    def from_spec(cls, text: "str | RoadChoice", length: float, seed: int = 0, *, problem: Problem | None = None,
                  ds: float = DEFAULT_DS, lead_in: float = DEFAULT_LEAD_IN,
                  envelope: bool | None = None) -> "Road":
        """The road a ``--road`` value names (``parse_road_spec``): an ISO class or an obstacle road.

        ``length`` [m] is the least road length, ``ds`` [m] the grid step, ``lead_in`` [m] the raised-cosine
        fade-in; ``seed`` picks the ISO realisation; ``envelope`` (default: when the problem uses the gradient
        law) applies the wheel's envelope.
        """
        choice = text if isinstance(text, RoadChoice) else parse_road_spec(text, problem)
        if choice.is_obstacle:
            return cls.obstacle(choice, problem=problem, length=length, ds=ds, lead_in=lead_in, envelope=envelope)
        return cls.iso8608(choice.road_class, length, seed, problem=problem, ds=ds, lead_in=lead_in,
                           envelope=envelope)

    @classmethod
    def flat(cls, length: float = 100.0, *, ds: float = DEFAULT_DS) -> "Road":
        """A flat road (yr = 0) of ``length`` [m] on a grid of step ``ds`` [m]."""
        _check_length(length, ds)
        n = int(math.ceil(length / ds))
        return cls._from_periodic(np.zeros(n), np.zeros(n), ds, "flat", {"period_m": n * ds, "ds_m": ds})

    @classmethod
    def sine(cls, amplitude: float, wavelength: float, length: float, *, ds: float = DEFAULT_DS,
             lead_in: float = 0.0) -> "Road":
        """yr = amplitude sin(2 pi s / wavelength) [m]; the period is rounded to whole wavelengths.

        No lead-in by default (``lead_in = 0``): the periodic-forcing analyses need the pure sine.
        """
        _check_length(length, ds)
        if not (math.isfinite(wavelength) and wavelength > 2 * ds):
            raise RoadError(f"wavelength = {wavelength!r} is not allowed; expected a number > 2 ds = {2 * ds:g} m")
        waves = max(1, int(round(length / wavelength)))
        n = int(round(waves * wavelength / ds))
        dsx = waves * wavelength / n
        _check_lead_in(lead_in, n * dsx)
        s = np.arange(n) * dsx
        kx = 2 * np.pi / wavelength
        return cls._from_periodic(amplitude * np.sin(kx * s), amplitude * kx * np.cos(kx * s), dsx,
                                  f"sine, amplitude {amplitude:g} m, wavelength {wavelength:g} m",
                                  {"period_m": n * dsx, "ds_m": dsx}, lead_in=lead_in)

    @classmethod
    def from_samples(cls, s: np.ndarray, heights: np.ndarray, *, label: str = "samples",
                     slopes: np.ndarray | None = None) -> "Road":
        """A road through given heights on a uniform grid [m]; slopes given or by ``numpy.gradient``.

        The profile is taken as periodic over ``s[-1] - s[0]`` (make the ends meet for a smooth wrap). No
        lead-in is applied.
        """
        s = np.asarray(s, dtype=float)
        h = np.asarray(heights, dtype=float)
        if s.ndim != 1 or s.shape != h.shape or s.size < 3:
            raise RoadError("from_samples needs 1-D s and heights of the same length >= 3")
        d = np.diff(s)
        if not (np.all(np.isfinite(h)) and np.all(d > 0) and np.allclose(d, d[0], rtol=1e-9)):
            raise RoadError("from_samples needs a uniform increasing grid s and finite heights")
        sl = np.gradient(h, d[0]) if slopes is None else np.asarray(slopes, dtype=float)
        if sl.shape != h.shape or not np.all(np.isfinite(sl)):
            raise RoadError("from_samples needs finite slopes of the same length as heights")
        return cls(s=s - s[0], heights=h.copy(), slopes=sl.copy(), label=label,
                   meta={"period_m": s[-1] - s[0], "ds_m": d[0]})

    @classmethod
    def _from_periodic(cls, h, sl, ds, label, meta, *, lead_in: float = 0.0) -> "Road":
        n = h.size
        s = np.arange(n + 1) * ds
        road = cls(s=s, heights=np.append(h, h[0]), slopes=np.append(sl, sl[0]), label=label,
                   meta=dict(meta, lead_in_m=0.0))
        return road.faded(lead_in)

    def faded(self, lead_in: float) -> "Road":
        """This road faded in over [0, lead_in] and out over the last ``lead_in`` metres (module notes) [m].

        The constructors fade after enveloping, so an enveloped road is also exactly flat at s = 0.
        """
        _check_lead_in(lead_in, self.period)
        if lead_in == 0:
            return self
        w, dw = _lead_in_window(self.s[:-1], self.period, float(lead_in))
        h, sl = self.heights[:-1], self.slopes[:-1]
        h, sl = w * h, dw * h + w * sl
        meta = dict(self.meta, lead_in_m=float(lead_in))
        return Road(s=self.s.copy(), heights=np.append(h, h[0]), slopes=np.append(sl, sl[0]), label=self.label,
                    meta=meta)

    def enveloped(self, radius: float) -> "Road":
        """This road replaced by the wheel's envelope for a wheel of radius ``radius`` [m] (module notes)."""
        if not (math.isfinite(radius) and 0 < radius < 0.5 * self.period):
            raise RoadError(f"radius = {radius!r} is not allowed; expected a number in (0, period / 2) m")
        h, sl = envelope(self.heights[:-1], self.ds, radius)
        meta = dict(self.meta, envelope_radius_m=float(radius))
        return Road(s=self.s.copy(), heights=np.append(h, h[0]), slopes=np.append(sl, sl[0]),
                    label=f"{self.label}, wheel envelope r = {radius:g} m", meta=meta)

    def _finish(self, problem: Problem | None, envelope: bool | None, lead_in: float) -> "Road":
        """Fade (and, for ``gradient`` problems, envelope the faded road and fade again: exactly flat at 0)."""
        if envelope is None:
            envelope = problem is not None and problem.contact.road_force == "gradient"
        if envelope and problem is None:
            raise RoadError("envelope = True needs a problem (its wheel radius); or call Road.enveloped(r)")
        road = self.faded(lead_in)
        if not envelope:
            return road
        return road.enveloped(problem.vehicle.r).faded(lead_in)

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

    @cached_property
    def coefficients(self) -> np.ndarray:
        """Hermite coefficients c0..c3 per grid interval (n, 4), in the interval's t = (s - s_i) / ds."""
        h0, h1 = self.heights[:-1], self.heights[1:]
        m0, m1 = self.ds * self.slopes[:-1], self.ds * self.slopes[1:]
        return np.column_stack([h0, m0, 3 * (h1 - h0) - 2 * m0 - m1, 2 * (h0 - h1) + m0 + m1])

    def _locate(self, s):
        s = np.asarray(s, dtype=float)
        n = self.s.size - 1
        sw = s - self.period * np.floor(s / self.period)  # the same arithmetic as road_bank
        u = sw / self.ds
        i = np.minimum(np.floor(u), n - 1)
        return i.astype(int), u - i

    def height(self, s) -> np.ndarray:
        """Road height yr(s) [m], vectorised over s [m]."""
        i, t = self._locate(s)
        c = self.coefficients[i]
        return c[..., 0] + t * (c[..., 1] + t * (c[..., 2] + t * c[..., 3]))

    def slope(self, s) -> np.ndarray:
        """Road slope d yr / ds (s) [-], the exact derivative of ``height``, vectorised over s [m]."""
        i, t = self._locate(s)
        c = self.coefficients[i]
        return (c[..., 1] + t * (2 * c[..., 2] + 3 * t * c[..., 3])) / self.ds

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

    ``s`` [m] (periodic wrap), ``j`` the road's index, ``a`` a scale of the heights [-]. The Hermite
    coefficients of every road are embedded as constants in one linear interpolant over the integer interval
    index j n + i (read at integer points, so it returns the coefficients themselves, O(1) equidistant lookup);
    the spline is evaluated as in ``Road.height``/``Road.slope``. ISO 8608 roads of one seed differ between
    classes only by the factor sqrt(Gd_class / Gd_ref) unless enveloped (the envelope is not linear in the
    height), so a bank of one class's raw roads serves every class through ``a``.
    """
    roads = list(roads)
    if not roads:
        raise RoadError("road_bank needs at least one road")
    key = roads[0].grid_key()
    if any(r.grid_key() != key for r in roads):
        raise RoadError("road_bank needs roads on a common grid (same length and ds)")
    n, ds = roads[0].s.size - 1, roads[0].ds
    period = n * ds
    coef = np.concatenate([r.coefficients for r in roads] + [np.zeros((1, 4))])  # one pad row: no end case
    index = np.arange(coef.shape[0], dtype=float)
    interp = ca.interpolant("road_table", "linear", [index], coef.ravel(), {"lookup_mode": ["exact"]})
    s = ca.SX.sym("s")
    j = ca.SX.sym("j")
    a = ca.SX.sym("a")
    sw = s - period * ca.floor(s / period)
    u = sw / ds
    i = ca.fmin(ca.floor(u), n - 1)
    t = u - i
    c = interp(j * n + i)
    yr = c[0] + t * (c[1] + t * (c[2] + t * c[3]))
    sl = (c[1] + t * (2 * c[2] + 3 * t * c[3])) / ds
    return ca.Function("road_bank", [s, j, a], [a * ca.vertcat(yr, sl)], ["s", "j", "a"], ["road"])


def _check_lead_in(lead_in, period):
    if isinstance(lead_in, bool) or not isinstance(lead_in, (int, float, np.floating)) or not (
            math.isfinite(lead_in) and 0 <= lead_in <= 0.25 * period):
        raise RoadError(f"lead_in = {lead_in!r} is not allowed; expected a number in [0, period / 4 = "
                        f"{0.25 * period:g}] m")


def _check_length(length, ds):
    if isinstance(length, bool) or not isinstance(length, (int, float, np.floating)) or not (
            math.isfinite(length) and length > 0):
        raise RoadError(f"length = {length!r} is not allowed; expected a finite number > 0 [m]")
    if isinstance(ds, bool) or not isinstance(ds, (int, float, np.floating)) or not (
            math.isfinite(ds) and 0 < ds <= 0.1):
        raise RoadError(f"ds = {ds!r} is not allowed; expected a number in (0, 0.1] [m]")
