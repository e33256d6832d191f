"""The vehicle model: one Lagrangian, written once in CasADi, and the Functions derived from it.

Conventions (SPEC section 1): state ``x = [x, y, theta, xdot, ydot, thetadot]`` (m, m, rad, m/s, m/s, rad/s),
input ``u = [tau, tau_w]`` (N m), road ``road = [yr, yr']`` (m, -) at the wheel position s = x.
Physical parameters enter as the vector ``p = [m, mw, Iw, r, L, k, c, g]``.

Notes
-----
The kinetic and potential energies are (SPEC section 2)::

    T = 1/2 m [(xd + L thd cos th)^2 + (yd - L thd sin th)^2] + 1/2 mw (xd^2 + yd^2) + 1/2 Iw (xd/r)^2
    U = m g (y + L cos th) + mw g y

with the input's generalised forces Q_u = [tau_w / r, 0, tau - tau_w] and the tyre's Q_tyre (below). With L = T - U the Euler-Lagrange equations
d/dt(dL/dqd) - dL/dq = Q are written M(q) qdd = Q + dL/dq - (d^2 L / dqd dq) qd, where M = d^2 L / dqd^2; every
term is obtained with ``casadi.jacobian`` and M (SPD) is solved for qdd by LDL^T (``spd_solve``). Nothing here
types an equation of motion. ``ode_jacobian`` differentiates M qdd = rhs implicitly (one factorisation of M),
the velocity terms written with the Christoffel symbols of M (their cancellations then structural).

The tyre force F_c (Kelvin-Voigt, the seed's Eqs. 5-6) acts on the compression ``delta = yr - y + d0``
(d0 = (m + mw) g / k so that y = 0 is the static equilibrium on a flat road), ``delta_dot = yr' xd - yd``:

- ``switching``: F_c = max(0, k delta + c delta_dot) if delta > 0 else 0 (flight: no force; F_c >= 0 always).
- ``smooth``: F_c = sp(k sp(delta; e) + c delta_dot sig(delta / e); k e) with the softplus
  sp(z; e) = e log(1 + exp(z / e)) and the logistic sig. It is C-infinity, tends to the switching law as
  e -> 0, and differs from it by at most k e log 2 at touchdown and by less than k d0 exp(-d0/e) (relative)
  in static contact. The default smoothing length is e = 0.02 d0 (tests/test_model.py measures the difference
  on a class-C road).
- ``linear`` (``contact_force`` only): the in-contact branch k delta + c delta_dot, no switching, any sign.

Where the tyre force points (SPEC section 2a, ``problem.contact.road_force``). The tyre potential
1/2 k delta^2 and the Rayleigh dissipation 1/2 c delta_dot^2 are functions of q through
delta(q) = yr(q_x) - q_y + d0, so the generalised tyre force is Q_tyre = -F_c d(delta)/dq. The model receives
the road only as its value and slope at the wheel, road = [yr, yr'], so d(delta)/dq is obtained by
``casadi.jacobian`` of the first-order expansion delta(q) = yr + yr' (q_x - x) - q_y + d0 about the current
position (its first derivative is exact): d(delta)/dq = (yr', -1, 0), and delta_dot = d(delta)/dq . qd.

- ``gradient``: Q_tyre = -F_c (yr', -1, 0): Q_x = tau_w / r - F_c yr', Q_y = F_c, Q_th = tau - tau_w.
  The undamped, unforced vehicle conserves T + U + 1/2 k max(delta, 0)^2 over a static road, flights
  included: dE/dt = P_in - c delta_dot^2 in contact. The road's slope must then be the exact derivative of
  its height (``road`` interpolates both by one cubic Hermite spline, module ``road``).
- ``vertical`` (the seed's): only the y component, Q_tyre = (0, F_c, 0); the road does work on the vehicle,
  dE/dt = P_in - c delta_dot^2 + F_c yr' xd.

At upright on a flat road (yr' = 0) both laws give the same equations and Jacobians: the linearisation does
not depend on the law.

How the wheel grips (SPEC section 2b, ``problem.contact.traction``):

- ``rolling`` (the seed's): phi = x / r always, flights included; 1/2 Iw (xd / r)^2 is part of T and the motor
  drives x through Q_x = tau_w / r whether or not the tyre touches the road.
- ``slip``: the wheel angle phi is a fourth coordinate (cyclic: nothing depends on it, so the state holds only its
  rate), ``x = [x, y, theta, xd, yd, thd, omega]``; T has 1/2 Iw omega^2, the inputs' generalised force is
  (0, 0, tau - tau_w, tau_w), and the tyre adds the friction F_t = -mu F_c tanh(C_kappa v_s / (mu max(|xd|,
  v_low))) along the road's tangent t (``gradient``; ``vertical``: t = (1, 0), the road seen as flat like its
  normal force), at the contact point's slip velocity v_s = t . (xd, yd) - r omega, with generalised force
  F_t (t_x, t_y, 0, -r). It vanishes in flight (F_c = 0: body and wheel then keep their horizontal momentum),
  never adds energy (F_t v_s <= 0): dE/dt = P_in - c delta_dot^2 + F_t v_s (``gradient``). The slip mode is
  fast (``slip_pole``); the closed loop's RK4 subdivides its step to stay stable on it (``rk4_substeps``).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ._ldl import _ldl, _ldl_solve, spd_solve
from .problem import ROAD_FORCES, Problem

__all__ = [
    "STATE_NAMES",
    "STATE_UNITS",
    "INPUT_NAMES",
    "INPUT_UNITS",
    "ROAD_NAMES",
    "PARAM_NAMES",
    "CONTACT_MODES",
    "FORCE_MODES",
    "ROAD_FORCES",
    "params",
    "ode",
    "energy",
    "contact_force",
    "ode_force",
    "compression",
    "body_acceleration",
    "mechanics",
    "ode_jacobian",
    "spd_solve",
    "SLIP_STATE_NAMES",
    "SLIP_STATE_UNITS",
    "SLIP_PARAM_NAMES",
    "state_names",
    "state_units",
    "n_state",
    "slip_pole",
    "rk4_substeps",
    "RK4_REAL_LIMIT",
    "SLIP_LOAD_FACTOR",
]

STATE_NAMES = ("x", "y", "theta", "xdot", "ydot", "thetadot")
STATE_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s")
SLIP_STATE_NAMES = STATE_NAMES + ("omega",)  #: with ``traction = "slip"``: the wheel's spin rate appended
SLIP_STATE_UNITS = STATE_UNITS + ("rad/s",)
INPUT_NAMES = ("tau", "tau_w")
INPUT_UNITS = ("N m", "N m")
ROAD_NAMES = ("yr", "yr_slope")
PARAM_NAMES = ("m", "mw", "Iw", "r", "L", "k", "c", "g")
SLIP_PARAM_NAMES = PARAM_NAMES + ("mu", "slip_stiffness", "v_low")  #: with slip: [contact]'s friction numbers
CONTACT_MODES = ("switching", "smooth")  # the user-facing contact laws (ode, simulate, --contact)
FORCE_MODES = CONTACT_MODES + ("linear",)  # accepted by contact_force: plus the in-contact branch
DEFAULT_SMOOTHING = 0.02  # smoothing length as a fraction of the static deflection d0 [-]
RK4_REAL_LIMIT = 2.785  #: RK4 is stable for real h lambda in [-2.785, 0] (|1 + z + z^2/2 + z^3/6 + z^4/24| <= 1)
SLIP_LOAD_FACTOR = 3.0  #: tyre loads up to this multiple of the static one keep the slip plant's RK4 stable


def params(problem: Problem) -> np.ndarray:
    """The parameter vector ``p`` of a problem: order ``PARAM_NAMES`` (rolling) or ``SLIP_PARAM_NAMES`` (slip)."""
    v, c = problem.vehicle, problem.contact
    vals = [getattr(v, n) for n in PARAM_NAMES]
    if c.slip:
        vals += [c.mu, c.slip_stiffness, c.v_low]
    return np.array(vals, dtype=float)


def state_names(problem: Problem) -> tuple[str, ...]:
    """The state's names: ``STATE_NAMES`` (rolling) or ``SLIP_STATE_NAMES`` (slip: the wheel's spin rate last)."""
    return SLIP_STATE_NAMES if problem.contact.slip else STATE_NAMES


def state_units(problem: Problem) -> tuple[str, ...]:
    """The units of ``state_names(problem)``."""
    return SLIP_STATE_UNITS if problem.contact.slip else STATE_UNITS


def n_state(problem: Problem) -> int:
    """The state's size: 6 (rolling) or 7 (slip)."""
    return len(state_names(problem))


