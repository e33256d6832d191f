"""A stage-wise optimal-control QP with input boxes and general linear stage rows: primal-dual active set,
interior-point fallback (Riccati).

Nothing here knows the vehicle. The QP (stage k = 0 .. N-1, states x_k in R^nx, inputs u_k in R^nu)::

    min  sum_k [ 1/2 x_k' Q_k x_k + u_k' S_k x_k + 1/2 u_k' R_k u_k + q_k' x_k + r_k' u_k ]
         + 1/2 x_N' Q_N x_N + q_N' x_N
    s.t. x_0 given,  x_{k+1} = A_k x_k + B_k u_k + c_k,  lb_k <= u_k <= ub_k,  C_k x_k + D_k u_k <= d_k

with ``QPDims.nc`` rows per stage (nc = 0: no rows, and the solve is the box-only one, graph for graph).
With rows, (1) the working set also holds rows as equalities D_k u_k = d_k - C_k x_k (u_k affine in x_k: each
stage's small KKT system in the Riccati sweep; the rows' multipliers from it), (2) the interior-point iterate
also carries each row's multiplier lam_c >= 0 and slack t_c > 0 (HPIPM's form: sig = lam_c / t_c puts
C' sig C, D' sig C, D' sig D on Q, S, R), and (3) an interior-point result that is not certified is polished
by up to two active-set iterations from its working set. The residual also has C' lam_c, D' lam_c in the
stationarity, max |lam_c (d - C x - D u)| in the complementarity and max(C x + D u - d) in the feasibility.

Two phases, both certified by the same KKT residual, never by a short step:

1. **Primal-dual active set** (Hintermueller, Ito and Kunisch's semismooth Newton), warm-started from the
   working set of ``u_init`` (the inputs at a bound: in the NMPC the shifted previous solution's active set).
   One iteration fixes the working set's inputs at their bounds and solves the equality-constrained LQ problem
   exactly: one Riccati sweep (factorisation and linear terms at once, the free inputs' block of
   R + B' P B inverted) and a forward sweep. The multipliers of the fixed inputs come from the stationarity;
   a fixed input with a wrong-sign multiplier is freed and a free input outside its box is fixed. With the
   right working set (the usual case in real-time iteration) one iteration certifies.
2. **Interior point** (Mehrotra's predictor-corrector, as in HPIPM's Riccati IPM), from ``u_init``, only
   when the active-set iterations do not certify. The iterate is the states X, the inputs U, the costates Pi
   of the dynamics, the bound multipliers lam_lb, lam_ub >= 0 and the slacks s_lb = u - lb, s_ub = ub - u > 0.
   The states are not eliminated: a rollout through open-loop unstable dynamics over a long horizon loses
   every digit (the pitch mode grows e^64-fold over 8 s), the Riccati recursion does not. One iteration:
   the barrier Hessian D = lam_lb / s_lb + lam_ub / s_ub is added to R_k and the Riccati recursion is
   factored once; the affine (predictor) step, then the corrector (centring sigma = (mu_aff / mu)^3 and the
   second-order term Ds_aff Dlam_aff) by a second backward sweep on the same factors; one step length
   (fraction to the boundary 0.995).

The KKT residual: the stationarity ``max |r_k + B_k' pi_{k+1} - lam_lb + lam_ub|`` and
``max |q_k + A_k' pi_{k+1} - pi_k|`` (r, q the stage gradients at the iterate, lam >= 0), the complementarity
``max(s lam)`` and the feasibility (the dynamics defect and the bound violation). Iterations stop
(``Function.conditional``: the remaining ones pass the iterate through, the interior-point phase is skipped
entirely) once all are below ``tol`` (not below round-off: see ``qp_solver``).

The solver is one CasADi Function of MX graphs around small SX stage functions (``mapaccum`` over the stages),
so it embeds in a larger graph (the SQP) and JIT-compiles with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

__all__ = ["QPDims", "qp_solver", "QP_INPUTS", "QP_OUTPUTS", "ROW_INPUTS"]

#: Inputs of the solve Function without general rows, in order (shapes for dims nx, nu, N).
QP_INPUTS = ("x0", "A", "B", "c", "Q", "S", "R", "q", "r", "QN", "qN", "lb", "ub", "u_init")
#: The general rows' inputs C (nc, nx N), D (nc, nu N), d (nc, N), before ``u_init`` when ``nc > 0``.
ROW_INPUTS = ("C", "D", "d")
#: Outputs of the solve Function.
QP_OUTPUTS = ("u", "x", "lam", "objective", "stationarity", "complementarity", "feasibility", "iterations",
              "converged", "as_iterations", "ipm_iterations")
_TAU = 0.995  # fraction to the boundary (at least)
_FLOOR = 1e4 * 2.220446049250313e-16  # tolerance floor relative to the data's largest entry (round-off level)


@dataclass(frozen=True)
class QPDims:
    """Dimensions of the stage-wise QP: ``nx`` states, ``nu`` inputs, ``N`` stages, ``nc`` general rows per stage.

    ``patterns`` optionally gives the structural sparsity of the stage blocks ``A`` (nx, nx), ``B`` (nx, nu),
    ``Q`` (nx, nx), ``S`` (nu, nx), ``R`` (nu, nu), ``C`` (nc, nx), ``D`` (nc, nu) (a ``casadi.Sparsity`` each,
    the same for every stage): the recursions then skip the structural zeros (the solve's inputs must have that
    sparsity). With ``nc = 0`` the solve has no rows, and its inputs and outputs are ``QP_INPUTS``,
    ``QP_OUTPUTS``.
    """

    nx: int
    nu: int
    N: int
    patterns: tuple = ()
    nc: int = 0

    def pattern(self, key: str) -> ca.Sparsity:
        """The stage block's sparsity (dense unless given in ``patterns``)."""
        shape = {"A": (self.nx, self.nx), "B": (self.nx, self.nu), "Q": (self.nx, self.nx),
                 "S": (self.nu, self.nx), "R": (self.nu, self.nu), "C": (self.nc, self.nx),
                 "D": (self.nc, self.nu)}[key]
        sp = dict(self.patterns).get(key)
        return ca.Sparsity.dense(*shape) if sp is None else sp

    def symbol(self, key: str) -> ca.MX:
        """The MX input of the solve for ``key`` (stage blocks side by side, with their pattern)."""
        if key in ("A", "B", "Q", "S", "R", "C", "D"):
            return ca.MX.sym(key, ca.horzcat(*([self.pattern(key)] * self.N)))
        return ca.MX.sym(key, *self.shapes()[key])

    def shapes(self) -> dict:
        """Shape of every input of the solve Function: block rows of stage matrices side by side."""
        nx, nu, N, nc = self.nx, self.nu, self.N, self.nc
        sh = {"x0": (nx, 1), "A": (nx, nx * N), "B": (nx, nu * N), "c": (nx, N), "Q": (nx, nx * N),
              "S": (nu, nx * N), "R": (nu, nu * N), "q": (nx, N), "r": (nu, N), "QN": (nx, nx), "qN": (nx, 1),
              "lb": (nu, N), "ub": (nu, N)}
        if nc:
            sh.update({"C": (nc, nx * N), "D": (nc, nu * N), "d": (nc, N)})
        sh["u_init"] = (nu, N)
        return sh

    def inputs(self) -> tuple:
        """Names of the solve Function's inputs, in order: ``QP_INPUTS``, with ``ROW_INPUTS`` before ``u_init``."""
        return QP_INPUTS if not self.nc else QP_INPUTS[:-1] + ROW_INPUTS + QP_INPUTS[-1:]

    def outputs(self) -> tuple:
        """Names of the solve Function's outputs: ``QP_OUTPUTS``, then ``lam_c`` (the rows' multipliers)."""
        return QP_OUTPUTS if not self.nc else QP_OUTPUTS + ("lam_c",)


