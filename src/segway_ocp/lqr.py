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
At upright y and y' are not controllable (``linear`` notes): the pair (A, B) has rank 4. It is stabilisable
(the tyre mode is damped when c > 0), and ``control.lqr`` accepts the full 6-state pair; the y columns of K come
out zero to rounding (and are then set to exactly zero) because the y block is decoupled and Q is diagonal.
When the pair is not stabilisable (c = 0 puts the uncontrollable vertical mode on the imaginary axis) or the
full-pair solver fails, the design uses the controllable subsystem (x, theta, x', theta') and embeds K with zero
y columns (S gets a zero y block); ``LQRDesign.method`` says which was used. K is the same either way.

Margins
-------
Each input loop is broken in turn with the other loop closed: L_i(s) = K_i (sI - A + B_j K_j)^-1 B_i, and
``control.stability_margins`` gives its gain and phase margins (computed on the controllable subsystem, where
L_i is minimal). The open loop L_i is unstable (the pendulum), so a gain margin below 1 (a reduction limit) is
expected; ``gain_interval`` is the range of loop-gain factors k (u_i = -k K_i x) for which the closed loop
stays stable, found by eigenvalues and bisection. For diagonal R the continuous LQR guarantees
[1/2, inf) and at least 60 deg per loop.
"""

from __future__ import annotations

import math
import sys
import warnings
from dataclasses import dataclass, field

import control
import numpy as np

from .linear import Linearization, closed_loop_modes, linearize
from .model import INPUT_NAMES
from .problem import Problem
from .simulate import Controller, linear_feedback

__all__ = ["LQRDesign", "LoopMargin", "design_lqr", "design_dlqr", "lqr_controller", "riccati_residual",
           "main"]


@dataclass(frozen=True)
class LoopMargin:
    """Margins of one input loop broken with the other closed.

    Attributes
    ----------
    input : str
        ``tau`` or ``tau_w``.
    gm : float
        Gain margin from ``control.stability_margins`` (a factor; < 1 is a gain-reduction limit; inf if the
        phase never crosses -180 deg).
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

    def as_dict(self) -> dict:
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
        return self.dt is not None

    @property
    def continuous_eigenvalues(self) -> np.ndarray:
        """Closed-loop eigenvalues in s [1/s] (log(z) / dt for a discrete design)."""
        if self.dt is None:
            return self.closed_loop_eigenvalues
        return np.log(self.closed_loop_eigenvalues.astype(complex)) / self.dt

    def sampled_spectral_radius(self, dt: float) -> float:
        """max |eig(Ad - Bd K)| of the plant sampled with zero-order hold every ``dt`` s and this gain.

        Below 1 the sampled-data loop (the simulation's) is stable; a continuous design with very fast poles
        needs a short enough sample.
        """
        Ad, Bd, _ = self.linearization.discrete(dt)
        return float(np.max(np.abs(np.linalg.eigvals(Ad - Bd @ self.K))))

    def controller(self, *, x0: float = 0.0) -> Controller:
        """The gain as a compiled ``simulate.Controller``: u = -K (x - x_ref(t))."""
        name = "LQR" if self.dt is None else f"DLQR (dt = {self.dt:g} s)"
        return linear_feedback(self.K, self.speed, x0=x0, name=name)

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
    Q = np.diag(problem.lqr.q) if Q is None else np.asarray(Q, dtype=float)
    R = np.diag(problem.lqr.r) if R is None else np.asarray(R, dtype=float)
    if Q.ndim == 1:
        Q = np.diag(Q)
    if R.ndim == 1:
        R = np.diag(R)
    if Q.shape != (6, 6) or not np.all(np.isfinite(Q)) or np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < -1e-12:
        raise ValueError(f"Q has shape {Q.shape} or is not positive semidefinite; expected a 6x6 PSD matrix "
                         "(or its diagonal)")
    if R.shape != (2, 2) or not np.all(np.isfinite(R)) or np.min(np.linalg.eigvalsh(0.5 * (R + R.T))) <= 0:
        raise ValueError(f"R has shape {R.shape} or is not positive definite; expected a 2x2 PD matrix "
                         "(or its diagonal)")
    return Q, R


