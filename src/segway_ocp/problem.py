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

    [contact]          # optional table; absent -> road_force = "vertical", traction = "rolling"
    road_force = "gradient"    # "gradient" (the road pushes the wheel back) or "vertical" (the seed's law)
    traction = "slip"          # optional: "rolling" (phi = x / r always, the seed's) or "slip" (SPEC 2b)
    mu = 0.8                   # optional (slip): tyre-road friction coefficient [-]
    slip_stiffness = 15.0      # optional (slip): C_kappa, longitudinal slip stiffness per unit load [-]
    v_low = 0.5                # optional (slip): regularising speed of the slip ratio [m/s]

    [motor]            # optional table; absent -> no envelope beyond |tau_w| <= tau_w_max (SPEC section 2b)
    stall_torque = 200.0   # the motor's stall torque at the wheel, gearing included [N m]
    no_load_speed = 40.0   # its no-load speed at the wheel, relative to the body [rad/s]

    [nmpc]
    horizon = 40       # shooting intervals [-], an integer in [2, 400] (the nmpc --horizon limits)
    dt = 0.02          # sample time [s], a multiple of 0.001 s in [0.001, 0.2] (the nmpc --dt limits)
    q = [...]          # stage weights on the state error (6)
    r = [...]          # stage weights on the inputs (2)
    r_rate = [...]     # stage weights on the input increments (2)
    theta_soft_deg = 30.0      # soft pitch bound [deg]
    slack_weight = 1e4         # weight of the soft-bound slacks (linear and quadratic)

Checks beyond the types (each error names the file, the key, the value and what is allowed):

- the file must be UTF-8 (a byte-order mark at its start is skipped) and TOML however it fails (a nesting too
  deep for the parser included: one line); ``name`` is a plain identifier (letters, digits, ``_`` and ``-``, at most 64
  characters, starting with a letter or digit), so it can name output files without leaving ``--out``;
- magnitudes are held to physically meaningful ranges (``BOUNDS``): masses in [1e-6, 1e5] kg, inertia in
  [1e-12, 1e5] kg m^2, r and L in [1e-4, 100] m, k in [1e-6, 1e9] N/m, c in [0, 1e9] N s/m, g in [0.1, 100]
  m/s^2, torque limits in (0, 1e6] N m, weights at most 1e12, Gd(n0) at most 1 m^3, frequencies at most
  100 cycles/m. Outside these the model's mass matrix or static deflection is numerically meaningless.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "Vehicle",
    "Limits",
    "RoadSpec",
    "LQRWeights",
    "NMPCSettings",
    "Contact",
    "ROAD_FORCES",
    "TRACTIONS",
    "Motor",
    "NMPC_HORIZON_RANGE",
    "NMPC_DT_RANGE",
    "BOUNDS",
    "Problem",
    "ProblemError",
    "load_problem",
    "problem_dir",
    "available_problems",
    "NUMERIC_PARAMETERS",
    "PLANT_PARAMETERS",
    "with_parameter",
    "parameter_value",
]


class ProblemError(ValueError):
    """A problem file is missing, malformed or holds a value out of range."""


