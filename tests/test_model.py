"""Model identities: SPEC section 2 equations, mass matrix, equilibrium, power balance, energy conservation."""

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from segway_ocp import Road, energy, ode
from segway_ocp.model import (PARAM_NAMES, body_acceleration, compression, contact_force, mechanics, ode_force,
                              params)
from segway_ocp.simulate import simulate

from .problems import paper, random_states, spec_accelerations, transporter

PROBLEMS = [paper(), transporter()]


def test_bundled_problems_use_the_stated_laws():
    assert paper().contact.road_force == "vertical" and transporter().contact.road_force == "gradient"


@pytest.mark.parametrize("law", [None, "vertical", "gradient"])
@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.name)
def test_derived_accelerations_equal_spec_equations(problem, law):
    """ode(problem) equals SPEC section 2 (vertical) or 2a (gradient) at random states, to 1e-10."""
    rng = np.random.default_rng(1)
    f = ode(problem, "switching", road_force=law)
    rf = problem.contact.road_force if law is None else law
    Fc = contact_force(problem, "switching")
    X = random_states(rng, 200, problem)
    for i in range(X.shape[1]):
        x = X[:, i]
        u = rng.uniform(-5, 5, 2)
        road = rng.uniform(-0.05, 0.05, 2)
        road[1] = rng.uniform(-0.5, 0.5)
        xdot = np.asarray(f(x, u, road)).ravel()
        qdd, _ = spec_accelerations(problem, x, u, float(Fc(x, road)), road[1], rf)
        np.testing.assert_allclose(xdot[:3], x[3:], rtol=0, atol=0)
        np.testing.assert_allclose(xdot[3:], qdd, rtol=1e-10, atol=1e-10 * np.max(np.abs(qdd)))


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.name)
def test_mass_matrix_symmetric_positive_definite(problem):
    x, u, road, p = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("r", 2), ca.SX.sym("p", 8)
    Mf = ca.Function("M", [x, p], [mechanics(x, u, road, p)["M"]])
    rng = np.random.default_rng(2)
    for th in rng.uniform(-np.pi, np.pi, 50):
        M = np.asarray(Mf([0, 0, th, 0, 0, 0], params(problem)))
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert np.min(np.linalg.eigvalsh(M)) > 0
        _, M_spec = spec_accelerations(problem, np.array([0, 0, th, 0, 0, 0.0]), np.zeros(2), 0.0)
        np.testing.assert_allclose(M, M_spec, rtol=1e-14)


@pytest.mark.parametrize("contact", ["switching", "smooth"])
@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.name)
@pytest.mark.parametrize("speed", [0.0, 8.0])
def test_upright_equilibrium_has_zero_acceleration(problem, contact, speed):
    xdot = np.asarray(ode(problem, contact)([0.0, 0, 0, speed, 0, 0], [0, 0], [0, 0])).ravel()
    g = problem.vehicle.g
    # the smooth law's static error is below k d0 exp(-d0/e) with e = 0.05 d0, i.e. ~2e-9 g
    tol = 1e-12 * g if contact == "switching" else 1e-8 * g
    np.testing.assert_allclose(xdot, [speed, 0, 0, 0, 0, 0], atol=tol)


@pytest.mark.parametrize("law", ["vertical", "gradient"])
@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.name)
def test_power_balance_by_AD(problem, law):
    """In contact dE/dt = tau_w xd / r + (tau - tau_w) thd - c delta_dot^2, plus the road's work F_c yr' xd
    under the vertical law (none under gradient: the road is static and the force derives from a potential)."""
    x, u, road = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("road", 2)
    E = energy(problem)(x, road)
    xdot = ode(problem, road_force=law)(x, u, road)
    # d/dt E(x(t), yr(x(t))): the road height changes at yr' xd
    dE = ca.jtimes(E, x, xdot) + ca.jacobian(E, road)[0] * road[1] * x[3]
    v = problem.vehicle
    delta = road[0] - x[1] + v.static_deflection
    ddot = road[1] * x[3] - x[4]
    Fc = contact_force(problem)(x, road)
    road_work = Fc * road[1] * x[3] if law == "vertical" else 0
    P = u[1] * x[3] / v.r + (u[0] - u[1]) * x[5] - v.c * ddot**2 + road_work
    fn = ca.Function("pb", [x, u, road], [dE, P, delta, Fc])
    rng = np.random.default_rng(3)
    X = random_states(rng, 300, problem)
    checked = 0
    for i in range(X.shape[1]):
        uu, rr = rng.uniform(-5, 5, 2), np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.5, 0.5)])
        a, b, d, F = (float(z) for z in fn(X[:, i], uu, rr))
        if d <= 0 or F <= 0:
            continue  # the clipped damper: contact with zero force is not the power law above
        scale = abs(b) + abs(uu).sum() * np.abs(X[3:, i]).sum() + 1.0
        assert abs(a - b) <= 1e-10 * scale
        checked += 1
    assert checked > 150


