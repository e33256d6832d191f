"""The NMPC as the closed loop's controller (``sample.LoopController``): preview, warm start, solve, fallback.

Its state z = [plan, has_plan, streak]: the plan in use (states then inputs, ``NMPC.n_plan``), whether there is
one, and how many samples in a row took a fallback. One sample of the controller:

1. the road ahead from the table along the reference path (``NMPC.preview_times``); with the run's preview flag
   0 the road ahead flat at the height under the wheel now (``nmpc-nopreview``);
2. the guess: the previous plan shifted (one DLQR step appended), or a DLQR rollout from the state;
3. the solve (RTI, or the converged SQP at the first sample; ``converged``; IPOPT through a ``casadi.Callback``);
4. the rule: a successful, finite solve is applied; otherwise the shifted plan while the streak is below
   ``replay_samples`` and the state within ``replay_tol`` of the plan's, else the DLQR u = -K (x - x_ref).

The loop clips what it applies (``sample.input_rule``). The wall time of a solve never enters: a run is a
function of its inputs alone (``Loop.run_each`` measures each sample's time and reports it).
"""

from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np

from .._casadi import digest
from ..loop import locate, spline
from ..sample import STEP_INPUTS, STEP_OUTPUTS, THETA, LoopController
from .build import NMPC
from .ocp import NU
from .sqp import SOLVE_OUTPUTS
from .status import Fallback, SolveStatus

__all__ = ["nmpc_controller", "NMPC_RECORDS", "solve_counts"]

NMPC_RECORDS = ("solve_status", "fallback", "objective", "kkt", "sqp_iterations", "qp_iterations")


def _preview(nm: NMPC, cap: int) -> ca.Function:
    """``preview(x_pos, theta, table, grid) -> (2, n_preview)`` heights and slopes along s = x_pos + v t; beyond
    ``options.preview_reach`` ahead of x_pos the height there, held flat (slope 0)."""
    xp, th, grid = ca.SX.sym("x_pos"), ca.SX.sym("theta", len(THETA)), ca.SX.sym("grid", 2)
    s = xp + th[0] * ca.DM(nm.preview_times()).T
    reach, n = nm.options.preview_reach, nm.n_preview
    limited = math.isfinite(reach)  # an unlimited preview keeps its graph: no operation added
    beyond = s > xp + reach if limited else ca.SX.zeros(1, n)
    idx, t = locate(ca.fmin(s, xp + reach) if limited else s, grid, th[3])
    loc = ca.Function("preview_locate", [xp, th, grid], [idx, t, beyond])
    c, tt, bs = ca.SX.sym("c", 4, n), ca.SX.sym("t", 1, n), ca.SX.sym("beyond", 1, n)
    full = spline(c, tt, grid[1], th[2])
    if limited:
        full = ca.vertcat(full[0, :], ca.if_else(bs, 0, full[1, :]))
    flat = ca.vertcat(ca.repmat(full[0, 0], 1, n), ca.SX.zeros(1, n))
    spl = ca.Function("preview_spline", [c, tt, bs, th, grid], [ca.if_else(th[4] > 0.5, full, flat)])
    Xp, Th, T, G = ca.MX.sym("x_pos"), ca.MX.sym("theta", len(THETA)), ca.MX.sym("table", cap), ca.MX.sym("grid", 2)
    idx, t, b = loc(Xp, Th, G)
    return ca.Function("preview", [Xp, Th, T, G], [spl(ca.reshape(T[idx], 4, n), t, b, Th, G)])