#: the tyre-force laws of SPEC section 2a (``[contact] road_force``)
ROAD_FORCES = ("gradient", "vertical")
#: how the wheel grips (SPEC section 2b, ``[contact] traction``)
TRACTIONS = ("rolling", "slip")
#: the NMPC horizon the problem file and ``nmpc --horizon`` allow [-]
NMPC_HORIZON_RANGE = (2, 400)
#: the NMPC sample time the problem file and ``nmpc --dt`` allow [s] (a multiple of 0.001 s)
NMPC_DT_RANGE = (0.001, 0.2)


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

    @property
    def u_max(self) -> np.ndarray:
        """The input bound vector [tau_max, tau_w_max] [N m] (order of ``u``); a new array on every call."""
        return np.array([self.tau_max, self.tau_w_max], dtype=float)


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
class Contact:
    """Tyre-road contact options (SPEC section 2a)."""

    #: "vertical": the tyre force acts on y only (the seed's law); "gradient": the generalised force is
    #: -F_c d(delta)/dq, so the road also pushes the wheel back (Q_x gets -F_c yr')
    road_force: str = "vertical"
    #: "rolling": phi = x / r always, flight included (the seed's); "slip": the wheel's spin rate is a state and
    #: the tyre's longitudinal force is friction-limited by mu F_c (SPEC section 2b)
    traction: str = "rolling"
    mu: float = 0.8  #: friction coefficient [-] (slip)
    slip_stiffness: float = 15.0  #: C_kappa, small-slip F_t = C_kappa F_c kappa [-] (slip)
    v_low: float = 0.5  #: the slip ratio's speed max(|xdot|, v_low) [m/s] (slip)

    def __post_init__(self):
        if self.road_force not in ROAD_FORCES:
            raise ProblemError(f"contact.road_force = {self.road_force!r} is not allowed; expected one of "
                               f"{', '.join(repr(r) for r in ROAD_FORCES)}")
        if self.traction not in TRACTIONS:
            raise ProblemError(f"contact.traction = {self.traction!r} is not allowed; expected one of "
                               f"{', '.join(repr(r) for r in TRACTIONS)}")
        for key in ("mu", "slip_stiffness", "v_low"):
            _number("<contact>", f"contact.{key}", getattr(self, key))

    @property
    def slip(self) -> bool:
        """True when the wheel can slip (``traction = "slip"``): the state has the wheel's spin rate appended."""
        return self.traction == "slip"


@dataclass(frozen=True, kw_only=True)
class Motor:
    """The wheel motor's envelope (SPEC section 2b): its torque-speed line while driving, its current limit while
    braking. With the motor speed w_m = omega - thetadot (rolling: xdot / r - thetadot) [rad/s]:
    |tau_w| <= stall_torque, tau_w + (stall_torque / no_load_speed) w_m <= stall_torque and
    -tau_w - (stall_torque / no_load_speed) w_m <= stall_torque."""

    stall_torque: float  #: tau_s, at the wheel, gearing included [N m]
    no_load_speed: float  #: w_0, at the wheel, relative to the body [rad/s]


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
    #: tyre-road contact options ([contact], optional in the file)
    contact: Contact = dataclasses.field(default_factory=lambda: Contact())
    motor: Motor | None = None  #: the wheel motor's envelope ([motor], optional; None: the box alone)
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
    """The folder holding the bundled problem files.

    Inside the package (``segway_ocp/problems``, shipped in the wheel; in the source tree a link to the
    repository's top-level ``problems/``), else the repository's ``problems/`` next to ``src/``.
    """
    here = Path(__file__).resolve().parent
    for cand in (here / "problems", here.parents[1] / "problems"):
        if cand.is_dir() and any(cand.glob("*.toml")):
            return cand
    return here / "problems"


def available_problems() -> list[str]:
    """Names of the bundled problems."""
    return sorted(p.stem for p in problem_dir().glob("*.toml"))


#: (low, high, low inclusive) of every number in a problem file; the units are those of the module docstring
BOUNDS = {
    "vehicle.m": (1e-6, 1e5, True), "vehicle.mw": (1e-6, 1e5, True), "vehicle.Iw": (1e-12, 1e5, True),
    "vehicle.r": (1e-4, 100.0, True), "vehicle.L": (1e-4, 100.0, True), "vehicle.k": (1e-6, 1e9, True),
    "vehicle.c": (0.0, 1e9, True), "vehicle.g": (0.1, 100.0, True),
    "limits.tau_max": (0.0, 1e6, False), "limits.tau_w_max": (0.0, 1e6, False),
    "limits.fall_angle_deg": (0.0, 180.0, False),
    "road.n0": (0.0, 100.0, False), "road.w": (0.0, 10.0, False), "road.n_min": (0.0, 100.0, False),
    "road.n_max": (0.0, 100.0, False), "road.classes": (0.0, 1.0, False),
    "lqr.q": (0.0, 1e12, True), "lqr.r": (0.0, 1e12, False),
    "nmpc.q": (0.0, 1e12, True), "nmpc.r": (0.0, 1e12, True), "nmpc.r_rate": (0.0, 1e12, True),
    "nmpc.theta_soft_deg": (0.0, 180.0, False), "nmpc.slack_weight": (0.0, 1e12, False),
    # friction from ice (about 0.05) to racing slicks on dry asphalt (about 1.7); slip stiffness per unit load
    # from very soft to stiffer than any road tyre (passenger tyres 10-20); v_low from 1 mm/s to 10 m/s
    "contact.mu": (0.01, 2.0, True), "contact.slip_stiffness": (0.1, 100.0, True),
    "contact.v_low": (1e-3, 10.0, True),
    "motor.stall_torque": (0.0, 1e6, False), "motor.no_load_speed": (0.0, 1e4, False),
}


