"""The EKF inside the one closed-loop sample (issue 20, item 2): the controller acts on the estimate, the noise
comes from the run's seed, the filter finds the gyro's bias, and an ideal loop is untouched by all of it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from segway_ocp import load_problem, registry
from segway_ocp.controllers import Run
from segway_ocp.estimator import measure_plant
from segway_ocp.loop import road_table
from segway_ocp.road import Road
from segway_ocp.sample import build_loop
from segway_ocp.sensors import imu, load_sensing, noise_stream

V = 15 / 3.6


@pytest.fixture(scope="module")
def setup():
    p = load_problem("transporter")
    s = load_sensing("default")
    tab = road_table([Road.iso8608("C", 120.0, seed=1)])
    ctrl = registry.make("lqr", p, V)
    sensed = build_loop(p, ctrl, capacity=tab.capacity, sensing=s, fall=p.limits.fall_angle)
    ideal = build_loop(p, ctrl, capacity=tab.capacity, fall=p.limits.fall_angle)
    return p, s, tab, sensed, ideal


def test_an_ideal_loop_ignores_the_noise_seed_and_has_no_filter(setup):
    """Without sensing the seed draws nothing: two seeds give the same trajectory bit for bit, the loop state is
    the plant's, alive, the inputs and the controller's (no filter rows) and there is no estimate among the
    outputs — catches noise or a filter leaking into the ideal loop that every earlier result ran on."""
    p, _, tab, _, ideal = setup
    a = ideal.run(tab, [Run(speed=V, theta0=0.05, seed=0)], duration=3.0)
    b = ideal.run(tab, [Run(speed=V, theta0=0.05, seed=7)], duration=3.0)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert ideal.n_s == ideal.s_base + ideal.controller.z0.size and ideal.n_w == 3
    assert "x_hat" not in a.outputs and ideal.sensing is None


def test_same_seed_same_run_another_seed_another_noise(setup):
    """With sensing a run is a function of its inputs: the same seed twice gives the same trajectory bit for bit
    (threads and load never enter), another seed another trajectory, as the noise differs."""
    _, _, tab, sensed, _ = setup
    runs = [Run(speed=V, theta0=0.05, seed=3), Run(speed=V, theta0=0.05, seed=3), Run(speed=V, theta0=0.05, seed=4)]
    b = sensed.run(tab, runs, duration=3.0, threads=2)
    assert np.array_equal(b.x[0], b.x[1]) and np.array_equal(b.u[0], b.u[1])
    assert np.max(np.abs(b.x[0] - b.x[2])) > 1e-6


def test_the_controller_acts_on_the_estimate_not_on_the_state(setup):
    """The sensed loop's estimate differs from the state (noise, bias) but follows it: on class C at 15 km/h the
    pitch estimate's RMS error is below 0.5 deg and not zero, and the inputs differ from the ideal loop's — catches
    a controller that still reads the exact state, and a filter that lost the vehicle."""
    _, _, tab, sensed, ideal = setup
    run = Run(speed=V, theta0=0.05, seed=2)
    b, a = sensed.run(tab, [run], duration=5.0), ideal.run(tab, [run], duration=5.0)
    m = int(b.samples[0])
    err = b.outputs["x_hat"][0][:, :m] - b.x[0, :, :m]
    rms_deg = math.degrees(float(np.sqrt(np.mean(err[2] ** 2))))
    assert 1e-4 < rms_deg < 0.5
    assert np.max(np.abs(b.u[0] - a.u[0])) > 1e-3


def test_the_filter_finds_the_gyro_bias_within_ten_seconds(setup):
    """The gyro's turn-on bias (drawn per seed, 0.4-1.2 deg/s on seeds 0-5) is estimated on a flat road at
    15 km/h: after 10 s the estimate is within 10 % of the bias (the true bias read from ``noise_stream``)."""
    p, s, tab, sensed, _ = setup
    b = sensed.run(tab, [Run(speed=V, seed=k, scale=0.0) for k in range(6)], duration=10.0)
    for k in range(6):
        true = noise_stream(k, 10_000, 1e-3, s)["gyro_bias"]
        est = b.outputs["gyro_bias_hat"][k][0]
        assert abs(est[-1] - true[-1]) < 0.1 * abs(true[0]), k


def test_the_sensors_read_the_imu_plus_the_noise_clipped_at_their_ranges(setup):
    """``measure_plant`` is ``sensors.imu`` (and the encoder's relative rate xdot/r - thetadot) plus the noise,
    each channel clipped at its range: a reading beyond the gyro's range is the range."""
    p, s, _, _, _ = setup
    x = np.array([1.0, -p.vehicle.static_deflection, 0.1, V, 0.02, 0.3])
    u, rd, noise = np.array([5.0, -3.0]), np.array([0.0, 0.01]), np.array([0.01, 0.2, -0.1, 0.5])
    z = np.array(measure_plant(p, s)(x, u, rd, noise)).ravel()
    g, f = imu(p, s.accelerometer.height)(x, u, rd)
    want = np.concatenate([[float(g)], np.array(f).ravel(), [x[3] / p.vehicle.r - x[5]]]) + noise
    np.testing.assert_allclose(z, want, rtol=0, atol=1e-12)
    big = np.array(measure_plant(p, s)(x, u, rd, [100.0, 0, 0, 0])).ravel()
    assert big[0] == pytest.approx(s.gyro.range, abs=1e-12)


@pytest.mark.parametrize("job, argv, words", [
    ("lqr", ["--sensing", "nope"], ["--sensing", "'nope'", "ideal, ", "default"]),
    ("simulate", ["--sensing", "default", "--integrator", "cvodes"], ["--sensing default", "--integrator rk4"]),
    ("nmpc", ["--sensing", "default", "--horizon", "1"], ["--horizon", "[2, 400]"]),
    ("stability", ["--sensing", "missing.toml"], ["--sensing", "no such file"]),
    ("stability", ["--road", "curb", "--noise-seed", "3"], ["--noise-seed 3", "without --sensing"]),
    ("stability", ["--road", "curb", "--sensing", "ideal,default"], ["--sensing ideal,default", "one sensor set"]),
])
def test_a_bad_sensing_flag_is_refused_in_one_line(job, argv, words, tmp_path, capsys):
    """Each job refuses a sensor set it cannot run with status 2 and one line naming the flag and what is
    allowed, before any work (no output folder content)."""
    import importlib

    main = importlib.import_module(f"segway_ocp.cli.{job}").main
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(w in err[0] for w in words), err
    assert not any((tmp_path / "o").glob("*"))


def test_the_scan_is_the_road_plus_its_noise_with_its_dropouts(setup):
    """``scanned_road`` without dropouts: at the scan points the heights minus the road's have the scanner's
    noise (standard deviation within 5 % of 5 mm, mean within 3 standard errors of 0); the same seed gives the
    same scan, another seed another."""
    import dataclasses

    from segway_ocp.sensors import scanned_road

    _, s, tab, _, _ = setup
    road = tab.roads[0]
    sc = dataclasses.replace(s.scanner, dropout=0.0)
    clean = scanned_road(road, 1.0, 5, dataclasses.replace(s, scanner=sc))
    n = int(round(road.s[-1] / sc.spacing))
    pts = np.arange(n) * (road.s[-1] / n)
    err = np.asarray(clean.height(pts)) - np.asarray(road.height(pts))
    assert abs(np.std(err) / sc.noise - 1) < 0.05 and abs(np.mean(err)) < 3 * sc.noise / math.sqrt(n)
    a, b, c = (scanned_road(road, 1.0, k, s) for k in (5, 5, 6))
    assert np.array_equal(a.heights, b.heights) and not np.array_equal(a.heights, c.heights)


def test_the_preview_ends_at_the_scanner_reach_and_holds_the_last_height_flat():
    """With ``preview_reach`` R the NMPC's preview equals the unlimited one at the points within R of the wheel,
    and beyond R holds the height at R with slope 0; ``scanner_reach`` is the range less speed x latency."""
    import casadi as ca

    from segway_ocp.nmpc import NMPCOptions, build_nmpc
    from segway_ocp.nmpc.controller import _preview
    from segway_ocp.sensors import scanner_reach

    p = load_problem("transporter")
    s = load_sensing("default")
    R = scanner_reach(s, V)
    assert R == pytest.approx(s.scanner.range - V * s.scanner.latency, abs=1e-12)
    tab = road_table([Road.iso8608("F", 200.0, seed=2)])
    opts = NMPCOptions.from_problem(p, jit=False)
    full = build_nmpc(p, V, options=opts)
    cut = build_nmpc(p, V, options=opts.replace(preview_reach=R))
    th = np.array([V, 0.0, 1.0, 0.0, 1.0, 0.0])
    args = (12.0, th, tab.table[:, 0], tab.grid)
    a = np.array(_preview(full, tab.capacity)(*args))
    b = np.array(_preview(cut, tab.capacity)(*args))
    ahead = V * np.asarray(full.preview_times())
    inside = ahead <= R
    assert inside.any() and (~inside).any()
    np.testing.assert_allclose(b[:, inside], a[:, inside], rtol=0, atol=1e-15)
    np.testing.assert_allclose(b[0, ~inside], float(tab.roads[0].height(12.0 + R)), rtol=0, atol=1e-12)
    assert np.all(b[1, ~inside] == 0.0)


def test_a_map_with_two_sensor_sets_stacks_them_along_sensing(tmp_path, capsys):
    """``stability --sensing ideal,default``: one NetCDF with a ``sensing`` dimension whose ideal map equals the
    map run alone with ``--sensing ideal`` (every run variable, bit for bit), and whose sensed map differs and
    carries the filter's figures (``nis_mean``, ``theta_estimate_rms_deg``; NaN ideal)."""
    import glob

    import xarray as xr

    from segway_ocp.cli import stability as cli_stability

    common = ["--problem", "transporter", "--controller", "lqr", "--classes", "F", "--speeds", "15", "--seeds", "2",
              "--duration", "2", "--settle", "0.5", "--json"]
    assert cli_stability.main([*common, "--sensing", "ideal,default", "--out", str(tmp_path / "both")]) == 0
    assert cli_stability.main([*common, "--out", str(tmp_path / "one")]) == 0
    capsys.readouterr()
    both = xr.open_dataset(glob.glob(str(tmp_path / "both" / "*.nc"))[0])
    one = xr.open_dataset(glob.glob(str(tmp_path / "one" / "*.nc"))[0])
    assert list(both["sensing"].values) == ["ideal", "default"]
    for v in [v for v in one.data_vars if "seed" in one[v].dims]:
        np.testing.assert_array_equal(both[v].sel(sensing="ideal").values, one[v].values)
    assert not np.array_equal(both["max_abs_theta_deg"].sel(sensing="default").values,
                              one["max_abs_theta_deg"].values)
    # the filter's figures: NaN where nothing was estimated, finite and positive where the controller was sensed
    assert np.all(np.isnan(both["nis_mean"].sel(sensing="ideal").values))
    sensed = both["theta_estimate_rms_deg"].sel(sensing="default").values
    assert np.all(np.isfinite(sensed) & (sensed > 0))


def test_a_map_with_one_sample_of_delay_is_the_loop_run_with_that_delay(tmp_path, capsys):
    """``stability --compute-delay 1``: each run equals the closed loop run directly with ``delay=1`` (the same
    rule in every driver: max |theta| of every seed to 1e-12), differs from the map without delay, and is named
    apart; ``--compute-delay 2`` is refused in one line."""
    import glob

    import xarray as xr

    from segway_ocp.analysis.stability import SweepSpec, sweep_table
    from segway_ocp.analysis.stability_loop import loop_for
    from segway_ocp.cli import stability as cli_stability

    common = ["--problem", "transporter", "--controller", "lqr", "--classes", "F", "--speeds", "20", "--seeds", "3",
              "--duration", "3", "--settle", "0.5", "--json"]
    for d in ("0", "1"):
        assert cli_stability.main([*common, "--compute-delay", d, "--out", str(tmp_path / d)]) == 0
    assert cli_stability.main([*common, "--compute-delay", "2", "--out", str(tmp_path / "2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--compute-delay" in err[0]
    files = [glob.glob(str(tmp_path / d / "*.nc"))[0] for d in ("0", "1")]
    assert "delay-1" in files[1] and "delay" not in files[0]
    m0, m1 = (xr.open_dataset(f)["max_abs_theta_deg"].values.ravel() for f in files)
    assert np.max(np.abs(m1 - m0)) > 1e-6
    p = load_problem("transporter")
    spec = SweepSpec(problem=p, controller="lqr", classes=("F",), speeds_kmh=(20.0,), seeds=(0, 1, 2),
                     duration=3.0, settle_s=0.5, compute_delay=1)
    tab, where = sweep_table(spec, ["F"])
    loop = loop_for(spec, tab.capacity, 20 / 3.6)
    runs = [Run(speed=20 / 3.6, theta0=math.radians(5.0), road=where[("F", s)][0], scale=where[("F", s)][1], seed=s)
            for s in range(3)]
    b = loop.run(tab, runs, duration=3.0, delay=1)
    direct = [math.degrees(np.max(np.abs(b.x[i, 2, :int(b.samples[i]) + 1]))) for i in range(3)]
    np.testing.assert_allclose(m1, direct, rtol=0, atol=1e-12)


def test_the_ride_height_makes_the_wheel_height_observable_in_flight():
    """On class F at 20 km/h the wheel is in the air most of the time, where an IMU cannot see its height: with
    the default sensors the filter's height error grows to centimetres; with the scanner's ride height at 50 Hz
    (``ride_height.toml``) its RMS stays under 5 mm on every one of four seeds (1.5-3.9 mm measured) and its NIS
    mean in [1.5, 6] (2.2-4.1: at or under the 4 measurements' chi-square mean, the accelerometer's model-error
    term making it conservative), while without it the height error is over twice as large (6-24 mm) and the
    NIS mean exceeds 8 on some seed (7.5-34: the filter lost the vertical state in flight)."""
    p = load_problem("transporter")
    tab = road_table([Road.iso8608("F", 200.0, seed=k, problem=p) for k in range(4)])
    v = 20 / 3.6
    ctrl = registry.make("lqr", p, v)
    out = {}
    for name in ("default", "ride_height"):
        loop = build_loop(p, ctrl, capacity=tab.capacity, sensing=load_sensing(name), fall=math.inf)
        b = loop.run(tab, [Run(speed=v, theta0=0.05, road=k, seed=k) for k in range(4)], duration=10.0)
        err = [np.sqrt(np.mean((b.outputs["x_hat"][k][1] - b.x[k, 1, :-1]) ** 2)) for k in range(4)]
        nis = [float(np.mean(b.outputs["nis"][k][0])) for k in range(4)]
        out[name] = (np.array(err), np.array(nis), loop.estimator.nz)
    err, nis, nz = out["ride_height"]
    assert nz == 5 and np.all(err < 5e-3) and np.all((nis > 1.5) & (nis < 6)), (err, nis)
    err0, nis0, nz0 = out["default"]
    assert nz0 == 4 and np.max(err0) > 2 * np.max(err) and np.max(nis0) > 8, (err0, nis0)


def test_the_obstacle_search_runs_the_sensed_loop_and_refuses_a_bad_set():
    """``stability --road curb --sensing S``: the obstacle spec's loop carries the filter (its controller acts
    on the estimate), its runs differ from the ideal search's over the same curb, and an unknown set is refused
    with the spec's one-line error."""
    from segway_ocp.analysis.obstacles import ObstacleSpec, obstacle_run
    from segway_ocp.analysis.stability_loop import loop_for
    from segway_ocp.problem import ProblemError

    p = load_problem("transporter")
    sensed = ObstacleSpec(problem=p, controller="lqr", speeds_kmh=(10.0,), after_s=2.0, sensing="default")
    ideal = ObstacleSpec(problem=p, controller="lqr", speeds_kmh=(10.0,), after_s=2.0)
    tab = road_table([Road.obstacle("curb:0.05", problem=p, length=60.0)])
    assert loop_for(sensed, tab.capacity, V).estimator is not None
    assert loop_for(ideal, tab.capacity, V).estimator is None
    a, b = obstacle_run(sensed, 0.05, 10.0), obstacle_run(ideal, 0.05, 10.0)
    assert np.max(np.abs(a.result.u - b.result.u)) > 1e-3
    import dataclasses

    c = obstacle_run(dataclasses.replace(sensed, noise_seed=1), 0.05, 10.0)  # another noise, another run
    assert np.max(np.abs(a.result.u - c.result.u)) > 1e-3
    with pytest.raises(ProblemError, match="sensing = 'nope' is not allowed"):
        ObstacleSpec(problem=p, controller="lqr", sensing="nope")


def test_an_edited_sensor_file_is_another_map_and_ideal_is_no_file_name(tmp_path):
    """Two sensor files of one name and different numbers give maps of different output names (single set and
    as an axis): an edited file never overwrites the map of the old one. A file named 'ideal' is refused."""
    from segway_ocp.analysis.stability import SweepSpec
    from segway_ocp.cli.stability import output_stem
    from segway_ocp.problem import ProblemError
    from segway_ocp.sensors import sensing_dir

    text = (sensing_dir() / "default.toml").read_text()
    a, b = tmp_path / "a" / "mine.toml", tmp_path / "b" / "mine.toml"
    for f, t in ((a, text), (b, text.replace("noise_density = 0.014", "noise_density = 0.5"))):
        f.parent.mkdir()
        f.write_text(t)
    p = load_problem("transporter")
    specs = [SweepSpec(problem=p, controller="lqr", classes=("F",), speeds_kmh=(10.0,), seeds=(0,), sensing=str(f))
             for f in (a, b)]
    assert output_stem(tmp_path, specs[0]).name != output_stem(tmp_path, specs[1]).name
    vary = [output_stem(tmp_path, specs[0], vary=("sensing", ("ideal", str(f)))).name for f in (a, b)]
    assert vary[0] != vary[1]
    bad = tmp_path / "ideal.toml"
    bad.write_text(text.replace('name = "default"', 'name = "ideal"'))
    with pytest.raises(ProblemError, match="name = 'ideal' is not allowed"):
        load_sensing(bad)


def test_a_bad_ride_height_rate_is_refused_in_one_line(tmp_path):
    """The optional ``[scanner] ride_height_rate`` is checked like every field: a negative rate names the file,
    the field, the value and the range allowed."""
    from segway_ocp.problem import ProblemError
    from segway_ocp.sensors import sensing_dir

    text = (sensing_dir() / "ride_height.toml").read_text().replace("ride_height_rate = 50.0", "ride_height_rate = -1")
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ProblemError, match=r"bad.toml: scanner.ride_height_rate = -1 is not allowed; expected a number "
                                           r"in \[0, 10000\]"):
        load_sensing(f)