def _rev(M, blk: int):
    """Reverse the order of the column blocks (width ``blk``) of M (backward sweeps run as mapaccum)."""
    n = M.shape[1] // blk
    return M[:, [b * blk + j for b in reversed(range(n)) for j in range(blk)]]


def _upper_mirrored(M):
    """The symmetric matrix with the upper triangle of M (SX): the entries below the diagonal of M, equal to
    those above in exact arithmetic, are never computed (the Riccati recursion's P is symmetric)."""
    return ca.triu(M) + ca.triu(M, False).T


def _riccati_step(P, A, B, Q, S, R, D):
    """One step of the Riccati factorisation (SX) -> [P_k, K_k, (R + diag(D) + B' P B)^-1, P_{k+1}] (vectors)."""
    nx = A.shape[1]
    Pm = ca.reshape(P, nx, nx)
    Ruu = R + ca.diag(D) + B.T @ Pm @ B
    Rux = S + B.T @ Pm @ A
    Ri = ca.inv(Ruu)
    K = -Ri @ Rux
    Pn = _upper_mirrored(Q + A.T @ Pm @ A + Rux.T @ K)
    return [ca.vec(Pn), ca.vec(K), ca.vec(Ri), P]


class _Stages:
    """The SX stage functions of the recursions."""

    def __init__(self, d: QPDims):
        nx, nu = d.nx, d.nu
        x, xn, dx = ca.SX.sym("x", nx), ca.SX.sym("xn", nx), ca.SX.sym("dx", nx)
        u = ca.SX.sym("u", nu)
        A, B, c = ca.SX.sym("A", d.pattern("A")), ca.SX.sym("B", d.pattern("B")), ca.SX.sym("c", nx)
        Q, S, R = ca.SX.sym("Q", d.pattern("Q")), ca.SX.sym("S", d.pattern("S")), ca.SX.sym("R", d.pattern("R"))
        q, r = ca.SX.sym("q", nx), ca.SX.sym("r", nu)
        # gradients, defect and objective of a stage at the iterate
        gq = Q @ x + S.T @ u + q
        gr = S @ x + R @ u + r
        val = 0.5 * ca.bilin(Q, x, x) + ca.dot(u, S @ x) + 0.5 * ca.bilin(R, u, u) + ca.dot(q, x) + ca.dot(r, u)
        self.grad = ca.Function("qp_grad", [x, u, xn, A, B, c, Q, S, R, q, r], [gq, gr, A @ x + B @ u + c - xn, val])
        self.value = ca.Function("qp_value", [x, u, Q, S, R, q, r], [val])
        # stationarity of a stage: d/du and d/dx of the Lagrangian with costates pi_k, pi_{k+1}
        pi, pin = ca.SX.sym("pi", nx), ca.SX.sym("pin", nx)
        self.stat = ca.Function("qp_stat", [A, B, q, r, pi, pin], [r + B.T @ pin, q + A.T @ pin - pi])
        # Riccati factorisation (backward) with the barrier Hessian D added to R
        P = ca.SX.sym("P", nx * nx)
        D = ca.SX.sym("D", nu)
        Pm = ca.reshape(P, nx, nx)
        self.factor = ca.Function("qp_factor", [P, A, B, Q, S, R, D], _riccati_step(P, A, B, Q, S, R, D))
        # backward solve for the linear terms (q, r) and defects c on the factors (P_{k+1} given)
        p = ca.SX.sym("p", nx)
        Kv, Riv = ca.SX.sym("K", nu * nx), ca.SX.sym("Ri", nu * nu)
        Km, Rim = ca.reshape(Kv, nu, nx), ca.reshape(Riv, nu, nu)
        pc = p + Pm @ c
        ru = r + B.T @ pc
        self.backsolve = ca.Function("qp_backsolve", [p, A, B, c, P, Kv, Riv, q, r],
                                     [q + A.T @ pc + Km.T @ ru, -Rim @ ru, p])
        # forward sweep of the step (dx_0 = 0) and the new costates pi_{k+1} = P_{k+1} dx_{k+1} + p_{k+1}
        kff = ca.SX.sym("kff", nu)
        du = Km @ dx + kff
        dxn = A @ dx + B @ du + c
        self.forward = ca.Function("qp_forward", [dx, A, B, c, Kv, kff, P, p], [dxn, du, Pm @ dxn + p])
        # active-set sweep: factor and solve at once with the inputs m_i = 1 fixed at du_i = b_i
        m, b = ca.SX.sym("m", nu), ca.SX.sym("b", nu)
        Fm, Mm = ca.diag(1 - m), ca.diag(m)
        Ruu, Rux = R + B.T @ Pm @ B, S + B.T @ Pm @ A
        Hi = ca.inv(Fm @ Ruu @ Fm + Mm)  # block-diagonal in (free, fixed): the free block's inverse and I
        Ka = -Hi @ Fm @ Rux
        ka = -Hi @ (Fm @ (ru + Ruu @ Mm @ b) - Mm @ b)
        # cost-to-go of the policy du = Ka dx + ka: the terms Ka' (Ruu Ka + Rux) and Ka' (Ruu ka + ru) vanish
        # (the free rows of the brackets are the stationarity, the fixed rows of Ka are zero)
        Pa = Q + A.T @ Pm @ A + Rux.T @ Ka
        pa = q + A.T @ pc + Rux.T @ ka
        self.fixed_sweep = ca.Function("qp_fixed_sweep", [P, p, A, B, c, Q, S, R, q, r, m, b],
                                       [ca.vec(_upper_mirrored(Pa)), pa, ca.vec(Ka), ka, P, p])
        if d.nc:
            self._row_stages(d)

    def _row_stages(self, d: QPDims):
        """The general rows' stage functions: residual C x + D u - d, transposed products, the factorisation
        with the barrier Hessian (sig = lam_c / t_c: C' sig C, D' sig C, D' sig D on Q, S, R; HPIPM's form),
        and the active-set sweep with the rows in ``mc`` held as equalities D u = d - C x."""
        nx, nu, nc = d.nx, d.nu, d.nc
        x, u, dx, c = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("dx", nx), ca.SX.sym("c", nx)
        A, B = ca.SX.sym("A", d.pattern("A")), ca.SX.sym("B", d.pattern("B"))
        Q, S, R = ca.SX.sym("Q", d.pattern("Q")), ca.SX.sym("S", d.pattern("S")), ca.SX.sym("R", d.pattern("R"))
        C, Dc = ca.SX.sym("C", d.pattern("C")), ca.SX.sym("Dc", d.pattern("D"))
        q, r, dd, v = ca.SX.sym("q", nx), ca.SX.sym("r", nu), ca.SX.sym("d", nc), ca.SX.sym("v", nc)
        P, p, D = ca.SX.sym("P", nx * nx), ca.SX.sym("p", nx), ca.SX.sym("D", nu)
        self.rows = ca.Function("qp_rows", [x, u, C, Dc, dd], [C @ x + Dc @ u - dd])
        self.rows_T = ca.Function("qp_rows_T", [C, Dc, v], [C.T @ v, Dc.T @ v])
        Sg = ca.diag(v)
        self.factor_rows = ca.Function("qp_factor_rows", [P, A, B, Q, S, R, D, C, Dc, v], _riccati_step(
            P, A, B, Q + C.T @ Sg @ C, S + Dc.T @ Sg @ C, R + Dc.T @ Sg @ Dc, D))
        # the active-set sweep: the stage's KKT system in (du, nu_c) (the inactive rows' multipliers 0: the
        # identity on them) gives du = Ka x + ka and the rows' multipliers nu_c = Kn x + kn, affine in x
        m, b, mc = ca.SX.sym("m", nu), ca.SX.sym("b", nu), ca.SX.sym("mc", nc)
        Fm, Mm, Pm = ca.diag(1 - m), ca.diag(m), ca.reshape(P, nx, nx)
        Ruu, Rux, pc = R + B.T @ Pm @ B, S + B.T @ Pm @ A, p + Pm @ c
        ru = r + B.T @ pc
        # a row on fixed inputs alone is not the stage's to hold (it stays out; its violation, if any, is in
        # the feasibility): at rest the motor's row and tau_w's box coincide at stage 0
        Mc = ca.diag(mc * (ca.sum2(ca.fabs(Dc @ Fm)) > 0))
        Hi = ca.inv(ca.blockcat([[Fm @ Ruu @ Fm + Mm, Fm @ Dc.T @ Mc], [Mc @ Dc @ Fm, Mc - ca.SX.eye(nc)]]))
        G = Hi @ ca.vertcat(-Fm @ Rux, -Mc @ C)
        g = Hi @ ca.vertcat(Mm @ b - Fm @ (ru + Ruu @ Mm @ b), Mc @ (dd - Dc @ Mm @ b))
        Ka, ka = G[:nu, :], g[:nu]
        # cost-to-go of the policy (its value: the constraints hold by construction)
        Pa = Q + A.T @ Pm @ A + Rux.T @ Ka + Ka.T @ Rux + Ka.T @ Ruu @ Ka
        pa = q + A.T @ pc + Rux.T @ ka + Ka.T @ (ru + Ruu @ ka)
        self.fixed_sweep_rows = ca.Function(
            "qp_fixed_sweep_rows", [P, p, A, B, c, Q, S, R, q, r, m, b, mc, C, Dc, dd],
            [ca.vec(_upper_mirrored(Pa)), pa, ca.vec(Ka), ka, P, p, ca.vec(G[nu:, :]), g[nu:]])
        Knv, knv = ca.SX.sym("Kn", nc * nx), ca.SX.sym("kn", nc)
        self.row_mult = ca.Function("qp_row_mult", [dx, Knv, knv], [ca.reshape(Knv, nc, nx) @ dx + knv])


