"""The sensors (SPEC section 8, issue 20 item 1): the IMU from the model's accelerations, the encoder's counts,
the noise drawn from a run's seed, and the sensor file's checks."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from segway_ocp import load_problem
from segway_ocp._casadi import rk4
from segway_ocp.model import ode
from segway_ocp.problem import ProblemError
from segway_ocp.sensors import G_STANDARD, encoder_counts, imu, load_sensing, noise_stream

H = 0.3  # IMU height [m]


@pytest.mark.parametrize("name", ["transporter", "transporter_slip"])
def test_the_accelerometer_reads_plus_g_along_the_body_at_rest(name):
    """Upright at the static equilibrium on a flat road (y = 0: the tyre carries the weight) every acceleration
    is zero, so the IMU reads a zero pitch rate and the specific force (0, +g) in the body frame, to rounding."""
    p = load_problem(name)
    fn = imu(p, H)
    x = np.zeros(7 if p.contact.slip else 6)
    gyro, f = fn(x, np.zeros(2), np.zeros(2))
    assert float(gyro) == 0.0
    np.testing.assert_allclose(np.array(f).ravel(), [0.0, p.vehicle.g], rtol=0, atol=1e-9)


def _simulate(p, dt: float, T: float):
    """RK4 of model.ode (switching contact) from a tilted, bouncing start with constant torques: the states (the
    tyre stays in contact: a take-off is a kink in the acceleration, which no difference quotient follows)."""
    f = ode(p, "switching")
    step = rk4(f, dt, 1)
    x = np.array([0.0, 0.004, math.radians(8.0), 2.0, 0.0, 0.3])
    u, rd = np.array([15.0, 30.0]), np.zeros(2)
    xs = [x]
    for _ in range(int(round(T / dt))):
        x = np.array(step(x, u, rd)).ravel()
        xs.append(x)
    return np.array(xs).T, u, rd


def _imu_velocity(X):
    th = X[2]
    return np.vstack([X[3] + H * X[5] * np.cos(th), X[4] - H * X[5] * np.sin(th)])


@pytest.mark.parametrize("dt", [1e-4])
def test_the_accelerometer_equals_the_acceleration_of_the_simulated_imu(dt):
    """In a transient (8 deg tilt, the tyre bouncing, torques on) the IMU's specific force rotated back to the
    world frame minus g equals the central difference of the IMU point's simulated velocity; the difference
    falls as dt^2 (the central difference's order: the ratio at dt and dt/2 is 4 within 10 %)."""
    p = load_problem("transporter")
    fn = imu(p, H)
    errs = []
    for h in (dt, dt / 2):
        X, u, rd = _simulate(p, h, 0.05)
        v = p.vehicle
        assert np.max(X[1]) < (v.m + v.mw) * v.g / v.k  # in contact throughout
        V = _imu_velocity(X)
        fd = (V[:, 2:] - V[:, :-2]) / (2 * h)
        F = np.array(fn.map(X.shape[1])(X, np.tile(u[:, None], X.shape[1]), np.zeros((2, X.shape[1])))[1])
        th = X[2]
        fx = F[0] * np.cos(th) + F[1] * np.sin(th)
        fy = -F[0] * np.sin(th) + F[1] * np.cos(th) - p.vehicle.g
        model = np.vstack([fx, fy])[:, 1:-1]
        scale = np.max(np.abs(model))
        assert scale > 1.0  # a transient, not a resting IMU
        errs.append(np.max(np.abs(fd - model)) / scale)
    assert errs[0] <= 1e-5
    assert 3.6 <= errs[0] / errs[1] <= 4.4, errs


def test_the_encoder_counts_whole_counts_of_the_relative_angle():
    """A full turn is counts_per_rev counts; just below a count boundary floors to the count below; negative
    angles count down."""
    cpr = 4096
    q = 2 * math.pi / cpr
    assert encoder_counts(2 * math.pi, cpr) == cpr
    np.testing.assert_array_equal(encoder_counts([q * (5 - 1e-9), q * 5 * (1 + 1e-12), -0.5 * q], cpr), [4, 5, -1])


def test_the_noise_is_a_function_of_the_seed_with_the_stated_statistics():
    """The same seed draws the same noise, another seed another; over 200,000 samples the white noise's standard
    deviation is N / sqrt(dt) within 1 % (its relative standard error is 1 / sqrt(2 n) = 0.16 %), the gyro bias's
    increments have the variance K^2 dt within 2 %, and the accelerometer's bias is constant."""
    s = load_sensing("default")
    n, dt = 200_000, 0.02
    a, b, c = noise_stream(7, n, dt, s), noise_stream(7, n, dt, s), noise_stream(8, n, dt, s)
    assert all(np.array_equal(a[k], b[k]) for k in a) and not np.array_equal(a["gyro"], c["gyro"])
    white = a["gyro"] - a["gyro_bias"]
    assert abs(np.std(white) / (s.gyro.noise_density / math.sqrt(dt)) - 1) <= 0.01
    inc = np.diff(a["gyro_bias"])
    assert abs(np.var(inc) / (s.gyro.bias_walk**2 * dt) - 1) <= 0.02
    acc = a["accel"]
    assert acc.shape == (2, n)
    assert np.all(np.abs(np.std(acc, axis=1) / (s.accelerometer.noise_density / math.sqrt(dt)) - 1) <= 0.01)


def test_the_default_sensor_file_is_read_in_si():
    """Datasheet units converted: the BMI088's 0.014 deg/s/sqrt(Hz) and 175 micro-g/sqrt(Hz), 24 g range."""
    s = load_sensing("default")
    assert s.gyro.noise_density == pytest.approx(0.014 * math.pi / 180, rel=1e-12)
    assert s.accelerometer.noise_density == pytest.approx(175e-6 * G_STANDARD, rel=1e-12)
    assert s.accelerometer.range == pytest.approx(24 * G_STANDARD, rel=1e-12)
    assert s.encoder.counts_per_rev == 4096 and load_sensing("ideal") is None


@pytest.mark.parametrize("edit, message", [
    (("noise_density = 0.014", "noise_density = -1.0"), "gyro.noise_density = -1.0 is not allowed; expected a number in [0"),
    (("counts_per_rev = 4096", "counts_per_rev = 40.5"), "encoder.counts_per_rev = 40.5 is not allowed"),
    (("latency = 0.02", "latency = 0.02\nspeed = 3"), "scanner.speed is not allowed; expected range, spacing"),
    (("[encoder]\ncounts_per_rev = 4096", ""), "[encoder] is missing"),
    (("dropout = 0.02", "dropout = true"), "scanner.dropout = True is not allowed"),
])
def test_a_bad_sensor_file_gets_a_one_line_error(tmp_path, edit, message):
    from segway_ocp.sensors import sensing_dir

    text = (sensing_dir() / "default.toml").read_text()
    old, new = edit
    assert old in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(ProblemError) as e:
        load_sensing(bad)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_an_unknown_sensor_name_lists_what_is_allowed(tmp_path):
    with pytest.raises(ProblemError, match="sensing = 'bogus' is not allowed; expected ideal, clean_scanner, default, "
                                           "ideal_scanner, ride_height or the path"):
        load_sensing("bogus")
    with pytest.raises(ProblemError, match="nosuch.toml': no such file"):
        load_sensing(tmp_path / "nosuch.toml")


def test_the_imu_function_is_symbolic_in_the_state():
    """The IMU is a CasADi Function of (x, u, road), so the estimator can differentiate it: its Jacobian in the
    pitch rate is 1 for the gyro."""
    fn = imu(load_problem("transporter"), H)
    x = ca.SX.sym("x", 6)
    J = ca.Function("J", [x], [ca.jacobian(fn(x, ca.DM.zeros(2), ca.DM.zeros(2))[0], x)])
    np.testing.assert_array_equal(np.array(J(np.zeros(6))).ravel(), [0, 0, 0, 0, 0, 1])
