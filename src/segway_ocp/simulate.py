"""Simulation: fixed-step RK4 (compiled CasADi loops) and CVODES, open or closed loop, over a road.

Conventions: SPEC section 1. Speeds are m/s in the library and km/h on the command line.

How the switching contact is handled
------------------------------------
- **RK4** evaluates the switching law at every stage. A touchdown or lift-off inside a step costs that step
  its order (local error O(dt^2) instead of O(dt^5)); with the default 1 ms step, short against the tyre's
  time constants, the global error stays at the level CVODES confirms in the tests.
- **CVODES** integrates between contact events: within a segment the contact mode is fixed and the force
  law smooth (contact: F = k delta + c delta_dot, flight: F = 0); the event g = min(delta, k delta + c delta_dot)
  = 0 is located by bisection to 1e-12 of the sample and the integration restarts in the new mode.

Controllers
-----------
The input is held over each sample (zero-order hold) and saturated at the problem's torque limits.

- ``None``: zero torques (plus an optional open-loop sequence ``u_ff``);
- a ``Controller``: a CasADi Function ``(t, x, c) -> u`` with a parameter vector ``c``; it is compiled into
  the loop (``linear_feedback`` builds u = -K (x - x_ref(t)) this way);
- a Python callable ``(t, x) -> u``, called once per sample.

A fall (|theta| beyond the problem's fall angle) or a non-finite state ends the run; the result holds the
trajectory up to the last valid sample and says so, never a NaN.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from ._casadi import BoundedCache, compiled_function, dense_call, digest, jit_options, rk4, usable_cores
from .controllers import Controller, as_controller, linear_feedback, pd_balance
from .model import contact_force, ode, ode_force, params
from .problem import Problem
from .results import SimResult
from .road import Road, road_bank

__all__ = ["Controller", "linear_feedback", "pd_balance", "rk4", "simulate", "simulate_batch", "plant_step",
           "jit_options", "compiled_function", "INTEGRATORS", "main"]

INTEGRATORS = ("rk4", "cvodes")
_FINITE_BOUND = 1e8  # a state entry beyond this counts as divergence [SI]


# ----------------------------------------------------------------------------------------------------------------
# building blocks

def _plant_rhs(problem: Problem, bank: ca.Function, contact: str, smoothing: float | None = None) -> ca.Function:
    """Plant dynamics with the road read at the wheel: ``(x, u, p=[j, a]) -> xdot``."""
    f = ode(problem, contact, smoothing=smoothing)
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", 2)
    return ca.Function("plant", [x, u, p], [f(x, u, bank(x[0], p[0], p[1]))], ["x", "u", "p"], ["xdot"])


def _sample_function(problem: Problem, bank: ca.Function, dt: float, n_sub: int, contact: str,
                     ctrl: Controller | None, fall: float, smoothing: float | None = None) -> ca.Function:
    """One closed-loop sample: ``(xa[7], t, u_ff[2], c, p[2]) -> (xa_next[7], out[8])``.

    ``xa = [x; alive]``; out = [u applied (2), road at x (2), F_c at x, saturated (2), code], code 0 running,
    1 fell during this sample, 2 non-finite state during this sample, -1 already stopped.
    """
    step = rk4(_plant_rhs(problem, bank, contact, smoothing), dt, n_sub)
    Fc = contact_force(problem, contact, smoothing=smoothing)
    lim = np.array([problem.limits.tau_max, problem.limits.tau_w_max])
    xa = ca.SX.sym("xa", 7)
    t = ca.SX.sym("t")
    uff = ca.SX.sym("u_ff", 2)
    nc = 1 if ctrl is None else max(1, ctrl.fn.size1_in(2))  # never empty: gcc warns on 0-length copies
    c = ca.SX.sym("c", nc)
    p = ca.SX.sym("p", 2)
    x, alive = xa[:6], xa[6]
    u_raw = uff if ctrl is None else uff + ctrl.fn(t, x, c[:ctrl.fn.size1_in(2)])
    u = ca.fmin(ca.fmax(u_raw, -lim), lim)
    sat = ca.fabs(u_raw) >= lim
    cand = step(x, u, p)
    finite = 1
    for i in range(6):
        finite = ca.logic_and(finite, ca.fabs(cand[i]) < _FINITE_BOUND)
    upright = ca.fabs(cand[2]) <= fall
    ok = ca.logic_and(ca.logic_and(alive > 0.5, finite), upright)
    xn = ca.if_else(ok, cand, x)
    code = ca.if_else(alive < 0.5, -1, ca.if_else(finite, ca.if_else(upright, 0, 1), 2))
    rd = bank(x[0], p[0], p[1])
    out = ca.vertcat(u, rd, Fc(x, rd), sat, code)
    return ca.Function("sample", [xa, t, uff, c, p], [ca.vertcat(xn, ok), out],
                       ["xa", "t", "u_ff", "c", "p"], ["xa_next", "out"])


def plant_step(problem: Problem, road: Road, dt: float, n_sub: int = 1, *, contact: str = "switching",
               jit: bool = True) -> ca.Function:
    """The plant over one held-input sample on ``road``: ``(x0[6], u[2]) -> xf[6]`` (RK4, ``n_sub`` steps)."""
    bank = road_bank([road])
    step = rk4(_plant_rhs(problem, bank, contact), dt, n_sub)
    x0 = ca.SX.sym("x0", 6)
    u = ca.SX.sym("u", 2)
    fn, _ = compiled_function("plant_step", [x0, u], [step(x0, u, ca.DM([0, 1]))], ["x0", "u"], ["xf"], jit)
    return fn


# compiled chunk functions are kept for reuse (same problem, road bank, dt, controller structure)
_CHUNKS = BoundedCache(6)


def _chunk_function(problem, roads, dt, n_sub, contact, ctrl, fall, chunk, jit, n_runs=1, smoothing=None):
    """The compiled chunk of ``chunk`` samples (cached), mapped over ``n_runs`` runs when more than one."""
    key = digest(params(problem), problem.limits, contact, smoothing, dt, n_sub, fall, chunk, jit,
                 ctrl.fn.serialize() if ctrl is not None else None, len(roads),
                 *[np.concatenate([r.heights, r.slopes]) for r in roads])

    def build():
        t0 = time.perf_counter()
        bank = road_bank(roads)
        sample = _sample_function(problem, bank, dt, n_sub, contact, ctrl, fall, smoothing)
        acc = sample.mapaccum("chunk", chunk)
        xa = ca.MX.sym("xa", 7)
        ts = ca.MX.sym("t", 1, chunk)
        uff = ca.MX.sym("u_ff", 2, chunk)
        c = ca.MX.sym("c", sample.size1_in(3))
        p = ca.MX.sym("p", 2)
        X, Y = acc(xa, ts, uff, c, p)
        fn, compiled = compiled_function("chunk_run", [xa, ts, uff, c, p], [X, Y], ["xa", "t", "u_ff", "c", "p"],
                                         ["X", "Y"], jit)
        return fn, compiled, time.perf_counter() - t0

    fn, compiled, build_s = _CHUNKS.get(key, build)
    if n_runs > 1:
        # the compiled chunk evaluated for every run on threads (a map with non-repeated inputs runs serially,
        # so the small time row is repeated per run)
        fn = fn.map(n_runs, "thread", usable_cores())
    return fn, compiled, build_s


# ----------------------------------------------------------------------------------------------------------------
# runs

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


def simulate(problem: Problem, road: Road, *, duration: float, speed: float = 0.0, dt: float = 1e-3,
             n_sub: int = 1, integrator: str = "rk4", controller=None, u_ff: np.ndarray | None = None,
             x0: np.ndarray | None = None, contact: str = "switching", smoothing: float | None = None,
             stop_on_fall: bool = True,
             jit: bool = True, rtol: float = 1e-10, atol: float = 1e-10, chunk: int = 1000,
             progress: Callable[[float], None] | None = None, config: dict | None = None) -> SimResult:
    """Simulate the vehicle over ``road`` for ``duration`` seconds.

    Parameters
    ----------
    problem : Problem
    road : Road
        The road, read at the wheel position s = x.
    duration : float
        Simulated time [s].
    speed : float
        Reference forward speed [m/s]; also the initial speed unless ``x0`` is given.
    dt : float
        RK4 step [s]; the sample (controller) period is ``dt * n_sub``.
    integrator : {"rk4", "cvodes"}
    controller : None, Controller, casadi.Function or callable
        See the module notes.
    u_ff : (2, n_samples) array, optional
        Open-loop inputs added to the controller's output [N m].
    x0 : (6,) array, optional
        Initial state (default: upright at the reference speed with the tyre at its static compression on the
        road, [0, yr(0), 0, speed, yr'(0) speed, 0]).
    contact : {"switching", "smooth"}
        Tyre law of the plant.
    smoothing : float, optional
        Smoothing length of the ``smooth`` law as a fraction of the static deflection (``model.ode``).
    stop_on_fall : bool
        End the run when |theta| passes the fall angle (a non-finite state always ends it).
    jit : bool
        JIT-compile the RK4 loop with gcc (falls back to CasADi's VM without a compiler).
    rtol, atol : float
        CVODES tolerances.
    chunk : int
        Samples per compiled RK4 chunk (the Python loop runs over chunks, never over steps).
    progress : callable, optional
        Called with the simulated time after each chunk or sample batch.
    config : dict, optional
        Extra entries for the result's ``config`` (problem name, road label, ...).

    Returns
    -------
    SimResult
    """
    _check_run_args(duration, dt, n_sub, speed, integrator)
    ctrl, pyctrl = as_controller(controller)
    h = dt * n_sub
    n = int(round(duration / h))
    if n < 1:
        raise ValueError(f"duration = {duration!r} is shorter than one sample ({h:g} s)")
    if x0 is None:  # upright, at the reference speed, the tyre at its static compression on the road
        x0 = np.array([0.0, road.height(0.0), 0.0, speed, road.slope(0.0) * speed, 0.0])
    x0 = np.asarray(x0, dtype=float).ravel()
    if x0.shape != (6,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 = {x0!r} is not allowed; expected 6 finite numbers")
    if u_ff is None:
        u_ff = np.zeros((2, n))
    u_ff = np.asarray(u_ff, dtype=float)
    if u_ff.shape != (2, n):
        raise ValueError(f"u_ff has shape {u_ff.shape}; expected (2, {n}) for {n} samples")
    fall = problem.limits.fall_angle if stop_on_fall else math.inf
    cfg = {"integrator": integrator, "dt_s": dt, "sample_s": h, "duration_s": duration, "speed_m_s": speed,
           "speed_kmh": speed * 3.6, "contact": contact, "smoothing": smoothing, "road_label": road.label,
           "controller": "open loop" if ctrl is None and pyctrl is None else (
               ctrl.name if ctrl is not None else getattr(pyctrl, "__name__", "python callable")),
           "problem": problem.name}
    cfg.update(config or {})
    wall0 = time.perf_counter()
    if integrator == "rk4":
        raw, stats = _run_rk4(problem, road, n, h, dt, n_sub, contact, smoothing, ctrl, pyctrl, u_ff, x0, fall,
                              jit, chunk, progress)
    else:
        if contact != "switching":
            raise ValueError("integrator 'cvodes' integrates the switching contact between events; "
                             "use contact='switching'")
        raw, stats = _run_cvodes(problem, road, n, h, ctrl, pyctrl, u_ff, x0, fall, rtol, atol, progress)
    stats["wall_s"] = time.perf_counter() - wall0
    return _assemble(problem, road, raw, h, cfg, stats, contact, smoothing)


def _run_rk4(problem, road, n, h, dt, n_sub, contact, smoothing, ctrl, pyctrl, u_ff, x0, fall, jit, chunk,
             progress):
    cvec = np.zeros(1) if ctrl is None or ctrl.c.size == 0 else ctrl.c
    p = np.array([0.0, 1.0])
    xa = np.append(x0, 1.0)
    Xs, Ys = [xa[:, None]], []
    stats = {"steps": 0}
    if pyctrl is None:
        chunk = max(1, min(chunk, n))
        fn, compiled, build_s = _chunk_function(problem, [road], dt, n_sub, contact, ctrl, fall, chunk, jit,
                                                smoothing=smoothing)
        stats.update(compiled=compiled, build_s=build_s)
        k = 0
        call = dense_call(fn)
        while k < n:
            m = min(chunk, n - k)
            tt = (k + np.arange(chunk)) * h
            uu = np.zeros((2, chunk))
            uu[:, :m] = u_ff[:, k:k + m]
            X, Y = call(xa, tt[None, :], uu, cvec, p)
            X, Y = X[:, :m], Y[:, :m]
            Xs.append(X)
            Ys.append(Y)
            xa = X[:, -1]
            k += m
            stats["steps"] += m * n_sub
            if progress is not None:
                progress(k * h)
            if xa[6] < 0.5:
                break
    else:
        bank = road_bank([road])
        sample = _sample_function(problem, bank, dt, n_sub, contact, None, fall, smoothing)
        ins = sample.mx_in()
        fn, compiled = compiled_function("sample_run", ins, sample.call(ins), ["xa", "t", "u_ff", "c", "p"],
                                 ["xa_next", "out"], jit)
        stats.update(compiled=compiled)
        for k in range(n):
            t = k * h
            u = np.asarray(pyctrl(t, xa[:6]), dtype=float).ravel() + u_ff[:, k]
            if u.shape != (2,) or not np.all(np.isfinite(u)):
                u = np.where(np.isfinite(u), u, 0.0) if u.shape == (2,) else np.zeros(2)
                stats["controller_bad_outputs"] = stats.get("controller_bad_outputs", 0) + 1
            xn, out = fn(xa, t, u, np.zeros(1), p)
            xa = xn.full().ravel()
            Xs.append(xa[:, None])
            Ys.append(out.full())
            stats["steps"] += n_sub
            if progress is not None and k % 100 == 0:
                progress(t)
            if xa[6] < 0.5:
                break
    return (np.hstack(Xs), np.hstack(Ys)), stats


def run_message(problem: Problem, code: int, t_end: float) -> str:
    """The result message for a stop code: 0 completed, 1 fell, 2 diverged."""
    if code == 1:
        return f"fell: |theta| passed {problem.limits.fall_angle_deg:g} deg after t = {t_end:.3f} s"
    if code == 2:
        return f"diverged: non-finite or unbounded state after t = {t_end:.3f} s"
    return "completed"


def _assemble(problem, road, raw, h, cfg, stats, contact, smoothing=None):
    X, Y = raw  # X: (7, 1 + m) states after each sample; Y: (8, m) outputs at the start of each sample
    codes = Y[7]
    bad = np.flatnonzero(codes > 0)
    if bad.size:
        k = int(bad[0])  # the sample that failed: the valid trajectory ends at its start
        X, Y = X[:, :k + 1], Y[:, :k]
        code = int(codes[bad[0]])
    else:
        code = 0
    x = X[:6]
    # outputs at the final state: its road and tyre force; the input is the last applied one
    rd = np.vstack([road.height(x[0, -1]), road.slope(x[0, -1])]).ravel()
    F_end = float(contact_force(problem, contact, smoothing=smoothing)(x[:, -1], rd))
    u = np.hstack([Y[0:2], Y[0:2, -1:] if Y.shape[1] else np.zeros((2, 1))])
    sat = np.hstack([Y[5:7] > 0.5, Y[5:7, -1:] > 0.5 if Y.shape[1] else np.zeros((2, 1), bool)])
    road_arr = np.hstack([Y[2:4], rd[:, None]])
    F_c = np.append(Y[4], F_end)
    t = np.arange(x.shape[1]) * h
    fell = code > 0
    n_planned = int(round(cfg["duration_s"] / h))
    msg = run_message(problem, code, t[-1])
    # the smooth law never reaches exactly zero force: there contact means a compressed tyre
    if contact == "switching":
        in_contact = F_c > 0
    else:
        in_contact = road_arr[0] - x[1] + problem.vehicle.static_deflection > 0
    return SimResult(t=t, x=x, u=u, road=road_arr, contact=in_contact, F_c=F_c, saturated=sat, fell=fell,
                     t_end=float(t[-1]), success=(not fell) and x.shape[1] == n_planned + 1, message=msg,
                     config=cfg, stats=stats)


# ---------------------------------------------------------------------------------------------------------------
# CVODES with event location

def _cvodes_pieces(problem: Problem, road: Road, rtol, atol):
    """Mode-fixed, time-scaled dynamics for CVODES, p = [u (2), mode, h]: dx/dtau = h f(x, u, mode F_lin).

    In contact (mode 1) the force is the smooth branch F_lin = k delta + c delta_dot, in flight (mode 0) zero;
    ``guard`` g = min(delta, F_lin) is positive exactly where the switching law is in contact.
    """
    f = ode_force(problem)
    rd_f = road.casadi_function()
    v = problem.vehicle
    x = ca.SX.sym("x", 6)
    p = ca.SX.sym("p", 4)
    rd = rd_f(x[0])
    delta = rd[0] - x[1] + v.static_deflection
    F_lin = v.k * delta + v.c * (rd[1] * x[3] - x[4])
    dae = {"x": x, "p": p, "ode": p[3] * f(x, p[:2], p[2] * F_lin)}
    opts = {"abstol": atol, "reltol": rtol, "max_num_steps": 100000}
    intg = ca.integrator("cvodes_sample", "cvodes", dae, 0.0, 1.0, opts)
    guard = ca.Function("guard", [x], [ca.fmin(delta, F_lin)])
    return intg, guard


def _run_cvodes(problem, road, n, h, ctrl, pyctrl, u_ff, x0, fall, rtol, atol, progress):
    intg, guard = _cvodes_pieces(problem, road, rtol, atol)
    Fc = contact_force(problem, "switching")
    lim = np.array([problem.limits.tau_max, problem.limits.tau_w_max])
    x = x0.copy()
    Xs, Ys = [np.append(x, 1.0)[:, None]], []
    stats = {"events": 0, "integrator_calls": 0}

    def integrate(x, u, mode, dur):
        stats["integrator_calls"] += 1
        return intg(x0=x, p=np.r_[u, mode, dur])["xf"].full().ravel()

    for k in range(n):
        t = k * h
        if ctrl is not None:
            u_raw = ctrl(t, x) + u_ff[:, k]
        elif pyctrl is not None:
            u_raw = np.asarray(pyctrl(t, x), dtype=float).ravel() + u_ff[:, k]
        else:
            u_raw = u_ff[:, k].copy()
        if not np.all(np.isfinite(u_raw)):
            u_raw = np.nan_to_num(u_raw, nan=0.0, posinf=0.0, neginf=0.0)
        u = np.clip(u_raw, -lim, lim)
        sat = np.abs(u_raw) >= lim
        rd = np.array([road.height(x[0]), road.slope(x[0])])
        out = np.r_[u, rd, float(Fc(x, rd)), sat, 0.0]
        # integrate the sample in segments between contact events
        xs, left, code = x.copy(), h, 0
        for _ in range(50):
            mode = 1.0 if float(guard(xs)) > 0 else 0.0
            try:
                xe = integrate(xs, u, mode, left)
            except RuntimeError:
                code = 2
                break
            if (float(guard(xe)) > 0) == (mode > 0.5):
                xs = xe
                break
            lo, hi = 0.0, left  # bisection on the first mode change
            while hi - lo > 1e-12 * h:
                mid = 0.5 * (lo + hi)
                xm = integrate(xs, u, mode, mid)
                if (float(guard(xm)) > 0) == (mode > 0.5):
                    lo = mid
                else:
                    hi = mid
            xs = integrate(xs, u, mode, hi)
            left -= hi
            stats["events"] += 1
            if left <= 1e-12 * h:
                break
        if code == 0 and not (np.all(np.isfinite(xs)) and np.all(np.abs(xs) < _FINITE_BOUND)):
            code = 2
        if code == 0 and abs(xs[2]) > fall:
            code = 1
        out[7] = code
        Ys.append(out[:, None])
        if code:
            Xs.append(np.append(x, 0.0)[:, None])
            break
        x = xs
        Xs.append(np.append(x, 1.0)[:, None])
        if progress is not None and k % 100 == 0:
            progress(t)
    stats["steps"] = stats["integrator_calls"]
    return (np.hstack(Xs), np.hstack(Ys)), stats


# ---------------------------------------------------------------------------------------------------------------
# batches

def simulate_batch(problem: Problem, roads: Sequence[Road], *, duration: float, runs: Sequence[dict],
                   dt: float = 1e-3, n_sub: int = 1, controller: Controller | None = None,
                   contact: str = "switching", stop_on_fall: bool = True, jit: bool = True, chunk: int = 1000,
                   progress: Callable[[float], None] | None = None) -> list[SimResult]:
    """Many RK4 runs as one CasADi ``map`` over runs (threads on the machine's cores).

    Parameters
    ----------
    roads : sequence of Road
        Roads on a common grid, embedded once; each run picks one (``road``) and scales it (``scale``).
    runs : sequence of dict
        Per run: ``road`` (index into ``roads``), ``scale`` (height factor, default 1), ``speed`` [m/s],
        ``x0`` (default [0, 0, 0, speed, 0, 0]), ``c`` (controller parameters, default ``controller.c``).
    controller : Controller, optional
        One compiled controller structure; runs differ by their ``c``.
    """
    _check_run_args(duration, dt, n_sub, 0.0, "rk4")
    h = dt * n_sub
    n = int(round(duration / h))
    nr = len(runs)
    if nr < 1:
        raise ValueError("runs is empty; expected at least one run")
    fall = problem.limits.fall_angle if stop_on_fall else math.inf
    chunk = max(1, min(chunk, n))
    fn, compiled, build_s = _chunk_function(problem, list(roads), dt, n_sub, contact, controller, fall, chunk,
                                            jit, n_runs=nr)
    nc = 0 if controller is None else controller.c.size
    XA = np.zeros((7, nr))
    C = np.zeros((max(1, nc), nr))
    P = np.zeros((2, nr))
    for i, r in enumerate(runs):
        v = float(r.get("speed", 0.0))
        XA[:6, i] = r.get("x0", [0.0, 0.0, 0.0, v, 0.0, 0.0])
        XA[6, i] = 1.0
        if nc:
            C[:, i] = r.get("c", controller.c)
        P[:, i] = [r.get("road", 0), r.get("scale", 1.0)]
    Xs, Ys = [XA.copy()], []
    k = 0
    call = dense_call(fn)
    u0 = np.zeros((2, chunk * nr))
    wall0 = time.perf_counter()
    while k < n:
        m = min(chunk, n - k)
        tt = ((k + np.arange(chunk)) * h)[None, :]
        X, Y = call(XA, np.tile(tt, nr), u0, C, P)
        Xs.append(X)
        Ys.append(Y)
        XA = X[:, [(i + 1) * chunk - 1 for i in range(nr)]]
        k += m
        if progress is not None:
            progress(k * h)
        if np.all(XA[6] < 0.5):
            break
    wall = time.perf_counter() - wall0
    results = []
    for i, r in enumerate(runs):
        Xi = np.hstack([Xs[0][:, i:i + 1]] + [X[:, i * chunk:(i + 1) * chunk] for X in Xs[1:]])[:, :n + 1]
        Yi = np.hstack([Y[:, i * chunk:(i + 1) * chunk] for Y in Ys])[:, :n]
        rd = roads[int(r.get("road", 0))]
        sc = float(r.get("scale", 1.0))
        scaled = Road(s=rd.s, heights=sc * rd.heights, slopes=sc * rd.slopes, label=rd.label, meta=rd.meta)
        v = float(r.get("speed", 0.0))
        cfg = {"integrator": "rk4", "dt_s": dt, "sample_s": h, "duration_s": duration, "speed_m_s": v,
               "speed_kmh": 3.6 * v, "contact": contact, "problem": problem.name,
               "controller": "open loop" if controller is None else controller.name}
        cfg.update(r.get("config", {}))
        stats = {"compiled": compiled, "build_s": build_s, "batch_wall_s": wall, "batch_runs": nr}
        res = _assemble(problem, scaled, (Xi, Yi), h, cfg, stats, contact)
        results.append(res)
    return results


# ---------------------------------------------------------------------------------------------------------------
# command line

def main(argv=None) -> int:
    """``python -m segway_ocp.simulate``: a closed-loop run over an ISO 8608 road."""
    from .cli import common as cli

    parser = cli.ArgParser(prog="python -m segway_ocp.simulate",
                                     description="Simulate the vehicle over an ISO 8608 road (RK4 or CVODES).")
    cli.add_common(parser, duration=10.0)
    parser.add_argument("--integrator", default="rk4", choices=INTEGRATORS, help="integrator (default rk4)")
    cli.add_dt(parser)
    parser.add_argument("--controller", default=None, choices=cli.controller_choices(),
                        help="feedback law (default: " + cli.default_controller() + ")")
    args = cli.parse(parser, argv)
    if args is None:
        return 2
    try:
        problem, road_cls = cli.resolve_problem_and_road(args)
        cli.check_dt(args)
    except cli.UsageError as exc:
        return cli.fail(parser, exc)
    v = args.speed / 3.6
    road = cli.make_road(problem, road_cls, args)
    name = args.controller or cli.default_controller()
    ctrl = cli.make_controller(name, problem, v, dt=args.dt)
    with cli.Progress(args.duration, enabled=not args.json) as bar:
        res = simulate(problem, road, duration=args.duration, speed=v, dt=args.dt, integrator=args.integrator,
                       controller=ctrl, x0=cli.initial_state(args, road), progress=bar.update,
                       config={"road": road_cls, "seed": args.seed, "problem": problem.name, "controller": name,
                               "speed_kmh": args.speed, "theta0_deg": args.theta0})
    out = cli.out_dir(args, "simulate")
    stem = out / f"{problem.name}_{road_cls}_{args.speed:g}kmh_seed{args.seed}_{args.integrator}"
    cli.finish(res, stem, args, title=f"simulate: {problem.name}, class {road_cls}, {args.speed:g} km/h")
    return 0


if __name__ == "__main__":
    # run the package's module, not a second copy of it under the name __main__
    from segway_ocp.simulate import main as _main

    sys.exit(_main())
