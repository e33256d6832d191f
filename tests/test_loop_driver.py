"""loop.run_chunks (the C entry point on threads, outputs written in place) against independent paths."""

import numpy as np
import pytest

from segway_ocp import Road, load_problem
from segway_ocp.controllers import Run, batch_runs, pd_balance
from segway_ocp.loop import LAW_OUTPUTS, STATE, STOP, STOPPED, ChunkBatch, law_chunk, road_table, run_chunks
from segway_ocp.nmpc.compiled_loop import compiled_loop
from segway_ocp.results import RunStatus
from segway_ocp.simulate import simulate_batch


@pytest.fixture(scope="module")
def setup():
    p = load_problem("paper")
    roads = [Road.iso8608("H", 60, seed=s, problem=p) for s in range(2)]
    return p, roads, road_table(roads)


def test_batch_on_the_table_equals_the_embedded_road_path(setup):
    """simulate_batch with the roads as data (threads, C entry) equals its previous path (the roads embedded in
    a road_bank interpolant, CasADi map) run by run to 1e-9: other roads, scales, gains, and a fall."""
    p, roads, _ = setup
    v = 25 / 3.6
    ctrl = pd_balance(p, v)
    runs = batch_runs([v, v, v], theta0=[0.05, 0.1, 0.05], road=[0, 1, 1], scale=[1.0, 0.5, 1.0],
                      controllers=[ctrl, ctrl, type(ctrl)(ctrl.fn, np.zeros(ctrl.c.size), "zero")])
    new = simulate_batch(p, roads, duration=2.2, runs=runs, controller=ctrl)
    old = simulate_batch(p, roads, duration=2.2, runs=runs, controller=ctrl, road_as_data=False)
    assert new[0].stats["road_as_data"] and "road_as_data" not in old[0].stats
    assert new[2].status is RunStatus.FELL and new[0].status is RunStatus.COMPLETED
    for a, b in zip(new, old):
        assert a.status is b.status and a.x.shape == b.x.shape
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.F_c, b.F_c, rtol=1e-12, atol=1e-8)
        np.testing.assert_allclose(a.road, b.road, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(a.saturated, b.saturated)


def test_threads_and_the_casadi_call_give_the_same_outputs(setup):
    """The C entry point on 2 threads, on 1 thread, and the CasADi Function through dense_call (no C entry)
    give bit-identical outputs; a run that stopped is filled (frozen state, STOPPED) and not evaluated again."""
    p, _, tab = setup
    v = 25 / 3.6
    ctrl = pd_balance(p, v)
    fn, compiled, _, entry = law_chunk(p, ctrl, 1e-3, 1, tab.capacity, p.limits.fall_angle, True)
    if not compiled:
        pytest.skip("no C compiler")
    m = fn.size2_in(1)
    nr, n_chunks = 3, 3
    z = np.zeros((nr, 7))
    z[:, 3], z[:, 6], z[:, 2] = v, 1.0, [0.02, 0.3, 0.6]
    c = np.tile(ctrl.c, (nr, 1))
    c[2] = 0.0  # no feedback: falls within the first chunk
    cols = [np.ascontiguousarray(tab.table[:, j]) for j in (0, 1, 0)]
    batch = ChunkBatch(z=z, run=np.array([[v, 1.0, 0, 0]] * nr), c=c, faults=np.zeros((nr, n_chunks * m)),
                       columns=cols, grid=tab.grid)
    fills = tuple(STATE if k == "x" else STOP if k == "run_status" else 0.0 for k in LAW_OUTPUTS)
    outs = [run_chunks(fn, e, batch, n_chunks, fills, threads=t) for e, t in ((entry, 2), (entry, 1), (None, 1))]
    for zf, raw, done in outs[1:]:
        np.testing.assert_array_equal(zf, outs[0][0])
        assert done == outs[0][2] == n_chunks
        for a, b in zip(raw, outs[0][1]):
            np.testing.assert_array_equal(a, b)
    zf, raw, _ = outs[0]
    st = raw[LAW_OUTPUTS.index("run_status")][2, 1:, 0]
    k = int(np.flatnonzero(st > 0)[0])
    assert k < m and st[k] == int(RunStatus.FELL) and np.all(st[k + 1:] == STOPPED)
    np.testing.assert_array_equal(raw[0][2, m + 1:], np.tile(zf[2], (n_chunks * m - m, 1)))  # frozen
    np.testing.assert_array_equal(batch.z[:, 6], 1.0)  # the caller's start states are left as given


def test_compiled_loop_threads_option(setup):
    """CompiledLoop.run on 1 and 2 threads: the same trajectories (bit for bit)."""
    p, _, tab = setup
    v = 25 / 3.6
    loop = compiled_loop(p, pd_balance(p, v), roads=tab)
    runs = [Run(speed=v, theta0=0.03 * i, road=i % 2) for i in range(4)]
    a, b = (loop.run(tab, runs, duration=1.2, threads=t) for t in (1, 2))
    np.testing.assert_array_equal(a.x, b.x)
    for k in a.outputs:
        np.testing.assert_array_equal(a.outputs[k], b.outputs[k])


@pytest.mark.parametrize("kw,msg", [(dict(threads=0), "threads = 0 is not allowed"),
                                    (dict(group=0), "group = 0 is not allowed")])
def test_bad_driver_options_are_clear_errors(setup, kw, msg):
    p, _, tab = setup
    loop = compiled_loop(p, pd_balance(p, 5.0), roads=tab)
    with pytest.raises(ValueError, match=msg):
        loop.run(tab, [Run(speed=5.0)], duration=0.1, **kw)