@given(th=st.floats(-3, 3), yd=st.floats(-5, 5), y=st.floats(-1, 1), yr=st.floats(-0.5, 0.5),
       sl=st.floats(-1, 1), xd=st.floats(-20, 20))
@settings(max_examples=200, deadline=None)
def test_contact_force_never_negative(th, yd, y, yr, sl, xd):
    p = transporter()
    x = [0.0, y * p.vehicle.static_deflection * 3, th, xd, yd, 0.0]
    for contact in ("switching", "smooth"):
        assert float(contact_force(p, contact)(x, [yr, sl])) >= 0.0


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.name)
@pytest.mark.parametrize("speed", [0.0, 7.0])
def test_linearisation_at_upright_on_flat_road_does_not_depend_on_the_law(problem, speed):
    """yr' = 0: the Jacobians of ode wrt x and u (A, B) at [0, 0, 0, v, 0, 0] agree to 1e-12 between the laws.

    The laws differ only in how the road forces the vehicle: the slope column of the road Jacobian gets
    -F_c0 M^-1 e_x under gradient, F_c0 = (m + mw) g (next test)."""
    x, u, road = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("road", 2)
    jac = {}
    for law in ("vertical", "gradient"):
        xd = ode(problem, road_force=law)(x, u, road)
        jac[law] = [np.asarray(ca.Function("j", [x, u, road], [ca.jacobian(xd, z)])([0, 0, 0, speed, 0, 0],
                                                                                  [0, 0], [0, 0]))
                    for z in (x, u)]
    for a, b in zip(jac["vertical"], jac["gradient"]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(a).max()))
    assert np.abs(jac["vertical"][0]).max() > 0


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.name)
def test_gradient_law_pushes_the_wheel_back(problem):
    """Q_x = -F_c yr' (SPEC section 2a): d(xdot)/d(yr') differs from the vertical law's by -F_c M^-1 e_x."""
    x0, u0, rd = np.array([0, 0, 0, 5.0, 0, 0]), np.zeros(2), np.array([0.0, 0.0])
    road = ca.SX.sym("road", 2)
    d = {}
    for law in ("vertical", "gradient"):
        f = ode(problem, road_force=law)
        d[law] = np.asarray(ca.Function("j", [road], [ca.jacobian(f(x0, u0, road), road)])(rd))[:, 1]
    F0 = (problem.vehicle.m + problem.vehicle.mw) * problem.vehicle.g
    _, M = spec_accelerations(problem, x0, u0, 0.0)
    expect = np.r_[np.zeros(3), np.linalg.solve(M, [-F0, 0, 0])]
    np.testing.assert_allclose(d["gradient"] - d["vertical"], expect, rtol=1e-10, atol=1e-12 * np.abs(expect).max())


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.name)
def test_compression_linear_branch_and_ode_force(problem):
    """compression = (yr - y + d0, yr' xd - yd); linear = k delta + c delta_dot (any sign); switching =
    max(0, linear) in contact; ode_force with the linear force equals ode in contact and with 0 in flight."""
    rng = np.random.default_rng(7)
    v = problem.vehicle
    comp, lin, sw = compression(problem), contact_force(problem, "linear"), contact_force(problem, "switching")
    assert comp.name_out() == ["delta", "delta_dot"] and ode_force(problem).name_in() == ["x", "u", "road", "F_c"]
    fo = ode_force(problem)
    f = ode(problem)
    negative = 0
    for x in random_states(rng, 100, problem, in_contact=False).T:
        rd = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.5, 0.5)])
        u = rng.uniform(-5, 5, 2)
        d, dd = (float(z) for z in comp(x, rd))
        assert d == pytest.approx(rd[0] - x[1] + v.static_deflection, rel=1e-14, abs=1e-15)
        assert dd == pytest.approx(rd[1] * x[3] - x[4], rel=1e-14, abs=1e-15)
        F = float(lin(x, rd))
        assert F == pytest.approx(v.k * d + v.c * dd, rel=1e-13, abs=1e-12 * v.k * v.static_deflection)
        negative += F < 0
        in_contact = d > 0 and F > 0
        assert float(sw(x, rd)) == (pytest.approx(F, rel=1e-14) if in_contact else 0.0)
        np.testing.assert_allclose(np.asarray(fo(x, u, rd, F if in_contact else 0.0)),
                                   np.asarray(f(x, u, rd)), rtol=1e-13, atol=1e-12)
    assert negative > 10
    with pytest.raises(ValueError, match="contact = 'linear' is not allowed"):
        ode(problem, "linear")


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.name)
def test_body_acceleration_is_the_second_derivative_of_the_body_position(problem):
    """a_body = (xdd + L cos th thdd - L sin th thd^2, ydd - L sin th thdd - L cos th thd^2), typed here only."""
    rng = np.random.default_rng(8)
    ab, f = body_acceleration(problem), ode(problem)
    assert ab.name_in() == ["x", "u", "road"] and ab.name_out() == ["a_body"]
    L = problem.vehicle.L
    for x in random_states(rng, 50, problem).T:
        u, rd = rng.uniform(-5, 5, 2), np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.3, 0.3)])
        xdd, ydd, thdd = np.asarray(f(x, u, rd)).ravel()[3:]
        th, thd = x[2], x[5]
        expect = [xdd + L * np.cos(th) * thdd - L * np.sin(th) * thd**2,
                  ydd - L * np.sin(th) * thdd - L * np.cos(th) * thd**2]
        np.testing.assert_allclose(np.asarray(ab(x, u, rd)).ravel(), expect, rtol=1e-11,
                                   atol=1e-11 * np.abs(expect).max())


