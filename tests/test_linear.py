"""Tests of segway_ocp.linear: exact Jacobians, closed-form poles, modes, critical speeds, ZOH (the command
line is tested in test_cli)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from segway_ocp.linear import SEED_CRITICAL_SPEED, controllability, critical_speed, excitation_band, linearize, \
    seed_claim
from segway_ocp.model import ode
from segway_ocp.problem import load_problem

PROBLEMS = ("paper", "transporter")


@pytest.fixture(scope="module", params=PROBLEMS)
def problem(request):
    return load_problem(request.param)


def _central_differences(f, x, u, rd, h=1e-6):
    """d f / d (x, u, road) by central differences of the nonlinear ode, step h scaled to each entry."""
    def ev(xx, uu, rr):
        return np.asarray(f(xx, uu, rr)).ravel()

    cols = []
    for which, base in enumerate((x, u, rd)):
        J = np.zeros((6, base.size))
        for i in range(base.size):
            step = h * max(1.0, abs(base[i]))
            args_p = [x.copy(), u.copy(), rd.copy()]
            args_m = [x.copy(), u.copy(), rd.copy()]
            args_p[which][i] += step
            args_m[which][i] -= step
            J[:, i] = (ev(*args_p) - ev(*args_m)) / (2 * step)
        cols.append(J)
    return cols


@pytest.mark.parametrize("speed", [0.0, 30 / 3.6])
def test_jacobians_match_central_differences(problem, speed):
    lin = linearize(problem, speed)
    f = ode(problem, "switching")
    A, B, E = _central_differences(f, lin.x_op, lin.u_op, lin.road_op)
    for exact, fd in ((lin.A, A), (lin.B, B), (lin.E, E)):
        scale = max(1.0, float(np.max(np.abs(exact))))
        assert np.max(np.abs(exact - fd)) <= 1e-6 * scale


def test_rest_and_moving_points_linearise(problem):
    """Both points are equilibria of the moving frame; A and B do not depend on v, E's slope column does."""
    v = 30 / 3.6
    rest, moving = linearize(problem, 0.0), linearize(problem, v)
    veh = problem.vehicle
    assert rest.residual <= 1e-9 and moving.residual <= 1e-9
    np.testing.assert_array_equal(moving.x_op, [0, 0, 0, v, 0, 0])
    np.testing.assert_allclose(moving.A, rest.A, rtol=0, atol=1e-12)
    np.testing.assert_allclose(moving.B, rest.B, rtol=0, atol=1e-12)
    assert np.all(rest.A[:, 0] == 0)  # x is a moving coordinate: nothing depends on it
    # road input: yr enters through k, yr' through c v (compression rate yr' xdot - ydot)
    np.testing.assert_allclose(moving.E[4], [veh.k / (veh.m + veh.mw), veh.c * v / (veh.m + veh.mw)], rtol=1e-12)
    assert rest.E[4, 1] == 0


