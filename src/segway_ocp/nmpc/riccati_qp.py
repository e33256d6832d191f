"""A stage-wise optimal-control QP with input boxes and general linear stage rows: primal-dual active set,
interior-point fallback (Riccati).

Nothing here knows the vehicle. The QP (stage k = 0 .. N-1, states x_k in R^nx, inputs u_k in R^nu)::

    min  sum_k [ 1/2 x_k' Q_k x_k + u_k' S_k x_k + 1/2 u_k' R_k u_k + q_k' x_k + r_k' u_k ]
         + 1/2 x_N' Q_N x_N + q_N' x_N
    s.t. x_0 given,  x_{k+1} = A_k x_k + B_k u_k + c_k,  lb_k <= u_k <= ub_k,  C_k x_k + D_k u_k <= d_k

with ``QPDims.nc`` general rows per stage (nc = 0: none, and the solve is the box-only one, graph for graph).
With rows the working set also holds rows as equalities, the interior-point iterate their multipliers and
slacks, and an uncertified interior-point result is polished by active-set iterations (below).

Two phases, both certified by the same KKT residual, never by a short step:

1. **Primal-dual active set** (Hintermueller, Ito and Kunisch's semismooth Newton), warm-started from the
   working set of ``u_init`` (the inputs at a bound: in the NMPC the shifted previous solution's active set).
   One iteration fixes the working set's inputs at their bounds and solves the equality-constrained LQ problem
   exactly: one Riccati sweep (factorisation and linear terms at once, the free inputs' block of
   R + B' P B inverted) and a forward sweep. The multipliers of the fixed inputs come from the stationarity;
   a fixed input with a wrong-sign multiplier is freed and a free input outside its box is fixed. With the
   right working set (the usual case in real-time iteration) one iteration certifies. An active row fixes
   D_k u_k = d_k - C_k x_k, affine in x_k: each stage's KKT system in (u_k, nu_k) keeps the policy and the
   rows' multipliers nu_k affine in x_k; a row with nu_k < 0 leaves, a violated row joins.
2. **Interior point** (Mehrotra's predictor-corrector, as in HPIPM's Riccati IPM), from ``u_init``, only
   when the active-set iterations do not certify. The iterate is the states X, the inputs U, the costates Pi
   of the dynamics, the bound multipliers lam_lb, lam_ub >= 0 and the slacks s_lb = u - lb, s_ub = ub - u > 0.
   The states are not eliminated: a rollout through open-loop unstable dynamics over a long horizon loses
   every digit (the pitch mode grows e^64-fold over 8 s), the Riccati recursion does not. One iteration:
   the barrier Hessian D = lam_lb / s_lb + lam_ub / s_ub is added to R_k and the Riccati recursion is
   factored once; the affine (predictor) step, then the corrector (centring sigma = (mu_aff / mu)^3 and the
   second-order term Ds_aff Dlam_aff) by a second backward sweep on the same factors; one step length
   (fraction to the boundary 0.995). Each row has a multiplier lam_c >= 0 and a slack t_c > 0 (HPIPM's
   form): sig = lam_c / t_c puts C' sig C, D' sig C, D' sig D on Q, S, R. Their conditioning on the states
   limits the last digits: the iterations stop once complementarity and feasibility are below ``tol`` and an
   uncertified result gets up to two active-set iterations from its working set (the polish).

The KKT residual: the stationarity ``max |r_k + B_k' pi_{k+1} - lam_lb + lam_ub|`` and
``max |q_k + A_k' pi_{k+1} - pi_k|`` (r, q the stage gradients at the iterate, lam >= 0; with rows plus D_k' lam_c,
C_k' lam_c), the complementarity ``max(s lam)`` (and ``max |lam_c (d - C x - D u)|``) and the feasibility (the
dynamics defect, the bound violation and ``max(C x + D u - d)``). Iterations stop
(``Function.conditional``: the remaining ones pass the iterate through, the interior-point phase is skipped
entirely) once all are below ``tol`` (not below round-off: see ``qp_solver``).

The solver is one CasADi Function of MX graphs around small SX stage functions (``_riccati_stages``; ``map``
and ``mapaccum`` over the stages), so it embeds in a larger graph (the SQP) and JIT-compiles with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from ._riccati_stages import Stages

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
        rows = {"C": (nc, nx * N), "D": (nc, nu * N), "d": (nc, N)} if nc else {}
        return {"x0": (nx, 1), "A": (nx, nx * N), "B": (nx, nu * N), "c": (nx, N), "Q": (nx, nx * N),
                "S": (nu, nx * N), "R": (nu, nu * N), "q": (nx, N), "r": (nu, N), "QN": (nx, nx), "qN": (nx, 1),
                "lb": (nu, N), "ub": (nu, N), **rows, "u_init": (nu, N)}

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


class _IPM:
    """MX graphs of one interior-point iteration on symbolic QP data; the iterate is (X, U, Pi, lam_lb, lam_ub)
    and, with general rows, their multipliers lam_c and slacks t_c (``iterate_symbols``).

    The states are iterates too (the dynamics are constraints with costates Pi, as in HPIPM), so the long,
    open-loop unstable horizons stay well conditioned: nothing is rolled out through the open-loop dynamics.
    So are the rows' slacks (C x + D u + t_c - d driven to 0): the start need not satisfy the rows.
    """

    def __init__(self, d: QPDims):
        self.d = d
        self.st = Stages(d)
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
        """C_k x_k + D_k u_k - d_k (nc, N), k < N (<= 0 where the rows hold); ``d`` 0: the products of a step."""
        D, N = self.data, self.d.N
        return self.st.rows.map(N)(X[:, :N], U, D["C"], D["D"], D["d"] if d is None else d)

    def rows_T(self, v):
        """(C_k' v_k (nx, N), D_k' v_k (nu, N)) for v (nc, N)."""
        return self.st.rows_T.map(self.d.N)(self.data["C"], self.data["D"], v)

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
        g = self.rows(X, U) if self.d.nc else None
        if g is not None:
            viol = ca.fmax(viol, ca.mmax(g))
        return su, statx, ca.fmax(ca.mmax(ca.fabs(dfc)), viol), obj, g

    def residuals(self, X, U, Pi, ll, lu, *rows, parts=None):
        """(stationarity, complementarity, feasibility, objective) at an iterate (multipliers ll, lu >= 0; with
        rows ``(lam_c, t_c)``, lam_c >= 0; their complementarity at the primal point, not at the slack t_c).

        The feasibility is the largest of the dynamics defect, the bound and the row violation."""
        D = self.data
        lc = rows[0] if rows else None
        su, statx, feas, obj, g = self.kkt_parts(X, U, Pi, lc) if parts is None else parts
        stat = ca.fmax(ca.mmax(ca.fabs(su - ll + lu)), statx)
        comp = ca.fmax(ca.mmax((U - D["lb"]) * ll), ca.mmax((D["ub"] - U) * lu))
        if self.d.nc:
            comp = ca.fmax(comp, ca.mmax(ca.fabs(lc * g))) if lc is not None else comp
        # fmax ignores NaN: a non-finite iterate (a singular stage system, with or without rows) must not read as
        # certified (the sum of magnitudes is NaN or inf then, and NaN < inf is false)
        fin = ca.sum1(ca.sum2(ca.fabs(ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(Pi))))) < ca.inf
        stat, comp, feas = (ca.if_else(fin, v, ca.inf) for v in (stat, comp, feas))
        return stat, comp, feas, obj

    def _factor(self, Dg, sig=None):
        """The Riccati factors with the box's barrier Hessian Dg on R (and the rows' sig, ``factor_rows``)."""
        D, N, nx, nu = self.data, self.d.N, self.d.nx, self.d.nu
        args = [ca.vec(D["QN"]), _rev(D["A"], nx), _rev(D["B"], nu), _rev(D["Q"], nx), _rev(D["S"], nx),
                _rev(D["R"], nu), _rev(Dg, 1)]
        fac = self.st.factor.mapaccum("qp_factor", N) if sig is None else \
            self.st.factor_rows.mapaccum("qp_factor_rows", N)
        _, Ks, Ris, Ps = fac(*args, *([] if sig is None else [_rev(D["C"], nx), _rev(D["D"], nu), _rev(sig, 1)]))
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
        """The rows' steps dt = -rc - C dX - D du, dlam = w_t - lam - sig dt (w_t: the targets w over t)."""
        dtc = -rc - self.rows(dX, du, ca.MX.zeros(rc.shape))
        return dtc, w_t - lc - sig * dtc

    def step(self, X, U, Pi, ll, lu, *rows, tol=None):
        """One predictor-corrector iteration -> the next iterate (X, U, Pi, lam_lb, lam_ub[, lam_c, t_c]).

        With rows, lam_c + dlam_c = w / t_c + sig (rc + C dx + D du) (sig = lam_c / t_c, rc = C x + D u + t_c - d,
        w the target): C' sig C, D' sig C, D' sig D join Q, S, R and C' (w / t_c + sig rc), D' (...) q, r. The
        targets are then at least ``tol`` / 10 (smaller ones only worsen the conditioning of C' sig C).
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

        def linear(gq_, gr_, w_t):  # with the rows' linear terms for targets w / t
            cq, cr = self.rows_T(w_t + sig * rc) if rows else (0, 0)
            return (gq_ + cq, gr_ + cr) if rows else (gq_, gr_)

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

        def target():  # a new node per use (the box-only graph unchanged)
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
        rows t_c = d - C x - D u there, at least 1 % of 1 + |t_c|, and lam_c = mu_0 / t_c."""
        D, N, nx = self.data, self.d.N, self.d.nx
        lb, ub = D["lb"], D["ub"]
        w = ub - lb
        U = ca.fmin(ca.fmax(u_init, lb + 0.01 * w), ub - 0.01 * w)
        X = ca.horzcat(D["x0"], ca.MX.zeros(nx, N))
        gq, gr, _, _, _ = self.local(X, U)
        mu0 = ca.fmax(1e-6, ca.fmax(ca.mmax(ca.fabs(gr)), ca.mmax(ca.fabs(gq))) * 0.01 * ca.mmax(w))
        it = (X, U, ca.MX.zeros(nx, N), mu0 / (U - lb), mu0 / (ub - U))
        tc = ca.fmax(-self.rows(X, U), 0.01 * (1 + ca.fabs(self.rows(X, U)))) if self.d.nc else None
        return it if tc is None else it + (mu0 / tc, tc)


