"""Gauss-Newton SQP on the OCP with the Riccati QP (active set, interior-point fallback): RTI or to tolerance.

- ``rti``: one Gauss-Newton step per sample from the shifted plan (real-time iteration).
- ``converged``: the same step iterated until max |du| / u_max and max |dx| fall below ``tol`` (at most
  ``max_iter`` steps, evaluated lazily through ``Function.conditional``). With each QP solved to its KKT
  tolerance, a vanishing step is a KKT point of the NLP (the Gauss-Newton Hessian changes only the path).

Every QP is solved by ``riccati_qp`` to its KKT residual: primal-dual active-set iterations warm-started from
the plan's inputs at their bounds (the previous solution's active set, shifted), the interior-point method
when they do not certify; a QP that is not certified by either makes the solve's status ``QP_NOT_CONVERGED``.
``qp_iterations`` counts both (Riccati factorisations). With ``problem.motor`` the QP carries the motor's
envelope as general rows (``ocp`` module notes), so a plan that satisfies the rows at the QP's tolerance is what
a converged solve returns; the rows are not clipped afterwards (only the box's round-off is).
"""

from __future__ import annotations

import casadi as ca

from .ocp import NU, NX, OCP
from .riccati_qp import QPDims, qp_solver
from .status import SolveStatus

__all__ = ["SOLVE_INPUTS", "SOLVE_OUTPUTS", "sqp_function"]

#: Inputs and outputs of every NMPC solve Function (named).
SOLVE_INPUTS = ("x0", "ref", "preview", "plan", "u_prev")
SOLVE_OUTPUTS = ("u0", "plan_out", "status", "objective", "kkt", "sqp_iterations", "qp_iterations", "step_inf")


def _sqp_step(ocp: OCP, qp: ca.Function) -> ca.Function:
    """One Gauss-Newton step: (x0, ref, preview, plan, u_prev) -> (plan, objective, kkt, qp_ok, qp_it, step)."""
    N = ocp.N
    syms = ocp.symbols()
    data, X, U, obj = ocp.qp_data(*syms)
    sol = qp.call({k: data[k] for k in qp.name_in()})
    lim = ca.repmat(ca.DM(ocp.lim), 1, N)
    DU, DX = sol["u"], sol["x"][:NX, :]
    Un = ca.fmin(ca.fmax(U + DU, -lim), lim)  # the QP keeps U + DU inside; this only removes round-off
    step = ca.fmax(ca.mmax(ca.fabs(DU) / lim), ca.mmax(ca.fabs(DX[:, 1:])))
    kkt = ca.fmax(ca.fmax(sol["stationarity"], sol["complementarity"]), sol["feasibility"])
    return ca.Function("sqp_step", list(syms), [ocp.pack(X + DX, Un), obj, kkt, sol["converged"],
                                                sol["iterations"], step],
                       list(SOLVE_INPUTS), ["plan_out", "objective", "kkt", "qp_ok", "qp_iterations", "step_inf"])


def _status(ocp: OCP, plan, qp_ok, sqp_ok):
    finite = ca.sum1(ca.fabs(plan)) < 1e300  # NaN compares false
    return ca.if_else(finite, ca.if_else(qp_ok, ca.if_else(sqp_ok, int(SolveStatus.SUCCESS),
                                                           int(SolveStatus.MAX_ITER)),
                                         int(SolveStatus.QP_NOT_CONVERGED)), int(SolveStatus.NONFINITE))


def sqp_function(ocp: OCP, name: str, *, max_iter: int | None, tol: float, qp_iter: int,
                 qp_tol: float) -> ca.Function:
    """The solve Function (not compiled): one SQP step (``max_iter`` None, RTI) or iterated to ``tol``.

    Returns
    -------
    casadi.Function
        Inputs ``SOLVE_INPUTS``: ``x0`` (6), ``ref = [s_ref, v]`` (reference position [m] and speed [m/s]
        now), ``preview`` (2, 2 n_sub N + 1) road heights and slopes, ``plan`` (6 (N + 1) + 2 N) the warm
        start aligned to now, ``u_prev`` (2) the input applied last. Outputs ``SOLVE_OUTPUTS``: ``u0``,
        ``plan_out``, ``status`` (a ``SolveStatus`` code), ``objective`` (NLP objective at the last
        linearisation point), ``kkt`` (the last QP's KKT residual), ``sqp_iterations``, ``qp_iterations``
        (of the last QP) and ``step_inf`` (the last step, max |du| / u_max and |dx|).
    """
    qp = qp_solver(QPDims(NX + NU, NU, ocp.N, ocp.qp_patterns(), nc=ocp.nc), max_iter=qp_iter, tol=qp_tol,
                   as_iter=ocp.opts.qp_as_iter, name="riccati_qp")
    step = _sqp_step(ocp, qp)
    x0, ref, preview, plan, u_prev = syms = ocp.symbols()
    if max_iter is None:
        w, obj, kkt, qp_ok, qp_it, dstep = step(*syms)
        sqp_ok, iters = ca.MX(1), ca.MX(1)
    else:
        keep = ca.Function("sqp_keep", list(syms), [plan, 0, 0, 1, 0, 0], list(SOLVE_INPUTS),
                           ["plan_out", "objective", "kkt", "qp_ok", "qp_iterations", "step_inf"])
        lazy = ca.Function.conditional("sqp_lazy", [step], keep)
        w, obj, kkt, qp_ok, qp_it, dstep = plan, ca.MX(0), ca.MX(0), ca.MX(1), ca.MX(0), ca.MX(0)
        done, iters = ca.MX(0), ca.MX(0)
        for _ in range(max_iter):
            out = lazy(done, x0, ref, preview, w, u_prev)
            ran = 1 - done
            iters = iters + ran
            w = out[0]
            obj, kkt, qp_ok, qp_it, dstep = (ca.if_else(ran, o, p) for o, p in
                                             zip(out[1:], (obj, kkt, qp_ok, qp_it, dstep)))
            done = ca.if_else(ran, ca.logic_or(out[5] < tol, 1 - out[3]), done)  # converged, or a failed QP
        sqp_ok = ca.logic_and(done, dstep < tol)
    status = _status(ocp, w, qp_ok, sqp_ok)
    u0 = w[NX * (ocp.N + 1):NX * (ocp.N + 1) + NU]
    return ca.Function(name, list(syms), [u0, w, status, obj, kkt, iters, qp_it, dstep],
                       list(SOLVE_INPUTS), list(SOLVE_OUTPUTS))
