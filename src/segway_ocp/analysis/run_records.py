"""Per-run records of a stability sweep: the ``RUN_VARIABLES``, body acceleration and ISO 2631-1 comfort.

A record summarises one closed-loop run (``results.SimResult``) of a sweep (``analysis.stability``): the fall,
pitch, speed error, torques, saturation, flight and lift-offs, the dynamic load coefficient and the comfort
measures at the body mass (see ``run_record``). ``spec`` arguments are ``analysis.stability.SweepSpec``: the
problem, the plant step ``dt`` [s] and the comfort's ``settle_s`` [s] are read from it.

``batch_run_records`` gives the records of every run of a batch at once from padded arrays (``Tracks``): the
same numbers as ``run_record`` on each run's ``SimResult`` (the same operations along the time axis; sums over a
run shorter than the batch's longest differ at most in the last bits), the body accelerations of all runs
through one compiled block, the weighting filters on (runs, time) arrays, the runs split over the usable cores.
"""

from __future__ import annotations

import enum
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .._casadi import BoundedCache, compile_entries, dense_call, digest, usable_cores
from ..controllers import start_state
from ..model import body_acceleration as model_body_acceleration
from ..model import contact_force
from ..problem import Problem
from .rk4_bound import outside_share, plant_substep, pole_per_load
from ..results import RunStatus, SimResult, solver_health
from ..sample import plant_start
from ..road import Road
from ..simulate import plant_step
from . import comfort

__all__ = ["RUN_VARIABLES", "ComfortStatus", "body_acceleration", "static_load", "run_record", "run_health",
           "plant_trajectory", "dtype_of", "undefined_comfort", "Tracks", "batch_run_records"]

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
    "run_status": ("-", "how the run ended (results.RunStatus, the records' status): 0 upright, 1 fell, "
                        "2 diverged"),
    "solver_failures": ("-", "samples whose solve failed (its input from a fallback); 0 without a solver"),
    "fallback_fraction": ("-", "share of samples whose input came from a fallback (plan or DLQR); 0 without a "
                               "solver"),
    "max_iter_fraction": ("-", "share of samples whose solve stopped at its iteration cap; 0 without a solver"),
    "slip_rk4_outside": ("-", "share of plant steps whose slip pole (tyre load, speed) times the RK4 substep lies "
                              "outside RK4's stability interval (analysis.rk4_bound); 0 without slip"),
    "theta_estimate_rms_deg": ("deg", "RMS error of the pitch estimate the controller acted on; NaN ideal"),
    "nis_mean": ("-", "mean normalised innovation squared of the filter (4 if consistent); NaN ideal"),
}
_INT_VARIABLES = {"lift_offs": np.int32, "comfort_band": np.int8, "comfort_status": np.int8, "run_status": np.int8,
                  "solver_failures": np.int32}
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
    return _acceleration_library(problem, contact)[0]


def _acceleration_library(problem: Problem, contact: str, parametric: bool = False) -> tuple:
    """(``_acceleration_function``, its ``_casadi.CEntry`` or None when not compiled), built once per problem.

    ``parametric``: a fourth input, the plant's parameters p (``model.params``) per sample (runs whose vehicle
    is drawn per run: one library for all of them)."""

    def build():
        f = model_body_acceleration(problem, contact, parametric=parametric)
        x, u, rd = ca.SX.sym("x", f.size1_in(0)), ca.SX.sym("u", 2), ca.SX.sym("road", 2)
        p = [ca.SX.sym("p", f.size1_in(3))] if parametric else []
        one = ca.Function("body_acceleration", [x, u, rd, *p], [f(x, u, rd, *p)], ["x", "u", "road", "p"][:3 + len(p)],
                          ["a_body"])
        (fn,), _, (entry,) = compile_entries([one.map("body_acceleration_block", "serial", _ACC_BLOCK, [], [])],
                                             prefix="body_acceleration")
        return fn, entry

    return _ACCELERATION.get(digest(repr(problem), contact, *(("parametric",) if parametric else ())), build)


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
    return _acceleration_columns(problem, res.x, res.u, res.road, contact)


