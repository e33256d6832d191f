"""The closed loop of the vehicle as an autonomous vector field, its Lyapunov exponents, and the LQR for sweeps.

**Closed loop as an autonomous field.** ``closed_loop_field`` appends the clock t to the state:
z = [x, y, theta, xdot, ydot, thetadot, t], zdot = [f(x, sat(u(t, x)), road(x)), 1], so a controller with a
moving reference and a road read at the wheel position give an autonomous vector field for
``lyapunov.lyapunov_exponents``. The clock's tangent direction is invariant (its component obeys d(dt)/dt = 0),
so one exponent is exactly 0; ``closed_loop_lyapunov`` removes it and returns the six exponents of the plant.
It orthonormalises the tangent frame in the real modal coordinates of the closed loop linearised at upright:
the exponents do not change, but those of lightly damped oscillatory modes (the ``paper`` problem's tyre mode,
damping ratio 0.8 %) converge in seconds instead of like 1/t.

**Controllers for sweeps.** ``default_controller_factory`` gives ``(problem, speed) -> Controller``, the LQR of
``lqr.design_lqr``; ``speed_controllers`` builds one per speed and checks they share one compiled structure.

Every run starts at ``controllers.start_state`` (SPEC section 3a). Units: SI; speeds in m/s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import casadi as ca
import numpy as np

from .._casadi import BoundedCache, digest
from ..controllers import Controller, linear_feedback, start_state
from ..linear import linearize
from ..lqr import design_lqr
from ..model import ode
from ..problem import Problem
from ..road import Road
from ..sample import reference
from .lyapunov import LyapunovSpectrum, lyapunov_exponents

__all__ = ["default_controller_factory", "speed_controllers", "closed_loop_field", "closed_loop_jacobian",
           "ClosedLoopLyapunov", "closed_loop_lyapunov"]


def default_controller_factory() -> Callable:
    """``(problem, speed) -> Controller``: the LQR of ``lqr.design_lqr``.

    The LQR gain is designed once per distinct linearisation: ``linear.linearize`` gives A and B independent of
    the speed (only the road matrix E depends on it), so one ``design_lqr`` serves a whole sweep, and each speed
    gets ``linear_feedback(K)``, the controller ``lqr.lqr_controller(problem, speed)`` returns.
    """
    gains = BoundedCache(16)

    def lqr(problem: Problem, speed: float):
        lin = linearize(problem, speed)
        key = digest(lin.A, lin.B, repr(problem.lqr))
        return linear_feedback(gains.get(key, lambda: design_lqr(problem, speed).K), name="LQR")

    return lqr


def speed_controllers(problem: Problem, speeds, controller) -> tuple[Controller | None, list]:
    """One controller per speed [m/s] from a factory ``(problem, speed) -> Controller`` (default the LQR).

    Returns ``(base, controllers)``: the shared structure (its Function is compiled once into a batch) and the
    per-speed controllers, whose parameters ``c`` differ; ``(None, [None, ...])`` for the open loop.
    """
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


# ----------------------------------------------------------------------------------------------------------------
# the closed loop as an autonomous vector field, and its Lyapunov exponents

def closed_loop_field(problem: Problem, road: Road, controller=None, *, speed: float = 0.0,
                      contact: str = "switching", saturate: bool = True, parametric: bool = False) -> ca.Function:
    """The continuous-time closed loop with the clock as a state: an autonomous field for Lyapunov exponents.

    Parameters
    ----------
    problem : Problem
    road : Road
        Read at the wheel position x (``Road.casadi_function``, periodic).
    controller : controllers.Controller, optional
        u = controller.fn(x, x_ref(t), c), evaluated continuously (no sample-and-hold); None: zero torques.
    speed : float
        Reference speed [m/s] of x_ref(t) (``sample.reference``).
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
        u = controller.fn(x, reference(t, speed), c)
    if saturate:
        lim = problem.limits.u_max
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
        Initial pitch [deg] (default 5); the run starts on the road (``controllers.start_state``).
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
    f = closed_loop_field(problem, road, ctrl, speed=float(speed), contact=contact, parametric=True)
    z0 = np.append(start_state(float(speed), math.radians(theta0_deg)), 0.0)
    # the linearisation at upright on a flat road, for the step and for reference
    g = closed_loop_field(problem, Road.flat(max(10.0, road.period)), ctrl, speed=float(speed), contact=contact,
                          saturate=False)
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
