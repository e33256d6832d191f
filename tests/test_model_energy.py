"""Energy identities of the two tyre-force laws by integration (SPEC section 2a).

With c = 0 and u = 0 the ``gradient`` law conserves T + U + 1/2 k max(delta, 0)^2 over a static road, flights
included; under ``vertical`` the road does the work W = int F_c yr' xd dt, and E - E0 - W is conserved. A
plain RK4 (written here, in the test) integrates the state and W together; the road is read through
``Road.casadi_function`` (the Hermite spline whose slope is the exact derivative of its height).
"""

import casadi as ca
import numpy as np
import pytest

from segway_ocp import Road, energy, ode
from segway_ocp.model import contact_force

from .problems import paper, transporter


def _rk4_run(problem, road, x0, dt, duration, road_force):
    """States (7, n + 1): x (6) and the road's work W [J], by RK4 with step dt [s]."""
    f = ode(problem, road_force=road_force)
    rf = road.casadi_function()
    Fc = contact_force(problem)
    z = ca.SX.sym("z", 7)

    def rhs(z):
        x = z[:6]
        rd = rf(x[0])
        return ca.vertcat(f(x, ca.DM.zeros(2), rd), Fc(x, rd) * rd[1] * x[3])

    k1 = rhs(z)
    k2 = rhs(z + dt / 2 * k1)
    k3 = rhs(z + dt / 2 * k2)
    k4 = rhs(z + dt * k3)
    step = ca.Function("step", [z], [z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    z0 = np.r_[x0, 0.0]
    Z = step.mapaccum(int(round(duration / dt)))(z0).full()
    return np.column_stack([z0, Z])


def _energy(problem, road, Z):
    rd = np.vstack([road.height(Z[0]), road.slope(Z[0])])
    return energy(problem).map(Z.shape[1])(Z[:6], rd).full().ravel()


def _delta(problem, road, Z):
    return road.height(Z[0]) - Z[1] + problem.vehicle.static_deflection


def _smooth_cases():
    tp = transporter().with_vehicle(c=0.0)
    pp = paper().with_vehicle(c=0.0)
    # the transporter's body hangs (theta near pi): upright it falls and its swing lifts the stiff tyre off
    # the road; hanging, it swings while the tyre stays in contact over the whole run
    return [("transporter-sine", tp, Road.sine(0.01, 4.0, 100.0), [0, 0, np.pi - 0.2, 5.0, 0, 0]),
            ("paper-iso-H", pp, Road.iso8608("H", 200.0, seed=1, problem=pp), [0, 0, 0.05, 5.0, 0, 0])]


@pytest.mark.parametrize("case", _smooth_cases(), ids=lambda c: c[0])
def test_gradient_law_conserves_energy_on_a_smooth_road(case):
    """Done-criterion of issue 10: relative drift <= 1e-8 at dt = 0.1 ms over 5 s (measured 5.6e-14 and 2.1e-11)."""
    _, p, road, x0 = case
    Z = _rk4_run(p, road, np.array(x0, float), 1e-4, 5.0, "gradient")
    assert np.min(_delta(p, road, Z)) > 0  # in contact throughout: a smooth right-hand side
    assert np.ptp(Z[0]) > 20 and np.ptp(Z[2]) > 0.3  # it drives over the road and the body swings
    E = _energy(p, road, Z)
    assert np.max(np.abs(E - E[0])) / abs(E[0]) <= 1e-8


def test_gradient_energy_drift_has_rk4_order_on_a_smooth_road():
    """Drift ratio >= 10 per halving of dt (order 4 gives 16; measured 3.0e-8, 9.1e-10, 2.8e-11: 32 and 33).

    On an ISO road the ratio is lower (paper, class H: 6.3, 4.0, 3.3, 4.1 from 3.2 ms to 0.2 ms): the spline
    is C1, its second derivative jumps at every grid node the wheel crosses."""
    _, p, road, x0 = _smooth_cases()[0]
    drifts = []
    for dt in (3.2e-3, 1.6e-3, 8e-4):
        Z = _rk4_run(p, road, np.array(x0, float), dt, 5.0, "gradient")
        E = _energy(p, road, Z)
        drifts.append(np.max(np.abs(E - E[0])) / abs(E[0]))
    assert drifts[0] / drifts[1] >= 10 and drifts[1] / drifts[2] >= 10, drifts


def _bump_case():
    tp = transporter().with_vehicle(c=0.0)
    return tp, Road.obstacle("bump:0.1:1", problem=tp, length=60.0), np.array([0, 0, 0, 8.0, 0, 0])


def test_gradient_law_conserves_energy_over_a_bump_with_flight():
    """Over a bump at 8 m/s the wheel flies; the drift converges (order ~2: the force has a kink at touchdown).

    Measured: 3.8e-6, 5.4e-7, 3.0e-7, 6.2e-8 at dt = 0.4, 0.2, 0.1, 0.05 ms; flight 34 % of the time.
    """
    p, road, x0 = _bump_case()
    drifts = []
    for dt in (4e-4, 1e-4):
        Z = _rk4_run(p, road, x0, dt, 2.0, "gradient")
        E = _energy(p, road, Z)
        drifts.append(np.max(np.abs(E - E[0])) / abs(E[0]))
    assert np.mean(_delta(p, road, Z) <= 0) > 0.1  # flight
    assert drifts[1] <= 1e-6 and drifts[0] / drifts[1] >= 4, drifts


def test_vertical_law_gains_the_roads_work():
    """Vertical law, same bump: E is not conserved, but E - E0 equals the road's work int F_c yr' xd dt."""
    p, road, x0 = _bump_case()
    Z = _rk4_run(p, road, x0, 1e-4, 2.0, "vertical")
    E = _energy(p, road, Z)
    gain = np.max(np.abs(E - E[0])) / abs(E[0])
    residual = np.max(np.abs(E - E[0] - Z[6])) / abs(E[0])
    assert gain > 1e-2  # measured 0.154
    assert residual <= 1e-4 * gain  # measured 2.0e-7 (1.3e-5, 2.6e-6, 2.0e-7, 2.4e-9 from 0.4 to 0.05 ms)
