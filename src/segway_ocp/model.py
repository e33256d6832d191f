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
"""

from __future__ import annotations

import casadi as ca
import numpy as np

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
]

STATE_NAMES = ("x", "y", "theta", "xdot", "ydot", "thetadot")
STATE_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s")
INPUT_NAMES = ("tau", "tau_w")
INPUT_UNITS = ("N m", "N m")
ROAD_NAMES = ("yr", "yr_slope")
PARAM_NAMES = ("m", "mw", "Iw", "r", "L", "k", "c", "g")
CONTACT_MODES = ("switching", "smooth")  # the user-facing contact laws (ode, simulate, --contact)
FORCE_MODES = CONTACT_MODES + ("linear",)  # accepted by contact_force: plus the in-contact branch
DEFAULT_SMOOTHING = 0.02  # smoothing length as a fraction of the static deflection d0 [-]


def params(problem: Problem) -> np.ndarray:
    """The parameter vector ``p`` (order ``PARAM_NAMES``) of a problem."""
    v = problem.vehicle
    return np.array([getattr(v, n) for n in PARAM_NAMES], dtype=float)


def _softplus(z, e):
    """e log(1 + exp(z/e)) written overflow-free for |z| >> e, and w = exp(-|z|/e) (for the logistic)."""
    w = ca.exp(ca.fabs(z) * (-1 / e))  # built on the parameter values: a product with the number -1/e
    return ca.fmax(z, 0) + e * ca.log1p(w), w


def _ldl(M):
    """LDL^T factors of a symmetric positive definite SX matrix, no pivoting: (L rows, reciprocals of D).

    Written over the entries so that CasADi's simplification drops the structural zeros of M (e.g. the zero
    x-y coupling of the mass matrix) from the factor.
    """
    n = M.shape[0]
    L = [[None] * n for _ in range(n)]
    D, dinv = [None] * n, [None] * n
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d = d - L[j][k] * L[j][k] * D[k]
        D[j], dinv[j] = d, 1 / d
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k] * D[k]
            L[i][j] = s * dinv[j]
    return L, dinv


def _ldl_solve(factors, B):
    """X with M X = B from ``_ldl`` factors of M (B: SX, n x m)."""
    L, dinv = factors
    n = len(dinv)
    cols = []
    for c in range(B.shape[1]):
        y = [None] * n
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                s = s - L[i][k] * y[k]
            y[i] = s
        xs = [None] * n
        for i in reversed(range(n)):
            s = y[i] * dinv[i]
            for k in range(i + 1, n):
                s = s - L[k][i] * xs[k]
            xs[i] = s
        cols.append(ca.vertcat(*xs))
    return ca.horzcat(*cols)


def spd_solve(M, B):
    """X with M X = B for a symmetric positive definite M (SX, n x n) by LDL^T without pivoting.

    Parameters
    ----------
    M : casadi.SX
        Symmetric positive definite (n, n) matrix (e.g. the mass matrix; only its lower triangle is read).
    B : casadi.SX
        Right-hand sides (n, m).

    Returns
    -------
    casadi.SX
        X (n, m). Fewer instructions than ``casadi.solve`` (one factorisation shared by all columns, structural
        zeros of M skipped); no pivoting is needed for an SPD matrix.
    """
    return _ldl_solve(_ldl(M), B)


def _symbols(problem: Problem | None = None):
    """Symbols x, u, road and p; with a problem, p holds its numbers (constants fold as the graph is built)."""
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 2)
    road = ca.SX.sym("road", 2)
    p = ca.SX.sym("p", len(PARAM_NAMES)) if problem is None else ca.SX(ca.DM(params(problem)))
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


def _compression_gradient(x, road, P):
    """d(delta)/dq (3,) by ``casadi.jacobian`` of delta(q) = yr(q_x) - q_y + d0 (module notes)."""
    qs = ca.SX.sym("q", 3)
    # the road enters as its value and slope at the current wheel position: its first-order expansion in q_x
    # has the exact first derivative there, which is all the generalised force needs
    delta_q = road[0] + road[1] * (qs[0] - x[0]) - qs[1] + (P["m"] + P["mw"]) * P["g"] / P["k"]
    return ca.substitute(ca.jacobian(delta_q, qs), qs, x[:3]).T


def _input_force(u, P):
    """The inputs' generalised force Q_u = [tau_w / r, 0, tau - tau_w] (module notes)."""
    return ca.vertcat(u[1] * (1 / P["r"]), 0, u[0] - u[1])


