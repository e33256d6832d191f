"""The NMPC in closed loop on the switching-contact plant, with its fallbacks, and the closed-loop cost.

Each sample (the whole controller step, timed as ``step_ms``): preview the road, shift the previous plan (or
roll out the DLQR from the state when there is none), solve (timed as ``solve_ms``), check. The input is held
over the sample (zero-order hold) on the plant (``simulate.plant_step``, RK4 at ``plant_dt``).

A sample whose solve failed (status not SUCCESS, an exception, non-finite output) or overran its deadline
takes its input from a fallback: the shifted previous plan, but only for at most ``replay_samples``
consecutive samples and only while the measured state is within ``replay_tol`` of the plan's prediction;
otherwise the DLQR. Every fallback, overrun and failure is counted in ``stats``; a plant that diverges ends the
run with a message, never a crash.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from typing import Callable, Sequence

import numpy as np

from .._casadi import dense_call
from ..model import contact_force
from ..problem import Problem
from ..results import SimResult
from ..road import Road
from ..simulate import plant_step, run_message
from .build import NMPC, build_nmpc
from .ocp import stage_cost
from .status import Fallback, SolveStatus

__all__ = ["run_nmpc", "closed_loop_cost", "quality_metrics"]


def _check_run(nm: NMPC, duration, speed, x0, plant_dt):
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} is not allowed; expected a number > 0 [s]")
    n = int(round(duration / nm.dt))
    if n < 1:
        raise ValueError(f"duration = {duration!r} is shorter than one sample ({nm.dt:g} s)")
    n_plant = int(round(nm.dt / plant_dt))
    if n_plant < 1 or abs(n_plant * plant_dt - nm.dt) > 1e-9 * nm.dt:
        raise ValueError(f"plant_dt = {plant_dt!r} is not allowed; the sample time {nm.dt:g} s must be a whole "
                         "number of plant steps")
    x = np.array([0.0, 0.0, 0.0, speed, 0.0, 0.0]) if x0 is None else np.asarray(x0, dtype=float).ravel().copy()
    if x.shape != (6,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x0 = {x0!r} is not allowed; expected 6 finite numbers")
    return n, n_plant, x


_PLAN_RECORD_MAX = 1_000_000  # plan entries recorded per run at most (8 MB); longer runs record none


class _Loop:
    """The controller's memory between samples and the per-sample records."""

    def __init__(self, nm: NMPC, n: int, preview: bool = True):
        self.nm, self.plan, self.streak, self.preview = nm, None, 0, preview
        self.shift, self.initial = dense_call(nm.shift), dense_call(nm.initial)  # buffered: no DM conversions
        self.u_prev = np.zeros(2)
        self.counts = Counter()
        self.rec = {"solve_ms": np.zeros(n), "step_ms": np.zeros(n), "status": np.zeros(n, np.int8),
                    "fallback": np.zeros(n, np.int8), "objective": np.full(n, np.nan),
                    "sqp_iterations": np.zeros(n), "qp_iterations": np.zeros(n), "kkt": np.full(n, np.nan)}
        if n * nm.n_plan <= _PLAN_RECORD_MAX:  # the plan in use per sample (animations draw its body path)
            self.rec["plan"] = np.full((n, nm.n_plan), np.nan)


def _solve(solver, x, ref, pv, guess, u_prev, injected: bool) -> tuple[dict, SolveStatus, float]:
    """One solve, timed; an exception or a non-finite output is a failed solve like any other."""
    t0 = time.perf_counter()
    try:
        out = solver(x, ref, pv, guess, u_prev)
        status = SolveStatus(int(out["status"]))
    except Exception:  # noqa: BLE001 - any solver error is reported in the result, never raised into the loop
        out, status = {}, SolveStatus.RAISED
    elapsed = time.perf_counter() - t0
    if injected:
        out, status = {}, SolveStatus.INJECTED
    if status.ok and not (np.all(np.isfinite(out["u0"])) and np.all(np.isfinite(out["plan_out"]))):
        status = SolveStatus.NONFINITE
    return out, status, elapsed


