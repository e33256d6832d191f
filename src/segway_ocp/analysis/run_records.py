"""Per-run records of a stability sweep: the ``RUN_VARIABLES``, body acceleration and ISO 2631-1 comfort.

A record summarises one closed-loop run (``results.SimResult``) of a sweep (``analysis.stability``): the fall,
pitch, speed error, torques, saturation, flight and lift-offs, the dynamic load coefficient and the comfort
measures at the body mass (see ``run_record``). ``spec`` arguments are ``analysis.stability.SweepSpec``: the
problem, the plant step ``dt`` [s] and the comfort's ``settle_s`` [s] are read from it.
"""

from __future__ import annotations

import enum
import math

import casadi as ca
import numpy as np

from .._casadi import BoundedCache, compile_library, dense_call, digest
from ..controllers import start_state
from ..model import body_acceleration as model_body_acceleration
from ..model import contact_force
from ..problem import Problem
from ..results import SimResult
from ..road import Road
from ..simulate import plant_step
from . import comfort

__all__ = ["RUN_VARIABLES", "ComfortStatus", "body_acceleration", "static_load", "run_record",
           "plant_trajectory", "dtype_of", "undefined_comfort"]

#: per-run variables: name -> (unit, description)
RUN_VARIABLES = {
    "fell": ("-", "the body passed the fall angle (or the state diverged)"),
    "t_fall_s": ("s", "time of the fall; NaN if upright"),
    "t_end_s": ("s", "simulated time reached"),
    "max_abs_theta_deg": ("deg", "max |pitch|"),
    "rms_theta_deg": ("deg", "RMS pitch"),
    "speed_rms_error_kmh": ("km/h", "RMS forward-speed error"),
    "rms_tau": ("N m", "RMS body torque"),
    "rms_tau_w": ("N m", "RMS wheel torque"),
    "max_abs_tau": ("N m", "peak |body torque|"),
    "max_abs_tau_w": ("N m", "peak |wheel torque|"),
    "saturated_fraction": ("-", "share of samples with an input at its bound"),
    "flight_fraction": ("-", "share of samples without tyre contact"),
    "lift_offs": ("-", "number of contact-to-flight transitions"),
    "dlc": ("-", "dynamic load coefficient std(F_c) / F_static"),
    "aw_z": ("m/s^2", "ISO 2631-1 Wk-weighted RMS vertical body acceleration"),
    "aw_x": ("m/s^2", "ISO 2631-1 Wd-weighted RMS fore-aft body acceleration"),
    "a_v": ("m/s^2", "vibration total value (a_wx^2 + a_wz^2)^(1/2), k = 1"),
    "vdv_z": ("m/s^1.75", "vibration dose value, vertical (Wk)"),
    "vdv_x": ("m/s^1.75", "vibration dose value, fore-aft (Wd)"),
    "mtvv_z": ("m/s^2", "maximum transient vibration value (1 s), vertical (Wk)"),
    "mtvv_x": ("m/s^2", "maximum transient vibration value (1 s), fore-aft (Wd)"),
    "crest_z": ("-", "crest factor, vertical (Wk)"),
    "crest_x": ("-", "crest factor, fore-aft (Wd)"),
    "comfort_band": ("-", "index into COMFORT_LABELS of a_v (ISO 2631-1 Annex C); -1 undefined"),
    "comfort_status": ("-", "ComfortStatus: 0 computed, 1 fell, 2 non-finite acceleration, 3 replay mismatch, "
                            "4 sampled below 200 Hz"),
}
_INT_VARIABLES = {"lift_offs": np.int32, "comfort_band": np.int8, "comfort_status": np.int8}
_COMFORT_KEYS = ("aw_z", "aw_x", "a_v", "vdv_z", "vdv_x", "mtvv_z", "mtvv_x", "crest_z", "crest_x")
#: lowest sampling rate of a comfort record [Hz] (the weightings reach 80-100 Hz)
MIN_COMFORT_FS = 199.0
_REPLAY_RTOL = 1e-6  # replayed plant against the NMPC's record at its samples, relative to 1 + max |x| [-]


class ComfortStatus(enum.IntEnum):
    """Whether a run's comfort measures were computed (``comfort_status``), with a message per value."""

    COMPUTED = 0
    FELL = 1
    NON_FINITE = 2
    REPLAY_MISMATCH = 3
    LOW_RATE = 4

    @property
    def message(self) -> str:
        """What the status means, in words."""
        return {0: "computed", 1: "undefined: the run fell",
                2: "undefined: the body acceleration is not finite",
                3: "undefined: the plant replayed at dt differs from the NMPC's record",
                4: f"undefined: the record is sampled below {MIN_COMFORT_FS:g} Hz"}[int(self)]



