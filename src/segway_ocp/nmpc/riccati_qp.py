"""A stage-wise optimal-control QP with input boxes, solved by a Riccati-based primal-dual interior-point method.

Nothing here knows the vehicle. The QP (stage k = 0 .. N-1, states x_k in R^nx, inputs u_k in R^nu)::

    min  sum_k [ 1/2 x_k' Q_k x_k + u_k' S_k x_k + 1/2 u_k' R_k u_k + q_k' x_k + r_k' u_k ]
         + 1/2 x_N' Q_N x_N + q_N' x_N
    s.t. x_0 given,  x_{k+1} = A_k x_k + B_k u_k + c_k,  lb_k <= u_k <= ub_k

The states are eliminated by the dynamics (every iterate is dynamically feasible), so the iterate is the input
sequence u with the bound multipliers lam_lb, lam_ub >= 0 and the slacks s_lb = u - lb, s_ub = ub - u > 0.
One iteration (Mehrotra's predictor-corrector, as in HPIPM's Riccati IPM):

1. the barrier Hessian D = lam_lb / s_lb + lam_ub / s_ub is added to R_k and the Riccati recursion is
   factored once (P_k, the gains K_k and (R_k + D_k + B_k' P_{k+1} B_k)^-1);
2. the affine (predictor) step solves the LQ subproblem with the stage gradients at the iterate; the
   centring sigma = (mu_aff / mu)^3 and the second-order term Ds_aff Dlam_aff give the corrector right-hand
   side, solved by a second backward sweep on the same factors;
3. one step length for primal and dual (fraction to the boundary 0.995).

Convergence is measured by the KKT residual, never by a short step: the stationarity
``max |g_k + B_k' pi_{k+1} - lam_lb + lam_ub|`` (g the stage input gradient, pi the costates of the adjoint
recursion) and the complementarity ``max(s lam)``. Iterations stop (``Function.conditional``: the remaining
ones pass the iterate through) once both are below ``tol``.

The solver is one CasADi Function of MX graphs around small SX stage functions (``mapaccum`` over the stages),
so it embeds in a larger graph (the SQP) and JIT-compiles with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

__all__ = ["QPDims", "qp_solver", "QP_INPUTS", "QP_OUTPUTS"]

#: Inputs of the solve Function, in order (shapes for dims nx, nu, N).
QP_INPUTS = ("x0", "A", "B", "c", "Q", "S", "R", "q", "r", "QN", "qN", "lb", "ub", "u_init")
#: Outputs of the solve Function.
QP_OUTPUTS = ("u", "x", "lam", "objective", "stationarity", "complementarity", "iterations", "converged")
_TAU = 0.995  # fraction to the boundary (at least)


@dataclass(frozen=True)
class QPDims:
    """Dimensions of the stage-wise QP: ``nx`` states, ``nu`` inputs, ``N`` stages."""

    nx: int
    nu: int
    N: int

    def shapes(self) -> dict:
        """Shape of every input of the solve Function: block rows of stage matrices side by side."""
        nx, nu, N = self.nx, self.nu, self.N
        return {"x0": (nx, 1), "A": (nx, nx * N), "B": (nx, nu * N), "c": (nx, N), "Q": (nx, nx * N),
                "S": (nu, nx * N), "R": (nu, nu * N), "q": (nx, N), "r": (nu, N), "QN": (nx, nx), "qN": (nx, 1),
                "lb": (nu, N), "ub": (nu, N), "u_init": (nu, N)}


def _rev(M, blk: int):
    """Reverse the order of the column blocks (width ``blk``) of M (backward sweeps run as mapaccum)."""
    n = M.shape[1] // blk
    return M[:, [b * blk + j for b in reversed(range(n)) for j in range(blk)]]


class _Stages:
    """The SX stage functions of the recursions."""

    def __init__(self, d: QPDims):
        nx, nu = d.nx, d.nu
        x, dx = ca.SX.sym("x", nx), ca.SX.sym("dx", nx)
        u = ca.SX.sym("u", nu)
        A, B, c = ca.SX.sym("A", nx, nx), ca.SX.sym("B", nx, nu), ca.SX.sym("c", nx)
        Q, S, R = ca.SX.sym("Q", nx, nx), ca.SX.sym("S", nu, nx), ca.SX.sym("R", nu, nu)
        q, r = ca.SX.sym("q", nx), ca.SX.sym("r", nu)
        self.roll = ca.Function("qp_roll", [x, A, B, c, u], [A @ x + B @ u + c])
        gq = Q @ x + S.T @ u + q
        gr = S @ x + R @ u + r
        val = 0.5 * ca.bilin(Q, x, x) + ca.dot(u, S @ x) + 0.5 * ca.bilin(R, u, u) + ca.dot(q, x) + ca.dot(r, u)
        self.grad = ca.Function("qp_grad", [x, u, Q, S, R, q, r], [gq, gr, val])
        # adjoint (backward): pi_k = gq_k + A' pi_{k+1}; reduced input gradient gr_k + B' pi_{k+1}
        pi = ca.SX.sym("pi", nx)
        self.adjoint = ca.Function("qp_adjoint", [pi, A, B, q, r], [q + A.T @ pi, r + B.T @ pi])
        # Riccati factorisation (backward) with the barrier Hessian D added to R
        P = ca.SX.sym("P", nx * nx)
        D = ca.SX.sym("D", nu)
        Pm = ca.reshape(P, nx, nx)
        Ruu = R + ca.diag(D) + B.T @ Pm @ B
        Rux = S + B.T @ Pm @ A
        Ri = ca.inv(Ruu)
        K = -Ri @ Rux
        Pn = Q + A.T @ Pm @ A + Rux.T @ K
        Pn = 0.5 * (Pn + Pn.T)
        self.factor = ca.Function("qp_factor", [P, A, B, Q, S, R, D], [ca.vec(Pn), ca.vec(K), ca.vec(Ri)])
        # backward solve for a linear term (q, r) on the factors; forward sweep of the step (dx_0 = 0)
        p = ca.SX.sym("p", nx)
        Kv, Riv = ca.SX.sym("K", nu * nx), ca.SX.sym("Ri", nu * nu)
        Km, Rim = ca.reshape(Kv, nu, nx), ca.reshape(Riv, nu, nu)
        ru = r + B.T @ p
        self.backsolve = ca.Function("qp_backsolve", [p, A, B, Kv, Riv, q, r],
                                     [q + A.T @ p + Km.T @ ru, -Rim @ ru])
        kff = ca.SX.sym("kff", nu)
        du = Km @ dx + kff
        self.forward = ca.Function("qp_forward", [dx, A, B, Kv, kff], [A @ dx + B @ du, du])


class _IPM:
    """MX graphs of one interior-point iteration on symbolic QP data."""

    def __init__(self, d: QPDims):
        self.d = d
        self.st = _Stages(d)
        self.data = {k: ca.MX.sym(k, *s) for k, s in d.shapes().items() if k != "u_init"}

    def rollout(self, u):
        D = self.data
        X = self.st.roll.mapaccum("qp_rollout", self.d.N)(D["x0"], D["A"], D["B"], D["c"], u)
        return ca.horzcat(D["x0"], X)

    def gradients(self, u):
        """States, stage gradients (gq, gr), objective and the reduced input gradient at the inputs u."""
        D, N, nx, nu = self.data, self.d.N, self.d.nx, self.d.nu
        X = self.rollout(u)
        gq, gr, val = self.st.grad.map(N)(X[:, :N], u, D["Q"], D["S"], D["R"], D["q"], D["r"])
        xN = X[:, N]
        gN = D["QN"] @ xN + D["qN"]
        obj = ca.sum2(val) + 0.5 * ca.bilin(D["QN"], xN, xN) + ca.dot(D["qN"], xN)
        _, gred = self.st.adjoint.mapaccum("qp_adjoint", N)(gN, _rev(D["A"], nx), _rev(D["B"], nu),
                                                             _rev(gq, 1), _rev(gr, 1))
        return X, gq, gr, gN, obj, _rev(gred, 1)

    def residuals(self, u, ll, lu):
        """(stationarity, complementarity, objective) at an iterate."""
        D = self.data
        X, _, _, _, obj, gred = self.gradients(u)
        stat = ca.mmax(ca.fabs(gred - ll + lu))
        comp = ca.fmax(ca.mmax((u - D["lb"]) * ll), ca.mmax((D["ub"] - u) * lu))
        return stat, comp, obj, X

    def _factor(self, Dg):
        D, N, nx, nu = self.data, self.d.N, self.d.nx, self.d.nu
        fac = self.st.factor.mapaccum("qp_factor", N)
        _, Ks, Ris = fac(ca.vec(D["QN"]), _rev(D["A"], nx), _rev(D["B"], nu), _rev(D["Q"], nx),
                         _rev(D["S"], nx), _rev(D["R"], nu), _rev(Dg, 1))
        return Ks, Ris  # in backward order

    def _solve(self, Ks, Ris, gq, gr, gN):
        """Input step of the LQ subproblem with stage linear terms (gq, gr), dx_0 = 0."""
        D, N, nx, nu = self.data, self.d.N, self.d.nx, self.d.nu
        _, kff = self.st.backsolve.mapaccum("qp_backsolve", N)(gN, _rev(D["A"], nx), _rev(D["B"], nu), Ks, Ris,
                                                               _rev(gq, 1), _rev(gr, 1))
        _, du = self.st.forward.mapaccum("qp_forward", N)(ca.MX.zeros(nx), D["A"], D["B"], _rev(Ks, 1),
                                                          _rev(kff, 1))
        return du

    @staticmethod
    def _max_step(v, dv):
        """Largest alpha in [0, 1] with v + alpha dv >= 0 (v > 0)."""
        ratio = ca.if_else(dv < 0, -v / ca.fmin(dv, -1e-300), 1e300)
        return ca.fmin(1.0, ca.mmin(ratio))

    def step(self, u, ll, lu):
        """One predictor-corrector iteration: (u, lam_lb, lam_ub) -> the next iterate."""
        D = self.data
        _, gq, gr, gN, _, _ = self.gradients(u)
        sl, su = u - D["lb"], D["ub"] - u
        m = 2 * u.numel()
        mu = (ca.dot(sl, ll) + ca.dot(su, lu)) / m
        Ks, Ris = self._factor(ll / sl + lu / su)
        # predictor (affine scaling)
        du_a = self._solve(Ks, Ris, gq, gr, gN)
        dll_a = -ll - ll / sl * du_a
        dlu_a = -lu + lu / su * du_a
        a_a = ca.fmin(ca.fmin(self._max_step(sl, du_a), self._max_step(su, -du_a)),
                      ca.fmin(self._max_step(ll, dll_a), self._max_step(lu, dlu_a)))
        mu_a = (ca.dot(sl + a_a * du_a, ll + a_a * dll_a) + ca.dot(su - a_a * du_a, lu + a_a * dlu_a)) / m
        sigma = ca.fmin(1.0, (mu_a / ca.fmax(mu, 1e-300)) ** 3)
        # corrector: complementarity targets sigma mu minus the predictor's second-order term
        wl = sigma * mu - du_a * dll_a
        wu = sigma * mu + du_a * dlu_a
        du = self._solve(Ks, Ris, gq, gr - wl / sl + wu / su, gN)
        dll = wl / sl - ll - ll / sl * du
        dlu = wu / su - lu + lu / su * du
        tau = ca.fmax(_TAU, 1 - 10 * mu)  # closer to the boundary as the barrier vanishes
        a = tau * ca.fmin(ca.fmin(self._max_step(sl, du), self._max_step(su, -du)),
                          ca.fmin(self._max_step(ll, dll), self._max_step(lu, dlu)))
        new = [u + a * du, ll + a * dll, lu + a * dlu]
        ok = ca.logic_and(ca.sum1(ca.sum2(ca.fabs(ca.vertcat(*new)))) < 1e300, a > 0)  # NaN compares false
        return tuple(ca.if_else(ok, n, o) for n, o in zip(new, (u, ll, lu)))

    def start(self, u_init):
        """A strictly interior start: u_init pushed 1 % of the box inside, multipliers on a central path."""
        D = self.data
        lb, ub = D["lb"], D["ub"]
        w = ub - lb
        u = ca.fmin(ca.fmax(u_init, lb + 0.01 * w), ub - 0.01 * w)
        _, _, gr, _, _, gred = self.gradients(u)
        mu0 = ca.fmax(1e-6, ca.mmax(ca.fabs(gred)) * 0.01 * ca.mmax(w))
        return u, mu0 / (u - lb), mu0 / (ub - u)


def qp_solver(dims: QPDims, *, max_iter: int = 30, tol: float = 1e-9, name: str = "riccati_qp") -> ca.Function:
    """The interior-point solve of the stage-wise QP as one CasADi Function (not compiled: embed or compile it).

    Parameters
    ----------
    dims : QPDims
        ``nx``, ``nu``, ``N``.
    max_iter : int
        Interior-point iterations at most; once the KKT residual is below ``tol`` the rest pass through.
    tol : float
        Tolerance on the stationarity and the complementarity (absolute, in the QP's units).
    name : str

    Returns
    -------
    casadi.Function
        Inputs ``QP_INPUTS`` (shapes ``dims.shapes()``; stage matrices side by side, e.g. A is
        (nx, nx N); ``u_init`` a guess of the inputs, projected inside the box), outputs ``QP_OUTPUTS``:
        ``u`` (nu, N), ``x`` (nx, N + 1), ``lam`` (nu, N) = lam_ub - lam_lb (the bound multipliers, positive
        at an active upper bound), ``objective``, ``stationarity``, ``complementarity``, ``iterations`` and
        ``converged`` (1 when both residuals are below ``tol``).

    Notes
    -----
    The bounds must satisfy lb < ub componentwise (a fixed input is not supported).
    """
    if not (isinstance(max_iter, int) and max_iter >= 1):
        raise ValueError(f"max_iter = {max_iter!r} is not allowed; expected an integer >= 1")
    ipm = _IPM(dims)
    names = [k for k in QP_INPUTS if k != "u_init"]
    data = [ipm.data[k] for k in names]
    nu, N = dims.nu, dims.N
    u_s, ll_s, lu_s = ca.MX.sym("u", nu, N), ca.MX.sym("ll", nu, N), ca.MX.sym("lu", nu, N)
    it_in = [u_s, ll_s, lu_s] + data
    un, lln, lun = ipm.step(u_s, ll_s, lu_s)
    stat, comp, _, _ = ipm.residuals(un, lln, lun)
    step = ca.Function(name + "_step", it_in, [un, lln, lun, stat, comp])
    keep = ca.Function(name + "_keep", it_in, [u_s, ll_s, lu_s, ca.MX(0), ca.MX(0)])
    lazy = ca.Function.conditional(name + "_lazy", [step], keep)
    u_init = ca.MX.sym("u_init", nu, N)
    u, ll, lu = ipm.start(u_init)
    stat, comp, _, _ = ipm.residuals(u, ll, lu)
    done = ca.logic_and(stat <= tol, comp <= tol)
    iters = ca.MX(0)
    for _ in range(max_iter):
        u_n, ll_n, lu_n, st_n, cp_n = lazy(done, u, ll, lu, *data)
        ran = 1 - done
        iters = iters + ran
        stat, comp = ca.if_else(ran, st_n, stat), ca.if_else(ran, cp_n, comp)
        u, ll, lu = u_n, ll_n, lu_n
        done = ca.logic_and(stat <= tol, comp <= tol)
    _, _, obj, X = ipm.residuals(u, ll, lu)
    return ca.Function(name, data[:] + [u_init], [u, X, lu - ll, obj, stat, comp, iters, done],
                       list(names) + ["u_init"], list(QP_OUTPUTS))