class _ActiveSet:
    """MX graph of one primal-dual active-set iteration (Hintermueller, Ito and Kunisch's semismooth Newton).

    The inputs in the working set (masks ``ml``, ``mu`` of inputs fixed at their lower / upper bound) are fixed,
    the equality-constrained LQ problem is solved exactly by one Riccati sweep (``fixed_sweep``) and a forward
    sweep; the bound multipliers are read off the stationarity, ``lam = -(r + B' pi)`` on the fixed inputs. The
    next working set keeps a fixed input whose multiplier has the right sign and adds a free input outside its
    box. The iterate is certified by the KKT residual alone (``_IPM.residuals``: a wrong-sign multiplier is
    clipped to 0 and stays in the stationarity, an input outside the box is in the feasibility).

    With rows a third mask, ``mc``, holds rows as equalities (``fixed_sweep_rows``, module notes). A stage's
    active rows and fixed inputs must be linearly independent: else its system is singular and nothing certifies.
    """

    def __init__(self, ipm: _IPM):
        self.ipm = ipm

    def origin(self):
        """The stage gradients and defects (gq, gr, gN, dfc) at the step's origin (X = [x_0, 0], U = 0): the
        same for every working set, so computed once per solve and passed to ``solve``. Only stage 0 has a
        nonzero state there: gq = q + [Q_0 x_0, 0], gr = r + [S_0 x_0, 0], gN = q_N, dfc = c + [A_0 x_0, 0]
        (and d - [C_0 x_0, 0])."""
        D, N, nx = self.ipm.data, self.ipm.d.N, self.ipm.d.nx
        x0 = D["x0"]

        def first(M):  # the stage-0 block of a stage matrix times x_0, then zeros
            m = M[:, :nx] @ x0
            return ca.horzcat(m, ca.MX.zeros(m.shape[0], N - 1))

        out = D["q"] + first(D["Q"]), D["r"] + first(D["S"]), D["qN"], D["c"] + first(D["A"])
        return out + ((D["d"] - first(D["C"]),) if self.ipm.d.nc else ())

    def solve(self, ml, mu, origin, mc=None):
        """(ml', mu'[, mc'], X, U, Pi, lam_lb, lam_ub[, lam_c], stationarity, complementarity, feasibility) for
        working set ml, mu[, mc]; ``origin`` are ``origin()``'s values (symbols of the iteration's Function)."""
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
    # with rows the iterations stop once complementarity and feasibility are below tol (the working set is
    # known; at the targets' floor more iterations only move the multipliers by round-off), for the polish
    stop = (lambda c: _certified(c, tol_s)) if as_step is None else \
        (lambda c: ca.logic_or(_certified(c, tol_s), ca.logic_and(c[-2] <= tol_s, c[-1] <= tol_s)))
    ip_cur, ip_its, ip_done = _lazy_loop(name + "_ipm", ip_step, max_iter, start, inner, stop)
    if as_step is not None:
        ip_cur, ip_its, ip_done = _polish(ipm, as_step, ip_cur, ip_its, inner, tol_s, name)
    ipm_fn = ca.Function(name + "_ipm", [u_init] + it + inner, list(ip_cur) + [ip_its, ip_done])
    skip = ca.Function(name + "_skip", [u_init] + it + inner, it + [ca.MX(0), ca.MX(1)])
    return ca.Function.conditional(name + "_fallback", [ipm_fn], skip)


