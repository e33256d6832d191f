"""Gauss-Newton SQP on the OCP with the Riccati QP (active set, interior-point fallback): RTI or to tolerance.

- ``rti``: one Gauss-Newton step per sample from the shifted plan (real-time iteration).
- ``converged``: the same step iterated until max |du| / u_max and max |dx| fall below ``tol`` (at most
  ``max_iter`` steps, evaluated lazily through ``Function.conditional``). With each QP solved to its KKT
  tolerance, a vanishing step is a KKT point of the NLP (the Gauss-Newton Hessian changes only the path).
  Globalised by a backtracking line search on the l1 merit phi(w) = f(w) + rho ||c(w)||_1 (c: the initial-state
  and shooting gaps): the step length alpha = 1, 1/2, ... 1/2^(LINE_SEARCH_HALVINGS) is the first with
  phi(w + alpha dw) <= phi(w) + ARMIJO alpha D, D = g'dw - rho ||c||_1 the merit's directional derivative
  (g'dw from the QP's own gradients); rho is raised within a solve so that D <= -(1/2) rho ||c||_1 - (1/2)
  dw' H dw (Nocedal and Wright, eq. 18.36, sigma = 1). The full step is evaluated first and the halvings only
  when it is refused (``Function.conditional``); a step refused at every length is taken at the shortest. RTI
  (and RTI's first, converged solve) takes the full step, as real-time iteration does.

Every QP is solved by ``riccati_qp`` to its KKT residual: primal-dual active-set iterations warm-started from
the plan's inputs at their bounds (the previous solution's active set, shifted), the interior-point method
when they do not certify; a QP that is not certified by either makes the solve's status ``QP_NOT_CONVERGED``.
``qp_iterations`` counts both (Riccati factorisations). With ``problem.motor`` the QP carries the motor's
envelope as general rows (``ocp`` module notes), so a plan that satisfies the rows at the QP's tolerance is what
a converged solve returns; the rows are not clipped afterwards (only the box's round-off is).
"""

from __future__ import annotations

import casadi as ca

from .ocp import NU, OCP
from .riccati_qp import QPDims, qp_solver
from .status import SolveStatus

__all__ = ["SOLVE_INPUTS", "SOLVE_OUTPUTS", "sqp_function"]

#: Inputs and outputs of every NMPC solve Function (named).
SOLVE_INPUTS = ("x0", "ref", "preview", "plan", "u_prev")
SOLVE_OUTPUTS = ("u0", "plan_out", "status", "objective", "kkt", "sqp_iterations", "qp_iterations", "step_inf")


LINE_SEARCH_HALVINGS = 6  #: the shortest step of the line search is 2^-6 of the Gauss-Newton step
ARMIJO = 1e-4  #: sufficient-decrease fraction of the merit's directional derivative
#: the NLP's KKT test of the line-searched SQP: the step's H-norm (1/2 dw'H dw, the Lagrangian gradient's
#: H^-1-norm with the QP's multipliers) below KKT_DUAL (1 + |f|), and the l1 gaps below KKT_PRIMAL [SI]
KKT_DUAL, KKT_PRIMAL = 1e-8, 1e-8
STEP_OUTPUTS = ("plan_out", "objective", "kkt", "qp_ok", "qp_iterations", "step_inf", "rho_next", "alpha",
                "nlp_ok", "merit_slope")


def merit_function(ocp: OCP) -> ca.Function:
    """``merit(x0, ref, preview, plan, u_prev, rho) -> (phi, f, ||c||_1)``: the l1 merit of a plan, the NLP
    objective f and the l1 norm of its gaps (initial state and shooting)."""
    syms = ocp.symbols()
    rho = ca.MX.sym("rho")
    x0, ref, preview, plan, u_prev = syms
    f, gaps = ocp.objective_and_gaps(ref, preview, plan, u_prev)
    c1 = ca.sum1(ca.fabs(x0 - ocp.unpack(plan)[0][:, 0])) + ca.sum1(ca.sum2(ca.fabs(gaps)))
    return ca.Function("sqp_merit", [*syms, rho], [f + rho * c1, f, c1], [*SOLVE_INPUTS, "rho"],
                       ["phi", "f", "c1"])


