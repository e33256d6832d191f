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
    assert ipopt_status("Maximum_Iterations_Exceeded", False, True) is SolveStatus.IPOPT_FAILED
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
