"""Controllers for the closed loop, and the one start state every run begins from.

- ``Controller``: a static law, a CasADi Function ``(x, x_ref, c) -> u`` with its parameter vector ``c``,
  compiled into the closed loop (``Controller.loop_controller``: a ``sample.LoopController`` without a state);
  ``linear_feedback`` builds u = u_ref - K (x - x_ref) this way and ``pd_balance`` is the simple PD balance law.
- ``loop_controller``: any controller argument (None, a law, a CasADi Function or a Python callable of (t, x))
  as the closed loop's controller.
- ``start_state``: SPEC section 3a, the flat-road equilibrium plus the tilt, x0 = [0, 0, theta0, v, 0, 0]. Every
  road is faded in over its lead-in, so this state is an equilibrium of the road under the wheel at s = 0; no job
  builds its own start.
- ``Run``: one run of a batch (``simulate.simulate_batch``): speed, tilt, road index and scale, controller
  parameters; its start is ``start_state(speed, theta0)``. ``batch_runs`` builds the list (also importable
  from ``simulate``).

Units: SI (m, rad, s, N m); speeds in m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import casadi as ca
import numpy as np

from ._casadi import digest
from .problem import Problem
from .sample import NX, STEP_INPUTS, STEP_OUTPUTS, THETA, LoopController

__all__ = ["Controller", "Run", "batch_runs", "linear_feedback", "pd_balance", "loop_controller", "python_law",
           "start_state"]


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
        Controller parameters (None: the loop controller's own ``c``).
    config : dict
        Extra entries for the run's result ``config`` (seed, tag, ...).
    start : ndarray or None
        Another start state (6,) [SI] than ``start_state(speed, theta0)`` ((7,) on a slip plant; 6 entries there
        start the wheel rolling without slip).
    plant : ndarray or None
        This run's plant parameters (``model.params`` order, SI); None: the problem's. Only a loop built with
        ``plant_parameters`` takes them (``sample.build_loop``).
    seed : int
        The seed of the run's sensor noise (a loop with sensing: ``sensors.noise_stream``; a map sets its road
        seed).
    """

    speed: float
    theta0: float = 0.0
    road: int = 0
    scale: float = 1.0
    c: np.ndarray | None = None
    config: dict = field(default_factory=dict)
    start: np.ndarray | None = None
    plant: np.ndarray | None = None
    seed: int = 0

    def __post_init__(self):
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"Run.seed = {self.seed!r} is not allowed; expected an integer >= 0")
        for name in ("speed", "theta0", "scale"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating, np.integer)) and math.isfinite(value)):
                raise ValueError(f"Run.{name} = {value!r} is not allowed; expected a finite number")
        if not (isinstance(self.road, (int, np.integer)) and self.road >= 0):
            raise ValueError(f"Run.road = {self.road!r} is not allowed; expected an index >= 0")
        if self.start is not None:
            x0 = np.asarray(self.start, dtype=float).ravel()
            if x0.shape not in ((NX,), (NX + 1,)) or not np.all(np.isfinite(x0)):
                raise ValueError(f"Run.start = {self.start!r} is not allowed; expected 6 finite numbers (7 on a "
                                 "slip plant: the wheel's spin rate last)")
            object.__setattr__(self, "start", x0)

    @property
    def x0(self) -> np.ndarray:
        """The start state: ``start``, or ``[0, 0, theta0, speed, 0, 0]`` (m, m, rad, m/s, m/s, rad/s)."""
        return start_state(self.speed, self.theta0) if self.start is None else self.start.copy()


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