def _halving(merit: ca.Function, syms, W) -> ca.Function:
    """``lazy(accepted, x0, ref, preview, u_prev, rho, w, dw, alpha) -> (alpha', phi(alpha'))``: one halving of
    the step length and the merit there, evaluated only when not ``accepted`` (``Function.conditional``: its
    case 0)."""
    x0, ref, preview, _, u_prev = syms
    rho, a = ca.MX.sym("rho"), ca.MX.sym("a")
    w, dw = ca.MX.sym("w", W.sparsity()), ca.MX.sym("dw", W.sparsity())
    ins = [x0, ref, preview, u_prev, rho, w, dw, a]
    ph = merit(x0, ref, preview, w + (a / 2) * dw, u_prev, rho)[0]
    try_half = ca.Function("ls_half", ins, [a / 2, ph])
    keep = ca.Function("ls_keep", ins, [a, ca.MX(0)])
    return ca.Function.conditional("ls_lazy", [try_half], keep)


def _sqp_step(ocp: OCP, qp: ca.Function, line_search: bool = False) -> ca.Function:
    """One Gauss-Newton step: (x0, ref, preview, plan, u_prev, rho) -> (plan, objective, kkt, qp_ok, qp_it, step,
    rho, alpha); with ``line_search`` the step's length from the merit (module notes), else the full step."""
    N = ocp.N
    syms = ocp.symbols()
    x0, ref, preview, plan, u_prev = syms
    rho_in = ca.MX.sym("rho")
    data, X, U, obj = ocp.qp_data(*syms)
    sol = qp.call({k: data[k] for k in qp.name_in()})
    lim = ca.repmat(ca.DM(ocp.lim), 1, N)
    DU, DX = sol["u"], sol["x"][:ocp.nx, :]
    step = ca.fmax(ca.mmax(ca.fabs(DU) / lim), ca.mmax(ca.fabs(DX[:, 1:])))
    kkt = ca.fmax(ca.fmax(sol["stationarity"], sol["complementarity"]), sol["feasibility"])
    alpha, rho, nlp_ok, D = ca.MX(1), rho_in, ca.MX(0), ca.MX(0)
    if line_search:
        merit = merit_function(ocp)
        # g'dw from the QP's gradients (the stage states z = (dx, du_prev), the inputs, the terminal state)
        gdw = ca.sum1(ca.sum2(data["q"] * sol["x"][:, :N])) + ca.sum1(ca.sum2(data["r"] * DU)) \
            + ca.dot(data["qN"], sol["x"][:, N])
        quad = ca.fmax(2 * (sol["objective"] - gdw), 0)  # dw' H dw: the QP's objective is 1/2 dw'H dw + g'dw
        _, f0, c1 = merit(*syms, 0)
        rho = ca.fmax(rho_in, ca.if_else(c1 > 0, 2 * (gdw + 0.5 * quad) / ca.fmax(c1, 1e-300), 0) + 1e-6)
        D = gdw - rho * c1
        nlp_ok = ca.logic_and(0.5 * quad <= KKT_DUAL * (1 + ca.fabs(f0)), c1 <= KKT_PRIMAL)
        phi0 = f0 + rho * c1
        dW = ocp.pack(DX, DU)
        phi1 = merit(x0, ref, preview, plan + dW, u_prev, rho)[0]
        lazy = _halving(merit, syms, plan)
        alpha, phi_a = ca.MX(1), phi1
        for _ in range(LINE_SEARCH_HALVINGS):
            refused = ca.logic_not(phi_a <= phi0 + ARMIJO * alpha * D)  # NaN: refused
            # Function.conditional runs its case at index 0: the halving when refused, the pass-through else
            a_new, ph = lazy(1 - refused, x0, ref, preview, u_prev, rho, plan, dW, alpha)
            alpha, phi_a = ca.if_else(refused, a_new, alpha), ca.if_else(refused, ph, phi_a)
    Un = ca.fmin(ca.fmax(U + alpha * DU, -lim), lim)  # the QP keeps U + DU inside; this only removes round-off
    return ca.Function("sqp_step", [*syms, rho_in], [ocp.pack(X + alpha * DX, Un), obj, kkt, sol["converged"],
                                                     sol["iterations"], step, rho, alpha, nlp_ok, D],
                       [*SOLVE_INPUTS, "rho"], list(STEP_OUTPUTS))


