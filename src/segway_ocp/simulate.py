"""Simulation: fixed-step RK4 (compiled CasADi loops) and CVODES, open or closed loop, over a road.

Conventions: SPEC section 1. Speeds are m/s in the library (km/h only on the command line). Every run starts at
``controllers.start_state`` (SPEC section 3a) unless ``x0`` is given.

How the switching contact is handled
------------------------------------
- **RK4** evaluates the switching law at every stage. A touchdown or lift-off inside a step costs that step
  its order (local error O(dt^2) instead of O(dt^5)); with the default 1 ms step, short against the tyre's
  time constants, the global error stays at the level CVODES confirms in the tests.
- **CVODES** integrates between contact events: within a segment the contact mode is fixed and the force
  law smooth (contact: the model's ``linear`` law k delta + c delta_dot, flight: F = 0); the event
  g = min(delta, k delta + c delta_dot) = 0 is located by bisection to 1e-12 of the sample and the integration
  restarts in the new mode. At most ``EVENT_CAP`` events are located per sample; a sample that needs more is
  finished in its current mode and counted (``stats["event_cap_hits"]``), never cut short.

Controllers
-----------
The input is held over each sample (zero-order hold) and saturated at the problem's torque limits.

- ``None``: zero torques (plus an optional open-loop sequence ``u_ff``);
- a ``Controller``: a CasADi Function ``(t, x, c) -> u`` with a parameter vector ``c``; it is compiled into
  the loop (``linear_feedback`` builds u = -K (x - x_ref(t)) this way);
- a Python callable ``(t, x) -> u``, called once per sample.

A non-finite controller output is replaced by zero torque for that sample and counted
(``stats["controller_bad_outputs"]``, shown in summaries and ``--json``). A fall (|theta| beyond the problem's
fall angle) or a non-finite state ends the run; the result's ``status`` (``results.RunStatus``) says why, and
the trajectory ends at the last valid sample, never a NaN.

Limits: a run holds at most ``MAX_SAMPLES`` samples and ``MAX_STEPS`` RK4 steps (checked before anything is
allocated).
"""

from __future__ import annotations

import math
import sys
import time
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from ._casadi import BoundedCache, compiled_function, dense_call, digest, jit_options, rk4, usable_cores
from ._cvodes import EVENT_CAP, CvodesSampler
from .controllers import Controller, Run, as_controller, as_run, batch_runs, linear_feedback, pd_balance, \
    run_arrays, start_state
from .loop import law_run_arrays, law_runs, road_table
from .model import contact_force, ode, params
from .problem import Problem
from .results import RunStatus, SimResult
from .road import Road, road_bank

__all__ = ["Controller", "Run", "linear_feedback", "pd_balance", "rk4", "simulate", "simulate_batch",
           "batch_runs", "plant_step", "check_run_length", "jit_options", "compiled_function", "run_message",
           "INTEGRATORS", "MAX_SAMPLES", "MAX_STEPS", "EVENT_CAP", "SAMPLE_OUTPUTS"]

INTEGRATORS = ("rk4", "cvodes")
MAX_SAMPLES = 4_000_000  # samples one run may store (3600 s at 1 ms; about 0.5 GB of arrays) [-]
MAX_STEPS = 40_000_000  # RK4 steps one run may take [-]
SAMPLE_OUTPUTS = ("xa_next", "u", "road", "F_c", "saturated", "status", "bad_u")
_FINITE_BOUND = 1e8  # a state entry beyond this counts as divergence [SI]
NX_ALIVE = 6  # index of the alive flag in the augmented state [x; alive]
_STOPPED = -1.0  # status output of a sample after the run has stopped (not a RunStatus)


# ----------------------------------------------------------------------------------------------------------------
# building blocks

def _u_max(problem: Problem) -> np.ndarray:
    return np.asarray(problem.limits.u_max, dtype=float)