def _softplus(z, e):
    """e log(1 + exp(z/e)) written overflow-free for |z| >> e, and w = exp(-|z|/e) (for the logistic)."""
    w = ca.exp(ca.fabs(z) * (-1 / e))  # built on the parameter values: a product with the number -1/e
    return ca.fmax(z, 0) + e * ca.log1p(w), w


def slip_pole(problem: Problem, load: float, speed: float = 0.0) -> float:
    """The slip mode's pole [1/s] (negative) at tyre load ``load`` [N] and forward speed ``speed`` [m/s], upright.

    The friction's stiffness in the slip velocity is dF_t/dv_s = -C_kappa F_c / max(|xdot|, v_low) (the small-slip
    slope of SPEC section 2b's law); it acts along g = (1, 0, 0, -r) (flat road) through the mass matrix, so the
    pole is -C_kappa F_c / max(|v|, v_low) * g' M^-1 g (with M^-1: 1 / mw for the axle, the body hinged on it,
    plus r^2 / Iw for the wheel). Equal to the fast eigenvalue of the linearisation (tests/test_slip.py).
    """
    if not problem.contact.slip:
        raise ValueError(f"problem {problem.name!r} has traction = 'rolling': no slip mode")
    x, u, road, p = _symbols(problem)
    M = ca.Function("M", [x], [mechanics(x, u, road, p)["M"]])(ca.DM.zeros(7))
    g = np.array([1.0, 0.0, 0.0, -problem.vehicle.r])
    c = problem.contact
    return -c.slip_stiffness * load / max(abs(speed), c.v_low) * float(g @ np.linalg.solve(np.array(M), g))


