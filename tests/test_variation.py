"""Variation and mismatch (issue 19, item 3): one parameter by its dotted name, maps along a varied parameter
(``--vary``), plant parameters drawn per seed (``--perturb``), with and without the controller's redesign.

What each test catches:
- ``with_parameter`` lets a value through that the problem file would refuse, or loses it on the way;
- the draw depends on anything but (seed, name), or leaves its range;
- the per-run plant parameters do not reach the plant (a perturbed run equals the nominal one), or reach it
  differently from a problem built with the same value (the parametric loop against the compiled-in numbers);
- the redesign does not reach the controller, or the records (DLC, comfort) are computed on the nominal vehicle;
- a resumed perturbed map differs from the uninterrupted one, or the checkpoint key ignores the draw;
- ``--vary``'s stacked NetCDF differs from the maps run one by one on the varied problems;
- a bad --vary / --perturb / --redesign runs instead of a one-line refusal.
"""

import dataclasses
import math

import numpy as np
import pytest

from segway_ocp import registry
from segway_ocp.analysis import variation
from segway_ocp.analysis.stability import SweepSpec, Task, run_sweep, run_task
from segway_ocp.cli import stability as cli_st
from segway_ocp.controllers import batch_runs
from segway_ocp.loop import road_table
from segway_ocp.model import params, rk4_substeps
from segway_ocp.problem import ProblemError, load_problem, parameter_value, with_parameter
from segway_ocp.road import Road

from .problems import transporter


def _spec(problem=None, **kw):
    base = dict(problem=problem or transporter(), controller="lqr", classes=("E",), speeds_kmh=(20.0,),
                seeds=(0, 1, 2), duration=4.0, settle_s=2.0)
    base.update(kw)
    return SweepSpec(**base)


MASS = "vehicle.m=uniform:35:135"


def test_with_parameter_passes_the_files_checks():
    p = transporter()
    q = with_parameter(p, "vehicle.m", 120.0)
    assert q.vehicle.m == 120.0 and q.vehicle.mw == p.vehicle.mw
    assert parameter_value(q, "vehicle.m") == 120.0 and repr(q) != repr(p)
    assert with_parameter(p, "nmpc.horizon", 20).nmpc.horizon == 20
    for name, value, match in (("vehicle.m", -1.0, "vehicle.m = -1.0 is not allowed"),
                               ("limits.fall_angle_deg", 200.0, "limits.fall_angle_deg = 200.0"),
                               ("nmpc.horizon", 20.5, "nmpc.horizon = 20.5"),
                               ("vehicle.mass", 1.0, "'vehicle.mass' is not allowed"),
                               ("contact.mu", 0.5, "traction is 'rolling'"),
                               ("motor.stall_torque", 100.0, "no \\[motor\\] table")):
        with pytest.raises(ProblemError, match=match):
            with_parameter(p, name, value)


def test_the_draw_is_a_function_of_the_seed_and_the_name_only():
    p = transporter()
    pert = variation.parse_perturbation(MASS, p)
    draws = [variation.draw(pert, s) for s in range(200)]
    assert draws == [variation.draw(pert, s) for s in range(200)]  # same seed, same draw
    assert len(set(draws)) == 200 and all(35.0 <= d <= 135.0 for d in draws)
    # uniform on [35, 135]: the mean of 200 draws within 4 standard errors (sd = 100 / sqrt(12))
    assert abs(np.mean(draws) - 85.0) < 4 * 100 / math.sqrt(12) / math.sqrt(200)
    # another parameter on the same seeds: its own stream (uncorrelated: |r| < 4 / sqrt(200) at 200 draws)
    other = variation.parse_perturbation("vehicle.mw=uniform:15:25", p)
    r = np.corrcoef(draws, [variation.draw(other, s) for s in range(200)])[0, 1]
    assert abs(r) < 4 / math.sqrt(200)