def test_second_order_form(problem):
    """A = [[0, I], [-M^-1 K, -M^-1 C]], B = [0; M^-1 B_q], E = [0; M^-1 E_q]; K, C at upright; M SPD."""
    lin = linearize(problem, 5.0)
    veh = problem.vehicle
    Minv = np.linalg.inv(lin.M)
    np.testing.assert_allclose(lin.A[:3], np.hstack([np.zeros((3, 3)), np.eye(3)]), atol=0)
    np.testing.assert_allclose(lin.A[3:], -Minv @ np.hstack([lin.K, lin.C]), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(lin.B[3:], Minv @ lin.B_q, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(lin.E[3:], Minv @ lin.E_q, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(lin.M, lin.M.T, atol=0)
    assert np.all(np.linalg.eigvalsh(lin.M) > 0)
    np.testing.assert_allclose(lin.K, np.diag([0.0, veh.k, -veh.m * veh.g * veh.L]), atol=1e-9 * veh.k)
    np.testing.assert_allclose(lin.C, np.diag([0.0, veh.c, 0.0]), atol=1e-12)
    Mx = veh.m + veh.mw + veh.Iw / veh.r**2
    np.testing.assert_allclose(lin.M, [[Mx, 0, veh.m * veh.L], [0, veh.m + veh.mw, 0],
                                       [veh.m * veh.L, 0, veh.m * veh.L**2]], rtol=1e-12)


def test_pitch_pole_closed_form(problem):
    """Upright pitch pole sqrt(g Mx / (L (Mx - m))), Mx = m + mw + Iw / r^2.

    Derivation: with u = 0 and y decoupled at theta = 0, the linearised x and theta equations are
    Mx x'' + m L th'' = 0 and m L x'' + m L^2 th'' - m g L th = 0. Eliminating x'' = -(m L / Mx) th'' gives
    m L^2 (1 - m / Mx) th'' = m g L th, i.e. th'' = lambda^2 th with lambda^2 = g Mx / (L (Mx - m)).
    """
    veh = problem.vehicle
    Mx = veh.m + veh.mw + veh.Iw / veh.r**2
    lam = math.sqrt(veh.g * Mx / (veh.L * (Mx - veh.m)))
    lin = linearize(problem)
    real = np.sort(lin.eigenvalues.real[np.abs(lin.eigenvalues.imag) < 1e-12])
    assert real[-1] == pytest.approx(lam, rel=1e-10)
    assert real[0] == pytest.approx(-lam, rel=1e-10)
    (pitch,) = [md for md in lin.modes if md.kind == "unstable"]
    assert pitch.label == "theta"
    assert pitch.omega2 == pytest.approx(-lam**2, rel=1e-10)
    assert pitch.omega == pytest.approx(lam, rel=1e-10)


def test_vertical_mode_closed_form(problem):
    """Vertical mode w = sqrt(k / (m + mw)); the damped eigenvalue of A is -c/(2 M) +- i sqrt(w^2 - (c/2M)^2)."""
    veh = problem.vehicle
    mt = veh.m + veh.mw
    w = math.sqrt(veh.k / mt)
    lin = linearize(problem)
    (vert,) = [md for md in lin.modes if md.label == "y"]
    assert vert.kind == "oscillatory"
    assert vert.omega == pytest.approx(w, rel=1e-10)
    zr = -veh.c / (2 * mt)
    pair = lin.eigenvalues[np.abs(lin.eigenvalues.imag) > 1e-12]
    np.testing.assert_allclose(np.sort(pair.imag), [-math.sqrt(w**2 - zr**2), math.sqrt(w**2 - zr**2)], rtol=1e-10)
    np.testing.assert_allclose(pair.real, zr, rtol=1e-9)
    (rigid,) = [md for md in lin.modes if md.kind == "rigid"]
    assert rigid.label == "x" and rigid.omega == 0.0


def test_controllability_at_upright(problem):
    """y, y' are not controllable at upright (coupling ~ sin theta); the pair is stabilisable when c > 0."""
    lin = linearize(problem)
    assert not lin.controllable
    assert lin.controllable_rank == 4
    assert lin.uncontrollable_states == ("y", "ydot")
    assert lin.stabilizable
    undamped = linearize(problem.with_vehicle(c=0.0))
    assert not undamped.stabilizable  # the uncontrollable vertical mode sits on the imaginary axis


def test_critical_speeds_and_bands(problem):
    lin = linearize(problem)
    n0, n_min, n_max = lin.band
    for md in lin.modes:
        assert md.v_cri == pytest.approx(md.omega / (2 * math.pi * n0), rel=1e-12)
        lo, hi = md.v_band
        assert lo * n_max == pytest.approx(md.f_hz, rel=1e-12, abs=1e-15)
        assert hi * n_min == pytest.approx(md.f_hz, rel=1e-12, abs=1e-15)
    assert critical_speed(2 * math.pi * 0.1) == pytest.approx(1.0)
    assert excitation_band(2 * math.pi, 0.5, 2.0) == pytest.approx((0.5, 2.0))


def test_seed_critical_speed_is_a_frequency():
    """SPEC section 7: sqrt(k/Iw)/(2 pi) = 19.165 for the seed's numbers; its model gives 12.68 and 0.72 m/s."""
    p = load_problem("paper")
    claim = seed_claim(p)
    assert claim["seed_v_cri_m_s"] == SEED_CRITICAL_SPEED
    assert claim["sqrt_k_over_Iw_over_2pi_hz"] == pytest.approx(19.165, abs=5e-4)
    assert seed_claim(load_problem("transporter"))["seed_sqrt_k_over_Iw_over_2pi_hz"] == pytest.approx(
        claim["sqrt_k_over_Iw_over_2pi_hz"], rel=1e-12)
    lin = linearize(p)
    v = {md.label: md.v_cri for md in lin.modes}
    assert v["theta"] == pytest.approx(12.68, abs=0.01)
    assert v["y"] == pytest.approx(0.7244, abs=1e-3)


@pytest.mark.parametrize("dt", [1e-3, 0.02])
def test_discrete_zoh_matches_expm(problem, dt):
    """Ad = e^{A dt}, [Bd Ed] = int_0^dt e^{A s} ds [B E] (quadrature), and the scalar case in closed form."""
    lin = linearize(problem, 3.0)
    Ad, Bd, Ed = lin.discrete(dt)
    np.testing.assert_allclose(Ad, scipy.linalg.expm(lin.A * dt), rtol=1e-12, atol=1e-12)
    integral, _ = scipy.integrate.quad_vec(lambda s: scipy.linalg.expm(lin.A * s), 0.0, dt, epsabs=1e-14,
                                           epsrel=1e-12)
    np.testing.assert_allclose(Bd, integral @ lin.B, rtol=1e-9, atol=1e-12 * np.max(np.abs(lin.B)) * dt)
    np.testing.assert_allclose(Ed, integral @ lin.E, rtol=1e-9, atol=1e-12 * np.max(np.abs(lin.E)) * dt)


def test_discrete_scalar_identity():
    """For xdot = a x + b u: Ad = e^{a dt}, Bd = (e^{a dt} - 1) b / a (a 1x1 Linearization-like check)."""
    from dataclasses import replace

    lin = linearize(load_problem("paper"))
    a, b, dt = -3.0, 2.0, 0.1
    scalar = replace(lin, A=np.array([[a]]), B=np.array([[b]]), E=np.zeros((1, 1)))
    Ad, Bd, _ = scalar.discrete(dt)
    assert Ad[0, 0] == pytest.approx(math.exp(a * dt), rel=1e-14)
    assert Bd[0, 0] == pytest.approx((math.exp(a * dt) - 1) * b / a, rel=1e-13)
    with pytest.raises(ValueError, match="dt"):
        lin.discrete(0.0)


def test_smooth_contact_linearises(problem):
    lin = linearize(problem, 2.0, contact="smooth")
    sw = linearize(problem, 2.0)
    assert lin.residual <= 1e-6 * problem.vehicle.g
    np.testing.assert_allclose(lin.A, sw.A, rtol=1e-6, atol=1e-6 * np.max(np.abs(sw.A)))
    with pytest.raises(ValueError, match="contact"):
        linearize(problem, contact="rigid")


def test_controllability_of_a_known_pair():
    """A double integrator beside a damped, unforced mode: rank 2, the third state uncontrollable; stabilisable
    in both senses; with the extra mode undamped (eigenvalue 0 / z = 1) not stabilisable."""
    B = np.array([[0.0], [1.0], [0.0]])
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -2.0]])
    assert controllability(A, B) == (2, (2,), True)
    Ad = scipy.linalg.expm(A * 0.1)
    assert controllability(Ad, B, discrete=True) == (2, (2,), True)
    A[2, 2] = 0.0
    assert controllability(A, B)[2] is False
    assert controllability(np.eye(3), B, discrete=True)[2] is False