def rk4_substeps(problem: Problem, dt: float) -> int:
    """RK4 steps per plant step ``dt`` [s] that keep the slip mode inside RK4's stability region (1: rolling).

    The bound is the slip pole at rest (the regularising speed v_low) under ``SLIP_LOAD_FACTOR`` times the
    static load: ceil(|lambda| dt / (0.9 RK4_REAL_LIMIT)). Loads above that factor (hard landings on the
    roughest roads) can still leave the region for a moment: the friction then chatters within +-mu F_c.
    """
    if not problem.contact.slip:
        return 1
    v = problem.vehicle
    lam = abs(slip_pole(problem, SLIP_LOAD_FACTOR * (v.m + v.mw) * v.g))
    return max(1, math.ceil(lam * dt / (0.9 * RK4_REAL_LIMIT)))


def _symbols(problem: Problem | None = None, *, slip: bool | None = None, numbers: bool = True):
    """Symbols x, u, road and p; with a problem (and ``numbers``), p holds its numbers (constants fold as the
    graph is built). The sizes follow the problem's traction (or ``slip``): x (6 or 7), p (8 or 11)."""
    if slip is None:
        slip = problem is not None and problem.contact.slip
    x = ca.SX.sym("x", 7 if slip else 6)
    u = ca.SX.sym("u", 2)
    road = ca.SX.sym("road", 2)
    names = SLIP_PARAM_NAMES if slip else PARAM_NAMES
    p = ca.SX.sym("p", len(names)) if problem is None or not numbers else ca.SX(ca.DM(params(problem)))
    return x, u, road, p


def _unpack(p):
    names = SLIP_PARAM_NAMES if p.numel() == len(SLIP_PARAM_NAMES) else PARAM_NAMES
    return {n: p[i] for i, n in enumerate(names)}


def _coordinates(x):
    """Generalised coordinates and velocities of a state: (x, y, theta) and their rates (rolling, 6 states), or
    (x, y, theta, phi) and (xd, yd, thd, omega) (slip, 7 states; the wheel angle phi is cyclic, nothing depends
    on it, so it is a placeholder symbol and not part of the state)."""
    if x.numel() == 6:
        return x[:3], x[3:]
    return ca.vertcat(x[:3], ca.SX.sym("phi")), x[3:]


