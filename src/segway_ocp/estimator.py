"""An extended Kalman filter of the vehicle from its IMU and wheel encoder (SPEC section 8, issue 20 item 2),
written with the model's CasADi functions.

The filter's state is the plant's state without the position, plus the gyro's bias::

    xi = [y, theta, xdot, ydot, thetadot, (omega: slip), b_g]

(the position is not observable from these sensors: the caller integrates xdot's estimate for it, dead
reckoning, and reads the road at that position). The model of one sample of ``dt`` is the NMPC's shooting map
(``shooting.stage_functions``: the smooth-contact ``model.ode``, ``n_sub`` RK4 steps with the slip problem's
micro steps, the road held at each step's midpoint) and its exact Jacobian; the bias is constant (its random walk
is in Q). The measurements::

    z = [gyro: thetadot + b_g,  accelerometer: f_body (2, ``sensors.imu``),  encoder rate: phi_rel_dot]

with phi_rel_dot = xdot / r - thetadot (rolling) or omega - thetadot (slip): the wheel's rate relative to the
body, which the encoder's count difference over a sample gives (its quantisation, uniform over one count at
each end, has the variance q^2 / (6 dt^2) with q = 2 pi / counts; the difference is the sample's mean rate,
taken here as the rate at the sample: an approximation of order dt).

``predict`` propagates with the map's exact Jacobian (CasADi), ``update`` is the Joseph-form correction and
returns the normalised innovation squared. Not yet in the closed loop (the one sample, SPEC section 9): that is
the next step of issue 20.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .model import n_state
from .problem import Problem
from .sensors import Sensing, imu
from .shooting import micro_steps, stage_functions

__all__ = ["EKF", "ekf", "measurement_noise", "NZ"]

NZ = 4  #: measurements: gyro, accelerometer (2), encoder rate


@dataclass(frozen=True, eq=False)
class EKF:
    """The filter's CasADi Functions for one problem, sensor set and sample time.

    Attributes
    ----------
    predict : casadi.Function
        ``predict(xi, P, u, road[2 x n_sub], Q) -> (xi_pred, P_pred)``: one sample ahead.
    update : casadi.Function
        ``update(xi, P, u, road[2], z, R) -> (xi_new, P_new, nis)``: the correction by the measurements z (``NZ``).
    measure : casadi.Function
        ``measure(xi, u, road[2]) -> z``: the measurements the model predicts (no noise).
    step : casadi.Function
        ``step(xi, u, road[2 x n_sub]) -> xi_next``: the filter's model of one sample.
    n : int
        Size of xi (the plant's state size: six or seven, minus the position, plus the bias).
    """

    predict: ca.Function
    update: ca.Function
    measure: ca.Function
    step: ca.Function
    n: int
    n_sub: int
    dt: float


def _plant(xi, nx: int):
    """The plant's state (position 0: the model does not depend on it) from the filter's state."""
    return ca.vertcat(0, xi[:nx - 1])


def ekf(problem: Problem, sensing: Sensing, dt: float, *, n_sub: int = 4) -> EKF:
    """The EKF of ``problem`` with ``sensing``'s IMU height, sampled every ``dt`` [s] (module notes)."""
    nx = n_state(problem)
    n = nx  # nx - 1 plant entries + the bias
    F, Fj = stage_functions(problem, dt, n_sub, n_micro=micro_steps(problem, dt, n_sub))  # the NMPC's map
    xi, u, rd = ca.SX.sym("xi", n), ca.SX.sym("u", 2), ca.SX.sym("road", 2, n_sub)
    step = ca.Function("ekf_model", [xi, u, rd], [ca.vertcat(F(_plant(xi, nx), u, rd)[1:], xi[n - 1])],
                       ["xi", "u", "road"], ["xi_next"])
    P, Q = ca.SX.sym("P", n, n), ca.SX.sym("Q", n, n)
    xp, Ax, _ = Fj(_plant(xi, nx), u, rd)
    xn = ca.vertcat(xp[1:], xi[n - 1])
    A = ca.diagcat(Ax[1:, 1:], 1)  # the position's column is zero off its own row: the model does not read it
    predict = ca.Function("ekf_predict", [xi, P, u, rd, Q], [xn, A @ P @ A.T + Q], ["xi", "P", "u", "road", "Q"],
                          ["xi_pred", "P_pred"])
    r1 = ca.SX.sym("road", 2)
    gyro, spec = imu(problem, sensing.accelerometer.height, "smooth")(_plant(xi, nx), u, r1)
    rel = (xi[nx - 2] if nx == 7 else xi[2] / problem.vehicle.r) - xi[4]
    zhat = ca.vertcat(gyro + xi[n - 1], spec, rel)
    measure = ca.Function("ekf_measure", [xi, u, r1], [zhat], ["xi", "u", "road"], ["z"])
    z, R = ca.SX.sym("z", NZ), ca.SX.sym("R", NZ, NZ)
    H = ca.jacobian(zhat, xi)
    S = H @ P @ H.T + R
    K = ca.solve(S, H @ P).T  # P H' S^-1 (S and P symmetric)
    nu = z - zhat
    IKH = ca.SX.eye(n) - K @ H
    update = ca.Function("ekf_update", [xi, P, u, r1, z, R],
                         [xi + K @ nu, IKH @ P @ IKH.T + K @ R @ K.T, ca.bilin(ca.inv(S), nu, nu)],
                         ["xi", "P", "u", "road", "z", "R"], ["xi_new", "P_new", "nis"])
    return EKF(predict=predict, update=update, measure=measure, step=step, n=n, n_sub=n_sub, dt=float(dt))


def measurement_noise(sensing: Sensing, dt: float) -> np.ndarray:
    """R (``NZ`` x ``NZ``, diagonal): the white noises averaged over a sample of ``dt`` [s] (N^2 / dt) and the
    encoder rate's quantisation, q^2 / (6 dt^2) (module notes)."""
    q = 2 * math.pi / sensing.encoder.counts_per_rev
    g, a = sensing.gyro.noise_density, sensing.accelerometer.noise_density
    return np.diag([g**2 / dt, a**2 / dt, a**2 / dt, q**2 / (6 * dt**2)])
