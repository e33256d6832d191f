"""The NMPC in closed loop, one sample at a time from Python (``run_nmpc``), and the closed-loop cost.

``run_nmpc`` is the closed loop's sample (``sample.build_loop`` of ``nmpc.controller.nmpc_controller``: the
preview, the warm start, the solve, the fallback rule, the plant's RK4 steps on the switching contact, the
guards) called once per sample (``Loop.run_each``) so that each sample's wall time can be measured
(``step_ms``; with ``mode="ipopt"`` also each IPOPT solve's, ``solve_ms``). The times are reported, never used:
the trajectory is that of the compiled batch (``Loop.run``) on the same inputs, bit for bit, however loaded the
machine. A sample longer than ``deadline`` is counted as an overrun; a deterministic computation delay is
``compute_delay`` (the input computed from the state at k applied at k + 1).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from ..controllers import Run
from ..loop import road_table
from ..problem import Problem
from ..results import SimResult
from ..road import Road
from ..sample import assemble, build_loop, reference, reference_radius
from ..sensors import scanner_reach
from .build import NMPC, build_nmpc
from .controller import nmpc_controller
from .ocp import stage_cost

__all__ = ["run_nmpc", "closed_loop_cost", "quality_metrics", "nmpc_loop"]

_PLAN_RECORD_MAX = 1_000_000  # plan entries recorded per run at most (8 MB); longer runs record none


def nmpc_loop(nm: NMPC, capacity: int, plant_dt: float = 1e-3, *, name: str = "nmpc", on_compile=None,
              jit: bool | None = None, sensing=None):
    """The closed loop (``sample.Loop``) of the NMPC ``nm`` on road tables of ``capacity``, the plant's RK4 step
    ``plant_dt`` [s] (built once per graph; compiled when ``jit``, default the NMPC's ``options.jit``);
    ``sensing``: the NMPC acts on an EKF's estimate (``sample.build_loop``)."""
    n_plant = int(round(nm.dt / plant_dt))
    if n_plant < 1 or abs(n_plant * plant_dt - nm.dt) > 1e-9 * nm.dt:
        raise ValueError(f"plant_dt = {plant_dt!r} is not allowed; the sample time {nm.dt:g} s must be a whole "
                         "number of plant steps")
    return build_loop(nm.problem, nmpc_controller(nm, name=name), capacity=capacity, plant_dt=plant_dt,
                      n_steps=n_plant, jit=nm.options.jit if jit is None else jit, on_compile=on_compile,
                      sensing=sensing)


def run_nmpc(problem: Problem, road: Road, *, duration: float, speed: float = 0.0, x0=None, mode: str = "rti",
             nmpc: NMPC | None = None, deadline: float | None | str = "dt", faults: Sequence[int] = (),
             plant_dt: float = 1e-3, jit: bool | None = None, progress: Callable[[float], None] | None = None,
             config: dict | None = None, preview: bool = True, compute_delay: int = 0, sensing=None,
             seed: int = 0, **build_options) -> SimResult:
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
        A sample whose wall time exceeds this [s] is counted as an overrun ("dt": the sample time; None: never
        counted). Counted only: what the controller applies never depends on the time it took.
    faults : sequence of int
        Sample indices whose solve is declared failed (``SolveStatus.INJECTED``), to exercise the fallbacks.
    plant_dt : float
        Plant RK4 step [s]; the sample time must be a whole number of steps.
    jit : bool, optional
        Compile (default the NMPC's ``options.jit``).
    preview : bool
        False: the road ahead flat at the height under the wheel now (``nmpc-nopreview``).
    compute_delay : {0, 1}
        Samples between the state an input is computed from and the sample it is applied in.
    sensing : sensors.Sensing, optional
        The NMPC acts on an EKF's estimate, noise from ``seed``, its preview the scan; None: the exact state.

    Returns
    -------
    SimResult
        Arrays at the NMPC samples; ``extra``: per sample ``step_ms``, ``status`` (``SolveStatus`` codes),
        ``fallback`` (``Fallback`` codes), ``objective``, ``kkt``, ``sqp_iterations``, ``qp_iterations``, ``plan``
        (the plan in use where the solve was applied, else NaN) and, for IPOPT, ``solve_ms``; ``stats``:
        ``step_ms_median``/``p99`` (samples after the first), ``first_step_ms``, ``solve_ms_*`` (IPOPT; None for
        the compiled modes: the solve is timed inside its sample, ``step_ms``), ``solver_failures``,
        ``fallbacks`` (= ``fallback_plan`` + ``fallback_lqr``), ``overruns``, ``statuses``, ``diverged``,
        ``closed_loop_cost``, ``compiled``, ``build_s``, ``wall_s`` (the samples alone [s]), ``setup_s`` (this
        call's builds of the NMPC and its loop: the one-off compile, or the load of the cached libraries [s]),
        ``real_time_factor``.
    """
    t0 = time.perf_counter()
    nm = nmpc or build_nmpc(problem, speed, mode=mode, **({} if jit is None else {"jit": jit}), **build_options)
    reach = math.inf if sensing is None else scanner_reach(sensing, speed)  # the preview: as far as the scanner
    if (jit is not None and jit != nm.options.jit) or reach != nm.options.preview_reach:
        nm = build_nmpc(problem, nm.design_speed, options=nm.options.replace(
            jit=nm.options.jit if jit is None else jit, preview_reach=reach))
    tab = road_table([road])
    loop = nmpc_loop(nm, tab.capacity, plant_dt, sensing=sensing)
    setup_s = time.perf_counter() - t0  # this call's builds (compile, or load of the cached libraries)
    v = float(speed)
    n = int(round(duration / nm.dt)) if isinstance(duration, (int, float)) and math.isfinite(duration) else 0
    fa = np.zeros((1, max(1, n)))
    fa[0, [int(k) for k in faults if 0 <= int(k) < fa.shape[1]]] = 1.0
    cb = loop.controller.keep
    if cb is not None:
        cb.solve_ms.clear()
    b = loop.run_each(tab, Run(speed=v, start=x0, seed=int(seed)), duration=duration, faults=fa, preview=bool(preview),
                      delay=compute_delay, progress=progress, keep_state=n * nm.n_plan <= _PLAN_RECORD_MAX)
    if progress is not None:
        progress(int(b.samples[0]) * nm.dt)
    deadline = nm.dt if deadline == "dt" else deadline
    cfg = {"controller": f"nmpc-{nm.mode}" + ("" if preview else "-nopreview"), "deadline_s": deadline,
           "qp_iter": nm.options.qp_iter, "max_iter": nm.options.max_iter, "tol": nm.options.tol,
           "compiled": loop.compiled, **(config or {})}
    res = assemble(loop, tab, b, 0, duration, cfg)
    res = _nmpc_stats(res, b, nm, loop, deadline, [] if cb is None else list(cb.solve_ms))
    res.stats["setup_s"] = setup_s
    res.stats["closed_loop_cost"] = closed_loop_cost(res, problem)
    return res


def _stat(a, q=None):
    a = np.asarray(a, dtype=float)
    if not a.size:
        return None
    return float(np.max(a)) if q == "max" else float(np.percentile(a, q))


def _nmpc_stats(res: SimResult, b, nm: NMPC, loop, deadline, solve_ms: list) -> SimResult:
    """The NMPC's timing and solver figures into ``res.stats``, its per-sample records into ``res.extra``; the
    message says how many samples took a fallback."""
    m = int(b.samples[0])
    ex = res.extra
    ex["status"] = ex.pop("solve_status", np.zeros(0))
    step = ex["step_ms"]
    steady = step[1:] if m > 1 else step
    if b.meta.get("s") is not None:
        sb = loop.s_base  # the plant's rows first (7 on a slip plant)
        plans = b.meta["s"][:, sb:sb + nm.n_plan].copy()
        plans[ex["fallback"] != 0] = np.nan
        ex["plan"] = plans
    if solve_ms:
        ex["solve_ms"] = np.asarray(solve_ms[:m])
    sv = ex.get("solve_ms")
    sv_steady = None if sv is None else (sv[1:] if m > 1 else sv)
    wall = b.wall_s
    res.stats.update({
        "step_ms_median": _stat(steady, 50), "step_ms_p99": _stat(steady, 99),
        "first_step_ms": float(step[0]) if m else None,
        "solve_ms_median": None if sv is None else _stat(sv_steady, 50),
        "solve_ms_p95": None if sv is None else _stat(sv_steady, 95),
        "solve_ms_max": None if sv is None else _stat(sv_steady, "max"),
        "overruns": 0 if deadline is None else int(np.sum(steady > 1e3 * deadline)) if m > 1 else 0,
        "real_time_factor": (m * nm.dt / wall) if wall > 0 else None, "wall_s": wall,
        "build_s": nm.build_s + loop.build_s, "diverged": res.status.name == "DIVERGED",
        "sqp_iterations_mean": float(np.mean(ex["sqp_iterations"])) if m else None,
        "qp_iterations_max": float(np.nanmax(ex["qp_iterations"])) if m and np.any(
            np.isfinite(ex["qp_iterations"])) else None})
    if not res.stats.get("fallbacks"):
        return res
    return dataclasses.replace(res, message=res.message + (
        f" ({res.stats['fallbacks']} fallback samples: {res.stats['fallback_plan']} shifted plan, "
        f"{res.stats['fallback_lqr']} DLQR)"))


def closed_loop_cost(res: SimResult, problem: Problem, *, speed: float | None = None) -> float:
    """SPEC section 6 ``closed_loop_cost``: sum over samples of dt * l_k, the NMPC stage cost of the run.

    l_k = stage_cost(x_k, u_{k-1}, u_k, r_k) (``ocp.stage_cost``: the problem's NMPC weights, the soft pitch
    penalty; u_{-1} = 0, r_k = [v t_k, 0, 0, v, 0, 0]); dt the spacing of ``res.t`` [s]. The same l_k for every
    controller, on the first six states (a slip plant's wheel spin rate is not weighed). A run that fell or
    diverged costs inf.
    """
    if res.fell:
        return math.inf
    v = res.config.get("speed_m_s", 0.0) if speed is None else speed
    n = res.t.size - 1
    if n < 1:
        return 0.0
    h = float(res.t[1] - res.t[0])
    t = ca.SX.sym("t")
    xr = np.asarray(ca.Function("x_ref", [t], [reference(t, v, 0.0, reference_radius(problem))]).map(n)(
        res.t[None, :n]))
    u = res.u[:, :n]
    up = np.hstack([np.zeros((2, 1)), u[:, :-1]])
    ell = np.asarray(stage_cost(problem).map(n)(res.x[:xr.shape[0], :n], up, u, xr)).ravel()  # omega: weight 0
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
