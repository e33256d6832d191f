"""The one closed-loop sample (segway_ocp.sample): its rules against closed forms, every driver of it giving the
same run, results that never depend on the clock, the computation delay, and a new controller in one line."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from segway_ocp import Road, registry
from segway_ocp import sample as smp
from segway_ocp.analysis import stability as st
from segway_ocp.controllers import Run, linear_feedback, pd_balance
from segway_ocp.loop import road_table
from segway_ocp.nmpc import NMPCOptions, build_nmpc, run_nmpc
from segway_ocp.nmpc.closed_loop import nmpc_loop
from segway_ocp.results import RunStatus
from segway_ocp.simulate import simulate

from .problems import paper, transporter


def test_input_rule_checks_clips_and_delays():
    p = transporter()
    lim = np.asarray(p.limits.u_max, float)
    rule = smp.input_rule(p)
    x = np.zeros(6)
    u, u_new, bad, sat = (np.ravel(a) for a in rule([np.nan, 3 * lim[1]], [0.5, 0.0], [1.0, 2.0], 0, x))
    np.testing.assert_array_equal(u_new, [0.5, lim[1]])  # NaN zeroed (plus u_ff), the other clipped
    np.testing.assert_array_equal(u, u_new)
    assert bad[0] == 1 and list(sat) == [0, 1]
    u, u_new, bad, _ = (np.ravel(a) for a in rule([1.0, -2.0], [0.0, 0.0], [7.0, -8.0], 1, x))
    np.testing.assert_array_equal(u, [7.0, -8.0])  # delay 1: the input computed a sample earlier
    np.testing.assert_array_equal(u_new, [1.0, -2.0])
    assert bad[0] == 0


def test_guard_rule_keeps_a_fall_drops_a_divergence_and_freezes_a_stopped_run():
    fall = 1.0
    g = smp.guard_rule(fall)
    x = np.arange(6.0) * 0.1
    cases = [  # (x_next, alive) -> (state kept, alive next, status)
        (np.r_[0, 0, 0.5, 0, 0, 0], 1, True, 1, RunStatus.COMPLETED),
        (np.r_[0, 0, 1.5, 0, 0, 0], 1, True, 0, RunStatus.FELL),
        (np.r_[0, np.nan, 0.5, 0, 0, 0], 1, False, 0, RunStatus.DIVERGED),
        (np.r_[2e8, 0, 0.5, 0, 0, 0], 1, False, 0, RunStatus.DIVERGED),
        (np.r_[0, 0, 0.5, 0, 0, 0], 0, False, 0, None),
    ]
    for xn, alive, kept, alive_next, status in cases:
        x_rec, a, _, code = (np.ravel(v) for v in g(x, xn, alive))
        np.testing.assert_array_equal(x_rec, xn if kept else x)
        assert a[0] == alive_next
        assert code[0] == (smp.STOPPED if status is None else int(status))


@pytest.fixture(scope="module")
def law_case():
    p = paper()
    roads = [Road.iso8608("H", 120, seed=s, problem=p) for s in range(2)]
    runs = [Run(speed=30 / 3.6, theta0=0.05, road=1, scale=0.7), Run(speed=30 / 3.6, road=0),
            Run(speed=30 / 3.6, theta0=0.05, road=0, c=np.zeros(14))]  # zero gains: the last one falls
    return p, road_table(roads), runs


def test_every_driver_of_a_law_gives_the_same_run(law_case):
    """The compiled chunk on 1 and 2 threads and the compiled sample called per sample: bit-identical; CasADi's
    VM: the same to rounding; the run with zero gains falls, the state that passed the angle is its last."""
    p, tab, runs = law_case
    ctrl = pd_balance(p).loop_controller()
    loop = smp.build_loop(p, ctrl, capacity=tab.capacity)
    vm = smp.build_loop(p, ctrl, capacity=tab.capacity, jit=False)
    a = loop.run(tab, runs, duration=2.0, threads=1)
    b = loop.run(tab, runs, duration=2.0, threads=2)
    c = vm.run(tab, runs, duration=2.0)
    assert a.status[2] is RunStatus.FELL and a.status[0] is RunStatus.COMPLETED
    for i, r in enumerate(runs):
        each = loop.run_each(tab, r, duration=2.0)
        m = int(a.samples[i])
        assert int(each.samples[0]) == int(b.samples[i]) == m
        for other in (b.x[i], each.x[0]):
            np.testing.assert_array_equal(other[:, :m + 1], a.x[i][:, :m + 1])
        np.testing.assert_array_equal(each.u[0][:, :m], a.u[i][:, :m])
        np.testing.assert_allclose(c.x[i][:, :m + 1], a.x[i][:, :m + 1], rtol=0, atol=1e-12)
    m = int(a.samples[2])
    assert abs(a.x[2][2, m]) > p.limits.fall_angle and np.all(np.abs(a.x[2][2, :m]) <= p.limits.fall_angle)


def test_a_law_s_loop_matches_cvodes_independently():
    """The sample's RK4 against CVODES with located contact events (another integrator), the LQR on class C."""
    p = transporter()
    v = 20 / 3.6
    road = Road.iso8608("C", 80.0, seed=2, problem=p)
    ctrl = registry.make("lqr", p, v)
    kw = dict(duration=2.0, speed=v, controller=ctrl, x0=[0, 0, np.radians(5), v, 0, 0], dt=5e-4)
    a, b = simulate(p, road, **kw), simulate(p, road, integrator="cvodes", **kw)
    assert a.success and b.success
    assert np.max(np.abs(a.x[2] - b.x[2])) < 1e-6


