"""NMPC: tau and tau_w over a previewed road, one compiled CasADi Function per run, faster than real time.

Conventions: SPEC section 1 (state ``x = [x, y, theta, xdot, ydot, thetadot]``, input ``u = [tau, tau_w]``,
SI units inside, km/h on the command line).

The optimal control problem
---------------------------
Multiple shooting over ``N`` intervals of ``dt`` (``problem.nmpc``: 40 x 0.02 s). The stage map is
``simulate.rk4`` on ``model.ode(problem, "smooth")``, ``n_sub`` RK4 steps per interval (default 4 x 5 ms), the
road held at each step's midpoint: the predictor uses the plant's model (with the smooth contact law) and stepper::

    min  sum_{k<N} l_k(x_k, u_{k-1}, u_k) + (x_N - r_N)' P (x_N - r_N) + pen(x_N)
    s.t. x_0 = x(t),  x_{k+1} = F(x_k, u_k, road_k),  |tau_k| <= tau_max,  |tau_w,k| <= tau_w_max
    l_k = (x_k - r_k)' Q (x_k - r_k) + u_k' R u_k + (u_k - u_{k-1})' R_rate (u_k - u_{k-1}) + pen(x_k)
    pen(x) = w_s relu(|theta| - theta_soft)^2 + w_c relu(-F_lin(x) / W)^2

``r_k = [s_ref + v t_k, 0, 0, v, 0, 0]`` (upright, moving at the requested speed; the position weight is the
light ``q[0]``), ``u_{-1}`` the previously applied input, ``W = (m + mw) g`` the static wheel load and
``F_lin = k (yr - y + d0) + c (yr' xdot - ydot)`` the switching law's tyre force while in contact (its sign decides
lift-off). The two soft bounds are slack-penalised with a quadratic slack cost w s^2, s >= 0; the slacks are
eliminated analytically (min over s >= g(x) of w s^2 is w relu(g)^2), so the problem has no extra variables.
``w_s`` is the problem's ``slack_weight``; the lift-off weight ``w_c`` is separate and 0 by default
(``build_nmpc(contact_weight=...)``, see ``_default_contact_weight``): lift-off is bought with pitch.
``P`` is the DARE solution of the DLQR of the stepper linearised by ``casadi.jacobian`` at the moving upright
equilibrium (same Q, R), so that near equilibrium with inactive bounds and ``R_rate = 0`` the first move is the
DLQR's ``-K x0``. The same K is the fallback controller.

Road preview
------------
Heights and slopes are sampled along the reference path ``s(t) = x(t_0) + v (t - t_0)`` at the half-step grid
of the horizon and enter the OCP as a parameter (``NMPC.preview``). Why not the road's CasADi form at the
predicted positions: the stored road is a piecewise-linear table, so its slope is piecewise constant and its
derivative with respect to position is zero almost everywhere and undefined at the knots - it would make the
Jacobians jump while adding nothing; as a parameter it costs one ``numpy.interp`` of a few hundred points per
sample (~20 us) and keeps the OCP smooth. The price is that the wheel's deviation from the reference path
(the speed-tracking error integrated over 0.8 s, centimetres) shifts the preview slightly.

Solvers (``mode``)
------------------
- ``rti``: one Gauss-Newton SQP step per sample (real-time iteration), warm-started from the shifted plan; the
  first sample is solved by ``converged``. The Gauss-Newton QP is solved inside the same Function by a
  projected Newton method on the input boxes (Bertsekas 1982): each iteration is an exact Riccati recursion on
  the free inputs (masked), a projected line search over a few step lengths, all as ``mapaccum`` over small SX
  stage functions. With no bound active the first iteration is the exact QP solution.
- ``converged``: the same Gauss-Newton SQP iterated until the step is below ``tol`` (at most ``max_iter``
  iterations, evaluated lazily through ``Function.conditional``); an iteration cap without convergence is a
  failed solve. Its fixed point is a KKT point of the NLP (the Hessian approximation changes the path only).
- ``ipopt``: the same OCP given to IPOPT (exact Hessian), the reference.

CasADi's own QP interfaces were measured first on this QP (N = 40, casadi 3.8.2, this 2-core machine):
``hpipm`` and ``fatrop`` crash inside an MX graph unless every output is consumed and hpipm then needs ~5 ms
(every variable gets a +-1e8 box); ``osqp``, ``qrqp``, ``proxqp`` take 4-20 ms on the sparse QP; ``daqp`` on the
condensed QP has a 0.17 ms floor. The hand-written Riccati solve takes a few tens of microseconds.

The closed loop
---------------
``run_nmpc`` holds the NMPC input over each sample (zero-order hold) on the switching-contact plant integrated
at 1 ms (``simulate.plant_step``). A failed solve (status != 0), a garbage output (non-finite, outside the
bounds) or an overrun of the deadline (default: dt) is replaced for that sample by the shifted previous plan,
then (after ``N // 2`` consecutive failures, or with no plan) by the DLQR; each is counted and the run goes on.
"""

from __future__ import annotations

import collections
import hashlib
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import casadi as ca
import numpy as np
import scipy.linalg as sla

from .model import contact_force, ode, params
from .problem import Problem
from .results import SimResult
from .road import Road
from .simulate import compiled_function, plant_step, rk4, run_message

__all__ = ["MODES", "NMPC", "build_nmpc", "stage_functions", "dlqr", "run_nmpc", "quality_metrics", "main",
           "DEFAULT_N_SUB"]

MODES = ("rti", "converged", "ipopt")
DEFAULT_N_SUB = 4  # RK4 steps per shooting interval (4 x 5 ms at dt = 0.02 s)
_NX, _NU, _NA = 6, 2, 8  # states, inputs, augmented states [x, u_prev]
_ALPHAS = (1.0, 0.5, 0.25, 0.1, 0.0)  # projected line-search step lengths (0 keeps the iterate)
_FALLBACK_NONE, _FALLBACK_PLAN, _FALLBACK_LQR = 0, 1, 2


# ---------------------------------------------------------------------------------------------------------------
# model pieces

def stage_functions(problem: Problem, dt: float, n_sub: int = DEFAULT_N_SUB, *, smoothing: float | None = None):
    """The shooting map and its exact Jacobians.

    Returns
    -------
    F : casadi.Function
        ``F(x[6], u[2], road[2 x n_sub]) -> xn[6]``: ``n_sub`` steps of ``simulate.rk4`` on the smooth-contact
        ``model.ode``, column i of ``road`` ([yr, yr'] at the midpoint of step i) held over step i.
    Fj : casadi.Function
        ``Fj(x, u, road) -> (xn, A[6x6], B[6x2])`` with A = dxn/dx, B = dxn/du by ``casadi.jacobian``.
    """
    step = rk4(ode(problem, "smooth", smoothing=smoothing), dt / n_sub, 1)
    x = ca.SX.sym("x", _NX)
    u = ca.SX.sym("u", _NU)
    rd = ca.SX.sym("road", 2, n_sub)
    xn = x
    for i in range(n_sub):
        xn = step(xn, u, rd[:, i])
    F = ca.Function("shoot", [x, u, rd], [xn], ["x", "u", "road"], ["xn"])
    Fj = ca.Function("shoot_jac", [x, u, rd], [xn, ca.jacobian(xn, x), ca.jacobian(xn, u)],
                     ["x", "u", "road"], ["xn", "A", "B"], {"cse": True})
    return F, Fj


