"""The NMPC's in-memory build cache is keyed by what goes into the graphs, not by the design speed."""

import dataclasses

import numpy as np

from segway_ocp import nmpc
from segway_ocp.nmpc import build as nmpc_build
from segway_ocp.nmpc.ocp import dlqr

from .problems import paper


def test_two_design_speeds_with_equal_dlqr_designs_share_one_build():
    problem = paper()
    # the premise, by the design itself: the shooting map's DLQR does not depend on the speed (no x dependence)
    a, b = dlqr(problem, 0.5, dt=0.02, n_sub=4), dlqr(problem, 9.0, dt=0.02, n_sub=4)
    assert np.array_equal(a["K"], b["K"]) and np.array_equal(a["P"], b["P"])
    slow = nmpc.build_nmpc(problem, 0.5, jit=False, horizon=4)
    fast = nmpc.build_nmpc(problem, 9.0, jit=False, horizon=4)
    assert fast.graph_key == slow.graph_key and fast.solve is slow.solve
    assert (slow.design_speed, fast.design_speed) == (0.5, 9.0)
    # the shared build plans as a build of its own at 9 m/s does (nothing in the graphs is speed-specific)
    own = nmpc_build._build(problem, 9.0, fast.options, dlqr(problem, 9.0, dt=0.02, n_sub=4), None, None, "")
    x0 = np.array([0.0, 0.0, 0.03, 8.0, 0.0, 0.0])
    shared_plan, own_plan = fast.first_move(x0, speed=8.0)["plan"], own.first_move(x0, speed=8.0)["plan"]
    assert np.abs(shared_plan - own_plan).max() <= 1e-12 * np.abs(own_plan).max()


def test_different_weights_build_different_graphs():
    problem = paper()
    heavier = dataclasses.replace(problem.nmpc, q=tuple(2 * np.asarray(problem.nmpc.q)))
    other = dataclasses.replace(problem, nmpc=heavier)
    a = nmpc.build_nmpc(problem, 1.0, jit=False, horizon=4)
    b = nmpc.build_nmpc(other, 1.0, jit=False, horizon=4)
    assert a.graph_key != b.graph_key and a.solve is not b.solve
    assert not np.array_equal(a.P, b.P)
