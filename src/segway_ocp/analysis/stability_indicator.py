"""The seed's Lyapunov function V = T + U along trajectories, a stability indicator against speed, and the
closed loop as an autonomous vector field for Lyapunov exponents.

The seed paper (Section 5, Eqs. 40-41, Fig. 8) names a candidate Lyapunov function V = T + U, states that the
Segway is stable if dV/dt <= 0 for all t, and plots a "stability indicator" against speed for perturbations
Delta in {-1, 0, 1} without saying how either was computed. segway_ocp defines them from the model.

Definitions
-----------
**Lyapunov function.** V(x, road) = T + U + 1/2 k max(delta, 0)^2, the model's total mechanical energy
(``model.energy``; SPEC section 2). Its rate along the motion is obtained by automatic differentiation,

    dV/dt = dV/dx . f(x, u, road) + dV/dyr . yr' xdot,

because the road height under the wheel changes at yr'(x) xdot. In contact (k delta + c delta_dot > 0) it obeys
the power balance dV/dt = P_in - c delta_dot^2 + F_c yr' xdot: input power (tau_w xdot / r + (tau - tau_w)
thetadot) minus the damper's loss plus the power of the road pushing the tyre.

V is *not* a Lyapunov function of the upright: U = m g (y + L cos theta) + ... has its maximum at theta = 0, so V
has a saddle there, and a stabilising controller must put energy in (dV/dt > 0) to lift a tilted body. The seed's
criterion dV/dt <= 0 is therefore neither necessary nor sufficient; ``stability_indicator`` reports how often it
fails in runs that are stable.

**Perturbation energy.** For a perturbed run x(t) and a reference run x_ref(t) on the same road at the same
speed, with dq = q - q_ref,

    E_p = 1/2 dq'^T M0 dq' + 1/2 k dy^2 + 1/2 m g L dtheta^2,

M0 the mass matrix at upright. It is the quadratic part of T + U about the reference with the sign of the
gravity term reversed, so it is positive definite in (y, theta and all velocities); it leaves out the position
x, which has no restoring force.

**Stability indicator.** For speed v and perturbation Delta: the reference run starts upright
(x0 = [0, yr(0), 0, v, 0, 0], the tyre at its static compression; at theta = 0 the road cannot excite pitch, so
it stays upright exactly), the perturbed run from the pitch theta0 + Delta dtheta (default 5 +- 2.5 deg). The
indicator is the finite-time growth rate of the perturbation amplitude,

    sigma(v, Delta) = 1/2 d/dt ln E_p,   the least-squares slope over the window [t_start, duration],

in 1/s: negative when perturbations decay, positive when they grow; its zero crossings in v are critical speeds.
The window starts after the fast transient (default: the second half of the run), so sigma estimates the
slowest decay rate the perturbation excites. ``mean_rate`` = ln(E_p(T) / E_p(0)) / (2 T) is the whole-run
average, transient included.

**Closed loop as an autonomous field.** ``closed_loop_field`` appends the clock t to the state:
z = [x, y, theta, xdot, ydot, thetadot, t], zdot = [f(x, sat(u(t, x)), road(x)), 1], so a controller with a
moving reference and a road read at the wheel position give an autonomous vector field for
``lyapunov.lyapunov_exponents``. The clock's tangent direction is invariant (its component obeys d(dt)/dt = 0),
so one exponent is exactly 0; ``closed_loop_lyapunov`` removes it and returns the six exponents of the plant.
It orthonormalises the tangent frame in the real modal coordinates of the closed loop linearised at upright:
the exponents do not change, but those of lightly damped oscillatory modes (the ``paper`` problem's tyre mode,
damping ratio 0.8 %) converge in seconds instead of like 1/t.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from ..model import energy, mechanics, ode, params
from ..problem import Problem
from ..results import SimResult
from ..road import Road
from ..simulate import Controller
from .lyapunov import LyapunovSpectrum, lyapunov_exponents

__all__ = ["energy_rate_function", "LyapunovTrace", "lyapunov_function", "upright_mass_matrix",
           "perturbation_energy", "growth_rate", "sign_changes", "start_state", "default_controller_factory",
           "StabilityIndicator", "stability_indicator", "closed_loop_field", "closed_loop_jacobian",
           "ClosedLoopLyapunov", "closed_loop_lyapunov", "DEFINITION"]

#: One-paragraph statement of the stability indicator, for reports.
DEFINITION = (
    "sigma(v, Delta) = 1/2 d/dt ln E_p (least-squares slope over the second half of the run) [1/s], with "
    "E_p = 1/2 dq'^T M0 dq' + 1/2 k dy^2 + 1/2 m g L dtheta^2 the energy of the difference between a run from "
    "the pitch theta0 + Delta dtheta and a run from upright, both in the closed loop at speed v on the same road; "
    "sigma < 0: perturbations decay, sigma > 0: they grow.")


# ----------------------------------------------------------------------------------------------------------------
# the seed's Lyapunov function

def energy_rate_function(problem: Problem, contact: str = "switching") -> ca.Function:
    """V = T + U (+ tyre spring energy) and its rate along the motion, by automatic differentiation.

    Parameters
    ----------
    problem : Problem
    contact : {"switching", "smooth"}
        Tyre law of the dynamics f used for the rate.

    Returns
    -------
    casadi.Function
        ``energy_rate(x[6], u[2], road[2]) -> (V [J], Vdot [W], P_in [W])``, with P_in the input power
        tau_w xdot / r + (tau - tau_w) thetadot (module notes).
    """
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 2)
    rd = ca.SX.sym("road", 2)
    V = energy(problem)(x, rd)
    xdot = ode(problem, contact)(x, u, rd)
    # d yr / dt = yr'(x) xdot; the slope's own rate does not enter V
    Vdot = ca.jtimes(V, x, xdot) + ca.jtimes(V, rd[0], rd[1] * x[3])
    p = ca.SX.sym("p", len(params(problem)))
    P_in = ca.substitute(mechanics(x, u, rd, p, contact=contact)["P_in"], p, params(problem))
    return ca.Function("energy_rate", [x, u, rd], [V, Vdot, P_in], ["x", "u", "road"], ["V", "Vdot", "P_in"])


@dataclass(frozen=True)
class LyapunovTrace:
    """V = T + U and its rate along a run (see :func:`lyapunov_function`).

    Attributes
    ----------
    t : numpy.ndarray, shape (n,)
        Sample times [s].
    V : numpy.ndarray, shape (n,)
        T + U + tyre spring energy [J].
    Vdot : numpy.ndarray, shape (n,)
        dV/dt along the motion [W].
    P_in : numpy.ndarray, shape (n,)
        Input power [W].
    """

    t: np.ndarray
    V: np.ndarray
    Vdot: np.ndarray
    P_in: np.ndarray

    @property
    def positive_fraction(self) -> float:
        """Share of samples where dV/dt > 0, i.e. where the seed's condition dV/dt <= 0 fails."""
        return float(np.mean(self.Vdot > 0.0))

    @property
    def energy_injected(self) -> float:
        """Integral of max(dV/dt, 0) over the run [J]: the energy the seed's criterion says never enters."""
        return float(np.trapezoid(np.maximum(self.Vdot, 0.0), self.t)) if self.t.size > 1 else 0.0


