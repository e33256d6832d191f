"""do-mpc (5.x) on segway_ocp's OCP: a discrete-time model whose step IS our RK4 stage map.

Set-up (fair, like for like):
- ``Model("discrete")`` with ``x+ = F(x, u, road)``, F = n_sub RK4 steps on ``model.ode(problem, "smooth")``
  (``common.ocp_data``): both transcribe the same multiple-shooting NLP (no collocation).
- time-varying parameters per stage: the n_sub midpoint roads of the stage (the same samples of the same
  preview as ours, ``nm.preview``) and the reference state r_k; the tvp callback fills them from one
  numpy array per sample (no per-node interpolation in Python).
- lterm = e'Qe + u'Ru + pen(x), mterm = e_N'P e_N + pen(x_N), rterm = R_rate (do-mpc penalises u_k - u_{k-1}
  with u_{-1} the previously applied input, as ours); box on u.
- do-mpc's ``compile_nlp`` (C code of the NLP) was tried: the generated file is ~117 MB and gcc -O2 had not
  finished after 6 CPU minutes, so do-mpc runs on CasADi's SX virtual machine (its default).
- IPOPT with our reference's options (tol 1e-8, warm start of primal and duals - do-mpc passes its previous
  solution and multipliers -, small initial barrier, honor_original_bounds) and the linear solver chosen
  by the caller ("mumps" or "spral"; MA27/MA57/Pardiso are not in this CasADi build).
- first sample: the DLQR rollout as initial guess (what ours starts from).

Times: ``step_ms`` = the whole ``make_step`` (tvp callback, parameter packing, IPOPT, bookkeeping) - what the
loop waits for, the number ours compares with; ``solve_ms`` = IPOPT's own wall time (``t_wall_total``).
"""

from __future__ import annotations

import time
import warnings

import casadi as ca
import numpy as np

from .common import OCPData

IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-8,
                 "ipopt.max_iter": 200, "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-6,
                 "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
                 "ipopt.honor_original_bounds": "yes", "expand": True}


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
    now = {"pv": np.zeros((nr, d.nm.n_preview)), "ref": d.refs(0.0, 0.0)}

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
            guess = np.asarray(d.nm.initial(xk, np.array([0.0, v]), now["pv"])).ravel()
            Xg, Ug = d.nm.states(guess), d.nm.inputs(guess)
            mpc.x0 = xk
            mpc.u0 = np.zeros(2)
            mpc.set_initial_guess()
            for name in ("lam_x_num", "lam_g_num"):  # no multipliers carried over from another run
                if getattr(mpc, name, None) is not None:
                    setattr(mpc, name, 0 * getattr(mpc, name))
            for j in range(N + 1):
                mpc.opt_x_num["_x", j, 0, -1] = Xg[:, j]
            for j in range(N):
                mpc.opt_x_num["_u", j, 0] = Ug[:, j]
        uk = np.asarray(mpc.make_step(np.asarray(xk, float).reshape(6, 1))).ravel()
        return uk, timed.ms, bool(mpc.solver_stats.get("success", False))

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