@dataclass(frozen=True)
class Controller:
    """A static law compiled into the closed loop: ``fn(x, x_ref, c) -> u_raw`` with parameters ``c``.

    The reference x_ref = [s0 + v t, 0, 0, v, 0, 0] is the closed loop's (``sample.reference``: the run's speed),
    never the law's own; the clip at the torque limits and the check of non-finite outputs are the loop's too.

    Attributes
    ----------
    fn : casadi.Function
        ``fn(x (6,) SI state, x_ref (6,), c) -> u (2,) [N m]``.
    c : ndarray
        Parameter vector (units as ``fn`` defines them).
    name : str
        Shown in results and summaries.
    """

    fn: ca.Function
    c: np.ndarray
    name: str

    def __call__(self, x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
        """u = fn(x, x_ref, c) [N m] (before the loop's clip)."""
        return np.asarray(self.fn(x, x_ref, self.c)).ravel()

    def loop_controller(self) -> LoopController:
        """This law as the closed loop's controller (no state of its own; ``c`` a run parameter)."""
        return _law(self.fn, np.asarray(self.c, float).ravel(), self.name)


def _step_symbols(nz: int, nc: int, cap: int, nx: int = NX):
    """The symbols of a ``LoopController.step``: z, x, x_ref, u_last, k, t, fault, theta, table, grid, active."""
    return [ca.MX.sym("z", nz), ca.MX.sym("x", nx), ca.MX.sym("x_ref", nx), ca.MX.sym("u_last", 2), ca.MX.sym("k"),
            ca.MX.sym("t"), ca.MX.sym("fault"), ca.MX.sym("theta", len(THETA) + max(1, nc)), ca.MX.sym("table", cap),
            ca.MX.sym("grid", 2), ca.MX.sym("active")]


def _law(fn: ca.Function, c: np.ndarray, name: str, keep=None, compilable: bool = True) -> LoopController:
    nc, nx = fn.size1_in(2), fn.size1_in(0)

    def make_step(cap: int) -> ca.Function:
        ins = _step_symbols(0, nc, cap, nx)
        z, x, xr, th = ins[0], ins[1], ins[2], ins[7]
        u = fn(x, xr, th[len(THETA):len(THETA) + nc]) if keep is None else fn(x, xr, ins[5])
        return ca.Function("law_step", ins, [z, u, ca.MX.zeros(0)], STEP_INPUTS, STEP_OUTPUTS)

    return LoopController(name=name, make_step=make_step, z0=np.zeros(0), c=c,
                          key=digest("law", fn.serialize() if keep is None else id(keep), nc), keep=keep,
                          compilable=compilable)


class _PythonLaw(ca.Callback):
    """A Python callable ``(t [s], x) -> u [N m]`` as a CasADi Function ``(x, x_ref, t) -> u`` (CasADi's VM only).

    An output that is not two numbers is returned as NaN: the loop counts it as a bad output (zero torque)."""

    def __init__(self, law: Callable):
        super().__init__()
        self.law = law
        self.construct("python_law", {})

    def get_n_in(self):
        return 3

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense((NX, 1) if i < 2 else (1, 1))

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(2, 1)

    def eval(self, arg):
        u = np.asarray(self.law(float(arg[2]), np.asarray(arg[0]).ravel()), dtype=float).ravel()
        return [ca.DM(u if u.shape == (2,) else np.full(2, np.nan))]


def python_law(law: Callable, name: str | None = None) -> LoopController:
    """A Python callable ``(t [s], x) -> u [N m]`` as the closed loop's controller (called once per sample)."""
    cb = _PythonLaw(law)
    return _law(cb, np.zeros(0), name or getattr(law, "__name__", "python callable"), keep=cb, compilable=False)


def _linear_feedback_fn(nx: int = NX) -> ca.Function:
    """u = c[2 nx:] - K (x - x_ref), K = reshape(c[:2 nx], 2, nx): the law's graph (one structure for every gain)."""
    x, xr, c = ca.SX.sym("x", nx), ca.SX.sym("x_ref", nx), ca.SX.sym("c", 2 * nx + 2)
    K = ca.reshape(c[:2 * nx], 2, nx)
    return ca.Function("linear_feedback", [x, xr, c], [c[2 * nx:] - K @ (x - xr)], ["x", "x_ref", "c"], ["u"])


def linear_feedback(K, *, u_ref=(0.0, 0.0), name: str = "linear feedback") -> Controller:
    """u = u_ref - K (x - x_ref) (x_ref: the loop's reference, upright at the run's speed); K is 2 x 6, or 2 x 7
    on a slip plant (the wheel's spin rate last)."""
    K = np.asarray(K, dtype=float)
    if K.shape not in ((2, 6), (2, 7)) or not np.all(np.isfinite(K)):
        raise ValueError(f"K has shape {K.shape}; expected a finite 2x6 (or 2x7, slip) gain matrix")
    return Controller(_linear_feedback_fn(K.shape[1]), np.concatenate([K.ravel(order="F"), np.asarray(u_ref, float)]),
                      name)


def pd_balance(problem: Problem, *, zeta: float = 1.0, bandwidth: float | None = None,
               speed_gain: float | None = None, name: str = "PD balance") -> Controller:
    """The simple PD balance law about upright at the run's speed (the default until an LQR is chosen).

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
    return linear_feedback(K, name=name)


def loop_controller(controller) -> LoopController:
    """Any controller argument as the closed loop's controller.

    Accepts None (open loop: zero torques), a ``LoopController``, a ``Controller``, a CasADi Function
    ``(t [s], x) -> u [N m]``, or a Python callable ``(t [s], x) -> u [N m]`` (run on CasADi's VM, called once per
    sample); anything else is a ValueError naming what is allowed.
    """
    if controller is None:
        return linear_feedback(np.zeros((2, NX)), name="open loop").loop_controller()
    if isinstance(controller, LoopController):
        return controller
    if isinstance(controller, Controller):
        return controller.loop_controller()
    if isinstance(controller, ca.Function):
        if controller.n_in() != 2:
            raise ValueError(f"controller Function {controller.name()!r} must take (t, x); wrap a law with "
                             "parameters as Controller(fn(x, x_ref, c), c, name)")
        x, xr, t = ca.SX.sym("x", NX), ca.SX.sym("x_ref", NX), ca.SX.sym("t")
        fn = ca.Function("ctrl", [x, xr, t], [controller(t, x)], ["x", "x_ref", "t"], ["u"])
        return _law(fn, np.zeros(0), controller.name(), keep=fn)
    if callable(controller):
        return python_law(controller)
    raise ValueError(f"controller = {controller!r} is not allowed; expected None, a Controller, a CasADi "
                     "Function (t, x) -> u, or a Python callable (t, x) -> u")