def _plant_rhs(problem: Problem, bank: ca.Function, contact: str, smoothing: float | None = None) -> ca.Function:
    """Plant dynamics with the road read at the wheel: ``(x, u, p=[j, a]) -> xdot``."""
    f = ode(problem, contact, smoothing=smoothing)
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", 2)
    return ca.Function("plant", [x, u, p], [f(x, u, bank(x[0], p[0], p[1]))], ["x", "u", "p"], ["xdot"])


def _finite_input(u_raw):
    """(u with non-finite entries set to 0, 1 if any entry was non-finite): |u| < inf is false for NaN too."""
    fin = ca.fabs(u_raw) < ca.inf
    bad = 0
    for i in range(u_raw.numel()):
        bad = ca.logic_or(bad, ca.logic_not(fin[i]))
    return ca.if_else(fin, u_raw, 0), bad


def _sample_function(problem: Problem, bank: ca.Function, dt: float, n_sub: int, contact: str,
                     ctrl: Controller | None, fall: float, smoothing: float | None = None) -> ca.Function:
    """One closed-loop sample ``(xa[7], t, u_ff[2], c, p[2])`` -> the named ``SAMPLE_OUTPUTS``.

    ``xa = [x; alive]``. Outputs: ``xa_next``; ``u`` applied [N m]; ``road`` [yr, yr'] and ``F_c`` [N] at the
    sample's start; ``saturated`` (2) 1 where the input is at its bound; ``status`` a ``RunStatus`` value for
    this sample (``_STOPPED`` once the run has ended); ``bad_u`` 1 if the controller output was non-finite.
    """
    step = rk4(_plant_rhs(problem, bank, contact, smoothing), dt, n_sub)
    Fc = contact_force(problem, contact, smoothing=smoothing)
    lim = _u_max(problem)
    xa = ca.SX.sym("xa", 7)
    t = ca.SX.sym("t")
    uff = ca.SX.sym("u_ff", 2)
    nc = 1 if ctrl is None else max(1, ctrl.fn.size1_in(2))  # never empty: gcc warns on 0-length copies
    c = ca.SX.sym("c", nc)
    p = ca.SX.sym("p", 2)
    x, alive = xa[:6], xa[6]
    u_raw, bad = (uff, 0) if ctrl is None else _finite_input(uff + ctrl.fn(t, x, c[:ctrl.fn.size1_in(2)]))
    u = ca.fmin(ca.fmax(u_raw, -lim), lim)
    cand = step(x, u, p)
    finite = 1
    for i in range(6):
        finite = ca.logic_and(finite, ca.fabs(cand[i]) < _FINITE_BOUND)
    upright = ca.fabs(cand[2]) <= fall
    ok = ca.logic_and(ca.logic_and(alive > 0.5, finite), upright)
    status = ca.if_else(alive < 0.5, _STOPPED,
                        ca.if_else(finite, ca.if_else(upright, int(RunStatus.COMPLETED), int(RunStatus.FELL)),
                                   int(RunStatus.DIVERGED)))
    rd = bank(x[0], p[0], p[1])
    outs = [ca.vertcat(ca.if_else(ok, cand, x), ok), u, rd, Fc(x, rd), ca.fabs(u_raw) >= lim, status, bad]
    return ca.Function("sample", [xa, t, uff, c, p], outs, ["xa", "t", "u_ff", "c", "p"], list(SAMPLE_OUTPUTS))


def plant_step(problem: Problem, road: Road, dt: float, n_sub: int = 1, *, contact: str = "switching",
               jit: bool = True) -> ca.Function:
    """The plant over one held-input sample on ``road``: ``(x0[6] SI, u[2] N m) -> xf[6]``.

    RK4 with ``n_sub`` steps of ``dt`` [s]; JIT-compiled when ``jit`` and a compiler are available.
    """
    bank = road_bank([road])
    step = rk4(_plant_rhs(problem, bank, contact), dt, n_sub)
    x0 = ca.SX.sym("x0", 6)
    u = ca.SX.sym("u", 2)
    fn, _ = compiled_function("plant_step", [x0, u], [step(x0, u, ca.DM([0, 1]))], ["x0", "u"], ["xf"], jit)
    return fn


