"""Lyapunov exponents of autonomous vector fields (Benettin's tangent-space method).

The state and an orthonormal frame of tangent vectors are integrated together with the project's one RK4
(``_casadi.rk4``, applied to the tangent system [f(x); J(x) Q]); the frame is
re-orthonormalised by Gram-Schmidt (a QR decomposition) every few steps and the logarithms of the diagonal of R
are accumulated. The Jacobian is exact (``casadi.jacobian``) and the whole step (RK4 of state and frame,
Gram-Schmidt, log accumulation) is one CasADi Function iterated with ``fold``; Python only loops over the few
hundred chunks at which the running estimates are recorded. With ``jit=True`` the RK4 step of state and frame
is compiled with gcc (``_casadi.compiled_function``; several times faster to run than CasADi's virtual
machine), which pays off for fields with many operations per step such as a closed-loop vehicle model.

Exponents are in 1/(time unit of the vector field): 1/s for a physical model.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .._casadi import BoundedCache, compiled_function
from .._casadi import rk4 as _rk4
from .lorenz84 import _check_count, _check_params, _check_positive, _symbolic, check_vector_field, rk4_step

__all__ = ["LyapunovSpectrum", "lyapunov_exponents"]

# Above this many RK4 steps per renormalisation the steps are folded instead of unrolled in the SX graph.
_MAX_UNROLL = 10


@dataclass(frozen=True)
class LyapunovSpectrum:
    """Result of :func:`lyapunov_exponents`.

    Attributes
    ----------
    exponents : numpy.ndarray, shape (n,)
        Lyapunov exponents in descending order [1/time unit].
    t_history : numpy.ndarray, shape (k,)
        Averaging time (after the transient and the alignment) at which each running estimate was recorded
        [time unit].
    history : numpy.ndarray, shape (k, n)
        Running estimates, each row in descending order; the last row equals ``exponents``.
    x_final : numpy.ndarray, shape (n,)
        State at the end of the integration.
    dt : float
        RK4 step [time unit].
    t_transient : float
        Discarded transient [time unit].
    t_average : float
        Averaging time actually used (a whole number of renormalisation intervals) [time unit].
    renorm_every : int
        RK4 steps between re-orthonormalisations.
    t_align : float
        Frame-alignment time after the transient, whose logarithms were discarded [time unit] (default 0).
    """

    exponents: np.ndarray
    t_history: np.ndarray
    history: np.ndarray
    x_final: np.ndarray
    dt: float
    t_transient: float
    t_average: float
    renorm_every: int
    t_align: float = 0.0

    @property
    def sum(self) -> float:
        """Sum of the exponents, the mean phase-space contraction rate [1/time unit]."""
        return float(np.sum(self.exponents))

    @property
    def kaplan_yorke_dimension(self) -> float:
        """Kaplan-Yorke (Lyapunov) dimension j + (λ1 + ... + λj)/|λ(j+1)|, j the largest with a sum >= 0."""
        csum = np.cumsum(self.exponents)
        nonneg = np.nonzero(csum >= 0.0)[0]
        if nonneg.size == 0:
            return 0.0
        j = int(nonneg[-1]) + 1
        if j == self.exponents.size:
            return float(j)
        return j + float(csum[j - 1]) / abs(float(self.exponents[j]))


def _gram_schmidt(Q, n: int):
    """Modified Gram-Schmidt of the columns of Q (symbolic); returns (orthonormal Q, log|R_ii| column)."""
    cols = [Q[:, j] for j in range(n)]
    logs = []
    for j in range(n):
        v = cols[j]
        for i in range(j):
            v = v - ca.dot(cols[i], v) * cols[i]
        norm = ca.norm_2(v)
        cols[j] = v / norm
        logs.append(ca.log(norm))
    return ca.horzcat(*cols), ca.vertcat(*logs)


def _tangent_step(f: ca.Function, n: int, dt: float, jit: bool) -> ca.Function:
    """One RK4 step of state and frame: (w = [x; vec(Q)], p) -> w, with ``p`` f's parameters (or empty).

    The tangent system w' = [f(x); J(x) Q] is one field stepped by the project's one RK4 (``_casadi.rk4``).
    Compiled (``jit``), the interval is an MX fold of the one step (unrolling would make gcc's job large).
    """
    g, Sym = _symbolic(f)
    w = Sym.sym("w", n + n * n)
    u = Sym.sym("u", 0, 1)
    p = Sym.sym("p", f.sparsity_in(1) if f.n_in() == 2 else ca.Sparsity.dense(0, 1))
    x, Q = w[:n], ca.reshape(w[n:], n, n)
    xdot = g(x, p) if f.n_in() == 2 else g(x)
    tangent = ca.Function("tangent", [w, u, p], [ca.vertcat(xdot, ca.vec(ca.jacobian(xdot, x) @ Q))])
    rk4 = _rk4(tangent, dt, 1, name="tangent_rk4_xup")
    ws = Sym.sym("w", n + n * n)
    ps = Sym.sym("p", p.sparsity())
    ins, outs = [ws, ps], [rk4(ws, Sym(0, 1), ps)]
    if jit:
        fn, compiled = compiled_function("tangent_rk4_jit", ins, outs, ["w", "p"], ["wf"])
        if compiled:
            return fn
    return ca.Function("tangent_rk4", ins, outs, ["w", "p"], ["wf"])


#: compiled tangent steps, reused for the same field and step (a compiled step costs a gcc run)
_STEPS = BoundedCache(8)


def _cached_step(f: ca.Function, n: int, dt: float, jit: bool) -> ca.Function:
    """:func:`_tangent_step`, from the bounded cache."""
    return _STEPS.get((f.serialize(), float(dt), bool(jit)), lambda: _tangent_step(f, n, dt, jit))


def _stage(step: ca.Function, n: int, renorm_every: int, basis: np.ndarray | None,
           compiled: bool = False) -> ca.Function:
    """One renormalisation interval: (z = [x; vec(Q); s], p) -> z after renorm_every steps and a QR.

    With a ``basis`` V the frame Q is orthonormalised in the coordinates V^-1 x (Gram-Schmidt of V^-1 Q).
    """
    m = n + n * n
    # small intervals of an uncompiled SX step are unrolled into one SX graph; otherwise the interval is an MX
    # fold of the step (a compiled step inside an SX graph would be a slow call node)
    unroll = step.is_a("SXFunction") and not compiled and renorm_every <= _MAX_UNROLL
    Sym = ca.SX if unroll else ca.MX
    z = Sym.sym("z", m + n)
    ps = Sym.sym("p", step.sparsity_in(1))
    w = z[:m]
    if not unroll:
        w = step.fold(renorm_every)(w, ps) if renorm_every > 1 else step(w, ps)
    else:
        for _ in range(renorm_every):
            w = step(w, ps)
    # the QR as one SX Function: inlined in an SX stage, one fast call node in an MX stage
    Qs = ca.SX.sym("Q", n, n)
    if basis is None:
        Qn_s, logs_s = _gram_schmidt(Qs, n)
    else:
        Wn, logs_s = _gram_schmidt(ca.DM(np.linalg.inv(basis)) @ Qs, n)
        Qn_s = ca.DM(basis) @ Wn
    qr = ca.Function("gram_schmidt", [Qs], [Qn_s, logs_s])
    Qn, logs = qr(ca.reshape(w[n:], n, n))
    return ca.Function("benettin_stage", [z, ps], [ca.vertcat(w[:n], ca.vec(Qn), z[m:] + logs)])


def lyapunov_exponents(f: ca.Function, x0, *, dt: float, t_transient: float, t_total: float,
                       renorm_every: int = 1, n_history: int = 200, t_align: float = 0.0,
                       jit: bool = False, p=None, basis=None) -> LyapunovSpectrum:
    """Full Lyapunov spectrum of an autonomous vector field by Benettin's method with QR re-orthonormalisation.

    Parameters
    ----------
    f : casadi.Function
        Autonomous, differentiable vector field ``f(x[, p]) -> xdot`` (x a dense column of size n; p constant
        parameters); the tangent dynamics use ``casadi.jacobian``.
    x0 : array_like, shape (n,)
        Initial state.
    dt : float
        RK4 step [time unit of f], > 0.
    t_transient : float
        Time integrated before the tangent frame starts, to reach the attractor [time unit], >= 0.
    t_total : float
        Total integrated time including the transient and the alignment [time unit],
        > t_transient + t_align. The averaging time is ``t_total - t_transient - t_align`` rounded down to a
        whole number of renormalisation intervals.
    renorm_every : int, optional
        RK4 steps between Gram-Schmidt re-orthonormalisations (default 1). Larger values are faster but
        must keep ``exp((λ1 - λn) * renorm_every * dt)`` well below 1/eps.
    n_history : int, optional
        Number of running estimates recorded (default 200, at most one per renormalisation).
    t_align : float, optional
        Frame-alignment time [time unit], >= 0 (default 0): after the transient, state and frame are integrated
        and re-orthonormalised for ``t_align`` with the logarithms discarded, so the average starts with a frame
        aligned with the Lyapunov (Schur) directions. This removes the O(log cond / t) bias of an arbitrary
        initial frame, large for stiff or strongly non-normal fields.
    jit : bool, optional
        Compile the RK4 step of state and frame with gcc (default False; CasADi's virtual machine without a
        compiler); agrees with the uncompiled step to rounding. Compiled steps are cached for later calls with
        the same field and step (e.g. a sweep over ``p``).
    p : array_like, optional
        Values of ``f``'s parameter input (required when ``f`` has one, not allowed otherwise).
    basis : array_like, shape (n, n), optional
        Invertible V: the frame starts as V and is orthonormalised in the coordinates V^-1 x. The exponents do
        not depend on a constant change of coordinates, but their convergence does: in the real modal
        coordinates of a field's linearisation (pairs as [Re v, Im v]) the frame of its linear part does not
        wobble, and the estimates of lightly damped oscillatory modes converge fast instead of like 1/t.

    Returns
    -------
    LyapunovSpectrum
        ``exponents`` (descending), the history ``t_history``/``history``, the final state and the settings.

    Notes
    -----
    With the tangent equation :math:`\\dot Q = J(x) Q`, after each interval :math:`Q = Q' R` and

    .. math:: \\lambda_i \\approx \\frac{1}{t} \\sum \\log |R_{ii}| .

    For a linear field :math:`\\dot x = A x` the exponents are the real parts of the eigenvalues of A; for
    any field their sum is the time average of :math:`\\operatorname{tr} J`.
    """
    n = check_vector_field(f, n_in=(1, 2))
    p = _check_params(f, p)
    dt, t_transient, t_align, t_total = _check_times(dt, t_transient, t_align, t_total)
    renorm_every = _check_count("renorm_every", renorm_every)
    n_history = _check_count("n_history", n_history)
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.size != n:
        raise ValueError(f"x0 must have {n} elements (the state size of f), got {x0.size}")
    basis = _check_basis(basis, n)
    n_transient, n_align, n_renorm = _step_counts(dt, t_transient, t_align, t_total, renorm_every)
    x = x0
    if n_transient > 0:
        args = (x, p) if f.n_in() == 2 else (x,)
        x = np.asarray(rk4_step(f, dt).fold(n_transient)(*args)).reshape(-1)
    stage = _stage(_cached_step(f, n, dt, jit), n, renorm_every, basis, compiled=jit)
    frame = np.eye(n) if basis is None else basis
    z = np.concatenate([x, frame.reshape(-1, order="F"), np.zeros(n)])
    if n_align > 0:
        z = np.asarray(stage.fold(n_align)(z, p)).reshape(-1)
        z[n + n * n:] = 0.0                     # keep the aligned frame, forget its logarithms
    z, t_hist, hist = _average(stage, z, p, n, n_renorm, min(n_history, n_renorm), renorm_every * dt)
    return LyapunovSpectrum(exponents=hist[-1].copy(), t_history=t_hist, history=hist, x_final=z[:n].copy(),
                            dt=dt, t_transient=n_transient * dt, t_average=float(t_hist[-1]),
                            renorm_every=renorm_every, t_align=n_align * renorm_every * dt)


def _average(stage: ca.Function, z: np.ndarray, p: np.ndarray, n: int, n_renorm: int, n_chunks: int,
             interval: float):
    """Run ``n_renorm`` stages in ``n_chunks`` folds, recording the running estimates after each."""
    base, extra = divmod(n_renorm, n_chunks)
    # The first `extra` chunks are one renormalisation longer, so the chunks cover n_renorm exactly.
    folds = {size: stage.fold(size) for size in {base, base + 1} if size > 0}
    t_hist = np.empty(n_chunks)
    hist = np.empty((n_chunks, n))
    done = 0
    for i in range(n_chunks):
        size = base + 1 if i < extra else base
        z = np.asarray(folds[size](z, p)).reshape(-1)
        done += size
        t_hist[i] = done * interval
        hist[i] = np.sort(z[n + n * n:] / t_hist[i])[::-1]
    if not np.all(np.isfinite(z)):
        raise FloatingPointError("the trajectory or its tangent frame became non-finite; reduce dt or check f "
                                 "(the state may diverge from x0)")
    return z, t_hist, hist


def _step_counts(dt, t_transient, t_align, t_total, renorm_every) -> tuple[int, int, int]:
    """RK4 steps of the transient, renormalisations of the alignment and of the average."""
    n_transient = int(round(t_transient / dt))
    n_align = int(round(t_align / (dt * renorm_every)))
    n_renorm = int(round((t_total - t_transient) / dt)) // renorm_every - n_align
    if n_renorm < 1:
        raise ValueError(f"t_total - t_transient - t_align = {t_total - t_transient - t_align} is shorter than one "
                         f"renormalisation interval renorm_every * dt = {renorm_every * dt}")
    return n_transient, n_align, n_renorm


def _check_times(dt, t_transient, t_align, t_total) -> tuple[float, float, float, float]:
    dt = _check_positive("dt", dt)
    t_transient = float(t_transient)
    if not math.isfinite(t_transient) or t_transient < 0.0:
        raise ValueError(f"t_transient must be a finite number >= 0, got {t_transient!r}")
    t_align = float(t_align)
    if not math.isfinite(t_align) or t_align < 0.0:
        raise ValueError(f"t_align must be a finite number >= 0, got {t_align!r}")
    t_total = float(t_total)
    if not math.isfinite(t_total) or t_total <= t_transient + t_align:
        raise ValueError(f"t_total must be finite and > t_transient + t_align = {t_transient + t_align}, "
                         f"got {t_total!r}")
    return dt, t_transient, t_align, t_total


def _check_basis(basis, n: int) -> np.ndarray | None:
    if basis is None:
        return None
    basis = np.asarray(basis, dtype=float)
    if basis.shape != (n, n) or not np.all(np.isfinite(basis)) or np.linalg.cond(basis) > 1e12:
        raise ValueError(f"basis must be a finite, invertible {n} x {n} matrix, got shape {basis.shape}")
    return basis
