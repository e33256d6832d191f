"""Simulator identities: RK4 order, RK4 vs CVODES, expm of a linear system, contact events, falls, batches."""

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

from segway_ocp import Road
from segway_ocp.simulate import linear_feedback, pd_balance, rk4, simulate, simulate_batch

from .problems import paper, transporter


def test_rk4_of_a_linear_system_matches_expm():
    A = np.array([[0.0, 1.0], [-4.0, -0.4]])
    B = np.array([[0.0], [1.0]])
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 0)
    f = ca.Function("f", [x, u, p], [A @ x + B @ u])
    dt = 0.01
    step = rk4(f, dt, n_sub=10)
    assert step.name_in() == ["x0", "u", "p"] and step.name_out() == ["xf"]
    x0, u0 = np.array([1.0, -0.5]), np.array([0.3])
    Phi = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * 0.1)
    exact = Phi[:2, :2] @ x0 + Phi[:2, 2:] @ u0
    # RK4 local error ~ (|A| dt)^5 / 120 per step
    np.testing.assert_allclose(np.asarray(step(x0, u0, [])).ravel(), exact, atol=1e-9)


def test_rk4_is_fourth_order_on_the_nonlinear_model():
    p = paper().with_vehicle(c=0.0)
    road = Road.flat(100.0)
    x0 = np.array([0.0, 0.2, 1.0, 1.0, 0.0, 2.0])  # a fast fall through large angles
    ref = simulate(p, road, duration=2.0, dt=0.005, integrator="cvodes", x0=x0, stop_on_fall=False,
                   rtol=1e-13, atol=1e-13)
    errs = []
    for dt in (0.02, 0.01, 0.005):
        r = simulate(p, road, duration=2.0, dt=dt, x0=x0, stop_on_fall=False, jit=False)
        errs.append(np.max(np.abs(r.x[:, -1] - ref.x[:, -1])))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(orders - 4.0) < 0.3), orders


@pytest.mark.parametrize("name,cls,speed", [("paper", "H", 30.0), ("transporter", "C", 20.0)])
def test_rk4_and_cvodes_agree(name, cls, speed):
    from segway_ocp import load_problem

    p = load_problem(name)
    v = speed / 3.6
    road = Road.iso8608(cls, 80.0, seed=2, problem=p)
    x0 = [0, 0, np.radians(5), v, 0, 0]
    kw = dict(duration=2.0, speed=v, controller=pd_balance(p, v), x0=x0)
    a = simulate(p, road, integrator="rk4", jit=False, dt=5e-4, **kw)
    b = simulate(p, road, integrator="cvodes", dt=5e-4, **kw)
    assert a.success and b.success
    # pitch to 1e-5 rad; vertical motion to 1 % of the static deflection (contact events cost RK4 its order)
    assert np.max(np.abs(a.x[2] - b.x[2])) < 1e-5
    assert np.max(np.abs(a.x[1] - b.x[1])) < 1e-2 * p.vehicle.static_deflection


def _step_down_road(depth):
    s = np.arange(0, 60.0 + 1e-9, 0.01)
    h = np.where((s > 10.0) & (s < 30.0), -depth, 0.0)  # a 20 m long dip with 1 cm ramps
    return Road.from_samples(s, h, label=f"step down {depth} m")


@pytest.mark.parametrize("integrator", ["rk4", "cvodes"])
def test_step_down_deeper_than_deflection_gives_flight_with_zero_force(integrator):
    p = transporter()
    d0 = p.vehicle.static_deflection
    v = 3.0
    res = simulate(p, _step_down_road(5 * d0), duration=4.5, speed=v, controller=pd_balance(p, v),
                   integrator=integrator, x0=[7.0, 0, 0, v, 0, 0], jit=False)
    assert res.success
    flight = ~res.contact
    assert flight.any() and flight.mean() < 0.5
    assert np.all(res.F_c[flight] == 0.0)
    assert np.all(res.F_c >= 0.0)
    # in flight the axle falls freely: ydd = -g (the body-wheel coupling vanishes at theta = 0)
    k0 = int(np.argmax(flight))
    k1 = k0 + int(np.argmin(flight[k0:]))  # first contact after the first flight
    seg = np.arange(k0, k1 - 1)  # samples whose whole next step is in flight
    assert seg.size > 10
    ydd = np.diff(res.x[4, seg[0]:seg[-1] + 2]) / np.diff(res.t[seg[0]:seg[-1] + 2])
    np.testing.assert_allclose(ydd, -p.vehicle.g, rtol=1e-6)