def lyapunov_function(problem: Problem, res: SimResult, *, every: int = 1,
                      contact: str = "switching") -> LyapunovTrace:
    """Evaluate V and dV/dt along a simulated run (one CasADi ``map`` over its samples).

    Parameters
    ----------
    problem : Problem
        The problem the run was simulated with.
    res : SimResult
        The run (states, applied inputs and road under the wheel per sample).
    every : int, optional
        Use every ``every``-th sample (default 1: all).
    contact : {"switching", "smooth"}
        Tyre law of the rate.

    Returns
    -------
    LyapunovTrace
    """
    if isinstance(every, bool) or int(every) != every or every < 1:
        raise ValueError(f"every must be an integer >= 1, got {every!r}")
    idx = np.arange(0, res.t.size, int(every))
    fn = energy_rate_function(problem, contact).map(idx.size)
    V, Vdot, P = (np.asarray(o).ravel() for o in fn(res.x[:, idx], res.u[:, idx], res.road[:, idx]))
    return LyapunovTrace(t=res.t[idx].copy(), V=V, Vdot=Vdot, P_in=P)


# ----------------------------------------------------------------------------------------------------------------
# perturbation energy and growth rates

def upright_mass_matrix(problem: Problem) -> np.ndarray:
    """The mass matrix M(q) of ``model.mechanics`` at upright, (3, 3) [kg, kg m, kg m^2]."""
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 2)
    rd = ca.SX.sym("road", 2)
    p = ca.SX.sym("p", len(params(problem)))
    M = mechanics(x, u, rd, p)["M"]
    return np.array(ca.Function("M", [x, p], [M])(np.zeros(6), params(problem)), dtype=float)


