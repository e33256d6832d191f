"""NMPC: first moves against the DLQR, bounds, closed-loop recovery, fallbacks and the command line.

The solvers are built without JIT here (CasADi's virtual machine: milliseconds per solve, no gcc runs), except
for the command-line run, which builds the JIT-compiled controller the users get.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from segway_ocp import nmpc
from segway_ocp.problem import load_problem
from segway_ocp.road import Road


@pytest.fixture(scope="module")
def paper():
    return load_problem("paper")


@pytest.fixture(scope="module")
def transporter():
    return load_problem("transporter")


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


def test_preview_samples_the_road_along_the_reference_path(rti):
    road = Road.sine(0.05, 3.0, 100.0)
    pv = rti.preview(road, 2.0, 5.0)
    s = 2.0 + 5.0 * rti.preview_times()
    assert pv.shape == (2, 2 * rti.n_sub * rti.horizon + 1)
    assert np.allclose(pv[0], road.height(s)) and np.allclose(pv[1], road.slope(s))


def test_first_move_at_rest_on_a_flat_road_is_zero(rti):
    r = rti.first_move(np.zeros(6))
    assert r["status"] == 0
    assert np.abs(r["u0"]).max() < 1e-9


@pytest.mark.parametrize("speed", [0.0, 5.0])
def test_first_move_matches_the_dlqr_to_first_order(paper, speed):
    # N intervals with the DLQR's P as terminal cost and no input-rate weight: the LQ solution is u0 = -K x0
    nm = nmpc.build_nmpc(_no_rate(paper), speed, mode="converged", jit=False)
    direction = np.array([0.01, 0.0, 1.0, 0.2, 0.0, -0.5])
    errs = []
    for eps in (1e-2, 1e-3):
        x0 = np.array([0.0, 0.0, 0.0, speed, 0.0, 0.0]) + eps * direction
        r = nm.first_move(x0, speed=speed)
        assert r["status"] == 0
        u_lqr = -nm.K @ (eps * direction)
        errs.append(np.abs(r["u0"] - u_lqr).max() / np.abs(u_lqr).max())
    assert errs[1] < 1e-3
    assert errs[1] < 0.2 * errs[0] or errs[1] < 1e-8  # the difference is of second order in eps


def test_bounds_hold_at_every_node(transporter):
    nm = nmpc.build_nmpc(transporter, 0.0, mode="rti", jit=False)
    r = nm.first_move(np.array([0.0, 0.0, math.radians(15), 0.0, 0.0, 0.0]))
    U = nm.inputs(r["plan"])
    lim = nm.limits[:, None]
    assert r["status"] == 0
    assert np.all(np.abs(U) <= lim * (1 + 1e-12))
    assert np.any(np.abs(U) >= lim * (1 - 1e-9))  # the bounds are active: the test means something


def test_closed_loop_recovers_a_10_degree_tilt_within_bounds(paper, rti):
    res = nmpc.run_nmpc(paper, Road.flat(50.0), duration=4.0, speed=0.0, nmpc=rti, deadline=None,
                        x0=[0.0, 0.0, math.radians(10), 0.0, 0.0, 0.0])
    assert res.success and not res.fell
    assert abs(res.x[2, -1]) < math.radians(0.1)
    assert np.all(np.abs(res.u) <= rti.limits[:, None] * (1 + 1e-12))
    assert res.stats["fallbacks"] == 0
    assert res.extra["solve_ms"].shape == (res.t.size - 1,)


def test_paper_class_h_at_30_kmh_stays_upright(paper, rti):
    v = 30 / 3.6
    road = Road.iso8608("H", v * 10 + 30, seed=0, problem=paper)
    res = nmpc.run_nmpc(paper, road, duration=10.0, speed=v, nmpc=rti, deadline=None,
                        x0=[0.0, 0.0, math.radians(5), v, 0.0, 0.0])
    assert res.success and not res.fell
    assert np.max(np.abs(np.degrees(res.x[2]))) <= 5.0 + 1e-9
    assert res.stats["solver_failures"] == 0


def test_injected_failures_fall_back_and_are_counted(paper, rti):
    res = nmpc.run_nmpc(paper, Road.flat(50.0), duration=1.0, speed=0.0, nmpc=rti, deadline=None,
                        x0=[0.0, 0.0, math.radians(5), 0.0, 0.0, 0.0], faults=range(5, 9))
    assert res.success
    assert res.stats["fallbacks"] == 4 and res.stats["fallback_plan"] == 4 and res.stats["solver_failures"] == 4
    assert np.all(res.extra["fallback"][5:9] == 1) and np.all(res.extra["fallback"][:5] == 0)
    # a long outage moves from the shifted plan to the DLQR
    res = nmpc.run_nmpc(paper, Road.flat(50.0), duration=1.0, speed=0.0, nmpc=rti, deadline=None,
                        x0=[0.0, 0.0, math.radians(5), 0.0, 0.0, 0.0], faults=range(2, 50))
    assert res.success
    assert res.stats["fallback_plan"] == rti.horizon // 2 and res.stats["fallback_lqr"] == 48 - rti.horizon // 2


def test_iteration_cap_zero_fails_every_solve_and_the_run_completes(paper):
    nm = nmpc.build_nmpc(paper, 0.0, mode="converged", max_iter=0, jit=False)
    res = nmpc.run_nmpc(paper, Road.flat(50.0), duration=1.0, speed=0.0, nmpc=nm, deadline=None,
                        x0=[0.0, 0.0, math.radians(5), 0.0, 0.0, 0.0])
    assert res.success
    assert res.stats["solver_failures"] == 50 and res.stats["fallbacks"] == 50
    assert np.all(res.extra["status"] == 1)


def test_overrun_counts_as_a_fallback(paper, rti):
    res = nmpc.run_nmpc(paper, Road.flat(50.0), duration=0.2, speed=0.0, nmpc=rti, deadline=0.0,
                        x0=[0.0, 0.0, math.radians(5), 0.0, 0.0, 0.0])
    assert res.success
    assert res.stats["overruns"] == 9 and res.stats["fallbacks"] == 9  # every sample after the first


def test_converged_and_ipopt_agree(paper):
    x0 = np.array([0.0, 0.0, math.radians(8), 5.0, 0.0, 0.3])
    road = Road.sine(0.05, 4.0, 200.0)
    a = nmpc.build_nmpc(paper, 5.0, mode="converged", jit=False).first_move(x0, road=road, speed=5.0)
    b = nmpc.build_nmpc(paper, 5.0, mode="ipopt", jit=False).first_move(x0, road=road, speed=5.0)
    assert a["status"] == 0 and b["status"] == 0
    assert np.abs(a["u0"] - b["u0"]).max() <= 1e-5 * np.abs(b["u0"]).max()


@pytest.mark.parametrize("argv, word", [(["--mode", "fast"], "--mode"), (["--horizon", "1"], "--horizon"),
                                        (["--dt", "0.0205"], "--dt"), (["--road", "Z"], "--road"),
                                        (["--speed", "-3"], "--speed"), (["--n-sub", "0"], "--n-sub")])
def test_bad_arguments_exit_2_with_one_line(capsys, argv, word):
    assert nmpc.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and word in err and "Traceback" not in err


def test_help_exits_0(capsys):
    with pytest.raises(SystemExit) as exc:
        nmpc.main(["--help"])
    assert exc.value.code == 0
    assert "--mode" in capsys.readouterr().out


def test_command_line_run_writes_results(tmp_path, capsys):
    assert nmpc.main(["--duration", "0.4", "--json", "--out", str(tmp_path)]) == 0
    rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rec["controller"] == "nmpc-rti" and rec["fell"] is False and rec["road"] == "H"
    for key in ("solve_ms_median", "solve_ms_p95", "solve_ms_max", "solver_failures", "fallbacks"):
        assert rec[key] is not None
    from segway_ocp.results import load_result

    res = load_result(tmp_path / "paper_H_30kmh_seed0_rti")
    assert res.extra["solve_ms"].size == 20
    assert len(list(tmp_path.glob("*.png"))) >= 4
