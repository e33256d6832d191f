"""The stability sweeps and obstacle maps on the compiled closed loop (segway_ocp.analysis.stability_loop): the
NMPC's plant recorded inside its samples against the plant integrated again, one road table for every class's
enveloped roads, obstacle runs by both drivers."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from segway_ocp import Road
from segway_ocp.analysis import obstacles as ob
from segway_ocp.analysis import stability as st
from segway_ocp.analysis import stability_loop as sl
from segway_ocp.analysis.run_records import plant_trajectory
from segway_ocp.sample import assemble, scaled_road

from .problems import transporter

_COMPARED = ("max_abs_theta_deg", "rms_theta_deg", "rms_tau", "rms_tau_w", "saturated_fraction", "flight_fraction",
             "dlc", "aw_z", "aw_x", "vdv_z", "mtvv_x")


def _nmpc_spec(controller: str, **kw) -> st.SweepSpec:
    p = transporter()
    p = p.replace(nmpc=replace(p.nmpc, horizon=10))  # small, on CasADi's virtual machine: a fast test
    args = dict(problem=p, controller=controller, classes=("E",), speeds_kmh=(20.0,), seeds=(0, 1), duration=1.5,
                settle_s=0.5, theta0_deg=5.0, jit=False)
    args.update(kw)
    return st.SweepSpec(**args)


@pytest.mark.parametrize("controller", ["nmpc", "nmpc-nopreview"])
def test_the_nmpc_s_plant_recorded_inside_its_samples_is_the_plant(controller):
    """The plant at every 1 ms step as the NMPC's 20 ms samples record it (``plant_tracks``) against the plant
    integrated again from each recorded sample with its held input (``run_records.plant_trajectory``)."""
    spec = _nmpc_spec(controller, seeds=(0,))
    tab, where = st.sweep_table(spec, ("E",))
    loop = sl.loop_for(spec, tab.capacity, 20.0 / 3.6)
    runs = st._task_runs(spec, st.Task("E", 20.0, (0,)), where)
    b = loop.run(tab, runs, duration=spec.duration)
    res = assemble(loop, tab, b, 0, spec.duration)
    plant = sl.plant_tracks(loop, sl.tracks(loop, tab, b), b)
    again = plant_trajectory(spec, scaled_road(tab, runs[0]), res)
    n = round(loop.sample_time / loop.plant_dt)
    assert again is not None and plant.x[0].shape == again.x.shape == (6, (res.x.shape[1] - 1) * n + 1)
    np.testing.assert_allclose(plant.x[0], again.x, rtol=0, atol=1e-9 * (1 + np.abs(res.x).max()))
    np.testing.assert_allclose(plant.F_c[0], again.F_c, rtol=1e-9, atol=1e-6)
    np.testing.assert_array_equal(plant.x[0][:, ::n], res.x)


def test_one_table_holds_every_class_s_enveloped_roads_unscaled():
    """Gradient problem: the table's column of (class, seed) is that class's own enveloped ISO road, scale 1; a
    linear (vertical) problem's columns are the reference class's, scaled by sqrt(Gd ratio)."""
    spec = st.SweepSpec(problem=transporter(), controller="lqr", classes=("A", "E", "H"), speeds_kmh=(20.0,),
                        seeds=(0, 3), duration=2.0, settle_s=1.0)
    tab, where = st.sweep_table(spec, spec.classes)
    assert tab.table.shape[1] == 6 and len({c for c, _ in where.values()}) == 6
    for (c, seed), (j, scale) in where.items():
        direct = Road.iso8608(c, spec.road_length, seed=seed, problem=spec.problem)
        assert "envelope_radius_m" in direct.meta and scale == 1.0
        np.testing.assert_array_equal(tab.roads[j].heights, direct.heights)
        n = direct.coefficients.size
        np.testing.assert_array_equal(tab.table[:n, j], direct.coefficients.ravel())
    from .problems import paper

    lin = replace(spec, problem=paper(), classes=("A", "H"))
    tab, where = st.sweep_table(lin, lin.classes)
    assert tab.table.shape[1] == 2
    for (c, seed), (j, scale) in where.items():
        direct = Road.iso8608(c, lin.road_length, seed=seed, problem=lin.problem)
        np.testing.assert_allclose(scale * tab.roads[j].heights, direct.heights, rtol=1e-12, atol=1e-15)


def test_a_cell_s_records_do_not_depend_on_the_other_classes_in_its_table():
    spec = st.SweepSpec(problem=transporter(), controller="lqr", classes=("A", "H"), speeds_kmh=(30.0,),
                        seeds=(0, 1), duration=2.0, settle_s=1.0)
    alone = st.run_task(spec, st.Task("H", 30.0, spec.seeds))
    tab, where = st.sweep_table(spec, spec.classes)
    loop = sl.loop_for(spec, tab.capacity, 30 / 3.6)
    recs, _ = sl.batch_records(spec, loop, tab, st._task_runs(spec, st.Task("H", 30.0, spec.seeds), where),
                               spec.duration)
    for k in ("max_abs_theta_deg", "dlc", "aw_z", "t_end_s"):
        np.testing.assert_array_equal(alone[k], [r[k] for r in recs])


def test_nmpc_obstacle_runs_by_both_drivers_are_the_same_runs():
    p = transporter()
    p = p.replace(nmpc=replace(p.nmpc, horizon=10))
    spec = ob.ObstacleSpec(problem=p, controller="nmpc-nopreview", speeds_kmh=(10.0, 15.0), after_s=1.0, jit=False)
    for h, run in zip((0.02, 0.2), ob.obstacle_runs(spec, [0.02, 0.2], 10.0)):
        ref = ob.reference_run(spec, h, 10.0)
        assert run.survived == ref.survived and run.result.t_end == pytest.approx(ref.result.t_end, abs=1e-12)
        n = min(run.result.x.shape[1], ref.result.x.shape[1])
        np.testing.assert_allclose(run.result.x[:, :n], ref.result.x[:, :n], rtol=0, atol=1e-9)  # other road lengths
        assert run.max_abs_theta_deg == pytest.approx(ref.max_abs_theta_deg, rel=1e-9)
    assert math.isfinite(run.max_abs_theta_deg)
