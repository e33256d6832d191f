"""LQR about the upright operating point, designed with python-control (``control.lqr`` / ``control.dlqr``).

Conventions (SPEC section 1). The feedback is ``u = -K (x - x_ref(t))`` with the moving reference
``x_ref = [x0 + v t, 0, 0, v, 0, 0]`` (``simulate.linear_feedback``), so the closed loop is compiled into the
simulation; the plant saturates the inputs at the problem's torque limits.

Weights
-------
Q = diag(q), R = diag(r) from the problem's ``[lqr]`` table (order x, y, theta, xdot, ydot, thetadot and
tau, tau_w), unless given. Defaults shipped with segway_ocp::

    paper:        q = [1, 0, 100, 10, 0, 1],        r = [0.1, 0.1]
    transporter:  q = [1, 0, 1000, 100, 0, 10],     r = [0.001, 0.001]

The x-position weight makes the rolling (double-integrator) mode detectable: without it the zero eigenvalue of
x is unobserved by Q and the Riccati solution leaves it marginal (the vehicle would drift off its reference).
The ``paper`` vehicle's tiny wheel inertia (Iw / r^2 = 0.02 kg) gives its continuous design a closed-loop pole
near -1540 1/s; sampled at the simulation's 1 ms it is stable, at 2 ms and above it is not
(``LQRDesign.sampled_spectral_radius``). Use ``design_dlqr`` (``--design discrete``) for longer samples.

The uncontrollable vertical mode
--------------------------------
At upright y and y' are not controllable (``linear`` notes): the pair (A, B) has rank 4. Whenever the
uncontrollable states form a block decoupled from the rest (in A, B and Q) the Riccati equation is solved on the
controllable subsystem (x, theta, x', theta') and K is embedded with exactly zero y columns (S gets a zero y
block); this also covers c = 0, where the vertical mode sits on the imaginary axis and the full pair is not
stabilisable. Otherwise the full pair is used if it is stabilisable. ``LQRDesign.method`` says which.
``lqr_gain`` / ``dlqr_gain`` are this one implementation for any (A, B, Q, R), e.g. the NMPC's shooting map.

Margins
-------
Each input loop is broken in turn with the other loop closed: L_i(s) = K_i (sI - A + B_j K_j)^-1 B_i, and
``control.stability_margins`` gives its gain and phase margins (computed on the controllable subsystem, where
L_i is minimal). ``gain_interval`` is the range of loop-gain factors k (u_i = -k K_i x) for which the closed loop
stays stable, found by eigenvalues and bisection; it is the reference for the gain margin. python-control's
gain margin is kept only when it is one of the interval's edges (relative 1e-6): a phase crossover where |L| is
unbounded (w = 0 on the rolling integrator) gives 1/|L| at rounding level (7e-17 on the transporter's tau_w
loop), which is no margin, and is reported as ``gm = inf`` ("none"). The open loop L_tau is unstable (the
pendulum), so its gain margin is a reduction limit below 1. For diagonal R the continuous LQR guarantees
[1/2, inf) and at least 60 deg per loop.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..controllers import Controller, linear_feedback
from ..linear import Linearization, closed_loop_modes, controllability, linearize
from ..model import INPUT_NAMES, n_state
from ..problem import Problem

__all__ = ["LQRDesign", "LoopMargin", "design_lqr", "design_dlqr", "lqr_controller", "lqr_gain", "dlqr_gain",
           "riccati_residual", "GAIN_MARGIN_RTOL"]

GAIN_MARGIN_RTOL = 1e-6  # python-control's gain margin counts when within this of a gain-interval edge [-]


@dataclass(frozen=True)
class LoopMargin:
    """Margins of one input loop broken with the other closed.

    Attributes
    ----------
    input : str
        ``tau`` or ``tau_w``.
    gm : float
        Gain margin (a factor, dimensionless; < 1 is a gain-reduction limit): python-control's value when it is
        an edge of ``gain_interval``, inf when there is no finite margin (module notes).
    pm_deg : float
        Phase margin [deg] (inf if |L| never crosses 1).
    sm : float
        Stability margin: least distance of the Nyquist curve to -1, min |1 + L| on a frequency grid (the
        LQR return-difference inequality makes it >= 1 for continuous designs with diagonal R).
    w_pc, w_gc : float
        Phase and gain crossover frequencies [rad/s].
    gain_interval : (float, float)
        Loop-gain factors k between which the closed loop stays stable (k = 1 is the design).
    open_loop_unstable_poles : int
        Unstable poles of L_i (the plant with only the other loop closed).
    """

    input: str
    gm: float
    pm_deg: float
    sm: float
    w_pc: float
    w_gc: float
    gain_interval: tuple[float, float]
    open_loop_unstable_poles: int

    def describe(self) -> str:
        """One line: gain margin (or "none"), phase margin [deg], the stable gain interval (dimensionless)."""
        lo, hi = self.gain_interval
        gm = "none" if not math.isfinite(self.gm) else f"x{self.gm:.3g}"
        if not math.isfinite(lo):
            interval = "unstable at the design gain"
        else:
            interval = f"stable for gain x {lo:.3g} .. {hi:.3g}" + (" (every gain > 0)" if lo == 0 and
                                                                       hi == math.inf else "")
        return f"gm {gm}, pm {self.pm_deg:.3g} deg, {interval}"

    def as_dict(self) -> dict:
        """JSON-ready fields (non-finite values as None; gm also in dB)."""
        def f(v):
            return None if not math.isfinite(v) else float(v)

        return {"input": self.input, "gm": f(self.gm), "gm_db": f(20 * math.log10(self.gm)) if self.gm > 0 else None,
                "pm_deg": f(self.pm_deg), "sm": f(self.sm), "w_pc_rad_s": f(self.w_pc), "w_gc_rad_s": f(self.w_gc),
                "gain_interval": [f(self.gain_interval[0]), f(self.gain_interval[1])],
                "open_loop_unstable_poles": self.open_loop_unstable_poles}


@dataclass(frozen=True, eq=False)
class LQRDesign:
    """An LQR design about the upright operating point.

    Attributes
    ----------
    K : (2, 6)
        Feedback gain, u = -K (x - x_ref) [N m per SI state unit].
    S : (6, 6)
        Riccati solution (zero in the y block when designed on the controllable subsystem).
    Q : (6, 6), R : (2, 2)
        Weights used.
    closed_loop_eigenvalues : (6,) complex
        Eigenvalues of A - B K [1/s] (continuous) or of Ad - Bd K (discrete, in z).
    margins : tuple of LoopMargin
        Per input loop (module notes).
    modes : tuple of Mode
        Closed-loop modes with critical speeds (|lambda| as w; discrete designs use log(z) / dt).
    linearization : Linearization
    speed : float
        Operating point speed [m/s].
    dt : float or None
        Sample time of a discrete design [s]; None for continuous.
    method : str
        ``full pair`` or ``controllable subsystem`` (module notes).
    riccati_residual : float
        Relative residual of the (continuous or discrete) algebraic Riccati equation.
    """

    K: np.ndarray
    S: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    closed_loop_eigenvalues: np.ndarray
    margins: tuple
    modes: tuple
    linearization: Linearization
    speed: float
    dt: float | None
    method: str
    riccati_residual: float
    problem_name: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def discrete(self) -> bool:
        """True for a discrete design (dimensionless flag)."""
        return self.dt is not None

    @property
    def continuous_eigenvalues(self) -> np.ndarray:
        """Closed-loop eigenvalues in s [1/s] (log(z) / dt for a discrete design)."""
        if self.dt is None:
            return self.closed_loop_eigenvalues
        return np.log(self.closed_loop_eigenvalues.astype(complex)) / self.dt

    def sampled_spectral_radius(self, dt: float) -> float:
        """max |eig(Ad - Bd K)| (dimensionless) of the plant sampled with zero-order hold every ``dt`` [s].

        Below 1 the sampled-data loop (the simulation's) is stable; a continuous design with very fast poles
        needs a short enough sample.
        """
        Ad, Bd, _ = self.linearization.discrete(dt)
        return float(np.max(np.abs(np.linalg.eigvals(Ad - Bd @ self.K))))

    def controller(self) -> Controller:
        """The gain as a compiled ``controllers.Controller``: u = -K (x - x_ref), x_ref the loop's reference."""
        name = "LQR" if self.dt is None else f"DLQR (dt = {self.dt:g} s)"
        return linear_feedback(self.K, name=name)

    def as_dict(self) -> dict:
        """JSON-ready summary (K, eigenvalues as [re, im], margins, closed-loop modes)."""
        return {"design": "continuous" if self.dt is None else "discrete", "dt_s": self.dt, "method": self.method,
                "K": self.K.tolist(), "Q_diag": np.diag(self.Q).tolist(), "R_diag": np.diag(self.R).tolist(),
                "closed_loop_eigenvalues": [[float(z.real), float(z.imag)] for z in
                                            self.closed_loop_eigenvalues.astype(complex)],
                "riccati_residual": self.riccati_residual,
                "margins": [m.as_dict() for m in self.margins],
                "closed_loop_modes": [m.as_dict() for m in self.modes]}


# ----------------------------------------------------------------------------------------------------------------
# design

def _weights(problem: Problem, Q, R) -> tuple[np.ndarray, np.ndarray]:
    nx = n_state(problem)  # slip: the wheel's spin rate unweighted by default (its mode is fast and stable)
    Q = np.diag(np.r_[problem.lqr.q, np.zeros(nx - 6)]) if Q is None else np.asarray(Q, dtype=float)
    R = np.diag(problem.lqr.r) if R is None else np.asarray(R, dtype=float)
    if Q.ndim == 1:
        Q = np.diag(Q)
    if R.ndim == 1:
        R = np.diag(R)
    if Q.shape != (nx, nx) or not np.all(np.isfinite(Q)) or np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < -1e-12:
        raise ValueError(f"Q has shape {Q.shape} or is not positive semidefinite; expected a {nx}x{nx} PSD matrix "
                         "(or its diagonal)")
    if R.shape != (2, 2) or not np.all(np.isfinite(R)) or np.min(np.linalg.eigvalsh(0.5 * (R + R.T))) <= 0:
        raise ValueError(f"R has shape {R.shape} or is not positive definite; expected a 2x2 PD matrix "
                         "(or its diagonal)")
    return Q, R


def riccati_residual(A, B, Q, R, S, *, dt: float | None = None) -> float:
    """Relative residual (dimensionless) of the CARE (``dt`` None) or DARE (``dt`` [s] given) for S, Frobenius norm.

    CARE: A'S + SA - S B R^-1 B'S + Q = 0;  DARE: A'SA - S - A'SB (R + B'SB)^-1 B'SA + Q = 0.
    The residual is divided by the sum of the norms of the terms.
    """
    if dt is None:
        terms = [A.T @ S, S @ A, -S @ B @ np.linalg.solve(R, B.T @ S), Q]
    else:
        terms = [A.T @ S @ A, -S, -A.T @ S @ B @ np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A), Q]
    res = sum(terms)
    return float(np.linalg.norm(res) / max(sum(np.linalg.norm(t) for t in terms), 1e-300))