# compiled chunk functions are kept for reuse (same problem, road bank, dt, controller structure)
_CHUNKS = BoundedCache(6)
_FORCES = BoundedCache(4)  # model.contact_force per problem and law (built once, not per run)


def _chunk_function(problem, roads, dt, n_sub, contact, ctrl, fall, chunk, jit, n_runs=1, smoothing=None):
    """The compiled chunk of ``chunk`` samples (cached), mapped over ``n_runs`` runs when more than one."""
    key = digest(params(problem), problem.limits, contact, smoothing, dt, n_sub, fall, chunk, jit,
                 ctrl.fn.serialize() if ctrl is not None else None, len(roads),
                 *[np.concatenate([r.heights, r.slopes]) for r in roads])

    def build():
        t0 = time.perf_counter()
        sample = _sample_function(problem, road_bank(roads), dt, n_sub, contact, ctrl, fall, smoothing)
        acc = sample.mapaccum("chunk", chunk)
        ins = [ca.MX.sym("xa", 7), ca.MX.sym("t", 1, chunk), ca.MX.sym("u_ff", 2, chunk),
               ca.MX.sym("c", sample.size1_in(3)), ca.MX.sym("p", 2)]
        fn, compiled = compiled_function("chunk_run", ins, acc(*ins), ["xa", "t", "u_ff", "c", "p"],
                                         list(SAMPLE_OUTPUTS), jit)
        return fn, compiled, time.perf_counter() - t0

    fn, compiled, build_s = _CHUNKS.get(key, build)
    if n_runs > 1:
        # the compiled chunk evaluated for every run on threads (a map with non-repeated inputs runs serially,
        # so the small time row is repeated per run)
        fn = fn.map(n_runs, "thread", usable_cores())
    return fn, compiled, build_s


# ----------------------------------------------------------------------------------------------------------------
# arguments

def check_run_length(duration: float, sample_time: float, steps_per_sample: int = 1) -> int:
    """The number of samples of a run, or ValueError when it is below one or beyond the bounds.

    Parameters
    ----------
    duration : float
        Simulated time [s].
    sample_time : float
        Sample (controller) period [s].
    steps_per_sample : int
        Integration steps per sample (dimensionless).

    Returns
    -------
    int
        round(duration / sample_time), at least 1, at most ``MAX_SAMPLES`` and ``MAX_STEPS / steps_per_sample``.
    """
    n = int(round(duration / sample_time))
    if n < 1:
        raise ValueError(f"duration = {duration!r} is shorter than one sample ({sample_time:g} s)")
    if n > MAX_SAMPLES or n * steps_per_sample > MAX_STEPS:
        raise ValueError(f"duration = {duration!r} s at {sample_time:g} s per sample is {n} samples and "
                         f"{n * steps_per_sample} steps; at most {MAX_SAMPLES} samples and {MAX_STEPS} steps "
                         "are allowed")
    return n


def _check_run_args(duration, dt, n_sub, speed, integrator):
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} is not allowed; expected a number > 0 [s]")
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 0 < dt <= 0.1):
        raise ValueError(f"dt = {dt!r} is not allowed; expected a number in (0, 0.1] [s]")
    if not (isinstance(n_sub, int) and n_sub >= 1):
        raise ValueError(f"n_sub = {n_sub!r} is not allowed; expected an integer >= 1")
    if not (isinstance(speed, (int, float)) and math.isfinite(speed)):
        raise ValueError(f"speed = {speed!r} is not allowed; expected a finite number [m/s]")
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator = {integrator!r} is not allowed; expected one of {', '.join(INTEGRATORS)}")
    return check_run_length(duration, dt * n_sub, n_sub)


