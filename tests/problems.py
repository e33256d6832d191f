"""Small shared problems and helpers for the tests."""

from __future__ import annotations

import numpy as np

from segway_ocp import load_problem


def paper():
    return load_problem("paper")


def transporter():
    return load_problem("transporter")


def random_states(rng: np.random.Generator, n: int, problem, *, in_contact: bool = True) -> np.ndarray:
    """Random states (6, n): moderate tilts and rates; y within the static deflection when in contact."""
    d0 = problem.vehicle.static_deflection
    x = np.empty((6, n))
    x[0] = rng.uniform(-5, 5, n)
    x[1] = rng.uniform(-0.5, 0.5, n) * d0 if in_contact else rng.uniform(-2, 2, n) * d0
    x[2] = rng.uniform(-1.0, 1.0, n)
    x[3] = rng.uniform(-10, 10, n)
    x[4] = rng.uniform(-1, 1, n) * min(1.0, d0)
    x[5] = rng.uniform(-3, 3, n)
    return x


def spec_accelerations(problem, x, u, F_c, slope=0.0, road_force="vertical"):
    """Solve SPEC section 2's three equations (typed here, in the test only) for (xdd, ydd, thdd).

    With ``road_force = "gradient"`` the x equation gets SPEC section 2a's -F_c yr' (``slope`` = yr').
    """
    v = problem.vehicle
    m, mw, Iw, r, L, g = v.m, v.mw, v.Iw, v.r, v.L, v.g
    th, thd = x[2], x[5]
    s, c = np.sin(th), np.cos(th)
    M = np.array([[m + mw + Iw / r**2, 0.0, m * L * c],
                  [0.0, m + mw, -m * L * s],
                  [m * L * c, -m * L * s, m * L**2]])
    Qx = u[1] / r - (F_c * slope if road_force == "gradient" else 0.0)
    rhs = np.array([Qx + m * L * s * thd**2,
                    F_c + m * L * c * thd**2 - (m + mw) * g,
                    u[0] - u[1] + m * g * L * s])
    return np.linalg.solve(M, rhs), M