class _IPM:
    """MX graphs of one interior-point iteration on symbolic QP data; the iterate is (X, U, Pi, lam_lb, lam_ub)
    and, with general rows, their multipliers lam_c and slacks t_c (``iterate_symbols``).

    The states are iterates too (the dynamics are constraints with costates Pi, as in HPIPM), so the long,
    open-loop unstable horizons stay well conditioned: nothing is rolled out through the open-loop dynamics.
    The rows' slacks are iterates as well (t_c > 0, the residual C x + D u + t_c - d driven to 0 by the Newton
    steps): the start need not satisfy the rows, only t_c > 0.
    """

    def __init__(self, d: QPDims):
        self.d = d
        self.st = _Stages(d)
        self.data = {k: d.symbol(k) for k in d.shapes() if k != "u_init"}

    def iterate_symbols(self) -> list:
        """Symbols of an iterate: X (nx, N + 1), U, Pi, lam_lb, lam_ub (and lam_c, t_c (nc, N) with rows)."""
        nx, nu, N, nc = self.d.nx, self.d.nu, self.d.N, self.d.nc
        it = [ca.MX.sym("X", nx, N + 1), ca.MX.sym("U", nu, N), ca.MX.sym("Pi", nx, N), ca.MX.sym("ll", nu, N),
              ca.MX.sym("lu", nu, N)]
        return it + ([ca.MX.sym("lc", nc, N), ca.MX.sym("tc", nc, N)] if nc else [])

    def local(self, X, U):
        """Stage gradients (gq, gr), terminal gradient, defects and objective at (X, U)."""
        D, N = self.data, self.d.N
        gq, gr, dfc, val = self.st.grad.map(N)(X[:, :N], U, X[:, 1:], D["A"], D["B"], D["c"], D["Q"], D["S"],
                                               D["R"], D["q"], D["r"])
        xN = X[:, N]
        gN = D["QN"] @ xN + D["qN"]
        obj = ca.sum2(val) + 0.5 * ca.bilin(D["QN"], xN, xN) + ca.dot(D["qN"], xN)
        return gq, gr, gN, dfc, obj

    def objective(self, X, U):
        """The QP's objective at (X, U) (the stage values alone, no gradients)."""
        D, N = self.data, self.d.N
        val = self.st.value.map(N)(X[:, :N], U, D["Q"], D["S"], D["R"], D["q"], D["r"])
        xN = X[:, N]
        return ca.sum2(val) + 0.5 * ca.bilin(D["QN"], xN, xN) + ca.dot(D["qN"], xN)

    def rows(self, X, U, d=None):
        """C_k x_k + D_k u_k - d_k (nc, N) for the stages k < N (<= 0 where the rows hold); ``d`` 0: the
        products alone (of a step)."""
        D, N = self.data, self.d.N
        return self.st.rows.map(N)(X[:, :N], U, D["C"], D["D"], D["d"] if d is None else d)

    def rows_T(self, v):
        """(C_k' v_k (nx, N), D_k' v_k (nu, N)) for v (nc, N)."""
        D = self.data
        return self.st.rows_T.map(self.d.N)(D["C"], D["D"], v)

    def kkt_parts(self, X, U, Pi, lc=None):
        """dL/du without the bound multipliers (nu, N), max |dL/dx|, max bound (and row) violation and defect,
        objective, and the rows' residual C x + D u - d (None without rows); ``lc`` the rows' multipliers (None:
        zero)."""
        D, N = self.data, self.d.N
        gq, gr, gN, dfc, obj = self.local(X, U)
        if lc is not None:
            cq, cr = self.rows_T(lc)
            gq, gr = gq + cq, gr + cr
        Pin = ca.horzcat(ca.MX.zeros(self.d.nx, 1), Pi)  # pi_0 (of the fixed x_0) is not needed
        su, sx = self.st.stat.map(N)(D["A"], D["B"], gq, gr, Pin[:, :N], Pi)
        statx = ca.fmax(ca.mmax(ca.fabs(sx[:, 1:])), ca.mmax(ca.fabs(gN - Pi[:, N - 1])))
        viol = ca.fmax(ca.mmax(D["lb"] - U), ca.mmax(U - D["ub"]))
        g = None
        if self.d.nc:
            g = self.rows(X, U)
            viol = ca.fmax(viol, ca.mmax(g))
        return su, statx, ca.fmax(ca.mmax(ca.fabs(dfc)), viol), obj, g

    def residuals(self, X, U, Pi, ll, lu, *rows, parts=None):
        """(stationarity, complementarity, feasibility, objective) at an iterate (multipliers ll, lu >= 0; with
        rows ``(lam_c, t_c)``, lam_c >= 0).

        The feasibility is the largest of the dynamics defect, the bound violation and the row violation
        max(C x + D u - d); the rows' complementarity is max |lam_c (d - C x - D u)| at the iterate's own
        primal point (not at its slack t_c).
        """
        D = self.data
        lc = rows[0] if rows else None
        su, statx, feas, obj, g = self.kkt_parts(X, U, Pi, lc) if parts is None else parts
        stat = ca.fmax(ca.mmax(ca.fabs(su - ll + lu)), statx)
        comp = ca.fmax(ca.mmax((U - D["lb"]) * ll), ca.mmax((D["ub"] - U) * lu))
        if self.d.nc:
            comp = ca.fmax(comp, ca.mmax(ca.fabs(lc * g))) if lc is not None else comp
            # fmax ignores NaN: a non-finite iterate (a singular stage system of the active-set phase) must not
            # read as certified
            fin = ca.sum1(ca.sum2(ca.fabs(ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(Pi))))) < ca.inf
            stat, comp, feas = (ca.if_else(fin, v, ca.inf) for v in (stat, comp, feas))
        return stat, comp, feas, obj

    def _factor(self, Dg, sig=None):
        """The Riccati factors with the box's barrier Hessian Dg on R (and the rows' sig: C' sig C on Q,
        D' sig C on S, D' sig D on R)."""
        D, N, nx, nu = self.data, self.d.N, self.d.nx, self.d.nu
        args = [ca.vec(D["QN"]), _rev(D["A"], nx), _rev(D["B"], nu), _rev(D["Q"], nx), _rev(D["S"], nx),
                _rev(D["R"], nu), _rev(Dg, 1)]
        if sig is None:
            _, Ks, Ris, Ps = self.st.factor.mapaccum("qp_factor", N)(*args)
        else:
            _, Ks, Ris, Ps = self.st.factor_rows.mapaccum("qp_factor_rows", N)(
                *args, _rev(D["C"], nx), _rev(D["D"], nu), _rev(sig, 1))
        return Ks, Ris, Ps  # in backward order; Ps[:, j] is P_{k+1} of the j-th stage from the end

    def _solve(self, fac, gq, gr, gN, dfc):
        """Step (dX, dU) and new costates of the LQ subproblem with linear terms (gq, gr) and defects dfc."""
        D, N, nx, nu = self.data, self.d.N, self.d.nx, self.d.nu
        Ks, Ris, Ps = fac
        A_r, B_r = _rev(D["A"], nx), _rev(D["B"], nu)
        _, kff, pn = self.st.backsolve.mapaccum("qp_backsolve", N)(gN, A_r, B_r, _rev(dfc, 1), Ps, Ks, Ris,
                                                                   _rev(gq, 1), _rev(gr, 1))
        dX, dU, Pi = self.st.forward.mapaccum("qp_forward", N)(ca.MX.zeros(nx), D["A"], D["B"], dfc,
                                                                _rev(Ks, 1), _rev(kff, 1), _rev(Ps, 1),
                                                                _rev(pn, 1))
        return ca.horzcat(ca.MX.zeros(nx, 1), dX), dU, Pi

    @staticmethod
    def _max_step(v, dv):
        """Largest alpha in [0, 1] with v + alpha dv >= 0 (v > 0)."""
        ratio = ca.if_else(dv < 0, -v / ca.fmin(dv, -1e-300), 1e300)
        return ca.fmin(1.0, ca.mmin(ratio))

    def _alpha(self, sl, su, ll, lu, du, dll, dlu):
        return ca.fmin(ca.fmin(self._max_step(sl, du), self._max_step(su, -du)),
                       ca.fmin(self._max_step(ll, dll), self._max_step(lu, dlu)))

    def _row_step(self, rc, sig, lc, w_t, dX, du):
        """The rows' slack and multiplier steps of a primal step (dX, du): dt = -rc - C dX - D du and
        dlam = w / t - lam - sig dt (w_t = w / t, the complementarity targets over the slacks)."""
        dtc = -rc - self.rows(dX, du, ca.MX.zeros(rc.shape))
        return dtc, w_t - lc - sig * dtc

    def step(self, X, U, Pi, ll, lu, *rows, tol=None):
        """One predictor-corrector iteration -> the next iterate (X, U, Pi, lam_lb, lam_ub[, lam_c, t_c]).

        With rows, lam_c + dlam_c = w / t_c + sig (rc + C dx + D du) (sig = lam_c / t_c, rc = C x + D u + t_c - d,
        w the complementarity target): the barrier terms C' sig C, D' sig C, D' sig D join Q, S, R in the
        factorisation and C' (w / t_c + sig rc), D' (...) the linear terms q, r. With rows the targets are
        not below ``tol`` / 10 (a symbol: the solve's tolerance).
        """
        D = self.data
        gq, gr, gN, dfc, _ = self.local(X, U)
        sl, su = U - D["lb"], D["ub"] - U
        m = 2 * U.numel()
        pairs = ca.dot(sl, ll) + ca.dot(su, lu)
        if rows:
            lc, tc = rows
            rc = self.rows(X, U) + tc  # the rows' primal residual (0 once a full step was taken)
            sig = lc / tc
            m += tc.numel()
            pairs = pairs + ca.dot(tc, lc)
        mu = pairs / m
        fac = self._factor(ll / sl + lu / su, sig if rows else None)

        def linear(gq_, gr_, w_t):  # the rows' linear terms for targets w / t
            if not rows:
                return gq_, gr_
            cq, cr = self.rows_T(w_t + sig * rc)
            return gq_ + cq, gr_ + cr

        # predictor (affine scaling)
        dX_a, du_a, _ = self._solve(fac, *linear(gq, gr, 0), gN, dfc)
        dll_a, dlu_a = -ll - ll / sl * du_a, -lu + lu / su * du_a
        a_a = self._alpha(sl, su, ll, lu, du_a, dll_a, dlu_a)
        if rows:
            dtc_a, dlc_a = self._row_step(rc, sig, lc, 0, dX_a, du_a)
            a_a = ca.fmin(a_a, ca.fmin(self._max_step(tc, dtc_a), self._max_step(lc, dlc_a)))
        pairs_a = ca.dot(sl + a_a * du_a, ll + a_a * dll_a) + ca.dot(su - a_a * du_a, lu + a_a * dlu_a)
        if rows:
            pairs_a = pairs_a + ca.dot(tc + a_a * dtc_a, lc + a_a * dlc_a)
        mu_a = pairs_a / m
        sigma = ca.fmin(1.0, (mu_a / ca.fmax(mu, 1e-300)) ** 3)

        def target():  # with rows, products below a tenth of the tolerance are not asked for: smaller ones make
            # the barrier Hessian on the states (C' sig C) ill-conditioned without end
            return ca.fmax(sigma * mu, 0.1 * tol) if rows else sigma * mu

        # corrector: complementarity targets sigma mu minus the predictor's second-order term
        wl, wu = target() - du_a * dll_a, target() + du_a * dlu_a
        if rows:
            wc_t = (target() - dtc_a * dlc_a) / tc
        dX, du, Pi_n = self._solve(fac, *linear(gq, gr - wl / sl + wu / su, wc_t if rows else 0), gN, dfc)
        dll, dlu = wl / sl - ll - ll / sl * du, wu / su - lu + lu / su * du
        tau = ca.fmax(_TAU, 1 - 10 * mu)  # closer to the boundary as the barrier vanishes
        alpha = self._alpha(sl, su, ll, lu, du, dll, dlu)
        if rows:
            dtc, dlc = self._row_step(rc, sig, lc, wc_t, dX, du)
            alpha = ca.fmin(alpha, ca.fmin(self._max_step(tc, dtc), self._max_step(lc, dlc)))
        a = tau * alpha
        new = [X + a * dX, U + a * du, Pi + a * (Pi_n - Pi), ll + a * dll, lu + a * dlu]
        if rows:
            new += [lc + a * dlc, tc + a * dtc]
        ok = ca.logic_and(ca.sum1(ca.sum2(ca.fabs(ca.vertcat(*[ca.vec(v) for v in new])))) < 1e300, a > 0)
        return tuple(ca.if_else(ok, n, o) for n, o in zip(new, (X, U, Pi, ll, lu) + rows))  # NaN compares false

    def start(self, u_init):
        """A strictly interior start: u_init pushed 1 % of the box inside, states x_0 then 0, costates 0; with
        rows the slacks t_c = d - C x - D u there, raised to at least 1 % of (1 + their size), lam_c = mu_0 / t_c."""
        D, N, nx = self.data, self.d.N, self.d.nx
        lb, ub = D["lb"], D["ub"]
        w = ub - lb
        U = ca.fmin(ca.fmax(u_init, lb + 0.01 * w), ub - 0.01 * w)
        X = ca.horzcat(D["x0"], ca.MX.zeros(nx, N))
        gq, gr, _, _, _ = self.local(X, U)
        mu0 = ca.fmax(1e-6, ca.fmax(ca.mmax(ca.fabs(gr)), ca.mmax(ca.fabs(gq))) * 0.01 * ca.mmax(w))
        it = (X, U, ca.MX.zeros(nx, N), mu0 / (U - lb), mu0 / (ub - U))
        if not self.d.nc:
            return it
        g = -self.rows(X, U)
        tc = ca.fmax(g, 0.01 * (1 + ca.fabs(g)))
        return it + (mu0 / tc, tc)


