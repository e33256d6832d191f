"""The NMPC's optimal control problem: options, shooting map, cost, DLQR terminal cost, and its Gauss-Newton QP.

Multiple shooting over N intervals of dt, each ``n_sub`` steps of ``_casadi.rk4`` on the smooth-contact
``model.ode`` with the road held at each step's midpoint::

    min  sum_{k<N} l_k(x_k, u_{k-1}, u_k) + (x_N - r_N)' P (x_N - r_N) + pen(x_N)
    s.t. x_0 = x(t),  x_{k+1} = F(x_k, u_k, road_k),  |u_k| <= u_max
    l_k = (x_k - r_k)' Q (x_k - r_k) + u_k' R u_k + (u_k - u_{k-1})' R_rate (u_k - u_{k-1}) + pen(x_k)
    pen(x) = w_s relu(|theta| - theta_soft)^2        (the soft pitch bound, its slack eliminated)

``r_k = [s_ref + v t_k, 0, 0, v, 0, 0]``, ``u_{-1}`` the previously applied input. ``P`` is the DARE solution of
the DLQR of the shooting map linearised at the moving upright equilibrium (``casadi.jacobian``), so near
equilibrium with inactive bounds and ``R_rate = 0`` the first move is the DLQR's ``-K x0``.

On a slip problem (``traction = "slip"``) the prediction is the slip model itself: the state has the wheel's
spin rate omega as a 7th entry (``model.n_state``), weighed by nothing (Q's row is zero: its mode is fast and
stable), referenced to v / r, and each of the n_sub steps is ``n_micro`` RK4 steps (``micro_steps``), enough to
keep the slip mode's pole inside RK4's stability region at rest under the model's bounding load
(``model.rk4_substeps``); the micro step is one called Function (``never_inline``), so the generated code
stays the size of one step.

With ``problem.motor`` (SPEC section 2b) every stage k = 0 .. N-1 also carries the motor's envelope, two rows
linear in (x_k, u_k) with the motor speed w_m = omega - thetadot (rolling: xdot / r - thetadot), k_m = tau_s /
w_0::

    tau_w,k + k_m w_m(x_k) <= tau_s,   -tau_w,k - k_m w_m(x_k) <= tau_s,   |tau_w,k| <= min(tau_w_max, tau_s)

(stage 0's state is x(t): there the rows bound tau_w at today's speed; later they are state-dependent).

The Gauss-Newton QP in the step (dx, du) has the augmented stage state z_k = (dx_k, du_{k-1}) (the input rate
couples neighbouring stages) and is handed to ``riccati_qp`` as a generic stage-wise QP; the envelope's rows
are its general rows (exact: they are linear), C dz + D du <= tau_s - (C x_plan + D u_plan).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..lqr import dlqr_gain
from ..model import n_state
from ..problem import Problem
from ..shooting import micro_steps, stage_functions
from ..sample import input_rule, reference, reference_radius

__all__ = ["NMPCOptions", "MODES", "OCP", "stage_functions", "stage_cost", "dlqr", "micro_steps", "NX", "NU"]

MODES = ("rti", "converged", "ipopt")
PREDICTIONS = ("model", "rolling")  #: the problem's own traction, or the rolling wheel on a slip plant
NX, NU = 6, 2  # the rolling model's state and the inputs; a problem's own state size is ``model.n_state``


@dataclass(frozen=True, kw_only=True)
class NMPCOptions:
    """How the OCP is solved (the method, not the vehicle); ``from_problem`` takes N and dt from the file.

    Attributes
    ----------
    horizon : int
        Shooting intervals N.
    dt : float
        Sample time and shooting interval [s].
    n_sub : int
        RK4 steps per interval.
    mode : {"rti", "converged", "ipopt"}
    qp_iter : int
        Interior-point iterations at most per QP (its fallback when the active-set iterations do not certify).
    qp_as_iter : int
        Primal-dual active-set iterations at most per QP, from the working set of the plan's inputs at their
        bounds (0: the interior-point method alone).
    qp_tol : float
        QP KKT tolerance (stationarity and complementarity, the cost's units).
    max_iter : int
        SQP iteration cap (``converged`` and the first sample of ``rti``); 0 makes every such solve fail.
    tol : float
        SQP step tolerance: max |du| / u_max and max |dx| [SI].
    smoothing : float or None
        Smoothing length of the predictor's contact law (``model.ode``), None: the model's default.
    jit : bool
        JIT-compile the solve Function.
    replay_samples : int
        At most this many consecutive samples replay the shifted plan after a failed solve; then the DLQR.
    replay_tol : tuple of 6 floats
        The plan is replayed only while |x - x_planned| <= replay_tol componentwise on the first six states [SI].
    prediction : {"model", "rolling"}
        The model the OCP predicts with: the problem's own (its traction) or, on a slip problem, the same
        vehicle with a rolling wheel (6 states, ``build.prediction_problem``; a stated model mismatch).
    preview_reach : float
        How far ahead of the wheel the preview reads the road [m] (a scanner's range less what the vehicle
        covered during its latency, ``sensors.scanner_reach``); beyond it the last height held flat. inf: the
        whole horizon.
    """

    horizon: int = 40
    dt: float = 0.02
    n_sub: int = 4
    mode: str = "rti"
    qp_iter: int = 30
    qp_as_iter: int = 8
    qp_tol: float = 1e-8
    max_iter: int = 20
    tol: float = 1e-7
    smoothing: float | None = None
    jit: bool = True
    replay_samples: int = 5
    replay_tol: tuple = (math.inf, 0.05, math.radians(2.0), 0.5, 0.5, math.radians(20.0))
    prediction: str = "model"
    preview_reach: float = math.inf

    def __post_init__(self):
        checks = [("mode", self.mode in MODES, f"one of {', '.join(MODES)}"),
                  ("prediction", self.prediction in PREDICTIONS, f"one of {', '.join(PREDICTIONS)}"),
                  ("horizon", isinstance(self.horizon, int) and 2 <= self.horizon <= 400, "an integer in [2, 400]"),
                  ("dt", isinstance(self.dt, float) and math.isfinite(self.dt) and 0 < self.dt <= 0.2,
                   "a sample time in (0, 0.2] s"),
                  ("n_sub", isinstance(self.n_sub, int) and 1 <= self.n_sub <= 20, "an integer in [1, 20]"),
                  ("qp_iter", isinstance(self.qp_iter, int) and self.qp_iter >= 1, "an integer >= 1"),
                  ("qp_as_iter", isinstance(self.qp_as_iter, int) and self.qp_as_iter >= 0, "an integer >= 0"),
                  ("max_iter", isinstance(self.max_iter, int) and self.max_iter >= 0, "an integer >= 0"),
                  ("tol", self.tol > 0, "a number > 0"), ("qp_tol", self.qp_tol > 0, "a number > 0"),
                  ("replay_samples", isinstance(self.replay_samples, int) and self.replay_samples >= 0,
                   "an integer >= 0"),
                  ("replay_tol", len(self.replay_tol) == NX, "6 numbers"),
                  ("preview_reach", isinstance(self.preview_reach, float) and self.preview_reach >= 0,
                   "a distance >= 0 [m] or inf")]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"{name} = {getattr(self, name)!r} is not allowed; expected {allowed}")

    @classmethod
    def from_problem(cls, problem: Problem, **changes) -> "NMPCOptions":
        """The problem file's N and dt, the defaults for the rest; ``changes`` override (None: keep)."""
        base = {"horizon": int(problem.nmpc.horizon), "dt": float(problem.nmpc.dt)}
        base.update({k: v for k, v in changes.items() if v is not None or k == "smoothing"})
        if "dt" in base:
            base["dt"] = float(base["dt"])
        return cls(**base)

    def replace(self, **changes) -> "NMPCOptions":
        """A copy with ``changes`` (checked again)."""
        return dataclasses.replace(self, **changes)


def _weights(problem: Problem):
    """Q (nx x nx: the problem's six weights, zero on a slip state's wheel spin rate), R and R_rate."""
    s, nx = problem.nmpc, n_state(problem)
    return np.diag(np.r_[s.q, np.zeros(nx - NX)]), np.diag(s.r), np.diag(s.r_rate)


def _equilibrium(problem: Problem, speed: float) -> np.ndarray:
    """The moving upright equilibrium at ``speed`` [m/s] on a flat road (slip: the wheel rolling, omega = v / r)."""
    return np.array(reference(0.0, speed, 0.0, reference_radius(problem))).ravel()


def dlqr(problem: Problem, speed: float = 0.0, *, dt: float | None = None, n_sub: int = 4, Q=None, R=None,
         smoothing: float | None = None) -> dict:
    """DLQR of the shooting map linearised at the moving upright equilibrium (flat road, u = 0).

    ``speed`` [m/s] of the equilibrium, ``dt`` the interval [s] (default the problem's), ``n_sub`` RK4 steps,
    ``smoothing`` the predictor's contact smoothing (fraction of the static deflection, dimensionless).

    The design is ``lqr.dlqr_gain`` (the project's one DLQR: on the controllable subsystem when the vertical
    (y, ydot) part is decoupled and unweighted, as at upright) on the pair of the shooting map.

    Returns
    -------
    dict with ``K`` (2 x nx, u = -K (x - x_ref)), ``P`` (nx x nx cost-to-go), ``Ad``, ``Bd``, ``Q``, ``R`` and
    ``n_micro`` (``micro_steps``: the OCP's shooting map uses the same).
    """
    dt = problem.nmpc.dt if dt is None else dt
    Q = _weights(problem)[0] if Q is None else np.asarray(Q, float)
    R = np.diag(problem.nmpc.r) if R is None else np.asarray(R, float)
    n_micro = micro_steps(problem, dt, n_sub)
    _, Fj = stage_functions(problem, dt, n_sub, smoothing=smoothing, n_micro=n_micro)
    _, A, B = Fj(_equilibrium(problem, speed), np.zeros(2), np.zeros((2, n_sub)))
    A, B = np.array(A), np.array(B)
    K, P = dlqr_gain(A, B, Q, R)
    return {"K": K, "P": 0.5 * (P + P.T), "Ad": A, "Bd": B, "Q": Q, "R": R, "n_micro": n_micro}


def _penalty(problem: Problem, x):
    """The soft pitch bound: value, exact gradient and Gauss-Newton Hessian (CasADi differentiation)."""
    s = problem.nmpc
    rho = ca.fmax(ca.fabs(x[2]) - math.radians(s.theta_soft_deg), 0)
    J = ca.jacobian(rho, x)
    pen = float(s.slack_weight) * rho**2
    return pen, ca.gradient(pen, x), 2 * float(s.slack_weight) * (J.T @ J)


def stage_cost(problem: Problem) -> ca.Function:
    """The NMPC's stage cost ``stage_cost(x, u_prev, u, x_ref) -> l`` (module notes; weights of the problem)."""
    Q, R, Rr = _weights(problem)
    nx = Q.shape[0]
    x, up, u, xr = ca.SX.sym("x", nx), ca.SX.sym("up", NU), ca.SX.sym("u", NU), ca.SX.sym("xr", nx)
    ex, du = x - xr, u - up
    ell = ca.bilin(Q, ex, ex) + ca.bilin(R, u, u) + ca.bilin(Rr, du, du) + _penalty(problem, x)[0]
    return ca.Function("stage_cost", [x, up, u, xr], [ell], ["x", "u_prev", "u", "x_ref"], ["l"])


class OCP:
    """Symbolic pieces of the OCP for one problem and options (construction only, no state kept)."""

    def __init__(self, problem: Problem, opts: NMPCOptions, lq: dict):
        self.problem, self.opts = problem, opts
        self.N, self.dt, self.n_sub = opts.horizon, opts.dt, opts.n_sub
        self.nx = n_state(problem)
        self.n_micro = int(lq.get("n_micro", 1))
        self.Q, self.R, self.Rr = _weights(problem)
        self.P, self.K = lq["P"], lq["K"]
        self.lim = np.asarray(problem.limits.u_max, dtype=float)
        self.motor = problem.motor
        if self.motor is not None:  # the stall box
            self.lim[1] = min(self.lim[1], self.motor.stall_torque)
        self.nc = 0 if self.motor is None else 2
        self.F, self.Fj = stage_functions(problem, opts.dt, opts.n_sub, smoothing=opts.smoothing,
                                          n_micro=self.n_micro)
        self.t_nodes = opts.dt * np.arange(self.N + 1)
        self._stage_pieces()

    # -- stage functions ------------------------------------------------------------------------------------

    def _stage_pieces(self):
        Q, R, Rr, P = (ca.sparsify(ca.DM(M)) for M in (self.Q, self.R, self.Rr, self.P))  # structural zeros
        nx = self.nx
        x, up, u = ca.SX.sym("x", nx), ca.SX.sym("up", NU), ca.SX.sym("u", NU)
        rdm, xr = ca.SX.sym("rdm", 2, self.n_sub), ca.SX.sym("xr", nx)
        xn, A, B = self.Fj(x, u, rdm)
        _, pg, ph = _penalty(self.problem, x)
        ex, du = x - xr, u - up
        self.cost = stage_cost(self.problem)
        ell = self.cost(x, up, u, xr)
        # the QP's stage blocks in z = (dx, du_prev), du: A_z, B_z, Q_z, S_z, R_z and the gradients q_z, r_z
        Az = ca.diagcat(A, ca.SX(NU, NU))
        Bz = ca.vertcat(B, ca.SX.eye(NU))
        Qz = ca.diagcat(2 * Q + ph, 2 * Rr)
        Sz = ca.horzcat(ca.SX(NU, nx), -2 * Rr)
        Rz = 2 * (R + Rr)
        qz = ca.vertcat(2 * Q @ ex + pg, -2 * Rr @ du)
        rz = 2 * R @ u + 2 * Rr @ du
        self.lin = ca.Function("lin_stage", [x, up, u, rdm, xr], [xn, Az, Bz, Qz, Sz, Rz, qz, rz, ell])
        penN, pgN, phN = _penalty(self.problem, x)
        self.term = ca.Function("lin_term", [x, xr], [ca.diagcat(2 * P + phN, ca.SX(NU, NU)),
                                                      ca.vertcat(2 * P @ (x - xr) + pgN, ca.SX(NU, 1)),
                                                      ca.bilin(P, x - xr, x - xr) + penN])

    def envelope(self):
        """The motor's rows ``C x + D u <= d`` on (x (nx), u (2)) as DM (C (2, nx), D (2, 2), d (2)), or None
        without ``problem.motor`` (module notes: w_m = omega - thetadot; rolling xdot / r - thetadot)."""
        m = self.motor
        if m is None:
            return None
        km = m.stall_torque / m.no_load_speed  # back-EMF slope [N m s/rad]
        wm = np.zeros(self.nx)
        wm[5] = -1.0  # d w_m / dx
        if self.nx > NX:
            wm[6] = 1.0
        else:
            wm[3] = 1.0 / self.problem.vehicle.r
        C = ca.sparsify(ca.DM(np.vstack([km * wm, -km * wm])))
        D = ca.sparsify(ca.DM([[0.0, 1.0], [0.0, -1.0]]))
        return C, D, ca.DM([m.stall_torque, m.stall_torque])

    def envelope_rows(self, X, U):
        """C x_k + D u_k - d (2, N) at the stages k < N of (X, U) (<= 0 inside the envelope); None without motor."""
        env = self.envelope()
        if env is None:
            return None
        C, D, d = env
        return C @ X[:, :self.N] + D @ U - ca.repmat(d, 1, self.N)

    # -- MX graphs ------------------------------------------------------------------------------------------

    def symbols(self):
        """Symbols of the solve Function's inputs: x0, ref = [s_ref, v], preview, plan, u_prev."""
        N = self.N
        N, nx = self.N, self.nx
        return (ca.MX.sym("x0", nx), ca.MX.sym("ref", 2), ca.MX.sym("preview", 2, 2 * self.n_sub * N + 1),
                ca.MX.sym("plan", nx * (N + 1) + NU * N), ca.MX.sym("u_prev", NU))

    def unpack(self, plan):
        """States (nx, N + 1) and inputs (2, N) of a plan vector."""
        N, nx = self.N, self.nx
        return ca.reshape(plan[:nx * (N + 1)], nx, N + 1), ca.reshape(plan[nx * (N + 1):], NU, N)

    @staticmethod
    def pack(X, U):
        """The plan vector: vec(X) then vec(U)."""
        return ca.vertcat(ca.vec(X), ca.vec(U))

    def preview_parts(self, preview):
        """Midpoint roads (2, n_sub N) of the stages."""
        return preview[:, 1::2]

    def refs(self, ref):
        """Reference states (nx, N + 1) at the nodes: the closed loop's x_ref (``sample.reference``) from ref[0] m
        at ref[1] m/s."""
        r = reference_radius(self.problem)
        return ca.horzcat(*[reference(float(t), ref[1], ref[0], r) for t in np.ravel(self.t_nodes)])

    def objective_and_gaps(self, ref, preview, plan, u_prev):
        """NLP objective and shooting gaps (nx, N) of a plan (the IPOPT reference's functions)."""
        N = self.N
        X, U = self.unpack(plan)
        XR = self.refs(ref)
        UP = ca.horzcat(u_prev, U[:, :N - 1])
        ell = self.cost.map(N)(X[:, :N], UP, U, XR[:, :N])
        ellN = self.term(X[:, N], XR[:, N])[2]
        gaps = self.F.map(N)(X[:, :N], U, self.preview_parts(preview)) - X[:, 1:]
        return ca.sum2(ell) + ellN, gaps

    def qp_data(self, x0, ref, preview, plan, u_prev):
        """The Gauss-Newton QP at a plan as ``riccati_qp`` data (dict), with the plan's X, U and objective.

        Symbolic arguments of the solve: the state x0 (nx) [m, rad, m/s, rad/s], ref = [s_ref [m], v [m/s]],
        the preview, the plan and u_prev [N m].
        """
        N = self.N
        X, U = self.unpack(plan)
        XR = self.refs(ref)
        UP = ca.horzcat(u_prev, U[:, :N - 1])
        Xn, A, B, Qz, Sz, Rz, qz, rz, ell = self.lin.map(N)(X[:, :N], UP, U, self.preview_parts(preview), XR[:, :N])
        QN, qN, ellN = self.term(X[:, N], XR[:, N])
        lim = ca.repmat(ca.DM(self.lim), 1, N)
        data = {"x0": ca.vertcat(x0 - X[:, 0], ca.MX.zeros(NU)), "A": A, "B": B,
                "c": ca.vertcat(Xn - X[:, 1:], ca.MX.zeros(NU, N)), "Q": Qz, "S": Sz, "R": Rz, "q": qz, "r": rz,
                "QN": QN, "qN": qN, "lb": -lim - U, "ub": lim - U, "u_init": ca.MX.zeros(NU, N)}
        if self.motor is not None:  # the rows in the deltas: C_z = [C, 0] on z = (dx, du_prev)
            C, D, _ = self.envelope()
            Cz = ca.horzcat(C, ca.DM(2, NU))
            data.update({"C": ca.repmat(Cz, 1, N), "D": ca.repmat(D, 1, N), "d": -self.envelope_rows(X, U)})
        return data, X, U, ca.sum2(ell) + ellN

    def qp_patterns(self) -> tuple:
        """The stage blocks' sparsity for ``riccati_qp.QPDims`` (with the envelope's C and D)."""
        pats = tuple((k, self.lin.sparsity_out(i)) for k, i in (("A", 1), ("B", 2), ("Q", 3), ("S", 4), ("R", 5)))
        if self.motor is not None:
            C, D, _ = self.envelope()
            pats += (("C", ca.horzcat(C, ca.DM(2, NU)).sparsity()), ("D", D.sparsity()))
        return pats

    def dlqr_roll(self):
        """One closed-loop DLQR interval: (x, xr, road) -> (x_next, u), u through the loop's input rule (clipped)."""
        x, xr, rd = ca.SX.sym("x", self.nx), ca.SX.sym("xr", self.nx), ca.SX.sym("rd", 2, self.n_sub)
        u = input_rule(self.problem)(-ca.mtimes(ca.DM(self.K), x - xr), ca.DM.zeros(NU), ca.DM.zeros(NU), 0, x)[0]
        return ca.Function("dlqr_roll", [x, xr, rd], [self.F(x, u, rd), u])

    def initial_function(self):
        """``initial(x0, ref, preview) -> plan``: a DLQR rollout from x0 (the first sample's guess)."""
        x0, ref, preview, _, _ = self.symbols()
        XR = self.refs(ref)
        Xs, Us = self.dlqr_roll().mapaccum("dlqr_rollout", self.N)(x0, XR[:, :self.N], self.preview_parts(preview))
        return ca.Function("initial", [x0, ref, preview], [self.pack(ca.horzcat(x0, Xs), Us)],
                           ["x0", "ref", "preview"], ["plan"])

    def shift_function(self, samples: int = 1):
        """``shift(plan, ref, preview) -> plan``: drops ``samples`` intervals and appends DLQR steps."""
        N, ns = self.N, self.n_sub
        _, ref, preview, plan, _ = self.symbols()
        X, U = self.unpack(plan)
        mids = self.preview_parts(preview)
        XR = self.refs(ref)
        roll = self.dlqr_roll()
        Xs, Us = X[:, samples:], U[:, samples:]
        x = X[:, N]
        for j in range(samples):
            k = N - samples + j
            x, u = roll(x, XR[:, k], mids[:, k * ns:(k + 1) * ns])
            Xs, Us = ca.horzcat(Xs, x), ca.horzcat(Us, u)
        return ca.Function("shift", [plan, ref, preview], [self.pack(Xs, Us)], ["plan", "ref", "preview"],
                           ["plan_out"])