def _acceleration_of_runs(problem: Problem, x, u, road, n, runs, vehicles=None) -> dict:
    """``model.body_acceleration`` over the first ``n[i]`` columns of x[i] (6, N), u[i], road[i] (2, N) for each
    run i in ``runs``: {i: (2, n[i])} [m/s^2], in blocks of ``_ACC_BLOCK`` columns; ``vehicles`` (runs, n_p):
    each run's own plant parameters (``model.params``), None: the problem's.

    The compiled block is called through its C entry (``_casadi.CEntry``: the GIL released, so threads with
    their own call of this function run in parallel) on sample-major buffers, CasADi's layout; not compiled, it
    is called through ``dense_call``."""
    fn, entry = _acceleration_library(problem, "switching", vehicles is not None)
    B = _ACC_BLOCK
    ins = [np.zeros((B, fn.size1_in(0))), np.zeros((B, 2)), np.zeros((B, 2))]
    if vehicles is not None:
        ins.append(np.zeros((B, fn.size1_in(3))))
    res = np.empty((B, 2))
    if entry is not None:
        ws = entry.workspace()
        addresses = [a.ctypes.data for a in ins]

        def call():
            ws(addresses, [res.ctypes.data])
            return res
    else:
        dense = dense_call(fn)

        def call():
            return dense(*[a.T for a in ins])[0].T
    out = {}
    for i in runs:
        k_n = int(n[i])
        acc = np.empty((2, k_n))
        for k in range(0, k_n, B):
            m = min(B, k_n - k)
            for dst, a in zip(ins, (x, u, road)):
                dst[:m] = a[i][:, k:k + m].T
                dst[m:] = 0.0
            if vehicles is not None:
                ins[3][:] = vehicles[i]
            acc[:, k:k + m] = call()[:m].T
        out[i] = acc
    return out


def _acceleration_columns(problem: Problem, x, u, road, contact: str = "switching") -> np.ndarray:
    """``model.body_acceleration`` at every column of x (6, n), u (2, n), road (2, n): (2, n) [m/s^2]."""
    cols = [np.ascontiguousarray(np.asarray(a, dtype=float).T) for a in (x, u, road)]
    return _acceleration_rows(problem, *cols, contact=contact).T


def _acceleration_rows(problem: Problem, x, u, road, contact: str = "switching") -> np.ndarray:
    """``model.body_acceleration`` at every row of x (n, 6), u (n, 2), road (n, 2), C-ordered: (n, 2) [m/s^2].

    Each block of rows is a Fortran-ordered (rows, block) view, CasADi's own layout: no copy on the call."""
    call = dense_call(_acceleration_function(problem, contact))
    n = x.shape[0]
    out = np.empty((n, 2))
    for k in range(0, n, _ACC_BLOCK):
        m = min(_ACC_BLOCK, n - k)
        if m == _ACC_BLOCK:
            blocks = [a[k:k + m].T for a in (x, u, road)]
        else:
            blocks = [np.zeros((_ACC_BLOCK, a.shape[1])) for a in (x, u, road)]
            for block, a in zip(blocks, (x, u, road)):
                block[:m] = a[k:k + m]
            blocks = [b.T for b in blocks]
        out[k:k + m] = call(*blocks)[0].T[:m]
    return out


_STATIC = BoundedCache(8)


def static_load(problem: Problem, p=None) -> float:
    """The tyre force at the flat-road equilibrium [N] (``model.contact_force`` at ``start_state()``); ``p`` the
    plant's parameters (``model.params``) of a run's own vehicle, default the problem's."""
    if p is not None:
        return float(contact_force(problem, "switching", parametric=True)(
            plant_start(problem, start_state(0.0, 0.0)), np.zeros(2), np.asarray(p, float)))
    return _STATIC.get(repr(problem), lambda: float(contact_force(problem, "switching")(
        plant_start(problem, start_state(0.0, 0.0)), np.zeros(2))))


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
    rec["slip_rk4_outside"] = outside_share(spec.problem, src.x[3], src.F_c, plant_substep(spec),
                                            pole_per_load(spec.problem))
    rec.update(undefined_comfort(ComfortStatus.FELL) if res.fell else _comfort(spec, src))
    status = res.status or (RunStatus.FELL if res.fell else RunStatus.COMPLETED)
    rec.update(run_health(status, res.stats))
    rec.update({k: _num(res.stats.get(k)) for k in ("theta_estimate_rms_deg", "nis_mean")})  # sensed runs
    return rec