def _fallback(lp: _Loop, x, ref, guess) -> tuple[np.ndarray, Fallback]:
    """The input of a sample without a usable solve: the shifted plan while it is safe, else the DLQR."""
    nm = lp.nm
    if lp.plan is not None and lp.streak < nm.options.replay_samples:
        err = np.abs(x - nm.states(guess)[:, 0])
        if np.all(err <= np.asarray(nm.options.replay_tol)):
            lp.plan = guess
            return nm.inputs(guess)[:, 0].copy(), Fallback.PLAN
    lp.plan = None
    return nm.lqr(x, ref), Fallback.LQR


def _controller_step(lp: _Loop, k: int, x, ref, road: Road, v: float, deadline, injected: bool) -> np.ndarray:
    """Preview, shift, solve, check: the input of sample k (records into ``lp``)."""
    nm, rec = lp.nm, lp.rec
    pv = nm.preview(road, x[0], v)
    if not lp.preview:  # the road ahead flat at the height under the wheel now
        pv = np.vstack([np.full(nm.n_preview, pv[0, 0]), np.zeros(nm.n_preview)])
    guess = np.asarray((lp.initial(x, ref, pv) if lp.plan is None else lp.shift(lp.plan, ref, pv))[0]).ravel()
    out, status, elapsed = _solve(nm.first if k == 0 else nm.solve, x, ref, pv, guess, lp.u_prev, injected)
    overrun = deadline is not None and k > 0 and elapsed > deadline
    rec["solve_ms"][k], rec["status"][k] = 1e3 * elapsed, int(status)
    for key in ("objective", "sqp_iterations", "qp_iterations", "kkt"):
        rec[key][k] = out.get(key, np.nan)
    lp.counts["overruns"] += int(overrun)
    lp.counts["status_" + status.name.lower()] += 1
    if status.ok and not overrun:
        lp.plan, lp.streak = out["plan_out"], 0
        if "plan" in rec:
            rec["plan"][k] = np.asarray(lp.plan).ravel()
        return np.clip(out["u0"], -nm.limits, nm.limits)
    lp.counts["solver_failures"] += int(not status.ok)
    u, fb = _fallback(lp, x, ref, guess)
    rec["fallback"][k] = int(fb)
    lp.counts["fallback_" + fb.name.lower()] += 1
    lp.streak += 1
    return u


