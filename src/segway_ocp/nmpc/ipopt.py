"""The same OCP on IPOPT (exact Hessian): the reference, with its own return status checked.

IPOPT relaxes every bound by ``bound_relax_factor`` (1e-8 relative by default) and would return inputs a hair
outside the torque limits; ``honor_original_bounds`` moves the solution back onto the original bounds, so an
input at its limit is exactly at it. IPOPT's return status decides the solve's status: anything but
``Solve_Succeeded`` (or ``Solved_To_Acceptable_Level``) is ``SolveStatus.IPOPT_FAILED``, reported, never
replaced silently.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .ocp import NU, NX, OCP
from .status import SolveStatus

__all__ = ["IpoptSolve", "IPOPT_OK"]

IPOPT_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
_DEFAULTS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
             "ipopt.max_iter": 300, "ipopt.honor_original_bounds": "yes", "expand": True, "error_on_fail": False}


class IpoptSolve:
    """A solve with the call signature of the compiled solve Functions: ``(x0, ref, preview, plan, u_prev)``.

    Returns a dict with the outputs of ``sqp.SOLVE_OUTPUTS`` (``kkt`` is IPOPT's max constraint violation,
    ``sqp_iterations`` its iteration count) plus ``return_status`` (IPOPT's string).
    """

    def __init__(self, ocp: OCP, options: dict | None = None):
        N = ocp.N
        self.N = N
        x0, ref, preview, plan, u_prev = ocp.symbols()
        w = ca.MX.sym("w", plan.shape[0])
        npv = preview.numel()
        p = ca.MX.sym("p", NX + 2 + npv + NU)
        ppv = ca.reshape(p[NX + 2:NX + 2 + npv], preview.shape)
        f, gaps = ocp.objective_and_gaps(p[NX:NX + 2], ppv, w, p[-NU:])
        opts = dict(_DEFAULTS)
        opts.update(options or {})
        self.solver = ca.nlpsol("nmpc_ipopt", "ipopt", {"x": w, "p": p, "f": f, "g": ca.vec(gaps)}, opts)
        self.lim = np.tile(ocp.lim, N)
        self.n_x = NX * (N + 1)

    def __call__(self, x0, ref, preview, plan, u_prev) -> dict:
        x0 = np.asarray(x0, float).ravel()
        inf = np.full(NX * self.N, np.inf)
        lbx = np.concatenate([x0, -inf, -self.lim])
        ubx = np.concatenate([x0, inf, self.lim])
        par = np.concatenate([x0, np.ravel(ref), np.ravel(np.asarray(preview), order="F"), np.ravel(u_prev)])
        r = self.solver(x0=np.ravel(plan), p=par, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
        st = self.solver.stats()
        w = np.asarray(r["x"]).ravel()
        ret = str(st.get("return_status", "unknown"))
        if not np.all(np.isfinite(w)):
            status = SolveStatus.NONFINITE
        elif ret in IPOPT_OK and st.get("success", False) or ret == "Solved_To_Acceptable_Level":
            status = SolveStatus.SUCCESS
        else:
            status = SolveStatus.IPOPT_FAILED
        return {"u0": w[self.n_x:self.n_x + NU].copy(), "plan_out": w, "status": int(status),
                "objective": float(r["f"]), "kkt": float(np.max(np.abs(np.asarray(r["g"])))),
                "sqp_iterations": float(st.get("iter_count", 0)), "qp_iterations": 0.0, "step_inf": 0.0,
                "return_status": ret}
