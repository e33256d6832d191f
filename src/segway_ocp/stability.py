"""Stability maps: Monte Carlo over road class x speed x road seed, with rider comfort and lift-off, local or on Dask.

For one problem and one controller, every run starts at the road's static equilibrium, tilted by ``theta0``
(the model's road cannot excite pitch at theta = 0, SPEC section 2), and rides an ISO 8608 road at a constant
reference speed for ``duration`` seconds. Each run gives a record; the records fill an ``xarray.Dataset`` with
dims ``class`` x ``speed`` [km/h] x ``seed``, summarised per cell (class, speed) and per class.

Conventions
-----------
- Speeds are km/h in the Dataset, the CSV and on the command line (m/s inside the simulator, SPEC section 1).
- Roads: one profile per seed, ``Road.iso8608(ref, length, seed)`` at the problem's smoothest class ``ref``,
  ``length = v_max duration + 10 m`` for the fastest speed of the sweep (the profile is periodic beyond it).
  Class c is the same profile times sqrt(Gd_c / Gd_ref) (``road.road_bank`` scale), so every class sees the
  same realisation per seed, and the whole sweep embeds one bank.
- Initial state: ``[0, yr(0), theta0, v, yr'(0) v, 0]``, i.e. the static equilibrium over the road at the start
  (the tyre neither compressed nor stretched beyond d0), moving at the reference speed.

Per-run record (``RUN_VARIABLES``)
----------------------------------
fell and when, pitch max/RMS, speed error, torque RMS and peaks, saturated fraction, flight fraction and
lift-offs (``SimResult.metrics``), the dynamic load coefficient DLC = std(F_c) / ((m + mw) g) over the run,
and ISO 2631-1 comfort at the body mass: its acceleration in the road frame, fore-aft (x) and vertical (z),

    a_x = xdd + L (thdd cos th - thd^2 sin th),    a_z = ydd - L (thdd sin th + thd^2 cos th),

with (xdd, ydd, thdd) from ``model.ode`` at the stored states, inputs and road (``body_acceleration``, one
CasADi ``map`` over the samples: no finite differences), weighted with Wk (z) and Wd (x) and evaluated after
``settle_s`` (the initial tilt recovery and the filters' start-up): a_w, VDV, MTVV, crest factor per axis, the
vibration total value a_v = (a_wx^2 + a_wz^2)^(1/2) (ISO 2631-1 8.2.3, comfort: k = 1 on every axis; the model
is planar, a_wy = 0) and its Annex C comfort band. Comfort is undefined (NaN, band -1) for a run that falls
and for a record sampled below 200 Hz (``MIN_COMFORT_FS``: NMPC runs are recorded at the NMPC's 50 Hz samples).

Per cell: P(fall) = falls / runs with a Wilson 95 % interval, means of the records; per class: the critical
speed, the lowest speed of the sweep with P(fall) > ``threshold`` (NaN when none is).

Tasks and scale
---------------
A task is pure: ``run_task(spec, task) -> records`` (problem, controller, class, speed, seeds). For the
fixed-gain controllers (``lqr``, ``pd``, ``open``) a task is one cell: all seeds of one (class, speed) in one
``simulate.simulate_batch`` call (one compiled CasADi map over the runs, on threads). A cell is the unit of
checkpointing, so an interrupted sweep loses at most the cells in flight; 20-run batches keep a task's memory
near 50 MB and give 64 tasks for the default 8 x 8 map, which balance over workers. Every task of a sweep
uses the same road bank and run count, so a process compiles the batch loop once (the road tables are embedded
in the JIT-compiled code: a few seconds for the default 20 seeds). NMPC runs are one task per run
(``nmpc.run_nmpc``, real-time iteration, no solve deadline so that the records do not depend on the load; the
controller is built once per process and speed, the plant loop compiled per road).

Execution: in-process (the default: tasks in order in this process, each batch's map on threads), or on Dask:
a ``distributed.Client`` (``local_client``: a LocalCluster with one single-threaded worker process per core, or
an existing cluster by address); a lost worker's tasks are rerun (``retries``), results are placed by (class,
speed, seed), so the Dataset equals the in-process one exactly (same code, same compiler: on a cluster of
other machines, equal up to their compilers' and BLAS's rounding). Workers of an existing cluster should be
started without Dask's default MALLOC_TRIM_THRESHOLD_ (see ``WORKER_ENVIRON``).
Finished cells are written as small NetCDF files (atomic rename) under a folder named by a hash of everything a
cell depends on; a rerun of the same sweep loads them and computes only the others.

Notes
-----
In this model the road acts only vertically (Q_y = F_c; no horizontal tyre force) and enters the pitch
equation only through -m L sin(theta) ydd: once the controller has removed the initial tilt the road can
destabilise the pitch only parametrically (the effective gravity g + ydd of a vertically driven pendulum), so
falls come from the first seconds' recovery on rough roads, from that parametric excitation, and from
saturated inputs.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from . import comfort
from .model import ode
from .problem import Problem
from .results import SimResult
from .road import Road, class_table

__all__ = ["CONTROLLERS", "RUN_VARIABLES", "CELL_VARIABLES", "SweepSpec", "Task", "SweepResult",
           "ControllerUnavailable", "available_controllers", "default_controller", "plan_tasks", "run_task",
           "run_sweep", "body_acceleration", "run_record", "summarize", "wilson_interval", "critical_speeds",
           "parse_speeds", "parse_classes", "connect", "local_client", "plot_map", "summary_csv", "netcdf_engine",
           "load_map", "main"]

#: controller names: fixed-gain feedback through the batched simulator, NMPC as independent runs
CONTROLLERS = ("lqr", "pd", "nmpc", "open")
_BATCHED = ("lqr", "pd", "open")
_FORMAT = 1  # version of the record layout; part of the checkpoint key
_Z95 = 1.959963984540054  # standard normal quantile of 0.975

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
    "dlc": ("-", "dynamic load coefficient std(F_c) / ((m + mw) g)"),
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
}
_INT_VARIABLES = {"lift_offs": np.int32, "comfort_band": np.int8}
#: lowest sampling rate of a record that the comfort measures accept [Hz] (the weightings reach 80-100 Hz)
MIN_COMFORT_FS = 199.0

#: per-cell variables (dims class, speed) added by ``summarize``: name -> (unit, description)
CELL_VARIABLES = {
    "n_runs": ("-", "runs in the cell"),
    "n_fell": ("-", "runs that fell"),
    "p_fall": ("-", "P(fall) = n_fell / n_runs"),
    "p_fall_lo": ("-", "Wilson 95 % interval, lower end"),
    "p_fall_hi": ("-", "Wilson 95 % interval, upper end"),
    "t_fall_median_s": ("s", "median fall time of the runs that fell"),
    "max_abs_theta_deg_mean": ("deg", "mean over runs of max |pitch|"),
    "rms_tau_mean": ("N m", "mean RMS body torque"),
    "rms_tau_w_mean": ("N m", "mean RMS wheel torque"),
    "saturated_fraction_mean": ("-", "mean saturated fraction"),
    "flight_fraction_mean": ("-", "mean flight fraction"),
    "lift_offs_mean": ("-", "mean number of lift-offs"),
    "dlc_mean": ("-", "mean dynamic load coefficient"),
    "aw_z_mean": ("m/s^2", "mean a_w vertical (Wk) over upright runs"),
    "aw_x_mean": ("m/s^2", "mean a_w fore-aft (Wd) over upright runs"),
    "a_v_mean": ("m/s^2", "mean vibration total value over upright runs"),
    "comfort_band_of_mean": ("-", "index into COMFORT_LABELS of a_v_mean; -1 undefined"),
}


class ControllerUnavailable(RuntimeError):
    """The requested controller's module is not (yet) part of the package."""