def _lagrangian(q, qd, P):
    """T and U of SPEC section 2 (rolling: three coordinates) or 2b (slip: the wheel angle a fourth); no tyre
    term: the tyre enters through F_c."""
    m, mw, Iw, r, L, g = P["m"], P["mw"], P["Iw"], P["r"], P["L"], P["g"]
    th = q[2]
    xd, yd, thd = qd[0], qd[1], qd[2]
    # body point mass at (x + L sin th, y + L cos th)
    vbx = xd + L * thd * ca.cos(th)
    vby = yd - L * thd * ca.sin(th)
    spin = qd[3] if qd.numel() == 4 else xd / r  # slip: the wheel's own rate; rolling: phi = x / r
    T = 0.5 * m * (vbx**2 + vby**2) + 0.5 * mw * (xd**2 + yd**2) + 0.5 * Iw * spin**2
    U = m * g * (q[1] + L * ca.cos(th)) + mw * g * q[1]
    return T, U


def _compression(x, road, P):
    d0 = (P["m"] + P["mw"]) * P["g"] / P["k"]
    delta = road[0] - x[1] + d0
    delta_dot = road[1] * x[3] - x[4]
    return delta, delta_dot, d0


def _compression_gradient(x, road, P):
    """d(delta)/dq (3 or 4,) by ``casadi.jacobian`` of delta(q) = yr(q_x) - q_y + d0 (module notes)."""
    n = 4 if x.numel() == 7 else 3
    qs = ca.SX.sym("q", n)
    # the road enters as its value and slope at the current wheel position: its first-order expansion in q_x
    # has the exact first derivative there, which is all the generalised force needs
    delta_q = road[0] + road[1] * (qs[0] - x[0]) - qs[1] + (P["m"] + P["mw"]) * P["g"] / P["k"]
    return ca.substitute(ca.jacobian(delta_q, qs), qs[:3], x[:3]).T


def _input_force(u, P, slip: bool = False):
    """The inputs' generalised force: rolling Q_u = [tau_w / r, 0, tau - tau_w]; slip (tau_w between body and
    wheel, virtual work tau_w (d phi - d theta)) Q_u = [0, 0, tau - tau_w, tau_w] (module notes)."""
    if slip:
        return ca.vertcat(0, 0, u[0] - u[1], u[1])
    return ca.vertcat(u[1] * (1 / P["r"]), 0, u[0] - u[1])


def _friction(x, road, P, F_c, road_force: str):
    """The slip law of SPEC section 2b: (F_t [N], v_s [m/s], Q_t (4,)) for the tyre force F_c.

    Along the road's tangent t = (1, yr') / sqrt(1 + yr'^2) (``gradient``; ``vertical``, whose tyre force is
    vertical as on a flat road: t = (1, 0)), the contact point slips at v_s = t . (xd, yd) - r omega, and the
    friction on the wheel is F_t = -mu F_c tanh(C_kappa v_s / (mu max(|xd|, v_low))): at small slip
    C_kappa F_c times the slip ratio v_s / |xd|, never more than mu F_c, zero in flight (F_c = 0), and always
    against the slip (F_t v_s <= 0). Its generalised force is F_t (t_x, t_y, 0, -r).
    """
    slope = road[1] if road_force == "gradient" else 0
    inv = 1 / ca.sqrt(1 + slope**2) if road_force == "gradient" else 1
    tx, ty = inv, slope * inv
    v_s = tx * x[3] + ty * x[4] - P["r"] * x[6]
    speed = ca.fmax(ca.fabs(x[3]), P["v_low"])
    F_t = -P["mu"] * F_c * ca.tanh(P["slip_stiffness"] * v_s / (P["mu"] * speed))
    return F_t, v_s, F_t * ca.vertcat(tx, ty, 0, -P["r"])