def dlqr(problem: Problem, speed: float = 0.0, *, dt: float | None = None, n_sub: int = DEFAULT_N_SUB,
         Q=None, R=None, smoothing: float | None = None):
    """DLQR of the shooting map linearised at the moving upright equilibrium (flat road, u = 0).

    The vertical subsystem (y, ydot) is decoupled from the rest at upright and unweighted; the Riccati equation
    is solved on the coupled subsystem (x, theta, xdot, thetadot) when the decoupling holds (it always does for
    this model), so a vehicle without tyre damping is handled too.

    Returns
    -------
    dict with ``K`` (2x6, u = -K (x - x_ref)), ``P`` (6x6 cost-to-go), ``Ad``, ``Bd``, ``Q``, ``R``.
    """
    dt = problem.nmpc.dt if dt is None else dt
    Q = np.diag(problem.nmpc.q) if Q is None else np.asarray(Q, float)
    R = np.diag(problem.nmpc.r) if R is None else np.asarray(R, float)
    _, Fj = stage_functions(problem, dt, n_sub, smoothing=smoothing)
    xe = np.array([0.0, 0.0, 0.0, speed, 0.0, 0.0])
    _, A, B = Fj(xe, np.zeros(2), np.zeros((2, n_sub)))
    A, B = np.array(A), np.array(B)
    c, v = [0, 2, 3, 5], [1, 4]
    decoupled = (np.abs(A[np.ix_(c, v)]).max() < 1e-12 and np.abs(A[np.ix_(v, c)]).max() < 1e-12
                 and np.abs(B[v]).max() < 1e-12 and np.abs(Q[np.ix_(c, v)]).max() == 0
                 and np.abs(Q[np.ix_(v, v)]).max() == 0)
    idx = c if decoupled else list(range(6))
    Ps = sla.solve_discrete_are(A[np.ix_(idx, idx)], B[idx], Q[np.ix_(idx, idx)], R)
    P = np.zeros((6, 6))
    P[np.ix_(idx, idx)] = Ps
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    K[:, [i for i in range(6) if i not in idx]] = 0.0
    return {"K": K, "P": 0.5 * (P + P.T), "Ad": A, "Bd": B, "Q": Q, "R": R}


# ---------------------------------------------------------------------------------------------------------------
# the compiled controller

@dataclass(frozen=True, eq=False)
class NMPC:
    """A built NMPC: the compiled solve Function and what the closed loop needs around it.

    Attributes
    ----------
    solve : casadi.Function
        ``solve(x0[6], ref[2], preview[2 x M], plan[nw], u_prev[2]) -> (u0[2], plan_out[nw], status, info[4])``:
        ``ref = [s_ref, v]`` (reference position [m] and speed [m/s] now), ``preview`` from ``preview()``,
        ``plan`` the warm start aligned to now (``shift`` of the previous plan). ``status`` 0 ok, 1 not
        converged within the iteration cap (``converged`` mode), 2 garbage (non-finite, outside the bounds).
        ``info = [objective at the linearisation point, max |QP step u| / limit, projected-gradient norm of the
        last QP, SQP iterations]``.
    shift : casadi.Function
        ``shift(plan, ref, preview) -> plan``: drops the first interval and appends one DLQR step.
    initial : casadi.Function
        ``initial(x0, ref, preview) -> plan``: a DLQR rollout from x0 (the guess of the first sample).
    first : casadi.Function or None
        The solver used for the first sample (``converged`` for ``rti``; None: ``solve`` itself).
    K, P : DLQR gain (2x6) and terminal cost (6x6).
    """

    problem: Problem
    mode: str
    horizon: int
    dt: float
    n_sub: int
    solve: ca.Function
    shift: ca.Function
    initial: ca.Function
    first: ca.Function | None
    K: np.ndarray
    P: np.ndarray
    limits: np.ndarray
    compiled: bool
    build_s: float
    options: dict = field(default_factory=dict)

    @property
    def n_plan(self) -> int:
        """Length of the plan vector: states 6 x (N + 1) then inputs 2 x N, column-major."""
        return _NX * (self.horizon + 1) + _NU * self.horizon

    @property
    def n_preview(self) -> int:
        """Preview samples per row: the half-step grid of the horizon, 2 n_sub N + 1."""
        return 2 * self.n_sub * self.horizon + 1

    def preview_times(self) -> np.ndarray:
        """Times of the preview samples relative to now [s]."""
        return np.arange(self.n_preview) * (self.dt / self.n_sub / 2)

    def preview(self, road: Road, x_pos: float, speed: float) -> np.ndarray:
        """Road heights and slopes (2, 2 n_sub N + 1) along the reference path s = x_pos + speed t."""
        s = x_pos + speed * self.preview_times()
        return np.vstack([road.height(s), road.slope(s)])

    def states(self, plan) -> np.ndarray:
        """Planned states (6, N + 1)."""
        plan = np.asarray(plan, dtype=float).ravel()
        return plan[:_NX * (self.horizon + 1)].reshape(self.horizon + 1, _NX).T

    def inputs(self, plan) -> np.ndarray:
        """Planned inputs (2, N)."""
        plan = np.asarray(plan, dtype=float).ravel()
        return plan[_NX * (self.horizon + 1):].reshape(self.horizon, _NU).T

    def lqr(self, x: np.ndarray, ref) -> np.ndarray:
        """The DLQR fallback u = clip(-K (x - x_ref)) with x_ref = [s_ref, 0, 0, v, 0, 0]."""
        xr = np.array([ref[0], 0.0, 0.0, ref[1], 0.0, 0.0])
        return np.clip(-self.K @ (np.asarray(x, float) - xr), -self.limits, self.limits)

    def first_move(self, x0, *, road: Road | None = None, speed: float = 0.0, u_prev=(0.0, 0.0),
                   converged: bool = True) -> dict:
        """Solve once from x0 at t = 0 (reference position 0); returns u0, plan, status, info (numpy)."""
        x0 = np.asarray(x0, dtype=float)
        ref = np.array([0.0, speed])
        pv = self.preview(road, x0[0], speed) if road is not None else np.zeros((2, self.n_preview))
        guess = np.asarray(self.initial(x0, ref, pv)).ravel()
        fn = self.first if (converged and self.first is not None) else self.solve
        u0, plan, status, info = fn(x0, ref, pv, guess, np.asarray(u_prev, float))
        return {"u0": np.asarray(u0).ravel(), "plan": np.asarray(plan).ravel(), "status": int(status),
                "info": np.asarray(info).ravel()}


def _digest(*parts) -> str:
    h = hashlib.sha1()
    for part in parts:
        h.update(part.tobytes() if isinstance(part, np.ndarray) else repr(part).encode())
    return h.hexdigest()


_BUILT: collections.OrderedDict = collections.OrderedDict()
_BUILT_CACHE_SIZE = 8


