"""What every anchor shares: the OCP's data taken from a built segway_ocp NMPC, the closed-loop cost, one loop.

The OCP (segway_ocp.nmpc's module notes): multiple shooting over N intervals of dt, the stage map = n_sub RK4
steps on ``model.ode(problem, "smooth")`` with the road held at each step's midpoint, stage cost
``l_k = (x_k - r_k)' Q (x_k - r_k) + u_k' R u_k + (u_k - u_{k-1})' R_rate (u_k - u_{k-1}) + pen(x_k)``,
terminal ``(x_N - r_N)' P (x_N - r_N) + pen(x_N)`` (P: the DLQR's), ``pen(x) = w_s relu(|theta| - theta_soft)^2``
and the torque box. Every anchor reads the numbers from the built NMPC object (``ocp_data``), so the weights,
the terminal cost and the preview sample points are ours by construction, not re-typed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import casadi as ca
import numpy as np

from segway_ocp._casadi import rk4
from segway_ocp.model import ode
from segway_ocp.simulate import plant_step

PLANT_DT = 1e-3  # the plant's RK4 step [s], as nmpc.run_nmpc

#: what every NLP reference is asked for, the same for IPOPT on our OCP, do-mpc's IPOPT and rockit's fatrop
NLP_TOL = 1e-8  # the solver's own NLP tolerance (IPOPT's tol, fatrop's tol); ours converged: its KKT test 1e-8 (1 + |f|)
NLP_MAX_ITER = 300  # the iteration cap (IPOPT on our OCP's default)
#: CasADi's own JIT of an nlpsol's Functions (the oracle not expanded: an MX graph with map, compact C), the
#: gcc flags of our compiled library (``_casadi.LIBRARY_CFLAGS`` less -shared -fPIC, which the jit adds)
NLPSOL_JIT = {"expand": False, "jit": True, "compiler": "shell",
              "jit_options": {"flags": ["-O2", "-march=native"], "verbose": False}}


def nlpsol_jit(jit: bool) -> dict:
    """The nlpsol options that switch CasADi's JIT on (``NLPSOL_JIT``), or expand to SX on the VM."""
    return dict(NLPSOL_JIT) if jit else {"expand": True}


def warm_plan(d: "OCPData", prev_plan, xk, s_ref: float, speed: float, pv) -> np.ndarray:
    """The one warm start of every solver: the previous plan shifted by one sample with one DLQR step appended
    (ours, ``NMPC.shift``, exactly what our controller hands its solve); at the first sample (``prev_plan`` None)
    the DLQR rollout from x(t) (``NMPC.initial``). Primal only: no solver is handed multipliers. ``s_ref`` [m],
    ``speed`` [m/s]."""
    ref = np.array([s_ref, speed])
    if prev_plan is None:
        return np.asarray(d.nm.initial(xk, ref, pv), float).ravel()
    return np.asarray(d.nm.shift(np.asarray(prev_plan, float), ref, pv), float).ravel()


@dataclass(frozen=True)
class OCPData:
    """The OCP's numbers (from a built NMPC) and its stage map as a CasADi Function."""

    problem: object
    N: int
    dt: float
    n_sub: int
    Q: np.ndarray
    R: np.ndarray
    Rr: np.ndarray
    P: np.ndarray
    K: np.ndarray
    lim: np.ndarray
    ws: float
    th_soft: float
    F: ca.Function  # F(x[6], u[2], road[nr x n_sub]) -> xn[6]
    n_road: int
    nm: object  # the built segway_ocp NMPC (its preview() gives the sample points)

    def preview(self, road, x_pos: float, speed: float) -> np.ndarray:
        """Our preview (nr, 2 n_sub N + 1) along s = x_pos + v t (the NMPC's own sampling)."""
        return np.asarray(self.nm.preview(road, x_pos, speed), float)

    def stage_roads(self, pv: np.ndarray) -> np.ndarray:
        """Midpoint roads of every RK4 step, (nr, n_sub N): the odd columns of the half-step preview."""
        return pv[:, 1::2]

    def refs(self, s_ref: float, speed: float) -> np.ndarray:
        """Reference states at the N + 1 nodes, (6, N + 1)."""
        t = self.dt * np.arange(self.N + 1)
        z = np.zeros_like(t)
        return np.vstack([s_ref + speed * t, z, z, speed + z, z, z])

    def penalty(self, theta):
        """Soft-theta penalty w_s relu(|theta| - theta_soft)^2 (numpy or CasADi)."""
        if isinstance(theta, (ca.SX, ca.MX)):
            return self.ws * ca.fmax(ca.fabs(theta) - self.th_soft, 0) ** 2
        return self.ws * np.maximum(np.abs(theta) - self.th_soft, 0.0) ** 2


def ocp_data(nm) -> OCPData:
    """The OCP of a built segway_ocp NMPC (``nmpc.build_nmpc``)."""
    p = nm.problem
    s = p.nmpc
    f = ode(p, "smooth")
    nr = f.size1_in(2)
    step = rk4(f, nm.dt / nm.n_sub, 1)
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 2)
    rd = ca.SX.sym("road", nr, nm.n_sub)
    xn = x
    for i in range(nm.n_sub):
        xn = step(xn, u, rd[:, i])
    F = ca.Function("anchor_shoot", [x, u, rd], [xn], ["x", "u", "road"], ["xn"])
    return OCPData(problem=p, N=nm.horizon, dt=nm.dt, n_sub=nm.n_sub, Q=np.diag(s.q), R=np.diag(s.r),
                   Rr=np.diag(s.r_rate), P=np.asarray(nm.P, float), K=np.asarray(nm.K, float),
                   lim=np.asarray(nm.limits, float), ws=float(s.slack_weight),
                   th_soft=math.radians(s.theta_soft_deg), F=F, n_road=nr, nm=nm)


