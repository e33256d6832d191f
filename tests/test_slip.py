"""Tyre slip and friction (SPEC section 2b): an independent derivation, the power balance, flight, the rolling
limit, RK4's stability on the slip mode, and the closed loop on a slip plant."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from segway_ocp import Road
from segway_ocp.controllers import start_state
from segway_ocp.linear import linearize
from segway_ocp.lqr import design_lqr
from segway_ocp.model import (RK4_REAL_LIMIT, SLIP_LOAD_FACTOR, contact_force, mechanics, n_state, ode, params,
                              rk4_substeps, slip_pole)
from segway_ocp.problem import ProblemError, load_problem
from segway_ocp.simulate import simulate

from .problems import random_states, transporter


def slip(problem=None, **contact):
    """``problem`` (default transporter) with ``traction = "slip"`` and ``contact`` changes."""
    p = problem or transporter()
    return p.replace(contact=dataclasses.replace(p.contact, traction="slip", **contact))


def _sympy_ode(problem):
    """SPEC section 2b's equations derived here with sympy (Euler-Lagrange in q = (x, y, theta, phi)), as a
    numeric function (x[7], u[2], road[2], F_c) -> xdot[7]: nothing of the package's derivation is used."""
    sp = pytest.importorskip("sympy")
    v, c = problem.vehicle, problem.contact
    t = sp.Symbol("t")
    qs = [sp.Function(n)(t) for n in ("x", "y", "th", "ph")]
    X, Y, th, ph = qs
    m, mw, Iw, r, L, g = (sp.Float(getattr(v, n)) for n in ("m", "mw", "Iw", "r", "L", "g"))
    T = (m / 2 * ((X.diff(t) + L * th.diff(t) * sp.cos(th)) ** 2 + (Y.diff(t) - L * th.diff(t) * sp.sin(th)) ** 2)
         + mw / 2 * (X.diff(t) ** 2 + Y.diff(t) ** 2) + Iw / 2 * ph.diff(t) ** 2)
    U = m * g * (Y + L * sp.cos(th)) + mw * g * Y
    Lag = T - U
    tau, tauw, Fc, slope = sp.symbols("tau tauw Fc slope")
    n = sp.sqrt(1 + slope**2)
    vs = (X.diff(t) + slope * Y.diff(t)) / n - r * ph.diff(t)
    Ft = -c.mu * Fc * sp.tanh(c.slip_stiffness * vs / (c.mu * sp.Max(sp.Abs(X.diff(t)), c.v_low)))
    Q = [-Fc * slope + Ft / n, Fc + Ft * slope / n, tau - tauw, tauw - r * Ft]  # gradient law + friction
    eqs = [sp.diff(Lag.diff(q.diff(t)), t) - Lag.diff(q) - Qi for q, Qi in zip(qs, Q)]
    acc = [q.diff(t, 2) for q in qs]
    Mm, rhs = sp.linear_eq_to_matrix([sp.expand(e) for e in eqs], acc)
    pos = sp.symbols("x y th ph")
    vel = sp.symbols("xd yd thd w")
    subs = {q.diff(t): s for q, s in zip(qs, vel)}
    subs.update({q: s for q, s in zip(qs, pos)})
    Mn = sp.lambdify([*pos, *vel], Mm.subs(subs), "numpy")
    rn = sp.lambdify([*pos, *vel, tau, tauw, Fc, slope], rhs.subs(subs), "numpy")

    def f(x, u, road, F):
        a = np.linalg.solve(np.array(Mn(*x[:3], 0.0, *x[3:]), float),
                            np.array(rn(*x[:3], 0.0, *x[3:], u[0], u[1], F, road[1]), float).ravel())
        return np.r_[x[3:6], a]

    return f


def test_slip_equations_equal_an_independent_sympy_derivation():
    p = slip()
    f, Fc = ode(p), contact_force(p)
    ref = _sympy_ode(p)
    rng = np.random.default_rng(4)
    X = random_states(rng, 100, p)
    for i in range(X.shape[1]):
        x = np.r_[X[:, i], X[3, i] / p.vehicle.r + rng.uniform(-3, 3)]  # some slip either way
        u, road = rng.uniform(-50, 50, 2), np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.5, 0.5)])
        want = ref(x, u, road, float(Fc(x, road)))
        got = np.asarray(f(x, u, road)).ravel()
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * np.max(np.abs(want)))