def _polish(ipm: _IPM, as_step: ca.Function, ip_cur, ip_its, inner, tol_s, name: str):
    """Up to two active-set iterations from an uncertified interior-point result's working set (multiplier
    above slack): kept when they certify, else the interior-point result stands."""
    D = ipm.data
    X, U, Pi, ll, lu, lc, tc, *res = ip_cur
    cur = [ll > U - D["lb"], lu > D["ub"] - U, lc > tc, X, U, Pi, ll, lu, lc, *res]
    pol, pol_its, pol_done = _lazy_loop(name + "_polish", as_step, 2, cur, inner + list(_ActiveSet(ipm).origin()),
                                        lambda c: _certified(c, tol_s))
    out = [ca.if_else(pol_done, p, o) for p, o in zip(pol[3:9] + [tc] + pol[-3:], ip_cur)]
    return out, ip_its + pol_its, pol_done


def _active_set_phase(ipm: _IPM, u_init, inner, outer, tol_eff, as_iter: int, name: str):
    """Up to ``as_iter`` active-set iterations (lazily) from the working set of ``u_init`` (its inputs at a bound,
    with rows also the rows active at X = [x_0, 0], U = u_init) -> (carried values, iterations, done, step)."""
    D, nx, nu, N, nc = ipm.data, ipm.d.nx, ipm.d.nu, ipm.d.N, ipm.d.nc
    lb, ub = D["lb"], D["ub"]
    ui = ca.fmin(ca.fmax(u_init, lb), ub)
    z = [ca.MX.zeros(nx, N + 1), ca.MX.zeros(nu, N), ca.MX.zeros(nx, N), ca.MX.zeros(nu, N), ca.MX.zeros(nu, N)]
    ws = [ui <= lb + 1e-9 * (ub - lb), ui >= ub - 1e-9 * (ub - lb)]
    if nc:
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
    return cur, as_its, as_done, as_step


