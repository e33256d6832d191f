"""The NMPC predicting with the slip model (issue 19, item 1): the wheel's spin rate is the OCP's 7th state and
each prediction step is ``ocp.micro_steps`` RK4 steps, so the slip mode's fast pole stays inside RK4's region.

The problem: ``transporter_slip`` (dry asphalt). Built without JIT where a solve is needed.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from segway_ocp import Road, load_problem, nmpc
from segway_ocp.controllers import start_state
from segway_ocp.model import SLIP_LOAD_FACTOR, slip_pole
from segway_ocp.nmpc import SolveStatus
from segway_ocp.nmpc.ocp import dlqr, micro_steps, stage_functions

DT, NSUB = 0.02, 4


@pytest.fixture(scope="module")
def slip():
    return load_problem("transporter_slip")


def test_the_micro_steps_hold_the_slip_mode_that_one_step_per_substep_does_not(slip):
    """At rest under the bounding load the slip pole times dt / n_sub is far outside RK4's region (one RK4 step
    per prediction step amplifies the slip mode: |R(h lambda)| > 1); ``micro_steps`` brings every RK4 step inside
    it, and the shooting map linearised at the rolling equilibrium has no eigenvalue outside the unit circle on
    the stable modes: its fastest one is within 1e-3 of exp(lambda dt) (about 0), where one step per substep
    gives R(h lambda)^n_sub (to 1e-3 relative; the pole's upright mass matrix against the linearisation's), of
    magnitude > 1."""
    v = slip.vehicle
    lam = slip_pole(slip, SLIP_LOAD_FACTOR * (v.m + v.mw) * v.g)
    h = DT / NSUB
    n = micro_steps(slip, DT, NSUB)

    def R(z):
        return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24

    assert abs(R(lam * h)) > 1.0 and abs(R(lam * h / n)) <= 1.0 and n > 1
    static = slip_pole(slip, (v.m + v.mw) * v.g)  # the equilibrium's own load
    x_eq = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    eig = {}
    for m in (1, n):
        _, Fj = stage_functions(slip, DT, NSUB, n_micro=m)
        _, A, _ = Fj(x_eq, np.zeros(2), np.zeros((2, NSUB)))
        eig[m] = np.linalg.eigvals(np.array(A))
    fast_exact = math.exp(static * DT)
    assert np.min(np.abs(eig[n] - fast_exact)) <= 1e-3
    # one step per substep: R(static h)^n_sub, outside the unit circle
    assert abs(R(static * h)) ** NSUB > 1.0
    assert np.min(np.abs(eig[1] - R(static * h) ** NSUB)) <= 1e-3 * abs(R(static * h)) ** NSUB


def test_the_micro_stepped_jacobians_are_exact(slip):
    """Fj's A and B (variational equations through the called micro step) equal casadi.jacobian of F (the same
    micro steps unrolled, differentiated by CasADi) to 1e-9 at a rolling, loaded state with a slipping wheel."""
    n = micro_steps(slip, DT, NSUB)
    F, Fj = stage_functions(slip, DT, NSUB, n_micro=n)
    x, u, rd = ca.SX.sym("x", 7), ca.SX.sym("u", 2), ca.SX.sym("rd", 2, NSUB)
    J = ca.Function("J", [x, u, rd], [ca.jacobian(F(x, u, rd), x), ca.jacobian(F(x, u, rd), u)])
    v = 12 / 3.6
    x0 = np.array([0.3, -0.004, 0.05, v, 0.1, -0.2, v / slip.vehicle.r * 1.01])  # 1 % slip, compressed tyre
    u0 = np.array([20.0, 40.0])
    road = np.array([[0.0, 0.001, 0.002, 0.003], [0.05, 0.05, 0.05, 0.05]])
    xn, A, B = (np.array(a) for a in Fj(x0, u0, road))
    Aj, Bj = (np.array(a) for a in J(x0, u0, road))
    assert np.allclose(xn.ravel(), np.array(F(x0, u0, road)).ravel(), rtol=0, atol=1e-12)
    assert np.max(np.abs(A - Aj)) <= 1e-9 * max(1.0, np.max(np.abs(Aj)))
    assert np.max(np.abs(B - Bj)) <= 1e-9 * max(1.0, np.max(np.abs(Bj)))


def test_the_terminal_design_is_on_seven_states(slip):
    """The DLQR of the slip shooting map: K (2x7), P (7x7) symmetric PSD, the wheel spin rate unweighted in Q,
    and the closed loop Ad - Bd K inside the unit circle."""
    lq = dlqr(slip, 15 / 3.6)
    assert lq["K"].shape == (2, 7) and lq["P"].shape == (7, 7) and lq["Q"][6, 6] == 0.0
    assert np.min(np.linalg.eigvalsh(lq["P"])) >= -1e-9 * np.max(np.abs(lq["P"]))
    assert np.max(np.abs(np.linalg.eigvals(lq["Ad"] - lq["Bd"] @ lq["K"]))) < 1.0


@pytest.mark.slow
def test_converged_on_the_slip_model_is_ipopts_optimum_with_the_torque_bound_active(slip):
    """From a 20 deg forward tilt at 10 km/h on a class-D road the first solve has an input at its bound;
    ``converged`` (a 60-iteration cap: the Gauss-Newton rate is linear here, issue 21) reports success and its
    objective equals IPOPT's on the same OCP to 1e-6 (relative)."""
    v = 10 / 3.6
    road = Road.from_spec("D", 100.0, 0, problem=slip)
    x0 = start_state(v, math.radians(20.0))
    nm_c = nmpc.build_nmpc(slip, v, mode="converged", jit=False, horizon=20, max_iter=60)
    nm_i = nmpc.build_nmpc(slip, v, mode="ipopt", horizon=20)
    out = nm_c.first_move(x0, road=road, speed=v)
    ref = nm_i.first_move(x0, road=road, speed=v, guess=out["plan"])
    assert out["status"] == SolveStatus.SUCCESS and ref["status"] == SolveStatus.SUCCESS
    U = nm_c.inputs(out["plan"])
    lim = np.array(slip.limits.u_max)[:, None]
    assert np.any(np.abs(U) >= lim * (1 - 1e-6)), np.max(np.abs(U), axis=1)
    assert abs(out["objective"] - ref["objective"]) <= 1e-6 * abs(ref["objective"])


