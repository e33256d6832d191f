"""The SX stage functions of the Riccati QP (``riccati_qp``): one stage of each recursion, mapped over the
stages there (``map``, ``mapaccum``). The QP and its notation: ``riccati_qp``'s module notes."""

from __future__ import annotations

import casadi as ca

__all__ = ["Stages", "riccati_step", "upper_mirrored"]


def upper_mirrored(M):
    """The symmetric matrix with the upper triangle of M (SX): the entries below the diagonal of M, equal to
    those above in exact arithmetic, are never computed (the Riccati recursion's P is symmetric)."""
    return ca.triu(M) + ca.triu(M, False).T


def riccati_step(P, A, B, Q, S, R, D):
    """One step of the Riccati factorisation (SX) -> [P_k, K_k, (R + diag(D) + B' P B)^-1, P_{k+1}] (vectors)."""
    nx = A.shape[1]
    Pm = ca.reshape(P, nx, nx)
    Ruu = R + ca.diag(D) + B.T @ Pm @ B
    Rux = S + B.T @ Pm @ A
    Ri = ca.inv(Ruu)
    K = -Ri @ Rux
    Pn = upper_mirrored(Q + A.T @ Pm @ A + Rux.T @ K)
    return [ca.vec(Pn), ca.vec(K), ca.vec(Ri), P]


class Stages:
    """The SX stage functions of the recursions (each a ``casadi.Function`` attribute; with rows also
    ``rows``, ``rows_T``, ``factor_rows``, ``fixed_sweep_rows`` and ``row_mult``)."""

    def __init__(self, d):  # d: riccati_qp.QPDims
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
        self.factor = ca.Function("qp_factor", [P, A, B, Q, S, R, D], riccati_step(P, A, B, Q, S, R, D))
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
                                       [ca.vec(upper_mirrored(Pa)), pa, ca.vec(Ka), ka, P, p])
        if d.nc:
            self._row_stages(d)

    def _row_stages(self, d):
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
        self.factor_rows = ca.Function("qp_factor_rows", [P, A, B, Q, S, R, D, C, Dc, v], riccati_step(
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
        # [[H, E'], [E, -(I - Mc)]] [du; nu_c] = [r1; r2] by its Schur complement (two small inverses)
        Hi, E = ca.inv(Fm @ Ruu @ Fm + Mm), Mc @ Dc @ Fm
        Si = ca.inv(E @ Hi @ E.T + ca.SX.eye(nc) - Mc)
        r1x, r1 = -Fm @ Rux, Mm @ b - Fm @ (ru + Ruu @ Mm @ b)  # r1 = r1x x + r1, r2 = r2x x + r2
        r2x, r2 = -Mc @ C, Mc @ (dd - Dc @ Mm @ b)
        Kn, kn = Si @ (E @ Hi @ r1x - r2x), Si @ (E @ Hi @ r1 - r2)
        Ka, ka = Hi @ (r1x - E.T @ Kn), Hi @ (r1 - E.T @ kn)
        # cost-to-go of the policy: Ka' (Ruu Ka + Rux) = -(E Ka)' Kn = C' Mc Kn (the free rows of the bracket are
        # -D' Mc Kn by the stationarity, the fixed rows of Ka are zero, E Ka = -Mc C), likewise for the constants
        Pa = Q + A.T @ Pm @ A + Rux.T @ Ka + C.T @ Mc @ Kn
        pa = q + A.T @ pc + Rux.T @ ka + C.T @ Mc @ kn
        self.fixed_sweep_rows = ca.Function(
            "qp_fixed_sweep_rows", [P, p, A, B, c, Q, S, R, q, r, m, b, mc, C, Dc, dd],
            [ca.vec(upper_mirrored(Pa)), pa, ca.vec(Ka), ka, P, p, ca.vec(Kn), kn])
        Knv, knv = ca.SX.sym("Kn", nc * nx), ca.SX.sym("kn", nc)
        self.row_mult = ca.Function("qp_row_mult", [dx, Knv, knv], [ca.reshape(Knv, nc, nx) @ dx + knv])
