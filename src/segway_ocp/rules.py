"""The closed loop's rules on the controller's output and on the plant's state after a sample (``sample``): the
input checked, clipped and held within the motor's envelope; the state judged (fell, diverged, stopped)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from .loop import NU, NX, STOPPED
from .model import n_state
from .motor import motor_bounds
from .problem import Problem
from .results import RunStatus

__all__ = ["input_rule", "guard_rule", "DIVERGENCE_BOUND"]

DIVERGENCE_BOUND = 1e8  #: a state entry beyond this [SI] ends the run as diverged


def input_rule(problem: Problem) -> ca.Function:
    """``(u_raw, u_ff, u_pending, delay, x) -> (u, u_new, bad, saturated)``: the controller's output checked (a
    non-finite entry zeroed, ``bad`` 1), plus the open-loop input, clipped at the torque limits (``u_new``);
    applied now (``u``) or, with ``delay`` 1, the one computed a sample earlier, held within the motor's envelope
    at the sample's start state x (``motor_bounds``; the box alone without ``problem.motor``); ``saturated`` 1
    where the applied input is at a bound."""
    lim = ca.DM(np.asarray(problem.limits.u_max, float))
    u_raw, u_ff, u_pend, delay = ca.SX.sym("u_raw", NU), ca.SX.sym("u_ff", NU), ca.SX.sym("u_pending", NU), \
        ca.SX.sym("delay")
    x = ca.SX.sym("x", n_state(problem))
    fin = ca.fabs(u_raw) < ca.inf  # false for NaN too
    bad = ca.logic_or(ca.logic_not(fin[0]), ca.logic_not(fin[1]))
    u_new = ca.fmin(ca.fmax(ca.if_else(fin, u_raw, 0) + u_ff, -lim), lim)
    u = ca.if_else(delay > 0.5, u_pend, u_new)
    sat = ca.fabs(u) >= lim
    if problem.motor is not None:
        lo, hi = motor_bounds(problem, x)
        tw = ca.fmin(ca.fmax(u[1], lo), hi)
        u, sat = ca.vertcat(u[0], tw), ca.vertcat(sat[0], ca.logic_or(tw <= lo, tw >= hi))
    return ca.Function("input_rule", [u_raw, u_ff, u_pend, delay, x], [u, u_new, bad, sat],
                       ["u_raw", "u_ff", "u_pending", "delay", "x"], ["u", "u_new", "bad", "saturated"])


def guard_rule(fall: float, nx: int = NX) -> ca.Function:
    """``(x, x_next, alive) -> (x_rec, alive_next, live, status)``: the plant's state after a sample judged.

    A state entry beyond ``DIVERGENCE_BOUND`` or not finite: DIVERGED, the state not kept; |theta| beyond the
    fall angle ``fall`` [rad]: FELL, the state kept (it is one); a stopped run (alive 0) stays as it was, status
    ``STOPPED``."""
    x, xn, alive = ca.SX.sym("x", nx), ca.SX.sym("x_next", nx), ca.SX.sym("alive")
    finite = 1
    for i in range(nx):
        finite = ca.logic_and(finite, ca.fabs(xn[i]) < DIVERGENCE_BOUND)  # NaN compares false
    upright = ca.fabs(xn[2]) <= fall
    status = ca.if_else(alive < 0.5, STOPPED,
                        ca.if_else(finite, ca.if_else(upright, int(RunStatus.COMPLETED), int(RunStatus.FELL)),
                                   int(RunStatus.DIVERGED)))
    live = ca.logic_and(alive > 0.5, finite)
    return ca.Function("guard_rule", [x, xn, alive], [ca.if_else(live, xn, x), ca.logic_and(live, upright), live,
                                                      status], ["x", "x_next", "alive"],
                       ["x_rec", "alive_next", "live", "status"])
