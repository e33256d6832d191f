"""Tests of segway_ocp.lqr: Riccati identities, closed-loop poles, margins, closed-loop runs (the command line
is tested in test_cli)."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.linalg

from segway_ocp.controllers import Controller
from segway_ocp.lqr import design_dlqr, design_lqr, dlqr_gain, lqr_controller, lqr_gain, riccati_residual
from segway_ocp.problem import load_problem
from segway_ocp.road import Road, class_table
from segway_ocp.simulate import batch_runs, simulate, simulate_batch

PROBLEMS = ("paper", "transporter")


@pytest.fixture(scope="module", params=PROBLEMS)
def problem(request):
    return load_problem(request.param)


@pytest.fixture(scope="module")
def design(problem):
    return design_lqr(problem, 20 / 3.6)


def test_riccati_residual_and_scipy(problem, design):
    """K from control.lqr solves the CARE (relative residual <= 1e-8) and equals R^-1 B' S of scipy's CARE."""
    lin = design.linearization
    assert design.method == "controllable subsystem"
    assert design.riccati_residual <= 1e-8
    S = scipy.linalg.solve_continuous_are(lin.A, lin.B, design.Q, design.R)
    assert riccati_residual(lin.A, lin.B, design.Q, design.R, S) <= 1e-8
    K = np.linalg.solve(design.R, lin.B.T @ S)
    np.testing.assert_allclose(design.K, K, rtol=1e-8, atol=1e-8 * np.max(np.abs(K)))
    np.testing.assert_array_equal(design.Q, np.diag(problem.lqr.q))
    np.testing.assert_array_equal(design.R, np.diag(problem.lqr.r))


def test_scalar_riccati_identity():
    """Scalar integrator xdot = u with weights q, r: S = sqrt(q r), K = sqrt(q / r); residual ~ 0."""
    q, r = 4.0, 0.25
    K, S, _ = control.lqr(np.zeros((1, 1)), np.ones((1, 1)), q * np.eye(1), r * np.eye(1))
    assert S[0, 0] == pytest.approx(math.sqrt(q * r), rel=1e-12)
    assert riccati_residual(np.zeros((1, 1)), np.ones((1, 1)), q * np.eye(1), r * np.eye(1), S) <= 1e-14


def test_closed_loop_poles_in_lhp(design):
    assert np.all(design.closed_loop_eigenvalues.real < 0)
    Acl = design.linearization.A - design.linearization.B @ design.K
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(Acl)),
                               np.sort_complex(design.closed_loop_eigenvalues), rtol=1e-8, atol=1e-10)


def test_uncontrollable_columns_are_zero(design):
    """The y, y' columns of K vanish: the vertical block is decoupled and uncontrollable at upright."""
    assert np.all(design.K[:, [1, 4]] == 0)


def test_reduced_design_equals_full(problem, design):
    """With c = 0 the full-pair CARE has no stabilising solution (vertical mode on the imaginary axis); the
    controllable-subsystem design is used instead and gives the same K (the y block does not enter K)."""
    d0 = design_lqr(problem.with_vehicle(c=0.0), 20 / 3.6)
    assert d0.method == "controllable subsystem"
    np.testing.assert_allclose(d0.K, design.K, rtol=1e-8, atol=1e-10 * np.max(np.abs(design.K)))


def test_margins_meet_lqr_guarantee(problem, design):
    """Diagonal R: each loop tolerates gains in [1/2, inf) and has >= 60 deg phase margin; |1 + L| >= 1."""
    for m in design.margins:
        lo, hi = m.gain_interval
        assert lo <= 0.5 and hi == math.inf
        assert m.pm_deg >= 60.0
        assert m.sm >= 1 - 1e-6
    tau = design.margins[0]
    # the pendulum loop is open-loop unstable: python-control's gain margin is its gain-reduction limit
    assert tau.open_loop_unstable_poles == 1
    assert tau.gm == pytest.approx(tau.gain_interval[0], rel=1e-6)


