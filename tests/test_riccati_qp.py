"""The Riccati interior-point QP against a dense solve of the same QP (condensed by numpy, solved by qpOASES)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla

from segway_ocp.nmpc.riccati_qp import QP_INPUTS, QPDims, qp_solver

NX, NU, N = 4, 2, 15


def _random_qp(seed: int, bound: float = 0.6) -> dict:
    rng = np.random.default_rng(seed)
    A = [sla.expm(0.15 * rng.standard_normal((NX, NX))) for _ in range(N)]
    H = []
    for _ in range(N):
        M = rng.standard_normal((NX + NU, NX + NU))
        H.append(M @ M.T / (NX + NU) + 0.1 * np.eye(NX + NU))
    M = rng.standard_normal((NX, NX))
    return {"x0": 3 * rng.standard_normal((NX, 1)), "A": np.hstack(A),
            "B": np.hstack([rng.standard_normal((NX, NU)) for _ in range(N)]),
            "c": 0.1 * rng.standard_normal((NX, N)), "Q": np.hstack([h[:NX, :NX] for h in H]),
            "S": np.hstack([h[NX:, :NX] for h in H]), "R": np.hstack([h[NX:, NX:] for h in H]),
            "q": rng.standard_normal((NX, N)), "r": rng.standard_normal((NU, N)), "QN": M @ M.T / NX + np.eye(NX),
            "qN": rng.standard_normal((NX, 1)), "lb": -bound * np.ones((NU, N)), "ub": 1.2 * bound * np.ones((NU, N)),
            "u_init": np.zeros((NU, N))}


def _states(d: dict):
    """The states in the inputs: x = Gam u + xc, xc = Phi x0 + e (written out densely); (Gam, xc)."""
    nX = NX * (N + 1)
    Phi, Gam, e = np.zeros((nX, NX)), np.zeros((nX, NU * N)), np.zeros(nX)
    Phi[:NX] = np.eye(NX)
    for k in range(N):
        Ak, Bk = d["A"][:, k * NX:(k + 1) * NX], d["B"][:, k * NU:(k + 1) * NU]
        rows, prev = slice((k + 1) * NX, (k + 2) * NX), slice(k * NX, (k + 1) * NX)
        Phi[rows] = Ak @ Phi[prev]
        Gam[rows] = Ak @ Gam[prev]
        Gam[rows, k * NU:(k + 1) * NU] += Bk
        e[rows] = Ak @ e[prev] + d["c"][:, k]
    return Gam, Phi @ d["x0"].ravel() + e


def _condense(d: dict):
    """The QP in the inputs alone: 1/2 u' H u + g' u + c0, the states eliminated (``_states``)."""
    nX = NX * (N + 1)
    Gam, xc = _states(d)
    Hx, Hxu, Hu = np.zeros((nX, nX)), np.zeros((nX, NU * N)), np.zeros((NU * N, NU * N))
    gx, gu = np.zeros(nX), np.zeros(NU * N)
    for k in range(N):
        xs, us = slice(k * NX, (k + 1) * NX), slice(k * NU, (k + 1) * NU)
        Hx[xs, xs] = d["Q"][:, xs]
        Hxu[xs, us] = d["S"][:, xs].T
        Hu[us, us] = d["R"][:, us]
        gx[xs], gu[us] = d["q"][:, k], d["r"][:, k]
    Hx[N * NX:, N * NX:] = d["QN"]
    gx[N * NX:] = d["qN"].ravel()
    H = Gam.T @ Hx @ Gam + Gam.T @ Hxu + Hxu.T @ Gam + Hu
    return H, Gam.T @ (Hx @ xc + gx) + Hxu.T @ xc + gu, 0.5 * xc @ Hx @ xc + gx @ xc


def _dense_solve(H, g, lb, ub):
    qp = ca.conic("dense", "qpoases", {"h": ca.Sparsity.dense(H.shape[0], H.shape[0]),
                                       "a": ca.Sparsity(0, H.shape[0])}, {"printLevel": "none", "verbose": False})
    return np.asarray(qp(h=H, g=g, lbx=lb, ubx=ub)["x"]).ravel()


_PHASES = {"active_set": {"as_iter": 20, "max_iter": 1}, "interior_point": {"as_iter": 0, "max_iter": 40}}


@pytest.fixture(scope="module", params=sorted(_PHASES))
def solver(request):
    """Each phase alone: the active-set iterations (checked below to have certified without the fallback)
    and the interior-point method."""
    return request.param, qp_solver(QPDims(NX, NU, N), tol=1e-10, **_PHASES[request.param])


def _solve(solver, d):
    phase, fn = solver
    out = fn.call({k: d[k] for k in QP_INPUTS})
    if phase == "active_set":
        assert float(out["ipm_iterations"]) == 0 and float(out["as_iterations"]) >= 1
    else:
        assert float(out["as_iterations"]) == 0 and float(out["ipm_iterations"]) >= 1
    return out


@pytest.mark.parametrize("seed", range(4))
def test_matches_the_dense_qp_with_active_bounds(solver, seed):
    d = _random_qp(seed)
    out = _solve(solver, d)
    u = np.asarray(out["u"]).ravel(order="F")
    H, g, c0 = _condense(d)
    lb, ub = d["lb"].ravel(order="F"), d["ub"].ravel(order="F")
    ud = _dense_solve(H, g, lb, ub)
    active = np.sum((ud <= lb + 1e-9) | (ud >= ub - 1e-9))
    assert active >= 3  # the bounds matter: several inputs sit at them
    obj, obj_d = 0.5 * u @ H @ u + g @ u + c0, 0.5 * ud @ H @ ud + g @ ud + c0
    assert abs(obj - obj_d) <= 1e-9 * abs(obj_d)
    assert abs(float(out["objective"]) - obj) <= 1e-9 * abs(obj)
    # KKT residual of the dense QP at our solution: projected gradient (stationarity and complementarity)
    assert np.abs(u - np.clip(u - (H @ u + g), lb, ub)).max() <= 1e-8
    assert float(out["converged"]) == 1 and float(out["stationarity"]) <= 1e-10
    # the states are the dynamics' rollout of the inputs
    X = np.asarray(out["x"])
    for k in range(N):
        xk = d["A"][:, k * NX:(k + 1) * NX] @ X[:, k] + d["B"][:, k * NU:(k + 1) * NU] @ u[k * NU:(k + 1) * NU]
        assert np.allclose(X[:, k + 1], xk + d["c"][:, k], atol=1e-12)


def test_without_active_bounds_it_is_the_linear_solve(solver):
    d = _random_qp(7, bound=1e3)
    out = _solve(solver, d)
    H, g, _ = _condense(d)
    u_lin = np.linalg.solve(H, -g)
    assert np.abs(u_lin).max() < 1e2  # inactive bounds
    assert np.abs(np.asarray(out["u"]).ravel(order="F") - u_lin).max() <= 1e-8 * np.abs(u_lin).max()
    assert np.abs(np.asarray(out["lam"])).max() <= 1e-8  # no bound multiplier left


@pytest.mark.parametrize("as_iter", [0, 1])
def test_an_iteration_cap_is_reported_not_hidden(as_iter):
    # one active-set iteration from the empty working set, then one interior-point iteration: neither certifies
    d = _random_qp(0)
    out = qp_solver(QPDims(NX, NU, N), max_iter=1, as_iter=as_iter, tol=1e-10).call({k: d[k] for k in QP_INPUTS})
    assert float(out["converged"]) == 0 and float(out["iterations"]) == as_iter + 1
    kkt = max(float(out["stationarity"]), float(out["complementarity"]), float(out["feasibility"]))
    assert kkt > 1e-10


def test_a_failed_active_set_phase_falls_back_to_the_interior_point_method():
    d = _random_qp(1)
    out = qp_solver(QPDims(NX, NU, N), max_iter=40, as_iter=1, tol=1e-10).call({k: d[k] for k in QP_INPUTS})
    assert float(out["as_iterations"]) == 1 and float(out["ipm_iterations"]) >= 1
    assert float(out["converged"]) == 1


def test_warm_started_at_the_solution_one_active_set_iteration_certifies():
    d = _random_qp(2)
    H, g, _ = _condense(d)
    lb, ub = d["lb"].ravel(order="F"), d["ub"].ravel(order="F")
    ud = _dense_solve(H, g, lb, ub)
    d["u_init"] = ud.reshape(N, NU).T
    out = qp_solver(QPDims(NX, NU, N), max_iter=40, tol=1e-10).call({k: d[k] for k in QP_INPUTS})
    assert float(out["as_iterations"]) == 1 and float(out["ipm_iterations"]) == 0
    assert float(out["converged"]) == 1
    assert np.abs(np.asarray(out["u"]).ravel(order="F") - ud).max() <= 1e-8 * np.abs(ud).max()


# -- general rows C_k x_k + D_k u_k <= d_k ------------------------------------------------------------------

NC = 2


def _rows_qp(seed: int, fraction: float = 0.4, margin: float = 0.3) -> tuple:
    """A random QP with NC random rows per stage: the first row cut ``margin`` below its value at the box-only
    solution at a ``fraction`` of the stages (the stages returned), every other row 1e3 above it."""
    d = _random_qp(seed, bound=2.0)
    rng = np.random.default_rng(100 + seed)
    d["C"], d["D"] = rng.standard_normal((NC, NX * N)), rng.standard_normal((NC, NU * N))
    d["d"] = np.full((NC, N), 1e6)
    H, g, _ = _condense(d)
    G, h = _condensed_rows(d)
    u_box = _dense_rows_solve(H, g, d["lb"].ravel(order="F"), d["ub"].ravel(order="F"), G, h)
    at_box = (G @ u_box - h).reshape(N, NC).T + d["d"]  # C x + D u at the box-only solution
    cut = np.flatnonzero(np.random.default_rng(seed).random(N) < fraction)
    d["d"] = at_box + 1e3
    d["d"][0, cut] = at_box[0, cut] - margin
    return d, cut


def _condensed_rows(d: dict):
    """The rows in the inputs alone: G u <= h (written out densely, the states eliminated by ``_states``)."""
    Gam, xc = _states(d)
    G, h = np.zeros((NC * N, NU * N)), np.zeros(NC * N)
    for k in range(N):
        Ck, Dk, rk = d["C"][:, k * NX:(k + 1) * NX], d["D"][:, k * NU:(k + 1) * NU], slice(k * NC, (k + 1) * NC)
        G[rk] = Ck @ Gam[k * NX:(k + 1) * NX]
        G[rk, k * NU:(k + 1) * NU] += Dk
        h[rk] = d["d"][:, k] - Ck @ xc[k * NX:(k + 1) * NX]
    return G, h


def _dense_rows_solve(H, g, lb, ub, G=None, h=None):
    """qpOASES on the condensed QP (with the rows G u <= h when given)."""
    n = H.shape[0]
    G = np.zeros((0, n)) if G is None else G
    qp = ca.conic("dense", "qpoases", {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(*G.shape)},
                  {"printLevel": "none", "verbose": False, "nWSR": 10000})
    r = qp(h=H, g=g, lbx=lb, ubx=ub, a=G, lba=-np.inf * np.ones(G.shape[0]), uba=np.zeros(0) if h is None else h)
    return np.asarray(r["x"]).ravel()


_ROW_PHASES = {"active_set": {"as_iter": 20, "max_iter": 1}, "interior_point": {"as_iter": 0, "max_iter": 40},
               "both": {"as_iter": 8, "max_iter": 40}}


# the active-set phase alone certifies seeds 1, 4, 5 (on seeds 2, 3 its working sets cycle, as the primal-dual
# active-set method may off M-matrix problems: the interior-point method's case, checked on them)
@pytest.mark.parametrize("phase, seed", [("active_set", s) for s in (1, 4, 5)]
                         + [(p, s) for p in ("interior_point", "both") for s in (1, 2, 3)])
def test_rows_match_the_dense_qp_and_satisfy_kkt(phase, seed):
    """Rows active at a known set of stages: the solution is qpOASES's on the condensed QP (objective 1e-6,
    inputs 1e-5), certified, and the condensed QP's own KKT conditions hold at it with the solve's multipliers
    (stationarity H u + g + lam + G' lam_c = 0, lam_c >= 0, complementarity, feasibility)."""
    d, cut = _rows_qp(seed)
    fn = qp_solver(QPDims(NX, NU, N, nc=NC), tol=1e-9, **_ROW_PHASES[phase])
    out = fn.call({k: d[k] for k in fn.name_in()})
    assert float(out["converged"]) == 1
    assert max(float(out[k]) for k in ("stationarity", "complementarity", "feasibility")) <= 1e-9
    if phase == "active_set":
        assert float(out["ipm_iterations"]) == 0
    if phase == "interior_point":
        assert float(out["as_iterations"]) == 0 and float(out["ipm_iterations"]) >= 1
    u = np.asarray(out["u"]).ravel(order="F")
    H, g, c0 = _condense(d)
    G, h = _condensed_rows(d)
    lb, ub = d["lb"].ravel(order="F"), d["ub"].ravel(order="F")
    ud = _dense_rows_solve(H, g, lb, ub, G, h)
    active = np.abs(G @ ud - h).reshape(N, NC).T <= 1e-8
    assert active[0, cut].sum() >= max(2, cut.size // 2) and not active[1].any()  # the cut rows bind
    obj, obj_d = 0.5 * u @ H @ u + g @ u + c0, 0.5 * ud @ H @ ud + g @ ud + c0
    assert abs(obj - obj_d) <= 1e-6 * max(1.0, abs(obj_d))
    assert abs(float(out["objective"]) - obj) <= 1e-9 * max(1.0, abs(obj))
    assert np.abs(u - ud).max() <= 1e-5
    lam, lam_c = np.asarray(out["lam"]).ravel(order="F"), np.asarray(out["lam_c"]).ravel(order="F")
    slack = h - G @ u
    assert np.abs(H @ u + g + lam + G.T @ lam_c).max() <= 1e-7
    assert lam_c.min() >= 0 and np.abs(lam_c * slack).max() <= 1e-8 and slack.min() >= -1e-9
    assert np.all((lam_c > 1e-8) <= active.T.ravel())  # multipliers only on rows qpOASES has active


def test_rows_a_failed_active_set_phase_falls_back_to_the_interior_point_method():
    """One active-set iteration from the empty working set cannot certify (the cut rows are violated there): the
    interior-point method with the rows' slacks and multipliers takes over and certifies."""
    d, _ = _rows_qp(2)
    fn = qp_solver(QPDims(NX, NU, N, nc=NC), tol=1e-9, as_iter=1, max_iter=40)
    out = fn.call({k: d[k] for k in fn.name_in()})
    assert float(out["as_iterations"]) == 1 and float(out["ipm_iterations"]) >= 1
    assert float(out["converged"]) == 1
    H, g, _ = _condense(d)
    ud = _dense_rows_solve(H, g, d["lb"].ravel(order="F"), d["ub"].ravel(order="F"), *_condensed_rows(d))
    assert np.abs(np.asarray(out["u"]).ravel(order="F") - ud).max() <= 1e-5


def test_rows_far_away_change_nothing():
    """Rows 1e6 away: the solve with rows is the box-only solve (to round-off), the rows' multipliers 0; the
    box-only solve keeps its interface (no row inputs, no lam_c)."""
    d = _random_qp(0)
    plain = qp_solver(QPDims(NX, NU, N), tol=1e-10)
    assert plain.name_in() == list(QP_INPUTS) and "lam_c" not in plain.name_out()
    ref = plain.call({k: d[k] for k in QP_INPUTS})
    rng = np.random.default_rng(5)
    d.update(C=rng.standard_normal((NC, NX * N)), D=rng.standard_normal((NC, NU * N)), d=np.full((NC, N), 1e6))
    rows = qp_solver(QPDims(NX, NU, N, nc=NC), tol=1e-10)
    out = rows.call({k: d[k] for k in rows.name_in()})
    assert float(out["converged"]) == 1 and np.abs(np.asarray(out["lam_c"])).max() == 0
    u, u_ref = np.asarray(out["u"]), np.asarray(ref["u"])
    assert np.abs(u - u_ref).max() <= 1e-10 * np.abs(u_ref).max()


@pytest.mark.parametrize("bad", ["q", "A"])
def test_a_non_finite_iterate_is_never_certified(bad):
    """CasADi's fmax drops NaN, so residuals taken as maxima over a NaN iterate read -inf: a QP whose data holds a
    NaN (a linearisation of a diverged plan) came back converged after one iteration with a NaN solution. It must
    come back not converged, its reported residuals above tol (the iterate it keeps is a finite one)."""
    d = _random_qp(2)
    d[bad] = np.array(d[bad], dtype=float)
    d[bad][0, 1] = np.nan
    out = qp_solver(QPDims(NX, NU, N), tol=1e-10).call({k: d[k] for k in QP_INPUTS})
    kkt = [float(out[k]) for k in ("stationarity", "complementarity", "feasibility")]
    assert float(out["converged"]) == 0 and max(kkt) > 1e-10 and min(kkt) > -np.inf
