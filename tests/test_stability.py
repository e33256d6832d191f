"""Stability maps (segway_ocp.stability): records, statistics, Dask and checkpoint identities, the command line."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import threading
import time

import numpy as np
import pytest

from segway_ocp import Road, comfort
from segway_ocp import simulate as sim
from segway_ocp import stability as st

from .problems import paper, transporter


def small_spec(**changes) -> st.SweepSpec:
    """3 classes x 2 speeds x 8 seeds x 3 s with the PD law from an 8 deg tilt: falls only on rough, fast roads."""
    kw = dict(problem=transporter(), controller="pd", classes=("A", "E", "H"), speeds_kmh=(5.0, 40.0),
              seeds=tuple(range(8)), duration=3.0, theta0_deg=8.0, settle_s=1.0)
    kw.update(changes)
    return st.SweepSpec(**kw)


def tiny_spec(**changes) -> st.SweepSpec:
    """2 classes x 3 speeds x 3 seeds x 1.5 s: for the execution identities."""
    kw = dict(problem=transporter(), controller="pd", classes=("A", "H"), speeds_kmh=(10.0, 25.0, 40.0),
              seeds=(0, 1, 2), duration=1.5, theta0_deg=8.0, settle_s=0.5)
    kw.update(changes)
    return st.SweepSpec(**kw)


@pytest.fixture(scope="module")
def small_map():
    return st.run_sweep(small_spec()).dataset


@pytest.fixture(scope="module")
def tiny_serial():
    return st.run_sweep(tiny_spec()).dataset


# ---------------------------------------------------------------------------------------------------------------
# body acceleration and per-run records


def test_body_acceleration_is_the_second_derivative_of_the_body_position():
    p = transporter()
    road = Road.sine(0.002, 3.0, 60.0)  # gentle: the tyre stays in contact, the motion is smooth
    v = 3.0
    x0 = np.array([0.0, road.height(0.0), math.radians(4.0), v, road.slope(0.0) * v, 0.0])
    res = sim.simulate(p, road, duration=2.0, speed=v, controller=sim.pd_balance(p, v), x0=x0)
    assert res.contact.all()
    a = st.body_acceleration(p, res)
    L = p.vehicle.L
    bx = res.x[0] + L * np.sin(res.x[2])
    bz = res.x[1] + L * np.cos(res.x[2])
    h = res.t[1] - res.t[0]
    for k, pos in enumerate((bx, bz)):
        fd = (pos[2:] - 2 * pos[1:-1] + pos[:-2]) / h**2
        # the held input jumps at every sample: the central difference sees the mean of both sides
        mid = 0.5 * (a[k, 1:-1] + 0.5 * (a[k, :-2] + a[k, 2:]))
        scale = np.max(np.abs(a[k]))
        assert np.max(np.abs(fd - mid)[100:]) < 0.02 * scale + 1e-3, k


def test_body_acceleration_at_rest_upright_is_zero():
    p = transporter()
    res = sim.simulate(p, Road.flat(20.0), duration=0.5, speed=0.0)
    np.testing.assert_allclose(st.body_acceleration(p, res), 0.0, atol=1e-9)


def test_run_record_fields_match_their_definitions():
    spec = small_spec(classes=("E",), speeds_kmh=(20.0,), seeds=(3,))
    roads = st._roads(spec)
    a, v = spec.scale("E"), 20.0 / 3.6
    ctrl = sim.pd_balance(spec.problem, v)
    res = sim.simulate_batch(spec.problem, roads, duration=spec.duration, runs=[
        {"road": 0, "scale": a, "speed": v, "x0": st._initial_state(roads[0], a, v, math.radians(8.0)),
         "c": ctrl.c}], controller=ctrl)[0]
    rec = st.run_record(spec, res)
    assert set(rec) == set(st.RUN_VARIABLES)
    veh = spec.problem.vehicle
    assert rec["dlc"] == pytest.approx(np.std(res.F_c) / ((veh.m + veh.mw) * veh.g), rel=1e-12)
    assert rec["flight_fraction"] == pytest.approx(np.mean(~res.contact))
    acc = st.body_acceleration(spec.problem, res)
    fs = 1.0 / (res.t[1] - res.t[0])
    assert rec["aw_z"] == comfort.weighted_rms(acc[1], fs, "Wk", discard_s=spec.settle_s)
    assert rec["aw_x"] == comfort.weighted_rms(acc[0], fs, "Wd", discard_s=spec.settle_s)
    assert rec["vdv_z"] == comfort.vdv(acc[1], fs, "Wk", discard_s=spec.settle_s)
    assert rec["mtvv_x"] == comfort.mtvv(acc[0], fs, "Wd", discard_s=spec.settle_s)
    assert rec["a_v"] == pytest.approx(math.hypot(rec["aw_x"], rec["aw_z"]))
    assert comfort.COMFORT_LABELS[rec["comfort_band"]] == comfort.comfort_band(rec["a_v"])
    # the run starts in static equilibrium over the road: the tyre force is the static load
    assert res.F_c[0] == pytest.approx((veh.m + veh.mw) * veh.g, rel=1e-9)


def test_roads_of_one_seed_differ_between_classes_by_the_scale_factor():
    spec = small_spec()
    ref = st._roads(spec)[2]
    direct = Road.iso8608("H", spec.road_length, seed=2, problem=spec.problem)
    np.testing.assert_allclose(spec.scale("H") * ref.heights, direct.heights, rtol=1e-12, atol=1e-15)
    assert spec.scale("H") == pytest.approx(math.sqrt(4.0**7))


def test_lqr_task_runs_the_lqr_gains_of_each_speed():
    lqr = pytest.importorskip("segway_ocp.lqr")
    spec = tiny_spec(controller="lqr", classes=("H",), speeds_kmh=(10.0, 40.0), seeds=(0, 2))
    for v_kmh in spec.speeds_kmh:
        got = st.run_task(spec, st.Task("H", v_kmh, spec.seeds))
        v = v_kmh / 3.6
        ctrl = sim.linear_feedback(lqr.design_lqr(spec.problem, v).K, v)
        roads, a = st._roads(spec), spec.scale("H")
        runs = [{"road": j, "scale": a, "speed": v, "x0": st._initial_state(roads[j], a, v, math.radians(8.0)),
                 "c": ctrl.c} for j in range(2)]
        want = [st.run_record(spec, r) for r in sim.simulate_batch(spec.problem, roads, duration=spec.duration,
                                                                    runs=runs, controller=ctrl)]
        for name in st.RUN_VARIABLES:
            np.testing.assert_array_equal(got[name], [w[name] for w in want], err_msg=name)


@pytest.mark.slow
def test_nmpc_runs_are_one_task_each_and_have_no_comfort_at_50_hz():
    pytest.importorskip("segway_ocp.nmpc")
    spec = tiny_spec(controller="nmpc", classes=("A",), speeds_kmh=(20.0,), seeds=(0, 1), duration=2.0)
    assert [t.seeds for t in st.plan_tasks(spec)] == [(0,), (1,)]
    ds = st.run_sweep(spec).dataset
    assert not ds["fell"].values.any()
    assert np.all(ds["max_abs_theta_deg"].values == pytest.approx(8.0, abs=0.5))
    assert np.all(np.isnan(ds["aw_z"].values))  # recorded at the NMPC's 50 Hz, below MIN_COMFORT_FS


# ---------------------------------------------------------------------------------------------------------------
# statistics


def test_wilson_interval_known_values():
    lo, hi = st.wilson_interval(0, 20)
    assert lo == 0.0 and hi == pytest.approx(st._Z95**2 / (20 + st._Z95**2))
    lo, hi = st.wilson_interval(10, 20)  # symmetric about 1/2
    assert lo + hi == pytest.approx(1.0)
    assert (lo, hi) == pytest.approx((0.2993, 0.7007), abs=1e-4)  # textbook value for 10/20
    lo, hi = st.wilson_interval(np.array([3, 20]), np.array([20, 20]))
    assert lo[0] < 0.15 < hi[0] and hi[1] == 1.0


def test_critical_speed_is_the_first_speed_above_threshold():
    p = np.array([[0.0, 0.0, 0.1, 0.0], [0.0, 0.05, 0.05, 0.06], [0.0, 0.0, 0.0, 0.0]])
    v = st.critical_speeds(p, [10, 20, 30, 40], 0.05)
    assert v[0] == 30 and v[1] == 40 and math.isnan(v[2])


def test_p_fall_grows_with_roughness_and_speed(small_map):
    p = small_map["p_fall"].values  # classes A, E, H x speeds 5, 40 km/h
    assert np.all(np.diff(p, axis=0) >= 0)  # rougher: no fewer falls
    assert np.all(np.diff(p, axis=1) >= 0)  # faster: no fewer falls
    assert p[0, 0] == 0.0 and p[-1, -1] > p[0, -1] and p[-1, -1] > p[-1, 0] > 0
    assert small_map["critical_speed_kmh"].values[0] != small_map["critical_speed_kmh"].values[0]  # NaN on A
    lo, hi = small_map["p_fall_lo"].values, small_map["p_fall_hi"].values
    assert np.all((lo <= p) & (p <= hi))


def test_comfort_grows_with_roughness_and_falls_have_none(small_map):
    aw = small_map["aw_z_mean"].values
    assert np.all(np.diff(aw, axis=0) > 0) and np.all(np.diff(aw, axis=1) > 0)
    fell = small_map["fell"].values
    assert fell.any()
    assert np.all(np.isnan(small_map["aw_z"].values[fell]))
    assert np.all(small_map["comfort_band"].values[fell] == -1)
    assert np.all(small_map["t_fall_s"].values[fell] < 3.0)
    assert np.all(np.isnan(small_map["t_fall_s"].values[~fell]))


def test_summary_csv_has_one_row_per_cell(small_map):
    text = st.summary_csv(small_map)
    lines = text.strip().splitlines()
    assert len(lines) == 1 + 3 * 2
    head = lines[0].split(",")
    assert head[:4] == ["class", "speed_kmh", "n_runs", "n_fell"]
    assert lines[1].startswith("A,5,8,0,0,")


# ---------------------------------------------------------------------------------------------------------------
# execution: resume, Dask, a killed worker


def test_resume_after_interruption_recomputes_nothing_finished(tmp_path, tiny_serial):
    spec = tiny_spec()
    stop_after = 2

    class Interrupted(Exception):
        pass

    def interrupt(*cell):
        if len(list((tmp_path / spec.key()).glob("*.nc"))) >= stop_after:
            raise Interrupted

    with pytest.raises(Interrupted):
        st.run_sweep(spec, checkpoint=tmp_path, on_cell=interrupt)
    files = sorted((tmp_path / spec.key()).glob("*.nc"))
    assert len(files) == stop_after
    mtimes = {f: f.stat().st_mtime_ns for f in files}
    ran = []
    original = st.run_task

    def counting(spec_, task, progress=None):
        ran.append((task.road_class, task.speed_kmh))
        return original(spec_, task, progress)

    st.run_task = counting
    try:
        res = st.run_sweep(spec, checkpoint=tmp_path)
    finally:
        st.run_task = original
    assert len(res.resumed) == stop_after and len(res.computed) == 6 - stop_after
    assert not set(ran) & set(res.resumed) and len(ran) == 6 - stop_after
    assert all(f.stat().st_mtime_ns == m for f, m in mtimes.items())  # finished cells untouched
    assert res.dataset.identical(tiny_serial)
    # a third run computes nothing
    again = st.run_sweep(spec, checkpoint=tmp_path)
    assert again.computed == () and len(again.resumed) == 6 and again.dataset.identical(tiny_serial)


def test_checkpoints_of_another_sweep_are_not_used(tmp_path):
    st.run_sweep(tiny_spec(classes=("A",), speeds_kmh=(10.0,)), checkpoint=tmp_path)
    other = st.run_sweep(tiny_spec(classes=("A",), speeds_kmh=(10.0,), theta0_deg=6.0), checkpoint=tmp_path)
    assert other.resumed == () and len(other.computed) == 1


def test_dask_local_cluster_equals_serial(tiny_serial):
    client = st.local_client(2)
    try:
        res = st.run_sweep(tiny_spec(), client=client)
    finally:
        client.close()
        client.cluster.close()
    assert res.dataset.identical(tiny_serial)


def test_a_killed_worker_mid_sweep_still_gives_the_full_identical_result(tiny_serial):
    client = st.local_client(2)
    pids = client.run(os.getpid)  # worker address -> pid
    killed = {}

    def killer():
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not killed:
            busy = [w for w, tasks in client.processing().items() if tasks]
            if busy:
                killed[busy[0]] = pids[busy[0]]
                os.kill(pids[busy[0]], signal.SIGKILL)
                return
            time.sleep(0.005)

    thread = threading.Thread(target=killer, daemon=True)
    try:
        thread.start()
        res = st.run_sweep(tiny_spec(), client=client, retries=3)
        thread.join(5.0)
    finally:
        client.close()
        client.cluster.close()
    assert killed, "no worker was killed mid-sweep"
    pid = next(iter(killed.values()))
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    assert len(res.computed) == 6
    assert res.dataset.identical(tiny_serial)


# ---------------------------------------------------------------------------------------------------------------
# arguments


@pytest.mark.parametrize("text, values", [("5:40:5", tuple(range(5, 45, 5))), ("10,20,35", (10, 20, 35)),
                                          ("30", (30,)), ("0:1:0.25", (0, 0.25, 0.5, 0.75, 1.0))])
def test_parse_speeds(text, values):
    assert st.parse_speeds(text) == pytest.approx(values)


@pytest.mark.parametrize("text", ["40:5:5", "5:40:0", "5:40", "a:b:c", "-5,10", "10,10", "20,10", "300", "",
                                  "5:40:-5", "nan"])
def test_parse_speeds_rejects(text):
    from segway_ocp.cli.common import UsageError

    with pytest.raises(UsageError, match="--speeds"):
        st.parse_speeds(text)


def test_parse_classes():
    assert st.parse_classes("A-H", transporter()) == tuple("ABCDEFGH")
    assert st.parse_classes("a-c,H", transporter()) == ("A", "B", "C", "H")
    assert st.parse_classes("A-H", paper()) == ("A", "D", "H")  # the seed's own table
    assert st.parse_classes(None, paper()) == ("A", "D", "H")
    from segway_ocp.cli.common import UsageError

    for bad in ("Z", "B", "E-G", "A-", "H-A"):
        with pytest.raises(UsageError, match="--classes"):
            st.parse_classes(bad, paper())


@pytest.mark.parametrize("changes, needle", [
    ({"controller": "magic"}, "controller = 'magic'"),
    ({"classes": ("A", "Q")}, "classes"),
    ({"speeds_kmh": (20.0, 10.0)}, "speeds_kmh"),
    ({"seeds": (1, 1)}, "seeds"),
    ({"dt": 0.01}, "dt"),
    ({"theta0_deg": 40.0}, "theta0_deg"),
    ({"settle_s": 2.9}, "settle_s"),
    ({"threshold": 1.0}, "threshold"),
])
def test_spec_rejects_bad_values(changes, needle):
    with pytest.raises(ValueError, match=needle):
        small_spec(**changes)


def test_unavailable_controller_is_reported(monkeypatch):
    monkeypatch.setattr(st, "_have", lambda module: False)
    with pytest.raises(st.ControllerUnavailable, match="segway_ocp.nmpc is not part of this installation"):
        st.run_sweep(small_spec(controller="nmpc"))
    assert st.default_controller() == "pd"


# ---------------------------------------------------------------------------------------------------------------
# command line


def test_help_exits_zero(capsys):
    with pytest.raises(SystemExit) as e:
        st.main(["--help"])
    assert e.value.code == 0
    assert "km/h" in capsys.readouterr().out


@pytest.mark.parametrize("argv, needle", [
    (["--speeds", "40:5:5"], "--speeds '40:5:5' is not allowed"),
    (["--classes", "Q"], "--classes 'Q' is not allowed"),
    (["--classes", "A-Z"], "--classes 'A-Z' is not allowed"),
    (["--problem", "paper", "--classes", "B"], "--classes 'B' is not allowed; expected classes of problem 'paper'"),
    (["--seeds", "0"], "--seeds 0 is not allowed"),
    (["--seeds", "100000"], "--seeds 100000 is not allowed; expected an integer in [1, 200]"),
    (["--seeds", "200", "--duration", "60"], "seeds x duration <= 4000 s per cell"),
    (["--duration", "-1"], "--duration -1 is not allowed"),
    (["--duration", "2", "--settle", "3"], "--settle 3 is not allowed"),
    (["--theta0", "45"], "--theta0 45 is not allowed"),
    (["--dt", "0.02"], "--dt 0.02 is not allowed"),
    (["--controller", "pid"], "argument --controller: invalid choice: 'pid'"),
    (["--problem", "nope"], "--problem:"),
    (["--workers", "0"], "--workers 0 is not allowed"),
    (["--frobnicate"], "unrecognized arguments: --frobnicate"),
])
def test_bad_arguments_exit_2_with_one_line(capsys, tmp_path, argv, needle):
    assert st.main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err


def test_unavailable_nmpc_exits_2(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(st, "_have", lambda module: False)
    assert st.main(["--controller", "nmpc", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--controller nmpc is not available" in err


def test_unreachable_scheduler_exits_2_quickly(capsys, tmp_path):
    t0 = time.monotonic()
    code = st.main(["--controller", "pd", "--classes", "A", "--speeds", "10", "--seeds", "1", "--duration", "2",
                    "--settle", "0", "--scheduler", "tcp://127.0.0.1:9", "--timeout", "1", "--out", str(tmp_path)])
    assert code == 2 and time.monotonic() - t0 < 30.0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot connect to the Dask scheduler at 'tcp://127.0.0.1:9'" in err


@pytest.mark.parametrize("problem, classes", [("transporter", "A,H"), ("paper", "A-H")])
def test_cli_writes_the_map_and_resumes(capsys, tmp_path, problem, classes):
    argv = ["--problem", problem, "--controller", "pd", "--classes", classes, "--speeds", "10,40", "--seeds", "2",
            "--duration", "1.5", "--settle", "0.5", "--out", str(tmp_path), "--json"]
    assert st.main(argv) == 0
    rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    n_classes = 2 if problem == "transporter" else 3
    assert rec["cells_computed"] == 2 * n_classes and rec["cells_resumed"] == 0
    assert len(rec["p_fall"]) == n_classes and len(rec["p_fall"][0]) == 2
    assert set(rec["critical_speed_kmh"]) == set(st.parse_classes(classes, paper() if problem == "paper"
                                                                   else transporter()))
    for f in rec["files"]:
        assert os.path.getsize(f) > 0
    ds = st.load_map(rec["files"][0])
    assert ds.sizes == {"class": n_classes, "speed": 2, "seed": 2}
    assert ds["speed"].attrs["units"] == "km/h"
    np.testing.assert_array_equal(ds["p_fall"].values, np.array(rec["p_fall"], dtype=float))
    assert st.main(argv) == 0
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again["cells_computed"] == 0 and again["cells_resumed"] == 2 * n_classes
    assert again["p_fall"] == rec["p_fall"] and again["a_v_mean"] == rec["a_v_mean"]


def test_cli_table_output(capsys, tmp_path):
    assert st.main(["--controller", "open", "--classes", "A", "--speeds", "10", "--seeds", "2", "--duration",
                    "1.5", "--settle", "0.5", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "P(fall) [%]" in out and "critical speed" in out
    assert re.search(r"^  A +100$", out, re.M)  # open loop: the inverted pendulum falls
