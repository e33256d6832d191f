"""The real-time iteration's cheaper linearisation: implicit ODE Jacobians and the LDL^T solve (model.py)."""

import casadi as ca
import numpy as np
import pytest

from segway_ocp import ode
from segway_ocp.model import _symbols, mechanics, ode_jacobian, params, spd_solve

from .problems import paper, random_states, spec_accelerations, transporter


def _states(problem, rng, n):
    # contact and flight both: y from -2 d0 to 2 d0 (flight where the compression is negative)
    return random_states(rng, n, problem, in_contact=False)


@pytest.mark.parametrize("make", [paper, transporter])
@pytest.mark.parametrize("contact", ["smooth", "switching"])
@pytest.mark.parametrize("road_force", ["vertical", "gradient"])
def test_ode_jacobian_is_the_derivative_of_the_ode(make, contact, road_force):
    # implicit differentiation with one LDL^T against casadi.jacobian of the explicit ODE (another derivation)
    problem = make()
    f = ode(problem, contact, road_force=road_force)
    x, u, rd = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("road", 2)
    ref = ca.Function("ref", [x, u, rd], [f(x, u, rd), ca.jacobian(f(x, u, rd), x), ca.jacobian(f(x, u, rd), u)])
    fj = ode_jacobian(problem, contact, road_force=road_force)
    assert fj.name_out() == ["xdot", "A", "B"]
    rng = np.random.default_rng(7)
    X = _states(problem, rng, 12)
    for i in range(X.shape[1]):
        args = (X[:, i], 30 * rng.standard_normal(2), np.array([0.02, 0.3]) * rng.standard_normal(2))
        for mine, theirs in zip(fj(*args), ref(*args)):
            mine, theirs = np.asarray(mine), np.asarray(theirs)
            assert np.abs(mine - theirs).max() <= 1e-9 * max(1.0, np.abs(theirs).max())


def test_spd_solve_solves_a_random_spd_system():
    rng = np.random.default_rng(2)
    C = rng.standard_normal((4, 4))
    Mv = C @ C.T + 4 * np.eye(4)
    Bv = rng.standard_normal((4, 3))
    M, B = ca.SX.sym("M", 4, 4), ca.SX.sym("B", 4, 3)
    X = np.asarray(ca.Function("s", [M, B], [spd_solve(M, B)])(Mv, Bv))
    assert np.abs(Mv @ X - Bv).max() <= 1e-12 * np.abs(Bv).max()


@pytest.mark.parametrize("make", [paper, transporter])
def test_mechanics_accelerations_equal_a_dense_solve(make):
    # the LDL^T accelerations against numpy's LU solve of SPEC section 2's equations (typed in the test only)
    problem = make()
    x, u, rd, p = _symbols()
    mech = mechanics(x, u, rd, p, contact="linear", road_force="vertical")
    fn = ca.Function("m", [x, u, rd, p], [mech["qdd"], mech["F_c"]])
    rng = np.random.default_rng(5)
    X = random_states(rng, 8, problem)
    for i in range(X.shape[1]):
        uv = 20 * rng.standard_normal(2)
        qdd, F_c = (np.asarray(v).ravel() for v in fn(X[:, i], uv, np.zeros(2), params(problem)))
        want, _ = spec_accelerations(problem, X[:, i], uv, float(F_c[0]))
        assert np.abs(qdd - want).max() <= 1e-12 * max(1.0, np.abs(want).max())


def test_ode_jacobian_at_upright_does_not_depend_on_the_tyre_force_law():
    # module notes of model.py: on a flat road at upright both laws give the same Jacobians
    problem = paper()
    xs = np.array([0.0, 0.0, 0.0, 4.0, 0.0, 0.0])
    a = [np.asarray(m) for m in ode_jacobian(problem, "smooth", road_force="vertical")(xs, np.zeros(2), np.zeros(2))]
    b = [np.asarray(m) for m in ode_jacobian(problem, "smooth", road_force="gradient")(xs, np.zeros(2), np.zeros(2))]
    for ma, mb in zip(a, b):
        assert np.abs(ma - mb).max() <= 1e-12 * max(1.0, np.abs(ma).max())
