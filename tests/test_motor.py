"""The wheel motor's envelope (SPEC section 2b): the plant holds tau_w inside the torque-speed line and the current
limit at the sample's state; the LQR meets it where the balancing torque runs out."""

import dataclasses

import numpy as np
import pytest

from segway_ocp import Road
from segway_ocp.controllers import start_state
from segway_ocp.lqr import design_lqr
from segway_ocp.problem import Motor, ProblemError, load_problem
from segway_ocp.sample import input_rule
from segway_ocp.simulate import simulate

from .problems import transporter


def motored(problem=None, stall=150.0, no_load=30.0):
    p = problem or transporter()
    return p.replace(motor=Motor(stall_torque=stall, no_load_speed=no_load))


def _envelope(tau_w, wm, ts, w0, box):
    """The closed form: the half-planes tau_w + ts/w0 wm <= ts, -tau_w - ts/w0 wm <= ts, then |tau_w| <= ts, box."""
    k = ts / w0
    lo, hi = max(-ts - k * wm, -min(ts, box)), min(ts - k * wm, min(ts, box))
    lo, hi = min(lo, min(ts, box)), max(hi, -min(ts, box))
    return min(max(tau_w, lo), hi)


@pytest.mark.parametrize("slip", [False, True])
def test_input_rule_holds_tau_w_in_the_motor_envelope(slip):
    p = motored()
    if slip:
        p = p.replace(contact=dataclasses.replace(p.contact, traction="slip"))
    rule = input_rule(p)
    rng = np.random.default_rng(3)
    r, box = p.vehicle.r, p.limits.tau_w_max
    hits = 0
    for _ in range(300):
        x = np.zeros(7 if slip else 6)
        x[3], x[5] = rng.uniform(-12, 12), rng.uniform(-3, 3)
        if slip:
            x[6] = x[3] / r + rng.uniform(-5, 5)
        wm = (x[6] if slip else x[3] / r) - x[5]
        tw = rng.uniform(-1.5, 1.5) * box
        u, _, _, sat = (np.ravel(a) for a in rule([10.0, tw], [0.0, 0.0], [0.0, 0.0], 0, x))
        want = _envelope(np.clip(tw, -box, box), wm, 150.0, 30.0, box)
        assert u[1] == pytest.approx(want, abs=1e-12)
        assert u[0] == 10.0
        assert sat[1] == (abs(u[1] - np.clip(tw, -box, box)) > 0 or abs(u[1]) >= min(150.0, box))
        # the envelope itself
        assert u[1] + 150.0 / 30.0 * wm <= 150.0 + 1e-9 or abs(wm) > 60.0
        hits += u[1] != np.clip(tw, -box, box)
    assert hits > 50  # the envelope was active on many samples


def test_motor_table_is_checked(tmp_path):
    text = load_problem("transporter").source
    path = tmp_path / "m.toml"
    path.write_text(text + "\n[motor]\nstall_torque = 180.0\nno_load_speed = 35.0\n")
    assert load_problem(path).motor == Motor(stall_torque=180.0, no_load_speed=35.0)
    path.write_text(text + "\n[motor]\nstall_torque = -1.0\nno_load_speed = 35.0\n")
    with pytest.raises(ProblemError, match="motor.stall_torque"):
        load_problem(path)
    path.write_text(text + "\n[motor]\nstall_torque = 180.0\nno_load_speed = nan\n")
    with pytest.raises(ProblemError, match="motor.no_load_speed"):
        load_problem(path)
    path.write_text(text + "\n[motor]\nstall_torque = 180.0\n")
    with pytest.raises(ProblemError, match="motor.no_load_speed"):
        load_problem(path)


def test_the_balancing_torque_runs_out_near_the_motor_speed():
    """The classic nose-dive: on a flat road from a 15 deg tilt the LQR recovers at 20 km/h with the motor's
    envelope, but at 25 km/h (the motor at 0.87 of its no-load speed: 13 % of the stall torque left to drive) it
    falls, where the box alone holds it; tau_w never crosses the torque-speed line."""
    base = transporter()
    p = motored(base, stall=200.0, no_load=32.0)  # no-load speed at the wheel: 32 rad/s = 27.6 km/h
    out = {}
    for v_kmh in (20.0, 25.0):
        v = v_kmh / 3.6
        kw = dict(duration=6.0, speed=v, controller=design_lqr(base, v).controller(),
                  x0=start_state(v, np.radians(15.0)))
        out[v_kmh] = simulate(base, Road.flat(400.0), **kw), simulate(p, Road.flat(400.0), **kw)
    assert not any(r.fell for r in out[20.0]) and not out[25.0][0].fell and out[25.0][1].fell
    for _, env in out.values():
        n = env.u.shape[1]
        wm = env.x[3, :n] / base.vehicle.r - env.x[5, :n]
        assert np.all(env.u[1] + 200.0 / 32.0 * wm <= 200.0 + 1e-9)
        on_line = np.abs(env.u[1] + 200.0 / 32.0 * wm - 200.0) < 1e-9
        assert np.mean(on_line) > 0.02 and np.all(env.saturated[1][on_line])
