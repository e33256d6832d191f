"""What the vehicle's sensors read (SPEC section 8): the IMU's gyro and accelerometer from the model, the wheel
encoder's counts, and their noise and bias drawn from a run's seed.

The IMU sits on the body axis at ``height`` h above the axle: p = (x + h sin theta, y + h cos theta). Its
accelerometer reads the specific force f = p'' - g_vec (g_vec = (0, -g)) in the body frame (2 axes)::

    p''    = (x'' + h (theta'' cos theta - theta'^2 sin theta),  y'' - h (theta'' sin theta + theta'^2 cos theta))
    f_fwd  = f . (cos theta, -sin theta)     (across the body axis, positive forward when upright)
    f_up   = f . (sin theta,  cos theta)     (along the body axis, +g at rest upright)

with (x'', y'', theta'') the model's accelerations (``model.ode``: not typed here). The gyro reads theta' plus its
bias; the encoder the wheel's angle relative to the body, phi - theta, in whole counts.

Noise (Allan-variance conventions): a white noise of density N [unit/sqrt(Hz)] averaged over a sample of dt [s]
has the standard deviation N / sqrt(dt); a rate random walk K [unit/sqrt(s)] moves the bias by K sqrt(dt) per
sample. Every draw comes from ``noise_stream(seed, n, dt, spec)``: the same seed gives the same noise.

``load_sensing("default")`` reads ``problems/sensors/default.toml`` (each number with its source); ``"ideal"``
is None: the controllers read the exact state (every result before SPEC section 8). The scanner: ``scanned_road``
(the road as one scan of a run reports it: the NMPC's preview reads it) and ``scanner_reach`` (how far ahead it
reaches now); with ``ride_height_rate`` it also measures the wheel's height above the road (``estimator``).
``sample.build_loop(..., sensing=)`` puts them and the EKF into the one closed-loop sample.
"""

from __future__ import annotations

import math
import tomllib
import zlib
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .model import ode
from .problem import Problem, ProblemError, problem_dir
from .road import Road

__all__ = ["Gyro", "Accelerometer", "Encoder", "Scanner", "Sensing", "load_sensing", "available_sensing", "imu",
           "encoder_counts", "noise_stream", "scanned_road", "scanner_reach", "G_STANDARD"]

G_STANDARD = 9.80665  #: standard gravity [m/s^2], the unit "g" of accelerometer datasheets


@dataclass(frozen=True)
class Gyro:
    """The gyro: pitch rate noise, bias and range (SI: rad/s)."""

    noise_density: float  #: [rad/s/sqrt(Hz)]
    bias_sigma: float  #: turn-on bias, standard deviation [rad/s]
    bias_walk: float  #: rate random walk [rad/s/sqrt(s)]
    range: float  #: full scale [rad/s]


@dataclass(frozen=True)
class Accelerometer:
    """The accelerometer: noise, per-axis bias, range [m/s^2] and mounting height [m]."""

    noise_density: float  #: [m/s^2/sqrt(Hz)]
    bias_sigma: float  #: per axis, standard deviation [m/s^2]
    range: float  #: full scale [m/s^2]
    height: float  #: above the axle along the body axis [m]


@dataclass(frozen=True)
class Encoder:
    """The wheel encoder: counts per wheel revolution relative to the body [-]."""

    counts_per_rev: int


@dataclass(frozen=True)
class Scanner:
    """The road scanner: range and spacing [m], height noise [m], latency [s], dropout [-]."""

    range: float  #: [m] ahead of the wheel
    spacing: float  #: [m]
    noise: float  #: height noise, standard deviation [m]
    latency: float  #: [s]
    dropout: float  #: share of points lost [-]
    ride_height_rate: float = 0.0  #: [Hz] frames of the wheel's height above the road it measures (0: none)


@dataclass(frozen=True)
class Sensing:
    """A sensor set (SI inside; the file's units are the datasheets', converted on reading)."""

    name: str
    description: str
    gyro: Gyro
    accelerometer: Accelerometer
    encoder: Encoder
    scanner: Scanner


