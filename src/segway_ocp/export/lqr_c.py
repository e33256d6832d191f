"""The LQR as standalone C: u = clip(u_ref - K (x - x_ref(t))), with a closed loop on a recorded road.

x_ref(t) = [s0 + v t, 0, 0, v, 0, 0] (``sample.reference``: upright, moving at the design speed v). The gain is
in the header as a column-major initialiser (``SEGWAY_K``); the step is CasADi's code generation of the law
(``controllers.linear_feedback``) and the loop's input rule (``sample.input_rule``: the clip at the bounds); the
closed loop is the simulator's own sample (``sample.Loop.export_function``) on the recorded road.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from ..controllers import Run
from ..loop import road_table
from ..model import n_state
from ..lqr import LQRDesign, design_dlqr, design_lqr
from ..problem import Problem
from ..road import Road
from ..sample import build_loop, input_rule, reference, reference_radius
from .codegen import ExportMeta, export_c

__all__ = ["export_lqr", "lqr_step_function", "u_max"]

STATE_DOC = "state [x, y, theta, xdot, ydot, thetadot] (m, m, rad, m/s, m/s, rad/s)"


def u_max(problem: Problem) -> np.ndarray:
    """Input bounds [tau_max, tau_w_max] [N m] (``problem.limits.u_max``)."""
    return np.asarray(problem.limits.u_max, dtype=float)


def lqr_step_function(problem: Problem, design: LQRDesign) -> ca.Function:
    """``lqr_step(t, x[nx]) -> u[2]``: the design's feedback at x_ref(t) (its speed), clipped at the bounds; nx the
    plant's state size (6, or 7 with slip: x_ref then carries the rolling wheel's spin rate v / r)."""
    ctrl = design.controller()
    t = ca.SX.sym("t")
    nx = n_state(problem)
    x = ca.SX.sym("x", nx)
    u_raw = ctrl.fn(x, reference(t, float(design.speed), r=reference_radius(problem)), ctrl.c)
    u = input_rule(problem)(u_raw, ca.DM.zeros(2), ca.DM.zeros(2), 0, x)[0]
    return ca.Function("lqr_step", [t, x], [u], ["t", "x"], ["u"])


def export_lqr(problem: Problem, speed: float, out_dir, dt: float, *, road: Road | None = None, n_sub: int = 1,
               discrete: bool = False, contact: str = "switching", design: LQRDesign | None = None,
               theta0: float = 0.0, duration: float = 10.0, compute_delay: int = 0, reference=None,
               sensing=None, seed: int = 0) -> Path:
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
    compute_delay : {0, 1}
        Samples between the state an input is computed from and the sample it is applied in (as the run's).
    reference : (n, 2) array, optional
        The inputs [N m] the Python run of this loop applied (``SimResult.u[:, :n].T``): ``make run`` prints
        the C loop's agreement with them (``codegen.export_c``).
    sensing, seed : sensors.Sensing or None, int
        The loop's controller acts on the EKF's estimate (exported with it), the run's noise of ``seed``
        embedded (``sample.Loop.export_function``).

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
    tab = road_table([road])
    run = Run(speed=float(design.speed), theta0=float(theta0), seed=int(seed))
    sample = build_loop(problem, design.controller().loop_controller(), capacity=tab.capacity, plant_dt=dt / n_sub,
                        n_steps=n_sub, contact=contact, jit=False, sensing=sensing)
    loop = sample.export_function(tab, run, name="lqr_loop", delay=int(compute_delay),
                                  samples=int(round(duration / dt)))
    lim = u_max(problem)
    meta = ExportMeta(
        dt=dt, u_max=tuple(lim),
        description=(f"LQR of problem {problem.name!r} designed at {design.speed:g} m/s "
                     f"({'discrete, dt = %g s' % design.dt if design.dt else 'continuous'}): "
                     "u = clip(u_ref - K (x - x_ref(t)), -u_max, u_max), x_ref(t) = [s0 + v t, 0, 0, v, 0, 0], "
                     "s0 = SEGWAY_S0, v = SEGWAY_SPEED, u_ref = SEGWAY_U_REF, K = SEGWAY_K (2 x 6)."),
        docs={"t": "time since the reference started at s0 [s]", "x": STATE_DOC,
              "u": "inputs [tau, tau_w] [N m], saturated at the bounds",
              "z": "loop state [x (6), alive, u_last (2), u_pending (2)] (segway_ocp.sample)",
              "k": "sample index; t = k SEGWAY_DT",
              "z_next": "loop state one sample later (plant: RK4 over the recorded road; guards)",
              "y": "[x_(k+1) (6); u_k (2)]: the state after the sample and the input applied over it"},
        constants={"K": design.K, "SPEED": float(design.speed), "S0": 0.0, "U_REF": np.zeros(2),
                   "N_SUB": int(n_sub)},
        loop_doc=f"z = the simulator's loop state; the plant integrates {n_sub} RK4 step(s) of {dt / n_sub:g} s "
                 f"per sample on road {road.label!r}; start from [0, 0, theta0, v, 0, 0] = start_state(v, theta0).")
    return export_c(step, out_dir, meta=meta, loop=loop, z0=sample.start(run), samples=int(round(duration / dt)),
                    reference=reference, u_offset=sample.nx)