def _christoffel_form(x, P):
    """M(q), the velocity terms C(q, qd) qd and dU/dq of the Lagrangian, the velocity terms from Christoffel
    symbols of M (``casadi.jacobian`` of M in q).

    For T = 1/2 qd' M(q) qd, d/dt(dT/dqd) - dT/dq = M qdd + c with c_i = sum_jk G_ijk qd_j qd_k,
    G_ijk = 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i): the same equations as ``mechanics``' form, but terms
    that cancel there only numerically (e.g. the pitch equation's xd thd terms) cancel here structurally, so
    their derivatives are not computed. M is made symmetric entry by entry (its upper triangle).
    """
    q, qd = _coordinates(x)
    T, U = _lagrangian(q, qd, P)
    dT = ca.gradient(T, qd)
    M = ca.jacobian(dT, qd)
    if ca.depends_on(M, qd) or not ca.simplify(ca.substitute(dT, qd, ca.DM.zeros(qd.numel()))).is_zero():
        raise ValueError("the kinetic energy is not a quadratic form in the velocities; use mechanics()")
    n = q.numel()
    Ms = ca.SX(n, n)
    for i in range(n):
        for j in range(n):
            Ms[i, j] = M[min(i, j), max(i, j)]
    dM = [ca.reshape(ca.jacobian(ca.vec(Ms), q[k]), n, n) for k in range(n)]
    c = [sum(0.5 * (dM[k][i, j] + dM[j][i, k] - dM[i][j, k]) * qd[j] * qd[k] for j in range(n) for k in range(n))
         for i in range(n)]
    return Ms, ca.vertcat(*c), ca.gradient(U, q)


def _check_contact(contact: str, allowed=CONTACT_MODES) -> None:
    if contact not in allowed:
        raise ValueError(f"contact = {contact!r} is not allowed; expected one of {', '.join(allowed)}")


def _check_road_force(road_force: str) -> None:
    if road_force not in ROAD_FORCES:
        raise ValueError(f"road_force = {road_force!r} is not allowed; expected one of {', '.join(ROAD_FORCES)}")


def _road_force_of(problem: Problem, road_force: str | None) -> str:
    rf = problem.contact.road_force if road_force is None else road_force
    _check_road_force(rf)
    return rf


def _tyre_force(x, road, P, contact: str, smoothing: float | None):
    delta, delta_dot, d0 = _compression(x, road, P)
    k, c = P["k"], P["c"]
    if contact == "switching":
        return ca.if_else(delta > 0, ca.fmax(0, k * delta + c * delta_dot), 0)
    if contact == "smooth":
        e = (DEFAULT_SMOOTHING if smoothing is None else smoothing) * d0
        sp, w = _softplus(delta, e)
        # the logistic sig(delta / e) = 1 / (1 + exp(-delta / e)) from the softplus' own exponential
        gate = ca.if_else(delta >= 0, 1, w) / (1 + w)
        return _softplus(k * sp + c * delta_dot * gate, k * e)[0]
    if contact == "linear":
        return k * delta + c * delta_dot
    raise ValueError(f"contact = {contact!r} is not allowed; expected one of {', '.join(FORCE_MODES)}")