def _range_text(key: str) -> str:
    lo, hi, inc = BOUNDS[key]
    return f"a number in {'[' if inc else '('}{lo:g}, {hi:g}]"


_SCHEMA = {
    "vehicle": ("m", "mw", "Iw", "r", "L", "k", "c", "g"),
    "limits": ("tau_max", "tau_w_max", "fall_angle_deg"),
    "road": ("n0", "w", "n_min", "n_max"),
    "lqr": ("q", "r"),
    "nmpc": ("horizon", "dt", "q", "r", "r_rate", "theta_soft_deg", "slack_weight"),
}
_VECTORS = {"lqr.q": 6, "lqr.r": 2, "nmpc.q": 6, "nmpc.r": 2, "nmpc.r_rate": 2}
_OPTIONAL = {"road": {"classes"}}
_OPTIONAL_TABLES = {"contact": ("road_force",), "motor": ("stall_torque", "no_load_speed")}
_OPTIONAL["contact"] = {"traction", "mu", "slip_stiffness", "v_low"}
_TOP = {"name", "description", "vehicle", "limits", "road", "lqr", "nmpc", "contact", "motor"}
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


def _err(file: str, key: str, value, allowed: str) -> ProblemError:
    return ProblemError(f"{file}: {key} = {value!r} is not allowed; expected {allowed}")


def _number(file: str, key: str, value, allowed: str | None = None, *, bound: str | None = None) -> float:
    """A finite number within ``BOUNDS[bound or key]``."""
    base = bound or key
    lo, hi, inc = BOUNDS[base]
    allowed = allowed or _range_text(base)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _err(file, key, value, allowed)
    x = float(value)
    if not math.isfinite(x) or (x < lo if inc else x <= lo) or x > hi:
        raise _err(file, key, value, allowed)
    return x


def _vector(file: str, key: str, value) -> tuple[float, ...]:
    n = _VECTORS[key]
    allowed = f"{n} numbers, each {_range_text(key)}"
    if not isinstance(value, list) or len(value) != n:
        raise _err(file, key, value, allowed)
    return tuple(_number(file, key, v, allowed) for v in value)


def _check_vehicle(v: Vehicle, file: str) -> None:
    for f in dataclasses.fields(v):
        _number(file, f"vehicle.{f.name}", getattr(v, f.name))


def _tables(data: dict, file: str) -> dict:
    unknown = set(data) - _TOP
    if unknown:
        k = sorted(unknown)[0]
        raise ProblemError(f"{file}: unknown key {k!r}; allowed top-level keys: {', '.join(sorted(_TOP))}")
    for key in ("name", "description"):
        if key not in data:
            raise ProblemError(f"{file}: missing key {key!r} (a string)")
        if not isinstance(data[key], str):
            raise _err(file, key, data[key], "a string")
    if not _NAME.fullmatch(data["name"]):
        raise _err(file, "name", data["name"], "a plain identifier of at most 64 letters, digits, '_' and '-' "
                   "starting with a letter or digit (no path separators, no '..')")
    sections = {}
    for sec, fields in (_SCHEMA | _OPTIONAL_TABLES).items():
        if sec not in data:
            if sec in _OPTIONAL_TABLES:
                continue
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
                raise ProblemError(f"{file}: missing key '{sec}.{k}'")
        sections[sec] = tab
    return sections


def _road_spec(rd: dict, file: str) -> RoadSpec:
    vals = {k: _number(file, f"road.{k}", rd[k]) for k in _SCHEMA["road"]}
    if vals["n_min"] >= vals["n_max"]:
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
            pairs.append((cls, _number(file, f"road.classes.{cls}", val,
                                       f"{_range_text('road.classes')} [m^3]", bound="road.classes")))
        classes = tuple(sorted(pairs))
    return RoadSpec(**vals, classes=classes)


