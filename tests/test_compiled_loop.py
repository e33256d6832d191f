"""The compiled closed loop (nmpc.compiled_loop) against the Python loops it replaces, on the same inputs."""

import numpy as np
import pytest

from segway_ocp import Road, load_problem
from segway_ocp.controllers import Run, pd_balance
from segway_ocp.nmpc import NMPCOptions, run_nmpc
from segway_ocp.nmpc.compiled_loop import compiled_loop, road_table
from segway_ocp.results import RunStatus
from segway_ocp.simulate import simulate


def _scaled(road, a):
    return Road(s=road.s, heights=a * road.heights, slopes=a * road.slopes, label=road.label)


@pytest.fixture(scope="module")
def paper():
    p = load_problem("paper")
    roads = [Road.iso8608("H", 120, seed=s, problem=p) for s in range(2)]
    return p, roads, road_table(roads)


def test_law_loop_equals_simulate(paper):
    """PD/LQR law: every run of the mapped loop equals simulate()'s previous path (the road embedded in a
    road_bank interpolant, _casadi.rk4) on its scaled road, to 1e-9, a fall included; and simulate()'s default
    path (the road as data) equals that reference too."""
    p, roads, tab = paper
    v = 30 / 3.6
    ctrl = pd_balance(p, v)
    loop = compiled_loop(p, ctrl, roads=tab)
    runs = [Run(speed=v, theta0=0.05, road=1, scale=0.7), Run(speed=v, road=0),
            Run(speed=v, theta0=0.05, road=0, c=np.zeros(16))]  # zero gains: the last one falls
    b = loop.run(tab, runs, duration=3.0, group=2)  # two mapped calls: 2 runs, then 1
    assert b.status[2] is RunStatus.FELL and b.status[0] is RunStatus.COMPLETED
    for i, r in enumerate(runs):
        law = ctrl if r.c is None else type(ctrl)(ctrl.fn, r.c, ctrl.name)
        road = _scaled(roads[r.road], r.scale)
        ref = simulate(p, road, duration=3.0, speed=v, controller=law, x0=r.x0, road_as_data=False)
        now = simulate(p, road, duration=3.0, speed=v, controller=law, x0=r.x0)
        assert now.stats["road_as_data"] and "road_as_data" not in ref.stats
        np.testing.assert_allclose(now.x, ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(now.F_c, ref.F_c, rtol=1e-12, atol=1e-9)
        m = int(b.samples[i])
        assert ref.status is b.status[i]
        assert ref.x.shape[1] == m + 1
        np.testing.assert_allclose(b.x[i][:, :m + 1], ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.u[i][:, :m], ref.u[:, :m], rtol=0, atol=1e-9)


def test_law_loop_bad_arguments(paper):
    p, _, tab = paper
    with pytest.raises(ValueError, match="controller = 'mpc'"):
        compiled_loop(p, "mpc", roads=tab)
    loop = compiled_loop(p, pd_balance(p, 5.0), roads=tab)
    with pytest.raises(ValueError, match="only 2 roads"):
        loop.run(tab, [Run(speed=5.0, road=2)], duration=0.1)
    with pytest.raises(ValueError, match="capacity"):
        loop.run([Road.flat(2000.0)], [Run(speed=5.0)], duration=0.1)


@pytest.mark.parametrize("preview", [True, False])
def test_nmpc_loop_equals_run_nmpc(preview):
    """NMPC (RTI, N = 10): the compiled loop equals run_nmpc (no deadline) to 1e-9, injected faults included."""
    p = load_problem("transporter")
    v = 15 / 3.6
    roads = [Road.iso8608("D", 60, seed=s, problem=p) for s in range(2)]
    tab = road_table(roads)
    opts = NMPCOptions.from_problem(p, horizon=10)
    loop = compiled_loop(p, "nmpc" if preview else "nmpc-nopreview", roads=tab, design_speed=v, options=opts)
    runs = [Run(speed=v, theta0=0.05, road=1, scale=0.8), Run(speed=v, road=0)]
    n = int(round(1.0 / loop.sample_time))
    faults = np.zeros((2, n))
    faults[0, [10, 11, 30]] = 1
    b = loop.run(tab, runs, duration=1.0, faults=faults)
    assert b.counts(0)["fallbacks"] == 3 and b.counts(1)["fallbacks"] == 0
    for i, r in enumerate(runs):
        ref = run_nmpc(p, _scaled(roads[r.road], r.scale), duration=1.0, speed=v, x0=r.x0, nmpc=loop.nmpc,
                       deadline=None, faults=np.flatnonzero(faults[i]), preview=preview)
        m = int(b.samples[i])
        assert ref.x.shape[1] == m + 1
        np.testing.assert_allclose(b.x[i][:, :m + 1], ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.u[i][:, :m], ref.u[:, :m], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(b.outputs["fallback"][i, 0, :m], ref.extra["fallback"])
        np.testing.assert_array_equal(b.outputs["solve_status"][i, 0, :m], ref.extra["status"])


def test_lqr_loop_equals_simulate(paper):
    """The LQR (lqr.lqr_controller) in the compiled loop equals simulate()'s previous path to 1e-9."""
    from segway_ocp.lqr import lqr_controller

    p, roads, tab = paper
    v = 20 / 3.6
    ctrl = lqr_controller(p, v)
    loop = compiled_loop(p, ctrl, roads=tab)
    runs = [Run(speed=v, theta0=0.1, road=0, scale=1.5), Run(speed=v, road=1)]
    b = loop.run(tab, runs, duration=2.0)
    for i, r in enumerate(runs):
        ref = simulate(p, _scaled(roads[r.road], r.scale), duration=2.0, speed=v, controller=ctrl, x0=r.x0,
                       road_as_data=False)
        m = int(b.samples[i])
        assert ref.status is b.status[i] and ref.x.shape[1] == m + 1
        np.testing.assert_allclose(b.x[i][:, :m + 1], ref.x, rtol=0, atol=1e-9)


def test_nmpc_loops_of_two_design_speeds_share_one_compile():
    """The upright DLQR does not depend on the speed, so a sweep's speeds share the graph and its compile; each
    loop still reports its own design speed."""
    from segway_ocp import load_problem
    from segway_ocp.nmpc.compiled_loop import compiled_loop
    from segway_ocp.nmpc.ocp import NMPCOptions

    pb = load_problem("transporter")
    opts = NMPCOptions.from_problem(pb, horizon=4, jit=False)
    a = compiled_loop(pb, "nmpc", roads=1024, design_speed=2.0, options=opts, jit=False)
    b = compiled_loop(pb, "nmpc-nopreview", roads=1024, design_speed=6.0, options=opts, jit=False)
    assert a.chunk is b.chunk and not b.preview
    assert (a.nmpc.design_speed, b.nmpc.design_speed) == (2.0, 6.0)
    assert abs(a.nmpc.K - b.nmpc.K).max() == 0.0