def test_per_run_plant_parameters_equal_the_problem_with_that_value():
    """The loop that takes the plant per run (``plant_parameters``) on a drawn vehicle equals the loop compiled
    on a problem holding that value, to rounding, on a road that reaches the pitch (class E, 20 km/h)."""
    p = transporter()
    roads = [Road.iso8608("E", 40.0, seed=s, problem=p) for s in range(2)]
    tab = road_table(roads)
    heavy = with_parameter(p, "vehicle.m", 125.0)
    nominal = registry.loop("lqr", p, 20 / 3.6, capacity=tab.capacity)
    per_run = registry.loop("lqr", p, 20 / 3.6, capacity=tab.capacity, plant_parameters=True)
    built = registry.loop("lqr", heavy, 20 / 3.6, capacity=tab.capacity)
    runs = batch_runs([20 / 3.6] * 2, theta0=0.05, road=[0, 1])
    same_gains = [dataclasses.replace(r, c=nominal.controller.c) for r in runs]
    b_nom = nominal.run(tab, runs, duration=3.0)
    b_par = per_run.run(tab, runs, duration=3.0)  # no Run.plant: the problem's own numbers
    b_heavy = per_run.run(tab, [dataclasses.replace(r, plant=params(heavy)) for r in same_gains], duration=3.0)
    b_built = built.run(tab, same_gains, duration=3.0)
    assert np.max(np.abs(b_par.x - b_nom.x)) < 1e-9
    assert np.max(np.abs(b_heavy.x - b_built.x)) < 1e-7
    assert np.max(np.abs(b_heavy.x - b_nom.x)) > 1e-3  # the drawn mass reaches the plant
    with pytest.raises(ValueError, match="Run.plant"):
        nominal.run(tab, [dataclasses.replace(runs[0], plant=params(heavy))], duration=0.1)


def test_mismatch_and_redesign_maps():
    """Mismatch (nominal gains on drawn riders) differs from the nominal map; a redesigned seed's records equal
    the map of the problem built with that seed's drawn value (DLC and comfort on the run's own vehicle)."""
    p = transporter()
    pert = (variation.parse_perturbation(MASS, p),)
    task = Task("E", 20.0, (0, 1, 2))
    nom = run_task(_spec(), task)
    mis = run_task(_spec(perturb=pert), task)
    red = run_task(_spec(perturb=pert, redesign=True), task)
    assert np.max(np.abs(mis["rms_tau"] - nom["rms_tau"])) > 0.1
    assert np.max(np.abs(red["rms_tau"] - mis["rms_tau"])) > 1e-3  # the redesign reaches the gains
    for s in (1, 2):
        drawn = variation.drawn_problem(p, pert, s)
        one = run_task(_spec(drawn, seeds=(s,)), Task("E", 20.0, (s,)))
        for k in ("max_abs_theta_deg", "rms_tau", "rms_tau_w", "dlc", "aw_z", "aw_x", "flight_fraction"):
            assert one[k][0] == pytest.approx(red[k][s], rel=1e-7, abs=1e-9), k
    assert _spec(perturb=pert).key() not in (_spec().key(), _spec(perturb=pert, redesign=True).key())


def test_a_perturbed_map_resumes_to_the_same_dataset(tmp_path):
    p = transporter()
    pert = (variation.parse_perturbation(MASS, p),)
    spec = _spec(perturb=pert, speeds_kmh=(10.0, 20.0), seeds=(0, 1))
    full = run_sweep(spec, checkpoint=tmp_path / "a").dataset
    again = run_sweep(spec, checkpoint=tmp_path / "a")
    assert len(again.resumed) == 2 and not again.computed
    assert again.dataset["vehicle.m"].values.tolist() == [variation.draw(pert[0], s) for s in (0, 1)]
    for k in ("max_abs_theta_deg", "rms_tau", "dlc"):
        np.testing.assert_array_equal(full[k].values, again.dataset[k].values)


def test_slip_substeps_cover_the_heaviest_rider():
    p = load_problem("transporter_slip")
    pert = (variation.parse_perturbation("vehicle.m=uniform:65:135", p),)
    n = variation.loop_substeps(p, pert, 1e-3)
    assert n == rk4_substeps(with_parameter(p, "vehicle.m", 135.0), 1e-3) >= rk4_substeps(p, 1e-3)


