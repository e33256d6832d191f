"""Simulator identities: RK4 order, RK4 vs CVODES, expm of a linear system, contact events, falls, batches,
and the counts of what the loop clips or replaces (saturation, non-finite controller outputs, event cap)."""

import math

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

from segway_ocp import Road, _cvodes
from segway_ocp import simulate as sim
from segway_ocp._casadi import rk4
from segway_ocp.controllers import Run, batch_runs, pd_balance, start_state
from segway_ocp.loop import road_table
from segway_ocp.results import RunStatus
from segway_ocp.sample import COMMON_OUTPUTS, build_loop, reference
from segway_ocp.simulate import simulate, simulate_batch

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


# y tolerance relative to the largest |y| of the run: without contact events (paper, its tyre never lifts) RK4
# keeps its order (dt = 0.5 ms: 3e-8 m of 0.017 m measured); with events (transporter, 7 in 2 s) a step that
# holds one loses it (3e-6 m of 0.025 m measured)
@pytest.mark.parametrize("name,cls,speed,y_rtol", [("paper", "H", 30.0, 1e-5), ("transporter", "C", 20.0, 1e-3)])
def test_rk4_and_cvodes_agree(name, cls, speed, y_rtol):
    from segway_ocp import load_problem

    p = load_problem(name)
    v = speed / 3.6
    road = Road.iso8608(cls, 80.0, seed=2, problem=p)
    x0 = [0, 0, np.radians(5), v, 0, 0]
    kw = dict(duration=2.0, speed=v, controller=pd_balance(p), x0=x0)
    a = simulate(p, road, integrator="rk4", jit=False, dt=5e-4, **kw)
    b = simulate(p, road, integrator="cvodes", dt=5e-4, **kw)
    assert a.success and b.success
    assert np.max(np.abs(a.x[2] - b.x[2])) < 1e-6  # pitch [rad] (1e-7 measured)
    assert np.max(np.abs(a.x[1] - b.x[1])) < y_rtol * np.max(np.abs(b.x[1]))


def _step_down_road(depth):
    s = np.arange(0, 60.0 + 1e-9, 0.01)
    h = np.where((s > 10.0) & (s < 30.0), -depth, 0.0)  # a 20 m long dip with 1 cm ramps
    return Road.from_samples(s, h, label=f"step down {depth} m")


@pytest.mark.parametrize("integrator", ["rk4", "cvodes"])
def test_step_down_deeper_than_deflection_gives_flight_with_zero_force(integrator):
    p = transporter()
    d0 = p.vehicle.static_deflection
    v = 3.0
    res = simulate(p, _step_down_road(5 * d0), duration=4.5, speed=v, controller=pd_balance(p),
                   integrator=integrator, x0=[7.0, 0, 0, v, 0, 0], jit=False)
    assert res.success
    flight = ~res.contact
    assert flight.any() and flight.mean() < 0.5
    assert np.all(res.F_c[flight] == 0.0)
    assert np.all(res.F_c >= 0.0)
    # in flight only gravity acts vertically: the centre of mass falls freely, its vertical velocity
    # ydot - m L sin(theta) thetadot / (m + mw) changes by exactly -g dt over every step
    v = p.vehicle
    k0 = int(np.argmax(flight))
    k1 = k0 + int(np.argmin(flight[k0:]))  # first contact after the first flight
    seg = np.arange(k0, k1 - 1)  # samples whose whole next step is in flight
    assert seg.size > 10
    x = res.x[:, seg[0]:seg[-1] + 2]
    v_com = x[4] - v.m * v.L * np.sin(x[2]) * x[5] / (v.m + v.mw)
    np.testing.assert_allclose(np.diff(v_com) / np.diff(res.t[seg[0]:seg[-1] + 2]), -v.g, rtol=1e-6)