def run_nmpc(problem: Problem, road: Road, *, duration: float, speed: float = 0.0, x0=None, mode: str = "rti",
             nmpc: NMPC | None = None, deadline: float | None | str = "dt", faults: Sequence[int] = (),
             plant_dt: float = 1e-3, jit: bool | None = None, progress: Callable[[float], None] | None = None,
             config: dict | None = None, plant=None, preview: bool = True, **build_options) -> SimResult:
    """Closed loop: the NMPC at its sample time on the switching-contact plant, input held (zero-order hold).

    Parameters
    ----------
    problem, road : Problem, Road
    duration : float
        Simulated time [s].
    speed : float
        Requested forward speed [m/s]; the reference is x_ref(t) = [v t, 0, 0, v, 0, 0].
    x0 : (6,) array, optional
        Initial state (default ``controllers.start_state(speed)``).
    mode : {"rti", "converged", "ipopt"}
        Used when ``nmpc`` is not given (``build_nmpc(problem, speed, mode=mode, jit=jit, **build_options)``).
    nmpc : NMPC, optional
        A built controller (reused across runs).
    deadline : float, None or "dt"
        A solve longer than this [s] is an overrun and its sample takes the fallback ("dt": the sample time;
        None: never). The first sample (the converged initialisation) is exempt.
    faults : sequence of int
        Sample indices whose solve is declared failed (``SolveStatus.INJECTED``), to exercise the fallbacks.
    plant_dt : float
        Plant RK4 step [s]; the sample time must be a whole number of steps.
    jit : bool, optional
        Compile the plant (and the NMPC, when built here); default the NMPC's ``options.jit``.
    plant : callable, optional
        ``plant(x, u) -> x_next`` over one sample instead of ``simulate.plant_step`` (tests).
    preview : bool
        False: the road ahead flat at the height under the wheel now (``nmpc-nopreview``).

    Returns
    -------
    SimResult
        Arrays at the NMPC samples; ``extra``: per sample ``solve_ms``, ``step_ms``, ``status``
        (``SolveStatus`` codes), ``fallback`` (``Fallback`` codes), ``objective``, ``kkt``, ``sqp_iterations``,
        ``qp_iterations``; ``stats``: ``solve_ms_median``/``p95``/``max`` and ``step_ms_median``/``p99``
        (samples after the first), ``first_solve_ms``, ``solver_failures``, ``fallbacks`` (= ``fallback_plan``
        + ``fallback_lqr``), ``overruns``, ``statuses`` (count per ``SolveStatus`` name), ``diverged``,
        ``closed_loop_cost``, ``compiled``, ``build_s``, ``wall_s``, ``real_time_factor``.
    """
    if nmpc is None:
        nmpc = build_nmpc(problem, speed, mode=mode, **({} if jit is None else {"jit": jit}), **build_options)
    nm, jit = nmpc, (nmpc.options.jit if jit is None else jit)
    v = float(speed)
    n, n_plant, x = _check_run(nm, duration, v, x0, plant_dt)
    deadline = nm.dt if deadline == "dt" else deadline
    plant = plant if plant is not None else plant_step(problem, road, plant_dt, n_plant, jit=jit)
    faults = set(int(k) for k in faults)
    lp = _Loop(nm, n, bool(preview))
    X, U = np.zeros((6, n + 1)), np.zeros((2, n))
    X[:, 0] = x
    code, m = 0, 0
    wall0 = time.perf_counter()
    for k in range(n):
        ts = time.perf_counter()
        u = _controller_step(lp, k, x, np.array([v * k * nm.dt, v]), road, v, deadline, k in faults)
        lp.rec["step_ms"][k] = 1e3 * (time.perf_counter() - ts)
        U[:, k] = u
        try:
            xn = np.asarray(plant(x, u), dtype=float).ravel()
        except Exception:  # noqa: BLE001 - a plant that fails ends the run as diverged, reported
            xn = np.full(6, np.nan)
        m = k + 1
        if not (np.all(np.isfinite(xn)) and np.all(np.abs(xn) < 1e8)):
            code, m = 2, k
            break
        X[:, k + 1] = x = xn
        lp.u_prev = u
        if abs(x[2]) > problem.limits.fall_angle:
            code = 1
            break
        if progress is not None and k % 25 == 0:
            progress(k * nm.dt)
    if progress is not None:
        progress(m * nm.dt)
    return _assemble(problem, road, nm, lp, X[:, :m + 1], U[:, :m], code,
                     time.perf_counter() - wall0, duration, v, deadline, plant_dt, config)


def _stat(a, q=None):
    a = np.asarray(a, dtype=float)
    if not a.size:
        return None
    return float(np.max(a)) if q == "max" else float(np.percentile(a, q))


def _stats(nm: NMPC, lp: _Loop, m: int, wall: float, h: float) -> dict:
    rec = {k: v[:m] for k, v in lp.rec.items()}
    steady = rec["solve_ms"][1:] if m > 1 else rec["solve_ms"]
    step = rec["step_ms"][1:] if m > 1 else rec["step_ms"]
    c = lp.counts
    fb = c["fallback_plan"] + c["fallback_lqr"]
    statuses = {s.name: int(np.sum(rec["status"] == int(s))) for s in SolveStatus}
    return {"solve_ms_median": _stat(steady, 50), "solve_ms_p95": _stat(steady, 95),
            "solve_ms_max": _stat(steady, "max"), "step_ms_median": _stat(step, 50), "step_ms_p99": _stat(step, 99),
            "first_solve_ms": float(rec["solve_ms"][0]) if m else None, "fallbacks": fb,
            "fallback_plan": c["fallback_plan"], "fallback_lqr": c["fallback_lqr"], "overruns": c["overruns"],
            "solver_failures": c["solver_failures"], "statuses": statuses,
            "real_time_factor": (m * h / wall) if wall > 0 else None, "wall_s": wall, "build_s": nm.build_s,
            "compiled": nm.compiled, "samples": m,
            "sqp_iterations_mean": float(np.mean(rec["sqp_iterations"])) if m else None,
            "qp_iterations_max": float(np.nanmax(rec["qp_iterations"])) if m else None}, rec