def _status(ocp: OCP, plan, qp_ok, sqp_ok):
    finite = ca.sum1(ca.fabs(plan)) < 1e300  # NaN compares false
    return ca.if_else(finite, ca.if_else(qp_ok, ca.if_else(sqp_ok, int(SolveStatus.SUCCESS),
                                                           int(SolveStatus.MAX_ITER)),
                                         int(SolveStatus.QP_NOT_CONVERGED)), int(SolveStatus.NONFINITE))


def sqp_function(ocp: OCP, name: str, *, max_iter: int | None, tol: float, qp_iter: int,
                 qp_tol: float, line_search: bool = False) -> ca.Function:
    """The solve Function (not compiled): one SQP step (``max_iter`` None, RTI) or iterated to ``tol``, each
    step's length from the merit's line search with ``line_search`` (module notes; mode ``converged``).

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
    qp = qp_solver(QPDims(ocp.nx + NU, NU, ocp.N, ocp.qp_patterns(), nc=ocp.nc), max_iter=qp_iter, tol=qp_tol,
                   as_iter=ocp.opts.qp_as_iter, name="riccati_qp")
    step = _sqp_step(ocp, qp, line_search=line_search and max_iter is not None)
    x0, ref, preview, plan, u_prev = syms = ocp.symbols()
    if max_iter is None:
        w, obj, kkt, qp_ok, qp_it, dstep, *_ = step(*syms, 0)
        sqp_ok, iters = ca.MX(1), ca.MX(1)
    else:
        rho_s = ca.MX.sym("rho")
        keep = ca.Function("sqp_keep", [*syms, rho_s], [plan, 0, 0, 1, 0, 0, rho_s, 0, 0, 0], [*SOLVE_INPUTS, "rho"],
                           list(STEP_OUTPUTS))
        lazy = ca.Function.conditional("sqp_lazy", [step], keep)
        w, obj, kkt, qp_ok, qp_it, dstep = plan, ca.MX(0), ca.MX(0), ca.MX(1), ca.MX(0), ca.MX(0)
        done, iters, rho, nlp_ok = ca.MX(0), ca.MX(0), ca.MX(0), ca.MX(0)
        for _ in range(max_iter):
            out = lazy(done, x0, ref, preview, w, u_prev, rho)
            ran = 1 - done
            iters = iters + ran
            w, rho = out[0], out[6]
            obj, kkt, qp_ok, qp_it, dstep, nlp_ok = (ca.if_else(ran, o, p) for o, p in
                                                     zip((*out[1:6], out[8]), (obj, kkt, qp_ok, qp_it, dstep, nlp_ok)))
            # converged: the Gauss-Newton step (before its line search) below tol, or (line search) the NLP's
            # KKT test at the iterate the step started from; or a failed QP
            done = ca.if_else(ran, ca.logic_or(ca.logic_or(out[5] < tol, out[8]), 1 - out[3]), done)
        sqp_ok = ca.logic_and(done, ca.logic_or(dstep < tol, nlp_ok))
    status = _status(ocp, w, qp_ok, sqp_ok)
    u0 = w[ocp.nx * (ocp.N + 1):ocp.nx * (ocp.N + 1) + NU]
    return ca.Function(name, list(syms), [u0, w, status, obj, kkt, iters, qp_it, dstep],
                       list(SOLVE_INPUTS), list(SOLVE_OUTPUTS))