def build_nmpc(problem: Problem, speed: float = 0.0, *, mode: str = "rti", horizon: int | None = None,
               dt: float | None = None, n_sub: int = DEFAULT_N_SUB, qp_iter: int | None = None,
               max_iter: int = 10, tol: float = 1e-6, jit: bool = True, ipopt_options: dict | None = None,
               contact_weight: float | None = None, smoothing: float | None = None) -> NMPC:
    """Build (and JIT-compile) the NMPC of ``problem``.

    Parameters
    ----------
    problem : Problem
        Weights, soft bounds, N and dt from ``problem.nmpc``; limits from ``problem.limits``.
    speed : float
        Speed [m/s] of the equilibrium the DLQR terminal cost is designed at (this model's linearisation does
        not depend on it; the reference speed itself is an input of ``solve``).
    mode : {"rti", "converged", "ipopt"}
    horizon, dt : int, float, optional
        Override ``problem.nmpc.horizon`` and ``.dt`` [s].
    n_sub : int
        RK4 steps per shooting interval.
    qp_iter : int, optional
        Projected-Newton iterations per QP (default 3 for ``rti``, 6 for ``converged``).
    max_iter : int
        SQP iteration cap of ``converged`` (and of the first sample of ``rti``); 0 makes every solve fail.
    tol : float
        Convergence tolerance of ``converged`` on the step: max |du| / limit and max |dx| [SI].
    jit : bool
        JIT-compile the solve Function with gcc (``simulate.jit_options``).
    ipopt_options : dict, optional
        Extra IPOPT options for ``mode="ipopt"``.
    contact_weight : float, optional
        Weight of the lift-off slack (default 0: off; see ``_default_contact_weight``).
    smoothing : float, optional
        Smoothing length of the predictor's smooth contact law, a fraction of the static deflection
        (``model.ode``; default 0.05).

    Returns
    -------
    NMPC
    """
    if mode not in MODES:
        raise ValueError(f"mode = {mode!r} is not allowed; expected one of {', '.join(MODES)}")
    N = int(problem.nmpc.horizon if horizon is None else horizon)
    dt = float(problem.nmpc.dt if dt is None else dt)
    if N < 2:
        raise ValueError(f"horizon = {N} is not allowed; expected an integer >= 2")
    if not (math.isfinite(dt) and 0 < dt <= 0.2):
        raise ValueError(f"dt = {dt!r} is not allowed; expected a sample time in (0, 0.2] s")
    if not (isinstance(n_sub, int) and n_sub >= 1):
        raise ValueError(f"n_sub = {n_sub!r} is not allowed; expected an integer >= 1")
    if qp_iter is None:
        qp_iter = 3 if mode == "rti" else 6
    if not (isinstance(max_iter, int) and max_iter >= 0):
        raise ValueError(f"max_iter = {max_iter!r} is not allowed; expected an integer >= 0")
    lq = dlqr(problem, speed, dt=dt, n_sub=n_sub, smoothing=smoothing)
    wc = _default_contact_weight(problem) if contact_weight is None else float(contact_weight)
    key = _digest(params(problem), problem.limits, problem.nmpc, mode, N, dt, n_sub, qp_iter, max_iter, tol, jit,
                  repr(sorted((ipopt_options or {}).items())), lq["P"], lq["K"], wc, smoothing)
    if key in _BUILT:
        _BUILT.move_to_end(key)
        return _BUILT[key]
    t0 = time.perf_counter()
    ocp = _OCP(problem, N, dt, n_sub, lq, wc, smoothing)
    compiled = False
    if mode == "ipopt":
        solve = ocp.ipopt_function(ipopt_options or {})
        first = None
    else:
        solve_mx = ocp.sqp_function("nmpc_" + mode, qp_iter, max_iter if mode == "converged" else None, tol)
        solve, compiled = _compile(solve_mx, jit)
        first = None
        if mode == "rti":
            first_mx = ocp.sqp_function("nmpc_first", max(qp_iter, 6), max_iter, tol)
            first, _ = _compile(first_mx, jit)
    shift, _ = _compile(ocp.shift_function(), jit)
    initial, _ = _compile(ocp.initial_function(), jit)
    lim = np.array([problem.limits.tau_max, problem.limits.tau_w_max])
    nm = NMPC(problem=problem, mode=mode, horizon=N, dt=dt, n_sub=n_sub, solve=solve, shift=shift,
              initial=initial, first=first, K=lq["K"], P=lq["P"], limits=lim, compiled=compiled,
              build_s=time.perf_counter() - t0,
              options={"qp_iter": qp_iter, "max_iter": max_iter, "tol": tol, "jit": jit, "design_speed": speed,
                       "contact_weight": wc, "smoothing": smoothing})
    _BUILT[key] = nm
    while len(_BUILT) > _BUILT_CACHE_SIZE:
        _BUILT.popitem(last=False)
    return nm


def _default_contact_weight(problem: Problem) -> float:
    """Weight of the lift-off slack (in units of the static load W): 0, the soft bound is off by default.

    Lift-off is barely controllable: at upright the wheel's vertical motion does not feel the inputs, so the
    only lever is pitching the body to press the wheel down, and every unit of weight buys contact with pitch.
    Measured on ``transporter`` (RTI, 10-20 s runs from 5 deg): class C at 30 km/h, 2 x 10 ms RK4 steps per
    interval: weight 0 -> 29 % flight, 0.43 deg RMS pitch; 1 -> 26 %, 0.8 deg; 1000 -> 10 %, 4.6 deg; the
    problem's slack weight 1e5 -> falls at 12.6 s. Class F at 20 km/h, 4 x 5 ms: weight 0 -> upright, 0.72 deg
    (the 20 ms DLQR: 0.70 deg); weight 1 -> 60 garbage solves (the relu penalty switching in and out of the
    Gauss-Newton model while the tyre flies most of the time) and a fall at 7.8 s. Set ``contact_weight`` > 0
    to trade pitch for contact on smooth roads.
    """
    return 0.0


def _compile(fn: ca.Function, jit: bool):
    """Recreate an MX Function JIT-compiled (``simulate.compiled_function``), or for CasADi's VM."""
    ins = fn.mx_in()
    return compiled_function(fn.name(), ins, fn.call(ins), fn.name_in(), fn.name_out(), jit)