class _ActiveSet:
    """MX graph of one primal-dual active-set iteration (Hintermueller, Ito and Kunisch's semismooth Newton).

    The inputs in the working set (masks ``ml``, ``mu`` of inputs fixed at their lower / upper bound) are fixed,
    the equality-constrained LQ problem is solved exactly by one Riccati sweep (``fixed_sweep``) and a forward
    sweep; the bound multipliers are read off the stationarity, ``lam = -(r + B' pi)`` on the fixed inputs. The
    next working set keeps a fixed input whose multiplier has the right sign and adds a free input outside its
    box. The iterate is certified by the KKT residual alone (``_IPM.residuals``: a wrong-sign multiplier is
    clipped to 0 and stays in the stationarity, an input outside the box is in the feasibility).

    With general rows the working set has a third mask, ``mc``, of rows held as equalities: an active row fixes
    D_k u_k = d_k - C_k x_k, an affine function of the stage's state, so the sweep solves each stage's KKT system
    in (u_k, nu_k) and the policy and the rows' multipliers stay affine in x_k (``fixed_sweep_rows``). A row
    whose multiplier is negative leaves the set, a violated row joins it. The active rows and fixed inputs of a
    stage must be linearly independent (at most nu of them): otherwise the stage's system is singular, the
    iterate is not finite and does not certify.
    """

    def __init__(self, ipm: _IPM):
        self.ipm = ipm

    def origin(self):
        """The stage gradients and defects (gq, gr, gN, dfc) at the step's origin (X = [x_0, 0], U = 0): the
        same for every working set, so computed once per solve and passed to ``solve``. Only stage 0 has a
        nonzero state there: gq = q + [Q_0 x_0, 0], gr = r + [S_0 x_0, 0], gN = q_N, dfc = c + [A_0 x_0, 0]
        (with rows also d - [C_0 x_0, 0])."""
        D, N, nx = self.ipm.data, self.ipm.d.N, self.ipm.d.nx
        x0 = D["x0"]

        def first(M):  # the stage-0 block of a stage matrix times x_0, then zeros
            m = M[:, :nx] @ x0
            return ca.horzcat(m, ca.MX.zeros(m.shape[0], N - 1))

        out = D["q"] + first(D["Q"]), D["r"] + first(D["S"]), D["qN"], D["c"] + first(D["A"])
        return out + ((D["d"] - first(D["C"]),) if self.ipm.d.nc else ())

    def solve(self, ml, mu, origin, mc=None):
        """(ml', mu'[, mc'], X, U, Pi, lam_lb, lam_ub[, lam_c], stationarity, complementarity, feasibility) for
        working set ml, mu (and the rows' mc).

        ``origin`` are ``origin()``'s values (symbols of the iteration's Function).
        """
        ipm, D, N, nx, nu = self.ipm, self.ipm.data, self.ipm.d.N, self.ipm.d.nx, self.ipm.d.nu
        st = ipm.st
        X0 = ca.horzcat(D["x0"], ca.MX.zeros(nx, N))
        gq, gr, gN, dfc = origin[:4]
        b = ml * D["lb"] + mu * D["ub"]
        args = [ca.vec(D["QN"]), gN, _rev(D["A"], nx), _rev(D["B"], nu), _rev(dfc, 1), _rev(D["Q"], nx),
                _rev(D["S"], nx), _rev(D["R"], nu), _rev(gq, 1), _rev(gr, 1), _rev(ml + mu, 1), _rev(b, 1)]
        if mc is None:
            _, _, Ks, kff, Ps, ps = st.fixed_sweep.mapaccum("qp_fixed_sweep", N, 2)(*args)
        else:
            sweep = st.fixed_sweep_rows.mapaccum("qp_fixed_sweep_rows", N, 2)
            _, _, Ks, kff, Ps, ps, Kn, kn = sweep(*args, _rev(mc, 1), _rev(D["C"], nx), _rev(D["D"], nu),
                                                  _rev(origin[4], 1))
        dX, U, Pi = st.forward.mapaccum("qp_forward", N)(ca.MX.zeros(nx), D["A"], D["B"], dfc, _rev(Ks, 1),
                                                          _rev(kff, 1), _rev(Ps, 1), _rev(ps, 1))
        X = X0 + ca.horzcat(ca.MX.zeros(nx, 1), dX)
        lc = None
        if mc is not None:  # the rows' multipliers at the stage states (relative to the origin: 0 at stage 0)
            nu_c = st.row_mult.map(N)(ca.horzcat(ca.MX.zeros(nx, 1), dX[:, :N - 1]), _rev(Kn, 1), _rev(kn, 1))
            lc = mc * ca.fmax(nu_c, 0)
        parts = ipm.kkt_parts(X, U, Pi, lc)
        su = parts[0]
        ll, lu = ml * ca.fmax(su, 0), mu * ca.fmax(-su, 0)
        stat, comp, feas, _ = ipm.residuals(X, U, Pi, ll, lu, *(() if lc is None else (lc, None)), parts=parts)
        free = 1 - ml - mu
        ml_n = ml * (su >= 0) + free * (U < D["lb"])
        mu_n = mu * (su <= 0) + free * (U > D["ub"])
        if mc is None:
            return ml_n, mu_n, X, U, Pi, ll, lu, stat, comp, feas
        mc_n = mc * (nu_c >= 0) + (1 - mc) * (parts[4] > 0)
        return ml_n, mu_n, mc_n, X, U, Pi, ll, lu, lc, stat, comp, feas