def test_problem_file_keys_of_the_slip_law(tmp_path):
    text = load_problem("transporter").source
    assert 'road_force = "gradient"' in text
    path = tmp_path / "t.toml"
    path.write_text(text.replace('road_force = "gradient"', 'road_force = "gradient"\ntraction = "slip"\nmu = 0.5'))
    p = load_problem(path)
    assert p.contact.slip and p.contact.mu == 0.5 and n_state(p) == 7 and params(p).size == 11
    for bad, key in (('traction = "grip"', "contact.traction"), ('traction = "slip"\nmu = 0', "contact.mu"),
                     ('traction = "slip"\nv_low = -1', "contact.v_low"),
                     ('traction = "slip"\nslip_stiffness = 1e6', "contact.slip_stiffness")):
        path.write_text(text.replace('road_force = "gradient"', f'road_force = "gradient"\n{bad}'))
        with pytest.raises(ProblemError, match=key):
            load_problem(path)
    path.write_text(text.replace('road_force = "gradient"', 'road_force = "gradient"\nmu = 0.5'))
    with pytest.raises(ProblemError, match="rolling"):  # a friction number the rolling law would ignore
        load_problem(path)


def _lqr_run(p, road, v, duration, **kw):
    return simulate(p, road, duration=duration, speed=v, controller=design_lqr(p, v).controller(),
                    x0=start_state(v, theta0=0.05), **kw)


def test_power_balance_along_a_run_with_flight():
    """dE/dt = P_in - (F_c - k delta+) delta_dot + F_t v_s at every state of a run over a rough road (in contact
    F_c - k delta = c delta_dot: the damper's c delta_dot^2), with F_t v_s <= 0 (friction only dissipates)."""
    p = slip()
    v = 15 / 3.6
    road = Road.iso8608("E", length=100.0, seed=2, problem=p)
    res = _lqr_run(p, road, v, 4.0)
    assert np.mean(~res.contact) > 0.05  # flight phases included
    x, u, rd = ca.SX.sym("x", 7), ca.SX.sym("u", 2), ca.SX.sym("road", 2)
    mech = mechanics(x, u, rd, ca.SX(ca.DM(params(p))), road_force="gradient")
    k = p.vehicle.k
    # the road is static: d(yr)/dt = yr' xdot
    dE = ca.jtimes(mech["E"], x, mech["xdot"]) + ca.jacobian(mech["E"], rd[0]) * rd[1] * x[3]
    rhs = mech["P_in"] - (mech["F_c"] - k * ca.fmax(mech["delta"], 0)) * mech["delta_dot"] + mech["F_t"] * mech["v_s"]
    scale = ca.fabs(mech["P_in"]) + ca.fabs(mech["F_c"] * mech["delta_dot"]) + ca.fabs(mech["F_t"] * mech["v_s"])
    fn = ca.Function("balance", [x, u, rd], [dE - rhs, scale, mech["F_t"] * mech["v_s"]])
    n = res.t.size
    err, sc, diss = (np.array(o).ravel() for o in fn(res.x[:, :n], res.u[:, :n], res.road[:, :n]))
    assert np.max(np.abs(err) / np.maximum(sc, 1.0)) < 1e-9
    assert np.max(diss) <= 0.0 and np.min(diss) < -1.0  # it dissipates, and does so somewhere


def test_flight_conserves_horizontal_momentum_whatever_the_torques():
    """In flight no horizontal force acts on body + wheel: d/dt [(m + mw) xdot + m L thetadot cos theta] = 0 to
    rounding under any torques (slip); the rolling wheel drives itself through the air: the rate is tau_w / r."""
    rng = np.random.default_rng(7)
    for p in (slip(), transporter()):
        veh, nx = p.vehicle, n_state(p)
        f = ode(p)
        for _ in range(200):
            x = np.r_[random_states(rng, 1, p, in_contact=False)[:, 0], rng.uniform(-50, 50)][:nx]
            x[1] = abs(x[1]) + 2 * veh.static_deflection  # above the road: no tyre force
            u, road = rng.uniform(-80, 80, 2), np.array([0.0, rng.uniform(-0.5, 0.5)])
            a = np.asarray(f(x, u, road)).ravel()
            dpx = (veh.m + veh.mw) * a[3] + veh.m * veh.L * (a[5] * np.cos(x[2]) - x[5] ** 2 * np.sin(x[2]))
            scale = (veh.m + veh.mw) * abs(a[3]) + veh.m * veh.L * (abs(a[5]) + x[5] ** 2)
            want = 0.0
            if not p.contact.slip:  # rolling: the wheel's inertia rides on x, and the motor pushes
                dpx, want = dpx + veh.Iw / veh.r**2 * a[3], u[1] / veh.r
            assert abs(dpx - want) <= 1e-12 * max(scale, abs(want), 1.0)
    # and along a simulated flight: RK4 keeps it to its truncation error
    p = slip()
    x0 = np.r_[start_state(3.0, 0.1), 3.0 / p.vehicle.r]
    x0[1] = 0.25  # 25 cm above the road: about 0.2 s of flight
    u_ff = np.vstack([np.full(150, 20.0), np.linspace(-40.0, 60.0, 150)])
    res = simulate(p, Road.flat(50.0), duration=0.15, speed=3.0, controller=None, x0=x0, u_ff=u_ff)
    assert not np.any(res.contact)
    px = (p.vehicle.m + p.vehicle.mw) * res.x[3] + p.vehicle.m * p.vehicle.L * res.x[5] * np.cos(res.x[2])
    assert np.max(np.abs(px - px[0])) < 1e-9 * abs(px[0])


