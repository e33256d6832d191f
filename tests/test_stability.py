"""Stability maps (segway_ocp.analysis.stability, .checkpoints, cli.stability): records against independent runs,
statistics, Dask, checkpoint identities and the failures a checkpoint folder can hold, the command line."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from segway_ocp import Road
from segway_ocp.results import writer_id
from segway_ocp.road import class_table
from segway_ocp import simulate as sim
from segway_ocp.analysis import checkpoints as ck
from segway_ocp.analysis import comfort
from segway_ocp.analysis import stability as st
from segway_ocp.analysis.stability_stats import Z95
from segway_ocp.cli import stability as cli_st
from segway_ocp.cli.common import UsageError
from segway_ocp.controllers import linear_feedback, pd_balance

from .problems import paper, transporter

SRC = Path(__file__).resolve().parents[1] / "src"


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


def scaled_road(spec, road_class, seed) -> Road:
    """The road of (class, seed), built here from the ISO 8608 class directly (not from the sweep's bank)."""
    return Road.iso8608(road_class, spec.road_length, seed=seed, problem=spec.problem)


def rest_start(v, theta0_deg):
    """SPEC section 3a's start, typed here: flat-road equilibrium plus the tilt."""
    return np.array([0.0, 0.0, math.radians(theta0_deg), v, 0.0, 0.0])


def static_force(problem) -> float:
    veh = problem.vehicle
    return (veh.m + veh.mw) * veh.g  # the tyre carries the whole weight at rest (SPEC section 2: k d0)


# ---------------------------------------------------------------------------------------------------------------
# body acceleration and per-run records


def test_body_acceleration_is_the_second_derivative_of_the_body_position():
    p = transporter()
    road = Road.sine(0.002, 3.0, 60.0)  # gentle: the tyre stays in contact, the motion is smooth
    v = 3.0
    x0 = np.array([0.0, road.height(0.0), math.radians(4.0), v, road.slope(0.0) * v, 0.0])
    res = sim.simulate(p, road, duration=2.0, speed=v, controller=pd_balance(p), x0=x0)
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
    res = sim.simulate(p, Road.flat(20.0), duration=0.5, speed=0.0, x0=rest_start(0.0, 0.0))
    np.testing.assert_allclose(st.body_acceleration(p, res), 0.0, atol=1e-9)
    assert st.static_load(p) == pytest.approx(static_force(p), rel=1e-12)


def test_run_record_fields_match_their_definitions():
    spec = small_spec(classes=("E",), speeds_kmh=(20.0,), seeds=(3,))
    v = 20.0 / 3.6
    res = sim.simulate(spec.problem, scaled_road(spec, "E", 3), duration=spec.duration, speed=v,
                       controller=pd_balance(spec.problem), x0=rest_start(v, 8.0))
    rec = st.run_record(spec, res)
    assert set(rec) == set(st.RUN_VARIABLES)
    assert rec["dlc"] == pytest.approx(np.std(res.F_c) / static_force(spec.problem), rel=1e-12)
    assert rec["flight_fraction"] == pytest.approx(np.mean(~res.contact))
    assert rec["max_abs_theta_deg"] == pytest.approx(np.max(np.abs(np.degrees(res.x[2]))), rel=1e-12)
    acc = st.body_acceleration(spec.problem, res)
    fs = 1.0 / (res.t[1] - res.t[0])
    assert rec["aw_z"] == comfort.weighted_rms(acc[1], fs, "Wk", discard_s=spec.settle_s)
    assert rec["aw_x"] == comfort.weighted_rms(acc[0], fs, "Wd", discard_s=spec.settle_s)
    assert rec["vdv_z"] == comfort.vdv(acc[1], fs, "Wk", discard_s=spec.settle_s)
    assert rec["mtvv_x"] == comfort.mtvv(acc[0], fs, "Wd", discard_s=spec.settle_s)
    assert rec["a_v"] == pytest.approx(math.hypot(rec["aw_x"], rec["aw_z"]))
    assert comfort.COMFORT_LABELS[rec["comfort_band"]] == comfort.comfort_band(rec["a_v"])
    assert rec["comfort_status"] == st.ComfortStatus.COMPUTED


@pytest.mark.parametrize("problem", [paper, transporter], ids=["vertical", "gradient"])
def test_the_batch_sees_each_class_as_its_own_iso_road(problem):
    """Scaled or not, the road a batch embeds for (class, seed) is that class's ISO 8608 road."""
    spec = small_spec(problem=problem(), classes=("A", "H"))
    for road_class in spec.classes:
        roads, scale = st.sweep_roads(spec, road_class)
        direct = scaled_road(spec, road_class, 2)
        np.testing.assert_allclose(scale * roads[2].heights, direct.heights, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(scale * roads[2].slopes, direct.slopes, rtol=1e-12, atol=1e-15)
    enveloped = "envelope_radius_m" in scaled_road(spec, "H", 2).meta
    assert enveloped == (spec.problem.contact.road_force == "gradient")
    # a linear road: one bank for every class, scaled by sqrt(Gd_H / Gd_A) = 2^(index difference)
    table = class_table(spec.problem)
    want = 1.0 if enveloped else math.sqrt(table["H"] / table["A"])
    assert st.sweep_roads(spec, "H")[1] == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("controller", ["lqr", "pd"])
def test_a_task_equals_plain_runs_of_simulate(controller):
    """Each record of a batched task against a plain ``simulate()`` of that run, its figures computed here."""
    from segway_ocp.lqr import design_lqr

    spec = tiny_spec(controller=controller, classes=("H",), speeds_kmh=(10.0, 40.0), seeds=(0, 2))
    L = spec.problem.vehicle.L
    for v_kmh in spec.speeds_kmh:
        got = st.run_task(spec, st.Task("H", v_kmh, spec.seeds))
        v = v_kmh / 3.6
        ctrl = (linear_feedback(design_lqr(spec.problem, v).K) if controller == "lqr"
                else pd_balance(spec.problem))
        for i, seed in enumerate(spec.seeds):
            res = sim.simulate(spec.problem, scaled_road(spec, "H", seed), duration=spec.duration, speed=v,
                               controller=ctrl, x0=rest_start(v, spec.theta0_deg))
            assert got["fell"][i] == res.fell and got["t_end_s"][i] == pytest.approx(res.t_end, abs=1e-12)
            th = np.degrees(res.x[2])
            assert got["max_abs_theta_deg"][i] == pytest.approx(np.max(np.abs(th)), rel=1e-9)
            assert got["rms_tau"][i] == pytest.approx(np.sqrt(np.mean(res.u[0] ** 2)), rel=1e-9)
            assert got["dlc"][i] == pytest.approx(np.std(res.F_c) / static_force(spec.problem), rel=1e-9)
            if not res.fell:
                # vertical body acceleration by central differences of the body height, Wk-weighted
                bz = res.x[1] + L * np.cos(res.x[2])
                fs = 1.0 / spec.dt
                az = np.gradient(np.gradient(bz, spec.dt), spec.dt)
                want = comfort.weighted_rms(az, fs, "Wk", discard_s=spec.settle_s)
                assert got["aw_z"][i] == pytest.approx(want, rel=0.05)


def _fast_nmpc_problem():
    p = transporter()
    return p.replace(nmpc=replace(p.nmpc, horizon=10))


def test_nmpc_cell_has_comfort_from_the_plant_at_its_own_step():
    """A short NMPC task (virtual machine, N = 10): its record against a direct ``run_nmpc`` and a 1 ms plant
    stepped here with the NMPC's held inputs."""
    from segway_ocp import nmpc

    spec = tiny_spec(problem=_fast_nmpc_problem(), controller="nmpc", classes=("C",), speeds_kmh=(20.0,),
                     seeds=(0,), duration=1.5, settle_s=0.5, theta0_deg=5.0, jit=False)
    tasks = st.plan_tasks(tiny_spec(controller="nmpc", jit=False))  # a cell per task, speed by speed
    assert [t.seeds for t in tasks] == [(0, 1, 2)] * 6 and [t.speed_kmh for t in tasks][:3] == [10.0, 10.0, 25.0]
    got = st.run_task(spec, st.Task("C", 20.0, (0,)))
    v = 20.0 / 3.6
    road = scaled_road(spec, "C", 0)
    direct = nmpc.run_nmpc(spec.problem, road, duration=spec.duration, speed=v, x0=rest_start(v, 5.0),
                           nmpc=nmpc.build_nmpc(spec.problem, v, mode="rti", jit=False), deadline=None,
                           plant_dt=spec.dt, jit=False)
    assert not direct.fell and got["fell"][0] == direct.fell
    assert got["max_abs_theta_deg"][0] == pytest.approx(np.max(np.abs(np.degrees(direct.x[2]))), rel=1e-9)
    # the plant at 1 ms, stepped one RK4 step at a time with the inputs held over each NMPC sample
    step = sim.plant_step(spec.problem, road, spec.dt, 1)
    n_plant = round(spec.problem.nmpc.dt / spec.dt)
    m = direct.x.shape[1] - 1
    X = np.zeros((6, m * n_plant + 1))
    X[:, 0] = direct.x[:, 0]
    U = np.repeat(direct.u[:, :m], n_plant, axis=1)
    for k in range(m * n_plant):
        X[:, k + 1] = np.asarray(step(X[:, k], U[:, k])).ravel()
    np.testing.assert_allclose(X[:, ::n_plant], direct.x, rtol=0, atol=1e-9 * (1 + np.abs(direct.x).max()))
    # the record's last sample keeps the last input (as every SimResult does)
    fine = SimpleNamespace(x=X, u=np.hstack([U, U[:, -1:]]), road=np.vstack([road.height(X[0]), road.slope(X[0])]))
    acc = st.body_acceleration(spec.problem, fine)
    want = comfort.weighted_rms(acc[1], 1.0 / spec.dt, "Wk", discard_s=spec.settle_s)
    assert got["comfort_status"][0] == st.ComfortStatus.COMPUTED
    assert math.isfinite(got["aw_z"][0]) and got["aw_z"][0] > 0
    assert got["aw_z"][0] == pytest.approx(want, rel=1e-6)


def test_the_plant_between_samples_of_a_long_sampled_run_matches_its_record():
    """A 10 s run at 50 Hz samples (PD, 20 plant steps per sample, as the NMPC's): ``plant_trajectory`` gives
    the 1 ms trajectory through every recorded sample, although the open-loop pendulum amplifies any rounding
    difference by exp(sqrt(g / L) t) ~ 1e15 over such a run; comfort from it, none from the 50 Hz record."""
    spec = tiny_spec(classes=("C",), speeds_kmh=(20.0,), seeds=(0,), duration=10.0, settle_s=3.0)
    v = 20.0 / 3.6
    road = scaled_road(spec, "C", 0)
    res = sim.simulate(spec.problem, road, duration=spec.duration, speed=v, dt=spec.dt, n_sub=20,
                       controller=pd_balance(spec.problem), x0=rest_start(v, 5.0))
    assert not res.fell and res.t[1] - res.t[0] == pytest.approx(0.02)
    fine = st.plant_trajectory(spec, road, res)
    assert fine is not None and fine.x.shape == (6, 10001) and fine.t[1] == pytest.approx(1e-3)
    np.testing.assert_allclose(fine.x[:, ::20], res.x, rtol=0, atol=1e-9 * (1 + np.abs(res.x).max()))
    assert st.run_record(spec, res)["comfort_status"] == st.ComfortStatus.LOW_RATE
    rec = st.run_record(spec, res, fine)
    assert rec["comfort_status"] == st.ComfortStatus.COMPUTED and rec["aw_z"] > 0


@pytest.mark.slow
def test_nmpc_sweep_at_the_default_horizon_has_comfort():
    spec = tiny_spec(controller="nmpc", classes=("A",), speeds_kmh=(20.0,), seeds=(0, 1), duration=2.0)
    ds = st.run_sweep(spec).dataset
    assert not ds["fell"].values.any()
    assert np.all(ds["max_abs_theta_deg"].values == pytest.approx(8.0, abs=0.5))
    assert np.all(np.isfinite(ds["aw_z"].values)) and np.all(ds["comfort_status"].values == 0)


def test_nmpc_plant_step_must_divide_the_sample_time(capsys, tmp_path):
    with pytest.raises(ValueError, match="dt = 0.003 is not allowed with controller 'nmpc'"):
        tiny_spec(controller="nmpc", dt=0.003)
    t0 = time.monotonic()
    assert cli_st.main(["--controller", "nmpc", "--dt", "0.003", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--dt 0.003 is not allowed with --controller nmpc" in err
    assert time.monotonic() - t0 < 10.0 and not any(tmp_path.iterdir())  # refused before any work


# ---------------------------------------------------------------------------------------------------------------
# statistics


def test_wilson_interval_known_values():
    z = Z95
    lo, hi = st.wilson_interval(0, 20)
    assert lo == 0.0 and hi == pytest.approx(z**2 / (20 + z**2))
    lo, hi = st.wilson_interval(10, 20)  # symmetric about 1/2
    assert lo + hi == pytest.approx(1.0)
    assert (lo, hi) == pytest.approx((0.2993, 0.7007), abs=1e-4)  # textbook value for 10/20
    lo, hi = st.wilson_interval(np.array([3, 20]), np.array([20, 20]))
    assert lo[0] < 0.15 < hi[0] and hi[1] == 1.0


def test_critical_speed_is_the_first_speed_above_threshold():
    p = np.array([[0.0, 0.0, 0.1, 0.0], [0.0, 0.05, 0.05, 0.06], [0.0, 0.0, 0.0, 0.0]])
    v = st.critical_speeds(p, [10, 20, 30, 40], 0.05)
    assert v[0] == 30 and v[1] == 40 and math.isnan(v[2])


def test_p_fall_grows_with_roughness(small_map):
    p = small_map["p_fall"].values  # classes A, E, H x speeds 5, 40 km/h
    assert np.all(np.diff(p, axis=0) >= 0)  # rougher: no fewer falls
    assert p[0].max() == 0.0 and p[-1].max() > 0
    assert math.isnan(small_map["critical_speed_kmh"].values[0])  # none on A
    lo, hi = small_map["p_fall_lo"].values, small_map["p_fall_hi"].values
    assert np.all((lo <= p) & (p <= hi))


def test_comfort_grows_with_roughness_and_falls_have_none(small_map):
    aw = small_map["aw_z_mean"].values
    finite = np.isfinite(aw).all(axis=0)
    assert np.all(np.diff(aw[:, finite], axis=0) > 0)
    fell = small_map["fell"].values
    assert fell.any()
    assert np.all(np.isnan(small_map["aw_z"].values[fell]))
    assert np.all(small_map["comfort_band"].values[fell] == -1)
    assert np.all(small_map["comfort_status"].values[fell] == st.ComfortStatus.FELL)
    assert np.all(small_map["comfort_status"].values[~fell] == st.ComfortStatus.COMPUTED)
    assert np.all(small_map["t_fall_s"].values[fell] < 3.0)
    assert np.all(np.isnan(small_map["t_fall_s"].values[~fell]))


def test_summary_csv_has_one_row_per_cell(small_map):
    lines = st.summary_csv(small_map).strip().splitlines()
    assert len(lines) == 1 + 3 * 2
    head = lines[0].split(",")
    assert head[:4] == ["class", "speed_kmh", "n_runs", "n_fell"]
    assert lines[1].startswith("A,5,8,0,0,")


# ---------------------------------------------------------------------------------------------------------------
# execution: resume, Dask, a killed worker, a remote scheduler


def test_resume_after_interruption_recomputes_nothing_finished(tmp_path, tiny_serial, monkeypatch):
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

    monkeypatch.setattr(st, "run_task", counting)
    res = st.run_sweep(spec, checkpoint=tmp_path)
    assert len(res.resumed) == stop_after and len(res.computed) == 6 - stop_after and res.messages == ()
    assert not set(ran) & set(res.resumed) and len(ran) == 6 - stop_after
    assert all(f.stat().st_mtime_ns == m for f, m in mtimes.items())  # finished cells untouched
    assert res.dataset.identical(tiny_serial)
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


@pytest.mark.slow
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


def _cli_argv(out, *extra):
    return ["--controller", "pd", "--classes", "A,H", "--speeds", "10,40", "--seeds", "2", "--duration", "1.5",
            "--settle", "0.5", "--theta0", "8", "--out", str(out), "--json", *extra]


def _last_json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_remote_scheduler_by_address_gives_the_in_process_map(capsys, tmp_path):
    import logging

    from distributed import LocalCluster

    assert cli_st.main(_cli_argv(tmp_path / "local")) == 0
    local = _last_json(capsys)
    # a scheduler on TCP with one worker thread in this process (it reuses this process's compiled code)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp://",
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        assert cluster.scheduler_address.startswith("tcp://")
        assert cli_st.main(_cli_argv(tmp_path / "remote", "--scheduler", cluster.scheduler_address)) == 0
    remote = _last_json(capsys)
    assert remote["scheduler"] == cluster.scheduler_address and remote["cells_computed"] == 4
    for k in ("p_fall", "a_v_mean", "aw_z_mean", "aw_x_mean", "critical_speed_kmh"):
        assert remote[k] == local[k], k


# ---------------------------------------------------------------------------------------------------------------
# checkpoints: every way a file can be wrong is reported in one line and its cell recomputed


def _checkpointed(tmp_path, spec=None):
    spec = spec or tiny_spec()
    st.run_sweep(spec, checkpoint=tmp_path)
    return spec, tmp_path / spec.key()


def test_corrupt_and_truncated_checkpoints_are_reported_and_recomputed(tmp_path, tiny_serial):
    spec, folder = _checkpointed(tmp_path)
    garbage, truncated = ck.cell_path(folder, "A", 10.0), ck.cell_path(folder, "H", 40.0)
    garbage.write_bytes(b"not a NetCDF file" * 100)
    data = truncated.read_bytes()
    truncated.write_bytes(data[:len(data) // 2])
    res = st.run_sweep(spec, checkpoint=tmp_path)
    assert sorted(res.computed) == [("A", 10.0), ("H", 40.0)] and len(res.resumed) == 4
    assert len(res.messages) == 2 and all("unreadable" in m and "\n" not in m for m in res.messages)
    assert {str(garbage), str(truncated)} == {m.split()[1] for m in res.messages}
    assert res.dataset.identical(tiny_serial)
    again = st.run_sweep(spec, checkpoint=tmp_path)  # rewritten: all valid now
    assert again.computed == () and again.messages == ()


def test_damaged_data_in_a_readable_checkpoint_is_not_used(tmp_path, tiny_serial):

    spec, folder = _checkpointed(tmp_path)
    path = ck.cell_path(folder, "H", 25.0)
    ds = ck.load_map(path)
    ds["max_abs_theta_deg"].values[0] += 1.0  # a flipped value, the file otherwise intact
    ck.write_netcdf_atomic(ds, path)
    res = st.run_sweep(spec, checkpoint=tmp_path)
    assert res.computed == (("H", 25.0),) and "does not match its digest" in res.messages[0]
    assert res.dataset.identical(tiny_serial)


def test_swapped_checkpoints_are_detected(tmp_path, tiny_serial):
    spec, folder = _checkpointed(tmp_path)
    a, h = ck.cell_path(folder, "A", 10.0), ck.cell_path(folder, "H", 40.0)
    tmp = folder / "swap"
    a.rename(tmp)
    h.rename(a)
    tmp.rename(h)
    res = st.run_sweep(spec, checkpoint=tmp_path)
    assert sorted(res.computed) == [("A", 10.0), ("H", 40.0)]
    assert any(f"{a} holds class H at 40.0 km/h, not class A at 10.0 km/h" in m for m in res.messages)
    assert res.dataset.identical(tiny_serial)


def test_speeds_that_agree_to_six_digits_have_their_own_checkpoints(tmp_path):
    speeds = (12.34561, 12.34564)
    spec, folder = _checkpointed(tmp_path, tiny_spec(classes=("H",), speeds_kmh=speeds))
    files = sorted(f.name for f in folder.glob("*.nc"))
    assert files == ["H_12.34561kmh.nc", "H_12.34564kmh.nc"]
    for v in speeds:
        assert ck.load_map(ck.cell_path(folder, "H", v)).attrs["speed_kmh"] == v
    res = st.run_sweep(spec, checkpoint=tmp_path)
    assert len(res.resumed) == 2 and res.messages == ()
    # the second speed's file copied over the first is another cell, not data
    shutil.copy(ck.cell_path(folder, "H", speeds[1]), ck.cell_path(folder, "H", speeds[0]))
    res = st.run_sweep(spec, checkpoint=tmp_path)
    assert res.computed == (("H", speeds[0]),) and "holds class H at 12.34564 km/h" in res.messages[0]


def test_a_code_change_makes_checkpoints_stale(tmp_path, monkeypatch):
    import segway_ocp

    spec, folder = _checkpointed(tmp_path, tiny_spec(classes=("A",), speeds_kmh=(10.0,)))
    monkeypatch.setattr(segway_ocp, "__version__", segway_ocp.__version__ + ".post1")
    upgraded = tiny_spec(classes=("A",), speeds_kmh=(10.0,))
    assert upgraded.key() != spec.key()
    assert st.run_sweep(upgraded, checkpoint=tmp_path).computed == (("A", 10.0),)
    monkeypatch.undo()
    monkeypatch.setattr(ck, "code_digest", lambda controller: "edited source")
    edited = tiny_spec(classes=("A",), speeds_kmh=(10.0,))
    assert edited.key() not in (spec.key(), upgraded.key())
    # an old cell copied into the new code's folder is refused by the key it records
    (tmp_path / edited.key()).mkdir()
    shutil.copy(ck.cell_path(folder, "A", 10.0), ck.cell_path(tmp_path / edited.key(), "A", 10.0))
    res = st.run_sweep(edited, checkpoint=tmp_path)
    assert res.computed == (("A", 10.0),) and "computed by other code or settings" in res.messages[0]


def test_a_folder_in_place_of_a_checkpoint_loses_nothing(tmp_path, tiny_serial, capsys):
    spec, folder = _checkpointed(tmp_path)
    path = ck.cell_path(folder, "H", 25.0)
    path.unlink()
    path.mkdir()
    (path / "x").write_text("someone's file")
    res = st.run_sweep(spec, checkpoint=tmp_path)
    assert res.computed == (("H", 25.0),) and len(res.messages) == 2
    assert "is not a file" in res.messages[0] and "could not be written" in res.messages[1]
    assert res.dataset.identical(tiny_serial) and (path / "x").read_text() == "someone's file"
    # the command line: exit 0, the map written, one line per problem on stderr
    out = tmp_path / "cli"
    assert cli_st.main(_cli_argv(out)) == 0
    rec = _last_json(capsys)
    cell = ck.cell_path(out / "checkpoints" / rec["key"], "A", 10.0)
    cell.unlink()
    cell.mkdir()
    assert cli_st.main(_cli_argv(out)) == 0
    captured = capsys.readouterr()
    again = json.loads(captured.out.strip().splitlines()[-1])
    assert again["cells_computed"] == 1 and again["p_fall"] == rec["p_fall"] and len(again["messages"]) == 2
    assert captured.err.count("\n") == 2 and "Traceback" not in captured.err
    assert all(os.path.getsize(f) > 0 for f in again["files"])


def test_stale_temporaries_of_killed_writers_are_removed(tmp_path):
    spec = tiny_spec(classes=("A",), speeds_kmh=(10.0,))
    folder = tmp_path / spec.key()
    folder.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = writer_id()[0]  # as temporary names carry it
    stale = folder / f".A_10.0kmh.nc.{host}.{dead.pid}.k3j4.tmp"
    live = folder / f".A_25.0kmh.nc.{host}.{os.getpid()}.x9y8.tmp"
    for f in (stale, live):
        f.write_bytes(b"partial")
    res = st.run_sweep(spec, checkpoint=tmp_path)
    assert not stale.exists() and live.exists()
    assert res.messages == (f"removed {stale}, a temporary file left by an interrupted checkpoint write",)
    # the command line also cleans the output folder of its own killed map writes
    out = tmp_path / "cli"
    out.mkdir()
    old_map = out / f".transporter_pd.nc.{host}.{dead.pid}.q1w2.tmp"
    old_map.write_bytes(b"partial")
    assert cli_st.main(_cli_argv(out, "--classes", "A", "--speeds", "10", "--seeds", "1")) == 0
    assert not old_map.exists()


def test_an_interrupted_write_leaves_no_temporary_file(tmp_path, monkeypatch):
    import xarray as xr

    def interrupted(self, *args, **kwargs):
        Path(args[0]).write_bytes(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(xr.Dataset, "to_netcdf", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ck.write_netcdf_atomic(xr.Dataset({"a": ("x", np.zeros(3))}), tmp_path / "cell.nc")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("scheduler", [[], pytest.param(["--scheduler", "local", "--workers", "1"], marks=pytest.mark.slow)],
                         ids=["in-process", "local"])
def test_ctrl_c_exits_130_in_one_line_and_keeps_the_checkpoints(tmp_path, scheduler):
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "segway_ocp.stability", "--controller", "pd", "--classes", "A-H", "--speeds",
            "5:40:5", "--seeds", "2", "--duration", "2", "--settle", "0.5", "--out", str(out), *scheduler]
    env = dict(os.environ, PYTHONPATH=str(SRC))
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline and not list(out.glob("checkpoints/*/*.nc")):
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep ended before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert err.count("\n") == 1 and "interrupted" in err and "Traceback" not in err
    assert list(out.glob("checkpoints/*/*.nc")) and not list(out.rglob("*.tmp"))
    assert not list(out.glob("transporter_*"))  # no map of a sweep that did not finish


# ---------------------------------------------------------------------------------------------------------------
# arguments and the command line


@pytest.mark.parametrize("text, values", [("5:40:5", tuple(range(5, 45, 5))), ("10,20,35", (10, 20, 35)),
                                          ("30", (30,)), ("0:1:0.25", (0, 0.25, 0.5, 0.75, 1.0))])
def test_parse_speeds(text, values):
    assert cli_st.parse_speeds(text) == pytest.approx(values)


@pytest.mark.parametrize("text", ["40:5:5", "5:40:0", "5:40", "a:b:c", "-5,10", "10,10", "20,10", "300", "",
                                  "5:40:-5", "nan"])
def test_parse_speeds_rejects(text):
    with pytest.raises(UsageError, match="--speeds"):
        cli_st.parse_speeds(text)


def test_parse_classes():
    assert cli_st.parse_classes("A-H", transporter()) == tuple("ABCDEFGH")
    assert cli_st.parse_classes("a-c,H", transporter()) == ("A", "B", "C", "H")
    assert cli_st.parse_classes("A-H", paper()) == ("A", "D", "H")  # the seed's own table
    assert cli_st.parse_classes(None, paper()) == ("A", "D", "H")
    for bad in ("Z", "B", "E-G", "A-", "H-A"):
        with pytest.raises(UsageError, match="--classes"):
            cli_st.parse_classes(bad, paper())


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


@pytest.mark.parametrize("argv, needle", [
    (["--classes", "A-Z"], "--classes 'A-Z' is not allowed"),
    (["--seeds", "100000"], "--seeds 100000 is not allowed; expected an integer in [1, 200]"),
    (["--seeds", "200", "--duration", "60"], "seeds x duration <= 4000 s per cell"),
    (["--duration", "2", "--settle", "3"], "--settle 3 is not allowed"),
    (["--theta0", "45"], "--theta0 45 is not allowed"),
])
def test_sweep_specific_bad_arguments(capsys, tmp_path, argv, needle):
    assert cli_st.main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err


def test_out_that_is_a_file_exits_2_before_any_work(capsys, tmp_path):
    target = tmp_path / "taken"
    target.write_text("a file")
    assert cli_st.main(_cli_argv(target)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--out '{target}' is not allowed" in err
    assert target.read_text() == "a file"


def test_unreachable_scheduler_exits_2_quickly(capsys, tmp_path):
    t0 = time.monotonic()
    code = cli_st.main(["--controller", "pd", "--classes", "A", "--speeds", "10", "--seeds", "1", "--duration",
                        "2", "--settle", "0", "--scheduler", "tcp://127.0.0.1:9", "--timeout", "1", "--out",
                        str(tmp_path)])
    assert code == 2 and time.monotonic() - t0 < 30.0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot connect to the Dask scheduler at 'tcp://127.0.0.1:9'" in err


@pytest.mark.parametrize("problem, classes", [("transporter", "A,H"), ("paper", "A-H")])
def test_cli_writes_the_map_and_resumes(capsys, tmp_path, problem, classes):
    argv = ["--problem", problem, "--controller", "pd", "--classes", classes, "--speeds", "10,40", "--seeds", "2",
            "--duration", "1.5", "--settle", "0.5", "--out", str(tmp_path), "--json"]
    assert cli_st.main(argv) == 0
    rec = _last_json(capsys)
    n_classes = 2 if problem == "transporter" else 3
    assert rec["cells_computed"] == 2 * n_classes and rec["cells_resumed"] == 0
    assert len(rec["p_fall"]) == n_classes and len(rec["p_fall"][0]) == 2
    assert set(rec["critical_speed_kmh"]) == set(cli_st.parse_classes(classes, paper() if problem == "paper"
                                                                       else transporter()))
    for f in rec["files"]:
        assert os.path.getsize(f) > 0
    ds = ck.load_map(rec["files"][0])
    assert ds.sizes == {"class": n_classes, "speed": 2, "seed": 2}
    assert ds["speed"].attrs["units"] == "km/h"
    np.testing.assert_array_equal(ds["p_fall"].values, np.array(rec["p_fall"], dtype=float))
    assert cli_st.main(argv) == 0
    again = _last_json(capsys)
    assert again["cells_computed"] == 0 and again["cells_resumed"] == 2 * n_classes
    assert again["p_fall"] == rec["p_fall"] and again["a_v_mean"] == rec["a_v_mean"]


def test_a_resumed_map_says_what_it_read_and_counts_only_what_it_runs(capsys, tmp_path):
    """Cause: a rerun whose cells were all on disk said "progress: 12 of 12 simulated s (100 %)" though it ran
    nothing, and one with some cells on disk counted them as simulated. Now it says how many cells it read from
    the checkpoints, and progress counts only the runs of the cells it runs (here 2 seeds x 1.5 s a cell)."""
    argv = _cli_argv(tmp_path)[:-1]  # without --json: the progress lines
    assert cli_st.main(argv) == 0
    err = capsys.readouterr().err.splitlines()
    assert err[-1] == "progress: 12 of 12 simulated s (100 %)" and not any("checkpoints" in x for x in err), err
    assert cli_st.main(argv) == 0
    assert capsys.readouterr().err.splitlines() == [
        f"{cli_st.PROG}: 4 of 4 cells read from the checkpoints; nothing to run"]
    assert cli_st.main(argv + ["--json"]) == 0  # the record says it: stderr quiet, as it is of progress
    assert _last_json(capsys)["cells_resumed"] == 4 and capsys.readouterr().err == ""
    sorted((tmp_path / "checkpoints").glob("*/H_*.nc"))[0].unlink()
    assert cli_st.main(argv) == 0
    out, err = capsys.readouterr()
    err = err.splitlines()
    assert err[0] == f"{cli_st.PROG}: 3 of 4 cells read from the checkpoints; 1 to run", err
    assert err[-1] == "progress: 3 of 3 simulated s (100 %)" and all(" of 3 simulated s " in x for x in err[1:])
    assert "cells computed 1, resumed 3" in out


def test_sweep_progress_counts_the_runs_simulated_over_controllers(tmp_path):
    """``run_maps``: ``progress`` rises over the runs simulated only (one cell of 3 seeds x 1.5 s here, not the
    18 s of both maps), never back; ``on_plan`` says per controller how many cells were read from checkpoints."""
    from segway_ocp.analysis.stability_compare import run_maps

    spec = tiny_spec(classes=("H",), speeds_kmh=(25.0, 40.0), jit=False)
    first = run_maps(spec, ["pd", "open"], checkpoint=tmp_path)
    missing = ck.cell_path(tmp_path / replace(spec, controller="pd").key(), "H", 40.0)
    missing.unlink()
    done = []
    again = run_maps(spec, ["pd", "open"], checkpoint=tmp_path, progress=done.append)
    assert done and done[-1] == pytest.approx(4.5) and done == sorted(done) and max(done) <= 4.5 + 1e-9, done
    assert again.dataset.identical(first.dataset)
    missing.unlink()
    plans = []
    run_maps(spec, ["pd", "open"], checkpoint=tmp_path, on_plan=lambda *a: plans.append(a))
    assert plans == [("pd", 1, 2), ("open", 2, 2)]
    from segway_ocp.analysis.stability_compare import run_seconds

    assert run_seconds(spec, first) == 4 * 4.5 and run_seconds(spec, again) == 4.5


def test_sweeps_of_other_classes_into_one_folder_keep_their_own_outputs(capsys, tmp_path):
    argv = ["--controller", "pd", "--speeds", "10", "--seeds", "1", "--duration", "1.5", "--settle", "0.5",
            "--out", str(tmp_path), "--json"]
    assert cli_st.main(argv + ["--classes", "A-B"]) == 0
    first = _last_json(capsys)
    assert cli_st.main(argv + ["--classes", "G-H"]) == 0
    second = _last_json(capsys)
    assert not set(first["files"]) & set(second["files"])
    assert "_classes-A-B_" in first["files"][0] and "_classes-G-H_" in second["files"][0]
    assert list(ck.load_map(first["files"][0])["class"].values) == ["A", "B"]
    assert list(ck.load_map(second["files"][0])["class"].values) == ["G", "H"]


def test_fresh_recomputes_without_deleting(capsys, tmp_path):
    argv = _cli_argv(tmp_path)
    assert cli_st.main(argv) == 0
    rec = _last_json(capsys)
    cells = sorted((tmp_path / "checkpoints" / rec["key"]).glob("*.nc"))
    assert len(cells) == 4
    assert cli_st.main(argv + ["--fresh"]) == 0
    fresh = _last_json(capsys)
    assert fresh["cells_computed"] == 4 and fresh["cells_resumed"] == 0 and fresh["p_fall"] == rec["p_fall"]
    assert sorted((tmp_path / "checkpoints" / rec["key"]).glob("*.nc")) == cells


def test_cli_table_output(capsys, tmp_path):
    assert cli_st.main(["--controller", "open", "--classes", "A", "--speeds", "10", "--seeds", "2", "--duration",
                        "1.5", "--settle", "0.5", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "P(fall) [%]" in out and "critical speed" in out
    assert re.search(r"^  A +100$", out, re.M)  # open loop: the inverted pendulum falls


# ---------------------------------------------------------------------------------------------------------------
# maps of several controllers, the NMPC without preview


def test_maps_of_several_controllers_equal_their_own_sweeps(tmp_path):
    """``run_maps``: each controller's slice is its own sweep (same roads, seeds), the differences are the
    differences, and a rerun resumes every (controller, class, speed) cell."""
    from segway_ocp.analysis.stability_compare import run_maps

    spec = tiny_spec(classes=("H",), speeds_kmh=(25.0, 40.0), jit=False)
    cmp = run_maps(spec, ["pd", "open"], checkpoint=tmp_path)
    ds = cmp.dataset
    assert list(ds["controller"].values) == ["pd", "open"] and ds["fell"].dims == ("controller", "class", "speed",
                                                                                     "seed")
    for c in ("pd", "open"):
        own = st.run_sweep(replace(spec, controller=c)).dataset
        np.testing.assert_array_equal(ds["max_abs_theta_deg"].sel(controller=c).values, own["max_abs_theta_deg"].values)
        np.testing.assert_array_equal(ds["p_fall"].sel(controller=c).values, own["p_fall"].values)
    assert ds["p_fall"].sel(controller="open").values.min() == 1.0  # no input: the tilt falls
    np.testing.assert_array_equal(ds["p_fall_minus_ref"].sel(controller="open").values,
                                  ds["p_fall"].sel(controller="open").values - ds["p_fall"].sel(controller="pd").values)
    again = run_maps(spec, ["pd", "open"], checkpoint=tmp_path)
    assert all(len(r.computed) == 0 and len(r.resumed) == 2 for r in again.results.values())
    path = tmp_path / "m.nc"
    ck.write_netcdf_atomic(ds, path)
    back = ck.load_map(path)
    assert list(back["controller"].values) == ["pd", "open"]


def test_the_nmpc_preview_reads_the_road_ahead_or_the_height_under_the_wheel():
    """The NMPC's preview Function on the table: with the flag 1 the road's heights and slopes along
    s = x + v t_i (``Road.height``/``slope``), with 0 the height under the wheel everywhere and no slope."""
    from segway_ocp.loop import road_table
    from segway_ocp.nmpc import NMPCOptions, build_nmpc
    from segway_ocp.nmpc.controller import _preview

    p = _fast_nmpc_problem()
    nm = build_nmpc(p, 5.0, options=NMPCOptions.from_problem(p, jit=False))
    road = Road.sine(0.05, 3.0, 60.0)
    tab = road_table([road])
    pv = _preview(nm, tab.capacity)
    s = 7.3 + 5.0 * nm.preview_times()
    for flag in (1.0, 0.0):
        got = np.asarray(pv(7.3, [5.0, 0.0, 1.0, 0.0, flag, 0.0], tab.table[:, 0], tab.grid))
        want = np.vstack([road.height(s), road.slope(s)]) if flag else np.vstack(
            [np.full(s.size, road.height(s[:1])[0]), np.zeros(s.size)])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_nmpc_without_preview_rides_the_real_road():
    """``nmpc-nopreview``: the record's road and tyre force are the plant's road's; the preview differs (the
    run differs from ``nmpc``'s); its comfort comes from the plant at every step."""
    from segway_ocp.analysis import stability_loop as sl
    from segway_ocp.controllers import Run
    from segway_ocp.loop import road_table
    from segway_ocp.sample import assemble

    spec = tiny_spec(problem=_fast_nmpc_problem(), controller="nmpc-nopreview", classes=("F",),
                     speeds_kmh=(20.0,), seeds=(0,), duration=1.5, settle_s=0.5, theta0_deg=5.0, jit=False)
    road = scaled_road(spec, "F", 0)
    tab = road_table([road])
    run = Run(speed=20 / 3.6, theta0=math.radians(5.0))
    runs = {}
    for name in ("nmpc-nopreview", "nmpc"):
        loop = sl.loop_for(replace(spec, controller=name), tab.capacity, 20 / 3.6)
        runs[name] = assemble(loop, tab, loop.run(tab, [run], duration=1.5), 0, 1.5)
    res = runs["nmpc-nopreview"]
    np.testing.assert_allclose(res.road[0], road.height(res.x[0]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.road[1], road.slope(res.x[0]), rtol=0, atol=1e-9)
    assert np.max(np.abs(res.x - runs["nmpc"].x)) > 1e-6
    assert np.all(res.F_c >= 0) and (res.F_c > 0).mean() > 0.5
    rec = st.run_task(spec, st.Task("F", 20.0, (0,)))
    assert rec["comfort_status"][0] == st.ComfortStatus.COMPUTED and rec["aw_z"][0] > 0


def test_cli_controller_list_is_checked(capsys, tmp_path):
    assert cli_st.main(["--controller", "lqr,mpc", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--controller 'lqr,mpc' is not allowed" in err
    assert cli_st.main(["--controller", "lqr,nmpc", "--dt", "0.003", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--dt 0.003 is not allowed with --controller nmpc" in err
