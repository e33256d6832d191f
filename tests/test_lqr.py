"""Tests of segway_ocp.lqr: Riccati identities, closed-loop poles, margins, closed-loop runs, CLI."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest
import scipy.linalg

from segway_ocp.cli import common as cli
from segway_ocp.lqr import design_dlqr, design_lqr, lqr_controller, main, riccati_residual
from segway_ocp.problem import load_problem
from segway_ocp.road import Road, class_table
from segway_ocp.simulate import Controller, simulate, simulate_batch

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
    assert design.method == "full pair"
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
    np.testing.assert_allclose(c(t, x), -d.K @ (x - x_ref), rtol=1e-12, atol=1e-12)
    assert "DLQR" in lqr_controller(problem, v, dt=0.01).name


# ----------------------------------------------------------------------------------------------------------------
# closed loop on the switching-contact plant

def _batch(problem, seeds, *, speed, theta0_deg, duration):
    """Runs on class C (the paper's own table: its 'D' = 256e-6 m^3, ISO class C) for each seed, plus the same
    road scaled by 0 (flat), from a tilt; each starts on the road (y = yr(0))."""
    cls = "C" if "C" in class_table(problem) else "D"
    roads = [Road.iso8608(cls, speed * duration * 1.2 + 20, seed=s, problem=problem) for s in seeds]
    ctrl = lqr_controller(problem, speed)
    runs = []
    for j, rd in enumerate(roads):
        for scale in (0.0, 1.0):
            y0, yd0 = scale * rd.height(0.0), scale * rd.slope(0.0) * speed
            runs.append({"road": j, "scale": scale, "speed": speed,
                         "x0": [0.0, float(y0), math.radians(theta0_deg), speed, float(yd0), 0.0]})
    return runs, simulate_batch(problem, roads, duration=duration, runs=runs, controller=ctrl)


@pytest.mark.parametrize("name", PROBLEMS)
def test_recovers_from_10deg_and_rides_class_c_at_20kmh(name):
    p = load_problem(name)
    v = 20 / 3.6
    runs, results = _batch(p, (0, 1, 2), speed=v, theta0_deg=10.0, duration=10.0)
    lim = np.array([[p.limits.tau_max], [p.limits.tau_w_max]])
    for run, res in zip(runs, results):
        assert not res.fell and res.success, (run, res.message)
        assert np.all(np.abs(res.u) <= lim)  # the applied input never exceeds the limits
        assert abs(math.degrees(res.x[2, -1])) < 0.2  # back upright after 10 s
        assert abs(res.x[3, -1] - v) < 0.05  # and holding the speed [m/s]
        if run["scale"] == 0.0:
            assert np.all(res.contact)  # flat road: the tyre never leaves it
            assert abs(res.x[0, -1] - v * res.t[-1]) < 0.1  # position tracked [m]


def test_transporter_saturates_but_recovers_at_rest():
    """From 10 deg the transporter's torques hit their limits at first; saturation is reported and respected."""
    p = load_problem("transporter")
    res = simulate(p, Road.flat(30.0), duration=5.0, controller=lqr_controller(p, 0.0),
                   x0=[0, 0, math.radians(10), 0, 0, 0])
    assert not res.fell
    assert 0 < res.metrics()["saturated_fraction"] < 0.05
    lim = np.array([[p.limits.tau_max], [p.limits.tau_w_max]])
    assert np.all(np.abs(res.u) <= lim)
    assert np.all(res.saturated == (np.abs(res.u) >= lim))
    assert abs(math.degrees(res.x[2, -1])) < 0.2


# ----------------------------------------------------------------------------------------------------------------
# command line

def test_cli_help_exits_0(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "--theta0" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["--bogus"], ["--road", "Z"], ["--dt", "0.5"], ["--speed", "-1"],
                                  ["--design", "magic"]])
def test_cli_bad_args_exit_2_one_line(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "error" in err


@pytest.mark.parametrize("name,road", [("paper", "H"), ("transporter", "C")])
def test_cli_json_record(name, road, tmp_path, capsys):
    argv = ["--problem", name, "--road", road, "--speed", "30", "--duration", "1", "--json", "--out", str(tmp_path)]
    assert main(argv) == 0
    rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("problem", "road", "speed_kmh", "seed", "duration_s", "controller", "fell", "t_end_s",
                "max_abs_theta_deg", "rms_theta_deg", "speed_rms_error_kmh", "max_abs_tau", "max_abs_tau_w",
                "saturated_fraction", "flight_fraction", "solve_ms_median", "wall_s"):
        assert key in rec
    assert rec["controller"] == "lqr" and rec["fell"] is False and rec["problem"] == name
    assert rec["t_end_s"] == pytest.approx(1.0)
    assert rec["lqr"]["riccati_residual"] <= 1e-8
    assert all(f for f in rec["files"])


def test_simulate_defaults_to_lqr(tmp_path, capsys):
    """cli picks LQR as simulate's default controller; the paper problem stays upright on its class H."""
    from segway_ocp.simulate import main as simulate_main

    assert cli.default_controller() == "lqr"
    argv = ["--road", "H", "--speed", "30", "--duration", "3", "--json", "--out", str(tmp_path)]
    assert simulate_main(argv) == 0
    rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rec["controller"] == "lqr" and rec["fell"] is False
