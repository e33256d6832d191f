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
returns the normalised innovation squared.

In the closed loop (``loop_estimator``, the one sample of SPEC section 9) the filter runs at every plant step
(1 ms: the IMU's rate, also under a 20 ms NMPC). At a sample's start the sensors read the true plant
(``measure_plant``: the IMU from the run's own vehicle and the input held over the last sample, the noise of the
run's seed added, each channel clipped at its range), the filter corrects its prior by them and the controller
acts on the estimate ``[position, xi[:nx-1]]``; then, with the input applied, the filter predicts over each plant
step and corrects at each step's end but the last (``follow``), its prior left for the next sample. Its R is the
sensors' noise plus a model error on the specific force (``ACCEL_MODEL_ERROR``). With the scanner's
``ride_height_rate`` a fifth channel, the wheel's height above the road y - yr (the scanner's range to the road,
its height noise), is read at that frame rate (R's entry 1e10 m^2 between frames; its latency not modelled).

The road the filter's model reads is the true road at the estimated position (an idealisation: the road under
the wheel is known to the filter). The scanned road (``sensors.scanned_road``: 5 mm of height noise at 5 cm
spacing is about 0.14 of slope noise; through the stiff tyre every millimetre of height error is k x 1 mm of
force) was tried: on class C at 15 km/h the pitch estimate's RMS error rose from 0.1 to 3.6 deg, so only the
NMPC's preview reads the scan. The loop carries the filter in its state after the controller's:
``e = [xi (n), P (n x n, column-major), position]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .loop import locate, spline
from .model import n_state
from .problem import Problem
from .sensors import Sensing, imu, noise_stream, scanned_road
from .shooting import micro_steps, stage_functions

__all__ = ["EKF", "ekf", "measurement_noise", "process_noise", "LoopEstimator", "loop_estimator", "NZ",
           "ESTIMATOR_OUTPUTS"]

NZ = 4  #: measurements: gyro, accelerometer (2), encoder rate
ESTIMATOR_OUTPUTS = ("x_hat", "gyro_bias_hat", "nis")  #: the sample's records of the filter (after its correction)
#: the loop filter's model error on the specific force [m/s^2], added to R's noise: the smooth contact's force
#: and a vertical state the IMU cannot see in flight (a take-off's velocity error persists until the landing).
#: Chosen on class F, 15 km/h, LQR, road seeds 0-5: 0.3 and 3 lost more runs than 1; without it every run fell.
ACCEL_MODEL_ERROR = 1.0
EKF_STEP = 1.25e-3  #: the filter's model steps at most this [s] (the NMPC's prediction step at 5 ms, n_sub 4)
#: process noise intensities [unit^2/s] of y, theta, xdot, ydot, thetadot, omega (``process_noise``)
Q_RATES = (5e-7, 5e-7, 0.02, 1.25e-3, 5e-3, 5e-3)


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


def ekf(problem: Problem, sensing: Sensing, dt: float, *, n_sub: int = 4, ride_height: bool = False) -> EKF:
    """The EKF of ``problem`` with ``sensing``'s IMU height, sampled every ``dt`` [s] (module notes);
    ``ride_height``: a fifth measurement, the wheel's height above the road under it, y - yr (the scanner's)."""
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
    zhat = ca.vertcat(gyro + xi[n - 1], spec, rel, *([xi[0] - r1[0]] if ride_height else []))
    measure = ca.Function("ekf_measure", [xi, u, r1], [zhat], ["xi", "u", "road"], ["z"])
    m = NZ + int(ride_height)
    z, R = ca.SX.sym("z", m), ca.SX.sym("R", m, m)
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


def process_noise(problem: Problem, sensing: Sensing, dt: float) -> np.ndarray:
    """Q of one sample of ``dt`` [s] (diagonal): the unknown forces as white noise of the intensities ``Q_RATES``
    (velocities: 0.02 (m/s)^2/s forward, 1.25e-3 vertical, 5e-3 (rad/s)^2/s pitch rate and wheel), and the gyro
    bias's rate random walk, K^2 dt."""
    nx = n_state(problem)
    q = list(Q_RATES[:5]) + ([Q_RATES[5]] if nx == 7 else [])
    return np.diag([r * dt for r in q] + [sensing.gyro.bias_walk**2 * dt + 1e-16])


@dataclass(frozen=True, eq=False)
class LoopEstimator:
    """The filter inside the closed-loop sample (``loop_estimator``; module notes).

    ``sense(e, x, u_last, noise, table, grid, rd, p) -> (xi, P, position, x_hat, bias, nis)``: the sensors read
    the plant state x on its road (``table``, ``rd`` = [column, scale]), the filter's prior ``e`` corrected;
    ``propagate(xi, P, position, u, table, grid, rd) -> e_next``: the next prior; ``follow``: the filter over
    every plant step of a sample; ``start(x0) -> e0``. ``noise`` is a run's (``nz`` per plant step,
    ``noise_rows``). ``scan_column``: the run's road as its scanner reports it (the NMPC's preview reads it)."""

    sensing: Sensing
    filter: EKF
    ne: int
    sense: object
    propagate: object
    start: object
    follow: object
    nz: int = NZ  #: measurements per plant step (NZ, plus the ride height with the scanner's ride_height_rate)

    def scan_column(self, tab, run) -> np.ndarray:
        """The road table column (``tab.capacity`` rows) of ``run``'s road as the scanner reports it
        (``sensors.scanned_road``: its scale applied, its noise from ``run.seed``)."""
        col = np.zeros(tab.capacity)
        coef = scanned_road(tab.roads[run.road], run.scale, run.seed, self.sensing).coefficients.ravel()
        col[:coef.size] = coef
        return col

    def noise_rows(self, seed: int, n: int) -> np.ndarray:
        """(n, NZ) the sensors' noise of a run's n samples from its ``seed`` (``sensors.noise_stream``)."""
        d = noise_stream(seed, n, self.filter.dt, self.sensing)
        cols = [d["gyro"], d["accel"].T, d["encoder"]] + ([d["ride_height"]] if self.nz > NZ else [])
        return np.column_stack(cols)


def _road_reader():
    """``read(s[1 x m], table, grid, rd) -> road (2 x m)``: the table's [yr, yr'] at positions s [m] (MX)."""
    s, grid, rd = ca.SX.sym("s"), ca.SX.sym("grid", 2), ca.SX.sym("rd", 2)
    loc = ca.Function("road_locate", [s, grid, rd], list(locate(s, grid, rd[0])))
    c, t = ca.SX.sym("c", 4), ca.SX.sym("t")
    spl = ca.Function("road_spline", [c, t, grid, rd], [spline(c, t, grid[1], rd[1])])

    def read(ss, T, G, R):
        cols = []
        for j in range(ss.numel()):
            idx, t = loc(ss[j], G, R)
            cols.append(spl(T[idx], t, G, R))
        return ca.horzcat(*cols)

    return read


def measure_plant(problem: Problem, sensing: Sensing, *, parametric: bool = False, contact: str = "switching"):
    """``z(x, u, road, noise[, p])``: what the sensors read on the plant (x its state, u the input held, road
    [yr, yr'] under the wheel): the exact readings plus ``noise``, each clipped at its range (module notes);
    with the scanner's ``ride_height_rate`` the wheel's height above the road, y - yr, last."""
    nx, ride = n_state(problem), sensing.scanner.ride_height_rate > 0
    f = imu(problem, sensing.accelerometer.height, contact, parametric=parametric)
    x, u, rd, nz = ca.SX.sym("x", nx), ca.SX.sym("u", 2), ca.SX.sym("road", 2), ca.SX.sym("noise", NZ + ride)
    p = [ca.SX.sym("p", f.size1_in(3))] if parametric else []
    gyro, spec = f(x, u, rd, *p)
    r = p[0][3] if parametric else problem.vehicle.r
    rel = (x[6] if nx == 7 else x[3] / r) - x[5]
    gr, ar = sensing.gyro.range, sensing.accelerometer.range
    z = ca.vertcat(gyro, spec, rel) + nz[:NZ]
    z = ca.vertcat(ca.fmin(ca.fmax(z[0], -gr), gr), ca.fmin(ca.fmax(z[1:3], -ar), ar), z[3])
    if ride:
        z = ca.vertcat(z, x[1] - rd[0] + nz[NZ])
    return ca.Function("measure_plant", [x, u, rd, nz, *p], [z])


def loop_estimator(problem: Problem, sensing: Sensing, dt: float, *, parametric: bool = False,
                   contact: str = "switching") -> LoopEstimator:
    """The EKF of ``problem`` in a closed loop sampled every ``dt`` [s] (module notes): its model steps at most
    ``EKF_STEP``; ``parametric``: the sensors read a run's own vehicle (p, ``model.params``)."""
    n_sub = max(1, math.ceil(dt / EKF_STEP - 1e-9))
    sc = sensing.scanner
    ride = sc.ride_height_rate > 0
    f = ekf(problem, sensing, dt, n_sub=n_sub, ride_height=ride)
    n, nx, nz = f.n, n_state(problem), NZ + ride
    Q = ca.DM(process_noise(problem, sensing, dt))
    r4 = np.diag(measurement_noise(sensing, dt)) + np.array([0.0, ACCEL_MODEL_ERROR**2, ACCEL_MODEL_ERROR**2, 0.0])
    frame = max(1, int(round(1.0 / (sc.ride_height_rate * dt)))) if ride else 0  # plant steps per frame

    def r_at(step):
        """R at the plant step ``step``: the ride height's variance at its frames, none (1e10 m^2) between."""
        if not ride:
            return ca.DM(np.diag(r4))
        on = ca.fmod(step, frame) < 0.5
        return ca.diag(ca.vertcat(ca.DM(r4), ca.if_else(on, max(sc.noise, 1e-4) ** 2, 1e10)))
    meas, read = measure_plant(problem, sensing, parametric=parametric, contact=contact), _road_reader()
    frac = ca.DM((np.arange(n_sub) + 0.5) / n_sub).T

    def sense(e, x, u_last, noise, T, G, R, p=None, step=0):
        z = meas(x, u_last, read(x[0], T, G, R), noise, *([] if p is None else [p]))
        xi, P, pos = e[:n], ca.reshape(e[n:n + n * n], n, n), e[n + n * n]
        xi_u, P_u, nis = f.update(xi, P, u_last, read(pos, T, G, R), z, r_at(step))
        return xi_u, P_u, pos, ca.vertcat(pos, xi_u[:nx - 1]), xi_u[n - 1], nis

    def propagate(xi, P, pos, u, T, G, R):
        xi_p, P_p = f.predict(xi, P, u, read(pos + dt * xi[2] * frac, T, G, R), Q)
        return ca.vertcat(xi_p, ca.vec(0.5 * (P_p + P_p.T)), pos + 0.5 * dt * (xi[2] + xi_p[2]))

    g = sensing.gyro
    P0 = np.diag([1e-8] * (n - 1) + [g.bias_sigma**2 + 1e-16])

    def start(x0):
        x0 = np.asarray(x0, float).ravel()
        return np.concatenate([x0[1:], [0.0], P0.ravel(order="F"), [x0[0]]])

    def follow(xi, P, pos, u, x_steps, noise, T, G, R, p=None, step=0):
        """The prior at the next sample's start: a prediction over each plant step of the sample, and a
        correction at the state after each step but the last (``x_steps`` (nx * steps), ``noise`` (nz each);
        ``step`` the plant step of the sample's start)."""
        m = x_steps.numel() // nx
        e = propagate(xi, P, pos, u, T, G, R)
        for j in range(m - 1):
            xi, P, pos = sense(e, x_steps[nx * j:nx * (j + 1)], u, noise[nz * j:nz * (j + 1)], T, G, R, p,
                               step + j + 1)[:3]
            e = propagate(xi, P, pos, u, T, G, R)
        return e

    return LoopEstimator(sensing=sensing, filter=f, ne=n + n * n + 1, sense=sense, propagate=propagate,
                         start=start, follow=follow, nz=nz)
