"""rockit (rockit-meco 0.6) on segway_ocp's OCP: discrete-time states stepped by our RK4 stage map.

Set-up:
- ``Ocp(t0=0, T=N dt)``, states x (6) and the previous input up (2, ``up+ = u``, ``up_0`` = the applied input),
  so the rate penalty (u_k - u_{k-1})' R_rate (u_k - u_{k-1}) is a stage term (keeps the OCP stage-wise, which
  fatrop needs); ``set_next(x, F(x, u, road_k))`` with F = n_sub RK4 steps on ``model.ode(problem, "smooth")``
  (``common.ocp_data``), ``MultipleShooting(N=N)``: the same NLP as ours.
- parameters: the stage roads (a control-grid parameter, our preview's midpoint samples), the reference
  position s_ref and speed v (r_k = [s_ref + v t_k, 0, 0, v, 0, 0]), x(t) and u_prev.
- objective ``sum_control(l_k)`` + ``at_tf(e_N' P e_N + pen(x_N))``; box on u.
- solver: "fatrop" through CasADi's nlpsol plugin with ``structure_detection = "auto"`` (rockit's own
  ``external_method('fatrop')`` needs fatrop built from source with cmake: not tried), or "ipopt" (MUMPS);
  both with the settings every NLP reference gets (``common.NLP_TOL``, ``common.NLP_MAX_ITER``) and the one
  warm start (``common.warm_plan``: our plan shifted by one sample with a DLQR step appended; primal only).
- compile: with ``jit`` CasADi's JIT of the nlpsol (``common.NLPSOL_JIT``, the oracle not expanded), else
  expanded to SX on CasADi's virtual machine.
- ``ocp.to_function`` makes one CasADi Function (parameters, initial guess) -> (solution): the loop calls it
  directly (rockit's ``set_value``/``solve`` bookkeeping is avoided, as rockit's repeated_solve example advises).

Times: ``step_ms`` = preview + guess shift + the Function call (what the loop waits for); ``solve_ms`` = the
Function call.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .common import NLP_MAX_ITER, NLP_TOL, OCPData, nlpsol_jit, warm_plan

SOLVER_OPTIONS = {
    "fatrop": {"structure_detection": "auto", "print_time": False, "debug": False,
               "fatrop.print_level": 0, "fatrop.tol": NLP_TOL, "fatrop.max_iter": NLP_MAX_ITER},
    "ipopt": {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": NLP_TOL,
              "ipopt.max_iter": NLP_MAX_ITER, "ipopt.honor_original_bounds": "yes", "ipopt.linear_solver": "mumps"},
}


def available() -> str:
    """'' when rockit imports, else why not."""
    try:
        import rockit  # noqa: F401
    except ImportError as exc:
        return f"rockit not installed ({exc}); pip install rockit-meco"
    return ""


def build(d: OCPData, *, solver: str = "fatrop", jit: bool = True):
    """A rockit OCP compiled to one Function (built once; ``jit``: CasADi's JIT of the nlpsol); returns ``loop(road, speed)`` -> ``step(k, x,
    u_prev) -> (u, solve_ms, ok)`` for ``common.run_loop``."""
    import rockit

    N, ns, nr = d.N, d.n_sub, d.n_road
    ocp = rockit.Ocp(t0=0, T=N * d.dt)
    x = ocp.state(6)
    up = ocp.state(2)
    u = ocp.control(2)
    rd = ocp.parameter(nr * ns, grid="control")
    s0 = ocp.parameter()
    vp = ocp.parameter()
    x0p = ocp.parameter(6)
    up0 = ocp.parameter(2)
    ocp.set_next(x, d.F(x, u, ca.reshape(rd, nr, ns)))
    ocp.set_next(up, u)
    xr = ca.vertcat(s0 + vp * ocp.t, 0, 0, vp, 0, 0)
    e = x - xr
    du = u - up
    ocp.add_objective(ocp.sum(ca.bilin(d.Q, e, e) + ca.bilin(d.R, u, u) + ca.bilin(d.Rr, du, du)
                              + d.penalty(x[2])))
    ocp.add_objective(ocp.at_tf(ca.bilin(d.P, e, e) + d.penalty(x[2])))
    ocp.subject_to(ocp.at_t0(x) == x0p)
    ocp.subject_to(ocp.at_t0(up) == up0)
    ocp.subject_to(-d.lim <= (u <= d.lim))
    ocp.solver(solver, {**SOLVER_OPTIONS[solver], **nlpsol_jit(jit)})
    ocp.method(rockit.MultipleShooting(N=N))
    ocp.set_value(rd, np.zeros((nr * ns, N)))
    for par in (s0, vp):
        ocp.set_value(par, 0.0)
    ocp.set_value(x0p, np.zeros(6))
    ocp.set_value(up0, np.zeros(2))
    Xs = ocp.sample(x, grid="control")[1]
    Ups = ocp.sample(up, grid="control")[1]
    Us = ocp.sample(u, grid="control-")[1]
    fn = ocp.to_function("rockit_" + solver, [ocp.value(x0p), ocp.value(up0), ocp.sample(rd, grid="control-")[1],
                                              ocp.value(s0), ocp.value(vp), Xs, Ups, Us], [Xs, Ups, Us])
    state = {}

    def loop(road, speed):
        return lambda k, xk, u_prev: step(road, float(speed), k, xk, u_prev)

    def step(road, v, k, xk, u_prev):
        pv = d.preview(road, xk[0], v)
        mids = d.stage_roads(pv)  # (nr, ns N)
        stage = mids.reshape(nr, N, ns).transpose(1, 2, 0).reshape(N, ns * nr).T  # column k: stage k
        ref = np.array([v * k * d.dt, v])
        guess = warm_plan(d, state.get("plan") if k else None, xk, ref[0], v, pv)
        Xg, Ug = d.nm.states(guess), d.nm.inputs(guess)
        Upg = np.hstack([np.asarray(u_prev, float).reshape(2, 1), Ug])
        t0 = time.perf_counter()
        Xo, _, Uo = fn(xk, u_prev, stage, ref[0], v, Xg, Upg, Ug)
        ms = 1e3 * (time.perf_counter() - t0)
        state["X"], state["U"] = np.asarray(Xo), np.asarray(Uo)
        state["plan"] = np.concatenate([state["X"].ravel(order="F"), state["U"].ravel(order="F")])
        ok = _feasible(d, state["X"], state["U"], stage)
        return state["U"][:, 0], ms, ok

    return loop


def _feasible(d: OCPData, X, U, stage, tol: float = 1e-6) -> bool:
    """The solver's own success flag is not exposed through to_function: check the returned plan instead
    (finite, shooting gaps below ``tol`` with our stage map, inputs inside the box to 1e-6 relative: fatrop
    has no honor_original_bounds and returns |tau| = tau_max (1 + 1e-8) on active bounds; the loop clips)."""
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        return False
    nr, ns = d.n_road, d.n_sub
    gaps = np.asarray(d.F.map(d.N)(X[:, :-1], U, ca.reshape(ca.DM(stage), nr, ns * d.N))) - X[:, 1:]
    return bool(np.max(np.abs(gaps)) < tol and np.all(np.abs(U) <= d.lim[:, None] * (1 + 1e-6)))