def mechanics(x, u, road, p, *, contact: str = "switching", smoothing: float | None = None,
              force=None, road_force: str = "vertical") -> dict:
    """The derived mechanics as CasADi expressions of the given symbols.

    Parameters
    ----------
    x, u, road, p : casadi.SX
        State (6), input (2), road [yr, yr'] (2) at s = x, parameters (8, order ``PARAM_NAMES``).
    contact : {"switching", "smooth", "linear"}
        Tyre force law (module notes); ignored when ``force`` is given.
    smoothing : float, optional
        Smoothing length of ``smooth`` as a fraction of d0.
    force : casadi.SX, optional
        Replaces the contact law by a given tyre force expression F_c [N] (event-located CVODES).
    road_force : {"vertical", "gradient"}
        Direction of the tyre's generalised force (SPEC section 2a; module notes). The default is the
        seed's law; the Functions below take it from the problem.

    Returns
    -------
    dict
        ``M`` (3x3 mass matrix [kg, kg m, kg m^2]), ``rhs`` (M qdd = rhs), ``qdd``, ``xdot``, ``F_c`` (tyre
        force [N]), ``Q_tyre`` (its generalised force (3) [N, N, N m]), ``delta``, ``delta_dot`` [m, m/s],
        ``T``, ``U`` (gravity only) [J], ``E`` (T + U + tyre spring energy [J]) and ``P_in`` (input power
        tau_w xd / r + (tau - tau_w) thd [W]).
    """
    _check_road_force(road_force)
    P = _unpack(p)
    slip = x.numel() == 7
    q, qd = _coordinates(x)
    T, U = _lagrangian(q, qd, P)
    Lag = T - U
    dL_dqd = ca.gradient(Lag, qd)
    M = ca.jacobian(dL_dqd, qd)
    C_qd = ca.jacobian(dL_dqd, q) @ qd
    dL_dq = ca.gradient(Lag, q)
    F_c = _tyre_force(x, road, P, contact, smoothing) if force is None else force
    ddelta_dq = _compression_gradient(x, road, P)
    if road_force == "vertical":
        # the seed's law: only the y component of -F_c d(delta)/dq acts (the road height is a time input)
        ddelta_dq = ca.vertcat(0, ddelta_dq[1], *([0] * (q.numel() - 2)))
    Q_tyre = -F_c * ddelta_dq
    F_t = v_s = ca.SX(0)
    if slip:
        F_t, v_s, Q_t = _friction(x, road, P, F_c, road_force)
        Q_tyre = Q_tyre + Q_t
    tau, tau_w = u[0], u[1]
    Q = _input_force(u, P, slip) + Q_tyre
    rhs = Q + dL_dq - C_qd
    qdd = spd_solve(M, rhs)
    delta, delta_dot, _ = _compression(x, road, P)
    E = T + U + 0.5 * P["k"] * ca.fmax(delta, 0) ** 2
    spin = qd[3] if slip else qd[0] / P["r"]  # the wheel's rate [rad/s]
    P_in = tau_w * spin + (tau - tau_w) * qd[2]
    return {"M": M, "rhs": rhs, "qdd": qdd, "xdot": ca.vertcat(qd[:3], qdd), "F_c": F_c, "Q_tyre": Q_tyre,
            "F_t": F_t, "v_s": v_s, "delta": delta, "delta_dot": delta_dot, "T": T, "U": U, "E": E,
            "P_in": P_in}


def _finish(name, ins, in_names, outs, out_names, problem, parametric):
    if parametric:
        return ca.Function(name, ins, outs, in_names, out_names)
    *ins_np, p = ins
    return ca.Function(name, ins_np, _embed(ins_np, p, outs, problem), in_names[:-1], out_names)


def _embed(ins, p, outs, problem):
    """``outs`` with the problem's parameter values for ``p``, constant subexpressions folded.

    The graph is evaluated on the numbers (CasADi's SX arithmetic folds operations on constants as it goes),
    so no operation on parameters alone (d0, 1 / r, ...) is left for run time.
    """
    g = ca.Function("embed", [*ins, p], outs)
    res = g.call([*ins, ca.SX(ca.DM(params(problem)))])
    return list(res)


def ode(problem: Problem, contact: str = "switching", *, parametric: bool = False,
        smoothing: float | None = None, road_force: str | None = None) -> ca.Function:
    """The equations of motion as a ``casadi.Function`` named ``ode``.

    Parameters
    ----------
    problem : Problem
        Supplies the physical parameters (embedded as constants unless ``parametric``) and the tyre-force
        direction ``problem.contact.road_force``.
    contact : {"switching", "smooth"}
        Tyre contact law (module notes).
    parametric : bool
        If True the Function takes a fourth input ``p`` (8, order ``PARAM_NAMES``) instead of embedding the
        problem's values, so a sweep changes numbers, not graphs.
    smoothing : float, optional
        Smoothing length of the ``smooth`` contact as a fraction of the static deflection (default 0.02).
    road_force : {"gradient", "vertical"}, optional
        Overrides ``problem.contact.road_force`` (SPEC section 2a).

    Returns
    -------
    casadi.Function
        ``ode(x[6], u[2], road[2]) -> xdot[6]`` (plus input ``p`` when parametric); units of SPEC section 1.
    """
    _check_contact(contact)
    rf = _road_force_of(problem, road_force)
    x, u, road, p = _symbols(problem, numbers=False)
    mech = mechanics(x, u, road, p, contact=contact, smoothing=smoothing, road_force=rf)
    return _finish("ode", [x, u, road, p], ["x", "u", "road", "p"], [mech["xdot"]], ["xdot"], problem,
                   parametric)