# ----------------------------------------------------------------------------------------------------------------
# the sweep's definition


@dataclass(frozen=True, kw_only=True)
class SweepSpec:
    """What a sweep computes (everything a record depends on).

    Attributes
    ----------
    problem : Problem
    controller : {"lqr", "pd", "nmpc", "open"}
        ``lqr``: ``lqr.design_lqr(problem, v).K`` per speed; ``pd``: ``simulate.pd_balance``; ``open``: no input.
    classes : tuple of str
        Road classes of the problem's table.
    speeds_kmh : tuple of float
        Reference speeds [km/h], increasing, >= 0.
    seeds : tuple of int
        Road seeds (one profile each, shared by all classes and speeds).
    duration : float
        Simulated time per run [s].
    dt : float
        RK4 step and sample period [s]; the comfort records are sampled at 1 / dt.
    theta0_deg : float
        Initial pitch [deg].
    settle_s : float
        Start of every record left out of the comfort measures [s] (at least 1 s must remain).
    threshold : float
        P(fall) above which a speed is critical [-].
    """

    problem: Problem
    controller: str
    classes: tuple
    speeds_kmh: tuple
    seeds: tuple
    duration: float = 20.0
    dt: float = 1e-3
    theta0_deg: float = 5.0
    settle_s: float = 3.0
    threshold: float = 0.05

    def __post_init__(self):
        table = class_table(self.problem)
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller = {self.controller!r} is not allowed; expected one of "
                             f"{', '.join(CONTROLLERS)}")
        classes = tuple(self.classes)
        if not classes or any(c not in table for c in classes) or len(set(classes)) != len(classes):
            raise ValueError(f"classes = {classes!r} is not allowed; expected distinct classes of problem "
                             f"{self.problem.name!r}: {', '.join(sorted(table))}")
        speeds = tuple(float(v) for v in self.speeds_kmh)
        if not speeds or not all(math.isfinite(v) and 0 <= v <= 200 for v in speeds) or any(
                b <= a for a, b in zip(speeds, speeds[1:])):
            raise ValueError(f"speeds_kmh = {speeds!r} is not allowed; expected increasing speeds in [0, 200]")
        seeds = tuple(int(s) for s in self.seeds)
        if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds = {self.seeds!r} is not allowed; expected distinct integers >= 0")
        if not (math.isfinite(self.duration) and 0 < self.duration <= 3600):
            raise ValueError(f"duration = {_fmt(self.duration)} is not allowed; expected a time in (0, 3600] s")
        if not (math.isfinite(self.dt) and 0 < self.dt <= 5e-3):
            raise ValueError(f"dt = {_fmt(self.dt)} is not allowed; expected a step in (0, 0.005] s (comfort needs "
                             "a sampling rate of 200 Hz or more)")
        if not (math.isfinite(self.theta0_deg) and abs(self.theta0_deg) < self.problem.limits.fall_angle_deg):
            raise ValueError(f"theta0_deg = {_fmt(self.theta0_deg)} is not allowed; expected |theta0| below the fall "
                             f"angle {self.problem.limits.fall_angle_deg:g} deg")
        if not (math.isfinite(self.settle_s) and 0 <= self.settle_s <= self.duration - 1.0):
            raise ValueError(f"settle_s = {_fmt(self.settle_s)} is not allowed; expected a time in [0, duration - 1 "
                             f"s] = [0, {self.duration - 1.0:g}] s (comfort needs 1 s after it)")
        if not (math.isfinite(self.threshold) and 0 <= self.threshold < 1):
            raise ValueError(f"threshold = {_fmt(self.threshold)} is not allowed; expected a probability in [0, 1)")
        object.__setattr__(self, "classes", classes)
        object.__setattr__(self, "speeds_kmh", speeds)
        object.__setattr__(self, "seeds", seeds)

    @property
    def ref_class(self) -> str:
        """The problem's smoothest class: the road bank is built at it and scaled to the others."""
        table = class_table(self.problem)
        return min(table, key=lambda c: (table[c], c))

    def scale(self, road_class: str) -> float:
        """Height factor sqrt(Gd_class / Gd_ref) of a class [-]."""
        table = class_table(self.problem)
        return math.sqrt(table[road_class] / table[self.ref_class])

    @property
    def road_length(self) -> float:
        """Length of the road bank's profiles [m]: the fastest run's distance plus 10 m."""
        return max(self.speeds_kmh) / 3.6 * self.duration + 10.0

    @property
    def n_runs(self) -> int:
        return len(self.classes) * len(self.speeds_kmh) * len(self.seeds)

    def key(self) -> str:
        """Hash of everything a cell's records depend on (not the class and speed lists themselves)."""
        parts = (_FORMAT, repr(self.problem), self.controller, float(self.duration), float(self.dt),
                 float(self.theta0_deg), float(self.settle_s), round(self.road_length, 9), self.seeds,
                 self.ref_class)
        return hashlib.sha1(repr(parts).encode()).hexdigest()[:16]

    def describe(self) -> dict:
        """The spec as JSON-able metadata."""
        return {"problem": self.problem.name, "controller": self.controller, "classes": list(self.classes),
                "speeds_kmh": list(self.speeds_kmh), "seeds": list(self.seeds), "duration_s": self.duration,
                "dt_s": self.dt, "theta0_deg": self.theta0_deg, "settle_s": self.settle_s,
                "threshold": self.threshold, "ref_class": self.ref_class, "road_length_m": self.road_length,
                "key": self.key()}


@dataclass(frozen=True)
class Task:
    """One unit of work: the runs of ``seeds`` at (``road_class``, ``speed_kmh``)."""

    road_class: str
    speed_kmh: float
    seeds: tuple


