"""The wheel motor's envelope (SPEC section 2b, ``[motor]``): the torque-speed line while driving, the current
limit while braking, the stall box; the plant holds tau_w inside it (``sample.input_rule``)."""

from __future__ import annotations

import casadi as ca

from .problem import Problem

__all__ = ["motor_speed", "motor_bounds"]


def motor_speed(problem: Problem, x):
    """The motor's speed relative to the body [rad/s]: omega - thetadot (slip), xdot / r - thetadot (rolling)."""
    return (x[6] if x.numel() == 7 else x[3] * (1 / problem.vehicle.r)) - x[5]


def motor_bounds(problem: Problem, x) -> tuple:
    """(lo, hi) [N m] of tau_w at state x: the box +-tau_w_max and, with ``problem.motor``, the envelope of SPEC
    section 2b (the torque-speed line while driving, the current limit while braking, the stall box)."""
    hi, lo = problem.limits.tau_w_max, -problem.limits.tau_w_max
    m = problem.motor
    if m is None:
        return lo, hi
    back = m.stall_torque / m.no_load_speed * motor_speed(problem, x)
    # the half-planes first, the box last: beyond twice the no-load speed (an empty set) the box still holds
    return (ca.fmin(ca.fmax(-m.stall_torque - back, max(lo, -m.stall_torque)), min(hi, m.stall_torque)),
            ca.fmax(ca.fmin(m.stall_torque - back, min(hi, m.stall_torque)), max(lo, -m.stall_torque)))