def perturbation_energy(problem: Problem, dx, *, M0: np.ndarray | None = None) -> np.ndarray:
    """E_p = 1/2 dq'^T M0 dq' + 1/2 k dy^2 + 1/2 m g L dtheta^2 of state differences (module notes).

    Parameters
    ----------
    problem : Problem
    dx : array_like, shape (6,) or (6, n)
        State differences x - x_ref (order of ``model.STATE_NAMES``).
    M0 : numpy.ndarray, optional
        Upright mass matrix (default :func:`upright_mass_matrix`).

    Returns
    -------
    numpy.ndarray, shape (n,) (or a 0-d array for one state)
        Perturbation energy [J].
    """
    d = np.asarray(dx, dtype=float)
    if d.shape[0] != 6:
        raise ValueError(f"dx must have 6 rows (the state), got shape {d.shape}")
    M0 = upright_mass_matrix(problem) if M0 is None else np.asarray(M0, dtype=float)
    v = problem.vehicle
    qd = d[3:]
    kinetic = 0.5 * np.einsum("i...,ij,j...->...", qd, M0, qd)
    return kinetic + 0.5 * v.k * d[1] ** 2 + 0.5 * v.m * v.g * v.L * d[2] ** 2


def growth_rate(t, E, *, t_start: float | None = None) -> float:
    """Half the least-squares slope of ln E(t) over t >= t_start: the growth rate of sqrt(E) [1/time].

    Parameters
    ----------
    t : array_like, shape (n,)
        Times [s].
    E : array_like, shape (n,)
        A positive energy-like quantity.
    t_start : float, optional
        Start of the fitted window [s]; default the middle of the record.

    Returns
    -------
    float
        sigma [1/s]; nan when fewer than 2 positive samples fall in the window.
    """
    t = np.asarray(t, dtype=float).ravel()
    E = np.asarray(E, dtype=float).ravel()
    if t.shape != E.shape:
        raise ValueError(f"t and E must have the same length, got {t.shape} and {E.shape}")
    t0 = 0.5 * (t[0] + t[-1]) if t_start is None else float(t_start)
    keep = (t >= t0) & (E > 0.0) & np.isfinite(E)
    if np.count_nonzero(keep) < 2:
        return math.nan
    slope = np.polyfit(t[keep], np.log(E[keep]), 1)[0]
    return 0.5 * float(slope)


