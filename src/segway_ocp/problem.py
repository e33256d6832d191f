"""Problem definitions: frozen dataclasses loaded from TOML files in ``problems/``.

A problem holds *what* is solved: the vehicle's physical parameters, its limits, the road spectrum and the
controller weights. *How* it is solved (integrator, step, solver options) is chosen by the jobs.

The TOML layout (every key required unless marked optional; unknown keys are errors)::

    name = "paper"                     # identifier used in results
    description = "..."

    [vehicle]
    m = 1.2        # body (pendulum) mass [kg]
    mw = 0.2       # wheel mass, all wheels together [kg]
    Iw = 2e-5      # wheel inertia about the axle, all wheels together [kg m^2]
    r = 0.032      # wheel radius [m]
    L = 1.0        # axle to body centre of mass [m]
    k = 0.29       # tyre vertical stiffness [N/m]
    c = 0.01       # tyre vertical damping [N s/m]
    g = 9.81       # gravitational acceleration [m/s^2]

    [limits]
    tau_max = 23.5         # |tau| bound, body torque [N m]
    tau_w_max = 23.5       # |tau_w| bound, wheel motor torque [N m]
    fall_angle_deg = 60.0  # |theta| beyond this is a fall [deg]

    [road]
    n0 = 0.1           # ISO 8608 reference spatial frequency [cycles/m]
    w = 2.0            # PSD slope [-]
    n_min = 0.011      # band lower edge [cycles/m]
    n_max = 2.83       # band upper edge [cycles/m]
    [road.classes]     # optional: Gd(n0) per class [m^3]; absent -> the standard's values
    A = 16e-6

    [lqr]
    q = [...]          # diagonal state weights, order x, y, theta, xdot, ydot, thetadot (SI units)
    r = [...]          # diagonal input weights, order tau, tau_w

    [nmpc]
    horizon = 40       # shooting intervals [-]
    dt = 0.02          # sample time [s]
    q = [...]          # stage weights on the state error (6)
    r = [...]          # stage weights on the inputs (2)
    r_rate = [...]     # stage weights on the input increments (2)
    theta_soft_deg = 30.0      # soft pitch bound [deg]
    slack_weight = 1e4         # weight of the soft-bound slacks (linear and quadratic)
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "Vehicle",
    "Limits",
    "RoadSpec",
    "LQRWeights",
    "NMPCSettings",
    "Problem",
    "ProblemError",
    "load_problem",
    "problem_dir",
    "available_problems",
]


class ProblemError(ValueError):
    """A problem file is missing, malformed or holds a value out of range."""


@dataclass(frozen=True, kw_only=True)
class Vehicle:
    """Physical parameters of the cart-inverted-pendulum vehicle (SI units)."""

    m: float  #: body mass [kg]
    mw: float  #: wheel mass, all wheels [kg]
    Iw: float  #: wheel inertia about the axle, all wheels [kg m^2]
    r: float  #: wheel radius [m]
    L: float  #: axle to body centre of mass [m]
    k: float  #: tyre vertical stiffness [N/m]
    c: float  #: tyre vertical damping [N s/m]
    g: float  #: gravitational acceleration [m/s^2]

    @property
    def static_deflection(self) -> float:
        """d0 = (m + mw) g / k [m]: tyre compression at rest on a flat road."""
        return (self.m + self.mw) * self.g / self.k


@dataclass(frozen=True, kw_only=True)
class Limits:
    """Actuator bounds and the fall criterion."""

    tau_max: float  #: |tau| bound [N m]
    tau_w_max: float  #: |tau_w| bound [N m]
    fall_angle_deg: float  #: fall angle [deg]

    @property
    def fall_angle(self) -> float:
        """Fall angle [rad]."""
        return math.radians(self.fall_angle_deg)


@dataclass(frozen=True, kw_only=True)
class RoadSpec:
    """ISO 8608 spectrum settings; ``classes`` overrides the standard's class table when not None."""

    n0: float  #: reference spatial frequency [cycles/m]
    w: float  #: PSD slope [-]
    n_min: float  #: band lower edge [cycles/m]
    n_max: float  #: band upper edge [cycles/m]
    classes: tuple[tuple[str, float], ...] | None = None  #: (class, Gd(n0) [m^3]) pairs


@dataclass(frozen=True, kw_only=True)
class LQRWeights:
    """Diagonal LQR weights: q over (x, y, theta, xdot, ydot, thetadot), r over (tau, tau_w)."""

    q: tuple[float, ...]
    r: tuple[float, ...]