def _assemble(problem, road, nm: NMPC, lp: _Loop, X, U, code, wall, duration, v, deadline, plant_dt, config):
    m = U.shape[1]
    h = nm.dt
    t = np.arange(m + 1) * h
    rd = np.vstack([road.height(X[0]), road.slope(X[0])])
    Fc = np.asarray(contact_force(problem, "switching").map(m + 1)(X, rd)).ravel()
    u_full = np.hstack([U, U[:, -1:] if m else np.zeros((2, 1))])
    sat = np.abs(u_full) >= nm.limits[:, None] * (1 - 1e-9)
    stats, rec = _stats(nm, lp, m, wall, h)
    stats["diverged"] = code == 2
    msg = run_message(problem, code, float(t[-1]))
    if stats["fallbacks"]:
        msg += (f" ({stats['fallbacks']} fallback samples: {stats['fallback_plan']} shifted plan, "
                f"{stats['fallback_lqr']} DLQR)")
    cfg = {"integrator": "rk4", "dt_s": plant_dt, "sample_s": h, "duration_s": duration, "speed_m_s": v,
           "speed_kmh": 3.6 * v, "contact": "switching", "road_label": road.label, "problem": problem.name,
           "controller": f"nmpc-{nm.mode}" + ("" if lp.preview else "-nopreview"), "preview": lp.preview,
           "mode": nm.mode, "horizon": nm.horizon, "nmpc_dt_s": nm.dt,
           "n_sub": nm.n_sub, "prediction_contact": "smooth", "deadline_s": deadline,
           "qp_iter": nm.options.qp_iter, "max_iter": nm.options.max_iter, "tol": nm.options.tol,
           "design_speed": nm.design_speed, "compiled": nm.compiled}
    cfg.update(config or {})
    res = SimResult(t=t, x=X, u=u_full, road=rd, contact=Fc > 0, F_c=Fc, saturated=sat, fell=code > 0,
                    t_end=float(t[-1]), success=code == 0 and m == int(round(duration / h)), message=msg,
                    config=cfg, stats=stats, extra=rec)
    stats["closed_loop_cost"] = closed_loop_cost(res, problem)
    return res


def closed_loop_cost(res: SimResult, problem: Problem, *, speed: float | None = None) -> float:
    """SPEC section 6 ``closed_loop_cost``: sum over samples of dt * l_k, the NMPC stage cost of the run.

    l_k = stage_cost(x_k, u_{k-1}, u_k, r_k) (``ocp.stage_cost``: the problem's NMPC weights, the soft pitch
    penalty; u_{-1} = 0, r_k = [v t_k, 0, 0, v, 0, 0]); dt the spacing of ``res.t`` [s]. The same l_k for every
    controller. A run that fell or diverged costs inf.
    """
    if res.fell:
        return math.inf
    v = res.config.get("speed_m_s", 0.0) if speed is None else speed
    n = res.t.size - 1
    if n < 1:
        return 0.0
    h = float(res.t[1] - res.t[0])
    xr = np.zeros((6, n))
    xr[0], xr[3] = v * res.t[:n], v
    u = res.u[:, :n]
    up = np.hstack([np.zeros((2, 1)), u[:, :-1]])
    ell = np.asarray(stage_cost(problem).map(n)(res.x[:, :n], up, u, xr)).ravel()
    return float(h * np.sum(ell))


def quality_metrics(res: SimResult, problem: Problem) -> dict:
    """Closed-loop figures for comparisons: ``cost`` (= ``closed_loop_cost``), fell, pitch and torque RMS."""
    th = np.degrees(res.x[2])
    u = res.u[:, :-1] if res.u.shape[1] > 1 else res.u
    return {"cost": closed_loop_cost(res, problem), "fell": bool(res.fell),
            "max_abs_theta_deg": float(np.max(np.abs(th))), "rms_theta_deg": float(np.sqrt(np.mean(th**2))),
            "rms_tau": float(np.sqrt(np.mean(u[0] ** 2))) if u.size else 0.0,
            "rms_tau_w": float(np.sqrt(np.mean(u[1] ** 2))) if u.size else 0.0,
            "rms_torque": float(np.sqrt(np.mean(np.sum(u**2, axis=0)))) if u.size else 0.0}
