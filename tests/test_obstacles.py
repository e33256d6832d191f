"""Obstacle maps (segway_ocp.analysis.obstacles, ``--road curb``): the bisection on a known monotone predicate,
and a boundary found on the plant checked by rerunning its two edges."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from segway_ocp.analysis import obstacles as ob
from segway_ocp.cli import stability as cli_st

from .problems import transporter


@pytest.mark.parametrize("threshold", [0.1234, 0.005, 0.0051, 0.2999])
def test_bisection_finds_the_threshold_of_a_monotone_predicate_exactly(threshold):
    calls = []

    def passes(h):
        calls.append(h)
        return h <= threshold

    b = ob.highest_passing(passes, 0.005, 0.3)
    k = math.floor(threshold / 0.005 + 1e-9)  # the grid heights k 0.005 <= threshold pass
    assert b.status == ob.BoundStatus.BRACKETED
    assert b.highest == pytest.approx(k * 0.005, abs=1e-12) and b.lowest_failing == pytest.approx((k + 1) * 0.005,
                                                                                                   abs=1e-12)
    assert b.evaluations[round(b.lowest_failing, 12)] is False and b.evaluations[round(b.highest, 12)] is True
    assert len(calls) == len(set(calls)) <= math.ceil(math.log2(60)) + 1  # each height once, log2(n) + 1 runs


def test_bisection_reports_boundaries_outside_the_range():
    above = ob.highest_passing(lambda h: True, 0.005, 0.3)
    assert above.status == ob.BoundStatus.ABOVE_RANGE and above.highest == 0.3 and math.isnan(above.lowest_failing)
    none = ob.highest_passing(lambda h: h <= 0.001, 0.005, 0.3)
    assert none.status == ob.BoundStatus.NONE_PASS and none.highest == 0.0 and none.lowest_failing == 0.005
    with pytest.raises(ValueError, match="resolution"):
        ob.highest_passing(lambda h: True, 0.0, 0.3)


def test_the_obstacle_road_holds_the_run_and_the_curb():
    spec = ob.ObstacleSpec(problem=transporter(), controller="lqr", speeds_kmh=(5.0,))
    road, duration = ob.obstacle_road(spec, 0.05, 5.0)
    s0 = road.meta["start_m"]
    assert duration == pytest.approx(s0 / (5 / 3.6) + spec.after_s)
    s_end = 5 / 3.6 * duration
    assert road.period > s_end + 5.0  # the run ends on top of the curb, before the fade-out
    assert road.height(np.array([s_end]))[0] == pytest.approx(0.05, abs=1e-9)
    assert abs(road.height(np.array([s0 - 1.0]))[0]) < 1e-12


def test_a_survived_curb_is_survived_and_the_next_is_not():
    """LQR at 10 km/h on the transporter: the boundary, then both edges rerun from scratch."""
    spec = ob.ObstacleSpec(problem=transporter(), controller="lqr", speeds_kmh=(10.0,), after_s=3.0)
    b, runs = ob.obstacle_limit(spec, 10.0)
    assert b.status == ob.BoundStatus.BRACKETED and b.lowest_failing == pytest.approx(b.highest + 0.005)
    up = ob.obstacle_run(spec, b.highest, 10.0)
    down = ob.obstacle_run(spec, b.lowest_failing, 10.0)
    assert up.survived and not up.result.fell and up.max_abs_theta_deg < spec.problem.limits.fall_angle_deg
    assert not down.survived and down.result.fell
    assert up.max_abs_theta_deg == pytest.approx(runs[b.highest].max_abs_theta_deg, rel=1e-12)
    # the compiled loop's runs (one road length for every speed) against plain simulate() on each run's own road
    for h, run in ((b.highest, up), (b.lowest_failing, down)):
        ref = ob.reference_run(spec, h, 10.0)
        assert ref.survived == run.survived and ref.result.fell == run.result.fell
        assert ref.result.t_end == pytest.approx(run.result.t_end, abs=1e-12)
        n = min(ref.result.x.shape[1], run.result.x.shape[1])
        np.testing.assert_allclose(run.result.x[:, :n], ref.result.x[:, :n], rtol=0, atol=1e-9)


def test_spec_rejects_bad_obstacles():
    with pytest.raises(ValueError, match="road = 'bump'"):
        ob.ObstacleSpec(problem=transporter(), controller="lqr", kind="bump")
    with pytest.raises(ValueError, match="controller = 'mpc'"):
        ob.ObstacleSpec(problem=transporter(), controller="mpc")


@pytest.mark.parametrize("road", ["kerb", "bump", "bump:x", "bump:0.01", "curb:0.1"])
def test_cli_rejects_bad_road_in_one_line(capsys, tmp_path, road):
    assert cli_st.main(["--road", road, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--road {road!r} is not allowed" in err


def test_cli_prints_and_writes_the_curb_table(capsys, tmp_path):
    assert cli_st.main(["--road", "curb", "--controller", "lqr,pd", "--speeds", "10", "--after", "2",
                        "--resolution", "0.01", "--out", str(tmp_path), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for c in ("lqr", "pd"):
        row = rec["limits"][c]["10"]
        ev = row["evaluations"]
        assert ev[f"{row['highest_survived_m']:g}"] is True and ev[f"{row['lowest_failed_m']:g}"] is False
    assert all((tmp_path / f).name.startswith("transporter_curb_lqr-pd") for f in rec["files"])


@pytest.mark.parametrize("width", [1, 3, 8])
@pytest.mark.parametrize("threshold", [0.0, 0.004, 0.1234, 0.005, 0.2999, 0.3])
def test_batched_search_finds_the_bisection_bracket_in_fewer_rounds(threshold, width):
    rounds = []

    def passes(hs):
        rounds.append(list(hs))
        return [h <= threshold for h in hs]

    b = ob.highest_passing_batched(passes, 0.005, 0.3, width)
    ref = ob.highest_passing(lambda h: h <= threshold, 0.005, 0.3)
    assert b.status == ref.status and b.highest == ref.highest
    assert b.lowest_failing == ref.lowest_failing or (math.isnan(b.lowest_failing) and math.isnan(ref.lowest_failing))
    assert all(len(r) <= width for r in rounds)
    heights = [h for r in rounds for h in r]
    assert len(heights) == len(set(heights))  # each height run once
    # 60 grid heights: the bracket shrinks by about width + 1 per round
    assert len(rounds) <= math.ceil(math.log(61) / math.log(width + 1)) + 1
    if ref.status == ob.BoundStatus.BRACKETED:
        assert b.evaluations[ref.highest] is True and b.evaluations[ref.lowest_failing] is False
