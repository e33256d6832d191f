"""The vertical ride response of the nonlinear model against the linear random-vibration model.

With the tyre in contact and the body near upright, the vertical equation of motion reduces to the quarter-car
without suspension, (m + mw) y'' = k (yr - y) + c (yr' - y') with yr'(t) = slope(x) x'. Integrated by scipy
(``lsim``) on the road the simulation actually rolled over, its acceleration must equal the simulated body
acceleration: the ride values (a_v of about 1.4 m/s^2 on class A at 10 km/h for the transporter) are the
response of an undamped-suspension vehicle at its tyre mode (sqrt(k / (m + mw)) / 2 pi = 6.0 Hz, 5 % damping),
not a numerical artefact.
"""

import numpy as np
import pytest
import scipy.signal as sg

from segway_ocp import Road, load_problem
from segway_ocp.lqr import lqr_controller
from segway_ocp.model import body_acceleration
from segway_ocp.simulate import simulate


@pytest.mark.parametrize("road_class, kmh", [("A", 10.0), ("A", 20.0)])
def test_vertical_acceleration_matches_linear_quarter_car(road_class, kmh):
    pb = load_problem("transporter")
    v, sp, T = pb.vehicle, kmh / 3.6, 20.0
    road = Road.iso8608(road_class, length=sp * T + 20.0, seed=3, problem=pb)
    res = simulate(pb, road, duration=T, speed=sp, controller=lqr_controller(pb, sp),
                   x0=np.array([0.0, 0.0, 0.0, sp, 0.0, 0.0]))
    assert not res.fell and np.all(res.F_c > 0)  # in contact throughout: the linear model applies
    X, U, R = res.x, res.u, res.road
    a_body = np.asarray(body_acceleration(pb).map(X.shape[1])(X, U, R))[1]
    M = v.m + v.mw
    quarter_car = sg.StateSpace([[0.0, 1.0], [-v.k / M, -v.c / M]], [[0.0, 0.0], [v.k / M, v.c / M]],
                                [[-v.k / M, -v.c / M]], [[v.k / M, v.c / M]])
    _, a_lin, _ = sg.lsim(quarter_car, np.vstack([R[0], R[1] * X[3]]).T, res.t)
    keep = res.t > 5.0  # after the lead-in
    rms_sim, rms_lin = (np.sqrt(np.mean(a[keep] ** 2)) for a in (a_body, a_lin))
    assert rms_sim > 0.5  # a ride worth measuring, not a flat road
    assert rms_sim == pytest.approx(rms_lin, rel=2e-3)
    assert np.max(np.abs(a_body[keep] - a_lin[keep])) < 0.02 * np.max(np.abs(a_lin[keep]))
