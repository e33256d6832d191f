"""The slip and motor figures quoted in README ("The wheel that slips, and the motor that runs out"), in one run.

    python benchmarks/slip_checks.py [--help]

Prints: the RK4 substeps and the slip pole of ``problems/transporter_slip.toml``; the power balance
dE/dt = P_in - (F_c - k delta+) delta_dot + F_t v_s along an LQR run over class E (its largest relative residual,
the flight share, the largest tyre load); the rolling limit (pitch error against the rolling vehicle as C_kappa
grows, and its rate); and the nose-dive table (LQR on a flat road with a motor of 200 N m stall torque and
32 rad/s no-load speed, against the box alone).
"""

from __future__ import annotations

import argparse
import dataclasses

import casadi as ca
import numpy as np

from segway_ocp import Road, load_problem
from segway_ocp.controllers import start_state
from segway_ocp.lqr import design_lqr
from segway_ocp.model import mechanics, params, rk4_substeps, slip_pole
from segway_ocp.problem import Motor
from segway_ocp.simulate import simulate


def power_balance(p, v: float) -> None:
    road = Road.iso8608("E", length=100.0, seed=2, problem=p)
    res = simulate(p, road, duration=4.0, speed=v, controller=design_lqr(p, v).controller(),
                   x0=start_state(v, 0.05))
    x, u, rd = ca.SX.sym("x", 7), ca.SX.sym("u", 2), ca.SX.sym("road", 2)
    m = mechanics(x, u, rd, ca.SX(ca.DM(params(p))), road_force=p.contact.road_force)
    dE = ca.jtimes(m["E"], x, m["xdot"]) + ca.jacobian(m["E"], rd[0]) * rd[1] * x[3]
    rhs = m["P_in"] - (m["F_c"] - p.vehicle.k * ca.fmax(m["delta"], 0)) * m["delta_dot"] + m["F_t"] * m["v_s"]
    scale = ca.fabs(m["P_in"]) + ca.fabs(m["F_c"] * m["delta_dot"]) + ca.fabs(m["F_t"] * m["v_s"])
    f = ca.Function("balance", [x, u, rd], [dE - rhs, scale, m["F_c"]])
    n = res.t.size
    err, sc, fc = (np.array(o).ravel() for o in f(res.x[:, :n], res.u[:, :n], res.road[:, :n]))
    W = (p.vehicle.m + p.vehicle.mw) * p.vehicle.g
    worst = np.max(np.abs(err) / np.maximum(sc, 1))
    print(f"power balance, class E, {3.6 * v:g} km/h, 4 s: max relative residual {worst:.2g}, in flight "
          f"{np.mean(~res.contact):.0%} of the time, largest tyre load {fc.max() / W:.2f} x static")


def rolling_limit() -> None:
    base = load_problem("transporter")
    v = 10 / 3.6
    road = Road.iso8608("B", length=60.0, seed=1, problem=base)
    kw = dict(duration=3.0, speed=v, controller=design_lqr(base, v).controller(), x0=start_state(v, 0.05), dt=2e-4)
    ref = simulate(base, road, **kw)
    stiff = np.array([5.0, 10.0, 20.0, 40.0])
    errs = []
    for ck in stiff:
        contact = dataclasses.replace(base.contact, traction="slip", mu=2.0, slip_stiffness=float(ck))
        p = base.replace(contact=contact)
        errs.append(np.max(np.abs(simulate(p, road, **kw).x[2] - ref.x[2])))
    rate = -np.polyfit(np.log(stiff), np.log(errs), 1)[0]
    print("rolling limit (class B, 10 km/h, 3 s, mu 2): max pitch error "
          + ", ".join(f"{e:.2e} (C_kappa {c:g})" for e, c in zip(errs, stiff)) + f"; rate {rate:.2f}")


def nose_dive() -> None:
    base = load_problem("transporter")
    p = base.replace(motor=Motor(stall_torque=200.0, no_load_speed=32.0))
    print("nose-dive (flat road, LQR, 6 s): fell with the box alone / with the motor envelope")
    for th in (5.0, 10.0, 15.0):
        row = []
        for v_kmh in (10, 15, 20, 25, 27):
            v = v_kmh / 3.6
            kw = dict(duration=6.0, speed=v, controller=design_lqr(base, v).controller(),
                      x0=start_state(v, np.radians(th)))
            row.append(f"{v_kmh} km/h {int(simulate(base, Road.flat(400.0), **kw).fell)}/"
                       f"{int(simulate(p, Road.flat(400.0), **kw).fell)}")
        print(f"  from {th:g} deg: " + ", ".join(row))


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (``slip_checks.py: error: ...``), exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def main(argv=None) -> int:
    """Print the figures of the module notes; exit status 0 (2 for a bad command line, before any check)."""
    _Parser(description=__doc__.splitlines()[0]).parse_args(argv)
    p = load_problem("transporter_slip")
    W = (p.vehicle.m + p.vehicle.mw) * p.vehicle.g
    print(f"transporter_slip: {rk4_substeps(p, 1e-3)} RK4 substeps per 1 ms; slip pole under the static load "
          f"{slip_pole(p, W, 0.0):.0f} /s at rest, {slip_pole(p, W, 15 / 3.6):.0f} /s at 15 km/h")
    power_balance(p, 15 / 3.6)
    rolling_limit()
    nose_dive()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
