"""The LQR as standalone C: u = clip(u_ref - K (x - x_ref(t))), with a closed loop on a recorded road.

x_ref(t) = [s0 + v t, 0, 0, v, 0, 0] (upright, moving at the design speed v). The gain is in the header as a
column-major initialiser (``SEGWAY_K``), and the step is CasADi's code generation of the same Function the
simulator compiles into its loop (``controllers.linear_feedback``), saturated at the problem's bounds.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from ..controllers import start_state
from ..lqr import LQRDesign, design_dlqr, design_lqr
from ..problem import Problem
from ..road import Road
from ..simulate import plant_step
from .codegen import ExportMeta, export_c

__all__ = ["export_lqr", "lqr_step_function", "lqr_loop_function", "u_max"]

STATE_DOC = "state [x, y, theta, xdot, ydot, thetadot] (m, m, rad, m/s, m/s, rad/s)"


def u_max(problem: Problem) -> np.ndarray:
    """Input bounds [tau_max, tau_w_max] [N m] (``problem.limits.u_max``)."""
    return np.asarray(problem.limits.u_max, dtype=float)


def lqr_step_function(problem: Problem, design: LQRDesign) -> ca.Function:
    """``lqr_step(t, x[6]) -> u[2]``: the design's feedback saturated at the problem's bounds."""
    ctrl = design.controller()
    lim = u_max(problem)
    t = ca.SX.sym("t")
    x = ca.SX.sym("x", 6)
    u = ca.fmin(ca.fmax(ctrl.fn(t, x, ctrl.c), -lim), lim)
    return ca.Function("lqr_step", [t, x], [u], ["t", "x"], ["u"])


def lqr_loop_function(step: ca.Function, plant: ca.Function, dt: float) -> ca.Function:
    """``lqr_loop(z = x[6], k) -> (z_next, y = [x; u])``: sample k at t = k dt [s] of the closed loop."""
    z = ca.SX.sym("z", 6)
    k = ca.SX.sym("k")
    u = step(k * dt, z)
    return ca.Function("lqr_loop", [z, k], [plant(z, u), ca.vertcat(z, u)], ["z", "k"], ["z_next", "y"])


def export_lqr(problem: Problem, speed: float, out_dir, dt: float, *, road: Road | None = None, n_sub: int = 1,
               discrete: bool = False, contact: str = "switching", design: LQRDesign | None = None,
               theta0: float = 0.0, duration: float = 10.0) -> Path:
    """Export the LQR at ``speed`` [m/s] as C, with a closed loop over ``road`` sampled every ``dt`` [s].

    Parameters
    ----------
    problem : Problem
    speed : float
        Design and reference speed [m/s].
    out_dir : path
        Folder to write (``codegen.export_c``).
    dt : float
        Controller sample time [s]; the plant in the driver's loop takes ``n_sub`` RK4 steps per sample,
        as ``simulate.simulate(dt=dt / n_sub, n_sub=n_sub)`` does.
    road : Road, optional
        The road the driver's closed loop runs over (default: flat).
    discrete : bool
        Use the discrete design at ``dt`` (``design_dlqr``) instead of the continuous one.
    design : LQRDesign, optional
        A design to export as is (``speed`` and ``discrete`` are then ignored for the gain).
    theta0, duration : float
        Start tilt [rad] of the loop's ``z0.bin`` (``start_state(speed, theta0)``) and the simulated time [s]
        of ``make run``.

    Returns
    -------
    Path
        ``out_dir``; ``make -C out_dir run`` runs the loop from ``z0.bin`` and writes ``y = [x_k; u_k]`` per
        sample to ``y.bin`` (the simulator's ``res.x[:, k]``, ``res.u[:, k]``).
    """
    if design is None:
        design = design_dlqr(problem, dt, speed) if discrete else design_lqr(problem, speed)
    road = Road.flat(100.0) if road is None else road
    step = lqr_step_function(problem, design)
    plant = plant_step(problem, road, dt / n_sub, n_sub, contact=contact, jit=False)
    loop = lqr_loop_function(step, plant, dt)
    lim = u_max(problem)
    meta = ExportMeta(
        dt=dt, u_max=tuple(lim),
        description=(f"LQR of problem {problem.name!r} designed at {design.speed:g} m/s "
                     f"({'discrete, dt = %g s' % design.dt if design.dt else 'continuous'}): "
                     "u = clip(u_ref - K (x - x_ref(t)), -u_max, u_max), x_ref(t) = [s0 + v t, 0, 0, v, 0, 0], "
                     "s0 = SEGWAY_S0, v = SEGWAY_SPEED, u_ref = SEGWAY_U_REF, K = SEGWAY_K (2 x 6)."),
        docs={"t": "time since the reference started at s0 [s]", "x": STATE_DOC,
              "u": "inputs [tau, tau_w] [N m], saturated at the bounds",
              "z": STATE_DOC, "k": "sample index; t = k SEGWAY_DT",
              "z_next": "state one sample later (plant: RK4 on the switching contact over the recorded road)",
              "y": "[x_k (6); u_k (2)]: the state at the sample and the input applied over it"},
        constants={"K": design.K, "SPEED": float(design.speed), "S0": 0.0, "U_REF": np.zeros(2),
                   "N_SUB": int(n_sub)},
        loop_doc=f"z = x (6); the plant integrates {n_sub} RK4 step(s) of {dt / n_sub:g} s per sample on road "
                 f"{road.label!r}; start from the state [0, 0, theta0, v, 0, 0] = start_state(v, theta0).")
    return export_c(step, out_dir, meta=meta, loop=loop, z0=start_state(speed, theta0),
                    samples=int(round(duration / dt)))