# ----------------------------------------------------------------------------------------------------------------
# body acceleration and comfort

_ACCELERATION = BoundedCache(4)
_ACC_BLOCK = 4096  # samples per evaluation of the compiled, mapped acceleration function


def _acceleration_function(problem: Problem, contact: str) -> ca.Function:
    """``model.body_acceleration`` mapped over ``_ACC_BLOCK`` samples, compiled when possible into a library
    cached on disk (``_casadi.compile_library``: a second process, a Dask worker, loads it without gcc)."""

    def build():
        f = model_body_acceleration(problem, contact)
        x, u, rd = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("road", 2)
        one = ca.Function("body_acceleration", [x, u, rd], [f(x, u, rd)], ["x", "u", "road"], ["a_body"])
        (fn,), _ = compile_library([one.map("body_acceleration_block", "serial", _ACC_BLOCK, [], [])],
                                   prefix="body_acceleration")
        return fn

    return _ACCELERATION.get(digest(repr(problem), contact), build)


def body_acceleration(problem: Problem, res: SimResult, *, contact: str = "switching") -> np.ndarray:
    """Acceleration of the body point mass at (x + L sin th, y + L cos th) at every sample of a run.

    Parameters
    ----------
    problem : Problem
    res : SimResult
        The run: its states, applied inputs and road at the samples.
    contact : {"switching", "smooth"}
        Tyre law of the run's plant.

    Returns
    -------
    ndarray (2, n)
        ``[a_x, a_z]`` [m/s^2] in the road (inertial) frame: fore-aft and vertical, gravity not included.

    Notes
    -----
    ``model.body_acceleration`` (the body position differentiated twice along ``model.ode``, the problem's road
    force law) at ``(x_k, u_k, road_k)``: the right-hand limits at t_k (the input is held over [t_k, t_k+1)).
    One compiled per-sample Function mapped over blocks of samples (CasADi ``map``).
    """
    call = dense_call(_acceleration_function(problem, contact))
    n = res.x.shape[1]
    out = np.empty((2, n))
    for k in range(0, n, _ACC_BLOCK):
        m = min(_ACC_BLOCK, n - k)
        blocks = [np.zeros((rows, _ACC_BLOCK)) for rows in (6, 2, 2)]
        for block, arr in zip(blocks, (res.x, res.u, res.road)):
            block[:, :m] = np.asarray(arr, dtype=float)[:, k:k + m]
        out[:, k:k + m] = call(*blocks)[0][:, :m]
    return out


_STATIC = BoundedCache(8)


def static_load(problem: Problem) -> float:
    """The tyre force at the flat-road equilibrium [N] (``model.contact_force`` at ``start_state()``)."""
    return _STATIC.get(repr(problem), lambda: float(contact_force(problem, "switching")(start_state(0.0, 0.0),
                                                                                     np.zeros(2))))


def _num(value) -> float:
    return math.nan if value is None else float(value)


def _comfort(spec, plant: SimResult) -> dict:
    """The comfort entries of a record from the plant's trajectory at its own step."""
    fs = 1.0 / (plant.t[1] - plant.t[0])
    if fs < MIN_COMFORT_FS:
        return undefined_comfort(ComfortStatus.LOW_RATE)
    acc = body_acceleration(spec.problem, plant)
    if not np.all(np.isfinite(acc)):
        return undefined_comfort(ComfortStatus.NON_FINITE)
    rec = {}
    z = comfort.weighted_measures(acc[1], fs, "Wk", discard_s=spec.settle_s)
    x = comfort.weighted_measures(acc[0], fs, "Wd", discard_s=spec.settle_s)
    rec.update(aw_z=z["a_w"], aw_x=x["a_w"], vdv_z=z["vdv"], vdv_x=x["vdv"], mtvv_z=z["mtvv"], mtvv_x=x["mtvv"],
               crest_z=z["crest_factor"], crest_x=x["crest_factor"])
    rec["a_v"] = math.hypot(rec["aw_x"], rec["aw_z"])
    rec["comfort_band"] = comfort.COMFORT_LABELS.index(comfort.comfort_band(rec["a_v"]))
    rec["comfort_status"] = int(ComfortStatus.COMPUTED)
    return rec


