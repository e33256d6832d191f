"""The EKF (issue 20, item 2): on the linearised case it is the steady-state Kalman filter python-control computes
(``dlqe``), and on the nonlinear plant its errors are consistent with its covariance (NEES in the chi-square
band)."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
from scipy import stats

from segway_ocp import load_problem
from segway_ocp.estimator import NZ, ekf, measurement_noise
from segway_ocp.lqr import design_lqr
from segway_ocp.sensors import load_sensing

DT = 0.02
THETA0_DEG = 2.0  # the start tilt [deg]


def _equilibrium(problem, v):
    xi = np.zeros(7 if problem.contact.slip else 6)
    xi[2] = v
    if problem.contact.slip:
        xi[5] = v / problem.vehicle.r
    return xi


def _Q(n):
    """Process noise per sample: the velocities and the pitch rate driven by unknown forces (0.02 m/s forward,
    5 mm/s vertical: the tyre stays on the road, 0.01 rad/s; slip: 0.01 rad/s on the wheel), the positions and
    the bias by a little."""
    q = np.full(n, 1e-8)
    q[2:5] = [0.02**2, 0.005**2, 0.01**2]
    if n == 7:
        q[5] = 0.01**2
    return np.diag(q)


@pytest.mark.parametrize("name", ["transporter", pytest.param("transporter_slip", marks=pytest.mark.slow)])
def test_the_ekf_at_equilibrium_is_the_steady_state_kalman_filter_of_dlqe(name):
    """At the moving upright equilibrium (flat road, u = 0, 15 km/h) the EKF's Jacobians are constant, so its
    covariance recursion is the linear Kalman filter's: after 1,500 samples its predicted covariance equals the
    DARE solution of python-control's dlqe on the same (A, C, Q, R) to 1e-9 (relative), and its gain K equals
    dlqe's through L = A K."""
    p = load_problem(name)
    s = load_sensing("default")
    f = ekf(p, s, DT)
    xi = _equilibrium(p, 15 / 3.6)
    u, rd, r1 = np.zeros(2), np.zeros((2, f.n_sub)), np.zeros(2)
    Q, R = _Q(f.n), measurement_noise(s, DT)
    import casadi as ca

    xs = ca.SX.sym("xi", f.n)
    A = np.array(ca.Function("A", [xs], [ca.jacobian(f.step(xs, u, rd), xs)])(xi))
    C = np.array(ca.Function("C", [xs], [ca.jacobian(f.measure(xs, u, r1), xs)])(xi))
    np.testing.assert_allclose(np.array(f.step(xi, u, rd)).ravel(), xi, rtol=0, atol=1e-10)  # a fixed point
    P = np.eye(f.n)
    for _ in range(1500):
        xp, P = f.predict(xi, P, u, rd, Q)
        x1, P1, _ = f.update(xi, P, u, r1, np.array(f.measure(xi, u, r1)).ravel(), R)
        P = np.array(P1)
    _, Pm = f.predict(xi, P, u, rd, Q)
    Pm = np.array(Pm)
    L, Pd, _ = ct.dlqe(A, np.eye(f.n), C, Q, R)
    assert np.max(np.abs(Pm - Pd)) <= 1e-9 * np.max(np.abs(Pd))
    K = Pd @ C.T @ np.linalg.inv(C @ Pd @ C.T + R)
    assert np.max(np.abs(A @ K - L)) <= 1e-8 * np.max(np.abs(L))