def _christoffel_form(x, P):
    """M(q), the velocity terms C(q, qd) qd and dU/dq of the Lagrangian, the velocity terms from Christoffel
    symbols of M (``casadi.jacobian`` of M in q).

    For T = 1/2 qd' M(q) qd, d/dt(dT/dqd) - dT/dq = M qdd + c with c_i = sum_jk G_ijk qd_j qd_k,
    G_ijk = 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i): the same equations as ``mechanics``' form, but terms
    that cancel there only numerically (e.g. the pitch equation's xd thd terms) cancel here structurally, so
    their derivatives are not computed. M is made symmetric entry by entry (its upper triangle).
    """
    q, qd = x[:3], x[3:]
    T, U = _lagrangian(q, qd, P)
    dT = ca.gradient(T, qd)
    M = ca.jacobian(dT, qd)
    if ca.depends_on(M, qd) or not ca.simplify(ca.substitute(dT, qd, ca.DM.zeros(3))).is_zero():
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
    q, qd = x[:3], x[3:]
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
        ddelta_dq = ca.vertcat(0, ddelta_dq[1], 0)
    Q_tyre = -F_c * ddelta_dq
    tau, tau_w = u[0], u[1]
    Q = _input_force(u, P) + Q_tyre
    rhs = Q + dL_dq - C_qd
    qdd = spd_solve(M, rhs)
    delta, delta_dot, _ = _compression(x, road, P)
    E = T + U + 0.5 * P["k"] * ca.fmax(delta, 0) ** 2
    P_in = tau_w * qd[0] / P["r"] + (tau - tau_w) * qd[2]
    return {"M": M, "rhs": rhs, "qdd": qdd, "xdot": ca.vertcat(qd, qdd), "F_c": F_c, "Q_tyre": Q_tyre,
            "delta": delta, "delta_dot": delta_dot, "T": T, "U": U, "E": E, "P_in": P_in}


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
    x, u, road, p = _symbols()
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
    xu, a, F = ca.vertcat(x, u), ca.SX.sym("a", 3), ca.SX.sym("F_c")
    mech = mechanics(x, u, road, p, force=F, road_force=rf)
    P = _unpack(p)
    M, c_qd, dU_dq = _christoffel_form(x, P)
    rhs = _input_force(u, P) + mech["Q_tyre"] - c_qd - dU_dq  # M qdd = rhs, as mechanics' (module notes)
    F_c = _tyre_force(x, road, P, contact, smoothing)
    # chain rule through the scalar tyre force: r depends on (x, u) directly and through F_c(delta, delta_dot)
    resid = rhs - ca.mtimes(M, a)
    G = ca.jacobian(resid, xu) + ca.jacobian(resid, F) @ ca.jacobian(F_c, xu)
    factors = _ldl(M)
    qdd = _ldl_solve(factors, rhs)
    Jq = _ldl_solve(factors, ca.substitute(G, a, qdd))
    A = ca.vertcat(ca.horzcat(ca.SX(3, 3), ca.SX.eye(3)), Jq[:, :6])
    B = ca.vertcat(ca.SX(3, 2), Jq[:, 6:])
    outs = [ca.substitute(o, F, F_c) for o in (ca.vertcat(x[3:], qdd), A, B)]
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
    x, u, road, p = _symbols()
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
    x, u, road, p = _symbols()
    mech = mechanics(x, u, road, p)
    return _finish("energy", [x, road, p], ["x", "road", "p"], [mech["E"]], ["e"], problem, parametric)


def compression(problem: Problem, *, parametric: bool = False) -> ca.Function:
    """Tyre compression and its rate: ``compression(x[6], road[2]) -> (delta [m], delta_dot [m/s])``.

    delta = yr - y + d0 with d0 = (m + mw) g / k, delta_dot = yr' xd - yd (positive delta: in contact).
    """
    x, u, road, p = _symbols()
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
    x, u, road, p = _symbols()
    P = _unpack(p)
    F = _tyre_force(x, road, P, contact, smoothing)
    return _finish("contact_force", [x, road, p], ["x", "road", "p"], [F], ["F_c"], problem, parametric)


def body_acceleration(problem: Problem, contact: str = "switching", smoothing: float | None = None, *,
                      road_force: str | None = None) -> ca.Function:
    """Acceleration of the body point mass: ``body_acceleration(x[6], u[2], road[2]) -> a_body[2]`` [m/s^2].

    The body position pb(q) = (x + L sin th, y + L cos th) is differentiated by ``casadi.jtimes``: its
    velocity is (dpb/dq) qd, its acceleration d/dt of that along the state derivative of ``ode`` (same
    ``contact``, ``smoothing`` and ``road_force``). Output order: horizontal, vertical (positive up; gravity
    not included, i.e. what an accelerometer reads minus g).
    """
    _check_contact(contact)
    rf = _road_force_of(problem, road_force)
    x, u, road, p = _symbols()
    mech = mechanics(x, u, road, p, contact=contact, smoothing=smoothing, road_force=rf)
    L = _unpack(p)["L"]
    q, qd = x[:3], x[3:]
    pb = ca.vertcat(q[0] + L * ca.sin(q[2]), q[1] + L * ca.cos(q[2]))
    vb = ca.jtimes(pb, q, qd)
    ab = ca.jtimes(vb, x, mech["xdot"])
    return _finish("body_acceleration", [x, u, road, p], ["x", "u", "road", "p"], [ab], ["a_body"], problem,
                   False)