def _decoupled_block(A, B, Q, idx: np.ndarray) -> bool:
    """True when the states outside ``idx`` neither drive nor are driven by the rest (A, B, Q)."""
    unc = np.setdiff1d(np.arange(A.shape[0]), idx)
    if unc.size == 0:
        return True
    tol = 1e-12 * max(1.0, float(np.max(np.abs(A))))
    return bool(np.all(np.abs(A[np.ix_(idx, unc)]) <= tol) and np.all(np.abs(A[np.ix_(unc, idx)]) <= tol)
                and np.all(np.abs(B[unc]) <= 1e-12 * max(1.0, float(np.max(np.abs(B)))))
                and np.all(Q[np.ix_(idx, unc)] == 0))


def _solve(A, B, Q, R, discrete: bool):
    import control  # noqa: PLC0415 - python-control takes seconds to load: not while a job starts

    K, S, _ = control.dlqr(A, B, Q, R) if discrete else control.lqr(A, B, Q, R)
    return np.asarray(K, dtype=float), np.asarray(S, dtype=float)


def _gain(A, B, Q, R, discrete: bool):
    """The one LQR implementation: (K, S, method, controllable indices or None)."""
    A, B, Q, R = (np.asarray(M, dtype=float) for M in (A, B, Q, R))
    n = A.shape[0]
    rank, unc, stab = controllability(A, B, discrete=discrete)
    idx = np.setdiff1d(np.arange(n), unc)
    if 0 < len(unc) < n and _decoupled_block(A, B, Q, idx):
        Kc, Sc = _solve(A[np.ix_(idx, idx)], B[idx], Q[np.ix_(idx, idx)], R, discrete)
        K = np.zeros((B.shape[1], n))
        K[:, idx] = Kc
        S = np.zeros((n, n))
        S[np.ix_(idx, idx)] = Sc
        return K, 0.5 * (S + S.T), "controllable subsystem", idx
    if not stab:
        raise ValueError("the pair (A, B) is not stabilisable and has no decoupled controllable subsystem; "
                         "no LQR exists")
    K, S = _solve(A, B, Q, R, discrete)
    return K, 0.5 * (S + S.T), "full pair", None


