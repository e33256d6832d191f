"""The records of a whole batch at once (``stability_loop.batch_records`` on ``run_records.batch_run_records``)
against the records of its runs one by one (``sample.assemble``, the NMPC's plant integrated again between its
samples by ``run_records.plant_trajectory``, and ``run_record``: a ``SimResult`` per run, ``SimResult.metrics``,
``np.std``, the body acceleration and the ISO 2631-1 measures of each run alone), on batches with falls (records
of different lengths) and without."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from segway_ocp.analysis import stability as st
from segway_ocp.analysis import stability_loop as sl
from segway_ocp.analysis.run_records import RUN_VARIABLES, ComfortStatus, plant_trajectory, run_record, \
    undefined_comfort
from segway_ocp.sample import assemble, scaled_road

from .problems import transporter


def _one_by_one(spec, loop, tab, b, duration, reject=()) -> list[dict]:
    recs = []
    for i in range(len(b.runs)):
        res = assemble(loop, tab, b, i, duration)
        if loop.n_steps == 1:
            recs.append(run_record(spec, res))
            continue
        plant = None if res.fell or i in reject else plant_trajectory(spec, scaled_road(tab, b.runs[i]), res)
        if res.fell or plant is not None:
            recs.append(run_record(spec, res, plant))
        else:
            recs.append({**run_record(spec, res), **undefined_comfort(ComfortStatus.REPLAY_MISMATCH)})
    return recs


def _assert_same(got: list[dict], ref: list[dict], rtol: float = 1e-12) -> None:
    assert len(got) == len(ref)
    for g, r in zip(got, ref):
        assert set(g) == set(r) == set(RUN_VARIABLES)
        for k, want in r.items():
            if isinstance(want, float) and math.isnan(want):
                assert math.isnan(g[k]), k
            elif isinstance(want, (bool, int)):
                assert type(g[k]) is type(want) and g[k] == want, k
            else:
                assert g[k] == pytest.approx(want, rel=rtol, abs=1e-300), k


def _batch(spec, cls: str, kmh: float):
    tab, where = st.sweep_table(spec, (cls,))
    v = kmh / 3.6
    loop = sl.loop_for(spec, tab.capacity, v)
    runs = st._task_runs(spec, st.Task(cls, kmh, spec.seeds), where)
    got, b = sl.batch_records(spec, loop, tab, runs, spec.duration)
    return got, _one_by_one(spec, loop, tab, b, spec.duration)


@pytest.mark.parametrize("cls, kmh, falls", [("D", 20.0, False), ("H", 20.0, True)])
def test_a_law_s_batched_records_equal_its_runs_records(cls, kmh, falls):
    spec = st.SweepSpec(problem=transporter(), controller="lqr", classes=(cls,), speeds_kmh=(kmh,),
                        seeds=(0, 1, 2, 3), duration=2.0, settle_s=1.0)
    got, ref = _batch(spec, cls, kmh)
    fell = [r["fell"] for r in ref]
    # the cells chosen: H has falls of different times and an upright run, D none
    assert (any(fell) and not all(fell)) if falls else not any(fell)
    assert all((r["comfort_status"] == ComfortStatus.COMPUTED) != r["fell"] for r in ref)
    _assert_same(got, ref)


def test_the_pd_law_s_batched_records_equal_its_runs_records():
    spec = st.SweepSpec(problem=transporter(), controller="pd", classes=("F",), speeds_kmh=(15.0,),
                        seeds=(0, 1, 2), duration=1.5, settle_s=0.5)
    got, ref = _batch(spec, "F", 15.0)
    _assert_same(got, ref)


def _nmpc_spec(**kw) -> st.SweepSpec:
    p = transporter()
    p = p.replace(nmpc=replace(p.nmpc, horizon=10))  # small, on CasADi's virtual machine: a fast test
    args = dict(problem=p, controller="nmpc", classes=("E",), speeds_kmh=(20.0,), seeds=(0, 1), duration=1.5,
                settle_s=0.5, theta0_deg=5.0, jit=False)
    args.update(kw)
    return st.SweepSpec(**args)


@pytest.mark.parametrize("cls, kmh, falls", [("E", 20.0, False), ("H", 20.0, True)])
def test_the_nmpc_s_batched_records_equal_its_runs_records(cls, kmh, falls):
    """The samples' records and the plant's DLC and comfort (recorded by the sample, against the plant integrated
    again between the samples); on class H one run of four falls."""
    spec = _nmpc_spec(classes=(cls,), speeds_kmh=(kmh,), seeds=(0, 1, 2, 3))
    got, ref = _batch(spec, cls, kmh)
    fell = [r["fell"] for r in ref]
    assert (any(fell) and not all(fell)) if falls else not any(fell)
    assert all((r["comfort_status"] == ComfortStatus.COMPUTED) != r["fell"] for r in ref)
    _assert_same(got, ref)


def test_tracks_hold_every_run_as_its_simresult():
    """``tracks``: run i's first n[i] columns are ``sample.assemble``'s arrays, exactly (a run that fell too)."""
    spec = st.SweepSpec(problem=transporter(), controller="lqr", classes=("H",), speeds_kmh=(20.0,),
                        seeds=(0, 3), duration=2.0, settle_s=1.0)
    tab, where = st.sweep_table(spec, ("H",))
    loop = sl.loop_for(spec, tab.capacity, 20 / 3.6)
    b = loop.run(tab, st._task_runs(spec, st.Task("H", 20.0, spec.seeds), where), duration=spec.duration)
    t = sl.tracks(loop, tab, b)
    assert len(set(t.n)) == 2  # one fell, one did not
    for i in range(2):
        res, n = assemble(loop, tab, b, i, spec.duration), t.n[i]
        assert res.x.shape[1] == n
        for name in ("x", "u", "road", "F_c", "saturated"):
            np.testing.assert_array_equal(getattr(t, name)[i][..., :n], getattr(res, name), err_msg=name)


def test_the_records_do_not_depend_on_how_the_runs_are_split_over_threads(monkeypatch):
    from segway_ocp.analysis import run_records as rr

    spec = st.SweepSpec(problem=transporter(), controller="lqr", classes=("H",), speeds_kmh=(20.0,),
                        seeds=(0, 1, 2, 3, 4), duration=2.0, settle_s=1.0)
    split, _ = _batch(spec, "H", 20.0)
    monkeypatch.setattr(rr, "usable_cores", lambda: 1)
    alone, _ = _batch(spec, "H", 20.0)
    monkeypatch.setattr(rr, "usable_cores", lambda: 3)
    three, _ = _batch(spec, "H", 20.0)
    _assert_same(split, alone, rtol=0.0)
    _assert_same(three, alone, rtol=0.0)