def ode_jacobian(problem: Problem, contact: str = "smooth", *, smoothing: float | None = None,
                 road_force: str | None = None) -> ca.Function:
    """The equations of motion and their Jacobians by implicit differentiation of M(q) qdd = rhs(x, u, road).

    With r(x, u, a) = rhs(x, u, road) - M(q) a, the accelerations solve r(x, u, qdd) = 0, so
    d qdd / d(x, u) = M^-1 dr/d(x, u) at a = qdd (``casadi.jacobian`` of r, one LDL^T factorisation of M for
    the value and all eight columns). The tyre force enters r through one scalar, so dr/d(x, u) is taken with
    F_c held fixed plus (dr/dF_c) (dF_c/d(x, u)) (the smooth law is differentiated once, not once per row).
    The top half of d xdot / dx is [0 I] and of d xdot / du is 0.

    Parameters
    ----------
    problem : Problem
        Parameters (embedded as constants) and ``contact.road_force``.
    contact : {"switching", "smooth"}
        Tyre contact law (module notes); ``switching`` gives the Jacobian of the active branch.
    smoothing : float, optional
        Smoothing length of the ``smooth`` law as a fraction of d0.
    road_force : {"gradient", "vertical"}, optional
        Overrides ``problem.contact.road_force``.

    Returns
    -------
    casadi.Function
        ``ode_jacobian(x[6], u[2], road[2]) -> (xdot[6], A[6x6], B[6x2])``: the state derivative of ``ode``
        (SI units of SPEC section 1) and A = d xdot / dx, B = d xdot / du.
    """
    _check_contact(contact)
    rf = _road_force_of(problem, road_force)
    x, u, road, p = _symbols(problem)  # numbers from the start: 1 / e, 1 / r, d0 are folded as they appear
    xu, a, F = ca.vertcat(x, u), ca.SX.sym("a", x.numel() - 3), ca.SX.sym("F_c")
    mech = mechanics(x, u, road, p, force=F, road_force=rf)
    P = _unpack(p)
    M, c_qd, dU_dq = _christoffel_form(x, P)
    nx = x.numel()
    rhs = _input_force(u, P, nx == 7) + mech["Q_tyre"] - c_qd - dU_dq  # M qdd = rhs, as mechanics' (module notes)
    F_c = _tyre_force(x, road, P, contact, smoothing)
    # chain rule through the scalar tyre force: r depends on (x, u) directly and through F_c(delta, delta_dot)
    resid = rhs - ca.mtimes(M, a)
    G = ca.jacobian(resid, xu) + ca.jacobian(resid, F) @ ca.jacobian(F_c, xu)
    factors = _ldl(M)
    qdd = _ldl_solve(factors, rhs)
    Jq = _ldl_solve(factors, ca.substitute(G, a, qdd))
    A = ca.vertcat(ca.horzcat(ca.SX(3, 3), ca.SX.eye(3), ca.SX(3, nx - 6)), Jq[:, :nx])
    B = ca.vertcat(ca.SX(3, 2), Jq[:, nx:])
    outs = [ca.substitute(o, F, F_c) for o in (ca.vertcat(x[3:6], qdd), A, B)]
    return ca.Function("ode_jacobian", [x, u, road], outs, ["x", "u", "road"], ["xdot", "A", "B"], {"cse": True})


def ode_force(problem: Problem, *, road_force: str | None = None, parametric: bool = False) -> ca.Function:
    """The equations of motion with the tyre force given as an input.

    Parameters
    ----------
    problem : Problem
        Parameters and ``contact.road_force`` (overridden by ``road_force``).
    road_force : {"gradient", "vertical"}, optional
        Direction of the tyre's generalised force (SPEC section 2a).
    parametric : bool
        Add an input ``p`` (8) instead of embedding the parameters.

    Returns
    -------
    casadi.Function
        ``ode_force(x[6], u[2], road[2], F_c) -> xdot[6]``: ``road = [yr, yr']`` at s = x [m, -] (the slope
        is needed by the ``gradient`` law), ``F_c`` the tyre force [N], e.g. the ``linear`` branch of
        ``contact_force`` in contact and 0 in flight (event-located CVODES).
    """
    rf = _road_force_of(problem, road_force)
    x, u, road, p = _symbols(problem, numbers=False)
    F = ca.SX.sym("F_c")
    mech = mechanics(x, u, road, p, force=F, road_force=rf)
    return _finish("ode_force", [x, u, road, F, p], ["x", "u", "road", "F_c", "p"], [mech["xdot"]], ["xdot"],
                   problem, parametric)