def run_record(spec, res: SimResult, plant: SimResult | None = None) -> dict:
    """The ``RUN_VARIABLES`` of one run (module notes).

    Parameters
    ----------
    spec : SweepSpec
    res : SimResult
        The run as its controller recorded it (pitch, torques, saturation, flight and the fall come from it).
    plant : SimResult, optional
        The plant's trajectory at its own step ``spec.dt`` (DLC and comfort come from it); default ``res``
        (the batched runs record every plant step; an NMPC run's record holds only its samples).

    Returns
    -------
    dict
        ``RUN_VARIABLES`` name -> value (units there).
    """
    m = res.metrics()
    rec = {k: _num(m[k]) for k in ("max_abs_theta_deg", "rms_theta_deg", "speed_rms_error_kmh", "rms_tau",
                                   "rms_tau_w", "max_abs_tau", "max_abs_tau_w", "saturated_fraction",
                                   "flight_fraction")}
    rec["lift_offs"] = int(m["lift_offs"])
    rec["fell"] = bool(res.fell)
    rec["t_end_s"] = float(res.t_end)
    rec["t_fall_s"] = float(res.t_end) if res.fell else math.nan
    src = res if plant is None else plant
    rec["dlc"] = float(np.std(src.F_c) / static_load(spec.problem))
    rec.update(undefined_comfort(ComfortStatus.FELL) if res.fell else _comfort(spec, src))
    return rec


def undefined_comfort(status: "ComfortStatus") -> dict:
    """The comfort entries of a record whose comfort is undefined for ``status``: NaN, band -1."""
    return {**{k: math.nan for k in _COMFORT_KEYS}, "comfort_band": -1, "comfort_status": int(status)}



def plant_trajectory(spec, road: Road, res: SimResult) -> SimResult | None:
    """The plant of an NMPC run at its own step ``spec.dt``, between the NMPC's samples.

    Every sample k is integrated again from the NMPC's recorded state x_k with its held input u_k by the
    plant's RK4 (``simulate.plant_step``: the steps ``nmpc.run_nmpc``'s plant takes, evaluated here by CasADi's
    virtual machine, no compile per road). Each sample starts from the record, so the open-loop instability of
    the pendulum cannot amplify the rounding difference between the two evaluations.

    Returns
    -------
    SimResult or None
        The trajectory at ``spec.dt`` (states, inputs, road, tyre force; ``saturated`` held per sample), or
        None if its state at the end of some sample differs from the NMPC's record by more than
        ``_REPLAY_RTOL`` (1 + max |x|) per state, i.e. if it is not the run's trajectory.
    """
    n_plant = round(res.config["sample_s"] / spec.dt)
    m = res.x.shape[1] - 1  # samples applied
    if m < 1:
        return None
    step = plant_step(spec.problem, road, spec.dt, 1, jit=False)
    samples = step.mapaccum("sample", n_plant).map(m)  # (x_k (6, m), u (2, m n_plant)) -> states after each step
    U = np.repeat(res.u[:, :m], n_plant, axis=1)
    X = np.hstack([res.x[:, :1], np.asarray(samples(res.x[:, :m], U))])
    tol = _REPLAY_RTOL * (1.0 + np.max(np.abs(res.x), axis=1, keepdims=True))
    if not (np.all(np.isfinite(X)) and np.all(np.abs(X[:, ::n_plant] - res.x) <= tol)):
        return None
    rd = np.vstack([road.height(X[0]), road.slope(X[0])])
    F_c = np.asarray(contact_force(spec.problem, "switching").map(X.shape[1])(X, rd)).ravel()
    u = np.hstack([U, U[:, -1:]])
    sat = np.hstack([np.repeat(res.saturated[:, :m], n_plant, axis=1), res.saturated[:, m - 1:m]])
    return SimResult(t=np.arange(X.shape[1]) * spec.dt, x=X, u=u, road=rd, contact=F_c > 0, F_c=F_c,
                     saturated=sat, fell=False, t_end=float(m * n_plant * spec.dt), success=True,
                     message="the plant between the NMPC's samples", config=dict(res.config, sample_s=spec.dt),
                     stats={})


def dtype_of(name: str):
    """The dtype of a ``RUN_VARIABLES`` entry (bool, int8/int32 or float64)."""
    if name == "fell":
        return bool
    return _INT_VARIABLES.get(name, np.float64)