@pytest.fixture(scope="module")
def nmpc_case():
    p = transporter()
    v = 15 / 3.6
    roads = [Road.iso8608("D", 60, seed=s, problem=p) for s in range(2)]
    nm = build_nmpc(p, v, options=NMPCOptions.from_problem(p, horizon=10, jit=False))
    return p, v, roads, nm


@pytest.mark.parametrize("preview", [True, False])
def test_the_nmpc_batch_and_run_nmpc_are_one_sample(nmpc_case, preview):
    """``Loop.run`` (a batch) and ``run_nmpc`` (one call per sample): the same trajectory bit for bit, injected
    faults taken by the fallbacks and counted."""
    p, v, roads, nm = nmpc_case
    tab = road_table(roads)
    loop = nmpc_loop(nm, tab.capacity)
    runs = [Run(speed=v, theta0=0.05, road=1), Run(speed=v, road=0)]
    n = int(round(1.0 / loop.sample_time))
    faults = np.zeros((2, n))
    faults[0, [10, 11, 30]] = 1
    b = loop.run(tab, runs, duration=1.0, faults=faults, preview=preview)
    assert b.counts(0)["fallbacks"] == 3 and b.counts(1)["fallbacks"] == 0
    for i, r in enumerate(runs):
        ref = run_nmpc(p, roads[r.road], duration=1.0, speed=v, x0=r.x0, nmpc=nm, faults=np.flatnonzero(faults[i]),
                       preview=preview)
        m = int(b.samples[i])
        np.testing.assert_array_equal(b.x[i][:, :m + 1], ref.x)
        np.testing.assert_array_equal(b.u[i][:, :m], ref.u[:, :m])
        np.testing.assert_array_equal(b.outputs["fallback"][i, 0, :m], ref.extra["fallback"])
        assert ref.stats["fallbacks"] == (3 if i == 0 else 0)


def test_time_never_changes_a_run(nmpc_case, monkeypatch):
    """Every fifth sample made to take 30 ms (longer than the 20 ms sample time): the overruns are counted, the
    trajectory is bit-identical to the unhindered run's."""
    p, v, roads, nm = nmpc_case
    kw = dict(duration=0.6, speed=v, x0=Run(speed=v, theta0=0.05).x0, nmpc=nm)
    calm = run_nmpc(p, roads[0], **kw)
    real = smp._single_call

    def slow(loop, b, s, rows):
        call = real(loop, b, s, rows)

        def delayed(k):
            if k % 5 == 1:
                time.sleep(0.03)
            return call(k)

        return delayed

    monkeypatch.setattr(smp, "_single_call", slow)
    loaded = run_nmpc(p, roads[0], **kw)
    assert calm.stats["overruns"] == 0 and loaded.stats["overruns"] >= 5
    np.testing.assert_array_equal(loaded.x, calm.x)
    np.testing.assert_array_equal(loaded.u, calm.u)
    assert loaded.stats["fallbacks"] == calm.stats["fallbacks"] == 0


def test_compute_delay_applies_each_input_one_sample_late():
    """Delay 1: the input applied at sample k is the LQR's u = clip(-K (x_(k-1) - x_ref(t_(k-1)))) (numpy here),
    zero at the first sample; the same in the compiled loop and on CasADi's VM."""
    p = transporter()
    v = 10 / 3.6
    K = np.asarray(registry.make("lqr", p, v).c[:12]).reshape(2, 6, order="F")
    road = Road.iso8608("C", 60.0, seed=1, problem=p)
    kw = dict(duration=1.0, speed=v, controller=linear_feedback(K), x0=[0, 0, 0.05, v, 0, 0], compute_delay=1)
    res = simulate(p, road, **kw)
    vm = simulate(p, road, jit=False, **kw)
    lim = np.asarray(p.limits.u_max, float)[:, None]
    xr = np.zeros((6, res.t.size))
    xr[0], xr[3] = v * res.t, v
    want = np.clip(-K @ (res.x - xr), -lim, lim)
    np.testing.assert_array_equal(res.u[:, 0], 0.0)
    np.testing.assert_allclose(res.u[:, 1:-1], want[:, :-2], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(vm.x, res.x, rtol=0, atol=1e-12)
    assert res.config["compute_delay"] == 1
    with pytest.raises(ValueError, match="compute_delay = 2 is not allowed"):
        simulate(p, road, **{**kw, "compute_delay": 2})


def test_a_new_controller_is_one_file_and_one_registry_line(monkeypatch):
    """A PD variant registered here runs in a stability map like any other controller: its records equal those of
    ``simulate`` with the same law on the cell's roads."""

    def make(problem, speed, settings):
        return pd_balance(problem, bandwidth=4.0, name="PD soft").loop_controller()

    monkeypatch.setitem(registry.CONTROLLERS, "pd-soft", registry.Entry("pd-soft", make))
    spec = st.SweepSpec(problem=transporter(), controller="pd-soft", classes=("C",), speeds_kmh=(10.0,), seeds=(0, 1),
                        duration=2.0, settle_s=1.0)
    got = st.run_task(spec, st.Task("C", 10.0, spec.seeds))
    v = 10 / 3.6
    for i, seed in enumerate(spec.seeds):
        road = Road.iso8608("C", spec.road_length, seed=seed, problem=spec.problem)
        res = simulate(spec.problem, road, duration=2.0, speed=v, controller=pd_balance(spec.problem, bandwidth=4.0),
                       x0=Run(speed=v, theta0=math.radians(spec.theta0_deg)).x0)
        assert got["max_abs_theta_deg"][i] == pytest.approx(float(np.degrees(np.max(np.abs(res.x[2])))), rel=1e-12)
    with pytest.raises(ValueError, match="controller = 'pd-none' is not allowed"):
        replace(spec, controller="pd-none")