def sign_changes(x, y) -> np.ndarray:
    """Where a sampled curve y(x) changes sign, by linear interpolation between neighbouring samples.

    Parameters
    ----------
    x, y : array_like, shape (n,)
        Abscissae (increasing) and values; non-finite values break the curve.

    Returns
    -------
    numpy.ndarray
        The x of each sign change (an exact zero counts once), ascending; empty if y keeps its sign.
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.shape != y.shape:
        raise ValueError(f"x and y must have the same length, got {x.shape} and {y.shape}")
    out = []
    for i in range(x.size - 1):
        a, b = y[i], y[i + 1]
        if not (np.isfinite(a) and np.isfinite(b)):
            continue
        if a == 0.0:
            if i == 0 or not np.isfinite(y[i - 1]) or y[i - 1] * b < 0.0:
                out.append(x[i])
        elif a * b < 0.0:
            out.append(x[i] + (x[i + 1] - x[i]) * a / (a - b))
    if y.size and y[-1] == 0.0 and y.size > 1 and np.isfinite(y[-2]) and y[-2] != 0.0:
        out.append(x[-1])
    return np.array(sorted(set(out)))


# ----------------------------------------------------------------------------------------------------------------
# the stability indicator against speed

def start_state(road: Road, speed: float, theta0: float = 0.0, scale: float = 1.0) -> list[float]:
    """[0, yr(0), theta0, v, 0, 0]: on the road with the tyre at its static compression, moving at v.

    Starting at y = 0 above a road with yr(0) != 0 would pre-load the tyre by k yr(0) and launch the vertical
    mode; a vertical velocity yr'(0) v (following the road) would do the same for a soft tyre that cannot follow
    it (the ``paper`` problem's mode is at 0.072 Hz, a free oscillation that takes minutes to decay).

    Parameters
    ----------
    road : Road
    speed : float
        Forward speed [m/s].
    theta0 : float
        Initial pitch [rad].
    scale : float
        Height factor of the road (``simulate_batch``'s run ``scale``).
    """
    return [0.0, scale * float(road.height(0.0)), float(theta0), float(speed), 0.0, 0.0]


def default_controller_factory() -> Callable:
    """``(problem, speed) -> Controller``: the LQR of ``lqr.design_lqr`` if installed, else ``simulate.pd_balance``.

    The LQR gain is designed once per distinct linearisation: ``linear.linearize`` gives A and B independent of
    the speed (only the road matrix E depends on it), so one ``design_lqr`` serves a whole sweep, and each speed
    gets ``linear_feedback(K, speed)``, the controller ``lqr.lqr_controller(problem, speed)`` returns.
    """
    try:
        from ..linear import linearize
        from ..lqr import design_lqr
    except ImportError:
        from ..simulate import pd_balance

        return pd_balance
    from ..simulate import linear_feedback

    gains: dict = {}

    def lqr(problem: Problem, speed: float):
        lin = linearize(problem, speed)
        key = (lin.A.tobytes(), lin.B.tobytes(), repr(problem.lqr))
        if key not in gains:
            gains[key] = design_lqr(problem, speed).K
        return linear_feedback(gains[key], speed, name="LQR")

    return lqr


@dataclass(frozen=True)
class StabilityIndicator:
    """Result of :func:`stability_indicator` (definitions in the module notes).

    Attributes
    ----------
    speeds : numpy.ndarray, shape (k,)
        Forward speeds [m/s].
    deltas : numpy.ndarray, shape (d,)
        Perturbations Delta.
    theta0_deg : numpy.ndarray, shape (d,)
        Initial pitch of each perturbed run [deg].
    sigma : numpy.ndarray, shape (d, k)
        Stability indicator [1/s] (growth rate of sqrt(E_p) over the window).
    mean_rate : numpy.ndarray, shape (d, k)
        ln(E_p(T) / E_p(0)) / (2 T) over the whole run [1/s].
    crossings : tuple of numpy.ndarray
        Per Delta, the speeds [m/s] where sigma changes sign (empty: none in the range).
    fell : numpy.ndarray of bool, shape (d, k)
        The perturbed run fell (its indicator uses the samples before the fall).
    vdot_max : numpy.ndarray, shape (d, k)
        max dV/dt along the perturbed run [W] (the seed's criterion fails where it is > 0).
    vdot_positive_fraction : numpy.ndarray, shape (d, k)
        Share of samples with dV/dt > 0 (at rest dV/dt decays to rounding level after the transient, and
        its sign then means little; see ``energy_injected``).
    energy_injected : numpy.ndarray, shape (d, k)
        Integral of max(dV/dt, 0) over the perturbed run [J].
    max_abs_dy : numpy.ndarray, shape (d, k)
        max |y - y_ref| over the run [m]: the vertical motion the tilt recovery excites.
    controller : str
        Controller name.
    road : str
        Road label.
    duration, t_start : float
        Run length and start of the fitted window [s].
    definition : str
        :data:`DEFINITION`.
    results : dict
        With ``keep_results``: {"reference": [SimResult per speed], Delta: [SimResult per speed]}; else {}.
    """

    speeds: np.ndarray
    deltas: np.ndarray
    theta0_deg: np.ndarray
    sigma: np.ndarray
    mean_rate: np.ndarray
    crossings: tuple
    fell: np.ndarray
    vdot_max: np.ndarray
    vdot_positive_fraction: np.ndarray
    energy_injected: np.ndarray
    max_abs_dy: np.ndarray
    controller: str
    road: str
    duration: float
    t_start: float
    definition: str = DEFINITION
    results: dict = field(default_factory=dict)


def _controllers(problem: Problem, speeds, controller):
    factory = default_controller_factory() if controller is None else controller
    ctrls = [factory(problem, float(v)) for v in speeds]
    if any(c is None for c in ctrls):
        if not all(c is None for c in ctrls):
            raise ValueError("the controller factory returned None for some speeds only")
        return None, [None] * len(ctrls)
    base = ctrls[0]
    key = base.fn.serialize()
    if any(c.fn.serialize() != key for c in ctrls[1:]):
        raise ValueError("the controllers for different speeds must share one structure (Controller.fn); "
                         "only their parameters c may differ")
    return base, ctrls


def stability_indicator(problem: Problem, road: Road, speeds: Sequence[float], *,
                        deltas: Sequence[float] = (-1.0, 0.0, 1.0), theta0_deg: float = 5.0,
                        dtheta_deg: float = 2.5, duration: float = 30.0, t_start: float | None = None,
                        controller: Callable | None = None, dt: float = 1e-3, vdot_every: int = 10,
                        progress: Callable[[float], None] | None = None,
                        keep_results: bool = False) -> StabilityIndicator:
    """The stability indicator sigma(v, Delta) of the closed loop on a road (module notes).

    Parameters
    ----------
    problem : Problem
    road : Road
        The road, long enough for ``max(speeds) * duration`` metres (it repeats beyond its period).
    speeds : sequence of float
        Forward speeds [m/s], increasing.
    deltas : sequence of float, optional
        Perturbations Delta (default -1, 0, 1): the perturbed run starts at the pitch theta0 + Delta dtheta.
    theta0_deg, dtheta_deg : float, optional
        Nominal initial pitch and perturbation step [deg] (default 5 and 2.5).
    duration : float, optional
        Simulated time per run [s] (default 30).
    t_start : float, optional
        Start of the fitted window [s] (default duration / 2).
    controller : callable, optional
        ``controller(problem, speed) -> simulate.Controller`` (one structure for all speeds) or None for the
        open loop; default :func:`default_controller_factory` (the LQR).
    dt : float, optional
        RK4 step and controller sample [s] (default 1 ms).
    vdot_every : int, optional
        dV/dt is evaluated on every ``vdot_every``-th sample (default 10).
    progress : callable, optional
        Called with the simulated time of the current batch.
    keep_results : bool, optional
        Keep the SimResults in ``results`` (memory: (1 + len(deltas)) * len(speeds) runs).

    Returns
    -------
    StabilityIndicator

    Notes
    -----
    All speeds of one perturbation run as one ``simulate.simulate_batch`` (one CasADi map), 1 + len(deltas)
    batches of equal size, so the compiled loop is built once.
    """
    from ..simulate import simulate_batch

    speeds = np.asarray(speeds, dtype=float).ravel()
    if speeds.size == 0 or not np.all(np.isfinite(speeds)) or np.any(np.diff(speeds) <= 0):
        raise ValueError(f"speeds must be a non-empty increasing sequence of finite numbers [m/s], got {speeds}")
    deltas = np.asarray(deltas, dtype=float).ravel()
    if deltas.size == 0 or not np.all(np.isfinite(deltas)):
        raise ValueError(f"deltas must be a non-empty sequence of finite numbers, got {deltas}")
    pitches = theta0_deg + deltas * dtheta_deg
    if np.any(np.abs(pitches) >= problem.limits.fall_angle_deg) or np.any(pitches == 0.0):
        raise ValueError(f"initial pitches theta0 + Delta dtheta = {pitches} deg must be non-zero (upright is the "
                         f"reference) and inside the fall angle {problem.limits.fall_angle_deg:g} deg")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a number > 0 [s], got {duration!r}")
    t_start = 0.5 * duration if t_start is None else float(t_start)
    if not 0.0 <= t_start < duration:
        raise ValueError(f"t_start must lie in [0, duration = {duration}) s, got {t_start!r}")
    base, ctrls = _controllers(problem, speeds, controller)

    def batch(theta0):
        runs = []
        for v, c in zip(speeds, ctrls):
            run = {"road": 0, "speed": float(v), "x0": start_state(road, float(v), theta0)}
            if c is not None:
                run["c"] = c.c
            runs.append(run)
        return simulate_batch(problem, [road], duration=duration, runs=runs, dt=dt, controller=base,
                              progress=progress)

    M0 = upright_mass_matrix(problem)
    reference = batch(0.0)
    shape = (deltas.size, speeds.size)
    sigma, mean_rate = np.full(shape, np.nan), np.full(shape, np.nan)
    fell = np.zeros(shape, dtype=bool)
    vdot_max, vdot_pos, max_dy = np.full(shape, np.nan), np.full(shape, np.nan), np.full(shape, np.nan)
    injected = np.full(shape, np.nan)
    kept = {"reference": reference} if keep_results else {}
    for i, th in enumerate(np.radians(pitches)):
        runs = batch(float(th))
        for j, (res, ref) in enumerate(zip(runs, reference)):
            n = min(res.t.size, ref.t.size)
            E = perturbation_energy(problem, res.x[:, :n] - ref.x[:, :n], M0=M0)
            t = res.t[:n]
            fell[i, j] = res.fell
            sigma[i, j] = growth_rate(t, E, t_start=min(t_start, t[-1] * 0.5))
            if E[0] > 0 and E[-1] > 0 and t[-1] > 0:
                mean_rate[i, j] = math.log(E[-1] / E[0]) / (2.0 * t[-1])
            max_dy[i, j] = float(np.max(np.abs(res.x[1, :n] - ref.x[1, :n])))
            tr = lyapunov_function(problem, res, every=vdot_every)
            vdot_max[i, j] = float(np.max(tr.Vdot))
            vdot_pos[i, j] = tr.positive_fraction
            injected[i, j] = tr.energy_injected
        if keep_results:
            kept[float(deltas[i])] = runs
    crossings = tuple(sign_changes(speeds, sigma[i]) for i in range(deltas.size))
    name = "open loop" if base is None else base.name
    return StabilityIndicator(speeds=speeds, deltas=deltas, theta0_deg=pitches, sigma=sigma, mean_rate=mean_rate,
                              crossings=crossings, fell=fell, vdot_max=vdot_max, vdot_positive_fraction=vdot_pos,
                              energy_injected=injected, max_abs_dy=max_dy, controller=name, road=road.label,
                              duration=float(duration), t_start=t_start, results=kept)


# ----------------------------------------------------------------------------------------------------------------
# the closed loop as an autonomous vector field, and its Lyapunov exponents

def closed_loop_field(problem: Problem, road: Road, controller=None, *, contact: str = "switching",
                      saturate: bool = True, parametric: bool = False) -> ca.Function:
    """The continuous-time closed loop with the clock as a state: an autonomous field for Lyapunov exponents.

    Parameters
    ----------
    problem : Problem
    road : Road
        Read at the wheel position x (``Road.casadi_function``, periodic).
    controller : simulate.Controller, optional
        u = controller.fn(t, x, c), evaluated continuously (no sample-and-hold); None: zero torques.
    contact : {"switching", "smooth"}
        Tyre law.
    saturate : bool, optional
        Clip the torques at the problem's limits, as the simulator does (default True).
    parametric : bool, optional
        If True the controller parameters c are a second input ``p`` (so one compiled field serves a sweep over
        speeds or gains); else ``controller.c`` is embedded.

    Returns
    -------
    casadi.Function
        ``closed_loop(x[7]) -> xdot[7]`` (or ``closed_loop(x[7], p) -> xdot[7]``) with
        x = [x, y, theta, xdot, ydot, thetadot, t] and tdot = 1.
    """
    z = ca.SX.sym("x", 7)
    x, t = z[:6], z[6]
    nc = 0 if controller is None else controller.c.size
    c = ca.SX.sym("p", nc) if parametric else (None if controller is None else controller.c)
    if controller is None:
        u = ca.SX.zeros(2)
    else:
        u = controller.fn(t, x, c)
    if saturate:
        lim = np.array([problem.limits.tau_max, problem.limits.tau_w_max])
        u = ca.fmin(ca.fmax(u, -lim), lim)
    rd = road.casadi_function()(x[0])
    xdot = ca.vertcat(ode(problem, contact)(x, u, rd), 1)
    if parametric:
        return ca.Function("closed_loop", [z, c], [xdot], ["x", "p"], ["xdot"])
    return ca.Function("closed_loop", [z], [xdot], ["x"], ["xdot"])


def closed_loop_jacobian(f: ca.Function, z) -> np.ndarray:
    """Exact Jacobian d zdot / d z of a field from :func:`closed_loop_field` at the point ``z`` (7,)."""
    s = ca.SX.sym("z", f.size1_in(0))
    return np.array(ca.Function("J", [s], [ca.jacobian(f(s), s)])(np.asarray(z, dtype=float)), dtype=float)


@dataclass(frozen=True)
class ClosedLoopLyapunov:
    """Result of :func:`closed_loop_lyapunov`.

    Attributes
    ----------
    speed : float
        Forward speed [m/s].
    exponents : numpy.ndarray, shape (6,)
        Lyapunov exponents of the plant in the closed loop, descending [1/s] (the clock's exact 0 removed).
    spread : numpy.ndarray, shape (6,)
        Range of each running estimate over the second half of the averaging: a convergence measure [1/s].
    linear_real_parts : numpy.ndarray, shape (6,)
        Real parts of the eigenvalues of the closed loop linearised at the start point (upright, flat road,
        no saturation), descending [1/s]: what the exponents equal when the road does not act.
    spectrum : LyapunovSpectrum
        The full 7-exponent result, clock included.
    controller : str
    road : str
    """

    speed: float
    exponents: np.ndarray
    spread: np.ndarray
    linear_real_parts: np.ndarray
    spectrum: LyapunovSpectrum
    controller: str
    road: str

    @property
    def largest(self) -> float:
        """The largest exponent of the plant [1/s]; > 0 means chaos (or divergence), < 0 an attracting orbit."""
        return float(self.exponents[0])


def _real_modal_basis(A: np.ndarray) -> np.ndarray | None:
    """Columns v for real eigenvalues and [Re v, Im v] for complex pairs of A; None if ill-posed.

    In these coordinates a pair's block is [[s, w], [-w, s]], a rotation with decay, so a tangent vector in it
    keeps its norm up to exp(s t): Re v and Im v share one scale factor (the complex vector has unit norm).
    """
    lam, vec = np.linalg.eig(A)
    cols = []
    for i in np.argsort(-lam.real, kind="stable"):
        v = vec[:, i] / np.linalg.norm(vec[:, i])
        if lam[i].imag > 0:
            cols += [v.real, v.imag]
        elif lam[i].imag == 0:
            cols.append(v.real / np.linalg.norm(v.real))
    if len(cols) != A.shape[0]:
        return None
    T = np.column_stack(cols)
    if not np.all(np.isfinite(T)) or np.linalg.cond(T) > 1e10:
        return None
    return T


def _clock_index(values: np.ndarray) -> int:
    """Index of the clock's exponent: an exact 0 if there is one, else the value nearest 0."""
    v = np.asarray(values, dtype=float)
    exact = np.flatnonzero(v == 0.0)
    return int(exact[0]) if exact.size else int(np.argmin(np.abs(v)))


def closed_loop_lyapunov(problem: Problem, road: Road, speed: float, *, controller=None,
                         theta0_deg: float = 5.0, dt: float | None = None, t_transient: float = 0.0,
                         t_align: float = 20.0, t_total: float = 60.0, renorm_every: int = 20,
                         contact: str = "switching", jit: bool = True, modal: bool = True) -> ClosedLoopLyapunov:
    """Lyapunov exponents of the closed-loop Segway on a road (Benettin's method on :func:`closed_loop_field`).

    Parameters
    ----------
    problem : Problem
    road : Road
        Typically periodic (``Road.sine``): the forced closed loop then has a periodic attractor whose exponents
        are its Floquet exponents.
    speed : float
        Forward speed [m/s]; the reference moves at it and the run starts at it.
    controller : simulate.Controller or callable, optional
        A Controller, or a factory ``(problem, speed) -> Controller``; default the LQR
        (:func:`default_controller_factory`).
    theta0_deg : float, optional
        Initial pitch [deg] (default 5); the run starts on the road (:func:`start_state`).
    dt : float, optional
        RK4 step [s]; default 0.8 / (largest |eigenvalue| of the linearised closed loop) rounded down to two
        digits, at most 0.01 s, so that RK4 resolves the fastest (stiff) closed-loop pole to about 1 %.
    t_transient, t_align, t_total : float, optional
        Passed to :func:`lyapunov.lyapunov_exponents` [s] (defaults 0, 20, 60).
    renorm_every : int, optional
        RK4 steps between re-orthonormalisations (default 20).
    contact : {"switching", "smooth"}
        Tyre law.
    jit : bool, optional
        Compile the tangent RK4 step with gcc (default True; see :func:`lyapunov.lyapunov_exponents`).
    modal : bool, optional
        Integrate in the real modal coordinates of the closed loop linearised at upright (default True): the
        exponents are the same (they are invariant under a constant change of coordinates), but the estimates
        of lightly damped oscillatory modes converge like exp(-gap t) instead of 1/t. Falls back to the
        original coordinates when the modal basis is ill-conditioned.

    Returns
    -------
    ClosedLoopLyapunov
    """
    if controller is None:
        controller = default_controller_factory()
    ctrl = controller if isinstance(controller, Controller) else controller(problem, float(speed))
    f = closed_loop_field(problem, road, ctrl, contact=contact, parametric=True)
    z0 = np.array(start_state(road, float(speed), math.radians(theta0_deg)) + [0.0])
    # the linearisation at upright on a flat road, for the step and for reference
    g = closed_loop_field(problem, Road.flat(max(10.0, road.period)), ctrl, contact=contact, saturate=False)
    z_up = z0.copy()
    z_up[2] = 0.0
    lam = np.linalg.eigvals(closed_loop_jacobian(g, z_up))
    if dt is None:
        dt = min(0.01, 0.8 / max(1e-9, float(np.max(np.abs(lam)))))
        # two significant digits, rounded down, so that sweeps share one step (and one compiled stage)
        scale = 10.0 ** math.floor(math.log10(dt) - 1)
        dt = math.floor(dt / scale) * scale
    T = _real_modal_basis(closed_loop_jacobian(g, z_up)[:6, :6]) if modal else None
    V = None
    if T is not None:
        # exponents do not depend on a constant change of coordinates; orthonormalised in the closed loop's real
        # modal coordinates, the tangent frame of the linear part does not wobble and the estimates converge fast.
        # The clock keeps its own axis, so the subspace dt = 0 (the plant's tangent space) stays invariant.
        V = np.eye(7)
        V[:6, :6] = T
    spec = lyapunov_exponents(f, z0, dt=dt, t_transient=t_transient, t_total=t_total,
                              renorm_every=renorm_every, t_align=t_align, jit=jit,
                              p=np.zeros(0) if ctrl is None else ctrl.c, basis=V)
    clock = _clock_index(spec.exponents)
    half = np.delete(spec.history[spec.history.shape[0] // 2:], clock, axis=1)
    spread = np.ptp(half, axis=0)
    real = np.sort(lam.real)[::-1]
    return ClosedLoopLyapunov(speed=float(speed), exponents=np.delete(spec.exponents, clock), spread=spread,
                              linear_real_parts=np.delete(real, _clock_index(real)),
                              spectrum=spec, controller=getattr(ctrl, "name", "open loop"), road=road.label)
