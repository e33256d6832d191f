"""controllers: the one start state, the Run record and its list builder, linear feedback, PD balance."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from segway_ocp.controllers import Run, batch_runs, linear_feedback, loop_controller, pd_balance, start_state
from segway_ocp.linear import linearize
from segway_ocp.sample import LoopController, reference

from .problems import paper, transporter


def test_start_state_is_spec_3a():
    np.testing.assert_array_equal(start_state(5.0, 0.1), [0.0, 0.0, 0.1, 5.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="expected finite numbers"):
        start_state(math.inf)


def test_run_starts_at_the_start_state_and_the_builder_broadcasts():
    runs = batch_runs([1.0, 2.0, 3.0], theta0=0.05, road=[0, 1, 1], scale=[1.0, 0.5, 0.0],
                      config=[{"seed": s} for s in range(3)])
    assert [r.road for r in runs] == [0, 1, 1] and [r.scale for r in runs] == [1.0, 0.5, 0.0]
    for r, v in zip(runs, (1.0, 2.0, 3.0)):
        np.testing.assert_array_equal(r.x0, start_state(v, 0.05))
    assert runs[2].config == {"seed": 2} and runs[0].c is None
    other = Run(speed=2.0, start=[1.0, 0, 0.05, 2.0, 0, 0])
    np.testing.assert_array_equal(other.x0, [1.0, 0, 0.05, 2.0, 0, 0])
    with pytest.raises(ValueError, match="Run.road"):
        Run(speed=1.0, road=-1)
    with pytest.raises(ValueError, match="Run.start"):
        Run(speed=1.0, start=[0.0, math.nan, 0, 0, 0, 0])


def test_linear_feedback_is_minus_K_times_the_error():
    rng = np.random.default_rng(0)
    K = rng.normal(size=(2, 6))
    v, t = 3.0, 0.7
    c = linear_feedback(K, u_ref=(0.2, -0.1))
    x = rng.normal(size=6)
    x_ref = np.array([1.5 + v * t, 0, 0, v, 0, 0])
    np.testing.assert_allclose(np.asarray(reference(t, v, 1.5)).ravel(), x_ref, rtol=1e-15)
    np.testing.assert_allclose(c(x, x_ref), np.array([0.2, -0.1]) - K @ (x - x_ref), rtol=1e-14, atol=1e-14)
    with pytest.raises(ValueError, match="2x6"):
        linear_feedback(np.zeros((6, 2)))


@pytest.mark.parametrize("problem", [paper(), transporter()], ids=["paper", "transporter"])
def test_pd_balance_stabilises_the_linearised_vehicle(problem):
    """Closed-loop eigenvalues of A - B K: every mode but the vertical one (uncontrollable, damped) and the
    rolling position (not fed back: a zero eigenvalue) in the left half-plane."""
    lin = linearize(problem, 2.0)
    K = pd_balance(problem).c[:12].reshape(2, 6, order="F")
    ev = np.linalg.eigvals(lin.A - lin.B @ K)
    assert np.sum(np.abs(ev) < 1e-9) == 1  # the position x
    assert np.all(ev[np.abs(ev) >= 1e-9].real < 0)


def test_loop_controller_takes_every_kind_of_controller():
    """None, a law, a CasADi Function (t, x) and a Python callable (t, x) become a LoopController whose step gives
    the law's input (the Function's and the callable's see the sample's time t)."""
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 6)
    f = ca.Function("f", [t, x], [ca.vertcat(x[2], t)])
    xs, xr = np.arange(6.0), np.zeros(6)
    for ctrl, want in ((f, [2.0, 0.5]), (lambda tt, xx: np.array([xx[2], tt]), [2.0, 0.5]), (None, [0.0, 0.0]),
                       (linear_feedback(np.eye(2, 6)), [-0.0, -1.0])):
        lc = loop_controller(ctrl)
        assert isinstance(lc, LoopController)
        step = lc.step(1024)
        th = np.zeros(step.size1_in(7))
        th[6:6 + lc.c.size] = lc.c
        u = step(lc.z0, xs, xr, np.zeros(2), 5, 0.5, 0, th, np.zeros(1024), [1, 1], 1)[1]
        np.testing.assert_allclose(np.asarray(u).ravel(), want, atol=1e-15)
    assert loop_controller(f).compilable and not loop_controller(lambda tt, xx: xx[:2]).compilable
    with pytest.raises(ValueError, match="is not allowed"):
        loop_controller("lqr")