def lqr_gain(A, B, Q, R, *, discrete: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """LQR gain and Riccati solution of any pair, on its controllable subsystem when that is decoupled.

    Parameters
    ----------
    A : (n, n) array
        State matrix (continuous [1/s], or discrete, dimensionless).
    B : (n, m) array
        Input matrix (state units per input unit, per second when continuous).
    Q : (n, n) array
        State weight (PSD; cost per squared state unit).
    R : (m, m) array
        Input weight (PD; cost per squared input unit).
    discrete : bool
        Solve the DARE (``control.dlqr``) instead of the CARE (``control.lqr``).

    Returns
    -------
    K : (m, n) array
        u = -K x; exactly zero columns for uncontrollable, decoupled states (e.g. y, y' at upright).
    S : (n, n) array
        Symmetric Riccati solution (the cost-to-go x' S x), zero on the uncontrollable block.
    """
    K, S, _, _ = _gain(A, B, Q, R, discrete)
    return K, S


def dlqr_gain(A, B, Q, R) -> tuple[np.ndarray, np.ndarray]:
    """Discrete LQR gain and DARE solution, u_k = -K x_k: ``lqr_gain(A, B, Q, R, discrete=True)``.

    Parameters
    ----------
    A, B : arrays
        The discrete pair x_{k+1} = A x_k + B u_k (dimensionless, state units per input unit).
    Q, R : arrays
        Stage weights x' Q x + u' R u (cost per squared state and input unit).

    Returns
    -------
    K : (m, n) array, S : (n, n) array
        The gain and the terminal cost-to-go matrix (e.g. an NMPC's terminal cost).
    """
    return lqr_gain(A, B, Q, R, discrete=True)


_GAIN_SEARCH = (1e-6, 1e6)  # loop-gain factors searched for the stable interval [-]
_MARGINAL = 1e-6  # Re s (or |z| - 1) below this fraction of the largest |s| (|z|) is marginal, not unstable


def _stable(Acl, dt) -> bool:
    ev = np.linalg.eigvals(Acl)
    return bool(np.all(ev.real < 0)) if dt is None else bool(np.all(np.abs(ev) < 1))


def _n_unstable(Aol, dt) -> int:
    ev = np.linalg.eigvals(Aol)
    if dt is None:
        return int(np.sum(ev.real > _MARGINAL * max(1.0, float(np.max(np.abs(ev))))))
    return int(np.sum(np.abs(ev) > 1 + _MARGINAL))


def _stability_margin(sys_i, dt, wc) -> float:
    """min |1 + L| over a log grid of frequencies (plus the crossovers), up to Nyquist for discrete loops."""
    hi = 1e5 if dt is None else math.pi / dt
    w = np.logspace(-4, math.log10(hi), 4000)
    w = np.sort(np.concatenate([w, [x for x in wc if np.isfinite(x) and 0 < x <= hi]]))
    s = 1j * w if dt is None else np.exp(1j * w * dt)
    return float(np.min(np.abs(1 + np.ravel(sys_i(s)))))


def _gain_interval(A, Bi, Ki, dt) -> tuple[float, float]:
    """Loop-gain factors around 1 for which A - k Bi Ki stays stable (doubling search, then bisection).

    The search stops at factors 1e-6 and 1e6: stable that far is reported as 0 and inf.
    """
    def ok(k):
        return _stable(A - k * np.outer(Bi, Ki), dt)

    if not ok(1.0):
        return (math.nan, math.nan)

    def edge(direction):
        k_in = 1.0
        while True:
            k = k_in * 2.0**direction
            if not (_GAIN_SEARCH[0] <= k <= _GAIN_SEARCH[1]):
                return math.inf if direction > 0 else 0.0
            if not ok(k):
                break
            k_in = k
        lo, hi = sorted((k_in, k))
        while hi / lo - 1 > 1e-9:
            mid = math.sqrt(lo * hi)
            if ok(mid) == (direction > 0):
                lo = mid
            else:
                hi = mid
        return lo if direction > 0 else hi

    return (edge(-1), edge(+1))


def _checked_gm(gm: float, interval: tuple[float, float]) -> float:
    """python-control's gain margin if it is an edge of the stable gain interval, else inf (no margin)."""
    for edge in interval:
        if math.isfinite(gm) and gm > 0 and math.isfinite(edge) and edge > 0 and \
                abs(gm - edge) <= GAIN_MARGIN_RTOL * edge:
            return gm
    return math.inf


def _margins(A, B, K, idx, dt) -> tuple[LoopMargin, ...]:
    import control  # noqa: PLC0415 - python-control takes seconds to load: not while a job starts

    if idx is not None:
        A, B, K = A[np.ix_(idx, idx)], B[idx], K[:, idx]
    out = []
    for i in range(B.shape[1]):
        j = 1 - i
        Aj = A - np.outer(B[:, j], K[j])
        n_unst = _n_unstable(Aj, dt)
        sys_i = control.ss(Aj, B[:, [i]], K[[i]], np.zeros((1, 1)), 0 if dt is None else dt)
        with warnings.catch_warnings():
            # discrete loops: python-control switches to its frequency-grid method and says so
            warnings.filterwarnings("ignore", message="stability_margins: Falling back")
            gm, pm, _, wpc, wgc, _ = control.stability_margins(sys_i)
        sm = _stability_margin(sys_i, dt, (wpc, wgc))
        interval = _gain_interval(Aj, B[:, i], K[i], dt)
        out.append(LoopMargin(input=INPUT_NAMES[i], gm=_checked_gm(float(gm), interval), pm_deg=float(pm),
                              sm=float(sm), w_pc=float(wpc), w_gc=float(wgc), gain_interval=interval,
                              open_loop_unstable_poles=n_unst))
    return tuple(out)


def _finish(problem, lin, Q, R, A, B, dt):
    K, S, method, idx = _gain(A, B, Q, R, dt is not None)
    Acl = A - B @ K
    ev, vec = np.linalg.eig(Acl)
    order = np.lexsort((ev.imag, ev.real))
    ev, vec = ev[order], vec[:, order]
    s_ev = ev if dt is None else np.log(ev.astype(complex)) / dt
    n0, n_min, n_max = lin.band
    modes = closed_loop_modes(s_ev, n0=n0, n_min=n_min, n_max=n_max, vectors=vec, M=lin.M)
    return LQRDesign(K=K, S=S, Q=Q, R=R, closed_loop_eigenvalues=ev, margins=_margins(A, B, K, idx, dt),
                     modes=modes, linearization=lin, speed=lin.speed, dt=dt, method=method,
                     riccati_residual=riccati_residual(A, B, Q, R, S, dt=dt), problem_name=problem.name)


def design_lqr(problem: Problem, speed: float = 0.0, *, Q=None, R=None, contact: str = "switching") -> LQRDesign:
    """Continuous-time LQR (``control.lqr``) about upright at ``speed`` [m/s].

    Parameters
    ----------
    problem : Problem
    speed : float
        Operating-point speed [m/s] (A and B do not depend on it; the reference x_ref does).
    Q, R : arrays, optional
        6x6 and 2x2 weights (or their diagonals); default the problem's ``[lqr]`` diagonals.

    Returns
    -------
    LQRDesign
    """
    Q, R = _weights(problem, Q, R)
    lin = linearize(problem, speed, contact=contact)
    return _finish(problem, lin, Q, R, lin.A, lin.B, None)


def design_dlqr(problem: Problem, dt: float, speed: float = 0.0, *, Q=None, R=None,
                contact: str = "switching") -> LQRDesign:
    """Discrete-time LQR (``control.dlqr``) on the exact zero-order-hold pair over ``dt`` [s].

    Same fields as ``design_lqr``; ``closed_loop_eigenvalues`` are in z, ``modes`` use log(z) / dt.
    """
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt = {dt!r} is not allowed; expected a finite number > 0 [s]")
    Q, R = _weights(problem, Q, R)
    lin = linearize(problem, speed, contact=contact)
    Ad, Bd, _ = lin.discrete(dt)
    return _finish(problem, lin, Q, R, Ad, Bd, float(dt))


def lqr_controller(problem: Problem, speed: float = 0.0, *, dt: float | None = None, Q=None, R=None) -> Controller:
    """The LQR designed at ``speed`` [m/s] as a ``controllers.Controller``: u = -K (x - x_ref), x_ref the loop's.

    ``dt`` None: continuous design (sampled by the simulation; fine for short samples, see
    ``LQRDesign.sampled_spectral_radius``); a number: discrete design at that sample time [s].
    """
    d = design_lqr(problem, speed, Q=Q, R=R) if dt is None else design_dlqr(problem, dt, speed, Q=Q, R=R)
    return d.controller()

