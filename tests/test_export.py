"""C export: the generated code builds with gcc -Wall -Werror -O2 and reproduces the Python Functions.

Identities: the C step returns the CasADi Function's outputs on recorded inputs to 1e-12 (relative to the
signal's scale); the LQR step equals clip(-K (x - x_ref(t))) computed here with numpy; the driver's closed loop
(controller and plant in C) follows the simulator's run; the header's macros hold the design's numbers exactly;
the compiled step needs no allocator.
"""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from segway_ocp._casadi import rk4
from segway_ocp.controllers import start_state
from segway_ocp.export import ExportMeta, export_c, export_lqr, lqr_step_function, read_records, write_records
from segway_ocp.lqr import design_lqr
from segway_ocp.model import ode
from segway_ocp.road import Road
from segway_ocp.simulate import simulate
from tests.problems import random_states, transporter

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="gcc and make are needed to build the exported C")

SPEED = 5.0  # [m/s]
DT = 1e-3  # controller sample [s]


def _make(out):
    run = subprocess.run(["make", "-C", str(out)], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "-Wall -Werror -O2" in run.stdout
    return out / "driver"


def _driver(*args):
    run = subprocess.run([str(a) for a in args], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    return run.stdout


def _close(a, b, tol=1e-12):
    scale = max(1.0, float(np.max(np.abs(b))))
    np.testing.assert_allclose(a, b, rtol=0, atol=tol * scale)


@pytest.fixture(scope="module")
def problem():
    return transporter()


@pytest.fixture(scope="module")
def road():
    return Road.iso8608("C", 60.0, seed=3)


@pytest.fixture(scope="module")
def lqr_export(problem, road, tmp_path_factory):
    out = export_lqr(problem, SPEED, tmp_path_factory.mktemp("lqr"), DT, road=road)
    return out, _make(out)


def test_rk4_plant_step_matches_casadi(problem, tmp_path):
    """A Function with a loop (5 RK4 steps of the model) returns CasADi's numbers in C."""
    fn = rk4(ode(problem), 2e-3, 5, name="plant_rk4")
    out = export_c(fn, tmp_path, meta=ExportMeta(dt=1e-2, u_max=(1.0, 1.0), description="RK4 plant step",
                                                 docs={"x0": "state", "u": "inputs", "p": "road [yr, yr']"}))
    driver = _make(out)
    rng = np.random.default_rng(0)
    X = random_states(rng, 50, problem)
    U = rng.uniform(-20, 20, (2, 50))
    R = np.vstack([rng.uniform(-0.02, 0.02, 50), rng.uniform(-0.1, 0.1, 50)])
    write_records(tmp_path / "in.bin", [(X[:, i], U[:, i], R[:, i]) for i in range(50)])
    _driver(driver, "replay", tmp_path / "in.bin", tmp_path / "out.bin", 50)
    (xf,) = read_records(tmp_path / "out.bin", fn)
    ref = np.column_stack([np.asarray(fn(X[:, i], U[:, i], R[:, i])).ravel() for i in range(50)])
    _close(xf.T, ref)


def test_lqr_step_is_the_gain(problem, road, lqr_export):
    """C step on recorded states = clip(-K (x - x_ref(t))), x_ref = [v t, 0, 0, v, 0, 0] (numpy here)."""
    out, driver = lqr_export
    K = design_lqr(problem, SPEED).K
    lim = np.asarray(problem.limits.u_max, dtype=float)
    rng = np.random.default_rng(1)
    X = random_states(rng, 200, problem)
    t = rng.uniform(0, 5, 200)
    write_records(out / "in.bin", [(t[i], X[:, i]) for i in range(200)])
    _driver(driver, "replay", out / "in.bin", out / "out.bin", 200)
    (u,) = read_records(out / "out.bin", lqr_step_function(problem, design_lqr(problem, SPEED)))
    xref = np.vstack([SPEED * t, 0 * t, 0 * t, SPEED + 0 * t, 0 * t, 0 * t])
    expect = np.clip(-K @ (X - xref), -lim[:, None], lim[:, None])
    assert np.any(np.abs(expect) >= lim[:, None])  # some samples saturate: the clip is exercised
    _close(u.T, expect)


def test_lqr_closed_loop_matches_simulate(problem, road, lqr_export):
    """The driver's loop (controller + RK4 plant on the road, in C) follows simulate() to 1e-12."""
    out, driver = lqr_export
    n = 3000
    x0 = start_state(SPEED, 0.05)
    write_records(out / "z0.bin", [(np.concatenate([x0, [1.0], np.zeros(4)]),)])  # the loop state of a start
    _driver(driver, "loop", out / "z0.bin", out / "y.bin", n)
    y = np.fromfile(out / "y.bin").reshape(n, 8).T
    res = simulate(problem, road, duration=n * DT, speed=SPEED, dt=DT,
                   controller=design_lqr(problem, SPEED).controller(), x0=x0)
    assert res.success and np.ptp(res.road[0]) > 1e-3  # a real road, a completed run
    _close(y[:6], res.x[:, :n])
    _close(y[6:], res.u[:, :n])


def test_header_holds_the_design(problem, lqr_export):
    out, _ = lqr_export
    text = (out / "segway_controller.h").read_text()
    K = np.array([float(v) for v in re.search(r"#define SEGWAY_K \{(.*)\}", text).group(1).split(",")])
    np.testing.assert_array_equal(K.reshape(2, 6, order="F"), design_lqr(problem, SPEED).K)
    assert float(re.search(r"#define SEGWAY_DT (\S+)", text).group(1)) == DT
    assert float(re.search(r"#define SEGWAY_TAU_MAX (\S+)", text).group(1)) == problem.limits.tau_max
    for key in ("SZ_ARG", "SZ_RES", "SZ_IW", "SZ_W"):
        assert re.search(rf"#define SEGWAY_STEP_{key} \d+", text)


@pytest.mark.skipif(shutil.which("nm") is None, reason="nm is needed to list the objects' symbols")
def test_step_needs_no_allocator(lqr_export, tmp_path):
    out, _ = lqr_export
    objs = []
    for src in ("segway_codegen.c", "segway_controller.c"):
        obj = tmp_path / src.replace(".c", ".o")
        subprocess.run(["gcc", "-Wall", "-Werror", "-O2", "-std=c99", "-c", str(out / src), "-o", str(obj)],
                       check=True)
        objs.append(str(obj))
    symbols = subprocess.run(["nm", "-u", *objs], capture_output=True, text=True, check=True).stdout
    used = set(re.findall(r"\bU (\w+)", symbols))
    assert used and not used & {"malloc", "calloc", "realloc", "free", "aligned_alloc", "posix_memalign"}


def test_bench_prints_a_time(lqr_export):
    out, driver = lqr_export
    write_records(out / "in.bin", [(0.0, start_state(SPEED, 0.1))])
    ns = float(_driver(driver, "bench", out / "in.bin", 1, 100).split()[1])
    assert ns > 0


def test_bad_functions_are_refused(problem, tmp_path):
    import casadi as ca

    x = ca.SX.sym("x", 2)
    meta = ExportMeta(dt=0.01, u_max=(1.0, 1.0), description="")
    with pytest.raises(ValueError, match="sparse"):
        export_c(ca.Function("f", [x], [ca.SX(ca.Sparsity.diag(2))], ["x"], ["y"]), tmp_path, meta=meta)
    with pytest.raises(ValueError, match="C identifier"):
        export_c(ca.Function("f", [x], [2 * x], ["x y"], ["y"]), tmp_path, meta=meta)
    with pytest.raises(ValueError, match="meta.dt"):
        export_c(ca.Function("f", [x], [2 * x], ["x"], ["y"]), tmp_path,
                 meta=ExportMeta(dt=0.0, u_max=(1.0, 1.0), description=""))


# ------------------------------------------------------------------------------------------------------------
# the NMPC's RTI step (one gcc -O2 build of the solver: ~40 s on 2 cores)

NMPC_SPEED = 10 / 3.6  # [m/s]
NMPC_N = 10  # a short horizon keeps the Python reference run quick
NMPC_DURATION = 1.0  # [s]


@pytest.fixture(scope="module")
def nmpc_export(problem, road, tmp_path_factory):
    from segway_ocp.export.nmpc_c import export_nmpc
    from segway_ocp.nmpc import build_nmpc

    nm = build_nmpc(problem, NMPC_SPEED, jit=False, horizon=NMPC_N)
    x0 = start_state(NMPC_SPEED, 0.05)
    out = export_nmpc(nm, tmp_path_factory.mktemp("nmpc"), road=road, speed=NMPC_SPEED, x0=x0,
                      duration=NMPC_DURATION)
    return nm, x0, out, _make(out)


@pytest.mark.slow
def test_nmpc_closed_loop_matches_python(problem, road, nmpc_export):
    """``make run`` (NMPC step + plant in C) gives the Python closed loop's inputs and states to 1e-12."""
    from segway_ocp.nmpc import run_nmpc

    nm, x0, out, _ = nmpc_export
    run = subprocess.run(["make", "-s", "-C", str(out), "run"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    n = int(round(NMPC_DURATION / nm.dt))
    y = np.fromfile(out / "y.bin").reshape(n, -1).T
    res = run_nmpc(problem, road, duration=NMPC_DURATION, speed=NMPC_SPEED, x0=x0, nmpc=nm, deadline=None)
    assert res.success and np.all(res.extra["fallback"] == 0) and np.all(y[8] == 0)
    assert np.max(np.abs(res.u)) > 1.0  # the controller works, the comparison is not of zeros
    _close(y[6:8], res.u[:, :n])
    _close(y[:6], res.x[:, :n])


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("nm") is None, reason="nm is needed to list the driver's symbols")
def test_nmpc_driver_links_no_allocator(nmpc_export):
    """The driver (NMPC step, loop, plant, file I/O) imports no allocator: nothing is allocated at run time."""
    *_, driver = nmpc_export
    symbols = subprocess.run(["nm", "-u", str(driver)], capture_output=True, text=True, check=True).stdout
    used = {s.split("@")[0] for s in re.findall(r"\bU (\S+)", symbols)}
    assert "fread" in used and not used & {"malloc", "calloc", "realloc", "free", "aligned_alloc",
                                           "posix_memalign"}


@pytest.mark.slow
def test_nmpc_step_replays_recorded_inputs(problem, road, nmpc_export):
    """On recorded (x, ref, preview, plan, u_prev) the C step returns the CasADi solve's outputs to 1e-12."""
    from segway_ocp.export.nmpc_c import source_functions

    nm, x0, out, driver = nmpc_export
    solve = source_functions(nm)["solve"]
    rng = np.random.default_rng(4)
    recs, ref_out = [], []
    for k in range(8):
        x = x0 + rng.normal(0, [0.01, 0.002, 0.02, 0.1, 0.01, 0.1])
        ref = np.array([NMPC_SPEED * k * nm.dt, NMPC_SPEED])
        pv = nm.preview(road, x[0], NMPC_SPEED)
        guess = np.asarray(nm.initial(x, ref, pv)).ravel()
        u_prev = rng.normal(0, 5, 2)
        recs.append((x, ref, pv, guess, u_prev))
        outs = solve(x, ref, pv, guess, u_prev)
        ref_out.append(np.concatenate([np.asarray(o).ravel(order="F") for o in outs]))
    write_records(out / "in.bin", recs)
    _driver(driver, "replay", out / "in.bin", out / "out.bin", len(recs))
    got = np.fromfile(out / "out.bin").reshape(len(recs), -1)
    u0 = read_records(out / "out.bin", solve)[0]
    _close(u0, np.array(ref_out)[:, :2])
    _close(got, np.array(ref_out), tol=1e-10)  # whole plan, status and info (objective ~1e3)


def _nmpc_main():
    try:
        from segway_ocp.cli.nmpc import main
    except ImportError:  # before the nmpc package: the job module holds main
        from segway_ocp.nmpc import main
    return main


def _nmpc_cli_has_export() -> bool:
    import contextlib
    import io

    main = _nmpc_main()
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.suppress(SystemExit):
        main(["--help"])
    return "--export-c" in buf.getvalue()


@pytest.mark.slow
def test_nmpc_cli_export_matches_the_run(tmp_path):
    """Issue 14's check: ``nmpc --problem transporter --road curb:0.04 --speed 10 --export-c OUT``, then
    ``make -C OUT`` and the driver's loop reproduce the run's inputs to 1e-12 (while no fallback was taken)."""
    if not _nmpc_cli_has_export():
        pytest.skip("python -m segway_ocp.nmpc has no --export-c flag yet (wiring: see the deploy report)")
    import json

    from segway_ocp.results import load_result

    main = _nmpc_main()
    out = tmp_path / "c"
    assert main(["--problem", "transporter", "--road", "curb:0.04", "--speed", "10", "--duration", "2",
                 "--export-c", str(out), "--out", str(tmp_path / "run"), "--json"]) == 0
    _make(out)
    assert subprocess.run(["make", "-s", "-C", str(out), "run"]).returncode == 0
    (npz,) = sorted((tmp_path / "run").glob("*.npz"))
    res = load_result(npz.with_suffix(""))
    if np.any(res.extra["fallback"] != 0):
        pytest.skip(f"the Python run took {int(np.count_nonzero(res.extra['fallback']))} fallback samples "
                    "(deadline overruns on a loaded machine); the C loop has no fallbacks to compare")
    n = res.u.shape[1] - 1
    y = np.fromfile(out / "y.bin").reshape(n, -1).T
    assert json.loads(npz.with_suffix(".json").read_text())["success"]
    _close(y[6:8], res.u[:, :n])
    _close(y[:6], res.x[:, :n])


def _lqr_main():
    from segway_ocp.cli.lqr import main

    return main


def test_lqr_cli_export_matches_the_run(tmp_path):
    """``lqr --export-c OUT`` then ``make -C OUT run`` reproduces the CLI run's states and inputs to 1e-12."""
    import contextlib
    import io

    from segway_ocp.results import load_result

    main = _lqr_main()
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.suppress(SystemExit):
        main(["--help"])
    if "--export-c" not in buf.getvalue():
        pytest.skip("python -m segway_ocp.lqr has no --export-c flag yet (wiring: see the deploy report)")
    out = tmp_path / "c"
    assert main(["--problem", "transporter", "--road", "D", "--speed", "15", "--duration", "2",
                 "--export-c", str(out), "--out", str(tmp_path / "run"), "--json"]) == 0
    _make(out)
    assert subprocess.run(["make", "-s", "-C", str(out), "run"]).returncode == 0
    (npz,) = sorted((tmp_path / "run").glob("*.npz"))
    res = load_result(npz.with_suffix(""))
    y = np.fromfile(out / "y.bin").reshape(-1, 8).T
    n = y.shape[1]
    assert n == res.t.size - 1 and res.success
    _close(y[6:], res.u[:, :n])
    _close(y[:6], res.x[:, :n])


def test_discrete_lqr_loop_matches_simulate(problem, road, tmp_path):
    """The discrete design at a 10 ms sample (10 plant steps of 1 ms per sample) in C follows simulate()."""
    from segway_ocp.lqr import design_dlqr

    h, n_sub, n = 0.01, 10, 200
    out = export_lqr(problem, SPEED, tmp_path, h, road=road, n_sub=n_sub, discrete=True, theta0=0.05,
                     duration=n * h)
    _make(out)
    assert subprocess.run(["make", "-s", "-C", str(out), "run"]).returncode == 0
    y = np.fromfile(out / "y.bin").reshape(n, 8).T
    d = design_dlqr(problem, h, SPEED)
    assert "discrete, dt = 0.01 s" in (out / "segway_controller.h").read_text()
    res = simulate(problem, road, duration=n * h, speed=SPEED, dt=h / n_sub, n_sub=n_sub, controller=d.controller(),
                   x0=start_state(SPEED, 0.05))
    assert res.success and res.t.size == n + 1
    _close(y[6:], res.u[:, :n])
    _close(y[:6], res.x[:, :n])


def test_sensed_lqr_cli_export_matches_the_run(tmp_path):
    """``lqr --sensing default --export-c OUT``: the exported loop carries the EKF and the run's sensor noise;
    ``make -C OUT run`` reproduces the sensed CLI run's states and inputs to 1e-12 (catches an estimator or a
    noise table that the C loop does not share with the Python one)."""
    from segway_ocp.results import load_result

    main = _lqr_main()
    out = tmp_path / "c"
    assert main(["--problem", "transporter", "--road", "D", "--speed", "15", "--duration", "1", "--seed", "4",
                 "--sensing", "default", "--export-c", str(out), "--out", str(tmp_path / "run"), "--json"]) == 0
    _make(out)
    assert subprocess.run(["make", "-s", "-C", str(out), "run"], capture_output=True).returncode == 0
    (npz,) = sorted((tmp_path / "run").glob("*.npz"))
    res = load_result(npz.with_suffix(""))
    y = np.fromfile(out / "y.bin").reshape(-1, 8).T
    n = y.shape[1]
    assert n == res.t.size - 1 and res.success and res.config["sensing"] == "default"
    _close(y[6:], res.u[:, :n])
    _close(y[:6], res.x[:, :n])
