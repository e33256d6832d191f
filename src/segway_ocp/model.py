"""The vehicle model: one Lagrangian, written once in CasADi, and the Functions derived from it.

Conventions (SPEC section 1): state ``x = [x, y, theta, xdot, ydot, thetadot]`` (m, m, rad, m/s, m/s, rad/s),
input ``u = [tau, tau_w]`` (N m), road ``road = [yr, yr']`` (m, -) at the wheel position s = x.
Physical parameters enter as the vector ``p = [m, mw, Iw, r, L, k, c, g]``.

Notes
-----
The kinetic and potential energies are (SPEC section 2)::

    T = 1/2 m [(xd + L thd cos th)^2 + (yd - L thd sin th)^2] + 1/2 mw (xd^2 + yd^2) + 1/2 Iw (xd/r)^2
    U = m g (y + L cos th) + mw g y

with generalised forces Q = [tau_w / r, F_c, tau - tau_w]. With L = T - U the Euler-Lagrange equations
d/dt(dL/dqd) - dL/dq = Q are written M(q) qdd = Q + dL/dq - (d^2 L / dqd dq) qd, where M = d^2 L / dqd^2; every
term is obtained with ``casadi.jacobian`` and M is solved for qdd. Nothing here types an equation of motion.

The tyre force F_c (Kelvin-Voigt, the seed's Eqs. 5-6) acts on the compression ``delta = yr - y + d0``
(d0 = (m + mw) g / k so that y = 0 is the static equilibrium on a flat road), ``delta_dot = yr' xd - yd``:

- ``switching``: F_c = max(0, k delta + c delta_dot) if delta > 0 else 0 (flight: no force; F_c >= 0 always).
- ``smooth``: F_c = sp(k sp(delta; e) + c delta_dot sig(delta / e); k e) with the softplus
  sp(z; e) = e log(1 + exp(z / e)) and the logistic sig. It is C-infinity, tends to the switching law as
  e -> 0, and differs from it by at most k e log 2 at touchdown and by less than k d0 exp(-d0/e) (relative)
  in static contact. The default smoothing length is e = 0.02 d0 (tests/test_model.py measures the difference
  on a class-C road).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .problem import Problem

__all__ = [
    "STATE_NAMES",
    "STATE_UNITS",
    "INPUT_NAMES",
    "INPUT_UNITS",
    "ROAD_NAMES",
    "PARAM_NAMES",
    "CONTACT_MODES",
    "params",
    "ode",
    "energy",
    "contact_force",
    "ode_force",
    "mechanics",
    "equilibrium_state",
]

STATE_NAMES = ("x", "y", "theta", "xdot", "ydot", "thetadot")
STATE_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s")
INPUT_NAMES = ("tau", "tau_w")
INPUT_UNITS = ("N m", "N m")
ROAD_NAMES = ("yr", "yr_slope")
PARAM_NAMES = ("m", "mw", "Iw", "r", "L", "k", "c", "g")
CONTACT_MODES = ("switching", "smooth")
DEFAULT_SMOOTHING = 0.02  # smoothing length as a fraction of the static deflection d0 [-]


def params(problem: Problem) -> np.ndarray:
    """The parameter vector ``p`` (order ``PARAM_NAMES``) of a problem."""
    v = problem.vehicle
    return np.array([getattr(v, n) for n in PARAM_NAMES], dtype=float)


def _softplus(z, e):
    # e log(1 + exp(z/e)), written to be overflow-free for |z| >> e
    return ca.fmax(z, 0) + e * ca.log1p(ca.exp(-ca.fabs(z) / e))


def _symbols():
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 2)
    road = ca.SX.sym("road", 2)
    p = ca.SX.sym("p", len(PARAM_NAMES))
    return x, u, road, p


def _unpack(p):
    return {n: p[i] for i, n in enumerate(PARAM_NAMES)}


def _lagrangian(q, qd, P):
    """T and U of SPEC section 2 (no tyre term: the tyre enters through F_c)."""
    m, mw, Iw, r, L, g = P["m"], P["mw"], P["Iw"], P["r"], P["L"], P["g"]
    th = q[2]
    xd, yd, thd = qd[0], qd[1], qd[2]
    # body point mass at (x + L sin th, y + L cos th)
    vbx = xd + L * thd * ca.cos(th)
    vby = yd - L * thd * ca.sin(th)
    T = 0.5 * m * (vbx**2 + vby**2) + 0.5 * mw * (xd**2 + yd**2) + 0.5 * Iw * (xd / r) ** 2
    U = m * g * (q[1] + L * ca.cos(th)) + mw * g * q[1]
    return T, U


def _compression(x, road, P):
    d0 = (P["m"] + P["mw"]) * P["g"] / P["k"]
    delta = road[0] - x[1] + d0
    delta_dot = road[1] * x[3] - x[4]
    return delta, delta_dot, d0


def _tyre_force(x, road, P, contact: str, smoothing: float | None):
    delta, delta_dot, d0 = _compression(x, road, P)
    k, c = P["k"], P["c"]
    if contact == "switching":
        return ca.if_else(delta > 0, ca.fmax(0, k * delta + c * delta_dot), 0)
    if contact == "smooth":
        e = (DEFAULT_SMOOTHING if smoothing is None else smoothing) * d0
        gate = 0.5 * (1 + ca.tanh(delta / (2 * e)))  # logistic sig(delta / e)
        return _softplus(k * _softplus(delta, e) + c * delta_dot * gate, k * e)
    raise ValueError(f"contact = {contact!r} is not allowed; expected one of {', '.join(CONTACT_MODES)}")


def mechanics(x, u, road, p, *, contact: str = "switching", smoothing: float | None = None,
              force=None) -> dict:
    """The derived mechanics as CasADi expressions of the given symbols.

    Returns a dict with ``M`` (3x3 mass matrix), ``rhs`` (so that M qdd = rhs), ``qdd``, ``xdot``,
    ``F_c`` (tyre force [N]), ``T``, ``U`` (gravity only), ``E`` (T + U + tyre spring energy [J]) and
    ``P_in`` (input power tau_w xd / r + (tau - tau_w) thd [W]). ``force`` replaces the contact law by a
    given tyre force expression (used by the event-located CVODES integration).
    """
    P = _unpack(p)
    q, qd = x[:3], x[3:]
    T, U = _lagrangian(q, qd, P)
    Lag = T - U
    dL_dqd = ca.gradient(Lag, qd)
    M = ca.jacobian(dL_dqd, qd)
    C_qd = ca.jacobian(dL_dqd, q) @ qd
    dL_dq = ca.gradient(Lag, q)
    F_c = _tyre_force(x, road, P, contact, smoothing) if force is None else force
    tau, tau_w = u[0], u[1]
    Q = ca.vertcat(tau_w / P["r"], F_c, tau - tau_w)
    rhs = Q + dL_dq - C_qd
    qdd = ca.solve(M, rhs)
    delta, _, _ = _compression(x, road, P)
    E = T + U + 0.5 * P["k"] * ca.fmax(delta, 0) ** 2
    P_in = tau_w * qd[0] / P["r"] + (tau - tau_w) * qd[2]
    return {"M": M, "rhs": rhs, "qdd": qdd, "xdot": ca.vertcat(qd, qdd), "F_c": F_c, "T": T, "U": U, "E": E,
            "P_in": P_in}


def _finish(name, ins, in_names, outs, out_names, problem, parametric):
    if parametric:
        return ca.Function(name, ins, outs, in_names, out_names)
    *ins_np, p = ins
    pv = params(problem)
    outs = [ca.substitute(o, p, pv) for o in outs]
    return ca.Function(name, ins_np, outs, in_names[:-1], out_names)


def ode(problem: Problem, contact: str = "switching", *, parametric: bool = False,
        smoothing: float | None = None) -> ca.Function:
    """The equations of motion as a ``casadi.Function`` named ``ode``.

    Parameters
    ----------
    problem : Problem
        Supplies the physical parameters (embedded as constants unless ``parametric``).
    contact : {"switching", "smooth"}
        Tyre contact law (module notes).
    parametric : bool
        If True the Function takes a fourth input ``p`` (8, order ``PARAM_NAMES``) instead of embedding the
        problem's values, so a sweep changes numbers, not graphs.
    smoothing : float, optional
        Smoothing length of the ``smooth`` contact as a fraction of the static deflection (default 0.02).

    Returns
    -------
    casadi.Function
        ``ode(x[6], u[2], road[2]) -> xdot[6]`` (plus input ``p`` when parametric).
    """
    if contact not in CONTACT_MODES:
        raise ValueError(f"contact = {contact!r} is not allowed; expected one of {', '.join(CONTACT_MODES)}")
    x, u, road, p = _symbols()
    mech = mechanics(x, u, road, p, contact=contact, smoothing=smoothing)
    return _finish("ode", [x, u, road, p], ["x", "u", "road", "p"], [mech["xdot"]], ["xdot"], problem,
                   parametric)


def ode_force(problem: Problem) -> ca.Function:
    """The equations of motion with the tyre force given: ``ode_force(x[6], u[2], F_c) -> xdot[6]``."""
    x, u, road, p = _symbols()
    F = ca.SX.sym("F_c")
    mech = mechanics(x, u, road, p, force=F)
    xdot = ca.substitute(mech["xdot"], p, params(problem))
    return ca.Function("ode_force", [x, u, F], [xdot], ["x", "u", "F_c"], ["xdot"])


def energy(problem: Problem, *, parametric: bool = False) -> ca.Function:
    """Total mechanical energy ``energy(x[6], road[2]) -> e``: T + U + 1/2 k max(delta, 0)^2 [J].

    The tyre spring energy counts while the tyre is compressed (delta > 0); it makes ``e`` conserved by the
    undamped (c = 0), unforced motion on a flat road, flight phases included.
    """
    x, u, road, p = _symbols()
    mech = mechanics(x, u, road, p)
    return _finish("energy", [x, road, p], ["x", "road", "p"], [mech["E"]], ["e"], problem, parametric)


def contact_force(problem: Problem, contact: str = "switching", *, parametric: bool = False,
                  smoothing: float | None = None) -> ca.Function:
    """Tyre force ``contact_force(x[6], road[2]) -> F_c`` [N] (>= 0)."""
    if contact not in CONTACT_MODES:
        raise ValueError(f"contact = {contact!r} is not allowed; expected one of {', '.join(CONTACT_MODES)}")
    x, u, road, p = _symbols()
    P = _unpack(p)
    F = _tyre_force(x, road, P, contact, smoothing)
    return _finish("contact_force", [x, road, p], ["x", "road", "p"], [F], ["F_c"], problem, parametric)


def equilibrium_state(speed: float = 0.0, x_pos: float = 0.0) -> np.ndarray:
    """Upright equilibrium on a flat road moving at ``speed`` [m/s]: [x_pos, 0, 0, speed, 0, 0]."""
    return np.array([x_pos, 0.0, 0.0, speed, 0.0, 0.0])