def run_health(status: RunStatus, stats: dict) -> dict:
    """The record's ``run_status`` (``RunStatus`` code) and solver figures (``results.solver_health``: 0 for a
    controller without a solver) from a run's status and ``stats`` (its counts and ``samples``)."""
    return {"run_status": int(status), **solver_health(stats)}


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
    step = plant_step(spec.problem, road, spec.dt, 1)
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




# ----------------------------------------------------------------------------------------------------------------
# the records of a whole batch at once


@dataclass(frozen=True)
class Tracks:
    """The runs of one batch as padded arrays ``[run, row, column]``: run i's record is its first ``n[i]`` columns.

    A plant's tracks (``batch_run_records``' ``plant``) may hold lists of per-run arrays (rows, >= n[i]) instead.

    Attributes
    ----------
    x : ndarray (runs, 6, N)
        States [SI].
    u : ndarray (runs, 2, N)
        Applied inputs [N m] (the last one held over the final column, as ``SimResult.u``).
    road : ndarray (runs, 2, N)
        Road height [m] and slope [-] under the wheel.
    F_c : ndarray (runs, N)
        Tyre force [N].
    saturated : ndarray of bool (runs, 2, N)
        Input at its bound.
    n : ndarray of int (runs,)
        Valid columns per run (>= 1).
    dt : float
        Time between columns [s].
    """

    x: np.ndarray
    u: np.ndarray
    road: np.ndarray
    F_c: np.ndarray
    saturated: np.ndarray
    n: np.ndarray
    dt: float

    @property
    def valid(self) -> np.ndarray:
        """(runs, N) bool: the column belongs to the run's record."""
        return np.arange(self.x.shape[-1])[None, :] < np.asarray(self.n)[:, None]


def _finite_or_nan(v: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(v), v, math.nan)


def _track_metrics(t: Tracks, speed: np.ndarray) -> dict:
    """``SimResult.metrics`` of every run of ``t`` (the entries of a record), arrays (runs,)."""
    valid, n = t.valid, np.asarray(t.n)
    full = bool(np.all(valid))  # no run ended early: nothing to mask

    def mean(a):
        return np.sum(a if full else np.where(valid, a, 0.0), axis=-1) / n

    def peak(a):
        return np.max(np.abs(a) if full else np.where(valid, np.abs(a), 0.0), axis=-1)

    th = np.degrees(t.x[:, 2])
    ev = t.x[:, 3] - np.asarray(speed, float)[:, None]
    contact = t.F_c > 0
    drops = (np.diff(contact.astype(np.int8), axis=-1) == -1) & valid[:, 1:]
    out = {"max_abs_theta_deg": peak(th), "rms_theta_deg": np.sqrt(mean(th**2)),
           "speed_rms_error_kmh": 3.6 * np.sqrt(mean(ev**2)), "rms_tau": np.sqrt(mean(t.u[:, 0] ** 2)),
           "rms_tau_w": np.sqrt(mean(t.u[:, 1] ** 2)), "max_abs_tau": peak(t.u[:, 0]),
           "max_abs_tau_w": peak(t.u[:, 1]), "saturated_fraction": mean(np.any(t.saturated, axis=1)),
           "flight_fraction": mean(~contact)}
    out = {k: _finite_or_nan(v) for k, v in out.items()}
    out["lift_offs"] = np.count_nonzero(drops, axis=-1)
    return out


def _static_loads(problem: Problem, vehicles, n: int) -> np.ndarray:
    """F_static of each of n runs [N]: the problem's, or each run's own vehicle's (``vehicles`` (n, n_p))."""
    if vehicles is None:
        return np.full(n, static_load(problem))
    return np.array([static_load(problem, v) for v in vehicles])


