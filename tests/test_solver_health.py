"""Solver health in every record (issue 21, item 3): one status vocabulary (upright, fell, diverged), solver
failures, fallback and iteration-cap fractions in the NMPC's JSON and in every map cell, ``success`` that means what
it says, IPOPT's outputs named for what they are.

The NMPC is built without JIT here (CasADi's virtual machine: no gcc run), with short horizons.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from segway_ocp import nmpc
from segway_ocp.controllers import start_state
from segway_ocp.nmpc import SolveStatus
from segway_ocp.nmpc.ipopt import ipopt_status

from .problems import paper


def test_ipopt_counts_only_its_own_tolerance_as_success():
    """IPOPT calls Solved_To_Acceptable_Level a success (CasADi's ``success`` flag is true); the solve does not."""
    assert ipopt_status("Solve_Succeeded", True, True) is SolveStatus.SUCCESS
    assert ipopt_status("Solved_To_Acceptable_Level", True, True) is SolveStatus.IPOPT_ACCEPTABLE
    assert not SolveStatus.IPOPT_ACCEPTABLE.ok
    assert ipopt_status("Maximum_Iterations_Exceeded", False, True) is SolveStatus.MAX_ITER
    assert ipopt_status("Infeasible_Problem_Detected", False, True) is SolveStatus.IPOPT_FAILED
    assert ipopt_status("Solve_Succeeded", True, False) is SolveStatus.NONFINITE


def test_ipopt_stopped_at_its_acceptable_level_is_a_failure_and_its_outputs_are_named():
    """An IPOPT told to accept its first iterate (acceptable tolerances 1e10, tol 1e-30) returns
    Solved_To_Acceptable_Level: a failed solve; its constraint violation is named so, its ``kkt`` not computed."""
    p = paper()
    loose = {"ipopt.tol": 1e-30, "ipopt.acceptable_iter": 1, "ipopt.acceptable_tol": 1e10,
             "ipopt.acceptable_constr_viol_tol": 1e10, "ipopt.acceptable_dual_inf_tol": 1e10,
             "ipopt.acceptable_compl_inf_tol": 1e10, "ipopt.acceptable_obj_change_tol": 1e20}
    x0 = start_state(5.0, 0.1)
    for options, status in ((None, SolveStatus.SUCCESS), (loose, SolveStatus.IPOPT_ACCEPTABLE)):
        nm = nmpc.build_nmpc(p, 5.0, mode="ipopt", jit=False, horizon=5, ipopt_options=options)
        r = nm.first_move(x0, speed=5.0)
        assert r["status"] == status, r["return_status"]
        assert math.isnan(r["kkt"]) and r["constraint_violation"] >= 0 and "dual_infeasibility" in r
    assert r["return_status"] == "Solved_To_Acceptable_Level"


def _weak_paper(tmp_path) -> str:
    """The paper problem with torque limits of 0.05 N m: no controller holds a 10 deg tilt."""
    from segway_ocp.problem import problem_dir

    text = (problem_dir() / "paper.toml").read_text(encoding="utf-8")
    text = text.replace("tau_max = 23.5 ", "tau_max = 0.05 ").replace("tau_w_max = 23.5 ", "tau_w_max = 0.05 ")
    path = tmp_path / "weak.toml"
    path.write_text(text, encoding="utf-8")
    return str(path)


def _record(capsys) -> dict:
    import json

    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_every_record_speaks_one_status_vocabulary(tmp_path, capsys):
    """The NMPC's record and the DLQR's beside it say ``fell`` on a run that fell (the NMPC's was null), a law's
    ``upright`` on one that did not (it said ``completed``); the NMPC's carries its solver figures."""
    from segway_ocp.cli import nmpc as cli_nmpc
    from segway_ocp.cli import simulate as cli_simulate
    from segway_ocp.results import RunStatus

    argv = ["--problem", _weak_paper(tmp_path), "--no-jit", "--horizon", "5", "--duration", "1", "--theta0", "10",
            "--out", str(tmp_path / "o"), "--json"]
    assert cli_nmpc.main(argv) == 0
    rec = _record(capsys)
    assert rec["status"] == "fell" and rec["fell"] and not rec["success"] and rec["t_end_s"] < 1.0
    assert rec["lqr"]["status"] == "fell" and not rec["lqr"]["success"]
    assert rec["solver_failures"] == 0 and rec["fallback_fraction"] == 0.0 and rec["max_iter_fraction"] == 0.0
    assert rec["lqr"]["solver_failures"] is None and rec["lqr"]["fallback_fraction"] is None  # no solver
    assert cli_simulate.main(["--controller", "pd", "--duration", "0.2", "--speed", "10", "--out",
                              str(tmp_path / "s"), "--json"]) == 0
    rec = _record(capsys)
    assert rec["status"] == "upright" and rec["success"]
    assert [s.word for s in RunStatus] == ["upright", "fell", "diverged", "integrator_failed"]


def test_a_run_with_failed_solves_is_no_success():
    """Four injected solver failures on a run that stays upright: ``success`` false, the reason in the message,
    the fallback fraction 4 / 50 in the record (results.run_success)."""
    from segway_ocp import Road
    from segway_ocp.results import closed_loop_record

    p = paper()
    nm = nmpc.build_nmpc(p, 0.0, mode="rti", jit=False, horizon=10)
    res = nmpc.run_nmpc(p, Road.flat(50.0), duration=1.0, nmpc=nm, deadline=None, x0=start_state(0.0, 0.05),
                        faults=range(5, 9))
    rec = closed_loop_record(res)
    assert rec["status"] == "upright" and not rec["fell"]
    assert rec["success"] is False and "4 failed solves of 50" in rec["message"]
    assert rec["solver_failures"] == 4 and rec["fallback_fraction"] == pytest.approx(4 / 50)
    clean = nmpc.run_nmpc(p, Road.flat(50.0), duration=1.0, nmpc=nm, deadline=None, x0=start_state(0.0, 0.05))
    assert closed_loop_record(clean)["success"] is True and clean.stats["solver_failures"] == 0


def _faulty_nmpc(problem, speed, settings):
    """The NMPC (RTI, N = 5, CasADi's VM) whose solves at samples 10 to 13 are declared failed (the step's ``fault``
    input, as ``run_nmpc(faults=...)`` injects it): a controller registered for a map."""
    import dataclasses

    import casadi as ca

    from segway_ocp import registry
    from segway_ocp._casadi import digest
    from segway_ocp.nmpc import NMPCOptions

    inner = registry.make("nmpc", problem, speed, options=NMPCOptions.from_problem(problem, horizon=5, jit=False))

    def make_step(cap):
        step = inner.step(cap)
        ins = [ca.MX.sym(step.name_in(i), step.sparsity_in(i)) for i in range(step.n_in())]
        k, fault = ins[step.name_in().index("k")], ins[step.name_in().index("fault")]
        args = list(ins)
        args[step.name_in().index("fault")] = ca.logic_or(fault > 0.5, ca.logic_and(k >= 10, k < 14))
        return ca.Function("faulty_step", ins, step(*args), step.name_in(), step.name_out())

    return dataclasses.replace(inner, name="nmpc-faulty", make_step=make_step, key=digest("faulty", inner.key))


def test_a_map_cell_shows_the_failures_of_its_nmpc(monkeypatch, tmp_path):
    """A map of an NMPC forced to fail four solves per run: its NetCDF holds the failures, the fallback fraction
    and the run status per run, their sums and means per cell; a law's map holds zeros."""
    import xarray as xr

    from segway_ocp import registry
    from segway_ocp.analysis import stability as st

    from .problems import transporter

    monkeypatch.setitem(registry.CONTROLLERS, "nmpc-faulty", registry.Entry("nmpc-faulty", _faulty_nmpc, shared=False))
    maps = {}
    for name in ("nmpc-faulty", "pd"):
        spec = st.SweepSpec(problem=transporter(), controller=name, classes=("C",), speeds_kmh=(10.0,), seeds=(0, 1),
                            duration=1.5, settle_s=0.5, jit=False)
        path = tmp_path / f"{name}.nc"
        st.run_sweep(spec).dataset.to_netcdf(path, engine="h5netcdf")
        maps[name] = xr.load_dataset(path, engine="h5netcdf")
    ds, law = maps["nmpc-faulty"], maps["pd"]
    n = int(round(1.5 / 0.02))  # the NMPC's samples per run
    assert ds["run_status"].values.ravel().tolist() == [0, 0]  # upright: the fallbacks held it
    assert ds["solver_failures"].values.ravel().tolist() == [4, 4]
    np.testing.assert_allclose(ds["fallback_fraction"].values, 4 / n, rtol=1e-12)
    assert np.all(ds["max_iter_fraction"].values == 0.0)
    assert int(ds["solver_failures_total"].values[0, 0]) == 8
    assert float(ds["fallback_fraction_mean"].values[0, 0]) == pytest.approx(4 / n)
    assert "fallback" in ds["fallback_fraction"].attrs["long_name"]
    for var in ("solver_failures", "fallback_fraction", "max_iter_fraction", "solver_failures_total"):
        assert np.all(law[var].values == 0), var