@pytest.mark.slow
def test_a_slip_predicting_nmpc_holds_a_rough_road_with_every_solve_converged(slip):
    """Class F at 15 km/h, 3 s: the slip-predicting RTI NMPC keeps the transporter upright and every QP
    certifies (the micro steps keep the Jacobians finite through the plan's landings)."""
    v = 15 / 3.6
    nm = nmpc.build_nmpc(slip, v, mode="rti")
    res = nmpc.run_nmpc(slip, Road.from_spec("F", 200.0, 1, problem=slip), duration=3.0, speed=v, nmpc=nm)
    assert not res.fell and nm.nx == 7
    assert np.all(res.extra["status"] == SolveStatus.SUCCESS), res.stats["statuses"]


@pytest.mark.slow
def test_the_c_export_of_a_slip_predicting_nmpc_equals_the_python_run(slip, tmp_path):
    """``make run`` of the exported slip NMPC (7-state OCP, micro steps) with its 7-state plant gives the Python
    closed loop's states and inputs to 1e-12 (class C, 10 km/h, N = 10, 0.5 s)."""
    import subprocess

    from segway_ocp.export.nmpc_c import export_nmpc

    v, dur = 10 / 3.6, 0.5
    road = Road.iso8608("C", 60.0, seed=3)
    nm = nmpc.build_nmpc(slip, v, jit=False, horizon=10)
    x0 = start_state(v, 0.05)
    out = export_nmpc(nm, tmp_path, road=road, speed=v, x0=x0, duration=dur)
    assert subprocess.run(["make", "-s", "-C", str(out)], capture_output=True).returncode == 0
    run = subprocess.run(["make", "-s", "-C", str(out), "run"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    n = int(round(dur / nm.dt))
    y = np.fromfile(out / "y.bin").reshape(n, -1).T
    res = nmpc.run_nmpc(slip, road, duration=dur, speed=v, x0=x0, nmpc=nm, deadline=None)
    assert res.success and np.all(res.extra["fallback"] == 0) and np.max(np.abs(res.u)) > 1.0
    for a, b in ((y[7:9], res.u[:, :n]), (y[:7], res.x[:, :n])):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, float(np.max(np.abs(b)))))


def test_a_bad_prediction_is_refused_in_one_line():
    """``prediction`` takes model or rolling; anything else is a one-line ValueError naming the field and value."""
    from segway_ocp.nmpc import NMPCOptions

    with pytest.raises(ValueError, match=r"^prediction = 'slip' is not allowed; expected one of model, rolling$"):
        NMPCOptions(prediction="slip")
