"""NMPC computing tau and tau_w over a previewed road: one compiled CasADi Function per solve, faster than real time.

Conventions: SPEC section 1 (state ``x = [x, y, theta, xdot, ydot, thetadot]``, input ``u = [tau, tau_w]``,
SI units inside, km/h on the command line).

- ``ocp``: the optimal control problem (cost, shooting map, DLQR terminal cost) and ``NMPCOptions`` (how it is
  solved: N, dt, n_sub, mode, iteration caps and tolerances; the problem file keeps the defaults of N and dt);
- ``riccati_qp``: a generic stage-wise QP with input boxes: a warm-started primal-dual active-set method
  (one Riccati sweep per iteration) with a Riccati interior-point fallback (no vehicle in it);
- ``sqp``: Gauss-Newton SQP (``rti``: one step per sample; ``converged``: to tolerance);
- ``ipopt``: the same OCP on IPOPT, the reference, its return status checked;
- ``build``: ``build_nmpc`` -> ``NMPC`` (compiled code cached in memory and on disk);
- ``controller``: the NMPC as the closed loop's controller (``sample.LoopController``: preview, warm start,
  solve, the fallback rule);
- ``closed_loop``: ``run_nmpc`` (the closed-loop sample called once per sample from Python, each sample timed,
  ``mode="ipopt"``), ``nmpc_loop`` (its ``sample.Loop`` for batches), ``closed_loop_cost``.

The command line is ``segway_ocp.cli.nmpc`` (``python -m segway_ocp.nmpc``).
"""

from .build import NMPC, FunctionSolve, build_nmpc, cache_dir
from .closed_loop import closed_loop_cost, nmpc_loop, quality_metrics, run_nmpc
from .controller import nmpc_controller
from .ocp import MODES, NMPCOptions, dlqr, stage_cost, stage_functions
from .status import Fallback, SolveStatus

__all__ = ["MODES", "NMPC", "NMPCOptions", "build_nmpc", "run_nmpc", "closed_loop_cost", "quality_metrics",
           "dlqr", "stage_functions", "stage_cost", "SolveStatus", "Fallback", "cache_dir", "FunctionSolve",
           "DEFAULT_N_SUB", "nmpc_loop", "nmpc_controller"]

DEFAULT_N_SUB = NMPCOptions().n_sub