def energy(problem: Problem, *, parametric: bool = False) -> ca.Function:
    """Total mechanical energy ``energy(x[6], road[2]) -> e``: T + U + 1/2 k max(delta, 0)^2 [J].

    The tyre spring energy counts while the tyre is compressed (delta > 0). With c = 0 and u = 0 it is
    conserved on a flat road by both laws, flight phases included, and on a static bumpy road by the
    ``gradient`` law; under ``vertical`` the road does the work F_c yr' xd (module notes).
    """
    x, u, road, p = _symbols(problem, numbers=False)
    mech = mechanics(x, u, road, p)
    return _finish("energy", [x, road, p], ["x", "road", "p"], [mech["E"]], ["e"], problem, parametric)


def compression(problem: Problem, *, parametric: bool = False) -> ca.Function:
    """Tyre compression and its rate: ``compression(x[6], road[2]) -> (delta [m], delta_dot [m/s])``.

    delta = yr - y + d0 with d0 = (m + mw) g / k, delta_dot = yr' xd - yd (positive delta: in contact).
    """
    x, u, road, p = _symbols(problem, numbers=False)
    delta, delta_dot, _ = _compression(x, road, _unpack(p))
    return _finish("compression", [x, road, p], ["x", "road", "p"], [delta, delta_dot], ["delta", "delta_dot"],
                   problem, parametric)


def contact_force(problem: Problem, contact: str = "switching", *, parametric: bool = False,
                  smoothing: float | None = None) -> ca.Function:
    """Tyre force ``contact_force(x[6], road[2]) -> F_c`` [N].

    Parameters
    ----------
    contact : {"switching", "smooth", "linear"}
        ``switching`` and ``smooth`` are the user-facing laws (``CONTACT_MODES``, F_c >= 0); ``linear`` is
        the in-contact Kelvin-Voigt branch k delta + c delta_dot without switching (it can be negative), for
        mode-fixed integration between contact events and for the NMPC's contact constraint.
    """
    _check_contact(contact, FORCE_MODES)
    x, u, road, p = _symbols(problem, numbers=False)
    P = _unpack(p)
    F = _tyre_force(x, road, P, contact, smoothing)
    return _finish("contact_force", [x, road, p], ["x", "road", "p"], [F], ["F_c"], problem, parametric)


def body_acceleration(problem: Problem, contact: str = "switching", smoothing: float | None = None, *,
                      road_force: str | None = None, parametric: bool = False) -> ca.Function:
    """Acceleration of the body point mass: ``body_acceleration(x[6], u[2], road[2]) -> a_body[2]`` [m/s^2].

    The body position pb(q) = (x + L sin th, y + L cos th) is differentiated by ``casadi.jtimes``: its
    velocity is (dpb/dq) qd, its acceleration d/dt of that along the state derivative of ``ode`` (same
    ``contact``, ``smoothing`` and ``road_force``). Output order: horizontal, vertical (positive up; gravity
    not included, i.e. what an accelerometer reads minus g). ``parametric``: a fourth input ``p`` as ``ode``'s.
    """
    _check_contact(contact)
    rf = _road_force_of(problem, road_force)
    x, u, road, p = _symbols(problem, numbers=False)
    mech = mechanics(x, u, road, p, contact=contact, smoothing=smoothing, road_force=rf)
    L = _unpack(p)["L"]
    q, qd = x[:3], x[3:6]
    pb = ca.vertcat(q[0] + L * ca.sin(q[2]), q[1] + L * ca.cos(q[2]))
    vb = ca.jtimes(pb, q, qd)
    ab = ca.jtimes(vb, x, mech["xdot"])
    return _finish("body_acceleration", [x, u, road, p], ["x", "u", "road", "p"], [ab], ["a_body"], problem,
                   parametric)
