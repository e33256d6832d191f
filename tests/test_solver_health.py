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
