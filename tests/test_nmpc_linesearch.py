"""The line-searched SQP of mode ``converged`` (issue 21, item 1): the merit's slope, a shortened step, and
optimality over a rough-road closed loop.

What each test catches: a wrong directional derivative of the l1 merit (the Armijo test would accept or refuse
the wrong steps); a line search that never shortens a step (a ``Function.conditional`` wired the wrong way round
took every full step before); a converged sample that is not IPOPT's optimum."""

import math

import casadi as ca
import numpy as np
import pytest

from segway_ocp import Road, load_problem
from segway_ocp.controllers import start_state
from segway_ocp.nmpc import build_nmpc, run_nmpc
from segway_ocp.nmpc.ipopt import IpoptSolve
from segway_ocp.nmpc.ocp import NU, NX, OCP
from segway_ocp.nmpc.riccati_qp import QPDims, qp_solver
from segway_ocp.nmpc.sqp import ARMIJO, _sqp_step, merit_function
from segway_ocp.nmpc.status import SolveStatus


def _pieces(problem, v, **options):
    nm = build_nmpc(problem, v, mode="converged", **options)
    ocp = OCP(problem, nm.options, {"K": nm.K, "P": nm.P})
    o = nm.options
    qp = qp_solver(QPDims(NX + NU, NU, ocp.N, ocp.qp_patterns(), nc=ocp.nc), max_iter=o.qp_iter, tol=o.qp_tol,
                   as_iter=o.qp_as_iter)
    return nm, ocp, _sqp_step(ocp, qp, line_search=True), merit_function(ocp)


def test_the_merit_slope_is_the_directional_derivative_of_the_merit():
    """D = g'dw - rho ||c||_1 is the one-sided derivative of phi along the QP's step at alpha = 0 (the step
    satisfies the linearised gaps, so ||c||_1 falls at rate ||c||_1): finite differences to 1e-4."""
    p = load_problem("transporter")
    v = 12 / 3.6
    nm, ocp, step, merit = _pieces(p, v, jit=False, horizon=20)
    road = Road.iso8608("G", 60.0, seed=0, problem=p)
    x0 = start_state(v, math.radians(10.0))
    ref, pv, up = np.array([0.0, v]), nm.preview(road, x0[0], v), np.zeros(2)
    w = np.asarray(nm.initial(x0, ref, pv)).ravel()
    w[NX:NX * (ocp.N + 1)] += 1e-3 * np.cos(np.arange(NX * ocp.N))  # gaps at every node
    out = dict(zip(step.name_out(), step(x0, ref, pv, w, up, 0.0)))
    rho, a, D = float(out["rho_next"]), float(out["alpha"]), float(out["merit_slope"])
    dw = (np.asarray(out["plan_out"]).ravel() - w) / a
    phi = lambda z: float(merit(x0, ref, pv, z, up, rho)[0])  # noqa: E731
    assert D < 0  # a descent direction of the merit
    for eps in (1e-6, 1e-7):
        assert (phi(w + eps * dw) - phi(w)) / eps == pytest.approx(D, rel=1e-4)


@pytest.mark.slow
def test_a_step_that_raises_the_merit_is_shortened():
    """Class G at 12 km/h from 3 deg: at sample 123 the full Gauss-Newton step from the previous sample's plan
    (unshifted: a poor start) raises the merit; the step taken is shorter and lowers it (Armijo)."""
    p = load_problem("transporter")
    v = 12 / 3.6
    nm, ocp, step, merit = _pieces(p, v)
    road = Road.iso8608("G", 10 + 6 * v, seed=0, problem=p)
    res = run_nmpc(p, road, duration=2.48, speed=v, x0=start_state(v, math.radians(3.0)), nmpc=nm)
    k = 123
    x0, ref = res.x[:6, k], np.array([v * k * nm.options.dt, v])
    pv, up, w = nm.preview(road, x0[0], v), res.u[:, k - 1], np.asarray(res.extra["plan"][k - 1]).ravel()
    out = dict(zip(step.name_out(), step(x0, ref, pv, w, up, 0.0)))
    rho, a, D = float(out["rho_next"]), float(out["alpha"]), float(out["merit_slope"])
    dw = (np.asarray(out["plan_out"]).ravel() - w) / a
    phi = lambda z: float(merit(x0, ref, pv, z, up, rho)[0])  # noqa: E731
    assert phi(w + dw) > phi(w)  # the full step raises the merit
    assert a < 1 and phi(w + a * dw) <= phi(w) + ARMIJO * a * D < phi(w)


@pytest.mark.slow
def test_every_converged_sample_of_a_rough_road_run_is_ipopts_optimum():
    """Class G at 12 km/h, seed 1, 4 s: IPOPT started at each converged sample's plan (the same OCP instance)
    finds no objective lower by more than 1e-6 (relative); the tau bound is active on some samples."""
    p = load_problem("transporter")
    v = 12 / 3.6
    nm, ocp, _, _ = _pieces(p, v)
    road = Road.iso8608("G", 10 + 6 * v, seed=1, problem=p)
    res = run_nmpc(p, road, duration=4.0, speed=v, x0=start_state(v, 0.0), nmpc=nm)
    syms = ocp.symbols()
    f = ca.Function("f", list(syms), [ocp.objective_and_gaps(*syms[1:])[0]])
    ip = IpoptSolve(ocp)
    st = np.asarray(res.extra["status"]).astype(int)
    gaps = []
    for k in np.flatnonzero(st == SolveStatus.SUCCESS):
        x0, ref = res.x[:6, k], np.array([v * k * nm.options.dt, v])
        pv, up = nm.preview(road, x0[0], v), (res.u[:, k - 1] if k else np.zeros(2))
        plan = np.asarray(res.extra["plan"][k]).ravel()
        r = ip(x0, ref, pv, plan, up)
        assert r["status"] == SolveStatus.SUCCESS, r["return_status"]
        gaps.append((float(f(x0, ref, pv, plan, up)) - r["objective"]) / max(1.0, abs(r["objective"])))
    assert len(gaps) >= 0.8 * st.size and max(gaps) <= 1e-6
    assert np.any(np.abs(res.u[0]) >= p.limits.tau_max * (1 - 1e-9))