def _track_dlc(t: Tracks, F0: np.ndarray) -> np.ndarray:
    """std(F_c) / F_static of every run of ``t`` (numpy's std: the mean of the squared deviations); F0 (runs,) [N]
    each run's static load (``_static_loads``)."""
    valid, n = t.valid, np.asarray(t.n)
    full = bool(np.all(valid))
    mu = np.sum(t.F_c if full else np.where(valid, t.F_c, 0.0), axis=-1) / n
    dev = t.F_c - mu[:, None] if full else np.where(valid, t.F_c - mu[:, None], 0.0)
    return np.sqrt(np.sum(dev * dev, axis=-1) / n) / F0


def _comfort_of_runs(spec, t: Tracks, runs, vehicles=None) -> dict:
    """{i: comfort entries} of the runs ``runs`` of ``t``: their body accelerations, then one weighting pass per
    record length (``comfort.weighted_measures`` on a (runs, time) array)."""
    accs = _acceleration_of_runs(spec.problem, t.x, t.u, t.road, t.n, runs, vehicles)
    out, groups = {}, {}
    for i in runs:
        if np.all(np.isfinite(accs[i])):
            groups.setdefault(accs[i].shape[1], []).append(i)
        else:
            out[i] = undefined_comfort(ComfortStatus.NON_FINITE)
    fs = 1.0 / t.dt
    for members in groups.values():
        a = np.stack([accs[i] for i in members])  # (runs, 2, time)
        z = comfort.weighted_measures(a[:, 1], fs, "Wk", discard_s=spec.settle_s)
        xm = comfort.weighted_measures(a[:, 0], fs, "Wd", discard_s=spec.settle_s)
        a_v = [math.hypot(float(xm["a_w"][j]), float(z["a_w"][j])) for j in range(len(members))]
        bands = [comfort.COMFORT_LABELS.index(b) for b in comfort.comfort_band(np.array(a_v))]
        for j, i in enumerate(members):
            out[i] = {"aw_z": float(z["a_w"][j]), "aw_x": float(xm["a_w"][j]), "vdv_z": float(z["vdv"][j]),
                      "vdv_x": float(xm["vdv"][j]), "mtvv_z": float(z["mtvv"][j]), "mtvv_x": float(xm["mtvv"][j]),
                      "crest_z": float(z["crest_factor"][j]), "crest_x": float(xm["crest_factor"][j]),
                      "a_v": a_v[j], "comfort_band": bands[j], "comfort_status": int(ComfortStatus.COMPUTED)}
    return out


def _track_comfort(spec, t: Tracks, todo: np.ndarray, vehicles=None) -> list:
    """The comfort entries of the runs ``todo`` (bool (runs,)) of ``t`` (None for the others)."""
    out = [None] * len(t.n)
    idx = np.flatnonzero(todo)
    if not idx.size:
        return out
    if 1.0 / t.dt < MIN_COMFORT_FS:
        for i in idx:
            out[i] = undefined_comfort(ComfortStatus.LOW_RATE)
        return out
    for i, rec in _comfort_of_runs(spec, t, idx, vehicles).items():
        out[i] = rec
    return out


def _rows(t: Tracks | None, part: slice) -> Tracks | None:
    """The runs ``part`` of ``t`` (views)."""
    if t is None:
        return None
    return Tracks(x=t.x[part], u=t.u[part], road=t.road[part], F_c=t.F_c[part], saturated=t.saturated[part],
                  n=np.asarray(t.n)[part], dt=t.dt)