def _check_vectors(x0, u_ff, n, speed):
    x0 = start_state(speed) if x0 is None else np.asarray(x0, dtype=float).ravel()
    if x0.shape != (6,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 = {x0!r} is not allowed; expected 6 finite numbers")
    u_ff = np.zeros((2, n)) if u_ff is None else np.asarray(u_ff, dtype=float)
    if u_ff.shape != (2, n) or not np.all(np.isfinite(u_ff)):
        raise ValueError(f"u_ff has shape {u_ff.shape} or non-finite entries; expected (2, {n}) finite "
                         f"torques [N m] for {n} samples")
    return x0, u_ff


def _controller_name(ctrl, pyctrl) -> str:
    if ctrl is not None:
        return ctrl.name
    return "open loop" if pyctrl is None else getattr(pyctrl, "__name__", "python callable")


# ----------------------------------------------------------------------------------------------------------------
# single runs

def simulate(problem: Problem, road: Road, *, duration: float, speed: float = 0.0, dt: float = 1e-3,
             n_sub: int = 1, integrator: str = "rk4", controller=None, u_ff: np.ndarray | None = None,
             x0: np.ndarray | None = None, contact: str = "switching", smoothing: float | None = None,
             stop_on_fall: bool = True, jit: bool = True, rtol: float = 1e-10, atol: float = 1e-10,
             chunk: int = 1000, progress: Callable[[float], None] | None = None, config: dict | None = None,
             road_as_data: bool = True) -> SimResult:
    """Simulate the vehicle over ``road`` for ``duration`` seconds.

    Parameters
    ----------
    problem : Problem
    road : Road
        The road, read at the wheel position s = x [m].
    duration : float
        Simulated time [s].
    speed : float
        Reference forward speed [m/s]; also the initial speed unless ``x0`` is given.
    dt : float
        RK4 step [s]; the sample (controller) period is ``dt * n_sub``.
    n_sub : int
        RK4 steps per sample (dimensionless).
    integrator : {"rk4", "cvodes"}
    controller : None, Controller, casadi.Function or callable
        See the module notes.
    u_ff : (2, n_samples) array, optional
        Open-loop inputs added to the controller's output [N m].
    x0 : (6,) array, optional
        Initial state (SI; default ``controllers.start_state(speed)`` = [0, 0, 0, speed, 0, 0]).
    contact : {"switching", "smooth"}
        Tyre law of the plant.
    smoothing : float, optional
        Smoothing length of the ``smooth`` law as a fraction of the static deflection (dimensionless).
    stop_on_fall : bool
        End the run when |theta| passes the fall angle (a non-finite state always ends it).
    jit : bool
        JIT-compile the RK4 loop with gcc; a failed build runs on CasADi's VM and says so
        (``stats["compiled"]`` False).
    rtol, atol : float
        CVODES tolerances (dimensionless; atol in SI state units).
    chunk : int
        Samples per compiled RK4 chunk (the Python loop runs over chunks; road as data: ``loop.LAW_BLOCK``).
    progress : callable, optional
        Called with the simulated time [s] after each chunk or sample batch.
    road_as_data : bool
        With a compiled ``Controller``, the switching contact, no ``u_ff`` and ``jit``: the road is a table
        input (``loop.law_chunk``: one compile for every road); otherwise embedded (``road.road_bank``).
    config : dict, optional
        Extra entries for the result's ``config`` (problem name, road label, ...).

    Returns
    -------
    SimResult
        With ``status`` (``RunStatus``) and ``stats`` holding ``compiled``, ``controller_bad_outputs`` and, for
        CVODES, ``events`` and ``event_cap_hits``.
    """
    n = _check_run_args(duration, dt, n_sub, speed, integrator)
    if integrator == "cvodes" and contact != "switching":
        raise ValueError("integrator 'cvodes' integrates the switching contact between events; "
                         "use contact='switching'")
    ctrl, pyctrl = as_controller(controller)
    x0, u_ff = _check_vectors(x0, u_ff, n, speed)
    h = dt * n_sub
    fall = problem.limits.fall_angle if stop_on_fall else math.inf
    cfg = {"integrator": integrator, "dt_s": dt, "sample_s": h, "duration_s": duration, "speed_m_s": speed,
           "speed_kmh": speed * 3.6, "contact": contact, "smoothing": smoothing, "road_label": road.label,
           "controller": _controller_name(ctrl, pyctrl), "problem": problem.name, **(config or {})}
    wall0 = time.perf_counter()
    if integrator == "cvodes":
        X, Y, stats = _run_cvodes(problem, road, n, h, ctrl, pyctrl, u_ff, x0, fall, rtol, atol, progress)
    elif pyctrl is None and road_as_data and jit and ctrl is not None and contact == "switching" and not u_ff.any():
        X, Y, stats = _run_table(problem, road, n, h, (dt, n_sub, None, None, fall, jit, chunk), ctrl, x0, progress)
    elif pyctrl is None:
        X, Y, stats = _run_rk4(problem, road, n, h, (dt, n_sub, contact, smoothing, fall, jit, chunk), ctrl,
                               u_ff, x0, progress)
    else:
        X, Y, stats = _run_rk4_python(problem, road, n, h, (dt, n_sub, contact, smoothing, fall, jit), pyctrl,
                                      u_ff, x0, progress)
    stats["wall_s"] = time.perf_counter() - wall0
    return _assemble(problem, road, X, Y, h, cfg, stats, contact, smoothing)


def _run_table(problem, road, n, h, how, ctrl, x0, progress):
    """A compiled law, switching contact: ``loop.law_runs``, the road a table input (no compile per road)."""
    dt, n_sub, _, _, fall, jit, _ = how
    tick = None if progress is None else (lambda k: progress(k * h))
    raw, k, compiled, build_s = law_runs(problem, ctrl, road_table([road]), [(x0, ctrl.c, 0, 1.0)], n, dt, n_sub,
                                         fall, jit, progress=tick)
    X, Y = law_run_arrays(raw, 0, k)
    stats = {"steps": k * n_sub, "compiled": compiled, "jit_requested": bool(jit and jit_options()),
             "build_s": build_s, "road_as_data": True}
    return X, Y, stats


def _run_rk4(problem, road, n, h, how, ctrl, u_ff, x0, progress):
    """Compiled chunks of samples; the Python loop runs over chunks."""
    dt, n_sub, contact, smoothing, fall, jit, chunk = how
    cvec = np.zeros(1) if ctrl is None or ctrl.c.size == 0 else ctrl.c
    p = np.array([0.0, 1.0])
    xa = np.append(x0, 1.0)
    chunk = max(1, min(chunk, n))
    fn, compiled, build_s = _chunk_function(problem, [road], dt, n_sub, contact, ctrl, fall, chunk, jit,
                                            smoothing=smoothing)
    stats = {"steps": 0, "compiled": compiled, "jit_requested": bool(jit and jit_options()), "build_s": build_s}
    call = dense_call(fn)
    Xs, Ys, k = [xa[:, None]], [], 0
    while k < n:
        m = min(chunk, n - k)
        uu = np.zeros((2, chunk))
        uu[:, :m] = u_ff[:, k:k + m]
        outs = call(xa, ((k + np.arange(chunk)) * h)[None, :], uu, cvec, p)
        Xs.append(outs[0][:, :m])
        Ys.append([o[:, :m] for o in outs[1:]])
        xa = Xs[-1][:, -1]
        k += m
        stats["steps"] += m * n_sub
        if progress is not None:
            progress(k * h)
        if xa[6] < 0.5:
            break
    return np.hstack(Xs), _stack_outputs(Ys), stats


def _stack_outputs(chunks: list[list[np.ndarray]]) -> dict:
    """Per-chunk output lists (order ``SAMPLE_OUTPUTS[1:]``) -> name -> (rows, samples) array."""
    names = SAMPLE_OUTPUTS[1:]
    if not chunks:
        rows = (2, 2, 1, 2, 1, 1)
        return {name: np.zeros((r, 0)) for name, r in zip(names, rows)}
    return {name: np.hstack([np.atleast_2d(c[i]) for c in chunks]) for i, name in enumerate(names)}


def _python_input(pyctrl, t, x, uff):
    """A Python controller's output plus ``uff``, with non-finite entries zeroed; (u, bad: bool)."""
    u = np.asarray(pyctrl(t, x), dtype=float).ravel()
    if u.shape != (2,):
        return np.zeros(2) + uff, True
    bad = not np.all(np.isfinite(u))
    return np.where(np.isfinite(u), u, 0.0) + uff, bad


def _run_rk4_python(problem, road, n, h, how, pyctrl, u_ff, x0, progress):
    """A Python controller: one compiled sample per call, the controller called in between."""
    dt, n_sub, contact, smoothing, fall, jit = how
    sample = _sample_function(problem, road_bank([road]), dt, n_sub, contact, None, fall, smoothing)
    ins = sample.mx_in()
    fn, compiled = compiled_function("sample_run", ins, sample.call(ins), ["xa", "t", "u_ff", "c", "p"],
                                     list(SAMPLE_OUTPUTS), jit)
    stats = {"steps": 0, "compiled": compiled, "jit_requested": bool(jit and jit_options())}
    call = dense_call(fn)
    p = np.array([0.0, 1.0])
    xa = np.append(x0, 1.0)
    Xs, Ys = [xa[:, None]], []
    for k in range(n):
        t = k * h
        u, bad = _python_input(pyctrl, t, xa[:6], u_ff[:, k])
        outs = call(xa, t, u, np.zeros(1), p)
        outs[-1] = outs[-1] + bad  # bad_u: the compiled sample saw a clean input
        xa = outs[0].ravel()
        Xs.append(xa[:, None])
        Ys.append(outs[1:])
        stats["steps"] += n_sub
        if progress is not None and k % 100 == 0:
            progress(t)
        if xa[6] < 0.5:
            break
    return np.hstack(Xs), _stack_outputs(Ys), stats


def run_message(problem: Problem, code: int, t_end: float) -> str:
    """The result message of a stop code after ``t_end`` [s] (kept for old callers): ``RunStatus.describe``."""
    status = RunStatus(code) if code in tuple(RunStatus) else RunStatus.COMPLETED
    return status.describe(t_end, problem.limits.fall_angle_deg)


def _end_status(status_row: np.ndarray) -> tuple[RunStatus, int | None]:
    """(how the run ended, index of the failing sample or None)."""
    bad = np.flatnonzero(status_row > 0)
    if bad.size:
        return RunStatus(int(status_row[bad[0]])), int(bad[0])
    return RunStatus.COMPLETED, None


def _assemble(problem, road, X, Y, h, cfg, stats, contact, smoothing=None):
    """SimResult from the states after each sample X (7, 1 + m) and the named sample outputs Y (., m)."""
    status, k = _end_status(Y["status"][0])
    if k is not None:  # the sample that failed: the valid trajectory ends at its start
        X = X[:, :k + 1]
        Y = {name: a[:, :k] for name, a in Y.items()}
    stats["controller_bad_outputs"] = int(np.sum(Y["bad_u"] > 0.5))
    x = X[:6]
    # outputs at the final state: its road and tyre force; the input is the last applied one
    rd = np.array([float(road.height(x[0, -1])), float(road.slope(x[0, -1]))])
    F_end = float(_FORCES.get(digest(params(problem), problem.contact, contact, smoothing),
                              lambda: contact_force(problem, contact, smoothing=smoothing))(x[:, -1], rd))
    last = (lambda a: a[:, -1:]) if Y["u"].shape[1] else (lambda a: np.zeros((a.shape[0], 1)))
    u = np.hstack([Y["u"], last(Y["u"])])
    sat = np.hstack([Y["saturated"], last(Y["saturated"])]) > 0.5
    road_arr = np.hstack([Y["road"], rd[:, None]])
    F_c = np.append(Y["F_c"][0], F_end)
    t = np.arange(x.shape[1]) * h
    # the smooth law never reaches exactly zero force: there contact means a compressed tyre
    in_contact = F_c > 0 if contact == "switching" else (
        road_arr[0] - x[1] + problem.vehicle.static_deflection > 0)
    n_planned = int(round(cfg["duration_s"] / h))
    return SimResult(t=t, x=x, u=u, road=road_arr, contact=in_contact, F_c=F_c, saturated=sat,
                     fell=status.stopped_early, t_end=float(t[-1]),
                     success=not status.stopped_early and x.shape[1] == n_planned + 1,
                     message=status.describe(float(t[-1]), problem.limits.fall_angle_deg), config=cfg,
                     stats=stats, status=status)


# ---------------------------------------------------------------------------------------------------------------
# CVODES with event location

def _cvodes_input(ctrl, pyctrl, t, x, uff):
    """(input before saturation with non-finite entries zeroed [N m], bad: bool)."""
    if pyctrl is not None:
        return _python_input(pyctrl, t, x, uff)
    u = ctrl(t, x) if ctrl is not None else np.zeros(2)
    bad = not np.all(np.isfinite(u))
    return np.where(np.isfinite(u), u, 0.0) + uff, bad


def _run_cvodes(problem, road, n, h, ctrl, pyctrl, u_ff, x0, fall, rtol, atol, progress):
    cv = CvodesSampler(problem, road, h, rtol, atol)
    Fc = contact_force(problem, "switching")
    lim = _u_max(problem)
    x = x0.copy()
    Xs, Ys = [np.append(x, 1.0)[:, None]], []
    for k in range(n):
        t = k * h
        u_raw, bad = _cvodes_input(ctrl, pyctrl, t, x, u_ff[:, k])
        u = np.clip(u_raw, -lim, lim)
        rd = np.array([float(road.height(x[0])), float(road.slope(x[0]))])
        xs, status = cv.sample(x, u)
        if status is RunStatus.COMPLETED and not (np.all(np.isfinite(xs)) and np.all(np.abs(xs) < _FINITE_BOUND)):
            status = RunStatus.DIVERGED
        if status is RunStatus.COMPLETED and abs(xs[2]) > fall:
            status = RunStatus.FELL
        Ys.append([u[:, None], rd[:, None], np.array([[float(Fc(x, rd))]]), (np.abs(u_raw) >= lim)[:, None],
                   np.array([[float(status)]]), np.array([[float(bad)]])])
        if status.stopped_early:
            Xs.append(np.append(x, 0.0)[:, None])
            break
        x = xs
        Xs.append(np.append(x, 1.0)[:, None])
        if progress is not None and k % 100 == 0:
            progress(t)
    stats = dict(cv.stats, steps=cv.stats["integrator_calls"], compiled=False, jit_requested=False)
    return np.hstack(Xs), _stack_outputs(Ys), stats


# ---------------------------------------------------------------------------------------------------------------
# batches

def simulate_batch(problem: Problem, roads: Sequence[Road], *, duration: float, runs: Sequence,
                   dt: float = 1e-3, n_sub: int = 1, controller: Controller | None = None,
                   contact: str = "switching", stop_on_fall: bool = True, jit: bool = True, chunk: int = 1000,
                   progress: Callable[[float], None] | None = None, road_as_data: bool = True) -> list[SimResult]:
    """Many RK4 runs on the cores (a compiled law: ``loop.law_runs`` on the road table; else a CasADi ``map``).

    Parameters
    ----------
    roads : sequence of Road
        Roads on a common grid, embedded once; each run picks one (``road``) and scales it (``scale``).
    duration : float
        Simulated time of every run [s].
    runs : sequence of Run
        From ``batch_runs`` (old-style dicts are still accepted during the transition).
    dt, n_sub : float, int
        RK4 step [s] and steps per sample.
    controller : Controller, optional
        One compiled controller structure; runs differ by their ``c``.
    contact, stop_on_fall, jit, chunk, progress, road_as_data
        As for ``simulate`` (road as data: the runs on ``usable_cores`` threads, ``loop.law_runs``).

    Returns
    -------
    list of SimResult
        One per run, in order.
    """
    n = _check_run_args(duration, dt, n_sub, 0.0, "rk4")
    raw = list(runs)
    if not raw:
        raise ValueError("runs is empty; expected at least one run")
    rlist = [as_run(r) for r in raw]
    if max(r.road for r in rlist) >= len(roads):
        raise ValueError(f"a run names road {max(r.road for r in rlist)}; only {len(roads)} roads are given")
    h, nr = dt * n_sub, len(rlist)
    fall = problem.limits.fall_angle if stop_on_fall else math.inf
    chunk = max(1, min(chunk, n))
    XA, C, P = run_arrays(rlist, raw, controller)
    if road_as_data and jit and controller is not None and contact == "switching":
        return _batch_table(problem, roads, rlist, (XA, C, P), n, (duration, dt, n_sub, h, fall, jit), controller,
                            progress)
    fn, compiled, build_s = _chunk_function(problem, list(roads), dt, n_sub, contact, controller, fall, chunk,
                                            jit, n_runs=nr)
    Xs, Ys, k = [XA.copy()], [], 0
    call = dense_call(fn)
    u0 = np.zeros((2, chunk * nr))
    wall0 = time.perf_counter()
    while k < n:
        outs = call(XA, np.tile(((k + np.arange(chunk)) * h)[None, :], nr), u0, C, P)
        Xs.append(outs[0])
        Ys.append(outs[1:])
        XA = outs[0][:, [(i + 1) * chunk - 1 for i in range(nr)]]
        k += min(chunk, n - k)
        if progress is not None:
            progress(k * h)
        if np.all(XA[6] < 0.5):
            break
    stats = {"compiled": compiled, "jit_requested": bool(jit and jit_options()), "build_s": build_s,
             "batch_wall_s": time.perf_counter() - wall0, "batch_runs": nr}
    return [_batch_result(problem, roads, r, _batch_columns(Xs, Ys, chunk, n, i), (duration, dt, h, contact,
                                                                                 controller), dict(stats))
            for i, r in enumerate(rlist)]


def _batch_table(problem, roads, rlist, inputs, n, how, controller, progress) -> list[SimResult]:
    """``simulate_batch`` of a compiled law on the roads as a table (``loop.law_runs``, threads over runs)."""
    XA, C, P = inputs
    duration, dt, n_sub, h, fall, jit = how
    wall0 = time.perf_counter()
    tick = None if progress is None else (lambda k: progress(k * h))
    runs = [(XA[:6, i], C[:, i], int(P[0, i]), float(P[1, i])) for i in range(len(rlist))]
    raw, k, compiled, build_s = law_runs(problem, controller, road_table(roads), runs, n, dt, n_sub, fall, jit,
                                         threads=usable_cores(), progress=tick)
    stats = {"compiled": compiled, "jit_requested": bool(jit and jit_options()), "build_s": build_s,
             "batch_wall_s": time.perf_counter() - wall0, "batch_runs": len(rlist), "road_as_data": True}
    return [_batch_result(problem, roads, r, law_run_arrays(raw, i, k), (duration, dt, h, "switching", controller),
                          dict(stats)) for i, r in enumerate(rlist)]


def _batch_columns(Xs, Ys, chunk, n, i):
    """Run ``i``'s states and named outputs from the columns of the batch's chunks."""
    cols = slice(i * chunk, (i + 1) * chunk)
    X = np.hstack([Xs[0][:, i:i + 1]] + [Xc[:, cols] for Xc in Xs[1:]])[:, :n + 1]
    Y = _stack_outputs([[o[:, cols] for o in Yc] for Yc in Ys])
    return X, {name: a[:, :n] for name, a in Y.items()}


def _batch_result(problem, roads, r: Run, XY, how, stats) -> SimResult:
    """A run of a batch, states and named outputs ``XY``, as a SimResult."""
    (X, Y), (duration, dt, h, contact, controller) = XY, how
    rd = roads[r.road]
    scaled = Road(s=rd.s, heights=r.scale * rd.heights, slopes=r.scale * rd.slopes, label=rd.label, meta=rd.meta)
    cfg = {"integrator": "rk4", "dt_s": dt, "sample_s": h, "duration_s": duration, "speed_m_s": r.speed,
           "speed_kmh": 3.6 * r.speed, "contact": contact, "problem": problem.name,
           "controller": "open loop" if controller is None else controller.name, **r.config}
    return _assemble(problem, scaled, X, Y, h, cfg, stats, contact)


if __name__ == "__main__":
    # run the command line (the package's module, not a second copy of this one under the name __main__)
    from segway_ocp.cli.simulate import main as _main

    sys.exit(_main())