def _marginal_at(design, i, k):
    """Largest Re of the closed loop with loop i's gain scaled by k (the other loop closed) [1/s]."""
    lin = design.linearization
    idx = [0, 2, 3, 5]
    A, B, K = lin.A[np.ix_(idx, idx)], lin.B[idx], design.K[:, idx]
    Kk = K.copy()
    Kk[i] *= k
    return float(np.max(np.linalg.eigvals(A - B @ Kk).real))


def test_gain_margins_are_stability_edges_or_none(problem, design):
    """A finite gain margin is a loop-gain factor at which a closed-loop pole sits on the imaginary axis; the
    tau_w loop stays stable for every factor, so it has none (python-control's 1/|L(0)| at rounding level,
    7e-17 on the transporter, is not reported)."""
    for i, m in enumerate(design.margins):
        if math.isfinite(m.gm):
            scale = max(1.0, float(np.max(np.abs(np.linalg.eigvals(design.linearization.A)))))
            assert abs(_marginal_at(design, i, m.gm)) <= 1e-6 * scale
            assert min(abs(m.gm - e) for e in m.gain_interval if math.isfinite(e)) <= 1e-6 * m.gm
    tau_w = design.margins[1]
    assert tau_w.gm == math.inf and tau_w.gain_interval == (0.0, math.inf)
    assert "gm none" in tau_w.describe() and "e-1" not in tau_w.describe()
    assert tau_w.as_dict()["gm"] is None


def test_lqr_gain_is_one_implementation_for_any_pair(problem):
    """dlqr_gain on the ZOH pair equals the discrete design (the NMPC's entry point) and scipy's DARE on the
    controllable subsystem; K has exact zeros on y, y'; with c = 0 (vertical mode on |z| = 1) it still works."""
    dt = 0.01
    d = design_dlqr(problem, dt, 5.0)
    Ad, Bd, _ = d.linearization.discrete(dt)
    K, S = dlqr_gain(Ad, Bd, d.Q, d.R)
    np.testing.assert_array_equal(K, d.K)
    idx = [0, 2, 3, 5]
    Sc = scipy.linalg.solve_discrete_are(Ad[np.ix_(idx, idx)], Bd[idx], d.Q[np.ix_(idx, idx)], d.R)
    np.testing.assert_allclose(S[np.ix_(idx, idx)], Sc, rtol=1e-7, atol=1e-9 * np.max(np.abs(Sc)))
    assert np.all(K[:, [1, 4]] == 0) and np.all(S[[1, 4]] == 0)
    assert riccati_residual(Ad, Bd, d.Q, d.R, S, dt=dt) <= 1e-8
    lin0 = design_lqr(problem.with_vehicle(c=0.0)).linearization
    Ad0, Bd0, _ = lin0.discrete(dt)
    K0, _ = dlqr_gain(Ad0, Bd0, d.Q, d.R)
    assert np.max(np.abs(np.linalg.eigvals(Ad0 - Bd0 @ K0))) <= 1 + 1e-9
    Kc, _ = lqr_gain(lin0.A, lin0.B, d.Q, d.R)
    assert np.all(np.linalg.eigvals((lin0.A - lin0.B @ Kc)[np.ix_(idx, idx)]).real < 0)


def test_discrete_design(problem):
    """dlqr on the exact ZOH pair: DARE residual, scipy's DARE, poles inside the unit circle."""
    dt = 0.01
    d = design_dlqr(problem, dt, 20 / 3.6)
    Ad, Bd, _ = d.linearization.discrete(dt)
    assert d.riccati_residual <= 1e-8
    S = scipy.linalg.solve_discrete_are(Ad, Bd, d.Q, d.R)
    K = np.linalg.solve(d.R + Bd.T @ S @ Bd, Bd.T @ S @ Ad)
    np.testing.assert_allclose(d.K, K, rtol=1e-7, atol=1e-7 * np.max(np.abs(K)))
    assert np.all(np.abs(d.closed_loop_eigenvalues) < 1)
    assert d.sampled_spectral_radius(dt) == pytest.approx(np.max(np.abs(d.closed_loop_eigenvalues)), rel=1e-9)
    assert np.all(d.continuous_eigenvalues.real < 0)