def _slice_records(spec, res: Tracks, fell, t_end, speed, plant: Tracks | None, replayed, health,
                   vehicles, F0, rk4) -> list[dict]:
    """``batch_run_records`` of some runs, in this thread: NumPy and compiled calls only (F0 the runs' static
    loads [N], rk4 = (h, per_load) of ``rk4_bound``: both built before the threads start)."""
    m = _track_metrics(res, speed)
    dlc = _track_dlc(res, F0)
    if plant is None:
        src, ok = res, ~fell
    else:
        ok = replayed & ~fell
        dlc = np.array([float(np.std(plant.F_c[i][:plant.n[i]]) / F0[i]) if ok[i] else d
                        for i, d in enumerate(dlc)])
        src = plant
    comforts = _track_comfort(spec, src, ok, vehicles)
    recs = []
    for i in range(len(fell)):
        rec = {k: float(m[k][i]) for k in m if k != "lift_offs"}
        rec.update(lift_offs=int(m["lift_offs"][i]), fell=bool(fell[i]), t_end_s=float(t_end[i]),
                   t_fall_s=float(t_end[i]) if fell[i] else math.nan, dlc=float(dlc[i]),
                   slip_rk4_outside=outside_share(spec.problem, src.x[i][3, :src.n[i]], src.F_c[i][:src.n[i]],
                                                  *rk4))
        rec.update(undefined_comfort(ComfortStatus.FELL) if fell[i] else
                   comforts[i] if ok[i] else undefined_comfort(ComfortStatus.REPLAY_MISMATCH))
        rec.update(health[i] if health is not None else run_health(
            RunStatus.FELL if fell[i] else RunStatus.COMPLETED, {}))
        recs.append(rec)
    return recs


def batch_run_records(spec, res: Tracks, fell, t_end, speed, plant: Tracks | None = None,
                      replayed=None, health=None, vehicles=None) -> list[dict]:
    """The ``RUN_VARIABLES`` of every run of a batch at once: ``run_record`` of each run, the same numbers.

    Parameters
    ----------
    spec : SweepSpec
    res : Tracks
        The runs as their controller recorded them (pitch, torques, saturation, flight).
    fell : array_like of bool (runs,)
        The run fell (or diverged).
    t_end : array_like (runs,)
        Simulated time reached [s].
    speed : array_like (runs,)
        Reference speed of each run [m/s] (the speed error's).
    plant : Tracks, optional
        The plant at its own step ``spec.dt`` (DLC and comfort come from it) for the runs marked in ``replayed``;
        default ``res`` for every run (the laws' batches record every plant step).
    replayed : array_like of bool (runs,), optional
        With ``plant``: the runs whose plant replay matched their record; the other runs that did not fall get
        ``ComfortStatus.REPLAY_MISMATCH`` (their DLC from ``res``).
    health : list of dict, optional
        Per run its ``run_health`` (status and solver figures); default: ``fell`` read as FELL, no solver.
    vehicles : array_like (runs, n_p), optional
        Each run's own plant parameters (``model.params``; the runs of a ``--perturb`` map): its comfort and
        DLC are computed on its own vehicle. Default: the problem's.

    Returns
    -------
    list of dict
        One ``RUN_VARIABLES`` record per run (units there).
    """
    fell, t_end, speed = np.asarray(fell, bool), np.asarray(t_end, float), np.asarray(speed, float)
    replayed = None if plant is None else np.asarray(replayed, bool)
    R = len(fell)
    # the runs in one contiguous part per usable core (views, no copies): each thread's numpy reductions and
    # compiled body-acceleration calls release the GIL; every record depends on its own run only
    vehicles = None if vehicles is None else np.asarray(vehicles, float)
    # what builds CasADi Functions happens here, before the threads (CasADi's graph construction is not
    # thread-safe: building them in the threads corrupted the heap now and then)
    F0 = _static_loads(spec.problem, vehicles, R)
    rk4 = (plant_substep(spec), pole_per_load(spec.problem))
    threads = usable_cores() if _acceleration_library(spec.problem, "switching",
                                                      vehicles is not None)[1] is not None else 1
    cuts = np.linspace(0, R, max(1, min(threads, R)) + 1).round().astype(int)
    parts = [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]

    def one(part):
        return _slice_records(spec, _rows(res, part), fell[part], t_end[part], speed[part], _rows(plant, part),
                              None if replayed is None else replayed[part], None if health is None else health[part],
                              None if vehicles is None else vehicles[part], F0[part], rk4)

    if len(parts) < 2:
        return [r for part in parts for r in one(part)]
    with ThreadPoolExecutor(len(parts)) as pool:
        return [r for recs in pool.map(one, parts) for r in recs]