#: per table: key -> (unit factor to SI, low, high, low inclusive); the file's units are in its comments
_DEG = math.pi / 180.0
_FIELDS = {
    "gyro": {"noise_density": (_DEG, 0.0, 10.0, True), "bias_sigma": (_DEG, 0.0, 100.0, True),
             "bias_walk": (_DEG, 0.0, 10.0, True), "range": (_DEG, 0.0, 1e5, False)},
    "accelerometer": {"noise_density": (G_STANDARD, 0.0, 1.0, True), "bias_sigma": (G_STANDARD, 0.0, 10.0, True),
                      "range": (G_STANDARD, 0.0, 1e3, False), "height": (1.0, -10.0, 10.0, True)},
    "encoder": {"counts_per_rev": (1.0, 1.0, 1e9, True)},
    "scanner": {"range": (1.0, 0.0, 100.0, False), "spacing": (1.0, 0.0, 10.0, False),
                "noise": (1.0, 0.0, 1.0, True), "latency": (1.0, 0.0, 10.0, True), "dropout": (1.0, 0.0, 1.0, True),
                "ride_height_rate": (1.0, 0.0, 1e4, True)},
}
_OPTIONAL = {"ride_height_rate"}  #: keys a file may leave out (their dataclass default)
_CLASSES = {"gyro": Gyro, "accelerometer": Accelerometer, "encoder": Encoder, "scanner": Scanner}


def sensing_dir() -> Path:
    """The folder of the bundled sensor files (``problems/sensors``)."""
    return problem_dir() / "sensors"


def available_sensing() -> list[str]:
    """``ideal`` and the names of the bundled sensor files."""
    return ["ideal"] + sorted(p.stem for p in sensing_dir().glob("*.toml"))


def _value(file: str, table: str, key: str, value):
    factor, lo, hi, inc = _FIELDS[table][key]
    allowed = f"a number in {'[' if inc else '('}{lo:g}, {hi:g}]" + (" (an integer)" if key == "counts_per_rev"
                                                                      else "")
    bad = isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value))
    if bad or (value < lo if inc else value <= lo) or value > hi or (key == "counts_per_rev" and
                                                                      float(value) != int(value)):
        raise ProblemError(f"{file}: {table}.{key} = {value!r} is not allowed; expected {allowed}")
    return int(value) if key == "counts_per_rev" else float(value) * factor


def load_sensing(name_or_path: str | Path) -> Sensing | None:
    """The sensor set ``name_or_path`` (a bundled name or a TOML path); None for ``"ideal"``.

    Raises ProblemError (one line: the file, the field, the value and what is allowed) on a missing file, a
    missing or unknown key, or a value out of range."""
    if str(name_or_path) == "ideal":
        return None
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = sensing_dir() / f"{name_or_path}.toml"
    file = path.name
    if not path.is_file():
        if Path(name_or_path).suffix == ".toml":
            raise ProblemError(f"sensing = {str(name_or_path)!r}: no such file")
        raise ProblemError(f"sensing = {str(name_or_path)!r} is not allowed; expected "
                           f"{', '.join(available_sensing())} or the path of a .toml file")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ProblemError(f"{file}: not valid TOML ({e})") from None
    if str(data.get("name", path.stem)) == "ideal":
        raise ProblemError(f"{file}: name = 'ideal' is not allowed; expected another name ('ideal' means no sensors)")
    unknown = set(data) - set(_FIELDS) - {"name", "description"}
    if unknown:
        raise ProblemError(f"{file}: table {sorted(unknown)[0]!r} is not allowed; expected {', '.join(_FIELDS)}")
    parts = {}
    for table, fields in _FIELDS.items():
        tab = data.get(table)
        if not isinstance(tab, dict):
            raise ProblemError(f"{file}: [{table}] is missing; expected a table with {', '.join(fields)}")
        extra = set(tab) - set(fields)
        if extra:
            raise ProblemError(f"{file}: {table}.{sorted(extra)[0]} is not allowed; expected {', '.join(fields)}")
        missing = [k for k in fields if k not in tab and k not in _OPTIONAL]
        if missing:
            raise ProblemError(f"{file}: {table}.{missing[0]} is missing")
        parts[table] = _CLASSES[table](**{k: _value(file, table, k, tab[k]) for k in fields if k in tab})
    return Sensing(name=str(data.get("name", path.stem)), description=str(data.get("description", "")), **parts)


def imu(problem: Problem, height: float, contact: str = "switching", *, parametric: bool = False) -> ca.Function:
    """``imu(x, u, road) -> (gyro, f_body)``: the pitch rate [rad/s] and the specific force (2: across and along
    the body axis) [m/s^2] of an IMU ``height`` [m] above the axle, exact (no noise, no bias), from
    ``model.ode(problem, contact)``'s accelerations (module notes). ``parametric``: a fourth input p, the plant's
    parameters (``model.params``: a run's own vehicle, its own g)."""
    f = ode(problem, contact, parametric=parametric)
    x, u, rd = ca.SX.sym("x", f.size1_in(0)), ca.SX.sym("u", 2), ca.SX.sym("road", 2)
    p = [ca.SX.sym("p", f.size1_in(3))] if parametric else []
    acc = f(x, u, rd, *p)
    xdd, ydd, thdd = acc[3], acc[4], acc[5]
    th, thd = x[2], x[5]
    g = p[0][7] if parametric else problem.vehicle.g
    s, c = ca.sin(th), ca.cos(th)
    ax = xdd + height * (thdd * c - thd**2 * s)
    ay = ydd - height * (thdd * s + thd**2 * c) + g
    spec = ca.vertcat(ax * c - ay * s, ax * s + ay * c)
    return ca.Function("imu", [x, u, rd, *p], [thd, spec], ["x", "u", "road", *(["p"] if p else [])],
                       ["gyro", "f_body"])


