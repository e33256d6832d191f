"""do-mpc (5.x) on segway_ocp's OCP: a discrete-time model whose step IS our RK4 stage map.

Set-up (fair, like for like):
- ``Model("discrete")`` with ``x+ = F(x, u, road)``, F = n_sub RK4 steps on ``model.ode(problem, "smooth")``
  (``common.ocp_data``): both transcribe the same multiple-shooting NLP (no collocation).
- time-varying parameters per stage: the n_sub midpoint roads of the stage (the same samples of the same
  preview as ours, ``nm.preview``) and the reference state r_k; the tvp callback fills them from one
  numpy array per sample (no per-node interpolation in Python).
- lterm = e'Qe + u'Ru + pen(x), mterm = e_N'P e_N + pen(x_N), rterm = R_rate (do-mpc penalises u_k - u_{k-1}
  with u_{-1} the previously applied input, as ours); box on u.
- compile: do-mpc's ``compile_nlp`` (C code of its NLP, which do-mpc builds in SX) was tried on an earlier
  build: the generated file was ~117 MB and gcc -O2 had not finished after 6 CPU minutes, so do-mpc runs on
  CasADi's SX virtual machine (its default); the benchmark says so in its output (``COMPILE``).
- IPOPT with the settings every NLP reference gets (``common.NLP_TOL``, ``common.NLP_MAX_ITER``,
  honor_original_bounds, IPOPT's defaults otherwise) and the linear solver chosen by the caller ("mumps" or
  "spral"; MA27/MA57/Pardiso are not in this CasADi build).
- warm start: the one of every solver (``common.warm_plan``: our plan shifted by one sample with a DLQR step
  appended, the DLQR rollout at the first sample), written into do-mpc's ``opt_x_num`` before each
  ``make_step``; primal only (IPOPT's warm_start_init_point is off, so the multipliers do-mpc passes on are
  not used).

Times: ``step_ms`` = the whole ``make_step`` (tvp callback, parameter packing, IPOPT, bookkeeping) - what the
loop waits for, the number ours compares with; ``solve_ms`` = IPOPT's own wall time (``t_wall_total``).
"""

from __future__ import annotations

import time
import warnings

import casadi as ca
import numpy as np

from .common import NLP_MAX_ITER, NLP_TOL, OCPData, warm_plan

IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": NLP_TOL,
                 "ipopt.max_iter": NLP_MAX_ITER, "ipopt.honor_original_bounds": "yes", "expand": True}
COMPILE = ("none used: do-mpc's compile_nlp generated ~117 MB of C that gcc -O2 had not compiled after 6 CPU "
           "minutes (earlier measurement); CasADi's SX virtual machine")


def available() -> str:
    """'' when do-mpc imports, else why not."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import do_mpc  # noqa: F401
    except ImportError as exc:
        return f"do-mpc not installed ({exc}); pip install do-mpc"
    return ""


def build(d: OCPData, *, linear_solver: str = "mumps"):
    """A do-mpc MPC on the OCP (built once); returns ``loop(road, speed)`` -> ``step(k, x, u_prev) -> (u,
    solve_ms, ok)`` for ``common.run_loop`` (sample 0 resets the warm start to the DLQR rollout)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import do_mpc

    N, ns, nr = d.N, d.n_sub, d.n_road
    model = do_mpc.model.Model("discrete")
    x = model.set_variable("_x", "x", shape=(6, 1))
    u = model.set_variable("_u", "u", shape=(2, 1))
    rd = model.set_variable("_tvp", "road", shape=(nr * ns, 1))
    xr = model.set_variable("_tvp", "xref", shape=(6, 1))
    model.set_rhs("x", d.F(x, u, ca.reshape(rd, nr, ns)))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = N
    mpc.settings.t_step = d.dt
    mpc.settings.n_robust = 0
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {**IPOPT_OPTIONS, "ipopt.linear_solver": linear_solver}
    e = x - xr
    mpc.set_objective(lterm=ca.bilin(d.Q, e, e) + ca.bilin(d.R, u, u) + d.penalty(x[2]),
                      mterm=ca.bilin(d.P, e, e) + d.penalty(x[2]))
    mpc.set_rterm(u=np.diag(d.Rr))
    mpc.bounds["lower", "_u", "u"] = -d.lim
    mpc.bounds["upper", "_u", "u"] = d.lim
    tvp = mpc.get_tvp_template()
    now = {"pv": np.zeros((nr, d.nm.n_preview)), "ref": d.refs(0.0, 0.0), "plan": None}

    def tvp_fun(_t):
        mids = d.stage_roads(now["pv"])  # (nr, ns N)
        stage = mids.reshape(nr, N, ns).transpose(1, 2, 0).reshape(N, ns * nr)  # row k: stage k, column-major
        for k in range(N + 1):
            tvp["_tvp", k, "road"] = stage[min(k, N - 1)]
            tvp["_tvp", k, "xref"] = now["ref"][:, k]
        return tvp

    mpc.set_tvp_fun(tvp_fun)
    mpc.setup()
    timed = _TimedSolver(mpc.S)
    mpc.S = timed

    def loop(road, speed):
        return lambda k, xk, u_prev: step(road, float(speed), k, xk, u_prev)

    def step(road, v, k, xk, u_prev):
        now["pv"] = d.preview(road, xk[0], v)
        now["ref"] = d.refs(v * k * d.dt, v)
        if k == 0:
            mpc.x0 = xk
            mpc.u0 = np.zeros(2)
            mpc.set_initial_guess()
            for name in ("lam_x_num", "lam_g_num"):  # no multipliers carried over from another run
                if getattr(mpc, name, None) is not None:
                    setattr(mpc, name, 0 * getattr(mpc, name))
            now["plan"] = None
        guess = warm_plan(d, now["plan"], xk, v * k * d.dt, v, now["pv"])
        Xg, Ug = d.nm.states(guess), d.nm.inputs(guess)
        for j in range(N + 1):
            mpc.opt_x_num["_x", j, 0, -1] = Xg[:, j]
        for j in range(N):
            mpc.opt_x_num["_u", j, 0] = Ug[:, j]
        uk = np.asarray(mpc.make_step(np.asarray(xk, float).reshape(6, 1))).ravel()
        X = np.column_stack([np.asarray(mpc.opt_x_num["_x", j, 0, -1]).ravel() for j in range(N + 1)])
        U = np.column_stack([np.asarray(mpc.opt_x_num["_u", j, 0]).ravel() for j in range(N)])
        now["plan"] = np.concatenate([X.ravel(order="F"), U.ravel(order="F")])
        return uk, timed.ms, mpc.solver_stats.get("return_status") == "Solve_Succeeded"

    return loop


class _TimedSolver:
    """Stands in for do-mpc's nlpsol: forwards the call and times it (IPOPT's solve as do-mpc calls it)."""

    def __init__(self, solver):
        self.solver = solver
        self.ms = float("nan")

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        out = self.solver(*args, **kwargs)
        self.ms = 1e3 * (time.perf_counter() - t0)
        return out

    def stats(self):
        return self.solver.stats()
