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
thetadot) minus the damper's loss plus the power of the road pushing the tyre. That last term is the seed's
``road_force = "vertical"`` law; with ``"gradient"`` the tyre force also acts on x (-F_c yr') and cancels it, so
the road does no work (SPEC section 2a). The dynamics f follow ``problem.contact.road_force``.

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

**Stability indicator.** For speed v and perturbation Delta: the reference run starts upright at SPEC section
3a's start state (``controllers.start_state``: x0 = [0, 0, 0, v, 0, 0], the road faded in over its lead-in; at
theta = 0 the road cannot excite pitch, so it stays upright exactly), the perturbed run from the pitch
theta0 + Delta dtheta (default 5 +- 2.5 deg). The indicator is the finite-time growth rate of the perturbation
amplitude,

    sigma(v, Delta) = 1/2 d/dt ln E_p,   the least-squares slope over the window [t_start, duration],

in 1/s: negative when perturbations decay, positive when they grow; its zero crossings in v are critical speeds.
The window starts after the fast transient (default: the second half of the run), so sigma estimates the
slowest decay rate the perturbation excites. ``mean_rate`` = ln(E_p(T) / E_p(0)) / (2 T) is the whole-run
average, transient included.

The closed loop as an autonomous field and its Lyapunov exponents are in ``analysis.closed_loop`` (re-exported
here).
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
from ..simulate import simulate_batch
from ..controllers import batch_runs
from .closed_loop import (ClosedLoopLyapunov, closed_loop_field, closed_loop_jacobian, closed_loop_lyapunov,
                          default_controller_factory, speed_controllers)

__all__ = ["energy_rate_function", "LyapunovTrace", "lyapunov_function", "upright_mass_matrix",
           "perturbation_energy", "growth_rate", "sign_changes", "default_controller_factory",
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
    speeds, deltas, pitches, t_start = _check_indicator_args(problem, speeds, deltas, theta0_deg, dtheta_deg,
                                                             duration, t_start)
    base, ctrls = speed_controllers(problem, speeds, controller)

    def batch(theta0):
        return simulate_batch(problem, [road], duration=duration, dt=dt, controller=base, progress=progress,
                              runs=batch_runs(speeds, theta0=theta0, controllers=ctrls))

    M0 = upright_mass_matrix(problem)
    reference = batch(0.0)
    shape = (deltas.size, speeds.size)
    out = {k: np.full(shape, np.nan) for k in ("sigma", "mean_rate", "vdot_max", "vdot_positive_fraction",
                                               "energy_injected", "max_abs_dy")}
    fell = np.zeros(shape, dtype=bool)
    kept = {"reference": reference} if keep_results else {}
    for i, th in enumerate(np.radians(pitches)):
        runs = batch(float(th))
        for j, (res, ref) in enumerate(zip(runs, reference)):
            fell[i, j] = res.fell
            for k, val in _perturbation_numbers(problem, res, ref, M0, t_start, vdot_every).items():
                out[k][i, j] = val
        if keep_results:
            kept[float(deltas[i])] = runs
    crossings = tuple(sign_changes(speeds, out["sigma"][i]) for i in range(deltas.size))
    name = "open loop" if base is None else base.name
    return StabilityIndicator(speeds=speeds, deltas=deltas, theta0_deg=pitches, crossings=crossings, fell=fell,
                              controller=name, road=road.label, duration=float(duration), t_start=t_start,
                              results=kept, **out)


def _perturbation_numbers(problem, res, ref, M0, t_start, vdot_every) -> dict:
    """sigma, mean rate, dV/dt figures and max |dy| of one perturbed run against its reference."""
    n = min(res.t.size, ref.t.size)
    E = perturbation_energy(problem, res.x[:, :n] - ref.x[:, :n], M0=M0)
    t = res.t[:n]
    mean_rate = math.log(E[-1] / E[0]) / (2.0 * t[-1]) if E[0] > 0 and E[-1] > 0 and t[-1] > 0 else math.nan
    tr = lyapunov_function(problem, res, every=vdot_every)
    return {"sigma": growth_rate(t, E, t_start=min(t_start, t[-1] * 0.5)), "mean_rate": mean_rate,
            "max_abs_dy": float(np.max(np.abs(res.x[1, :n] - ref.x[1, :n]))), "vdot_max": float(np.max(tr.Vdot)),
            "vdot_positive_fraction": tr.positive_fraction, "energy_injected": tr.energy_injected}


def _check_indicator_args(problem, speeds, deltas, theta0_deg, dtheta_deg, duration, t_start):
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
    return speeds, deltas, pitches, t_start