class _IpoptCallback(ca.Callback):
    """``nmpc.ipopt.IpoptSolve`` as a Function with the outputs ``sqp.SOLVE_OUTPUTS`` (CasADi's VM only).

    An exception in the solve is a failed solve (``SolveStatus.RAISED``), reported like any other; each solve's
    wall time is kept in ``solve_ms`` (measured, never used)."""

    def __init__(self, nm: NMPC):
        super().__init__()
        self.solve, self.nm, self.solve_ms = nm.solve, nm, []
        self.construct("nmpc_ipopt_solve", {})

    def get_n_in(self):
        return 5

    def get_n_out(self):
        return len(SOLVE_OUTPUTS)

    def get_sparsity_in(self, i):
        nm = self.nm
        return ca.Sparsity.dense([(nm.nx, 1), (2, 1), (2, nm.n_preview), (nm.n_plan, 1), (NU, 1)][i])

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense([(NU, 1), (self.nm.n_plan, 1)][i] if i < 2 else (1, 1))

    def eval(self, arg):
        t0 = time.perf_counter()
        try:
            out = self.solve(*[np.asarray(a) for a in arg])
        except Exception:  # noqa: BLE001 - any solver error is a failed solve, reported in the result
            out = {"status": int(SolveStatus.RAISED)}
        self.solve_ms.append(1e3 * (time.perf_counter() - t0))
        nan = float("nan")
        res = [out.get("u0", np.full(NU, nan)), out.get("plan_out", np.full(self.nm.n_plan, nan))]
        return res + [ca.DM(float(out.get(k, nan))) for k in SOLVE_OUTPUTS[2:]]


def _solver_switch(nm: NMPC, solve: ca.Function, first: ca.Function) -> ca.Function:
    """``solve(index, x0, ref, preview, plan, u_prev)``: 0 the solve, 1 the first sample's, else idle."""
    syms = [ca.MX.sym(solve.name_in(i), solve.sparsity_in(i)) for i in range(solve.n_in())]
    idle_outs = [ca.MX.zeros(solve.sparsity_out(i)) for i in range(solve.n_out())]
    idle_outs[1] = syms[3]
    idle = ca.Function("nmpc_idle", syms, idle_outs, solve.name_in(), solve.name_out())
    return ca.Function.conditional("nmpc_solve", [solve, first], idle)


def _guess_switch(nm: NMPC) -> ca.Function:
    """``guess(has_plan, plan, x0, ref, preview)``: the DLQR rollout (no plan) or the shifted plan."""
    plan, x0, ref = ca.MX.sym("plan", nm.n_plan), ca.MX.sym("x0", nm.nx), ca.MX.sym("ref", 2)
    pv = ca.MX.sym("preview", 2, nm.n_preview)
    fns = nm.extra["functions"]  # the uncompiled graphs: the loop's own library holds them
    init = ca.Function("guess_initial", [plan, x0, ref, pv], [fns["initial"](x0, ref, pv)])
    shift = ca.Function("guess_shift", [plan, x0, ref, pv], [fns["shift"](plan, ref, pv)])
    return ca.Function.conditional("nmpc_guess", [init], shift)