class _OCP:
    """Symbolic pieces of the OCP; builds the MX graphs of the solvers (construction only, no state kept)."""

    def __init__(self, problem: Problem, N: int, dt: float, n_sub: int, lq: dict, contact_weight: float,
                 smoothing: float | None):
        self.problem, self.N, self.dt, self.n_sub = problem, N, dt, n_sub
        s = problem.nmpc
        v = problem.vehicle
        self.Q = np.diag(s.q)
        self.R = np.diag(s.r)
        self.Rr = np.diag(s.r_rate)
        self.P = lq["P"]
        self.K = lq["K"]
        self.ws = float(s.slack_weight)
        self.wc = float(contact_weight)
        self.th_soft = math.radians(s.theta_soft_deg)
        self.W = (v.m + v.mw) * v.g
        self.lim = np.array([problem.limits.tau_max, problem.limits.tau_w_max])
        self.F, self.Fj = stage_functions(problem, dt, n_sub, smoothing=smoothing)
        self.t_nodes = dt * np.arange(N + 1)
        self._stage_pieces()

    # -- per-stage SX functions ---------------------------------------------------------------------------------

    def _penalty(self, x, rdn):
        """Soft-bound penalty at x, its gradient, its Gauss-Newton Hessian (6x6) and the contact force."""
        v = self.problem.vehicle
        d0 = v.static_deflection
        th = x[2]
        rho_t = ca.fmax(ca.fabs(th) - self.th_soft, 0)
        F_lin = v.k * (rdn[0] - x[1] + d0) + v.c * (rdn[1] * x[3] - x[4])
        a = ca.vertcat(0, -v.k, 0, v.c * rdn[1], -v.c, 0) / self.W  # d(F_lin / W)/dx
        rho_c = ca.fmax(-F_lin / self.W, 0)
        pen = self.ws * rho_t**2 + self.wc * rho_c**2
        e_t = ca.DM([0, 0, 1, 0, 0, 0])
        grad = 2 * (self.ws * rho_t * ca.sign(th) * e_t - self.wc * rho_c * a)
        act_t = ca.if_else(rho_t > 0, 1, 0)
        act_c = ca.if_else(rho_c > 0, 1, 0)
        hess = 2 * (self.ws * act_t * ca.mtimes(e_t, e_t.T) + self.wc * act_c * ca.mtimes(a, a.T))
        return pen, grad, hess

    def _stage_pieces(self):
        ns = self.n_sub
        Q, R, Rr, P = self.Q, self.R, self.Rr, self.P
        x = ca.SX.sym("x", _NX)
        up = ca.SX.sym("up", _NU)
        u = ca.SX.sym("u", _NU)
        rdm = ca.SX.sym("rdm", 2, ns)
        rdn = ca.SX.sym("rdn", 2)
        xr = ca.SX.sym("xr", _NX)
        # linearisation of stage k: dynamics, GN Hessian of the x-part, gradient, stage cost
        xn, A, B = self.Fj(x, u, rdm)
        pen, pg, ph = self._penalty(x, rdn)
        ex = x - xr
        du = u - up
        ell = ca.bilin(Q, ex, ex) + ca.bilin(R, u, u) + ca.bilin(Rr, du, du) + pen
        Hx = 2 * Q + ph
        g = ca.vertcat(2 * ca.mtimes(Q, ex) + pg, -2 * ca.mtimes(Rr, du), 2 * ca.mtimes(R, u) + 2 * ca.mtimes(Rr, du))
        self.lin = ca.Function("lin_stage", [x, up, u, rdm, rdn, xr], [xn, A, B, Hx, g, ell])
        penN, pgN, phN = self._penalty(x, rdn)
        ellN = ca.bilin(P, ex, ex) + penN
        self.term = ca.Function("lin_term", [x, rdn, xr], [2 * P + phN, 2 * ca.mtimes(P, ex) + pgN, ellN])
        # the QP's stage Hessian blocks in z = (x(6), up(2), u(2))
        A6 = ca.SX.sym("A", _NX, _NX)
        B6 = ca.SX.sym("B", _NX, _NU)
        H6 = ca.SX.sym("H", _NX, _NX)
        self._Huu = 2 * (R + Rr)
        # rollout step of the QP iterate: dx~_{k+1} = [A dx + B du + d; du]
        dxa = ca.SX.sym("dxa", _NA)
        d = ca.SX.sym("d", _NX)
        duk = ca.SX.sym("du", _NU)
        nxt = ca.vertcat(ca.mtimes(A6, dxa[:_NX]) + ca.mtimes(B6, duk) + d, duk)
        self.roll = ca.Function("roll", [dxa, A6, B6, d, duk], [nxt])
        # gradient of the QP objective at the iterate, and its value (stage part)
        gk = ca.SX.sym("g", _NX + 2 * _NU)
        dz = ca.vertcat(dxa, duk)
        Hz = self._stage_hessian(H6)
        qt = gk + ca.mtimes(Hz, dz)
        self.grad = ca.Function("qp_grad", [dxa, duk, H6, gk], [qt, ca.dot(gk, dz) + 0.5 * ca.bilin(Hz, dz, dz)])
        gN = ca.SX.sym("gN", _NX)
        HN = ca.SX.sym("HN", _NX, _NX)
        dxN = ca.SX.sym("dxN", _NX)
        self.gradN = ca.Function("qp_gradN", [dxN, HN, gN],
                                 [gN + ca.mtimes(HN, dxN), ca.dot(gN, dxN) + 0.5 * ca.bilin(HN, dxN, dxN)])
        # adjoint step (backward): lambda_k from lambda_{k+1}; reduced gradient g^_k w.r.t. u_k
        lam = ca.SX.sym("lam", _NA)
        qtk = ca.SX.sym("qt", _NX + 2 * _NU)
        lam_new = ca.vertcat(qtk[:_NX] + ca.mtimes(A6.T, lam[:_NX]), qtk[_NX:_NA])
        ghat = qtk[_NA:] + ca.mtimes(B6.T, lam[:_NX]) + lam[_NX:]
        self.adj = ca.Function("adjoint", [lam, A6, B6, qtk], [lam_new, ghat])
        # masked Riccati step (backward) for the Newton step on the free inputs
        Pv = ca.SX.sym("P", _NA * _NA)
        pv = ca.SX.sym("p", _NA)
        m = ca.SX.sym("m", _NU)
        Pm = ca.reshape(Pv, _NA, _NA)
        Aa = ca.diagcat(A6, ca.SX(_NU, _NU))
        Ba = ca.vertcat(B6, ca.SX.eye(_NU))
        Hxx = ca.diagcat(H6, 2 * Rr)
        Hxu = ca.vertcat(ca.SX(_NX, _NU), -2 * Rr)
        PA = ca.mtimes(Pm, Aa)
        PB = ca.mtimes(Pm, Ba)
        Ruu = self._Huu + ca.mtimes(Ba.T, PB)
        Rux = Hxu.T + ca.mtimes(Ba.T, PA)
        Rxx = Hxx + ca.mtimes(Aa.T, PA)
        ru = qtk[_NA:] + ca.mtimes(Ba.T, pv)
        rx = qtk[:_NA] + ca.mtimes(Aa.T, pv)
        D = ca.diag(m)
        Ruu_m = ca.mtimes(ca.mtimes(D, Ruu), D) + ca.diag(1 - m)
        Rux_m = ca.mtimes(D, Rux)
        ru_m = ca.mtimes(D, ru)
        det = Ruu_m[0, 0] * Ruu_m[1, 1] - Ruu_m[0, 1] * Ruu_m[1, 0]
        inv = ca.vertcat(ca.horzcat(Ruu_m[1, 1], -Ruu_m[0, 1]), ca.horzcat(-Ruu_m[1, 0], Ruu_m[0, 0])) / det
        Kk = -ca.mtimes(inv, Rux_m)
        kff = -ca.mtimes(inv, ru_m)
        Pn = Rxx + ca.mtimes(Rux_m.T, Kk)
        Pn = 0.5 * (Pn + Pn.T)
        pn = rx + ca.mtimes(Rux_m.T, kff)
        self.ric = ca.Function("riccati", [ca.vertcat(Pv, pv), A6, B6, H6, qtk, m],
                               [ca.vertcat(ca.vec(Pn), pn), ca.vec(Kk), kff])
        # forward step of the Newton direction
        Kv = ca.SX.sym("K", _NU * _NA)
        kf = ca.SX.sym("kff", _NU)
        Du = ca.mtimes(ca.reshape(Kv, _NU, _NA), dxa) + kf
        self.fwd = ca.Function("newton_fwd", [dxa, A6, B6, Kv, kf],
                               [ca.vertcat(ca.mtimes(A6, dxa[:_NX]) + ca.mtimes(B6, Du), Du), Du])

    def _stage_hessian(self, H6):
        """The 10x10 Hessian of stage k in z = (x, u_prev, u) from its x-block."""
        Rr = self.Rr
        Hz = ca.SX(10, 10)
        Hz[:_NX, :_NX] = H6
        Hz[_NX:_NA, _NX:_NA] = 2 * Rr
        Hz[_NX:_NA, _NA:] = -2 * Rr
        Hz[_NA:, _NX:_NA] = -2 * Rr
        Hz[_NA:, _NA:] = self._Huu
        return Hz

    # -- MX graphs ------------------------------------------------------------------------------------------------

    def _unpack(self, plan):
        N = self.N
        X = ca.reshape(plan[:_NX * (N + 1)], _NX, N + 1)
        U = ca.reshape(plan[_NX * (N + 1):], _NU, N)
        return X, U

    def _pack(self, X, U):
        return ca.vertcat(ca.vec(X), ca.vec(U))

    def _preview_parts(self, preview):
        """Midpoint roads (2, n_sub N) for the stages and node roads (2, N + 1)."""
        ns = self.n_sub
        mids = preview[:, 1::2]
        nodes = preview[:, 0::2 * ns]
        return mids, nodes

    def _refs(self, ref):
        N = self.N
        t = ca.DM(self.t_nodes).T
        z = ca.DM.zeros(1, N + 1)
        return ca.vertcat(ref[0] + ref[1] * t, z, z, ref[1] * ca.DM.ones(1, N + 1), z, z)

    @staticmethod
    def _rev(M, blk):
        """Reverse the order of the column blocks (width ``blk``) of M."""
        n = M.shape[1] // blk
        idx = [b * blk + j for b in reversed(range(n)) for j in range(blk)]
        return M[:, idx]

    def _qp_rollout(self, A, B, Dd, dx0, DU):
        N = self.N
        roll = self.roll.mapaccum("rollout", N)
        Xa = roll(dx0, A, B, Dd, DU)
        return ca.horzcat(dx0, Xa)  # (8, N + 1)

    def _qp_value_and_grad(self, lin, Xa, DU):
        N = self.N
        H, G, HN, gN = lin["H"], lin["G"], lin["HN"], lin["gN"]
        qt, val = self.grad.map(N)(Xa[:, :N], DU, H, G)
        qN, valN = self.gradN(Xa[:_NX, N], HN, gN)
        return qt, qN, ca.sum2(val) + valN

    def _qp_solve(self, lin, dx0, lo, hi, n_iter):
        """Projected Newton on the Gauss-Newton QP in du (states eliminated by the linear dynamics)."""
        N = self.N
        A, B, Dd, H = lin["A"], lin["B"], lin["D"], lin["H"]
        adj = self.adj.mapaccum("adjoint", N)
        ric = self.ric.mapaccum("riccati", N)
        fwd = self.fwd.mapaccum("newton_fwd", N)
        Ar, Br, Hr = self._rev(A, _NX), self._rev(B, _NU), self._rev(H, _NX)
        lim_eps = 1e-9 * ca.DM(self.lim)
        qp_cost = self._qp_cost_function(lin)
        DU = ca.MX.zeros(_NU, N)
        for _ in range(n_iter):
            Xa = self._qp_rollout(A, B, Dd, dx0, DU)
            qt, qN, _ = self._qp_value_and_grad(lin, Xa, DU)
            lamN = ca.vertcat(qN, ca.MX.zeros(_NU))
            _, GH = adj(lamN, Ar, Br, self._rev(qt, 1))
            GH = self._rev(GH, 1)
            at_lo = DU <= lo + ca.repmat(lim_eps, 1, N)
            at_hi = DU >= hi - ca.repmat(lim_eps, 1, N)
            active = ca.logic_or(ca.logic_and(at_lo, GH > 0), ca.logic_and(at_hi, GH < 0))
            free = 1 - active
            PN = ca.vertcat(ca.vec(ca.diagcat(lin["HN"], ca.MX(_NU, _NU))), qN, ca.MX.zeros(_NU))
            _, Kr, kr = ric(PN, Ar, Br, Hr, self._rev(qt, 1), self._rev(free, 1))
            Ks, ks = self._rev(Kr, 1), self._rev(kr, 1)
            _, Dn = fwd(ca.MX.zeros(_NA), A, B, Ks, ks)
            Dn = Dn * free
            cands = [ca.fmin(ca.fmax(DU + float(a) * Dn, lo), hi) for a in _ALPHAS]
            J = qp_cost(ca.horzcat(*cands))
            best, Jb = cands[-1], J[-1]
            for c in range(len(_ALPHAS) - 2, -1, -1):
                better = J[c] < Jb - 1e-12 * ca.fabs(Jb)
                best = ca.if_else(better, cands[c], best)
                Jb = ca.if_else(better, J[c], Jb)
            DU = best
        # final state of the QP and its projected gradient (convergence measure)
        Xa = self._qp_rollout(A, B, Dd, dx0, DU)
        qt, qN, _ = self._qp_value_and_grad(lin, Xa, DU)
        _, GH = adj(ca.vertcat(qN, ca.MX.zeros(_NU)), Ar, Br, self._rev(qt, 1))
        GH = self._rev(GH, 1)
        pg = ca.mmax(ca.fabs(DU - ca.fmin(ca.fmax(DU - GH, lo), hi)))
        return DU, Xa, pg

    def _qp_cost_function(self, lin):
        """QP objective of a batch of input steps (2, N n_c) -> (1, n_c), mapped over the candidates."""
        N = self.N
        DU = ca.MX.sym("DU", _NU, N)
        syms = {k: ca.MX.sym(k, lin[k].shape) for k in ("A", "B", "D", "H", "G", "HN", "gN")}
        dx0 = ca.MX.sym("dx0", _NA)
        Xa = self._qp_rollout(syms["A"], syms["B"], syms["D"], dx0, DU)
        _, _, val = self._qp_value_and_grad(syms, Xa, DU)
        names = ("A", "B", "D", "H", "G", "HN", "gN")
        f = ca.Function("qp_cost", [DU, dx0] + [syms[k] for k in names], [val])
        fm = f.map("qp_cost_batch", "serial", len(_ALPHAS), list(range(1, 2 + len(names))), [])
        dx0_val = lin["dx0"]
        return lambda DUs: fm(DUs, dx0_val, *[lin[k] for k in names])

    def _linearise(self, x0, ref, preview, plan, u_prev):
        N = self.N
        X, U = self._unpack(plan)
        mids, nodes = self._preview_parts(preview)
        XR = self._refs(ref)
        UP = ca.horzcat(u_prev, U[:, :N - 1])
        Xn, A, B, H, G, ell = self.lin.map(N)(X[:, :N], UP, U, mids, nodes[:, :N], XR[:, :N])
        HN, gN, ellN = self.term(X[:, N], nodes[:, N], XR[:, N])
        lin = {"A": A, "B": B, "D": Xn - X[:, 1:], "H": H, "G": G, "HN": HN, "gN": gN,
               "dx0": ca.vertcat(x0 - X[:, 0], ca.MX.zeros(_NU))}
        return lin, X, U, ca.sum2(ell) + ellN

    def _sqp_step(self, n_iter):
        """One Gauss-Newton SQP iteration as a Function (x0, ref, preview, plan, u_prev) -> (plan, info)."""
        N = self.N
        x0, ref, preview, plan, u_prev = self._symbols()
        lin, X, U, obj = self._linearise(x0, ref, preview, plan, u_prev)
        lim = ca.repmat(ca.DM(self.lim), 1, N)
        lo, hi = -lim - U, lim - U
        DU, Xa, pg = self._qp_solve(lin, lin["dx0"], lo, hi, n_iter)
        Xn = X + Xa[:_NX, :]
        Un = ca.fmin(ca.fmax(U + DU, -lim), lim)
        du_inf = ca.mmax(ca.fabs(DU) / lim)
        dx_inf = ca.mmax(ca.fabs(Xa[:_NX, 1:]))
        info = ca.vertcat(obj, du_inf, pg, dx_inf)
        return ca.Function("sqp_step", [x0, ref, preview, plan, u_prev], [self._pack(Xn, Un), info],
                           ["x0", "ref", "preview", "plan", "u_prev"], ["plan_out", "info"])

    def _symbols(self):
        N = self.N
        return (ca.MX.sym("x0", _NX), ca.MX.sym("ref", 2), ca.MX.sym("preview", 2, 2 * self.n_sub * N + 1),
                ca.MX.sym("plan", _NX * (N + 1) + _NU * N), ca.MX.sym("u_prev", _NU))

    def _status(self, plan, u0, converged):
        N = self.N
        _, U = self._unpack(plan)
        lim = ca.repmat(ca.DM(self.lim), 1, N)
        tot = ca.sum1(ca.fabs(plan))
        finite = tot < 1e30
        inside = ca.mmax(ca.fabs(U) - lim) <= 1e-9 * float(self.lim.max())
        ok = ca.logic_and(finite, inside)
        return ca.if_else(ok, ca.if_else(converged, 0, 1), 2)

    def sqp_function(self, name, n_qp, max_iter, tol):
        """The solve Function: one SQP step (``max_iter`` None, RTI) or iterated to ``tol`` (lazy, capped)."""
        x0, ref, preview, plan, u_prev = self._symbols()
        step = self._sqp_step(n_qp)
        if max_iter is None:
            w, info = step(x0, ref, preview, plan, u_prev)
            converged = ca.MX(1)
            iters = ca.MX(1)
        else:
            # lazily iterated: once converged, the remaining iterations pass the plan through
            passthru = ca.Function("sqp_pass", [x0, ref, preview, plan, u_prev],
                                   [plan, ca.MX.zeros(4)], ["x0", "ref", "preview", "plan", "u_prev"],
                                   ["plan_out", "info"])
            lazy = ca.Function.conditional("sqp_lazy", [step], passthru)
            w, info, done, iters = plan, ca.MX.zeros(4), ca.MX(0), ca.MX(0)
            for _ in range(max_iter):
                w_new, info_new = lazy(done, x0, ref, preview, w, u_prev)
                ran = 1 - done
                iters = iters + ran
                info = ca.if_else(ran, info_new, info)
                w = w_new
                conv = ca.logic_and(info_new[1] < tol, info_new[3] < tol)
                done = ca.if_else(ran, conv, done)
            converged = done
        N = self.N
        u0 = w[_NX * (N + 1):_NX * (N + 1) + _NU]
        status = self._status(w, u0, converged)
        info_out = ca.vertcat(info[0], info[1], info[2], iters)
        return ca.Function(name, [x0, ref, preview, plan, u_prev], [u0, w, status, info_out],
                           ["x0", "ref", "preview", "plan", "u_prev"], ["u0", "plan_out", "status", "info"])

    def _dlqr_roll(self):
        """One closed-loop DLQR interval: (x, xr, road) -> (x_next, u)."""
        x = ca.SX.sym("x", _NX)
        xr = ca.SX.sym("xr", _NX)
        rd = ca.SX.sym("rd", 2, self.n_sub)
        u = ca.fmin(ca.fmax(-ca.mtimes(ca.DM(self.K), x - xr), -self.lim), self.lim)
        return ca.Function("dlqr_roll", [x, xr, rd], [self.F(x, u, rd), u])

    def initial_function(self):
        N = self.N
        x0, ref, preview, _, _ = self._symbols()
        mids, _ = self._preview_parts(preview)
        XR = self._refs(ref)
        roll = self._dlqr_roll().mapaccum("dlqr_rollout", N)
        Xs, Us = roll(x0, XR[:, :N], mids)
        return ca.Function("initial", [x0, ref, preview], [self._pack(ca.horzcat(x0, Xs), Us)],
                           ["x0", "ref", "preview"], ["plan"])

    def shift_function(self):
        N, ns = self.N, self.n_sub
        _, ref, preview, plan, _ = self._symbols()
        X, U = self._unpack(plan)
        mids, _ = self._preview_parts(preview)
        XR = self._refs(ref)
        xN, uN = self._dlqr_roll()(X[:, N], XR[:, N - 1], mids[:, (N - 1) * ns:])
        Xs = ca.horzcat(X[:, 1:], xN)
        Us = ca.horzcat(U[:, 1:], uN)
        return ca.Function("shift", [plan, ref, preview], [self._pack(Xs, Us)], ["plan", "ref", "preview"],
                           ["plan_out"])

    def ipopt_function(self, extra: dict):
        """The same OCP on IPOPT (exact Hessian), wrapped as a solve Function."""
        N = self.N
        x0, ref, preview, plan, u_prev = self._symbols()
        w = ca.MX.sym("w", plan.shape[0])
        p = ca.MX.sym("p", _NX + 2 + preview.numel() + _NU)
        pref = p[_NX:_NX + 2]
        ppv = ca.reshape(p[_NX + 2:_NX + 2 + preview.numel()], preview.shape)
        pup = p[-_NU:]
        X, U = self._unpack(w)
        mids, nodes = self._preview_parts(ppv)
        XR = self._refs(pref)
        UP = ca.horzcat(pup, U[:, :N - 1])
        ell = self.lin.map(N)(X[:, :N], UP, U, mids, nodes[:, :N], XR[:, :N])[5]
        ellN = self.term(X[:, N], nodes[:, N], XR[:, N])[2]
        gap = self.F.map(N)(X[:, :N], U, mids) - X[:, 1:]
        nlp = {"x": w, "p": p, "f": ca.sum2(ell) + ellN, "g": ca.vec(gap)}
        # warm start from the shifted plan (no multipliers): small initial barrier, bounds pushed little
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-8,
                "ipopt.max_iter": 200, "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-6,
                "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9, "expand": True,
                "error_on_fail": False}
        opts.update(extra)
        solver = ca.nlpsol("nmpc_ipopt_nlp", "ipopt", nlp, opts)
        lim = ca.repmat(ca.DM(self.lim), 1, N)
        inf = ca.DM.inf(_NX * N, 1)
        lbx = ca.vertcat(x0, -inf, ca.vec(-lim))
        ubx = ca.vertcat(x0, inf, ca.vec(lim))
        r = solver(x0=plan, p=ca.vertcat(x0, ref, ca.vec(preview), u_prev), lbx=lbx, ubx=ubx, lbg=0, ubg=0)
        wo = r["x"]
        u0 = wo[_NX * (N + 1):_NX * (N + 1) + _NU]
        gmax = ca.mmax(ca.fabs(r["g"]))
        status = self._status(wo, u0, gmax < 1e-6)
        info = ca.vertcat(r["f"], 0, gmax, 0)
        return ca.Function("nmpc_ipopt", [x0, ref, preview, plan, u_prev], [u0, wo, status, info],
                           ["x0", "ref", "preview", "plan", "u_prev"], ["u0", "plan_out", "status", "info"])