def test_slip_tends_to_rolling_as_the_slip_stiffness_grows():
    """The slip trajectory converges to the rolling one as mu C_kappa grows (measured rate ~1: first order in
    1 / C_kappa, the slip being a singular perturbation)."""
    base = transporter()
    v = 10 / 3.6
    road = Road.iso8608("B", length=60.0, seed=1, problem=base)
    K = design_lqr(base, v).controller()  # one law for all: the rolling design reads the first six states
    kw = dict(duration=3.0, speed=v, controller=K, x0=start_state(v, theta0=0.05), dt=2e-4)
    ref = simulate(base, road, **kw)
    stiff = np.array([5.0, 10.0, 20.0, 40.0])
    errs = []
    for ck in stiff:
        res = simulate(slip(mu=2.0, slip_stiffness=float(ck)), road, **kw)
        assert res.success
        errs.append(np.max(np.abs(res.x[2] - ref.x[2])))  # pitch [rad]
    errs = np.array(errs)
    rate = -np.polyfit(np.log(stiff), np.log(errs), 1)[0]
    assert np.all(np.diff(errs) < 0) and 0.9 < rate < 1.1, (errs, rate)  # measured 1.01


def test_slip_pole_equals_the_linearisation_and_rk4_stays_stable():
    """``slip_pole`` equals the fast eigenvalue of the linearisation; at the plant step the substeps keep
    h lambda inside RK4's real stability interval for loads up to SLIP_LOAD_FACTOR x static at any speed."""
    p = slip()
    veh = p.vehicle
    W = (veh.m + veh.mw) * veh.g
    for v in (0.0, 5.0):
        lam = np.min(linearize(p, v).eigenvalues.real)
        assert slip_pole(p, W, v) == pytest.approx(lam, rel=1e-3)  # at speed it couples to the pitch by 1e-4
    for dt in (1e-3, 5e-4, 2e-3):
        n = rk4_substeps(p, dt)
        z = slip_pole(p, SLIP_LOAD_FACTOR * W, 0.0) * dt / n
        assert -RK4_REAL_LIMIT < z < 0
        R = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
        assert abs(R) < 1
        if n > 1:  # and one substep fewer would not be
            assert slip_pole(p, SLIP_LOAD_FACTOR * W, 0.0) * dt / (n - 1) < -0.9 * RK4_REAL_LIMIT
    assert rk4_substeps(transporter(), 1e-3) == 1


def test_slip_plant_matches_cvodes():
    """The closed loop's RK4 (substeps included) on the slip plant equals CVODES with located contact events."""
    p = slip()
    v = 15 / 3.6
    road = Road.iso8608("C", length=80.0, seed=1, problem=p)
    rk = _lqr_run(p, road, v, 2.0)
    cv = _lqr_run(p, road, v, 2.0, integrator="cvodes")
    assert rk.x.shape[0] == 7 and rk.success and cv.success
    np.testing.assert_allclose(rk.x[2], cv.x[2], atol=2e-5)
    np.testing.assert_allclose(rk.x[6], cv.x[6], atol=2e-3 * np.max(np.abs(cv.x[6])))


