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
Anything ``controllers.loop_controller`` takes: None (zero torques, plus an optional open-loop sequence
``u_ff``), a ``Controller`` law, a ``sample.LoopController`` (the NMPC's), a CasADi Function or a Python
callable ``(t, x) -> u`` (CasADi's VM, called once per sample). RK4 runs are the closed-loop sample
(``sample.build_loop``: the input held over the sample, checked, clipped at the torque limits, the guards); CVODES
runs call the same controller step and the same input and guard rules between its contact events.

A non-finite controller output is replaced by zero torque for that sample and counted
(``stats["controller_bad_outputs"]``). A fall (|theta| beyond the problem's fall angle) or a non-finite state
ends the run; the result's ``status`` (``results.RunStatus``) says why; the trajectory ends at the state that
fell (or at the last finite state), never a NaN.

Limits: a run holds at most ``MAX_SAMPLES`` samples and ``MAX_STEPS`` RK4 steps (checked before anything is
allocated).
"""

from __future__ import annotations

import math
import time
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from .._casadi import dense_call, jit_options
from .._cvodes import EVENT_CAP, CvodesSampler
from ..controllers import Run, batch_runs, loop_controller
from ..loop import road_table
from ..problem import Problem
from ..results import RunStatus, SimResult
from ..road import Road
from ..model import n_state
from ..sample import NX, NU, THETA, LoopBatch, assemble, build_loop, guard_rule, input_rule, plant_start, \
    plant_steps, reference, reference_radius, samples_of, tyre_force

__all__ = ["simulate", "simulate_batch", "batch_runs", "plant_step", "check_run_length", "INTEGRATORS",
           "MAX_SAMPLES", "MAX_STEPS", "EVENT_CAP"]

INTEGRATORS = ("rk4", "cvodes")
MAX_SAMPLES = 4_000_000  # samples one run may store (3600 s at 1 ms; about 0.5 GB of arrays) [-]
MAX_STEPS = 40_000_000  # RK4 steps one run may take [-]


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
    n = samples_of(duration, sample_time)
    if n > MAX_SAMPLES or n * steps_per_sample > MAX_STEPS:
        raise ValueError(f"duration = {duration!r} s at {sample_time:g} s per sample is {n} samples and "
                         f"{n * steps_per_sample} steps; at most {MAX_SAMPLES} samples and {MAX_STEPS} steps "
                         "are allowed")
    return n


def _check_run_args(duration, dt, n_sub, speed, integrator, compute_delay):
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
    if compute_delay not in (0, 1):
        raise ValueError(f"compute_delay = {compute_delay!r} is not allowed; expected 0 or 1 samples")
    return check_run_length(duration, dt * n_sub, n_sub)


def _check_u_ff(u_ff, n):
    if u_ff is None:
        return None
    u_ff = np.asarray(u_ff, dtype=float)
    if u_ff.shape != (2, n) or not np.all(np.isfinite(u_ff)):
        raise ValueError(f"u_ff has shape {u_ff.shape} or non-finite entries; expected (2, {n}) finite "
                         f"torques [N m] for {n} samples")
    return u_ff


def _check_cvodes(integrator: str, contact: str, sensing) -> None:
    if integrator == "cvodes" and sensing is not None:
        raise ValueError("integrator 'cvodes' runs the controller on the exact state; sensing needs integrator "
                         "'rk4' (the estimator lives in the compiled sample)")
    if integrator == "cvodes" and contact != "switching":
        raise ValueError("integrator 'cvodes' integrates the switching contact between events; "
                         "use contact='switching'")


def simulate(problem: Problem, road: Road, *, duration: float, speed: float = 0.0, dt: float = 1e-3,
             n_sub: int = 1, integrator: str = "rk4", controller=None, u_ff: np.ndarray | None = None,
             x0: np.ndarray | None = None, contact: str = "switching", smoothing: float | None = None,
             stop_on_fall: bool = True, jit: bool = True, compute_delay: int = 0, rtol: float = 1e-10,
             atol: float = 1e-10, progress: Callable[[float], None] | None = None,
             config: dict | None = None, sensing=None, seed: int = 0) -> SimResult:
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
        Plant step [s] (RK4); the sample (controller) period is ``dt * n_sub``.
    n_sub : int
        Plant steps per sample (dimensionless).
    integrator : {"rk4", "cvodes"}
    controller : None, Controller, LoopController, casadi.Function or callable
        See the module notes.
    u_ff : (2, n_samples) array, optional
        Open-loop inputs added to the controller's output [N m].
    x0 : (6,) array, optional
        Initial state (SI; default ``controllers.start_state(speed)``).
    contact : {"switching", "smooth"}
        Tyre law of the plant.
    smoothing : float, optional
        Smoothing length of the ``smooth`` law as a fraction of the static deflection (dimensionless).
    stop_on_fall : bool
        End the run when |theta| passes the fall angle (a non-finite state always ends it).
    jit : bool
        Compile the loop with gcc; a failed build runs on CasADi's VM and says so (``stats["compiled"]``).
    compute_delay : {0, 1}
        Samples between the state an input is computed from and the sample it is applied in.
    rtol, atol : float
        CVODES tolerances (dimensionless; atol in SI state units).
    progress : callable, optional
        Called with the simulated time [s] now and then.
    config : dict, optional
        Extra entries for the result's ``config`` (problem name, road label, ...).
    sensing, seed : sensors.Sensing or None, int
        The controller acts on an EKF's estimate from these sensors (RK4 only), noise from ``seed`` (``Run.seed``).

    Returns
    -------
    SimResult
        With ``status`` (``RunStatus``) and ``stats`` holding ``compiled``, ``controller_bad_outputs``, ``wall_s``
        (the call [s]) with its part ``setup_s`` (building or loading the compiled loop [s]) and, for CVODES,
        ``events`` and ``event_cap_hits``.
    """
    n = _check_run_args(duration, dt, n_sub, speed, integrator, compute_delay)
    _check_cvodes(integrator, contact, sensing)
    ctrl = loop_controller(controller)
    u_ff = _check_u_ff(u_ff, n)
    nx = n_state(problem)
    if x0 is not None and not (np.shape(x0) in ((NX,), (nx,)) and np.all(np.isfinite(np.asarray(x0, float)))):
        raise ValueError(f"x0 = {x0!r} is not allowed; expected {nx} finite numbers [SI]"
                         + (" (or 6: the wheel rolling without slip)" if nx > NX else ""))
    run = Run(speed=float(speed), start=x0, seed=int(seed))
    tab = road_table([road])
    fall = problem.limits.fall_angle if stop_on_fall else math.inf
    wall0 = time.perf_counter()
    loop = build_loop(problem, ctrl, capacity=tab.capacity, plant_dt=dt, n_steps=n_sub, fall=fall, contact=contact,
                      smoothing=smoothing, jit=jit and integrator == "rk4", sensing=sensing)
    setup_s = time.perf_counter() - wall0  # this call's one-off compile, or the load of the cached library
    inputs = {"u_ff": None if u_ff is None else u_ff[None], "delay": compute_delay}
    if integrator == "cvodes":
        b, stats = _run_cvodes(loop, road, tab, run, n, rtol, atol, progress, inputs)
    else:
        tick = None if progress is None else progress
        b = loop.run(tab, [run], duration=duration, threads=1, progress=tick, **inputs)
        stats = {"steps": int(b.samples[0]) * n_sub, "jit_requested": bool(jit and jit_options())}
    cfg = {"integrator": integrator, **(config or {})}
    res = assemble(loop, tab, b, 0, duration, cfg, stats)
    res.stats.update(wall_s=time.perf_counter() - wall0, setup_s=setup_s)
    return res


def _run_cvodes(loop, road: Road, tab, run: Run, n: int, rtol, atol, progress, inputs):
    """CVODES between contact events, the controller's step and the loop's input and guard rules per sample."""
    problem, h = loop.problem, loop.sample_time
    cv = CvodesSampler(problem, road, h, rtol, atol)
    step_fn = loop.controller.step(tab.capacity)
    step, nxc, nx = dense_call(step_fn), step_fn.size1_in(1), loop.nx
    rule, guard = dense_call(input_rule(problem)), dense_call(guard_rule(loop.fall, nx))
    r_w = reference_radius(problem)
    force = tyre_force(problem, loop.contact, loop.smoothing)
    ctrl = loop.controller
    th = np.zeros(loop.sample.size1_in(3))
    th[:len(THETA)] = [run.speed, 0.0, run.scale, 0.0, 1.0, float(inputs["delay"])]
    th[len(THETA):len(THETA) + ctrl.c.size] = ctrl.c
    u_ff = inputs["u_ff"][0] if inputs["u_ff"] is not None else np.zeros((NU, n))
    col = np.ascontiguousarray(tab.table[:, 0])
    x, z, u_last, u_pend, alive = plant_start(problem, run.x0), ctrl.z0.copy(), np.zeros(NU), np.zeros(NU), 1.0
    rows = {"x": [x], "u": [], "road": [], "F_c": [], "run_status": [], "saturated": [], "bad_u": []}
    for k in range(n):
        t = k * h
        xr = np.asarray(reference(t, run.speed, 0.0, r_w)).ravel()
        z_next, u_raw, _ = step(z, x[:nxc], xr[:nxc], u_last, float(k), t, 0.0, th, col, tab.grid, alive)
        u, u_new, bad, sat = (np.ravel(a) for a in rule(u_raw, u_ff[:, k], u_pend, th[5], x))
        rd = np.array([float(road.height(x[0])), float(road.slope(x[0]))])
        xs, status = cv.sample(x, u)
        if status is RunStatus.COMPLETED:
            x_rec, alive_next, _, code = (np.ravel(a) for a in guard(x, xs, alive))
            status, alive = RunStatus(int(code[0])), float(alive_next[0])
        else:
            x_rec, alive = x, 0.0
        for key, val in (("u", u), ("road", rd), ("F_c", float(force(x, rd))), ("run_status", float(status)),
                         ("saturated", sat), ("bad_u", bad), ("x", x_rec)):
            rows[key].append(np.ravel(val))
        x, z, u_last, u_pend = x_rec, np.ravel(z_next), u, u_new
        if progress is not None and k % 100 == 0:
            progress(t)
        if alive < 0.5:
            break
    m = len(rows["u"])
    outs = {key: np.array(v[1:] if key == "x" else v).T[None] for key, v in rows.items()}
    st = outs["run_status"][0, 0]
    bad_k = np.flatnonzero(st > 0)
    status = RunStatus(int(st[bad_k[0]])) if bad_k.size else RunStatus.COMPLETED
    samples = np.array([bad_k[0] + int(status is RunStatus.FELL) if bad_k.size else m])
    X = np.array(rows["x"]).T[None]
    b = LoopBatch(x=X, u=outs["u"], outputs=outs, samples=samples, status=[status], wall_s=0.0, sample_time=h,
                  runs=(run,), meta={"controller": ctrl.name, "delay": inputs["delay"], "counts": ctrl.counts})
    return b, dict(cv.stats, steps=cv.stats["integrator_calls"], jit_requested=False)


def simulate_batch(problem: Problem, roads: Sequence[Road], *, duration: float, runs: Sequence[Run],
                   dt: float = 1e-3, n_sub: int = 1, controller=None, contact: str = "switching",
                   stop_on_fall: bool = True, jit: bool = True, compute_delay: int = 0,
                   progress: Callable[[float], None] | None = None) -> list[SimResult]:
    """Many RK4 runs of one controller on the cores (``sample.Loop.run``: the roads as a table, runs on threads).

    Parameters
    ----------
    roads : sequence of Road
        Roads on a common grid; each run picks one (``Run.road``) and scales it (``Run.scale``).
    duration : float
        Simulated time of every run [s].
    runs : sequence of Run
        From ``batch_runs``; a run's ``c`` replaces the controller's parameters.
    dt, n_sub, controller, contact, stop_on_fall, jit, compute_delay, progress
        As for ``simulate``.

    Returns
    -------
    list of SimResult
        One per run, in order.
    """
    runs = list(runs)
    if not runs:
        raise ValueError("runs is empty; expected at least one run")
    if not all(isinstance(r, Run) for r in runs):
        raise ValueError("runs must be controllers.Run (see simulate.batch_runs)")
    _check_run_args(duration, dt, n_sub, 0.0, "rk4", compute_delay)
    if max(r.road for r in runs) >= len(roads):
        raise ValueError(f"a run names road {max(r.road for r in runs)}; only {len(roads)} roads are given")
    tab = road_table(roads)
    fall = problem.limits.fall_angle if stop_on_fall else math.inf
    loop = build_loop(problem, loop_controller(controller), capacity=tab.capacity, plant_dt=dt, n_steps=n_sub,
                      fall=fall, contact=contact, jit=jit)
    b = loop.run(tab, runs, duration=duration, progress=progress, delay=compute_delay)
    return [assemble(loop, tab, b, i, duration, {"integrator": "rk4"}) for i in range(len(runs))]


def plant_step(problem: Problem, road: Road, dt: float, n_sub: int = 1, *,
               contact: str = "switching") -> ca.Function:
    """The closed loop's plant over one held-input sample on ``road``: ``(x0[nx] SI, u[2] N m) -> xf[nx]``.

    ``n_sub`` RK4 steps of ``dt`` [s] (``sample.plant_steps``, the road's table embedded), on CasADi's VM.
    """
    tab = road_table([road])
    x0, u = ca.MX.sym("x0", n_state(problem)), ca.MX.sym("u", NU)
    xf = plant_steps(problem, dt, n_sub, contact, None)(x0, u, ca.MX(ca.DM(tab.table[:, 0])),
                                                                     ca.MX(ca.DM(tab.grid)), ca.MX(ca.DM([0.0, 1.0])))
    return ca.Function("plant_step", [x0, u], [xf], ["x0", "u"], ["xf"])