def test_paper_fast_pole_needs_short_sample():
    """The paper's continuous design has a pole near -1540 1/s: sampled at 1 ms it is stable, at 10 ms not;
    the discrete design at 10 ms is."""
    p = load_problem("paper")
    d = design_lqr(p)
    assert d.sampled_spectral_radius(1e-3) < 1
    assert d.sampled_spectral_radius(1e-2) > 1
    assert design_dlqr(p, 1e-2).sampled_spectral_radius(1e-2) < 1


def test_lqr_controller(problem):
    v = 20 / 3.6
    c = lqr_controller(problem, v)
    assert isinstance(c, Controller)
    d = design_lqr(problem, v)
    x = np.array([0.3, 0.01, 0.05, v + 0.2, 0.0, -0.1])
    t = 1.5
    x_ref = np.array([v * t, 0, 0, v, 0, 0])
    np.testing.assert_allclose(c(x, x_ref), -d.K @ (x - x_ref), rtol=1e-12, atol=1e-12)
    assert "DLQR" in lqr_controller(problem, v, dt=0.01).name


# ----------------------------------------------------------------------------------------------------------------
# closed loop on the switching-contact plant

def _batch(problem, seeds, *, speed, theta0_deg, duration):
    """Runs on class C (the paper's own table: its 'D' = 256e-6 m^3, ISO class C) for each seed, plus the same
    road scaled by 0 (flat), from a tilt; every run starts at controllers.start_state (SPEC 3a)."""
    cls = "C" if "C" in class_table(problem) else "D"
    roads = [Road.iso8608(cls, speed * duration * 1.2 + 20, seed=s, problem=problem) for s in seeds]
    ctrl = lqr_controller(problem, speed)
    n = 2 * len(roads)
    runs = batch_runs([speed] * n, theta0=math.radians(theta0_deg), road=[j for j in range(len(roads))
                                                                          for _ in (0, 1)],
                      scale=[0.0, 1.0] * len(roads))
    return runs, simulate_batch(problem, roads, duration=duration, runs=runs, controller=ctrl)


@pytest.mark.parametrize("name", PROBLEMS)
def test_recovers_from_10deg_and_rides_class_c_at_20kmh(name):
    p = load_problem(name)
    v = 20 / 3.6
    runs, results = _batch(p, (0, 1, 2), speed=v, theta0_deg=10.0, duration=10.0)
    for run, res in zip(runs, results):
        assert not res.fell and res.success, (run, res.message)
        assert abs(math.degrees(res.x[2, -1])) < 0.2  # back upright after 10 s
        assert abs(res.x[3, -1] - v) < 0.05  # and holding the speed [m/s]
        if run.scale == 0.0:
            assert np.all(res.contact)  # flat road: the tyre never leaves it
            assert abs(res.x[0, -1] - v * res.t[-1]) < 0.1  # position tracked [m]


def test_transporter_saturates_but_recovers_at_rest():
    """From 10 deg the transporter's torques hit their limits at first. The saturated samples are exactly those
    where the unclipped law -K (x_k - x_ref) (recomputed here from the stored states) reaches a limit, and the
    applied input there is the limit with that sign."""
    p = load_problem("transporter")
    d = design_lqr(p, 0.0)
    res = simulate(p, Road.flat(30.0), duration=5.0, controller=d.controller(),
                   x0=[0, 0, math.radians(10), 0, 0, 0])
    assert not res.fell
    lim = np.array([[p.limits.tau_max], [p.limits.tau_w_max]])
    u_law = -d.K @ res.x[:, :-1]  # x_ref = 0 at rest
    want = np.abs(u_law) >= lim
    assert 0 < np.mean(np.any(want, axis=0)) < 0.05
    np.testing.assert_array_equal(res.saturated[:, :-1], want)
    np.testing.assert_allclose(res.u[:, :-1][want], (np.sign(u_law) * lim + 0 * u_law)[want], rtol=1e-15)
    np.testing.assert_allclose(res.u[:, :-1][~want], u_law[~want], rtol=1e-9, atol=1e-9)
    assert abs(math.degrees(res.x[2, -1])) < 0.2