def test_an_lqr_of_the_rolling_model_reads_the_first_six_states_of_a_slip_plant():
    """A 2 x 6 gain on a 7-state plant acts on x[:6] (their meaning is the same); the 7-state design holds too."""
    p = slip()
    v = 15 / 3.6
    road = Road.iso8608("C", length=80.0, seed=1, problem=p)
    K6 = design_lqr(transporter(), v)
    K7 = design_lqr(p, v)
    assert K6.K.shape == (2, 6) and K7.K.shape == (2, 7) and K7.riccati_residual < 1e-9
    a = simulate(p, road, duration=2.0, speed=v, controller=K6.controller(), x0=start_state(v, 0.05))
    b = simulate(p, road, duration=2.0, speed=v, controller=K6.controller(),
                 x0=np.r_[start_state(v, 0.05), v / p.vehicle.r])
    np.testing.assert_array_equal(a.x, b.x)  # 6 start entries: the wheel starts rolling without slip
    u = K6.controller()(a.x[:6, 100], np.array([v * 0.1, 0, 0, v, 0, 0]))
    np.testing.assert_allclose(a.u[:, 100], np.clip(u, -p.limits.u_max, p.limits.u_max), rtol=1e-12)
    c = simulate(p, road, duration=2.0, speed=v, controller=K7.controller(), x0=start_state(v, 0.05))
    assert a.success and c.success and np.max(np.abs(c.x[2])) < 0.1


@pytest.mark.parametrize("controller", ["lqr", pytest.param("nmpc", marks=pytest.mark.slow)])
def test_a_map_on_the_slip_plant_equals_its_runs(controller):
    """A stability map on the slip plant (7 states; the NMPC predicts with the rolling wheel) runs every cell, and
    (LQR) its peak pitches differ from the rolling plant's map: the map's plant is the slip plant."""
    from segway_ocp.analysis import stability as st

    p = load_problem("transporter_slip")
    spec = st.SweepSpec(problem=p, controller=controller, classes=("A", "F"), speeds_kmh=(20.0,), seeds=(0, 1),
                        duration=2.0, theta0_deg=5.0, settle_s=0.5)
    ds = st.run_sweep(spec).dataset
    assert ds["fell"].shape == (2, 1, 2) and np.all(np.isfinite(ds["max_abs_theta_deg"].values))
    if controller == "lqr":
        rolling = st.run_sweep(dataclasses.replace(spec, problem=transporter())).dataset
        assert not np.allclose(ds["max_abs_theta_deg"].values, rolling["max_abs_theta_deg"].values, rtol=1e-6)


@pytest.mark.slow
def test_the_maps_count_the_steps_outside_rk4s_region():
    """``slip_rk4_outside``: on class G at 5 km/h hard landings push the slip pole outside RK4's interval on some
    plant steps (the substeps hold only up to SLIP_LOAD_FACTOR x the static load); the record equals a step-by-step
    count with ``model.slip_pole`` on the same run's plant trajectory; on class A it is 0."""
    from segway_ocp.analysis import stability as st

    p = load_problem("transporter_slip")
    spec = st.SweepSpec(problem=p, controller="lqr", classes=("A", "G"), speeds_kmh=(5.0,), seeds=(0,),
                        duration=8.0, theta0_deg=5.0, settle_s=1.0)  # the road table of the map test above
    rec = {c: st.run_task(spec, st.Task(c, 5.0, (0,))) for c in ("A", "G")}
    assert rec["A"]["slip_rk4_outside"][0] == 0.0
    share = rec["G"]["slip_rk4_outside"][0]
    assert 0.0 < share < 0.2
    # the same run on the map's own compiled loop, counted step by step from its per-sample outputs
    from segway_ocp.analysis import stability_loop

    tab, where = st.sweep_table(spec, ("G",))
    loop = stability_loop.loop_for(spec, tab.capacity, 5 / 3.6)
    b = loop.run(tab, st._task_runs(spec, st.Task("G", 5.0, (0,)), where), duration=8.0)
    n = int(b.samples[0])
    road, s_end = st.sweep_roads(spec, "G")[0][0], b.x[0, 0, n]
    F_end = float(contact_force(p, "switching")(b.x[0, :, n], [float(road.height(s_end)), float(road.slope(s_end))]))
    F, xd = np.append(b.outputs["F_c"][0, 0, :n], F_end), b.x[0, 3, :n + 1]
    h = 1e-3 / rk4_substeps(p, 1e-3)
    outside = [abs(slip_pole(p, max(float(f), 0.0), float(x))) * h > RK4_REAL_LIMIT for f, x in zip(F, xd)]
    assert share == pytest.approx(np.mean(outside), abs=1e-12)