def test_open_loop_falls_and_is_reported_without_nan():
    p = paper()
    res = simulate(p, Road.flat(100.0), duration=10.0, x0=[0, 0, 0.05, 0, 0, 0], jit=False)
    assert res.fell and not res.success and res.status is RunStatus.FELL
    assert res.t_end < 10.0 and res.message == RunStatus.FELL.describe(res.t_end, p.limits.fall_angle_deg)
    # the trajectory ends at the state that passed the fall angle (a state, kept), every one before it upright
    assert np.all(np.isfinite(res.x)) and np.all(np.abs(res.x[2, :-1]) <= p.limits.fall_angle)
    assert abs(res.x[2, -1]) > p.limits.fall_angle
    assert res.x.shape[1] == res.t.size == res.u.shape[1]


def test_pd_balance_keeps_paper_upright_on_class_H_at_30_kmh():
    p = paper()
    v = 30 / 3.6
    road = Road.iso8608("H", 120.0, seed=0, problem=p)
    res = simulate(p, road, duration=10.0, speed=v, controller=pd_balance(p), x0=[0, 0, np.radians(5), v, 0, 0])
    assert res.success and not res.fell and res.status is RunStatus.COMPLETED
    assert abs(np.degrees(res.x[2, -1])) < 0.1  # the 5 deg tilt is rejected


@pytest.mark.parametrize("integrator", ["rk4", "cvodes"])
def test_saturation_is_counted_against_a_known_input(integrator):
    """Open loop with u_ff beyond the limit on exactly 20 samples, at it on 3 and just inside on 5: 23 samples are
    saturated (at the bound counts), the applied torque there is the signed limit, elsewhere u_ff itself."""
    p = transporter()
    n = 100
    lim = p.limits.tau_max
    u_ff = np.zeros((2, n))
    u_ff[0, 10:30] = 2.5 * lim
    u_ff[0, 40:43] = -lim
    u_ff[0, 50:55] = 0.999 * lim
    res = simulate(p, Road.flat(20.0), duration=n * 1e-3, u_ff=u_ff, integrator=integrator, jit=False,
                   stop_on_fall=False)
    assert res.success
    assert int(np.sum(res.saturated[0, :n])) == 23 and not res.saturated[1].any()
    np.testing.assert_array_equal(res.u[0, 10:30], lim)
    np.testing.assert_array_equal(res.u[0, 40:43], -lim)
    np.testing.assert_array_equal(res.u[0, 50:55], 0.999 * lim)
    assert res.metrics()["saturated_fraction"] == pytest.approx(23 / (n + 1))


def _nan_between(t0, t1):
    """A CasADi controller (t, x) -> u that outputs NaN torques for t0 <= t < t1 [s] and zero otherwise."""
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 6)
    bad = ca.logic_and(t >= t0, t < t1)
    u = ca.if_else(bad, ca.DM([np.nan, np.nan]), ca.DM([0.0, 0.0]))
    return ca.Function("nan_ctrl", [t, x], [u], ["t", "x"], ["u"])


@pytest.mark.parametrize("integrator,kind", [("rk4", "compiled"), ("rk4", "python"), ("cvodes", "compiled"),
                                             ("cvodes", "python")])
def test_non_finite_controller_outputs_are_counted(integrator, kind):
    """NaN torques on samples 20..34 (15 samples, t = k ms): counted in stats, zero torque applied there."""
    p = transporter()
    ctrl = _nan_between(0.0195, 0.0345)
    if kind == "python":
        ctrl = (lambda c: (lambda t, x: np.asarray(c(t, x)).ravel()))(ctrl)
    res = simulate(p, Road.flat(20.0), duration=0.06, controller=ctrl, integrator=integrator, jit=False)
    assert not res.success and res.status is RunStatus.COMPLETED and np.all(np.isfinite(res.x))
    assert "15 non-finite controller outputs" in res.message  # results.run_success: replaced, so no success
    assert res.stats["controller_bad_outputs"] == 15
    np.testing.assert_array_equal(res.u[:, 20:35], 0.0)