def _nmpc_settings(nm: dict, file: str) -> NMPCSettings:
    hz = nm["horizon"]
    lo, hi = NMPC_HORIZON_RANGE
    if isinstance(hz, bool) or not isinstance(hz, int) or not lo <= hz <= hi:
        raise _err(file, "nmpc.horizon", hz, f"an integer in [{lo}, {hi}] (as nmpc --horizon)")
    dt = nm["dt"]
    lo, hi = NMPC_DT_RANGE
    allowed = f"a multiple of 0.001 s in [{lo:g}, {hi:g}] (as nmpc --dt)"
    if (isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt)
            or not lo <= dt <= hi or abs(round(dt / 1e-3) * 1e-3 - dt) >= 1e-12):
        raise _err(file, "nmpc.dt", dt, allowed)
    return NMPCSettings(
        horizon=hz, dt=float(dt),
        q=_vector(file, "nmpc.q", nm["q"]), r=_vector(file, "nmpc.r", nm["r"]),
        r_rate=_vector(file, "nmpc.r_rate", nm["r_rate"]),
        theta_soft_deg=_number(file, "nmpc.theta_soft_deg", nm["theta_soft_deg"]),
        slack_weight=_number(file, "nmpc.slack_weight", nm["slack_weight"]),
    )


def _contact(tab: dict | None, file: str) -> Contact:
    if tab is None:
        return Contact()
    rf = tab["road_force"]
    if rf not in ROAD_FORCES:
        raise _err(file, "contact.road_force", rf, f"one of {', '.join(repr(r) for r in ROAD_FORCES)}")
    tr = tab.get("traction", "rolling")
    if tr not in TRACTIONS:
        raise _err(file, "contact.traction", tr, f"one of {', '.join(repr(r) for r in TRACTIONS)}")
    nums = {k: _number(file, f"contact.{k}", tab[k]) for k in ("mu", "slip_stiffness", "v_low") if k in tab}
    if tr == "rolling" and nums:
        raise ProblemError(f"{file}: contact.{sorted(nums)[0]} is given but contact.traction = 'rolling' does not "
                           "use it; set traction = \"slip\" or remove the key")
    return Contact(road_force=rf, traction=tr, **nums)


def _motor(tab: dict | None, file: str) -> Motor | None:
    if tab is None:
        return None
    return Motor(**{k: _number(file, f"motor.{k}", tab[k]) for k in ("stall_torque", "no_load_speed")})


def _parse(data: dict, file: str, text: str) -> Problem:
    sections = _tables(data, file)
    veh = {k: _number(file, f"vehicle.{k}", sections["vehicle"][k]) for k in _SCHEMA["vehicle"]}
    lim = sections["limits"]
    limits = Limits(**{k: _number(file, f"limits.{k}", lim[k]) for k in _SCHEMA["limits"]})
    lq = sections["lqr"]
    lqr = LQRWeights(q=_vector(file, "lqr.q", lq["q"]), r=_vector(file, "lqr.r", lq["r"]))
    return Problem(name=data["name"], description=data["description"], vehicle=Vehicle(**veh), limits=limits,
                   road=_road_spec(sections["road"], file), lqr=lqr,
                   nmpc=_nmpc_settings(sections["nmpc"], file),
                   contact=_contact(sections.get("contact"), file), motor=_motor(sections.get("motor"), file),
                   source=text)