def _certified(cur, tol):
    """1 when the last three carried values (stationarity, complementarity, feasibility) are below ``tol``."""
    return ca.logic_and(ca.logic_and(cur[-3] <= tol, cur[-2] <= tol), cur[-1] <= tol)


def _lazy_loop(name, step, n, cur, args, done_of):
    """Up to ``n`` calls of ``step(*cur, *args) -> cur`` through ``Function.conditional``, until ``done_of(cur)``.

    Returns the final carried values, the number of calls that ran and the final done flag.
    """
    syms = [ca.MX.sym(f"c{i}", step.sparsity_in(i)) for i in range(step.n_in())]
    keep = ca.Function(name + "_keep", syms, syms[:len(cur)])
    lazy = ca.Function.conditional(name + "_lazy", [step], keep)
    done, iters = done_of(cur), ca.MX(0)
    for _ in range(n):
        cur = list(lazy(done, *cur, *args))
        iters = iters + 1 - done
        done = done_of(cur)
    return cur, iters, done


def _ipm_fallback(ipm: _IPM, u_init, inner, tol_s, max_iter: int, name: str, as_step=None) -> ca.Function:
    """``Function.conditional`` on the active-set phase's done flag: 0 runs the interior-point method from
    ``u_init`` (lazily, up to ``max_iter`` iterations; with rows then ``_polish`` by ``as_step``), 1 passes the
    active-set result through.

    Inputs ``(flag, u_init, X, U, Pi, ll, lu[, lc, tc], stat, comp, feas, *data, tol)``, outputs
    ``(X, U, Pi, ll, lu[, lc, tc], stat, comp, feas, ipm_iterations, done)`` (lc, tc with rows).
    """
    it = ipm.iterate_symbols()
    n_it = len(it)
    it = it + [ca.MX.sym("s0"), ca.MX.sym("s1"), ca.MX.sym("s2")]
    nxt = ipm.step(*it[:n_it], tol=tol_s)
    ip_step = ca.Function(name + "_step", it + inner, list(nxt) + list(ipm.residuals(*nxt)[:3]))
    start = list(ipm.start(u_init))
    start = start + list(ipm.residuals(*start)[:3])
    ip_cur, ip_its, ip_done = _lazy_loop(name + "_ipm", ip_step, max_iter, start, inner,
                                         lambda c: _certified(c, tol_s))
    if as_step is not None:
        ip_cur, ip_its, ip_done = _polish(ipm, as_step, ip_cur, ip_its, inner, tol_s, name)
    ipm_fn = ca.Function(name + "_ipm", [u_init] + it + inner, list(ip_cur) + [ip_its, ip_done])
    skip = ca.Function(name + "_skip", [u_init] + it + inner, it + [ca.MX(0), ca.MX(1)])
    return ca.Function.conditional(name + "_fallback", [ipm_fn], skip)