@pytest.mark.slow
def test_cvodes_event_cap_is_counted_not_cut(monkeypatch):
    """With the cap at one event per sample, every sample with an event is counted, the sample still runs its
    full length (no sample has two events here), so the run equals the uncapped one."""
    p = transporter()
    d0 = p.vehicle.static_deflection
    v = 3.0
    kw = dict(duration=4.5, speed=v, controller=pd_balance(p), integrator="cvodes", x0=[7.0, 0, 0, v, 0, 0])
    full = simulate(p, _step_down_road(5 * d0), **kw)
    monkeypatch.setattr(_cvodes, "EVENT_CAP", 1)
    capped = simulate(p, _step_down_road(5 * d0), **kw)
    assert full.stats["events"] >= 2 and full.stats["event_cap_hits"] == 0
    assert capped.stats["event_cap_hits"] == full.stats["events"]
    assert capped.t_end == full.t_end == pytest.approx(4.5)
    np.testing.assert_allclose(capped.x, full.x, rtol=1e-9, atol=1e-12)


def test_default_start_is_the_one_start_state():
    p = transporter()
    res = simulate(p, Road.flat(20.0), duration=0.01, speed=2.0, jit=False)
    np.testing.assert_array_equal(res.x[:, 0], start_state(2.0))


def test_run_length_is_bounded_before_allocating():
    with pytest.raises(ValueError, match=f"at most {sim.MAX_SAMPLES} samples"):
        simulate(paper(), Road.flat(10.0), duration=3600.0, dt=1e-5)
    with pytest.raises(ValueError, match="shorter than one sample"):
        simulate(paper(), Road.flat(10.0), duration=4e-4, dt=1e-3)


def test_sample_function_names_its_inputs_and_outputs():
    p = transporter()
    loop = build_loop(p, pd_balance(p).loop_controller(), capacity=road_table([Road.flat(10.0)]).capacity, jit=False)
    assert loop.sample.name_in() == ["s", "k", "w", "theta", "table", "grid"]
    assert tuple(loop.sample.name_out()) == ("s_next", *COMMON_OUTPUTS)


def test_python_callable_controller_equals_compiled_gain():
    p = paper()
    v = 2.0
    ctrl = pd_balance(p)
    road = Road.iso8608("D", 60.0, seed=1, problem=p)
    kw = dict(duration=1.0, speed=v, x0=[0, 0, 0.1, v, 0, 0], jit=False)
    a = simulate(p, road, controller=ctrl, **kw)
    b = simulate(p, road, controller=lambda t, x: ctrl(x, np.asarray(reference(t, v)).ravel()), **kw)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)


def test_jit_and_vm_give_the_same_trajectory():
    p = transporter()
    v = 5.0
    road = Road.iso8608("D", 60.0, seed=3, problem=p)
    kw = dict(duration=2.0, speed=v, controller=pd_balance(p), x0=[0, 0, 0.1, v, 0, 0])
    a = simulate(p, road, jit=True, **kw)
    b = simulate(p, road, jit=False, **kw)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-9, atol=1e-9)


def test_batch_equals_single_runs():
    p = transporter()
    roads = [Road.iso8608("C", 80.0, seed=s, problem=p) for s in (0, 1)]
    speeds = [3.0, 6.0]
    singles = []
    for j, road in enumerate(roads):
        for v in speeds:
            big = Road(s=road.s, heights=2.0 * road.heights, slopes=2.0 * road.slopes)
            singles.append(simulate(p, big, duration=1.5, speed=v, controller=pd_balance(p),
                                    x0=start_state(v, 0.1), jit=False))
    all_speeds = speeds * len(roads)
    runs = batch_runs(all_speeds, theta0=0.1, controllers=[pd_balance(p) for v in all_speeds],
                      road=[j for j in range(len(roads)) for _ in speeds], scale=2.0)
    assert all(isinstance(r, Run) for r in runs) and [r.road for r in runs] == [0, 0, 1, 1]
    batch = simulate_batch(p, roads, duration=1.5, runs=runs, controller=pd_balance(p), jit=False)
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
    (dict(duration=0.002, u_ff=np.full((2, 2), np.nan)), "u_ff has shape"),
])
def test_bad_arguments_are_clear_errors(kw, msg):
    with pytest.raises(ValueError, match=msg):
        simulate(paper(), Road.flat(10.0), **kw)


def test_batch_runs_checks_its_lists():
    with pytest.raises(ValueError, match="theta0 has 1 entries; expected one per speed"):
        batch_runs([1.0, 2.0], theta0=[0.1])
    with pytest.raises(ValueError, match="Run.speed = nan is not allowed"):
        Run(speed=math.nan)
