"""CVODES over one held-input sample with the switching contact's events located (used by ``simulate``).

Within a segment the contact mode is fixed and the force law smooth (contact: the model's ``linear`` law
k delta + c delta_dot; flight: 0). The event g = min(delta, k delta + c delta_dot) = 0 is located by bisection
to 1e-12 of the sample and the integration restarts in the new mode. At most ``EVENT_CAP`` events are located
per sample; a sample that needs more is finished in its current mode and counted (``event_cap_hits``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .model import compression, contact_force, n_state, ode_force
from .problem import Problem
from .results import RunStatus
from .road import Road

__all__ = ["CvodesSampler", "EVENT_CAP"]

EVENT_CAP = 50  # contact events located per sample [-]


def _cvodes_pieces(problem: Problem, road: Road, rtol, atol):
    """Mode-fixed, time-scaled dynamics for CVODES, p = [u (2), mode, h]: dx/dtau = h f(x, u, mode F_lin).

    In contact (mode 1) the force is the model's ``linear`` law F_lin = k delta + c delta_dot, in flight
    (mode 0) zero; ``guard`` g = min(delta, F_lin) is positive exactly where the switching law is in contact.
    """
    x = ca.SX.sym("x", n_state(problem))
    p = ca.SX.sym("p", 4)
    rd = road.casadi_function()(x[0])
    delta, F_lin, xdot = _mode_fixed(problem, x, p[:2], rd, p[2])
    dae = {"x": x, "p": p, "ode": p[3] * xdot}
    opts = {"abstol": atol, "reltol": rtol, "max_num_steps": 100000}
    intg = ca.integrator("cvodes_sample", "cvodes", dae, 0.0, 1.0, opts)
    guard = ca.Function("guard", [x], [ca.fmin(delta, F_lin)])
    return intg, guard


def _mode_fixed(problem, x, u, rd, mode):
    """(delta, F_lin, xdot with the force mode * F_lin) from the model's Functions."""
    delta = compression(problem)(x, rd)[0]
    F_lin = contact_force(problem, "linear")(x, rd)
    return delta, F_lin, ode_force(problem)(x, u, rd, mode * F_lin)


class CvodesSampler:
    """One CVODES sample at a time, with contact events located by bisection (module notes).

    Parameters
    ----------
    problem : Problem
    road : Road
    h : float
        Sample time [s].
    rtol, atol : float
        CVODES tolerances (dimensionless; atol in SI state units).
    """

    def __init__(self, problem, road, h, rtol, atol):
        self.intg, self.guard = _cvodes_pieces(problem, road, rtol, atol)
        self.h = h
        self.stats = {"events": 0, "integrator_calls": 0, "event_cap_hits": 0}

    def _integrate(self, x, u, mode, dur):
        self.stats["integrator_calls"] += 1
        return self.intg(x0=x, p=np.r_[u, mode, dur])["xf"].full().ravel()

    def _in_mode(self, x, mode) -> bool:
        return (float(self.guard(x)) > 0) == (mode > 0.5)

    def _event(self, xs, u, mode, left):
        """Bisect the first mode change within ``left`` [s]; returns (state just after it, time to it)."""
        lo, hi = 0.0, left
        while hi - lo > 1e-12 * self.h:
            mid = 0.5 * (lo + hi)
            if self._in_mode(self._integrate(xs, u, mode, mid), mode):
                lo = mid
            else:
                hi = mid
        return self._integrate(xs, u, mode, hi), hi

    def sample(self, x, u) -> tuple[np.ndarray, RunStatus]:
        """Integrate one sample from ``x`` (SI) with ``u`` [N m] held; (state after it, COMPLETED or
        INTEGRATOR_FAILED). Counts events and event-cap hits in ``stats``."""
        xs, left = x.copy(), self.h
        try:
            for _ in range(EVENT_CAP):
                mode = 1.0 if float(self.guard(xs)) > 0 else 0.0
                xe = self._integrate(xs, u, mode, left)
                if self._in_mode(xe, mode):
                    return xe, RunStatus.COMPLETED
                xs, dur = self._event(xs, u, mode, left)
                left -= dur
                self.stats["events"] += 1
                if left <= 1e-12 * self.h:
                    return xs, RunStatus.COMPLETED
            # more events than the cap: finish the sample in its current mode, and count it
            self.stats["event_cap_hits"] += 1
            return self._integrate(xs, u, 1.0 if float(self.guard(xs)) > 0 else 0.0, left), RunStatus.COMPLETED
        except RuntimeError:
            return xs, RunStatus.INTEGRATOR_FAILED
