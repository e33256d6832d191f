"""Controllers for the closed loop, and the one start state every run begins from.

- ``Controller``: a CasADi Function ``(t, x, c) -> u`` with its parameter vector ``c``, compiled into the
  simulation loop; ``linear_feedback`` builds u = u_ref - K (x - x_ref(t)) this way and ``pd_balance`` is the
  simple PD balance law.
- ``start_state``: SPEC section 3a, the flat-road equilibrium plus the tilt, x0 = [0, 0, theta0, v, 0, 0]. Every
  road is faded in over its lead-in, so this state is an equilibrium of the road under the wheel at s = 0; no job
  builds its own start.
- ``Run``: one run of a batch (``simulate.simulate_batch``): speed, tilt, road index and scale, controller
  parameters; its start is ``start_state(speed, theta0)``. ``batch_runs`` builds the list (also importable
  from ``simulate``).

Units: SI (m, rad, s, N m); speeds in m/s.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Callable

import casadi as ca
import numpy as np

from .problem import Problem

__all__ = ["Controller", "Run", "batch_runs", "as_run", "linear_feedback", "pd_balance", "as_controller",
           "start_state", "run_arrays"]


def start_state(speed: float = 0.0, theta0: float = 0.0) -> np.ndarray:
    """The start of every run (SPEC section 3a): ``[0, 0, theta0, speed, 0, 0]``.

    Parameters
    ----------
    speed : float
        Forward speed [m/s].
    theta0 : float
        Initial pitch [rad] (the disturbance to reject).

    Returns
    -------
    ndarray (6,)
        The state ``[x, y, theta, xdot, ydot, thetadot]`` (m, m, rad, m/s, m/s, rad/s).
    """
    if not (math.isfinite(speed) and math.isfinite(theta0)):
        raise ValueError(f"speed = {speed!r}, theta0 = {theta0!r} are not allowed; expected finite numbers")
    return np.array([0.0, 0.0, float(theta0), float(speed), 0.0, 0.0])


@dataclass(frozen=True, eq=False)
class Run:
    """One run of a batch, starting at ``start_state(speed, theta0)`` (SPEC section 3a).

    Attributes
    ----------
    speed : float
        Reference and initial forward speed [m/s].
    theta0 : float
        Initial pitch [rad].
    road : int
        Index into the batch's roads.
    scale : float
        Height factor applied to that road (dimensionless; 0 is a flat road).
    c : ndarray or None
        Controller parameters (None: the batch controller's own ``c``).
    config : dict
        Extra entries for the run's result ``config`` (seed, tag, ...).
    """

    speed: float
    theta0: float = 0.0
    road: int = 0
    scale: float = 1.0
    c: np.ndarray | None = None
    config: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("speed", "theta0", "scale"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating, np.integer)) and math.isfinite(value)):
                raise ValueError(f"Run.{name} = {value!r} is not allowed; expected a finite number")
        if not (isinstance(self.road, (int, np.integer)) and self.road >= 0):
            raise ValueError(f"Run.road = {self.road!r} is not allowed; expected an index >= 0")

    @property
    def x0(self) -> np.ndarray:
        """The start state ``[0, 0, theta0, speed, 0, 0]`` (m, m, rad, m/s, m/s, rad/s)."""
        return start_state(self.speed, self.theta0)


def batch_runs(speeds, *, theta0=0.0, controllers=None, road=0, scale=1.0, config=None) -> list[Run]:
    """The run list of ``simulate.simulate_batch``: one ``Run`` per speed, each starting at ``start_state``.

    Every argument but ``speeds`` is either one value for all runs or a sequence with one value per run.

    Parameters
    ----------
    speeds : sequence of float
        Forward speeds [m/s].
    theta0 : float or sequence
        Initial pitch [rad].
    controllers : None or sequence of Controller (or None entries)
        Per run, the controller whose parameters ``c`` the run uses (None: the batch controller's own).
    road : int or sequence of int
        Index into the batch's roads.
    scale : float or sequence
        Road height factor (dimensionless).
    config : dict or sequence of dict
        Extra result ``config`` entries per run.

    Returns
    -------
    list of Run
    """
    speeds = [float(v) for v in np.atleast_1d(np.asarray(speeds, dtype=float))]
    n = len(speeds)

    def per_run(value, name):
        if isinstance(value, (list, tuple, np.ndarray)):
            if len(value) != n:
                raise ValueError(f"{name} has {len(value)} entries; expected one per speed ({n})")
            return list(value)
        return [value] * n

    th, ctrls, rd, sc = (per_run(theta0, "theta0"), per_run(controllers, "controllers"), per_run(road, "road"),
                         per_run(scale, "scale"))
    cfg = per_run(config if config is not None else {}, "config")
    return [Run(speed=v, theta0=float(a), road=int(j), scale=float(s), c=None if c is None else np.asarray(c.c),
                config=dict(g)) for v, a, c, j, s, g in zip(speeds, th, ctrls, rd, sc, cfg)]


def as_run(r) -> Run:
    """A ``Run``; old-style dicts (``road``, ``scale``, ``speed``, ``x0``, ``c``, ``config``) still work."""
    if isinstance(r, Run):
        return r
    if not isinstance(r, dict):
        raise ValueError(f"run = {r!r} is not allowed; expected a controllers.Run (see simulate.batch_runs)")
    return Run(speed=float(r.get("speed", 0.0)), theta0=float(r["x0"][2]) if "x0" in r else 0.0,
               road=int(r.get("road", 0)), scale=float(r.get("scale", 1.0)),
               c=None if r.get("c") is None else np.asarray(r["c"]), config=dict(r.get("config", {})))


@dataclass(frozen=True)
class Controller:
    """A controller compiled into the simulation loop: ``fn(t, x, c) -> u_raw`` with parameters ``c``.

    Attributes
    ----------
    fn : casadi.Function
        ``fn(t [s], x (6,) SI state, c) -> u (2,) [N m]``.
    c : ndarray
        Parameter vector (units as ``fn`` defines them).
    name : str
        Shown in results and summaries.
    """

    fn: ca.Function
    c: np.ndarray
    name: str

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        """u = fn(t, x, c) [N m] at time ``t`` [s] and state ``x`` (SI)."""
        return np.asarray(self.fn(t, x, self.c)).ravel()


@functools.cache
def _linear_feedback_fn() -> ca.Function:
    t = ca.SX.sym("t")
    x = ca.SX.sym("x", 6)
    c = ca.SX.sym("c", 16)
    K = ca.reshape(c[:12], 2, 6)
    v, s0 = c[12], c[13]
    uref = c[14:16]
    xref = ca.vertcat(s0 + v * t, 0, 0, v, 0, 0)
    return ca.Function("linear_feedback", [t, x, c], [uref - K @ (x - xref)], ["t", "x", "c"], ["u"])


def linear_feedback(K, speed: float = 0.0, *, x0: float = 0.0, u_ref=(0.0, 0.0),
                    name: str = "linear feedback") -> Controller:
    """u = u_ref - K (x - x_ref(t)) with x_ref = [x0 + v t, 0, 0, v, 0, 0] (upright, moving at ``speed`` m/s)."""
    K = np.asarray(K, dtype=float)
    if K.shape != (2, 6) or not np.all(np.isfinite(K)):
        raise ValueError(f"K has shape {K.shape}; expected a finite 2x6 gain matrix")
    c = np.concatenate([K.ravel(order="F"), [speed, x0], np.asarray(u_ref, float)])
    return Controller(_linear_feedback_fn(), c, name)


def pd_balance(problem: Problem, speed: float = 0.0, *, zeta: float = 1.0, bandwidth: float | None = None,
               speed_gain: float | None = None) -> Controller:
    """The simple PD balance law about upright at ``speed`` [m/s] (the default until an LQR is chosen).

    tau = -(Kp theta + Kd thetadot) balances the body directly: with the pitch inertia J = m L^2 and the
    gravity stiffness m g L it places the pitch poles at -zeta*wb +- ... for Kp = m g L + J wb^2 and
    Kd = 2 zeta J wb (wb = ``bandwidth`` rad/s, default 2.5 x the open-loop pitch pole sqrt(g/L)).
    tau_w = -Kv r (xdot - v) holds the speed (Kv = ``speed_gain``, default (m + mw) / 0.5 s, i.e. a 0.5 s
    time constant); the reaction -tau_w on the body is rejected by the pitch loop. ``zeta`` is dimensionless,
    ``bandwidth`` in [rad/s], ``speed_gain`` in [N s/m].
    """
    v = problem.vehicle
    J = v.m * v.L**2
    wb = 2.5 * math.sqrt(v.g / v.L) if bandwidth is None else bandwidth
    kp = v.m * v.g * v.L + J * wb**2
    kd = 2 * zeta * J * wb
    kv = (v.m + v.mw) / 0.5 if speed_gain is None else speed_gain
    K = np.zeros((2, 6))
    K[0, 2], K[0, 5] = kp, kd
    K[1, 3] = kv * v.r
    return linear_feedback(K, speed, name="PD balance")


def as_controller(controller) -> tuple[Controller | None, Callable | None]:
    """Sort a controller argument into (compiled Controller or None, Python callable or None).

    Accepts None (open loop), a ``Controller``, a CasADi Function ``(t [s], x) -> u [N m]``, or a Python
    callable ``(t [s], x) -> u [N m]``; anything else is a ValueError naming what is allowed.
    """
    if controller is None:
        return None, None
    if isinstance(controller, Controller):
        return controller, None
    if isinstance(controller, ca.Function):
        if controller.n_in() == 2:
            t = ca.SX.sym("t")
            x = ca.SX.sym("x", 6)
            c = ca.SX.sym("c", 0)
            fn = ca.Function("ctrl", [t, x, c], [controller(t, x)], ["t", "x", "c"], ["u"])
            return Controller(fn, np.zeros(0), controller.name()), None
        if controller.n_in() == 3:
            raise ValueError("a 3-input CasADi controller needs its parameters: wrap it as Controller(fn, c, name)")
        raise ValueError(f"controller Function {controller.name()!r} must take (t, x) or (t, x, c)")
    if callable(controller):
        return None, controller
    raise ValueError(f"controller = {controller!r} is not allowed; expected None, a Controller, a CasADi "
                     "Function (t, x) -> u, or a Python callable (t, x) -> u")


def run_arrays(runs: list, raw: list, controller):
    """Initial augmented states [x; 1] (7, nr) [SI], controller parameters (nc, nr) and [road, scale] (2, nr) of
    the ``Run`` s (``raw``: what the caller gave, an old-style dict may still carry its own x0)."""
    nr = len(runs)
    nc = 0 if controller is None else controller.c.size
    XA = np.zeros((7, nr))
    C = np.zeros((max(1, nc), nr))
    P = np.zeros((2, nr))
    for i, (r, orig) in enumerate(zip(runs, raw)):
        # an old-style dict may still give its own x0: kept for the transition, SPEC 3a's start otherwise
        XA[:6, i] = orig["x0"] if isinstance(orig, dict) and "x0" in orig else r.x0
        XA[6, i] = 1.0
        if nc:
            C[:, i] = controller.c if r.c is None else r.c
        P[:, i] = [r.road, r.scale]
    return XA, C, P