def ocp_objective(d: OCPData, X, U, s_ref: float, speed: float, u_prev) -> float:
    """The OCP objective of a plan (states (6, N + 1), inputs (2, N)); the one evaluator for every solver."""
    X, U = np.asarray(X, float), np.asarray(U, float)
    E = X - d.refs(s_ref, speed)
    dU = np.diff(np.hstack([np.asarray(u_prev, float).reshape(2, 1), U]), axis=1)
    J = (np.einsum("in,ij,jn->", E[:, :-1], d.Q, E[:, :-1]) + np.einsum("in,ij,jn->", U, d.R, U)
         + np.einsum("in,ij,jn->", dU, d.Rr, dU) + float(np.sum(d.penalty(X[2, :-1]))))
    return float(J + E[:, -1] @ d.P @ E[:, -1] + float(d.penalty(X[2, -1])))


def closed_loop_cost(d: OCPData, X, U, speed: float) -> float:
    """SPEC section 6: dt * sum over the applied samples of l_k on the realised trajectory (u_{-1} = 0).

    The same l_k (the OCP's stage cost) for every controller; X (6, m + 1) at the samples, U (2, m).
    """
    X, U = np.asarray(X, float), np.asarray(U, float)
    m = U.shape[1]
    t = d.dt * np.arange(m)
    z = np.zeros(m)
    E = X[:, :m] - np.vstack([speed * t, z, z, speed + z, z, z])
    dU = np.diff(np.hstack([np.zeros((2, 1)), U]), axis=1)
    l = (np.einsum("in,ij,jn->n", E, d.Q, E) + np.einsum("in,ij,jn->n", U, d.R, U)
         + np.einsum("in,ij,jn->n", dU, d.Rr, dU) + d.penalty(X[2, :m]))
    return float(d.dt * np.sum(l))


@dataclass
class LoopResult:
    """One closed loop of an anchor (or of ours, converted): trajectory, per-step times, counts."""

    name: str
    X: np.ndarray  # (6, m + 1) at the samples
    U: np.ndarray  # (2, m) applied
    step_ms: np.ndarray  # what the loop waited for, per sample
    solve_ms: np.ndarray  # the solver call alone (nan where not separable)
    fell: bool
    failures: int = 0  # solver reported failure (its own status)
    fallbacks: int = 0  # samples whose input did not come from the solver's solution
    overruns: int = 0
    failed: str = ""  # the reference could not be set up or crashed: its message
    extra: dict | None = None


def run_loop(name: str, d: OCPData, road, speed: float, x0, duration: float,
             step: Callable[[int, np.ndarray, np.ndarray], tuple]) -> LoopResult:
    """Closed loop on the switching-contact plant (1 ms RK4, input held over dt), as ``nmpc.run_nmpc``.

    ``step(k, x, u_prev) -> (u, solve_ms, ok)`` is timed whole (what the loop waits for). Its u is applied as
    returned if finite (clipped to the box, which the solvers keep to within their tolerance); a non-finite u
    is a failure and the loop stops there as failed - no fallback controller stands in for a reference.
    """
    p = d.problem
    h = d.dt
    n = int(round(duration / h))
    plant = plant_step(p, road, PLANT_DT, int(round(h / PLANT_DT)))
    X = np.zeros((6, n + 1))
    U = np.zeros((2, n))
    X[:, 0] = x0
    step_ms, solve_ms = np.full(n, np.nan), np.full(n, np.nan)
    fails = over = 0
    fell = False
    failed = ""
    u_prev = np.zeros(2)
    m = 0
    for k in range(n):
        t0 = time.perf_counter()
        try:
            u, s_ms, ok = step(k, X[:, k].copy(), u_prev)
        except Exception as exc:  # noqa: BLE001 - a reference that raises is reported, not hidden
            failed = f"raised at sample {k}: {type(exc).__name__}: {str(exc).splitlines()[0][:120]}"
            break
        step_ms[k] = 1e3 * (time.perf_counter() - t0)
        solve_ms[k] = s_ms
        u = np.asarray(u, float).ravel()
        fails += int(not ok)
        over += int(k > 0 and step_ms[k] > 1e3 * h)
        if not np.all(np.isfinite(u)):
            failed = f"non-finite input at sample {k}"
            break
        u = np.clip(u, -d.lim, d.lim)
        U[:, k] = u
        xn = np.asarray(plant(X[:, k], u)).ravel()
        X[:, k + 1] = xn
        m = k + 1
        u_prev = u
        if not np.all(np.isfinite(xn)) or abs(xn[2]) > p.limits.fall_angle:
            fell = True
            break
    return LoopResult(name=name, X=X[:, :m + 1], U=U[:, :m], step_ms=step_ms[:m], solve_ms=solve_ms[:m],
                      fell=fell, failures=fails, overruns=over, failed=failed)