def _polish(ipm: _IPM, as_step: ca.Function, ip_cur, ip_its, inner, tol_s, name: str):
    """Up to two active-set iterations (with rows) from the interior-point result's working set (the bounds and
    rows whose multiplier exceeds their slack), when that result is not certified: the exact solve of the
    equality-constrained LQ problem certifies what the barrier's conditioning (C' sig C on the states) leaves
    a few digits short. Kept only when it certifies; otherwise the interior-point result stands."""
    D = ipm.data
    X, U, Pi, ll, lu, lc, tc, *res = ip_cur
    cur = [ll > U - D["lb"], lu > D["ub"] - U, lc > tc, X, U, Pi, ll, lu, lc, *res]
    pol, pol_its, pol_done = _lazy_loop(name + "_polish", as_step, 2, cur, inner + list(_ActiveSet(ipm).origin()),
                                        lambda c: _certified(c, tol_s))
    out = [ca.if_else(pol_done, p, o) for p, o in zip(pol[3:9] + [tc] + pol[-3:], ip_cur)]
    return out, ip_its + pol_its, pol_done


def qp_solver(dims: QPDims, *, max_iter: int = 30, tol: float = 1e-9, as_iter: int = 8,
              name: str = "riccati_qp") -> ca.Function:
    """The solve of the stage-wise QP as one CasADi Function (not compiled: embed or compile it).

    First up to ``as_iter`` primal-dual active-set iterations from the working set of ``u_init`` (the inputs
    at their bounds), each one Riccati factorisation and solve; when their KKT residual is not below ``tol``,
    the interior-point method from ``u_init`` (up to ``max_iter`` iterations). Both are evaluated lazily
    (``Function.conditional``): only the iterations that run cost time.

    Parameters
    ----------
    dims : QPDims
        ``nx``, ``nu``, ``N`` and ``nc`` (general rows per stage).
    max_iter : int
        Interior-point iterations at most; once the KKT residual is below ``tol`` the rest pass through (with
        rows, up to two polishing active-set iterations follow an uncertified result).
    tol : float
        Tolerance on the stationarity, complementarity and feasibility [the QP's own units], but not
        below 1e4 machine epsilons times the largest entry of Q, R, Q_N, q, r, q_N (round-off: a QP with a
        1e5 penalty weight cannot reach 1e-8 absolute).
    as_iter : int
        Active-set iterations at most (0: the interior-point method alone).
    name : str

    Returns
    -------
    casadi.Function
        Inputs ``dims.inputs()`` (``QP_INPUTS``, with rows C, D, d before ``u_init``; shapes ``dims.shapes()``;
        stage matrices side by side, e.g. A is
        (nx, nx N); ``u_init`` a guess of the inputs: its inputs at a bound (to 1e-9 of the box width) are the
        first working set, with the rows active at X = [x_0, 0], U = u_init, and the interior-point start is it
        pushed inside the box), outputs ``dims.outputs()`` (``QP_OUTPUTS``, then ``lam_c`` with rows):
        ``u`` (nu, N), ``x`` (nx, N + 1), ``lam`` (nu, N) = lam_ub - lam_lb (the bound multipliers, positive
        at an active upper bound), ``objective``, ``stationarity`` (max |dL/du|, |dL/dx|), ``complementarity``
        (max s lam), ``feasibility`` (max dynamics defect, bound and row violation), ``iterations`` (active-set
        plus interior-point), ``converged`` (1 when all three residuals are below ``tol``), ``as_iterations``,
        ``ipm_iterations`` (with the polish) and ``lam_c`` (nc, N) >= 0 the rows' multipliers.

    Notes
    -----
    The bounds must satisfy lb < ub componentwise (a fixed input is not supported). The active-set phase needs
    each stage's active rows and fixed inputs linearly independent (a row on fixed inputs alone is left out);
    where they are not, it does not certify and the interior-point method solves.
    """
    if not (isinstance(max_iter, int) and max_iter >= 1):
        raise ValueError(f"max_iter = {max_iter!r} is not allowed; expected an integer >= 1")
    if not (isinstance(as_iter, int) and as_iter >= 0):
        raise ValueError(f"as_iter = {as_iter!r} is not allowed; expected an integer >= 0")
    ipm = _IPM(dims)
    names = [k for k in dims.inputs() if k != "u_init"]
    D = ipm.data
    data = [D[k] for k in names]
    nx, nu, N, nc = dims.nx, dims.nu, dims.N, dims.nc
    scale = ca.fmax(1.0, ca.mmax(ca.vertcat(*[ca.mmax(ca.fabs(D[k])) for k in ("Q", "R", "QN", "q", "r", "qN")])))
    tol_s = ca.MX.sym("tol")
    tol_eff = ca.fmax(tol, _FLOOR * scale)  # nothing below round-off of the QP's own numbers is asked for
    inner, outer = data + [tol_s], data + [tol_eff]

    u_init = ca.MX.sym("u_init", nu, N)
    lb, ub = D["lb"], D["ub"]
    ui = ca.fmin(ca.fmax(u_init, lb), ub)
    # active-set phase from the working set of u_init
    z = [ca.MX.zeros(nx, N + 1), ca.MX.zeros(nu, N), ca.MX.zeros(nx, N), ca.MX.zeros(nu, N), ca.MX.zeros(nu, N)]
    ws = [ui <= lb + 1e-9 * (ub - lb), ui >= ub - 1e-9 * (ub - lb)]
    if nc:  # and the rows active at the step's origin (X = [x_0, 0], U = u_init)
        X0 = ca.horzcat(D["x0"], ca.MX.zeros(nx, N))
        ws.append(ipm.rows(X0, ui) >= -1e-9 * (1 + ca.fabs(D["d"])))
        z = z + [ca.MX.zeros(nc, N)]
    cur = ws + z + [ca.MX(ca.inf)] * 3
    it = [ca.MX.sym(f"a{i}", ca.MX(v).sparsity()) for i, v in enumerate(cur)]
    aset = _ActiveSet(ipm)
    origin = aset.origin()
    o_syms = [ca.MX.sym(f"o{i}", v.sparsity()) for i, v in enumerate(origin)]
    as_step = ca.Function(name + "_as", it + inner + o_syms,
                          list(aset.solve(it[0], it[1], o_syms, *([it[2]] if nc else []))))
    cur, as_its, as_done = _lazy_loop(name + "_as", as_step, as_iter, cur, outer + list(origin),
                                      lambda c: _certified(c, tol_eff))
    fallback = _ipm_fallback(ipm, u_init, inner, tol_s, max_iter, name, as_step if nc else None)
    if nc:  # (X, U, Pi, ll, lu, lc) of the active-set phase, its t_c not used (zeros)
        X, U, _, ll, lu, lam_c, _, *res, ip_its, done = fallback(as_done, u_init, *cur[3:9], ca.MX.zeros(nc, N),
                                                                 *cur[-3:], *outer)
        lam_c = [lam_c]
    else:
        X, U, _, ll, lu, *res, ip_its, done = fallback(as_done, u_init, *cur[2:], *outer)
        lam_c = []
    obj = ipm.objective(X, U)
    return ca.Function(name, data + [u_init], [U, X, lu - ll, obj, *res, as_its + ip_its, done, as_its, ip_its]
                       + lam_c, list(names) + ["u_init"], list(dims.outputs()))
