"""The NMPC with the motor's envelope (SPEC section 2b, issue 19): the torque-speed line and the current limit are
general rows of its QP and constraints of IPOPT's NLP, state-dependent along the horizon.

The case: the transporter at 25 km/h (the motor at 0.9 of its no-load speed: 10 % of the stall torque left to
drive), tilted 10 deg forward, so the NMPC asks for more forward torque than the torque-speed line allows at
the first nodes. Built without JIT (CasADi's virtual machine), horizon 20.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from segway_ocp import Road, nmpc
from segway_ocp.controllers import start_state
from segway_ocp.nmpc import SolveStatus
from segway_ocp.problem import Motor

from .problems import transporter

STALL, NO_LOAD, H = 200.0, 32.0, 20  # [N m], [rad/s] (27.6 km/h at the wheel), nodes
V, TILT = 25 / 3.6, math.radians(10.0)


@pytest.fixture(scope="module")
def motored():
    return transporter().replace(motor=Motor(stall_torque=STALL, no_load_speed=NO_LOAD))


def _rows(problem, nm, plan):
    """tau_w + k w_m - tau_s and -tau_w - k w_m - tau_s (2, N) of a plan (<= 0 inside the envelope)."""
    X, U = nm.states(plan), nm.inputs(plan)
    line = U[1] + STALL / NO_LOAD * (X[3, :nm.horizon] / problem.vehicle.r - X[5, :nm.horizon])
    return np.vstack([line - STALL, -line - STALL])


@pytest.fixture(scope="module")
def ipopt_ref(motored):
    nm = nmpc.build_nmpc(motored, V, mode="ipopt", jit=False, horizon=H)
    return nm, nm.first_move(start_state(V, TILT), speed=V)


@pytest.mark.parametrize("mode", ["converged", "rti"])
def test_the_state_dependent_row_is_active_and_the_sqp_reaches_ipopt(motored, ipopt_ref, mode):
    """The first solve (``rti``: its first sample's converged SQP): the torque-speed line active at nodes >= 1,
    the SQP converged with its QP's KKT residual (rows included) below tolerance, every row held to 1e-8, and
    the objective IPOPT's on the same OCP (same rows) to 1e-6."""
    nm = nmpc.build_nmpc(motored, V, mode=mode, jit=False, horizon=H)
    r = nm.first_move(start_state(V, TILT), speed=V, converged=True)
    _, ref = ipopt_ref
    assert ref["status"] == SolveStatus.SUCCESS, ref["return_status"]
    assert r["status"] == SolveStatus.SUCCESS
    assert r["kkt"] <= nm.options.qp_tol * max(1.0, abs(ref["objective"]))
    g = _rows(motored, nm, r["plan"])
    assert g.max() <= 1e-8
    active = np.flatnonzero(np.abs(g[0]) <= 1e-6)
    assert np.any(active >= 1), active  # state-dependent: not only the bound at today's speed
    assert abs(r["objective"] - ref["objective"]) <= 1e-6 * abs(ref["objective"])
    # IPOPT's plan sits on the same line at the same nodes
    g_ref = _rows(motored, nm, ref["plan"])
    assert np.array_equal(np.abs(g_ref[0, active]) <= 1e-6, np.ones(active.size, bool))


def test_without_the_rows_the_plan_leaves_the_envelope(motored):
    """The premise: the same solve without the motor (the box alone) crosses the torque-speed line."""
    nm = nmpc.build_nmpc(transporter(), V, mode="converged", jit=False, horizon=H)
    r = nm.first_move(start_state(V, TILT), speed=V)
    assert r["status"] == SolveStatus.SUCCESS
    assert _rows(motored, nm, r["plan"])[0].max() > 1.0  # [N m]


def test_the_box_is_the_stall_torque_where_it_is_below_the_wheel_limit(motored):
    low = motored.replace(motor=Motor(stall_torque=150.0, no_load_speed=NO_LOAD))
    assert nmpc.build_nmpc(low, V, mode="converged", jit=False, horizon=4).limits[1] == 150.0
    assert nmpc.build_nmpc(motored, V, mode="converged", jit=False, horizon=4).limits[1] == 200.0


def test_closed_loop_where_the_envelope_binds(motored):
    """1 s of RTI at 25 km/h from the 10 deg tilt. The plant is the transporter without the motor table (the
    same dynamics; its input rule clips to the box alone), so the tau_w applied is the NMPC's own u0, never
    moved onto the envelope by the plant: every sample's solve converges and its tau_w holds the rows at the
    sample's state, on the torque-speed line on several samples (the envelope binds)."""
    nm = nmpc.build_nmpc(motored, V, mode="rti", jit=False, horizon=H)
    res = nmpc.run_nmpc(transporter(), Road.flat(100.0), duration=1.0, speed=V, nmpc=nm, deadline=None,
                        x0=start_state(V, TILT))
    assert not res.fell
    ok = res.extra["status"] == SolveStatus.SUCCESS
    assert ok.all(), res.stats["statuses"]
    n = res.u.shape[1]
    wm = res.x[3, :n] / motored.vehicle.r - res.x[5, :n]
    line = res.u[1] + STALL / NO_LOAD * wm
    assert np.all(np.abs(line) <= STALL + 1e-8)
    assert np.sum(np.abs(line - STALL) <= 1e-6) >= 5


@pytest.mark.parametrize("prediction", ["model", "rolling"])
def test_on_a_slip_plant_the_rows_use_the_predicted_motor_speed(motored, prediction):
    """A slip plant (7 states). Predicting with its own model the NMPC's rows use omega - thetadot (the 7th state),
    predicting with the rolling wheel (``prediction="rolling"``, 6 states) xdot / r - thetadot; the plan keeps
    inside the envelope and every solve of a short run converges."""
    import dataclasses

    from segway_ocp.nmpc.build import prediction_problem

    slip = motored.replace(contact=dataclasses.replace(motored.contact, traction="slip"))
    model = prediction_problem(slip, prediction)
    assert model.motor == slip.motor and model.contact.slip == (prediction == "model")
    nm = nmpc.build_nmpc(slip, V, mode="rti", jit=False, horizon=H, prediction=prediction)
    assert nm.nx == (7 if prediction == "model" else 6)
    res = nmpc.run_nmpc(slip, Road.flat(100.0), duration=0.6, speed=V, nmpc=nm, deadline=None)
    assert not res.fell and res.x.shape[0] == 7
    assert np.all(res.extra["status"] == SolveStatus.SUCCESS), res.stats["statuses"]
    X, U = nm.states(res.extra["plan"][-1]), nm.inputs(res.extra["plan"][-1])
    w_m = X[6, :H] - X[5, :H] if nm.nx == 7 else X[3, :H] / slip.vehicle.r - X[5, :H]
    line = U[1] + STALL / NO_LOAD * w_m
    assert np.max(np.abs(line)) <= STALL * (1 + 1e-6)
