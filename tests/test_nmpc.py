"""NMPC: optimality under active bounds against IPOPT, the DLQR limit, the preview, fallbacks and failures.

The solvers are built without JIT here (CasADi's virtual machine: milliseconds per solve, no gcc runs), except
for one command-line run, which builds the compiled controller the users get (cached on disk in tmp_path).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

import segway_ocp
from segway_ocp import _casadi, nmpc
from segway_ocp.cli.nmpc import main
from segway_ocp.controllers import start_state
from segway_ocp.nmpc import Fallback, SolveStatus
from segway_ocp.problem import load_problem, problem_dir
from segway_ocp.road import Road


@pytest.fixture(scope="module")
def paper():
    return load_problem("paper")


@pytest.fixture(scope="module")
def vertical_transporter(tmp_path_factory):
    """The transporter with the seed's vertical tyre force (as issue 11's defect was measured)."""
    text = (problem_dir() / "transporter.toml").read_text(encoding="utf-8")
    lines = [('road_force = "vertical"' if ln.strip().startswith("road_force") else ln) for ln in text.splitlines()]
    path = tmp_path_factory.mktemp("problems") / "transporter_vertical.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return load_problem(path)


@pytest.fixture(scope="module")
def rti(paper):
    return nmpc.build_nmpc(paper, 0.0, mode="rti", jit=False)


def _no_rate(problem):
    return problem.replace(nmpc=dataclasses.replace(problem.nmpc, r_rate=(0.0, 0.0)))


def test_dlqr_solves_the_riccati_equation(paper):
    d = nmpc.dlqr(paper, 5.0)
    A, B, Q, R, P, K = d["Ad"], d["Bd"], d["Q"], d["R"], d["P"], d["K"]
    res = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) + Q
    assert np.abs(res).max() <= 1e-8 * np.abs(P).max()
    assert np.all(np.abs(np.linalg.eigvals(A - B @ K)) < 1.0 + 1e-9)  # y mode: marginally damped, not driven


@pytest.mark.parametrize("name", ["paper", "transporter"])
def test_shooting_jacobians_are_the_derivative_of_the_shooting_map(name):
    # the variational equations against casadi.jacobian of the unrolled RK4 steps (another differentiation)
    import casadi as ca

    F, Fj = nmpc.stage_functions(load_problem(name), 0.02, 4)
    x, u, rd = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("road", 2, 4)
    ref = ca.Function("ref", [x, u, rd], [F(x, u, rd), ca.jacobian(F(x, u, rd), x), ca.jacobian(F(x, u, rd), u)])
    rng = np.random.default_rng(3)
    for _ in range(3):
        args = (np.array([0.3, 0.0, 0.05, 5.0, 0.02, 0.3]) + 0.01 * rng.standard_normal(6),
                20 * rng.standard_normal(2), 0.01 * rng.standard_normal((2, 4)))
        for mine, theirs in zip(Fj(*args), ref(*args)):
            mine, theirs = np.asarray(mine), np.asarray(theirs)
            assert np.abs(mine - theirs).max() <= 1e-12 * np.abs(theirs).max()


def test_preview_samples_the_road_along_the_reference_path(rti):
    road = Road.sine(0.05, 3.0, 100.0)
    pv = rti.preview(road, 2.0, 5.0)
    s = 2.0 + 5.0 * rti.preview_times()
    assert pv.shape == (2, 2 * rti.n_sub * rti.horizon + 1)
    assert np.allclose(pv[0], road.height(s)) and np.allclose(pv[1], road.slope(s))


def test_first_move_at_rest_on_a_flat_road_is_zero(rti):
    r = rti.first_move(np.zeros(6))
    assert r["status"] == SolveStatus.SUCCESS
    assert np.abs(r["u0"]).max() < 1e-9


@pytest.mark.parametrize("speed", [0.0, 5.0])
def test_first_move_matches_the_dlqr_to_first_order(paper, speed):
    # N intervals with the DLQR's P as terminal cost, no input-rate weight, inactive bounds: u0 = -K x0
    nm = nmpc.build_nmpc(_no_rate(paper), speed, mode="converged", jit=False)
    direction = np.array([0.01, 0.0, 1.0, 0.2, 0.0, -0.5])
    errs = []
    for eps in (1e-2, 1e-3):
        r = nm.first_move(start_state(speed) + eps * direction, speed=speed)
        assert r["status"] == SolveStatus.SUCCESS
        u_lqr = -nm.K @ (eps * direction)
        assert np.all(np.abs(u_lqr) < 0.1 * nm.limits)  # the bounds are inactive
        errs.append(np.abs(r["u0"] - u_lqr).max() / np.abs(u_lqr).max())
    assert errs[1] < 1e-3
    assert errs[1] < 0.2 * errs[0] or errs[1] < 1e-8  # the difference is of second order in eps


def _optimality_case(problem, x0, road, speed, **options):
    conv = nmpc.build_nmpc(problem, speed, mode="converged", jit=False, **options)
    conv = conv.first_move(x0, road=road, speed=speed)
    ref = nmpc.build_nmpc(problem, speed, mode="ipopt", jit=False, **options).first_move(x0, road=road, speed=speed)
    assert ref["status"] == SolveStatus.SUCCESS, ref["return_status"]
    assert conv["status"] == SolveStatus.SUCCESS
    assert conv["kkt"] <= 1e-8 * max(1.0, abs(ref["objective"]))  # the last QP's KKT residual, relative
    assert abs(conv["objective"] - ref["objective"]) <= 1e-6 * abs(ref["objective"])
    return conv, ref


@pytest.mark.parametrize("theta0_deg, lead_in", [(5.0, 0.0), (10.0, None)])
def test_converged_reaches_ipopt_with_bounds_active_on_several_nodes(vertical_transporter, theta0_deg, lead_in):
    # issue 11's defect: class H, seed 0, 10 km/h, 5 deg tilt on the raw road (no lead-in: the wheel starts on a
    # 0.24 m rise), where the old projected Newton stopped 20 % above IPOPT; and a 10 deg tilt from the start
    # state on the faded-in road
    p, v = vertical_transporter, 10 / 3.6
    road = Road.iso8608("H", 60.0, seed=0, problem=p, **({} if lead_in is None else {"lead_in": lead_in}))
    x0 = start_state(v, math.radians(theta0_deg))
    # without bounds the plan would exceed the limits on several nodes
    wide = p.replace(limits=dataclasses.replace(p.limits, tau_max=1e6, tau_w_max=1e6))
    free = nmpc.build_nmpc(wide, v, mode="converged", jit=False).first_move(x0, road=road, speed=v)
    lim = p.limits.u_max[:, None]
    assert free["status"] == SolveStatus.SUCCESS
    assert np.sum(np.abs(_inputs(p, free["plan"])) > lim) >= 3
    conv, ref = _optimality_case(p, x0, road, v)
    U_c, U_r = _inputs(p, conv["plan"]), _inputs(p, ref["plan"])
    assert np.sum(np.abs(U_r) >= lim * (1 - 1e-9)) >= 3  # IPOPT's inputs sit exactly on the bounds
    assert np.abs(U_c - U_r).max() <= 1e-4 * lim.max()


def _inputs(problem, plan):
    N = problem.nmpc.horizon
    return np.asarray(plan).ravel()[6 * (N + 1):].reshape(N, 2).T


def test_converged_reaches_ipopt_with_the_soft_pitch_bound_active(paper):
    x0 = start_state(0.0, math.radians(40))  # beyond theta_soft = 30 deg: the penalty acts
    conv, _ = _optimality_case(paper, x0, None, 0.0, horizon=20)
    th = np.degrees(np.abs(np.asarray(conv["plan"])[2:6 * 21:6]))
    assert np.sum(th > paper.nmpc.theta_soft_deg) >= 2


def test_a_bump_moves_the_plan_by_the_samples_it_moves_on_the_road(vertical_transporter):
    # a bump j samples further along the reference path delays the planned vertical motion by j samples
    v, nm = 5.0, nmpc.build_nmpc(vertical_transporter, 5.0, mode="converged", jit=False)
    s = np.linspace(0.0, 100.0, 20001)

    def bump(at):
        h = np.where(np.abs(s - at) < 0.25, 0.01 * (1 + np.cos(np.pi * (s - at) / 0.25)) / 2, 0.0)
        return Road.from_samples(s, h)

    x0 = start_state(v, math.radians(3))
    flat = nm.first_move(x0, road=Road.flat(100.0), speed=v)
    first = []
    for at in (1.5, 1.5 + 3 * v * nm.dt):
        r = nm.first_move(x0, road=bump(at), speed=v)
        dy = np.abs(nm.states(r["plan"])[1] - nm.states(flat["plan"])[1])
        first.append(int(np.argmax(dy > 1e-4 * 0.01)))
    assert first[0] > 0 and first[1] - first[0] == 3
    # the first node after the wheel meets the bump's foot, s = 1.25 m, at t = 0.25 s
    assert first[0] == math.ceil((1.5 - 0.25) / (v * nm.dt))


def test_injected_failures_replay_the_plan_briefly_then_the_dlqr(paper, rti):
    x0 = start_state(0.0, math.radians(5))
    res = nmpc.run_nmpc(paper, Road.flat(50.0), duration=1.0, nmpc=rti, deadline=None, x0=x0, faults=range(5, 9))
    assert not res.success and not res.fell and "4 failed solves of 50" in res.message  # results.run_success
    assert res.stats["fallbacks"] == 4 and res.stats["fallback_plan"] == 4 and res.stats["solver_failures"] == 4
    assert np.all(res.extra["fallback"][5:9] == Fallback.PLAN) and np.all(res.extra["fallback"][:5] == 0)
    res = nmpc.run_nmpc(paper, Road.flat(50.0), duration=1.0, nmpc=rti, deadline=None, x0=x0, faults=range(2, 50))
    n_replay = rti.options.replay_samples
    assert not res.success and not res.fell
    assert res.stats["fallback_plan"] == n_replay and res.stats["fallback_lqr"] == 48 - n_replay


def test_a_plan_that_no_longer_matches_the_state_is_not_replayed(paper, rti):
    """Failed solves from sample 5 on: the shifted plan is replayed while the state is within ``replay_tol`` of
    its prediction; with a tolerance of 1e-12 (no model's prediction is that close) the DLQR at once."""
    kw = dict(duration=0.6, deadline=None, x0=start_state(0.0, math.radians(2)), faults=range(5, 20))
    res = nmpc.run_nmpc(paper, Road.flat(50.0), nmpc=rti, **kw)
    assert res.extra["fallback"][5] == Fallback.PLAN
    tight = nmpc.build_nmpc(paper, 0.0, options=rti.options.replace(replay_tol=(1e-12,) * 6))
    res = nmpc.run_nmpc(paper, Road.flat(50.0), nmpc=tight, **kw)
    fb = res.extra["fallback"]
    assert np.all(fb[:5] == Fallback.NONE) and np.all(fb[5:20] == Fallback.LQR)


def test_a_solver_that_raises_is_a_counted_failure(paper):
    """IPOPT's solve (a Python call inside the sample) replaced by one that raises: every sample is a counted
    failure (``RAISED``) and takes the DLQR; the run completes."""
    def broken(*args):
        raise RuntimeError("solver crashed")

    nm = dataclasses.replace(nmpc.build_nmpc(paper, 0.0, mode="ipopt", horizon=5, jit=False), solve=broken)
    res = nmpc.run_nmpc(paper, Road.flat(50.0), duration=0.4, nmpc=nm, deadline=None,
                        x0=start_state(0.0, math.radians(5)))
    assert not res.success and not res.fell and res.status.name == "COMPLETED"
    assert res.stats["statuses"]["RAISED"] == 20 and res.stats["solver_failures"] == 20
    assert res.stats["fallback_lqr"] == 20


def test_plant_divergence_ends_the_run_with_a_message(paper, rti):
    """A road table that rises to 1e12 m 2 m ahead (a NaN road would read as no contact: the force law's max
    drops it): the sample whose tyre meets it diverges, the run ends there with its message, and every state kept
    is finite."""
    from segway_ocp.controllers import Run
    from segway_ocp.loop import road_table
    from segway_ocp.nmpc.closed_loop import nmpc_loop
    from segway_ocp.sample import assemble

    tab = road_table([Road.flat(50.0)])
    tab.table[int(4 * 2.0 / tab.ds):, 0] = 1e12
    loop = nmpc_loop(rti, tab.capacity)
    b = loop.run_each(tab, Run(speed=2.0), duration=2.0)
    res = assemble(loop, tab, b, 0, 2.0)
    assert not res.success and res.status.name == "DIVERGED" and "diverged" in res.message
    assert np.all(np.isfinite(res.x)) and 0.5 < res.t_end < 1.5


def test_iteration_cap_zero_fails_every_solve_and_the_run_completes(paper):
    nm = nmpc.build_nmpc(paper, 0.0, mode="converged", max_iter=0, jit=False)
    res = nmpc.run_nmpc(paper, Road.flat(50.0), duration=1.0, nmpc=nm, deadline=None,
                        x0=start_state(0.0, math.radians(5)))
    assert not res.success and "50 failed solves of 50" in res.message
    assert res.stats["solver_failures"] == 50 and res.stats["fallbacks"] == 50
    assert np.all(res.extra["status"] == SolveStatus.MAX_ITER)


def test_an_overrun_is_counted_and_never_acted_on(paper, rti):
    """A deadline of 0 s: every sample after the first overruns and is counted; the run is that without one."""
    kw = dict(duration=0.2, nmpc=rti, x0=start_state(0.0, math.radians(5)))
    res = nmpc.run_nmpc(paper, Road.flat(50.0), deadline=0.0, **kw)
    free = nmpc.run_nmpc(paper, Road.flat(50.0), deadline=None, **kw)
    assert res.success
    assert res.stats["overruns"] == 9 and res.stats["fallbacks"] == 0  # every sample after the first
    np.testing.assert_array_equal(res.x, free.x)


def test_closed_loop_cost_is_the_dt_weighted_stage_cost(paper, rti):
    res = nmpc.run_nmpc(paper, Road.flat(50.0), duration=0.4, nmpc=rti, deadline=None,
                        x0=start_state(0.0, math.radians(5)))
    s = paper.nmpc
    x, u = res.x[:, :-1], res.u[:, :-1]
    du = np.diff(np.hstack([np.zeros((2, 1)), u]), axis=1)
    ell = (np.asarray(s.q) @ x**2 + np.asarray(s.r) @ u**2 + np.asarray(s.r_rate) @ du**2)  # v = 0, |theta| small
    assert res.stats["closed_loop_cost"] == pytest.approx(rti.dt * ell.sum(), rel=1e-12)


def test_duration_below_one_sample_exits_2_before_the_build(capsys):
    assert main(["--duration", "0.005"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--duration" in err


@pytest.mark.parametrize("mode", ["converged", pytest.param("ipopt", marks=pytest.mark.slow)])
def test_command_line_modes(tmp_path, capsys, mode):
    argv = ["--mode", mode, "--no-jit", "--duration", "0.1", "--json", "--out", str(tmp_path), "--problem",
            "transporter", "--speed", "10", "--no-compare"]
    assert main(argv) == 0
    rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rec["controller"] == f"nmpc-{mode}" and rec["compiled"] is False
    assert rec["statuses"]["SUCCESS"] == 5 and rec["solver_failures"] == 0
    names = [f.name for f in tmp_path.glob("*.npz")]
    assert len(names) == 1 and re.fullmatch(rf"transporter_H_10kmh_seed0_nmpc-{mode}_0p1s_dt0p02_horizon-40_n-sub-4"
                                            r"_theta0-5_id-[0-9a-f]{10}\.npz", names[0]), names


@pytest.mark.slow  # two gcc builds (NMPC and the DLQR's simulation loop), about a minute
def test_command_line_run_compiles_once_and_compares_with_the_dlqr(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SEGWAY_OCP_CACHE", str(tmp_path / "cache"))
    argv = ["--duration", "0.4", "--json", "--out", str(tmp_path), "--horizon", "10"]
    assert main(argv) == 0
    out = capsys.readouterr()
    rec = json.loads(out.out.strip().splitlines()[-1])
    assert rec["controller"] == "nmpc-rti" and rec["road"] == "H"
    for key in ("step_ms_median", "step_ms_p99", "fallbacks", "overruns", "closed_loop_cost", "solver_failures",
                "compiled"):
        assert rec[key] is not None
    assert rec["lqr"]["controller"] == "dlqr" and rec["lqr"]["closed_loop_cost"] > 0
    if rec["compiled"]:
        assert "compiling the NMPC (once)" in out.err
        segway_ocp.clear_caches()
        assert main(argv) == 0
        assert "compiling" not in capsys.readouterr().err  # the compiled library comes from the disk cache
    from segway_ocp.results import load_result

    res = load_result(Path(rec["files"][0]).with_suffix(""))  # paper_H_30kmh_seed0_nmpc-rti_0p4s_..._id-<digest>
    assert res.extra["step_ms"].size == 20


def test_interrupt_during_the_compile_stops_with_130(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SEGWAY_OCP_CACHE", str(tmp_path / "cache"))

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(_casadi.subprocess, "run", interrupted)
    segway_ocp.clear_caches()
    assert main(["--duration", "0.1", "--out", str(tmp_path / "out"), "--horizon", "7"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("interrupted") and "Traceback" not in "".join(err)
    assert not list((tmp_path / "cache").glob("*.so"))  # nothing half-built left behind


def test_a_failed_compile_runs_on_the_vm_and_says_so(tmp_path, capsys, monkeypatch):
    import subprocess

    monkeypatch.setenv("SEGWAY_OCP_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(_casadi.subprocess, "run", lambda *a, **k: subprocess.CompletedProcess(a, 1))
    segway_ocp.clear_caches()
    assert main(["--duration", "0.1", "--out", str(tmp_path), "--horizon", "7", "--no-compare"]) == 0
    out = capsys.readouterr().out
    assert "virtual machine" in out and re.search(r"compiled \(JIT\)\s+False", out)
