"""The same OCP on IPOPT (exact Hessian): the reference, with its own return status checked.

IPOPT relaxes every bound by ``bound_relax_factor`` (1e-8 relative by default) and would return inputs a hair
outside the torque limits; ``honor_original_bounds`` moves the solution back onto the original bounds, so an
input at its limit is exactly at it. IPOPT's return status decides the solve's status (``ipopt_status``): only
``Solve_Succeeded`` (its KKT conditions met to ``tol``) is ``SolveStatus.SUCCESS``; ``Solved_To_Acceptable_Level``
(met only to the looser ``acceptable_*`` tolerances, which IPOPT itself calls a success) is
``SolveStatus.IPOPT_ACCEPTABLE``, ``Maximum_Iterations_Exceeded`` ``SolveStatus.MAX_ITER`` (its ``max_iter``, as
the SQP's cap), every other status ``SolveStatus.IPOPT_FAILED``: failures, reported, never replaced silently.

With ``problem.motor`` the motor's envelope (``ocp`` module notes) is in g too, after the shooting gaps:
C x_k + D u_k - d <= 0 at every stage, the same rows as the Riccati QP's.

What IPOPT reports is named for what it is: ``constraint_violation`` (max |g| over the shooting gaps and the
envelope's violation [SI]) and
``dual_infeasibility`` (IPOPT's scaled dual infeasibility at its last iterate [-]). Neither is the KKT residual the
Riccati QP certifies, so the solve's ``kkt`` output is NaN (not computed) for IPOPT.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .ocp import NU, OCP
from .status import SolveStatus

__all__ = ["IpoptSolve", "IPOPT_OK", "ipopt_status"]

IPOPT_OK = ("Solve_Succeeded",)  #: IPOPT's return statuses that count as a solved OCP
_DEFAULTS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
             "ipopt.max_iter": 300, "ipopt.honor_original_bounds": "yes", "expand": True, "error_on_fail": False}


class IpoptSolve:
    """A solve with the call signature of the compiled solve Functions: ``(x0, ref, preview, plan, u_prev)``.

    Returns a dict with the outputs of ``sqp.SOLVE_OUTPUTS`` (``status`` from ``ipopt_status``, ``kkt`` NaN: not
    computed, ``sqp_iterations`` IPOPT's iteration count) plus ``return_status`` (IPOPT's string),
    ``constraint_violation`` (max |g| over the shooting gaps [SI]) and ``dual_infeasibility`` (IPOPT's, at its
    last iterate [-]).
    """

    def __init__(self, ocp: OCP, options: dict | None = None):
        N = ocp.N
        self.N = N
        x0, ref, preview, plan, u_prev = ocp.symbols()
        w = ca.MX.sym("w", plan.shape[0])
        npv = preview.numel()
        nx = self.nx = ocp.nx
        p = ca.MX.sym("p", nx + 2 + npv + NU)
        ppv = ca.reshape(p[nx + 2:nx + 2 + npv], preview.shape)
        f, gaps = ocp.objective_and_gaps(p[nx:nx + 2], ppv, w, p[-NU:])
        g = ca.vec(gaps)
        self.n_gap, self.n_rows = g.numel(), 0
        rows = ocp.envelope_rows(*ocp.unpack(w))
        if rows is not None:  # the motor's envelope: C x_k + D u_k - d <= 0 at every stage k < N
            g = ca.vertcat(g, ca.vec(rows))
            self.n_rows = rows.numel()
        opts = dict(_DEFAULTS)
        opts.update(options or {})
        self.solver = ca.nlpsol("nmpc_ipopt", "ipopt", {"x": w, "p": p, "f": f, "g": g}, opts)
        self.lim = np.tile(ocp.lim, N)
        self.n_x = nx * (N + 1)

    def __call__(self, x0, ref, preview, plan, u_prev) -> dict:
        x0 = np.asarray(x0, float).ravel()
        inf = np.full(self.nx * self.N, np.inf)
        lbx = np.concatenate([x0, -inf, -self.lim])
        ubx = np.concatenate([x0, inf, self.lim])
        par = np.concatenate([x0, np.ravel(ref), np.ravel(np.asarray(preview), order="F"), np.ravel(u_prev)])
        ubg = np.concatenate([np.zeros(self.n_gap), np.zeros(self.n_rows)])
        lbg = np.concatenate([np.zeros(self.n_gap), np.full(self.n_rows, -np.inf)])
        r = self.solver(x0=np.ravel(plan), p=par, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        st = self.solver.stats()
        w = np.asarray(r["x"]).ravel()
        ret = str(st.get("return_status", "unknown"))
        status = ipopt_status(ret, bool(st.get("success", False)), bool(np.all(np.isfinite(w))))
        inf_du = st.get("iterations", {}).get("inf_du") or [np.nan]
        return {"u0": w[self.n_x:self.n_x + NU].copy(), "plan_out": w, "status": int(status),
                "objective": float(r["f"]), "kkt": np.nan,
                "constraint_violation": _violation(np.asarray(r["g"]).ravel(), self.n_gap),
                "dual_infeasibility": float(inf_du[-1]),
                "sqp_iterations": float(st.get("iter_count", 0)), "qp_iterations": 0.0, "step_inf": 0.0,
                "return_status": ret}


def _violation(g, n_gap: int) -> float:
    """max |gap| over the shooting gaps and max(0, row) over the motor's rows (after the gaps) [SI]."""
    return float(max(np.max(np.abs(g[:n_gap])), np.max(g[n_gap:], initial=0.0)))


def ipopt_status(return_status: str, success: bool, finite: bool) -> SolveStatus:
    """The solve's status from IPOPT's ``return_status``, CasADi's ``success`` flag and whether the solution is
    finite: SUCCESS only for ``Solve_Succeeded`` (module notes)."""
    if not finite:
        return SolveStatus.NONFINITE
    if return_status in IPOPT_OK and success:
        return SolveStatus.SUCCESS
    if return_status == "Solved_To_Acceptable_Level":
        return SolveStatus.IPOPT_ACCEPTABLE
    if return_status == "Maximum_Iterations_Exceeded":
        return SolveStatus.MAX_ITER
    return SolveStatus.IPOPT_FAILED