@dataclass(frozen=True, kw_only=True)
class NMPCSettings:
    """NMPC horizon, sample time and weights (see ``segway_ocp.nmpc``)."""

    horizon: int
    dt: float
    q: tuple[float, ...]
    r: tuple[float, ...]
    r_rate: tuple[float, ...]
    theta_soft_deg: float
    slack_weight: float


@dataclass(frozen=True, kw_only=True)
class Problem:
    """A complete problem: vehicle, limits, road spectrum and controller weights."""

    name: str
    description: str
    vehicle: Vehicle
    limits: Limits
    road: RoadSpec
    lqr: LQRWeights
    nmpc: NMPCSettings
    source: str = ""  #: the TOML text the problem was loaded from (kept for result metadata)

    def replace(self, **changes) -> "Problem":
        """A copy with top-level fields replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def with_vehicle(self, **changes) -> "Problem":
        """A copy with vehicle parameters replaced, e.g. ``p.with_vehicle(c=0.0)``."""
        v = dataclasses.replace(self.vehicle, **changes)
        _check_vehicle(v, "<override>")
        return dataclasses.replace(self, vehicle=v)


# ---------------------------------------------------------------------------------------------------------------
# loading and validation

def problem_dir() -> Path:
    """The folder holding the bundled problem files (the repository's ``problems/``)."""
    here = Path(__file__).resolve().parent
    for cand in (here.parents[1] / "problems", here / "problems"):
        if cand.is_dir():
            return cand
    return here.parents[1] / "problems"


def available_problems() -> list[str]:
    """Names of the bundled problems."""
    return sorted(p.stem for p in problem_dir().glob("*.toml"))


_POSITIVE = "a finite number > 0"
_NONNEG = "a finite number >= 0"

_SCHEMA = {
    "vehicle": {"m": _POSITIVE, "mw": _POSITIVE, "Iw": _POSITIVE, "r": _POSITIVE, "L": _POSITIVE,
                "k": _POSITIVE, "c": _NONNEG, "g": _POSITIVE},
    "limits": {"tau_max": _POSITIVE, "tau_w_max": _POSITIVE, "fall_angle_deg": "a number in (0, 180]"},
    "road": {"n0": _POSITIVE, "w": _POSITIVE, "n_min": _POSITIVE, "n_max": _POSITIVE},
    "lqr": {"q": "6 finite numbers >= 0", "r": "2 finite numbers > 0"},
    "nmpc": {"horizon": "an integer >= 1", "dt": _POSITIVE, "q": "6 finite numbers >= 0",
             "r": "2 finite numbers >= 0", "r_rate": "2 finite numbers >= 0",
             "theta_soft_deg": "a number in (0, 180]", "slack_weight": _POSITIVE},
}
_OPTIONAL = {"road": {"classes"}}
_TOP = {"name", "description", "vehicle", "limits", "road", "lqr", "nmpc"}


def _err(file: str, key: str, value, allowed: str) -> ProblemError:
    return ProblemError(f"{file}: {key} = {value!r} is not allowed; expected {allowed}")


def _number(file: str, key: str, value, allowed: str, *, lo=None, lo_open=True, hi=None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _err(file, key, value, allowed)
    x = float(value)
    if not math.isfinite(x):
        raise _err(file, key, value, allowed)
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise _err(file, key, value, allowed)
    if hi is not None and x > hi:
        raise _err(file, key, value, allowed)
    return x


def _vector(file: str, key: str, value, n: int, allowed: str, *, positive: bool) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n:
        raise _err(file, key, value, allowed)
    return tuple(_number(file, key, v, allowed, lo=0.0, lo_open=positive) for v in value)


def _check_vehicle(v: Vehicle, file: str) -> None:
    for f in dataclasses.fields(v):
        allowed = _SCHEMA["vehicle"][f.name]
        _number(file, f"vehicle.{f.name}", getattr(v, f.name), allowed, lo=0.0, lo_open=allowed == _POSITIVE)


def _parse(data: dict, file: str, text: str) -> Problem:
    unknown = set(data) - _TOP
    if unknown:
        k = sorted(unknown)[0]
        raise ProblemError(f"{file}: unknown key {k!r}; allowed top-level keys: {', '.join(sorted(_TOP))}")
    for key in ("name", "description"):
        if key not in data:
            raise ProblemError(f"{file}: missing key {key!r} (a string)")
        if not isinstance(data[key], str):
            raise _err(file, key, data[key], "a string")
    sections = {}
    for sec, fields in _SCHEMA.items():
        if sec not in data:
            raise ProblemError(f"{file}: missing table [{sec}] with keys {', '.join(fields)}")
        tab = data[sec]
        if not isinstance(tab, dict):
            raise _err(file, sec, tab, f"a table with keys {', '.join(fields)}")
        allowed_keys = set(fields) | _OPTIONAL.get(sec, set())
        for k in tab:
            if k not in allowed_keys:
                raise ProblemError(f"{file}: unknown key '{sec}.{k}'; allowed in [{sec}]: "
                                   f"{', '.join(sorted(allowed_keys))}")
        for k in fields:
            if k not in tab:
                raise ProblemError(f"{file}: missing key '{sec}.{k}' ({fields[k]})")
        sections[sec] = tab

    veh = {k: _number(file, f"vehicle.{k}", sections["vehicle"][k], a, lo=0.0, lo_open=a == _POSITIVE)
           for k, a in _SCHEMA["vehicle"].items()}
    lim = sections["limits"]
    limits = Limits(
        tau_max=_number(file, "limits.tau_max", lim["tau_max"], _POSITIVE, lo=0.0),
        tau_w_max=_number(file, "limits.tau_w_max", lim["tau_w_max"], _POSITIVE, lo=0.0),
        fall_angle_deg=_number(file, "limits.fall_angle_deg", lim["fall_angle_deg"], "a number in (0, 180]",
                               lo=0.0, hi=180.0),
    )
    rd = sections["road"]
    road_vals = {k: _number(file, f"road.{k}", rd[k], _POSITIVE, lo=0.0) for k in _SCHEMA["road"]}
    if road_vals["n_min"] >= road_vals["n_max"]:
        raise _err(file, "road.n_min", rd["n_min"], f"a number below road.n_max = {rd['n_max']}")
    classes = None
    if "classes" in rd:
        tab = rd["classes"]
        if not isinstance(tab, dict) or not tab:
            raise _err(file, "road.classes", tab, "a table of class letters A-H to Gd(n0) [m^3]")
        pairs = []
        for cls, val in tab.items():
            if cls not in "ABCDEFGH" or len(cls) != 1:
                raise ProblemError(f"{file}: unknown road class 'road.classes.{cls}'; allowed: A B C D E F G H")
            pairs.append((cls, _number(file, f"road.classes.{cls}", val, _POSITIVE, lo=0.0)))
        classes = tuple(sorted(pairs))
    lq = sections["lqr"]
    lqr = LQRWeights(q=_vector(file, "lqr.q", lq["q"], 6, _SCHEMA["lqr"]["q"], positive=False),
                     r=_vector(file, "lqr.r", lq["r"], 2, _SCHEMA["lqr"]["r"], positive=True))
    nm = sections["nmpc"]
    hz = nm["horizon"]
    if isinstance(hz, bool) or not isinstance(hz, int) or hz < 1:
        raise _err(file, "nmpc.horizon", hz, "an integer >= 1")
    nmpc = NMPCSettings(
        horizon=hz,
        dt=_number(file, "nmpc.dt", nm["dt"], _POSITIVE, lo=0.0),
        q=_vector(file, "nmpc.q", nm["q"], 6, _SCHEMA["nmpc"]["q"], positive=False),
        r=_vector(file, "nmpc.r", nm["r"], 2, _SCHEMA["nmpc"]["r"], positive=False),
        r_rate=_vector(file, "nmpc.r_rate", nm["r_rate"], 2, _SCHEMA["nmpc"]["r_rate"], positive=False),
        theta_soft_deg=_number(file, "nmpc.theta_soft_deg", nm["theta_soft_deg"], "a number in (0, 180]",
                               lo=0.0, hi=180.0),
        slack_weight=_number(file, "nmpc.slack_weight", nm["slack_weight"], _POSITIVE, lo=0.0),
    )
    return Problem(name=data["name"], description=data["description"], vehicle=Vehicle(**veh), limits=limits,
                   road=RoadSpec(**road_vals, classes=classes), lqr=lqr, nmpc=nmpc, source=text)


def load_problem(name_or_path: str | Path) -> Problem:
    """Load a problem by bundled name (``"paper"``, ``"transporter"``) or from a TOML file path.

    Raises
    ------
    ProblemError
        The file does not exist, is not valid TOML, or a key is unknown, missing, of the wrong type or out of
        range; the message names the file, the key, the value and what is allowed.
    """
    if isinstance(name_or_path, Problem):
        return name_or_path
    s = str(name_or_path)
    path = Path(s)
    if not (s.endswith(".toml") or path.is_file()):
        path = problem_dir() / f"{s}.toml"
        if not path.is_file():
            raise ProblemError(f"problem {s!r} not found; bundled problems: {', '.join(available_problems())} "
                               "(or give a path to a .toml file)")
    if not path.is_file():
        raise ProblemError(f"problem file {s!r} not found")
    text = path.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(f"{path.name}: not valid TOML: {exc}") from None
    return _parse(data, path.name, text)