def qp_solver(dims: QPDims, *, max_iter: int = 30, tol: float = 1e-9, as_iter: int = 8,
              name: str = "riccati_qp") -> ca.Function:
    """The solve of the stage-wise QP as one CasADi Function (not compiled: embed or compile it).

    First up to ``as_iter`` primal-dual active-set iterations from the working set of ``u_init``, each one
    Riccati sweep; when their KKT residual is not below ``tol``, the interior-point method from ``u_init`` (up
    to ``max_iter`` iterations; with rows then the polish). All lazily (``Function.conditional``): only the
    iterations that run cost time.

    Parameters
    ----------
    dims : QPDims
        ``nx``, ``nu``, ``N`` and ``nc`` (general rows per stage).
    max_iter : int
        Interior-point iterations at most; once the KKT residual is below ``tol`` the rest pass through.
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
        Inputs ``dims.inputs()`` (shapes ``dims.shapes()``: stage matrices side by side, e.g. A (nx, nx N);
        ``u_init`` a guess of the inputs: its inputs at a bound (to 1e-9 of the box width) are the first
        working set, with the rows active at X = [x_0, 0], U = u_init; the interior-point start is it pushed
        inside the box), outputs ``dims.outputs()``: ``u`` (nu, N), ``x`` (nx, N + 1), ``lam`` (nu, N) =
        lam_ub - lam_lb (positive at an active upper bound), ``objective``, ``stationarity``, ``complementarity``,
        ``feasibility`` (module notes), ``iterations`` (active-set plus interior-point), ``converged`` (1 when
        all three residuals are below ``tol``), ``as_iterations``, ``ipm_iterations`` (with the polish) and,
        with rows, ``lam_c`` (nc, N) >= 0.

    Notes
    -----
    The bounds must satisfy lb < ub componentwise (a fixed input is not supported).
    """
    if not (isinstance(max_iter, int) and max_iter >= 1):
        raise ValueError(f"max_iter = {max_iter!r} is not allowed; expected an integer >= 1")
    if not (isinstance(as_iter, int) and as_iter >= 0):
        raise ValueError(f"as_iter = {as_iter!r} is not allowed; expected an integer >= 0")
    ipm = _IPM(dims)
    names = [k for k in dims.inputs() if k != "u_init"]
    D = ipm.data
    data = [D[k] for k in names]
    nu, N, nc = dims.nu, dims.N, dims.nc
    scale = ca.fmax(1.0, ca.mmax(ca.vertcat(*[ca.mmax(ca.fabs(D[k])) for k in ("Q", "R", "QN", "q", "r", "qN")])))
    tol_s = ca.MX.sym("tol")
    tol_eff = ca.fmax(tol, _FLOOR * scale)  # nothing below round-off of the QP's own numbers is asked for
    inner, outer = data + [tol_s], data + [tol_eff]
    u_init = ca.MX.sym("u_init", nu, N)
    cur, as_its, as_done, as_step = _active_set_phase(ipm, u_init, inner, outer, tol_eff, as_iter, name)
    fallback = _ipm_fallback(ipm, u_init, inner, tol_s, max_iter, name, as_step if nc else None)
    if nc:  # (X, U, Pi, ll, lu, lc) of the active-set phase, its t_c not used (zeros)
        X, U, _, ll, lu, lam_c, _, *res, ip_its, done = fallback(as_done, u_init, *cur[3:9], ca.MX.zeros(nc, N),
                                                                 *cur[-3:], *outer)
    else:
        X, U, _, ll, lu, *res, ip_its, done = fallback(as_done, u_init, *cur[2:], *outer)
    obj = ipm.objective(X, U)
    return ca.Function(name, data + [u_init], [U, X, lu - ll, obj, *res, as_its + ip_its, done, as_its, ip_its]
                       + ([lam_c] if nc else []), list(names) + ["u_init"], list(dims.outputs()))