def test_open_loop_falls_and_is_reported_without_nan():
    p = paper()
    res = simulate(p, Road.flat(100.0), duration=10.0, x0=[0, 0, 0.05, 0, 0, 0], jit=False)
    assert res.fell and not res.success
    assert res.t_end < 10.0 and "fell" in res.message
    assert np.all(np.isfinite(res.x)) and np.all(np.abs(res.x[2]) <= p.limits.fall_angle)
    assert res.x.shape[1] == res.t.size == res.u.shape[1]


def test_pd_balance_keeps_paper_upright_on_class_H_at_30_kmh():
    p = paper()
    v = 30 / 3.6
    road = Road.iso8608("H", 120.0, seed=0, problem=p)
    res = simulate(p, road, duration=10.0, speed=v, controller=pd_balance(p, v), x0=[0, 0, np.radians(5), v, 0, 0])
    assert res.success and not res.fell
    assert np.max(np.abs(res.u[0])) <= p.limits.tau_max and np.max(np.abs(res.u[1])) <= p.limits.tau_w_max
    assert abs(np.degrees(res.x[2, -1])) < 0.1  # the 5 deg tilt is rejected


def test_saturation_holds_and_is_reported():
    p = transporter()
    v = 5.0
    K = np.zeros((2, 6))
    K[0, 2] = 1e5  # a huge gain: saturates
    res = simulate(p, Road.flat(100.0), duration=1.0, speed=v, controller=linear_feedback(K, v),
                   x0=[0, 0, 0.1, v, 0, 0], jit=False, stop_on_fall=False)
    assert np.max(np.abs(res.u[0])) <= p.limits.tau_max + 1e-12
    assert res.metrics()["saturated_fraction"] > 0.0


def test_python_callable_controller_equals_compiled_gain():
    p = paper()
    v = 2.0
    ctrl = pd_balance(p, v)
    road = Road.iso8608("D", 60.0, seed=1, problem=p)
    kw = dict(duration=1.0, speed=v, x0=[0, 0, 0.1, v, 0, 0], jit=False)
    a = simulate(p, road, controller=ctrl, **kw)
    b = simulate(p, road, controller=lambda t, x: ctrl(t, x), **kw)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)


def test_jit_and_vm_give_the_same_trajectory():
    p = transporter()
    v = 5.0
    road = Road.iso8608("D", 60.0, seed=3, problem=p)
    kw = dict(duration=2.0, speed=v, controller=pd_balance(p, v), x0=[0, 0, 0.1, v, 0, 0])
    a = simulate(p, road, jit=True, **kw)
    b = simulate(p, road, jit=False, **kw)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-9, atol=1e-9)


def test_batch_equals_single_runs():
    p = transporter()
    roads = [Road.iso8608("C", 80.0, seed=s, problem=p) for s in (0, 1)]
    speeds = [3.0, 6.0]
    runs, singles = [], []
    for j, road in enumerate(roads):
        for v in speeds:
            c = pd_balance(p, v)
            runs.append({"road": j, "scale": 2.0, "speed": v, "x0": [0, 0, 0.1, v, 0, 0], "c": c.c})
            big = Road(s=road.s, heights=2.0 * road.heights, slopes=2.0 * road.slopes)
            singles.append(simulate(p, big, duration=1.5, speed=v, controller=c, x0=[0, 0, 0.1, v, 0, 0],
                                    jit=False))
    batch = simulate_batch(p, roads, duration=1.5, runs=runs, controller=pd_balance(p, 0.0), jit=False, chunk=400)
    for a, b in zip(batch, singles):
        assert a.x.shape == b.x.shape
        np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(a.contact, b.contact)


@pytest.mark.parametrize("kw,msg", [
    (dict(duration=-1.0), "duration = -1.0 is not allowed"),
    (dict(duration=1.0, dt=0.0), "dt = 0.0 is not allowed"),
    (dict(duration=1.0, integrator="euler"), "integrator = 'euler' is not allowed"),
    (dict(duration=1.0, x0=[0, 0, 0]), "x0 = .* is not allowed"),
    (dict(duration=1.0, controller="lqr"), "controller = 'lqr' is not allowed"),
])
def test_bad_arguments_are_clear_errors(kw, msg):
    with pytest.raises(ValueError, match=msg):
        simulate(paper(), Road.flat(10.0), **kw)
