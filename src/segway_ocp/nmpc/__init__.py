"""NMPC computing tau and tau_w over a previewed road: one compiled CasADi Function per solve, faster than real time.

Conventions: SPEC section 1 (state ``x = [x, y, theta, xdot, ydot, thetadot]``, input ``u = [tau, tau_w]``,
SI units inside, km/h on the command line).

- ``ocp``: the optimal control problem (cost, shooting map, DLQR terminal cost) and ``NMPCOptions`` (how it is
  solved: N, dt, n_sub, mode, iteration caps and tolerances; the problem file keeps the defaults of N and dt);
- ``riccati_qp``: a generic stage-wise QP with input boxes and general stage rows C x + D u <= d (the motor's
  envelope): a warm-started primal-dual active-set method (one Riccati sweep per iteration) with a Riccati
  interior-point fallback (no vehicle in it; ``_riccati_stages`` holds its SX stage functions);
- ``sqp``: Gauss-Newton SQP (``rti``: one step per sample; ``converged``: to tolerance);
- ``ipopt``: the same OCP on IPOPT, the reference, its return status checked;
- ``build``: ``build_nmpc`` -> ``NMPC`` (compiled code cached in memory and on disk);
- ``controller``: the NMPC as the closed loop's controller (``sample.LoopController``: preview, warm start,
  solve, the fallback rule);
- ``closed_loop``: ``run_nmpc`` (the closed-loop sample called once per sample from Python, each sample timed,
  ``mode="ipopt"``), ``nmpc_loop`` (its ``sample.Loop`` for batches), ``closed_loop_cost``.

The command line is ``segway_ocp.cli.nmpc`` (``python -m segway_ocp.nmpc``).
"""

from .._lazy import lazy_getattr

__all__ = ["MODES", "NMPC", "NMPCOptions", "build_nmpc", "run_nmpc", "closed_loop_cost", "quality_metrics",
           "dlqr", "stage_functions", "stage_cost", "SolveStatus", "Fallback", "cache_dir", "FunctionSolve",
           "DEFAULT_N_SUB", "nmpc_loop", "nmpc_controller"]

# the names load from their modules on first use: ``python -m segway_ocp.nmpc --help`` imports no CasADi
_LAZY = {"NMPC": "build", "FunctionSolve": "build", "build_nmpc": "build", "cache_dir": "build",
         "closed_loop_cost": "closed_loop", "nmpc_loop": "closed_loop", "quality_metrics": "closed_loop",
         "run_nmpc": "closed_loop", "nmpc_controller": "controller", "MODES": "ocp", "NMPCOptions": "ocp",
         "dlqr": "ocp", "stage_cost": "ocp", "stage_functions": "ocp", "Fallback": "status", "SolveStatus": "status"}


_lazy = lazy_getattr(__name__, _LAZY, globals())


def __getattr__(name):
    """The package's names, imported from their modules on first use (``DEFAULT_N_SUB``: NMPCOptions' default)."""
    if name == "DEFAULT_N_SUB":
        return _lazy("NMPCOptions")().n_sub
    return _lazy(name)