def test_vary_stacks_the_maps_of_the_varied_problems(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["--problem", "transporter", "--controller", "lqr,pd", "--classes", "E", "--speeds", "20", "--seeds",
            "2", "--duration", "3", "--settle", "2", "--vary", "vehicle.m=60,110", "--out", str(out)]
    assert cli_st.main(argv) == 0
    import xarray as xr

    (nc,) = out.glob("*vary-vehicle-m*.nc")
    ds = xr.load_dataset(nc)
    assert ds["vehicle.m"].values.tolist() == [60.0, 110.0] and ds["controller"].values.tolist() == ["lqr", "pd"]
    for m in (60.0, 110.0):
        for c in ("lqr", "pd"):
            one = run_task(_spec(with_parameter(transporter(), "vehicle.m", m), controller=c, seeds=(0, 1),
                                 duration=3.0), Task("E", 20.0, (0, 1)))
            np.testing.assert_allclose(ds["rms_tau"].sel({"vehicle.m": m, "controller": c}).values.ravel(),
                                       one["rms_tau"], rtol=1e-12)
    assert "critical speed [km/h] per class against vehicle.m" in capsys.readouterr().out


@pytest.mark.parametrize("flags, match", [
    (["--perturb", "vehicle.m=normal:85:10"], "bounded draw"),
    (["--perturb", "vehicle.m=uniform:-5:100"], "physical range"),
    (["--perturb", "limits.tau_max=uniform:1:2"], "plant parameter drawn per run"),
    (["--redesign"], "without --perturb"),
    (["--perturb", MASS, "--redesign", "--controller", "nmpc"], "one compiled graph"),
    (["--vary", "vehicle.m=50,50"], "distinct"),
    (["--vary", "vehicle.m=0,50"], "vehicle.m = 0.0 is not allowed"),
    (["--vary", "contact.mu=0.2,0.5"], "rolling"),
    (["--vary", "vehicle.m=60", "--perturb", "vehicle.m=uniform:60:100"], "together with --perturb"),
])
def test_bad_variation_flags_are_refused_in_one_line(tmp_path, capsys, flags, match):
    argv = ["--problem", "transporter", "--classes", "F", "--speeds", "15", "--seeds", "2", "--duration", "2",
            "--out", str(tmp_path / "o"), *flags]
    assert cli_st.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) <= 2 and match in err[-1] and "Traceback" not in "".join(err)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("flags, match", [
    (["--vary", "vehicle.m=50,60", "--vary", "vehicle.mw=10,20"], "expected one --vary"),
    (["--vary", "vehicle.m=\u0665\u0660,\u0666\u0660"], "digits 0-9"),
    (["--perturb", "vehicle.m=uniform:\u0666\u0665:135"], "digits 0-9"),
    (["--vary", "nmpc.horizon=20,30"], "only the NMPC reads"),
    (["--controller", "open", "--perturb", MASS, "--redesign"], "no design"),
    (["--vary", "=1,2"], "expected NAME=V1,V2"),
])
def test_more_bad_variation_flags_found_by_a_first_use(tmp_path, capsys, flags, match):
    argv = ["--problem", "transporter", "--classes", "F", "--speeds", "15", "--seeds", "2", "--duration", "2",
            "--out", str(tmp_path / "o"), *flags]
    assert cli_st.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert match in err[-1] and "Traceback" not in "".join(err)
    assert not (tmp_path / "o").exists()


def test_a_resumed_vary_map_says_so(tmp_path, capsys):
    argv = ["--problem", "transporter", "--controller", "lqr", "--classes", "F", "--speeds", "15", "--seeds", "2",
            "--duration", "2", "--settle", "1", "--vary", "vehicle.m=60,110", "--out", str(tmp_path / "o")]
    assert cli_st.main(argv) == 0
    assert "per value: 60 1 / 0, 110 1 / 0" in capsys.readouterr().out
    assert cli_st.main(argv) == 0
    assert "per value: 60 0 / 1, 110 0 / 1" in capsys.readouterr().out