def _closed_loop(p, f, s, n_steps, seed, Q, R):
    """Truth = the filter's own model plus process noise drawn from Q and measurement noise from R, kept upright
    by the LQR on the true state from a 5 deg tilt; returns the NEES per sample and the NIS."""
    rng = np.random.default_rng(seed)
    v = 10 / 3.6
    K = design_lqr(p, v).K
    xi_t = _equilibrium(p, v)
    xi_t[1] = math.radians(THETA0_DEG)
    xi_t[-1] = s.gyro.bias_sigma * rng.standard_normal()
    # the start's uncertainty: 1 mm of tyre (its static deflection is 6.9 mm), 0.5 deg, 5 cm/s, 1 cm/s,
    # 0.5 deg/s (slip: 0.1 rad/s on the wheel) and the gyro's turn-on bias
    sd0 = [1e-3, math.radians(0.5), 0.05, 0.01, math.radians(0.5)] + ([0.1] if f.n == 7 else [])
    P = np.diag(np.r_[sd0, s.gyro.bias_sigma]**2)
    xi = xi_t + np.linalg.cholesky(P) @ rng.standard_normal(f.n)
    rd, r1 = np.zeros((2, f.n_sub)), np.zeros(2)
    ref = _equilibrium(p, v)
    pos_t = 0.0
    nees, nis = [], []
    Lq, Lr = np.linalg.cholesky(Q), np.linalg.cholesky(R)
    for _ in range(n_steps):
        x_full = np.r_[pos_t, xi_t[:f.n - 1]]
        x_ref = np.r_[pos_t, ref[:f.n - 1]]  # position error not fed back: it is not estimated
        u = -K @ (x_full - x_ref)
        u = np.clip(u, -np.array(p.limits.u_max), np.array(p.limits.u_max))
        pos_t += DT * xi_t[2]
        xi_t = np.array(f.step(xi_t, u, rd)).ravel() + Lq @ rng.standard_normal(f.n)
        xi, P = (np.array(a) for a in f.predict(xi, P, u, rd, Q))
        xi = xi.ravel()
        z = np.array(f.measure(xi_t, u, r1)).ravel() + Lr @ rng.standard_normal(NZ)
        a, b, c = f.update(xi, P, u, r1, z, R)
        xi, P = np.array(a).ravel(), np.array(b)
        e = xi_t - xi
        nees.append(float(e @ np.linalg.solve(P, e)))
        nis.append(float(c))
    return np.array(nees), np.array(nis)


def _ensemble(name: str, runs: int, n_steps: int):
    p = load_problem(name)
    s = load_sensing("default")
    f = ekf(p, s, DT)
    out = [_closed_loop(p, f, s, n_steps, seed, _Q(f.n), measurement_noise(s, DT)) for seed in range(runs)]
    return f, np.array([o[0] for o in out]), np.array([o[1] for o in out])


def _share_in_band(values, dof: int, runs: int) -> float:
    """Share of the samples whose ensemble mean over ``runs`` runs lies in the two-sided 95 % band of
    chi-square(dof runs) / runs."""
    lo, hi = stats.chi2.ppf([0.025, 0.975], dof * runs) / runs
    m = np.mean(values, axis=0)
    return float(np.mean((m >= lo) & (m <= hi)))


@pytest.mark.slow
def test_the_ekf_innovations_on_the_nonlinear_plant_are_consistent():
    """Bar-Shalom's N-run test on the rolling transporter: 20 runs (seeds 0-19) of 100 samples (2 s) of the
    nonlinear model with the noises the filter assumes, the LQR recovering a 2 deg tilt. At each sample the runs'
    mean NIS should lie in the two-sided 95 % band of chi-square(20 NZ) / 20: at least 90 % of the samples do
    (95 % expected; measured 94 %)."""
    f, nees, nis = _ensemble("transporter", 20, 100)
    assert _share_in_band(nis, NZ, 20) >= 0.90


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue 20: the EKF is slightly overconfident on the rolling plant: mean NEES "
                                       "6.35 for n = 6, 83 % of the samples in the band; theta, thetadot and the "
                                       "gyro bias 1.29, 1.29, 1.48 x their variance")
def test_the_ekf_state_errors_on_the_nonlinear_plant_are_consistent():
    """The same runs: at least 90 % of the samples' mean NEES in the band of chi-square(20 n) / 20. Fails today
    (strict xfail: it alerts when fixed)."""
    f, nees, nis = _ensemble("transporter", 20, 100)
    assert _share_in_band(nees, f.n, 20) >= 0.90


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue 20: on the slip plant the EKF is overconfident (mean NEES 110 for "
                                       "n = 7) while its innovations are consistent (NIS share 96 %)")
def test_the_ekf_on_the_slip_plant_is_consistent():
    """The same test on the slip transporter (7 filter states): fails today (strict xfail: it alerts when fixed)."""
    f, nees, nis = _ensemble("transporter_slip", 20, 100)
    assert _share_in_band(nees, f.n, 20) >= 0.90