# ---------------------------------------------------------------------------------------------------------------
# closed loop

def run_nmpc(problem: Problem, road: Road, *, duration: float, speed: float = 0.0, x0=None, mode: str = "rti",
             nmpc: NMPC | None = None, deadline: float | None | str = "dt", faults: Sequence[int] = (),
             plant_dt: float = 1e-3, jit: bool = True, progress: Callable[[float], None] | None = None,
             config: dict | None = None, **build_options) -> SimResult:
    """Closed loop: the NMPC at its sample time on the switching-contact plant, input held (zero-order hold).

    Parameters
    ----------
    problem, road : Problem, Road
    duration : float
        Simulated time [s].
    speed : float
        Requested forward speed [m/s]; the reference is x_ref(t) = [v t, 0, 0, v, 0, 0].
    x0 : (6,) array, optional
        Initial state (default [0, 0, 0, v, 0, 0]).
    mode : {"rti", "converged", "ipopt"}
        Used when ``nmpc`` is not given (``build_nmpc(problem, speed, mode=mode, **build_options)``).
    nmpc : NMPC, optional
        A built controller (reused across runs).
    deadline : float, None or "dt"
        A solve taking longer than this [s] counts as an overrun and is replaced by the fallback ("dt": the
        sample time; None: never). The first sample (the converged initialisation) is exempt.
    faults : sequence of int
        Sample indices whose solve output is poisoned (NaN) - to exercise the fallback.
    plant_dt : float
        Plant RK4 step [s]; the sample time must be a whole number of steps.

    Returns
    -------
    SimResult
        Arrays at the NMPC samples; ``extra``: ``solve_ms`` (per sample), ``status``, ``fallback``
        (0 none, 1 shifted plan, 2 DLQR), ``info`` (4, n); ``stats``: ``solve_ms_median``/``p95``/``max`` (over
        samples after the first), ``first_solve_ms``, ``solver_failures``, ``fallbacks``, ``fallback_plan``,
        ``fallback_lqr``, ``overruns``, ``real_time_factor`` (simulated / wall time of the loop), ``build_s``,
        ``step_ms_median`` (the whole controller step: preview, shift, solve, checks). ``solve_ms`` times the
        compiled solve alone, evaluated through preallocated buffers.
    """
    nm = nmpc if nmpc is not None else build_nmpc(problem, speed, mode=mode, jit=jit, **build_options)
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} is not allowed; expected a number > 0 [s]")
    h = nm.dt
    n = int(round(duration / h))
    if n < 1:
        raise ValueError(f"duration = {duration!r} is shorter than one sample ({h:g} s)")
    n_plant = int(round(h / plant_dt))
    if n_plant < 1 or abs(n_plant * plant_dt - h) > 1e-9 * h:
        raise ValueError(f"plant_dt = {plant_dt!r} is not allowed; the sample time {h:g} s must be a whole "
                         "number of plant steps")
    if deadline == "dt":
        deadline = h
    v = float(speed)
    x = np.array([0.0, 0.0, 0.0, v, 0.0, 0.0]) if x0 is None else np.asarray(x0, dtype=float).ravel().copy()
    if x.shape != (6,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x0 = {x0!r} is not allowed; expected 6 finite numbers")
    faults = set(int(k) for k in faults)
    plant = plant_step(problem, road, plant_dt, n_plant, jit=jit)
    Fc = contact_force(problem, "switching")
    lim = nm.limits
    fall = problem.limits.fall_angle
    N = nm.horizon
    max_streak = max(1, N // 2)
    X = np.zeros((6, n + 1))
    U = np.zeros((2, n))
    SAT = np.zeros((2, n), dtype=bool)
    solve_ms = np.zeros(n)
    status = np.zeros(n, dtype=np.int8)
    fallback = np.zeros(n, dtype=np.int8)
    info = np.zeros((4, n))
    X[:, 0] = x
    u_prev = np.zeros(2)
    plan = None
    streak = 0
    counts = {"solver_failures": 0, "garbage": 0, "overruns": 0, "fallback_plan": 0, "fallback_lqr": 0}
    code = 0
    k_done = 0
    solver = _Evaluator(nm.solve)
    first = _Evaluator(nm.first) if nm.first is not None else solver
    step_ms = np.zeros(n)
    wall0 = time.perf_counter()
    for k in range(n):
        ts = time.perf_counter()
        ref = np.array([v * k * h, v])
        pv = nm.preview(road, x[0], v)
        guess = np.asarray((nm.initial(x, ref, pv) if plan is None else nm.shift(plan, ref, pv))).ravel()
        ev = first if k == 0 else solver
        ev.set(x, ref, pv, guess, u_prev)
        t0 = time.perf_counter()
        try:
            outs = ev()
            elapsed = time.perf_counter() - t0
            u0, plan_new, st, inf = outs[0].copy(), outs[1].copy(), int(outs[2][0]), outs[3].copy()
        except RuntimeError:  # a solver that raises is a failed solve like any other
            elapsed = time.perf_counter() - t0
            u0, plan_new, st, inf = np.full(2, np.nan), np.full(nm.n_plan, np.nan), 2, np.full(4, np.nan)
        if k in faults:
            u0, plan_new, st = np.full(2, np.nan), np.full(nm.n_plan, np.nan), 2
        solve_ms[k] = 1e3 * elapsed
        status[k] = st
        info[:, k] = inf if inf.shape == (4,) else np.nan
        garbage = not (np.all(np.isfinite(u0)) and np.all(np.isfinite(plan_new))
                       and np.all(np.abs(u0) <= lim * (1 + 1e-9)))
        overrun = deadline is not None and k > 0 and elapsed > deadline
        if st == 0 and not garbage and not overrun:
            u = u0
            plan = plan_new
            streak = 0
        else:
            counts["solver_failures"] += int(st != 0 or garbage)
            counts["garbage"] += int(garbage or st == 2)
            counts["overruns"] += int(overrun)
            if plan is not None and streak < max_streak:
                plan = guess  # the previous plan, shifted to now
                u = nm.inputs(plan)[:, 0].copy()
                fallback[k] = _FALLBACK_PLAN
                counts["fallback_plan"] += 1
            else:
                plan = None
                u = nm.lqr(x, ref)
                fallback[k] = _FALLBACK_LQR
                counts["fallback_lqr"] += 1
            streak += 1
        u = np.clip(u, -lim, lim)
        step_ms[k] = 1e3 * (time.perf_counter() - ts)
        SAT[:, k] = np.abs(u) >= lim * (1 - 1e-9)
        U[:, k] = u
        xn = np.asarray(plant(x, u)).ravel()
        k_done = k + 1
        if not (np.all(np.isfinite(xn)) and np.all(np.abs(xn) < 1e8)):
            code = 2
            k_done = k
            break
        X[:, k + 1] = xn
        x = xn
        u_prev = u
        if abs(x[2]) > fall:
            code = 1
            break
        if progress is not None and k % 25 == 0:
            progress(k * h)
    wall = time.perf_counter() - wall0
    if progress is not None:
        progress(k_done * h)
    m = k_done  # samples applied
    X = X[:, :m + 1]
    U, SAT = U[:, :m], SAT[:, :m]
    solve_ms, status, fallback, info = solve_ms[:m], status[:m], fallback[:m], info[:, :m]
    step_ms = step_ms[:m]
    t = np.arange(m + 1) * h
    rd = np.vstack([road.height(X[0]), road.slope(X[0])])
    F_c = np.array([float(Fc(X[:, i], rd[:, i])) for i in range(m + 1)])
    u_full = np.hstack([U, U[:, -1:] if m else np.zeros((2, 1))])
    sat_full = np.hstack([SAT, SAT[:, -1:] if m else np.zeros((2, 1), bool)])
    steady = solve_ms[1:] if m > 1 else solve_ms
    fell = code > 0
    msg = run_message(problem, code, t[-1])
    fb = counts["fallback_plan"] + counts["fallback_lqr"]
    if fb:
        msg += f" ({fb} fallback samples: {counts['fallback_plan']} shifted plan, {counts['fallback_lqr']} DLQR)"
    stats = {"solve_ms_median": _stat(np.median, steady), "solve_ms_p95": _stat(lambda a: np.percentile(a, 95),
                                                                                  steady),
             "solve_ms_max": _stat(np.max, steady), "first_solve_ms": float(solve_ms[0]) if m else None,
             "fallbacks": fb, **counts, "real_time_factor": (m * h / wall) if wall > 0 else None,
             "wall_s": wall, "build_s": nm.build_s, "compiled": nm.compiled, "samples": m,
             "sqp_iterations_mean": _stat(np.mean, info[3]) if m else None,
             "step_ms_median": _stat(np.median, step_ms[1:] if m > 1 else step_ms)}
    cfg = {"integrator": "rk4", "dt_s": plant_dt, "sample_s": h, "duration_s": duration, "speed_m_s": v,
           "speed_kmh": 3.6 * v, "contact": "switching", "road_label": road.label, "problem": problem.name,
           "controller": f"nmpc-{nm.mode}", "mode": nm.mode, "horizon": nm.horizon, "nmpc_dt_s": nm.dt,
           "n_sub": nm.n_sub, "prediction_contact": "smooth", "deadline_s": deadline, **nm.options}
    cfg.update(config or {})
    return SimResult(t=t, x=X, u=u_full, road=rd, contact=F_c > 0, F_c=F_c, saturated=sat_full, fell=fell,
                     t_end=float(t[-1]), success=(not fell) and m == n, message=msg, config=cfg, stats=stats,
                     extra={"solve_ms": solve_ms, "step_ms": step_ms, "status": status, "fallback": fallback,
                            "info": info})


class _Evaluator:
    """Evaluates a Function through preallocated buffers (``Function.buffer``): no allocation per call.

    Arguments are copied into fixed arrays (matrices column-major, as CasADi stores them); the outputs are
    views of fixed arrays, valid until the next call.
    """

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self.buf, self.eval = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.outs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self.args):
            self.buf.set_arg(i, memoryview(a))
        for i, o in enumerate(self.outs):
            self.buf.set_res(i, memoryview(o))

    def set(self, *args):
        for dst, a in zip(self.args, args):
            np.copyto(dst, np.asarray(a, dtype=float).ravel(order="F"))

    def __call__(self):
        self.eval()
        return self.outs


def _stat(fn, a):
    a = np.asarray(a, dtype=float)
    return float(fn(a)) if a.size else None


def quality_metrics(res: SimResult, problem: Problem) -> dict:
    """Closed-loop figures for comparisons: the OCP's stage cost summed over the samples, and RMS values.

    ``cost`` = sum_k (x_k - r_k)' Q (x_k - r_k) + u_k' R u_k + (u_k - u_{k-1})' R_rate (u_k - u_{k-1}) with the
    problem's NMPC weights and r_k = [v t_k, 0, 0, v, 0, 0]; a run that fell gets cost = inf.
    """
    s = problem.nmpc
    v = res.config.get("speed_m_s", 0.0)
    xr = np.vstack([v * res.t, 0 * res.t, 0 * res.t, v + 0 * res.t, 0 * res.t, 0 * res.t])
    e = res.x - xr
    u = res.u[:, :-1] if res.u.shape[1] > 1 else res.u
    du = np.diff(np.hstack([np.zeros((2, 1)), u]), axis=1)
    cost = (np.einsum("in,i,in->", e[:, :-1], np.asarray(s.q), e[:, :-1])
            + np.einsum("in,i,in->", u, np.asarray(s.r), u)
            + np.einsum("in,i,in->", du, np.asarray(s.r_rate), du))
    th = np.degrees(res.x[2])
    return {"cost": float("inf") if res.fell else float(cost), "fell": bool(res.fell),
            "max_abs_theta_deg": float(np.max(np.abs(th))), "rms_theta_deg": float(np.sqrt(np.mean(th**2))),
            "rms_tau": float(np.sqrt(np.mean(u[0] ** 2))) if u.size else 0.0,
            "rms_tau_w": float(np.sqrt(np.mean(u[1] ** 2))) if u.size else 0.0,
            "rms_torque": float(np.sqrt(np.mean(np.sum(u**2, axis=0)))) if u.size else 0.0}


# ---------------------------------------------------------------------------------------------------------------
# figures (matplotlib through segway_ocp.plots, imported lazily)

def plot_nmpc(res: SimResult, road: Road, stem, *, title: str = "", nmpc: NMPC | None = None) -> list:
    """PNGs of a run: states, torques, the previewed road, the solve-time histogram. Returns the paths."""
    from .plots import STYLE, save_figure
    import matplotlib.pyplot as plt

    from pathlib import Path

    stem = Path(stem)
    paths = []
    t = res.t
    head = title + (f"  (FELL at {res.t_end:.2f} s)" if res.fell else "")
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(4, 1, figsize=(7.5, 7.5), sharex=True)
        v = res.config.get("speed_m_s", 0.0)
        ax[0].plot(t, np.degrees(res.x[2]), color="C1")
        ax[0].set_ylabel("theta [deg]")
        ax[1].plot(t, 3.6 * res.x[3], color="C0", label="xdot")
        ax[1].axhline(3.6 * v, color="0.4", ls="--", lw=0.8, label="requested")
        ax[1].set_ylabel("speed [km/h]")
        ax[1].legend(loc="upper right")
        ax[2].plot(t, 1e3 * res.x[1], color="C2", label="y")
        ax[2].plot(t, 1e3 * res.road[0], color="0.5", lw=0.8, label="road under the wheel")
        ax[2].set_ylabel("[mm]")
        ax[2].legend(loc="upper right")
        ax[3].plot(t, np.degrees(res.x[5]), color="C3")
        ax[3].set_ylabel("thetadot [deg/s]")
        ax[3].set_xlabel("time [s]")
        ax[0].set_title(head)
        paths.append(save_figure(fig, stem.with_name(stem.name + "_states.png")))

        fig, ax = plt.subplots(2, 1, figsize=(7.5, 5), sharex=True)
        lim = [res.config.get("tau_max"), res.config.get("tau_w_max")]
        for i, (name, c) in enumerate((("tau (body)", "C0"), ("tau_w (wheel)", "C1"))):
            ax[i].step(t, res.u[i], where="post", color=c)
            if lim[i]:
                for sgn in (-1, 1):
                    ax[i].axhline(sgn * lim[i], color="C3", ls="--", lw=0.8)
            ax[i].set_ylabel(f"{name} [N m]")
        fb = res.extra.get("fallback")
        if fb is not None and np.any(fb):
            for i in range(2):
                ax[i].plot(t[:-1][fb > 0], res.u[i, :-1][fb > 0], "kx", ms=4, label="fallback")
            ax[0].legend(loc="upper right")
        ax[1].set_xlabel("time [s]")
        ax[0].set_title(head)
        paths.append(save_figure(fig, stem.with_name(stem.name + "_torques.png")))

        fig, ax = plt.subplots(figsize=(7.5, 3.5))
        xs = res.x[0]
        s_lo, s_hi = float(np.min(xs)), float(np.max(xs))
        reach = (nmpc.horizon * nmpc.dt * v) if nmpc is not None else 0.0
        s = np.linspace(s_lo, s_hi + reach, 4000)
        ax.plot(s, 1e3 * road.height(s), color="0.6", lw=0.8, label="road")
        ax.plot(xs, 1e3 * res.road[0], color="C0", lw=1.2, label="under the wheel")
        if nmpc is not None and xs.size > 1:
            for j, k in enumerate(np.linspace(0, xs.size - 1, 5).astype(int)):
                sp = xs[k] + v * nmpc.preview_times()
                ax.plot(sp, 1e3 * road.height(sp), color=f"C{j + 1}", lw=2, alpha=0.7,
                        label=f"preview at t = {t[k]:.1f} s")
        ax.set_xlabel("position s [m]")
        ax.set_ylabel("road height [mm]")
        ax.set_title(head or "previewed road")
        ax.legend(loc="upper right", fontsize=7)
        paths.append(save_figure(fig, stem.with_name(stem.name + "_preview.png")))

        fig, ax = plt.subplots(figsize=(6, 3.5))
        ms = res.extra.get("solve_ms", np.zeros(0))
        ms = ms[1:] if ms.size > 1 else ms
        if ms.size:
            ax.hist(ms, bins=60, color="C0")
            for q, ls in ((50, "-"), (95, "--")):
                ax.axvline(np.percentile(ms, q), color="C3", ls=ls, lw=1, label=f"p{q} {np.percentile(ms, q):.3f} ms")
            ax.axvline(ms.max(), color="k", ls=":", lw=1, label=f"max {ms.max():.3f} ms")
            ax.set_xscale("log")
            ax.legend(loc="upper right")
        ax.set_xlabel("solve time [ms]")
        ax.set_ylabel("samples")
        ax.set_title(f"{res.config.get('controller', 'nmpc')}: solve time per sample (dt = "
                     f"{1e3 * res.config.get('sample_s', 0):g} ms)")
        paths.append(save_figure(fig, stem.with_name(stem.name + "_solve_ms.png")))
    return paths


# ---------------------------------------------------------------------------------------------------------------
# command line

def main(argv=None) -> int:
    """``python -m segway_ocp.nmpc``: the NMPC over an ISO 8608 road."""
    from .cli import common as cli

    parser = cli.ArgParser(prog="python -m segway_ocp.nmpc",
                           description="NMPC computing tau and tau_w over a previewed ISO 8608 road, closed loop "
                                       "on the switching-contact plant (1 ms RK4).")
    cli.add_common(parser, duration=20.0)
    parser.add_argument("--mode", default="rti", choices=MODES,
                        help="rti: one Gauss-Newton SQP step per sample (default); converged: SQP to tolerance; "
                             "ipopt: the same OCP on IPOPT (reference: no deadline, not real time)")
    parser.add_argument("--horizon", type=int, default=None, help="shooting intervals N (default: the problem's)")
    parser.add_argument("--dt", type=float, default=None, help="NMPC sample time [s] (default: the problem's; a "
                        "multiple of the 1 ms plant step)")
    parser.add_argument("--n-sub", type=int, default=DEFAULT_N_SUB,
                        help=f"RK4 steps per shooting interval (default {DEFAULT_N_SUB})")
    args = cli.parse(parser, argv)
    if args is None:
        return 2
    try:
        problem, road_cls = cli.resolve_problem_and_road(args)
        if args.horizon is not None and not (2 <= args.horizon <= 400):
            raise cli.UsageError(f"--horizon {args.horizon} is not allowed; expected an integer in [2, 400]")
        if args.dt is not None and not (math.isfinite(args.dt) and 0.001 <= args.dt <= 0.2
                                        and abs(round(args.dt / 1e-3) * 1e-3 - args.dt) < 1e-12):
            raise cli.UsageError(f"--dt {args.dt:g} is not allowed; expected a multiple of 0.001 s in "
                                 "[0.001, 0.2]")
        if not (1 <= args.n_sub <= 20):
            raise cli.UsageError(f"--n-sub {args.n_sub} is not allowed; expected an integer in [1, 20]")
    except cli.UsageError as exc:
        return cli.fail(parser, exc)
    v = args.speed / 3.6
    road = cli.make_road(problem, road_cls, args)
    nm = build_nmpc(problem, v, mode=args.mode, horizon=args.horizon, dt=args.dt, n_sub=args.n_sub)
    with cli.Progress(args.duration, enabled=not args.json) as bar:
        res = run_nmpc(problem, road, duration=args.duration, speed=v, x0=cli.initial_state(args, road), nmpc=nm,
                       progress=bar.update, deadline=None if args.mode == "ipopt" else "dt",
                       config={"road": road_cls, "seed": args.seed, "speed_kmh": args.speed,
                               "theta0_deg": args.theta0, "tau_max": problem.limits.tau_max,
                               "tau_w_max": problem.limits.tau_w_max})
    out = cli.out_dir(args, "nmpc")
    stem = out / f"{problem.name}_{road_cls}_{args.speed:g}kmh_seed{args.seed}_{args.mode}"
    pngs = plot_nmpc(res, road, stem, title=f"nmpc ({args.mode}): {problem.name}, class {road_cls}, "
                     f"{args.speed:g} km/h", nmpc=nm)
    st = res.stats
    extra = {"mode": args.mode, "fallbacks": st["fallbacks"], "real_time_factor": st["real_time_factor"],
             "first_solve_ms": st["first_solve_ms"], "overruns": st["overruns"],
             "pngs": [str(p) for p in pngs]}
    rows = [("solve median [ms]", st["solve_ms_median"]), ("solve p95 [ms]", st["solve_ms_p95"]),
            ("solve max [ms]", st["solve_ms_max"]), ("first solve (converged) [ms]", st["first_solve_ms"]),
            ("real-time factor", st["real_time_factor"]),
            ("fallbacks (plan / DLQR)", f"{st['fallbacks']} ({st['fallback_plan']} / {st['fallback_lqr']})"),
            ("solver failures / overruns", f"{st['solver_failures']} / {st['overruns']}"),
            ("build [s]", nm.build_s), ("figures", ", ".join(str(p) for p in pngs))]
    cli.finish(res, stem, args, title=f"nmpc ({args.mode}): {problem.name}, class {road_cls}, "
                     f"{args.speed:g} km/h, {args.duration:g} s", record_overrides=extra, extra_rows=rows)
    return 0


if __name__ == "__main__":
    # run the package's module, not a second copy of it under the name __main__
    from segway_ocp.nmpc import main as _main

    sys.exit(_main())