@dataclass(frozen=True, eq=False)
class SweepResult:
    """A finished sweep.

    Attributes
    ----------
    dataset : xarray.Dataset
        Run variables (class, speed, seed), cell variables (class, speed), ``critical_speed_kmh`` (class).
    computed, resumed : tuple of (class, speed_kmh)
        Cells computed by this call, and cells loaded from checkpoints.
    wall_s : float
        Wall time of the call [s].
    """

    dataset: object
    computed: tuple
    resumed: tuple
    wall_s: float


def _fmt(x) -> str:
    return f"{x:g}" if isinstance(x, (int, float)) and not isinstance(x, bool) else repr(x)


def plan_tasks(spec: SweepSpec) -> list[Task]:
    """The sweep's tasks: one per cell for the batched controllers, one per run for NMPC."""
    tasks = []
    for c in spec.classes:
        for v in spec.speeds_kmh:
            if spec.controller in _BATCHED:
                tasks.append(Task(c, v, spec.seeds))
            else:
                tasks.extend(Task(c, v, (s,)) for s in spec.seeds)
    return tasks


# ----------------------------------------------------------------------------------------------------------------
# controllers


def _have(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(f"segway_ocp.{module}") is not None


def available_controllers() -> tuple:
    """Controllers whose modules are present (``pd`` and ``open`` always are)."""
    return tuple(c for c in CONTROLLERS if c in ("pd", "open") or _have(c))


def default_controller() -> str:
    """``lqr`` when ``segway_ocp.lqr`` exists, else ``pd``."""
    return "lqr" if _have("lqr") else "pd"


def _check_available(controller: str) -> None:
    if controller in ("lqr", "nmpc") and not _have(controller):
        raise ControllerUnavailable(f"controller {controller!r} is not available: segway_ocp.{controller} is not "
                                    f"part of this installation yet; available: "
                                    f"{', '.join(available_controllers())}")


def _feedback(spec: SweepSpec, speed: float):
    """(Controller structure, parameter vector c) of the batched controllers at ``speed`` [m/s]."""
    from .simulate import linear_feedback, pd_balance

    if spec.controller == "open":
        # zero gains: u = 0 exactly, through the same compiled loop as the other fixed-gain laws (a loop
        # without controller parameters would be a second compile, and CasADi's code for it warns in gcc)
        ctrl = linear_feedback(np.zeros((2, 6)), speed, name="open loop")
        return ctrl, ctrl.c
    if spec.controller == "pd":
        ctrl = pd_balance(spec.problem, speed)
        return ctrl, ctrl.c
    _check_available("lqr")
    key = (repr(spec.problem), float(speed))
    if key not in _GAINS:
        from .lqr import design_lqr

        _GAINS[key] = np.array(design_lqr(spec.problem, speed).K, dtype=float)
    ctrl = linear_feedback(_GAINS[key], speed, name="LQR")
    return ctrl, ctrl.c


_GAINS: dict = {}  # LQR gains per (problem, speed), designed once per process


# ----------------------------------------------------------------------------------------------------------------
# per-run records

_ACC_CACHE: dict = {}
_ACC_BLOCK = 4096  # samples per evaluation of the compiled, mapped acceleration function


def _acceleration_function(problem: Problem, contact: str) -> ca.Function:
    """``body_acceleration(x, u, road) -> a[2]`` for one sample, JIT-compiled when gcc is there."""
    from .simulate import compiled_function

    key = (repr(problem.vehicle), contact)
    if key not in _ACC_CACHE:
        f = ode(problem, contact)
        x = ca.SX.sym("x", 6)
        u = ca.SX.sym("u", 2)
        rd = ca.SX.sym("road", 2)
        xdot = f(x, u, rd)
        L = problem.vehicle.L
        th, thd = x[2], x[5]
        xdd, ydd, thdd = xdot[3], xdot[4], xdot[5]
        ax = xdd + L * (thdd * ca.cos(th) - thd**2 * ca.sin(th))
        az = ydd - L * (thdd * ca.sin(th) + thd**2 * ca.cos(th))
        fn, _ = compiled_function("body_acceleration", [x, u, rd], [ca.vertcat(ax, az)], ["x", "u", "road"],
                                  ["a"])
        _ACC_CACHE[key] = fn.map(_ACC_BLOCK)
    return _ACC_CACHE[key]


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
        ``[a_x, a_z]`` [m/s^2] in the road (inertial) frame: fore-aft and vertical, gravity not included
        (an accelerometer's constant 1 g offset is removed by the weightings' high-pass anyway).

    Notes
    -----
    a_x = xdd + L (thdd cos th - thd^2 sin th) and a_z = ydd - L (thdd sin th + thd^2 cos th), the second
    derivatives of the body position, with (xdd, ydd, thdd) from ``model.ode(x_k, u_k, road_k)``: the
    right-hand limits at t_k (the input is held over [t_k, t_k+1)). One compiled per-sample Function mapped
    over blocks of samples (CasADi ``map``), evaluated in place on numpy buffers.
    """
    fm = _acceleration_function(problem, contact)
    n = res.x.shape[1]
    m = -(-n // _ACC_BLOCK) * _ACC_BLOCK
    # CasADi stores (rows, samples) column-major, i.e. as numpy's (samples, rows) row-major
    ins = [np.zeros((m, 6)), np.zeros((m, 2)), np.zeros((m, 2))]
    for buf, arr in zip(ins, (res.x, res.u, res.road)):
        buf[:n] = np.asarray(arr, dtype=float).T
    out = np.empty((m, 2))
    buffer, evaluate = fm.buffer()
    for k in range(0, m, _ACC_BLOCK):
        block = slice(k, k + _ACC_BLOCK)
        for i, buf in enumerate(ins):
            buffer.set_arg(i, memoryview(buf[block]))
        buffer.set_res(0, memoryview(out[block]))
        evaluate()
    return out[:n].T.copy()


def _num(value) -> float:
    return math.nan if value is None else float(value)


def run_record(spec: SweepSpec, res: SimResult) -> dict:
    """The ``RUN_VARIABLES`` of one run (module notes)."""
    p = spec.problem
    m = res.metrics()
    rec = {k: _num(m[k]) for k in ("max_abs_theta_deg", "rms_theta_deg", "speed_rms_error_kmh", "rms_tau",
                                   "rms_tau_w", "max_abs_tau", "max_abs_tau_w", "saturated_fraction",
                                   "flight_fraction")}
    rec["lift_offs"] = int(m["lift_offs"])
    rec["fell"] = bool(res.fell)
    rec["t_end_s"] = float(res.t_end)
    rec["t_fall_s"] = float(res.t_end) if res.fell else math.nan
    static = (p.vehicle.m + p.vehicle.mw) * p.vehicle.g
    rec["dlc"] = float(np.std(res.F_c) / static)
    nan_comfort = {k: math.nan for k in ("aw_z", "aw_x", "a_v", "vdv_z", "vdv_x", "mtvv_z", "mtvv_x", "crest_z",
                                         "crest_x")}
    rec.update(nan_comfort)
    rec["comfort_band"] = -1
    fs = 1.0 / (res.t[1] - res.t[0]) if res.t.size > 1 else 0.0
    if not res.fell and res.t[-1] - spec.settle_s >= 1.0 and fs >= MIN_COMFORT_FS:
        acc = body_acceleration(p, res)
        if np.all(np.isfinite(acc)):
            z = comfort.weighted_measures(acc[1], fs, "Wk", discard_s=spec.settle_s)
            x = comfort.weighted_measures(acc[0], fs, "Wd", discard_s=spec.settle_s)
            rec.update(aw_z=z["a_w"], aw_x=x["a_w"], vdv_z=z["vdv"], vdv_x=x["vdv"], mtvv_z=z["mtvv"],
                       mtvv_x=x["mtvv"], crest_z=z["crest_factor"], crest_x=x["crest_factor"])
            rec["a_v"] = math.hypot(rec["aw_x"], rec["aw_z"])
            rec["comfort_band"] = comfort.COMFORT_LABELS.index(comfort.comfort_band(rec["a_v"]))
    return rec


# ----------------------------------------------------------------------------------------------------------------
# tasks

_ROADS: dict = {}


def _roads(spec: SweepSpec) -> list[Road]:
    """The sweep's road bank (one profile per seed at the reference class), built once per process."""
    key = (repr(spec.problem.road), spec.ref_class, round(spec.road_length, 9), spec.seeds)
    if key not in _ROADS:
        _ROADS.clear()  # one sweep at a time per process
        _ROADS[key] = [Road.iso8608(spec.ref_class, spec.road_length, seed=s, problem=spec.problem)
                       for s in spec.seeds]
    return _ROADS[key]


def _initial_state(road: Road, scale: float, speed: float, theta0: float) -> list:
    y0 = scale * float(road.height(0.0))
    ydot0 = scale * float(road.slope(0.0)) * speed
    return [0.0, y0, theta0, speed, ydot0, 0.0]


def run_task(spec: SweepSpec, task: Task, progress: Callable[[float], None] | None = None) -> dict:
    """Run one task; pure (same arguments, same records, in any process).

    Parameters
    ----------
    spec : SweepSpec
    task : Task
    progress : callable, optional
        Called with the simulated time reached by the task's batch [s].

    Returns
    -------
    dict
        ``RUN_VARIABLES`` name -> ndarray (len(task.seeds),), in the order of ``task.seeds``.
    """
    _check_available(spec.controller)
    v = task.speed_kmh / 3.6
    a = spec.scale(task.road_class)
    roads = _roads(spec)
    index = {s: j for j, s in enumerate(spec.seeds)}
    th0 = math.radians(spec.theta0_deg)
    cfg = {"road": task.road_class, "problem": spec.problem.name, "controller": spec.controller}
    if spec.controller in _BATCHED:
        from .simulate import simulate_batch

        ctrl, c = _feedback(spec, v)
        runs = []
        for s in task.seeds:
            j = index[s]
            runs.append({"road": j, "scale": a, "speed": v, "x0": _initial_state(roads[j], a, v, th0), "c": c,
                         "config": dict(cfg, seed=s)})
        results = simulate_batch(spec.problem, roads, duration=spec.duration, runs=runs, dt=spec.dt,
                                 controller=ctrl, progress=progress)
    else:
        results = [_nmpc_run(spec, roads[index[s]], a, v, th0, dict(cfg, seed=s)) for s in task.seeds]
    recs = [run_record(spec, r) for r in results]
    return {k: np.array([r[k] for r in recs], dtype=_dtype(k)) for k in RUN_VARIABLES}


_NMPC: dict = {}  # built NMPC controllers per (problem, speed), once per process


def _nmpc_run(spec, road, scale, speed, theta0, cfg) -> SimResult:
    """One NMPC run (``nmpc.run_nmpc``, real-time-iteration mode, plant at ``spec.dt``).

    No solve deadline: an overrun fallback would depend on the machine's load, and the records must not.
    """
    _check_available("nmpc")
    from . import nmpc

    key = (repr(spec.problem), float(speed))
    if key not in _NMPC:
        _NMPC.clear()  # one controller at a time: each holds compiled code
        _NMPC[key] = nmpc.build_nmpc(spec.problem, speed, mode="rti")
    scaled = Road(s=road.s, heights=scale * road.heights, slopes=scale * road.slopes, label=road.label,
                  meta=road.meta)
    return nmpc.run_nmpc(spec.problem, scaled, duration=spec.duration, speed=speed,
                         x0=np.array(_initial_state(road, scale, speed, theta0)), nmpc=_NMPC[key], deadline=None,
                         plant_dt=spec.dt, config=cfg)


def _dtype(name: str):
    if name == "fell":
        return bool
    return _INT_VARIABLES.get(name, np.float64)


# ----------------------------------------------------------------------------------------------------------------
# datasets, checkpoints


def _empty_dataset(spec: SweepSpec):
    import xarray as xr

    shape = (len(spec.classes), len(spec.speeds_kmh), len(spec.seeds))
    data = {}
    for name, (unit, desc) in RUN_VARIABLES.items():
        dt = _dtype(name)
        fill = False if dt is bool else (-1 if name in _INT_VARIABLES else np.nan)
        data[name] = (("class", "speed", "seed"), np.full(shape, fill, dtype=dt), {"units": unit,
                                                                                     "long_name": desc})
    coords = {"class": ("class", np.array(spec.classes, dtype=object)),
              "speed": ("speed", np.array(spec.speeds_kmh, dtype=float), {"units": "km/h"}),
              "seed": ("seed", np.array(spec.seeds, dtype=np.int64))}
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update({"title": f"stability map: {spec.problem.name}, controller {spec.controller}",
                     "spec": json.dumps(spec.describe()),
                     "comfort_labels": json.dumps(list(comfort.COMFORT_LABELS))})
    return ds


def _cell_path(folder: Path, road_class: str, speed_kmh: float) -> Path:
    return folder / f"{road_class}_{speed_kmh:g}kmh.nc"


def netcdf_engine() -> str:
    """``h5netcdf`` (NetCDF4) when h5py is installed, else xarray's ``scipy`` engine (NetCDF3)."""
    import importlib.util

    return "h5netcdf" if importlib.util.find_spec("h5py") is not None else "scipy"


def _write_netcdf_atomic(ds, path: Path) -> None:
    """Write to a temporary file in the same folder, then rename: a reader never sees a partial file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        ds.to_netcdf(tmp, engine=netcdf_engine())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; give it the usual permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _save_cell(folder: Path, spec: SweepSpec, road_class: str, speed_kmh: float, records: dict) -> None:
    import xarray as xr

    data = {k: ("seed", np.asarray(v)) for k, v in records.items()}
    ds = xr.Dataset(data, coords={"seed": ("seed", np.array(spec.seeds, dtype=np.int64))},
                    attrs={"key": spec.key(), "class": road_class, "speed_kmh": float(speed_kmh)})
    _write_netcdf_atomic(ds, _cell_path(folder, road_class, speed_kmh))


def _load_cell(folder: Path, spec: SweepSpec, road_class: str, speed_kmh: float) -> dict | None:
    import xarray as xr

    path = _cell_path(folder, road_class, speed_kmh)
    if not path.is_file():
        return None
    try:
        with xr.open_dataset(path, engine=netcdf_engine()) as ds:
            ds = ds.load()
    except (OSError, ValueError):  # unreadable: recompute it
        return None
    if ds.attrs.get("key") != spec.key() or list(ds["seed"].values) != list(spec.seeds) or any(
            k not in ds for k in RUN_VARIABLES):
        return None
    return {k: ds[k].values.astype(_dtype(k)) for k in RUN_VARIABLES}


def _assign(ds, spec: SweepSpec, task: Task, records: dict) -> None:
    i = spec.classes.index(task.road_class)
    j = spec.speeds_kmh.index(task.speed_kmh)
    ks = [spec.seeds.index(s) for s in task.seeds]
    for name, values in records.items():
        ds[name].values[i, j, ks] = values


# ----------------------------------------------------------------------------------------------------------------
# the sweep


def run_sweep(spec: SweepSpec, *, client=None, checkpoint: str | Path | None = None, retries: int = 3,
              progress: Callable[[float], None] | None = None,
              on_cell: Callable[[str, float], None] | None = None) -> SweepResult:
    """Run (or resume) a sweep.

    Parameters
    ----------
    spec : SweepSpec
    client : distributed.Client, optional
        Run the tasks on this Dask cluster; None runs them in this process, in order.
    checkpoint : path, optional
        Folder for the cell checkpoints (a subfolder named ``spec.key()`` is used); finished cells found there
        are loaded, not recomputed. None: no checkpoints.
    retries : int
        Dask retries of a task whose worker failed or that raised.
    progress : callable, optional
        Called with the simulated seconds done so far (all runs; resumed cells count as done).
    on_cell : callable, optional
        Called with (class, speed_kmh) after each finished cell is stored (and checkpointed).

    Returns
    -------
    SweepResult
    """
    _check_available(spec.controller)
    t0 = time.perf_counter()
    ds = _empty_dataset(spec)
    folder = Path(checkpoint) / spec.key() if checkpoint is not None else None
    tasks = plan_tasks(spec)
    per_cell = {}
    for t in tasks:
        per_cell.setdefault((t.road_class, t.speed_kmh), []).append(t)
    resumed = []
    if folder is not None:
        for cell in per_cell:
            rec = _load_cell(folder, spec, *cell)
            if rec is not None:
                _assign(ds, spec, Task(cell[0], cell[1], spec.seeds), rec)
                resumed.append(cell)
    todo = [t for t in tasks if (t.road_class, t.speed_kmh) not in set(resumed)]
    run_s = spec.duration
    done_s = [len(resumed) * len(spec.seeds) * run_s]
    if progress is not None:
        progress(done_s[0])
    remaining = {cell: len(ts) for cell, ts in per_cell.items() if cell not in set(resumed)}
    computed = []

    def finish(task: Task, records: dict) -> None:
        _assign(ds, spec, task, records)
        done_s[0] += len(task.seeds) * run_s
        if progress is not None:
            progress(done_s[0])
        cell = (task.road_class, task.speed_kmh)
        remaining[cell] -= 1
        if remaining[cell] == 0:
            if folder is not None:
                i, j = spec.classes.index(cell[0]), spec.speeds_kmh.index(cell[1])
                _save_cell(folder, spec, cell[0], cell[1], {k: ds[k].values[i, j] for k in RUN_VARIABLES})
            computed.append(cell)
            if on_cell is not None:
                on_cell(*cell)

    if client is None:
        for task in todo:
            base = done_s[0]
            cb = None if progress is None else (lambda t, b=base, n=len(task.seeds): progress(b + n * t))
            finish(task, run_task(spec, task, cb))
    else:
        from distributed import as_completed

        futures = {}
        call = uuid.uuid4().hex[:8]  # new keys per call: never a stale result of an earlier sweep's task
        for k, task in enumerate(todo):
            fut = client.submit(run_task, spec, task, key=f"stability-{spec.key()}-{call}-{k}-{task.road_class}-"
                                f"{task.speed_kmh:g}-{task.seeds[0]}", retries=retries, pure=False)
            futures[fut] = task
        try:
            for fut in as_completed(list(futures)):
                finish(futures[fut], fut.result())
        except BaseException:
            client.cancel(list(futures))
            raise
    summarize(ds, spec.threshold)
    return SweepResult(dataset=ds, computed=tuple(computed), resumed=tuple(resumed),
                       wall_s=time.perf_counter() - t0)


def load_map(path):
    """A sweep Dataset saved by ``main`` (NetCDF), loaded into memory."""
    import xarray as xr

    with xr.open_dataset(path, engine=netcdf_engine()) as ds:
        return ds.load()


# ----------------------------------------------------------------------------------------------------------------
# summaries


def wilson_interval(k, n, z: float = _Z95):
    """Wilson score interval of a binomial proportion k / n (arrays broadcast); returns (lo, hi).

    lo, hi = (p + z^2 / 2n -+ z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n), p = k / n.
    """
    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    p = k / n
    denom = 1.0 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


def critical_speeds(p_fall: np.ndarray, speeds_kmh: Sequence[float], threshold: float) -> np.ndarray:
    """Per row (class) the lowest speed with P(fall) > ``threshold``; NaN where none is [km/h]."""
    p = np.asarray(p_fall, dtype=float)
    above = p > threshold
    first = np.argmax(above, axis=-1)
    v = np.asarray(speeds_kmh, dtype=float)[first]
    return np.where(above.any(axis=-1), v, np.nan)


def _nanmean(a, axis):
    a = np.asarray(a, dtype=float)
    n = np.sum(np.isfinite(a), axis=axis)
    s = np.nansum(a, axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.where(n > 0, n, 1), np.nan)


def _nanmedian(a, axis):
    a = np.asarray(a, dtype=float)
    out = np.full(np.delete(a.shape, axis), np.nan)
    it = np.ndindex(*out.shape)
    for idx in it:
        row = a[idx]
        row = row[np.isfinite(row)]
        if row.size:
            out[idx] = np.median(row)
    return out


def summarize(ds, threshold: float = 0.05):
    """Add the ``CELL_VARIABLES`` (class, speed) and ``critical_speed_kmh`` (class) to a sweep Dataset."""
    fell = ds["fell"].values
    n = np.full(fell.shape[:2], fell.shape[2], dtype=np.int32)
    k = fell.sum(axis=2).astype(np.int32)
    lo, hi = wilson_interval(k, n)
    cell = {"n_runs": n, "n_fell": k, "p_fall": k / n, "p_fall_lo": lo, "p_fall_hi": hi,
            "t_fall_median_s": _nanmedian(ds["t_fall_s"].values, 2)}
    for name in ("max_abs_theta_deg", "rms_tau", "rms_tau_w", "saturated_fraction", "flight_fraction",
                 "lift_offs", "dlc", "aw_z", "aw_x", "a_v"):
        cell[f"{name}_mean"] = _nanmean(ds[name].values, 2)
    av = cell["a_v_mean"]
    band = np.full(av.shape, -1, dtype=np.int8)
    ok = np.isfinite(av)
    if ok.any():
        band[ok] = [comfort.COMFORT_LABELS.index(b) for b in np.atleast_1d(comfort.comfort_band(av[ok]))]
    cell["comfort_band_of_mean"] = band
    for name, values in cell.items():
        unit, desc = CELL_VARIABLES[name]
        ds[name] = (("class", "speed"), np.asarray(values), {"units": unit, "long_name": desc})
    ds["critical_speed_kmh"] = (("class",), critical_speeds(ds["p_fall"].values, ds["speed"].values, threshold),
                                {"units": "km/h", "long_name": f"lowest speed with P(fall) > {threshold:g}; "
                                                               "NaN: none in the sweep"})
    ds.attrs["threshold"] = float(threshold)
    return ds


def summary_csv(ds) -> str:
    """One row per cell: class, speed and the ``CELL_VARIABLES`` (comfort band as its label)."""
    cols = list(CELL_VARIABLES)
    lines = ["class,speed_kmh," + ",".join(cols) + ",comfort_band,critical_speed_kmh"]
    crit = ds["critical_speed_kmh"].values
    for i, c in enumerate(ds["class"].values):
        for j, v in enumerate(ds["speed"].values):
            vals = []
            for name in cols:
                x = ds[name].values[i, j]
                vals.append(_csv_number(x))
            b = int(ds["comfort_band_of_mean"].values[i, j])
            vals.append(f'"{comfort.COMFORT_LABELS[b]}"' if b >= 0 else "")
            vals.append(_csv_number(crit[i]))
            lines.append(f"{c},{v:g}," + ",".join(vals))
    return "\n".join(lines) + "\n"


def _csv_number(x) -> str:
    if isinstance(x, (np.integer, int)):
        return str(int(x))
    x = float(x)
    return "" if not math.isfinite(x) else f"{x:.6g}"


# ----------------------------------------------------------------------------------------------------------------
# figures


def plot_map(ds, path, *, title: str = "") -> Path:
    """P(fall), critical speed and comfort (a_w vertical, total value a_v) over speed x class, in one PNG."""
    from . import plots

    plt = plots.plt
    from matplotlib.colors import LogNorm

    classes = [str(c) for c in ds["class"].values]
    speeds = ds["speed"].values
    thr = ds.attrs.get("threshold", 0.05)
    labels = [f"{v:g}" for v in speeds]
    with plt.rc_context(plots.STYLE):
        fig, ax = plt.subplots(2, 2, figsize=(11, 8.5))
        p = ds["p_fall"].values
        im = ax[0, 0].imshow(p, origin="lower", cmap="Reds", vmin=0, vmax=1, aspect="auto")
        crit = ds["critical_speed_kmh"].values
        for i in range(p.shape[0]):
            for j in range(p.shape[1]):
                ax[0, 0].text(j, i, f"{100 * p[i, j]:.0f}", ha="center", va="center", fontsize=7,
                              color="white" if p[i, j] > 0.6 else "black")
            if np.isfinite(crit[i]):
                j = int(np.flatnonzero(speeds == crit[i])[0])
                ax[0, 0].add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=1.6, color="k"))
        fig.colorbar(im, ax=ax[0, 0], label="P(fall)")
        ax[0, 0].set_title(f"P(fall) [%], {int(ds['n_runs'].values.flat[0])} seeds per cell "
                           f"(box: critical speed, P > {thr:g})")
        y = np.arange(len(classes))
        finite = np.isfinite(crit)
        ax[0, 1].plot(crit[finite], y[finite], "o-", color="C3", label=f"lowest speed with P(fall) > {thr:g}")
        if (~finite).any():
            ax[0, 1].plot(np.full((~finite).sum(), speeds[-1]), y[~finite], ">", color="C2", ms=8,
                          label=f"none up to {speeds[-1]:g} km/h")
        ax[0, 1].set_yticks(y, classes)
        ax[0, 1].set_xlim(0, speeds[-1] * 1.08 if speeds[-1] > 0 else 1)
        ax[0, 1].set_ylim(-0.5, len(classes) - 0.5)
        ax[0, 1].set_xlabel("critical speed [km/h]")
        ax[0, 1].set_ylabel("road class")
        ax[0, 1].legend(loc="lower left")
        ax[0, 1].set_title("critical speed per class")
        for axis, name, label in ((ax[1, 0], "aw_z_mean", "a_w vertical (Wk) [m/s^2]"),
                                  (ax[1, 1], "aw_x_mean", "a_w fore-aft (Wd) [m/s^2]")):
            a = np.ma.masked_invalid(ds[name].values)
            pos = a.compressed()
            pos = pos[pos > 0]
            norm = LogNorm(vmin=pos.min(), vmax=max(pos.max(), pos.min() * 1.01)) if pos.size else None
            im = axis.imshow(a, origin="lower", cmap="viridis", norm=norm, aspect="auto")
            for i in range(a.shape[0]):
                for j in range(a.shape[1]):
                    masked = np.ma.is_masked(a[i, j])
                    bright = norm is not None and not masked and norm(a[i, j]) > 0.6
                    axis.text(j, i, "all fell" if masked else f"{a[i, j]:.2g}", ha="center", va="center",
                              fontsize=6, color="k" if bright or masked else "w")
            if pos.size:
                cb = fig.colorbar(im, ax=axis, label=label)
                limits = [x for x in (0.315, 0.5, 0.8, 1.25, 2.0) if norm.vmin <= x <= norm.vmax]
                for x in limits:
                    cb.ax.axhline(x, color="w", lw=0.8)
            axis.set_title(f"mean {label.split(' [')[0]} of upright runs (lines: ISO 2631-1 Annex C limits)")
        for axis in (ax[0, 0], ax[1, 0], ax[1, 1]):
            axis.set_xticks(range(len(speeds)), labels)
            axis.set_yticks(range(len(classes)), classes)
            axis.set_xlabel("speed [km/h]")
            axis.set_ylabel("road class")
            axis.grid(False)
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        return plots.save_figure(fig, path)


# ----------------------------------------------------------------------------------------------------------------
# Dask


#: environment of the worker processes: Dask's defaults less MALLOC_TRIM_THRESHOLD_. Setting that variable (Dask
#: sets 65536) turns off glibc's dynamic mmap threshold, so every large temporary array is mapped and unmapped
#: anew: measured here, a batch task runs 35 % slower with it.
WORKER_ENVIRON = {"OMP_NUM_THREADS": 1, "MKL_NUM_THREADS": 1, "OPENBLAS_NUM_THREADS": 1}


def _cores() -> int:
    from .simulate import usable_cores

    return usable_cores()


def local_client(n_workers: int | None = None):
    """A LocalCluster of worker processes (one thread each, default one per core) on this machine, and its Client.

    The workers start with ``WORKER_ENVIRON``. A batch task also runs its CasADi map on threads of its own; on this
    2-core machine the map's threads gave no measurable speed-up while worker processes did (see the benchmark),
    hence one process per core.
    """
    import logging

    import dask
    from distributed import Client, LocalCluster

    with dask.config.set({"distributed.nanny.pre-spawn-environ": dict(WORKER_ENVIRON)}):
        cluster = LocalCluster(n_workers=n_workers or _cores(), threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
    return Client(cluster)


def connect(address: str, timeout: float = 5.0):
    """A Client of the Dask scheduler at ``address``; raises ConnectionError within about ``timeout`` s."""
    from distributed import Client

    try:
        return Client(address, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise ConnectionError(f"cannot connect to the Dask scheduler at {address!r} within {timeout:g} s "
                              f"({msg[:160]})") from None


# ----------------------------------------------------------------------------------------------------------------
# command line


def parse_speeds(text: str) -> tuple:
    """``start:stop:step`` (stop included), ``a,b,c`` or one value, in km/h, each in [0, 200], increasing."""
    from .cli.common import UsageError

    allowed = "expected START:STOP:STEP (stop included) or a comma list, in km/h within [0, 200], increasing"
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            a, b, st = parts
            if not (all(math.isfinite(x) for x in parts) and st > 0 and b >= a):
                raise ValueError
            n = int(math.floor((b - a) / st + 1e-9)) + 1
            if n > 1000:
                raise ValueError
            values = tuple(round(a + k * st, 9) for k in range(n))
        else:
            values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise UsageError(f"--speeds {text!r} is not allowed; {allowed}") from None
    if not values or not all(math.isfinite(v) and 0 <= v <= 200 for v in values) or any(
            b <= a for a, b in zip(values, values[1:])):
        raise UsageError(f"--speeds {text!r} is not allowed; {allowed}")
    return values


MAX_SEEDS = 200  # road seeds per cell (all are compiled into one road bank)
MAX_RUN_SECONDS_PER_CELL = 4000.0  # seeds x duration [s]: a cell's trajectories are held in memory at once


def parse_classes(text: str | None, problem: Problem) -> tuple:
    """``A-H`` (the problem's classes in that range), ``A,C,H`` or a mix; None: all of the problem's classes."""
    from .cli.common import UsageError

    table = class_table(problem)
    allowed = sorted(table)
    if text is None:
        return tuple(allowed)
    chosen = []
    for item in str(text).upper().replace(" ", "").split(","):
        if len(item) == 3 and item[1] == "-" and item[0] in "ABCDEFGH" and item[2] in "ABCDEFGH" \
                and item[0] <= item[2]:
            picked = [c for c in allowed if item[0] <= c <= item[2]]
            if not picked:
                raise UsageError(f"--classes {text!r}: problem {problem.name!r} has no class in {item}; it has "
                                 f"{', '.join(allowed)}")
        elif item in table:
            picked = [item]
        else:
            raise UsageError(f"--classes {text!r} is not allowed; expected classes of problem {problem.name!r} "
                             f"({', '.join(allowed)}) as a range like A-H or a list like A,C,H")
        chosen.extend(c for c in picked if c not in chosen)
    return tuple(sorted(chosen))


def _parser():
    from .cli.common import ArgParser

    parser = ArgParser(prog="python -m segway_ocp.stability",
                       description="Stability maps over road class x speed x road seed (P(fall), critical "
                                   "speeds, ISO 2631-1 comfort, lift-off), in-process or on Dask.")
    parser.add_argument("--problem", default="transporter",
                        help="problem name under problems/ or a TOML path (default transporter)")
    parser.add_argument("--controller", default=None, choices=CONTROLLERS,
                        help="lqr (needs segway_ocp.lqr), pd, nmpc (needs segway_ocp.nmpc) or open (default lqr "
                             "if available, else pd)")
    parser.add_argument("--classes", default=None,
                        help="road classes, a range like A-H or a list like A,C,H (default: all of the problem's)")
    parser.add_argument("--speeds", default="5:40:5",
                        help="speeds [km/h]: START:STOP:STEP with STOP included, or a list (default 5:40:5)")
    parser.add_argument("--seeds", type=int, default=20,
                        help="road seeds per cell, 1-200, seeds x duration <= 4000 s (default 20)")
    parser.add_argument("--first-seed", type=int, default=0, help="first road seed, >= 0 (default 0)")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated time per run [s] (default 20)")
    parser.add_argument("--dt", type=float, default=1e-3, help="RK4 step and sample period [s] (default 0.001)")
    parser.add_argument("--theta0", type=float, default=5.0,
                        help="initial pitch [deg] (default 5; upright runs stay upright on any road)")
    parser.add_argument("--settle", type=float, default=3.0,
                        help="start of each run left out of the comfort measures [s] (default 3)")
    parser.add_argument("--threshold", type=float, default=0.05,
                        help="P(fall) above which a speed is critical (default 0.05)")
    parser.add_argument("--scheduler", default=None,
                        help="'local' for a LocalCluster on this machine, or a Dask scheduler ADDRESS "
                             "(tcp://host:port); default: in-process")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes of --scheduler local, one thread each (default: one per core)")
    parser.add_argument("--timeout", type=float, default=5.0,
                        help="seconds to wait for --scheduler ADDRESS (default 5)")
    parser.add_argument("--out", default=None, help="output folder (default results/stability/)")
    parser.add_argument("--fresh", action="store_true", help="ignore checkpoints of earlier runs")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON record on the last line of standard output (no progress bar)")
    return parser


def _spec_from_args(args) -> SweepSpec:
    from .cli.common import UsageError
    from .problem import ProblemError, load_problem

    try:
        problem = load_problem(args.problem)
    except ProblemError as exc:
        raise UsageError(f"--problem: {exc}") from None
    controller = args.controller or default_controller()
    if controller in ("lqr", "nmpc") and not _have(controller):
        raise UsageError(f"--controller {controller} is not available: segway_ocp.{controller} is not part of "
                         f"this installation yet; available: {', '.join(available_controllers())}")
    classes = parse_classes(args.classes, problem)
    speeds = parse_speeds(args.speeds)
    # a cell is one batch holding every seed's road and trajectory in memory: bound it (about 0.5 GB)
    if not 1 <= args.seeds <= MAX_SEEDS:
        raise UsageError(f"--seeds {args.seeds} is not allowed; expected an integer in [1, {MAX_SEEDS}]")
    if math.isfinite(args.duration) and args.seeds * args.duration > MAX_RUN_SECONDS_PER_CELL:
        raise UsageError(f"--seeds {args.seeds} with --duration {args.duration:g} is not allowed; expected "
                         f"seeds x duration <= {MAX_RUN_SECONDS_PER_CELL:g} s per cell")
    if args.first_seed < 0:
        raise UsageError(f"--first-seed {args.first_seed} is not allowed; expected an integer >= 0")
    if args.workers is None:
        args.workers = _cores()
    if args.workers < 1:
        raise UsageError(f"--workers {args.workers} is not allowed; expected an integer >= 1")
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise UsageError(f"--timeout {args.timeout:g} is not allowed; expected seconds > 0")
    names = {"duration": "--duration", "dt": "--dt", "theta0_deg": "--theta0", "settle_s": "--settle",
             "threshold": "--threshold"}
    try:
        return SweepSpec(problem=problem, controller=controller, classes=classes, speeds_kmh=speeds,
                         seeds=tuple(range(args.first_seed, args.first_seed + args.seeds)),
                         duration=args.duration, dt=args.dt, theta0_deg=args.theta0, settle_s=args.settle,
                         threshold=args.threshold)
    except ValueError as exc:
        msg = str(exc)
        for field, flag in names.items():
            if msg.startswith(field + " ="):
                msg = flag + msg[len(field) + 2:]
        raise UsageError(msg) from None


def _print_tables(ds, spec: SweepSpec, file=None) -> None:
    file = file or sys.stdout
    speeds = ds["speed"].values
    head = "class " + "".join(f"{v:>9g}" for v in speeds)
    print(f"P(fall) [%], {len(spec.seeds)} seeds per cell, speed [km/h]:", file=file)
    print("  " + head, file=file)
    for i, c in enumerate(ds["class"].values):
        print(f"  {c:<5} " + "".join(f"{100 * p:9.0f}" for p in ds["p_fall"].values[i]), file=file)
    print("mean a_v (ISO 2631-1 total value, upright runs) [m/s^2]:", file=file)
    print("  " + head, file=file)
    for i, c in enumerate(ds["class"].values):
        row = "".join(f"{a:9.3g}" if math.isfinite(a) else f"{'all fell':>9}" for a in ds["a_v_mean"].values[i])
        print(f"  {c:<5} " + row, file=file)
    print(f"critical speed (lowest with P(fall) > {spec.threshold:g}) [km/h]:", file=file)
    for c, v in zip(ds["class"].values, ds["critical_speed_kmh"].values):
        print(f"  {c:<5} " + (f"{v:g}" if math.isfinite(v) else f"none up to {speeds[-1]:g}"), file=file)


def main(argv=None) -> int:
    """``python -m segway_ocp.stability``: a stability map (see the module notes and ``--help``)."""
    from .cli import common as cli
    from .results import write_json_atomic, write_text_atomic

    parser = _parser()
    args = cli.parse(parser, argv)
    if args is None:
        return 2
    try:
        spec = _spec_from_args(args)
    except cli.UsageError as exc:
        return cli.fail(parser, exc)
    client = None
    try:
        if args.scheduler is not None:
            if args.scheduler == "local":
                client = local_client(args.workers)
            else:
                try:
                    client = connect(args.scheduler, args.timeout)
                except ConnectionError as exc:
                    return cli.fail(parser, f"--scheduler: {exc}")
        out = cli.out_dir(args, "stability")
        stem = out / f"{spec.problem.name}_{spec.controller}"
        checkpoint = out / "checkpoints"
        if args.fresh:
            _clear_checkpoints(checkpoint / spec.key())
        with cli.Progress(spec.n_runs * spec.duration, enabled=not args.json) as bar:
            res = run_sweep(spec, client=client, checkpoint=checkpoint, progress=bar.update)
    finally:
        if client is not None:
            cluster = getattr(client, "cluster", None)
            client.close()
            if cluster is not None and args.scheduler == "local":
                cluster.close()
    ds = res.dataset
    nc = stem.with_suffix(".nc")
    _write_netcdf_atomic(ds, nc)
    csv = stem.parent / f"{stem.name}_summary.csv"
    write_text_atomic(csv, summary_csv(ds))
    title = (f"stability map: {spec.problem.name}, {spec.controller}, {len(spec.seeds)} seeds x "
             f"{spec.duration:g} s, theta0 {spec.theta0_deg:g} deg")
    png = plot_map(ds, stem.with_suffix(".png"), title=title)
    crit = {str(c): (float(v) if math.isfinite(v) else None)
            for c, v in zip(ds["class"].values, ds["critical_speed_kmh"].values)}
    rec = {**spec.describe(), "runs": spec.n_runs, "cells_computed": len(res.computed),
           "cells_resumed": len(res.resumed), "scheduler": args.scheduler or "in-process",
           "critical_speed_kmh": crit,
           "p_fall": _nested(ds["p_fall"].values), "a_v_mean": _nested(ds["a_v_mean"].values),
           "aw_z_mean": _nested(ds["aw_z_mean"].values), "aw_x_mean": _nested(ds["aw_x_mean"].values),
           "wall_s": res.wall_s, "files": [str(nc), str(csv), str(png)]}
    write_json_atomic(stem.with_suffix(".json"), rec)
    if args.json:
        print(json.dumps(rec))
    else:
        print(title)
        _print_tables(ds, spec)
        print(f"cells computed {len(res.computed)}, resumed {len(res.resumed)}; wall {res.wall_s:.1f} s")
        print("files: " + ", ".join(rec["files"]))
    return 0


def _nested(a) -> list:
    return [[(float(x) if math.isfinite(x) else None) for x in row] for row in np.asarray(a, dtype=float)]


def _clear_checkpoints(folder: Path) -> None:
    if folder.is_dir():
        for f in folder.glob("*.nc"):
            f.unlink()


if __name__ == "__main__":
    # run the package's module, not a second copy of it under the name __main__
    from segway_ocp.stability import main as _main

    sys.exit(_main())