def load_problem(name_or_path: str | Path) -> Problem:
    """Load a problem by bundled name (``"paper"``, ``"transporter"``) or from a TOML file path.

    Raises
    ------
    ProblemError
        The file does not exist, is not UTF-8 or not valid TOML, or a key is unknown, missing, of the wrong
        type or out of range; the one-line message names the file, the key, the value and what is allowed.
    """
    if isinstance(name_or_path, Problem):
        return name_or_path
    s = str(name_or_path)
    path = Path(s)
    if not (s.endswith(".toml") or path.is_file()):
        path = problem_dir() / f"{s}.toml"
        if not _NAME.fullmatch(s) or not path.is_file():
            raise ProblemError(f"problem {s!r} not found; bundled problems: {', '.join(available_problems())} "
                               "(or give a path to a .toml file)")
    if not path.is_file():
        raise ProblemError(f"problem file {s!r} not found")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProblemError(f"{path.name}: not a UTF-8 text file (byte {exc.start}: {exc.reason})") from None
    except OSError as exc:
        raise ProblemError(f"{path.name}: cannot be read ({exc.strerror})") from None
    text = text.removeprefix("\ufeff")  # a byte-order mark (some editors write one): not part of the TOML
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(f"{path.name}: not valid TOML: {' '.join(str(exc).split())}") from None
    except RecursionError:  # tomllib recurses per nesting level: [[[[...]]]] or {a={a={...}}}
        raise ProblemError(f"{path.name}: not valid TOML for a problem: nested too deeply (expected the tables "
                           "of the module notes, at most a few levels deep)") from None
    except (ValueError, TypeError, MemoryError) as exc:  # whatever else the parser meets: one line, too
        raise ProblemError(f"{path.name}: not valid TOML: {type(exc).__name__}: "
                           f"{' '.join(str(exc).split())[:200]}") from None
    return _parse(data, path.name, text)


# ---------------------------------------------------------------------------------------------------------------
# one parameter by its dotted name (the maps' --vary and --perturb)

#: the scalar numbers of a problem file by dotted name (``with_parameter``; vectors and tables are not scalars)
NUMERIC_PARAMETERS = tuple(f"{t}.{k}" for t in ("vehicle", "limits", "road") for k in _SCHEMA[t]) + (
    "nmpc.horizon", "nmpc.dt", "nmpc.theta_soft_deg", "nmpc.slack_weight", "contact.mu", "contact.slip_stiffness",
    "contact.v_low", "motor.stall_torque", "motor.no_load_speed")
#: the plant's own parameters (``model.params``): the compiled loop takes them per run (``--perturb``)
PLANT_PARAMETERS = tuple(f"vehicle.{k}" for k in _SCHEMA["vehicle"]) + ("contact.mu", "contact.slip_stiffness",
                                                                       "contact.v_low")


def _check_name(name: str, what: str) -> tuple[str, str]:
    if name not in NUMERIC_PARAMETERS:
        raise ProblemError(f"{what} {name!r} is not allowed; expected one of {', '.join(NUMERIC_PARAMETERS)}")
    return tuple(name.split("."))


def parameter_value(problem: Problem, name: str, what: str = "parameter"):
    """The value of the scalar ``name`` (dotted, ``NUMERIC_PARAMETERS``) in ``problem``; a ProblemError naming
    ``what`` if the name is not a scalar of a problem, or its table is absent (no ``[motor]``) or unused."""
    table, key = _check_name(name, what)
    if table == "contact" and not problem.contact.slip:
        raise ProblemError(f"{what} {name!r} is not allowed for problem {problem.name!r}: its contact.traction is "
                           "'rolling', which has no friction parameters (a slip problem has them, e.g. "
                           "transporter_slip)")
    obj = getattr(problem, table)
    if obj is None:
        raise ProblemError(f"{what} {name!r} is not allowed for problem {problem.name!r}: it has no [{table}] table")
    return getattr(obj, key)


def with_parameter(problem: Problem, name: str, value, what: str = "parameter") -> Problem:
    """A copy of ``problem`` with the scalar ``name`` (dotted, e.g. ``"contact.mu"``) set to ``value``.

    The new value passes the problem file's own checks (``BOUNDS``, the tables' rules): a value the file could
    not hold is a ProblemError naming ``what``, the name, the value and what is allowed. The copy's ``source``
    is the file's text with the override noted, so every digest of the problem tells the two apart.
    """
    parameter_value(problem, name, what)
    table, key = name.split(".")
    data = tomllib.loads(problem.source) if problem.source else None
    if data is None:
        raise ProblemError(f"{what} {name!r}: problem {problem.name!r} has no source text to re-check")
    data.setdefault(table, {})[key] = value
    text = problem.source + f"\n# {what}: {name} = {value!r}\n"
    return _parse(data, what, text)