def test_limit_vector():
    p = transporter()
    np.testing.assert_array_equal(p.limits.u_max, [p.limits.tau_max, p.limits.tau_w_max])


def test_parametric_ode_equals_embedded():
    p = transporter()
    f, fp = ode(p), ode(p, parametric=True)
    assert fp.name_in() == ["x", "u", "road", "p"] and f.name_in() == ["x", "u", "road"]
    assert f.name_out() == ["xdot"] and f.name() == "ode"
    x, u, r = [0.1, -0.002, 0.2, 3, 0.1, -0.3], [1.0, -2.0], [0.01, 0.1]
    np.testing.assert_array_equal(np.asarray(f(x=x, u=u, road=r)["xdot"]),
                                  np.asarray(fp(x=x, u=u, road=r, p=params(p))["xdot"]))
    assert len(PARAM_NAMES) == 8


def test_unknown_contact_mode_is_an_error():
    with pytest.raises(ValueError, match="contact = 'soft'"):
        ode(paper(), "soft")


def _undamped(problem):
    return problem.with_vehicle(c=0.0)


def test_energy_conserved_by_cvodes():
    """c = 0, no torques, flat road: relative energy drift <= 1e-9 over 10 s (tight CVODES tolerances)."""
    p = _undamped(paper())
    road = Road.flat(200.0)
    x0 = np.array([0.0, 0.3, 0.4, 1.0, 0.0, 0.5])
    res = simulate(p, road, duration=10.0, dt=0.05, integrator="cvodes", x0=x0, stop_on_fall=False,
                   rtol=1e-13, atol=1e-13)
    assert res.success and abs(res.x[2]).max() > 1.0  # the body falls and swings through large angles
    E = energy(p).map(res.x.shape[1])(res.x, np.zeros((2, res.x.shape[1]))).full().ravel()
    assert np.max(np.abs(E - E[0])) / abs(E[0]) <= 1e-9


def test_rk4_energy_drift_shrinks_16x_when_dt_halves():
    p = _undamped(paper())
    road = Road.flat(200.0)
    x0 = np.array([0.0, 0.3, 0.4, 1.0, 0.0, 0.5])
    drifts = []
    for dt in (0.01, 0.005):
        res = simulate(p, road, duration=10.0, dt=dt, x0=x0, stop_on_fall=False, jit=False)
        E = energy(p).map(res.x.shape[1])(res.x, np.zeros((2, res.x.shape[1]))).full().ravel()
        drifts.append(np.max(np.abs(E - E[0])))
    ratio = drifts[0] / drifts[1]
    assert 12.0 < ratio < 20.0, ratio


def test_smooth_contact_close_to_switching_on_class_C():
    """The smooth law (for optimisation) against the switching law on a class-C road, transporter at 20 km/h."""
    from segway_ocp.controllers import pd_balance

    p = transporter()
    v = 20 / 3.6
    road = Road.iso8608("C", 150.0, seed=4, problem=p)
    x0 = [0, 0, np.radians(3), v, 0, 0]
    kw = dict(duration=5.0, speed=v, controller=pd_balance(p), x0=x0, jit=False)
    a = simulate(p, road, contact="switching", **kw)
    b = simulate(p, road, contact="smooth", **kw)
    assert a.success and b.success
    fa, fb = a.metrics()["flight_fraction"], b.metrics()["flight_fraction"]
    assert fa > 0.1  # the road makes the tyre leave the ground: the contact law matters
    # measured with the default smoothing 0.02 d0: pitch 6e-4 deg, y 5 % RMS, flight fraction 0.203 vs 0.197
    assert np.max(np.abs(np.degrees(a.x[2] - b.x[2]))) < 0.005
    dy = a.x[1] - b.x[1]
    assert np.sqrt(np.mean(dy**2)) < 0.15 * np.sqrt(np.mean(a.x[1] ** 2))
    assert abs(fa - fb) < 0.05