def _step(nm: NMPC, cap: int, solve: ca.Function, first: ca.Function) -> ca.Function:
    ins = [ca.MX.sym("z", nm.n_plan + 2), ca.MX.sym("x", nm.nx), ca.MX.sym("x_ref", nm.nx), ca.MX.sym("u_last", NU),
           ca.MX.sym("k"), ca.MX.sym("t"), ca.MX.sym("fault"), ca.MX.sym("theta", len(THETA) + 1),
           ca.MX.sym("table", cap), ca.MX.sym("grid", 2), ca.MX.sym("active")]
    z, x, xr, u_prev, k, _, fault, th, T, G, active = ins
    npl = nm.n_plan
    plan, has, streak = z[:npl], z[npl], z[npl + 1]
    ref = ca.vertcat(xr[0], xr[3])
    pv = _preview(nm, cap)(x[0], th[:len(THETA)], T, G)
    guess = _guess_switch(nm)(has, plan, x, ref, pv)
    index = ca.if_else(active < 0.5, 2, k < 0.5)
    u0, plan_out, status, obj, kkt, sqp_it, qp_it, _ = _solver_switch(nm, solve, first)(index, x, ref, pv, guess,
                                                                                       u_prev)
    status = ca.if_else(fault > 0.5, int(SolveStatus.INJECTED), status)
    finite = ca.logic_and(ca.sum1(ca.fabs(u0)) < ca.inf, ca.sum1(ca.fabs(plan_out)) < ca.inf)
    status = ca.if_else(ca.logic_and(status == int(SolveStatus.SUCCESS), ca.logic_not(finite)),
                        int(SolveStatus.NONFINITE), status)
    ok = status == int(SolveStatus.SUCCESS)
    close = 1
    for i, tol in enumerate(nm.options.replay_tol):
        close = ca.logic_and(close, ca.fabs(x[i] - guess[i]) <= tol)
    replay = ca.logic_and(ca.logic_and(has > 0.5, streak < nm.options.replay_samples), close)
    u_plan = guess[nm.nx * (nm.horizon + 1):nm.nx * (nm.horizon + 1) + NU]
    u = ca.if_else(ok, u0, ca.if_else(replay, u_plan, -ca.mtimes(ca.DM(nm.K), x - xr)))
    fb = ca.if_else(ok, int(Fallback.NONE), ca.if_else(replay, int(Fallback.PLAN), int(Fallback.LQR)))
    z_next = ca.vertcat(ca.if_else(ok, plan_out, guess), ca.logic_or(ok, replay), ca.if_else(ok, 0, streak + 1))
    on = active > 0.5
    injected = fault > 0.5
    rec = ca.vertcat(ca.if_else(on, status, -1), ca.if_else(on, fb, -1),
                     *[ca.if_else(injected, np.nan, v) for v in (obj, kkt, sqp_it, qp_it)])
    return ca.Function("nmpc_step", ins, [z_next, u, rec], STEP_INPUTS, STEP_OUTPUTS)


def solve_counts(outputs: dict) -> dict:
    """Fallbacks by kind and solver failures by status of a run's records (name -> (rows, samples))."""
    fb, st = outputs["fallback"][0], outputs["solve_status"][0]
    return {"fallback_plan": int(np.sum(fb == int(Fallback.PLAN))), "fallback_lqr": int(np.sum(fb == int(Fallback.LQR))),
            "fallbacks": int(np.sum(fb > 0)), "solver_failures": int(np.sum(st != int(SolveStatus.SUCCESS))),
            "statuses": {s.name: int(np.sum(st == int(s))) for s in SolveStatus}}


def nmpc_controller(nm: NMPC, *, name: str = "nmpc") -> LoopController:
    """The NMPC ``nm`` as the closed loop's controller (module notes).

    ``rti`` and ``converged`` are built from the uncompiled solve graphs, so the loop's library holds them (no
    call out of the compiled code); ``ipopt`` calls IPOPT through a ``casadi.Callback`` (CasADi's VM).
    """
    fns = nm.extra["functions"]
    keep = None
    if nm.mode == "ipopt":
        keep = _IpoptCallback(nm)
        solve = first = keep
    else:
        solve = fns.get("nmpc_rti", fns.get("nmpc_converged"))
        first = fns.get("nmpc_first", solve)
    meta = {"horizon": nm.horizon, "mode": nm.mode, "nmpc_dt_s": nm.dt, "n_sub": nm.n_sub,
            "prediction_contact": "smooth", "design_speed": nm.design_speed, "preview": True,
            "prediction_traction": "slip" if nm.nx > 6 else "rolling", "prediction_micro_steps": nm.n_micro}
    if math.isfinite(nm.options.preview_reach):  # the scanner's: said in every record it enters
        meta["preview_reach_m"] = nm.options.preview_reach
    return LoopController(name=name, make_step=lambda cap: _step(nm, cap, solve, first),
                          z0=np.zeros(nm.n_plan + 2), c=np.zeros(1), key=digest("nmpc", nm.graph_key, nm.mode, None if keep is None else id(keep)),
                          outputs=NMPC_RECORDS, sample_time=nm.dt, meta=meta, counts=solve_counts,
                          compilable=keep is None, keep=keep)