def riccati_residual(A, B, Q, R, S, *, dt: float | None = None) -> float:
    """Relative residual of the CARE (dt None) or DARE for S, in the Frobenius norm.

    CARE: A'S + SA - S B R^-1 B'S + Q = 0;  DARE: A'SA - S - A'SB (R + B'SB)^-1 B'SA + Q = 0.
    The residual is divided by the sum of the norms of the terms.
    """
    if dt is None:
        terms = [A.T @ S, S @ A, -S @ B @ np.linalg.solve(R, B.T @ S), Q]
    else:
        terms = [A.T @ S @ A, -S, -A.T @ S @ B @ np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A), Q]
    res = sum(terms)
    return float(np.linalg.norm(res) / max(sum(np.linalg.norm(t) for t in terms), 1e-300))


def _subsystem(lin: Linearization) -> np.ndarray | None:
    """Indices of the controllable states when the uncontrollable ones form a decoupled block, else None."""
    idx = np.array(lin.controllable_indices)
    unc = np.array([i for i in range(6) if i not in idx])
    if unc.size == 0:
        return idx
    if np.any(lin.A[np.ix_(idx, unc)] != 0) or np.any(lin.A[np.ix_(unc, idx)] != 0) or np.any(lin.B[unc] != 0):
        return None
    return idx


def _solve(A, B, Q, R, dt):
    if dt is None:
        K, S, _ = control.lqr(A, B, Q, R)
    else:
        K, S, _ = control.dlqr(A, B, Q, R)
    return np.asarray(K, dtype=float), np.asarray(S, dtype=float)


def _design(A, B, Q, R, lin: Linearization, dt):
    idx = _subsystem(lin)
    reducible = idx is not None and idx.size < 6
    if lin.stabilizable:
        try:
            K, S = _solve(A, B, Q, R, dt)
        except (ValueError, np.linalg.LinAlgError, control.ControlArgument, control.ControlSlycot) as exc:
            if not reducible:
                raise ValueError(f"LQR design failed on the full pair and no decoupled controllable subsystem "
                                 f"exists: {exc}") from None
        else:
            if reducible:
                # the decoupled uncontrollable block gets gains at rounding level: make them exactly zero
                unc = np.setdiff1d(np.arange(6), idx)
                if np.max(np.abs(K[:, unc])) <= 1e-9 * max(1.0, float(np.max(np.abs(K)))):
                    K[:, unc] = 0.0
            return K, S, "full pair", idx
    elif not reducible:
        raise ValueError("the pair (A, B) is not stabilisable and has no decoupled controllable subsystem; "
                         "no LQR exists")
    Kc, Sc = _solve(A[np.ix_(idx, idx)], B[idx], Q[np.ix_(idx, idx)], R, dt)
    K = np.zeros((B.shape[1], 6))
    K[:, idx] = Kc
    S = np.zeros((6, 6))
    S[np.ix_(idx, idx)] = Sc
    return K, S, "controllable subsystem", idx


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


def _margins(A, B, K, idx, dt) -> tuple[LoopMargin, ...]:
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
        out.append(LoopMargin(input=INPUT_NAMES[i], gm=float(gm), pm_deg=float(pm), sm=float(sm), w_pc=float(wpc),
                              w_gc=float(wgc), gain_interval=_gain_interval(Aj, B[:, i], K[i], dt),
                              open_loop_unstable_poles=n_unst))
    return tuple(out)


def _finish(problem, lin, Q, R, A, B, dt):
    K, S, method, idx = _design(A, B, Q, R, lin, dt)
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
    """The LQR as a compiled ``simulate.Controller``: u = -K (x - x_ref(t)), x_ref moving at ``speed`` m/s.

    ``dt`` None: continuous design (sampled by the simulation; fine for short samples, see
    ``LQRDesign.sampled_spectral_radius``); a number: discrete design at that sample time [s].
    """
    d = design_lqr(problem, speed, Q=Q, R=R) if dt is None else design_dlqr(problem, dt, speed, Q=Q, R=R)
    return d.controller()


# ----------------------------------------------------------------------------------------------------------------
# command line