def encoder_counts(angle, counts_per_rev: int) -> np.ndarray:
    """Whole counts of a relative angle [rad] (floor: an incremental encoder's count since zero)."""
    return np.floor(np.asarray(angle, dtype=float) * (counts_per_rev / (2 * math.pi))).astype(np.int64)


def noise_stream(seed: int, n: int, dt: float, sensing: Sensing) -> dict:
    """The noise of ``n`` samples of ``dt`` [s] for the run ``seed``: ``gyro`` (white noise plus the bias, its
    turn-on value and random walk, [rad/s]), ``gyro_bias`` (the bias alone), ``accel`` (2 x n, white noise plus a
    constant bias per axis [m/s^2]), ``encoder`` (n: the error of the encoder's rate [rad/s], a count difference
    over a sample: q (f_k - f_(k+1)) / dt with the fractional counts f uniform on [0, 1), q = 2 pi / counts; its
    variance q^2 / (6 dt^2), correlated -1/2 with the next sample's), ``ride_height`` (n: the scanner's height noise
    [m], read by a filter only at its ride-height frames). A function of (seed, n, dt, sensing) only: PCG64 seeded by (seed, the CRC-32
    of "sensors"), so it does not share a stream with the other draws of a run."""
    if n < 0 or not dt > 0:
        raise ValueError(f"n = {n}, dt = {dt} is not allowed; expected n >= 0 and dt > 0 [s]")
    rng = np.random.Generator(np.random.PCG64([int(seed), zlib.crc32(b"sensors")]))
    gy, ac = sensing.gyro, sensing.accelerometer
    bias = gy.bias_sigma * rng.standard_normal() + np.concatenate(
        [[0.0], np.cumsum(gy.bias_walk * math.sqrt(dt) * rng.standard_normal(max(n - 1, 0)))])[:n]
    white = gy.noise_density / math.sqrt(dt) * rng.standard_normal(n)
    accel = (ac.bias_sigma * rng.standard_normal((2, 1)) +
             ac.noise_density / math.sqrt(dt) * rng.standard_normal((2, n)))
    q = 2 * math.pi / sensing.encoder.counts_per_rev
    frac = rng.random(n + 1)  # drawn after the others: their streams do not depend on the encoder
    ride = sensing.scanner.noise * rng.standard_normal(n)  # last: the others' streams do not depend on it
    return {"gyro": bias + white, "gyro_bias": bias, "accel": accel, "encoder": q / dt * (frac[:-1] - frac[1:]),
            "ride_height": ride}


def scanner_reach(sensing: Sensing, speed: float) -> float:
    """How far ahead of the wheel the scanned road reaches now [m]: the range, less the distance covered at
    ``speed`` [m/s] during the latency (the latest scan was taken that long ago), at least 0."""
    return max(0.0, sensing.scanner.range - abs(float(speed)) * sensing.scanner.latency)


def scanned_road(road: Road, scale: float, seed: int, sensing: Sensing) -> Road:
    """The road as the scanner reports it, on ``road``'s grid: ``scale`` [-] times its heights sampled every
    ``spacing`` metres, each with the height noise (standard deviation ``noise``) and lost with the probability
    ``dropout`` (a lost point: the line between the kept ones around it), through the points linearly; slopes by
    ``numpy.gradient`` (so they carry the noise: about sqrt(2) noise / spacing). One scan per run, from its
    ``seed`` (PCG64 with the CRC-32 of "scanner": its own stream)."""
    sc = sensing.scanner
    rng = np.random.Generator(np.random.PCG64([int(seed), zlib.crc32(b"scanner")]))
    period = float(road.s[-1])
    n = max(3, int(round(period / sc.spacing)))
    pts = np.arange(n) * (period / n)
    h = scale * np.asarray(road.height(pts), float) + sc.noise * rng.standard_normal(n)
    keep = rng.random(n) >= sc.dropout
    keep[0] = True
    kp, kh = pts[keep], h[keep]
    ext_s, ext_h = np.concatenate([kp - period, kp, kp + period]), np.concatenate([kh, kh, kh])
    heights = np.interp(road.s, ext_s, ext_h)
    heights[-1] = heights[0]
    return Road.from_samples(road.s, heights, label=f"{road.label}, scanned (seed {seed})")