def _design_rows(d: LQRDesign, h: float) -> list[tuple[str, str]]:
    def c(z):
        z = complex(z)
        return f"{z.real:.4g}" if abs(z.imag) < 1e-12 else f"{z.real:.4g}{z.imag:+.4g}j"

    rows = [("design", f"{'continuous' if d.dt is None else f'discrete, dt = {d.dt:g} s'} ({d.method})")]
    for i, name in enumerate(INPUT_NAMES):
        rows.append((f"K[{name}]", "  ".join(f"{k:.4g}" for k in d.K[i])))
    rows.append(("closed-loop eigenvalues", ", ".join(c(z) for z in d.closed_loop_eigenvalues)))
    for m in d.margins:
        lo, hi = m.gain_interval
        rows.append((f"margins, {m.input} loop", f"gm {m.gm:.3g}, pm {m.pm_deg:.3g} deg, stable for gain x "
                     f"{lo:.3g} .. {hi:.3g}"))
    rows.append(("Riccati residual (rel.)", f"{d.riccati_residual:.2e}"))
    rows.append((f"sampled loop, dt = {h:g} s", f"spectral radius {d.sampled_spectral_radius(h):.6f}"))
    return rows


def main(argv=None) -> int:
    """``python -m segway_ocp.lqr``: design the LQR and simulate it on the switching-contact plant."""
    from .cli import common as cli
    from .simulate import simulate

    parser = cli.ArgParser(prog="python -m segway_ocp.lqr",
                           description="LQR about upright (python-control), simulated on the switching-contact "
                                       "plant over an ISO 8608 road from an initial tilt.")
    cli.add_common(parser, duration=20.0)
    cli.add_dt(parser)
    parser.add_argument("--design", default="continuous", choices=("continuous", "discrete"),
                        help="continuous LQR (control.lqr) or discrete LQR at --dt (control.dlqr) "
                             "(default continuous)")
    args = cli.parse(parser, argv)
    if args is None:
        return 2
    try:
        problem, road_cls = cli.resolve_problem_and_road(args)
        cli.check_dt(args)
    except cli.UsageError as exc:
        return cli.fail(parser, exc)
    v = args.speed / 3.6
    d = design_lqr(problem, v) if args.design == "continuous" else design_dlqr(problem, args.dt, v)
    rho = d.sampled_spectral_radius(args.dt)
    if rho >= 1:
        print(f"{parser.prog}: warning: the continuous design sampled every {args.dt:g} s is unstable (spectral "
              f"radius {rho:.3g}); use --design discrete or a shorter --dt", file=sys.stderr)
    road = cli.make_road(problem, road_cls, args)
    x0 = cli.initial_state(args, road)  # at the static compression on the road under the wheel
    with cli.Progress(args.duration, enabled=not args.json) as bar:
        res = simulate(problem, road, duration=args.duration, speed=v, dt=args.dt, controller=d.controller(),
                       x0=x0, progress=bar.update,
                       config={"road": road_cls, "seed": args.seed, "problem": problem.name, "controller": "lqr",
                               "speed_kmh": args.speed, "theta0_deg": args.theta0, "lqr_design": args.design})
    if not args.json:
        cli.print_table(_design_rows(d, args.dt), title=f"LQR design: {problem.name}, {args.speed:g} km/h")
    out = cli.out_dir(args, "lqr")
    stem = out / f"{problem.name}_{road_cls}_{args.speed:g}kmh_seed{args.seed}_{args.design}"
    summary = d.as_dict()
    overrides = {"controller": "lqr", "theta0_deg": args.theta0, "lqr": {k: summary[k] for k in (
        "design", "dt_s", "method", "K", "closed_loop_eigenvalues", "margins", "riccati_residual")},
        "sampled_spectral_radius": rho}
    cli.finish(res, stem, args, title=f"lqr: {problem.name}, class {road_cls}, {args.speed:g} km/h, "
                                      f"theta0 {args.theta0:g} deg", record_overrides=overrides)
    return 0


if __name__ == "__main__":
    from segway_ocp.lqr import main as _main

    sys.exit(_main())
