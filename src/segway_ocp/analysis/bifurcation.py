"""Bifurcation diagrams by peak sampling: the local maxima of one output after a transient, per parameter value.

All parameter values are integrated together as one CasADi ``map`` of a one-trajectory RK4 integrator (a
``fold`` over the transient followed by a ``mapaccum`` that records the chosen output), so there is no Python
loop over parameter values or time steps. This is how the seed's Fig. 10 ("maximum peak displacement Zpeak"
against a, b, F or G) is drawn.

:func:`speed_sweep_peaks` draws the same kind of diagram for the vehicle itself: the peaks of y or theta after a
transient against the forward speed, closed loop on a road, all speeds as one ``simulate.simulate_batch`` (one
compiled CasADi map over runs).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model import STATE_NAMES
from ..simulate import simulate_batch
from ..controllers import batch_runs
from .closed_loop import speed_controllers
from .lorenz84 import _check_positive, check_vector_field, rk4_step

__all__ = ["BifurcationPeaks", "bifurcation_peaks", "local_maxima", "distinct_values", "SpeedSweepPeaks",
           "speed_sweep_peaks"]

_PARALLELIZATION = ("serial", "thread", "openmp")


@dataclass(frozen=True)
class BifurcationPeaks:
    """Result of :func:`bifurcation_peaks`.

    Attributes
    ----------
    param_values : numpy.ndarray, shape (k,)
        The swept values of parameter ``param_index``.
    param : numpy.ndarray, shape (total_peaks,)
        Parameter value of each peak (flat, for a scatter plot).
    peak : numpy.ndarray, shape (total_peaks,)
        Peak value of the output (flat, aligned with ``param``).
    peaks : tuple of numpy.ndarray
        Per parameter value, its peaks in time order (ragged; empty where there are none).
    diverged : numpy.ndarray of bool, shape (k,)
        True where the trajectory became non-finite (its peaks are then empty).
    param_index : int
        Index of the swept entry of ``p``.
    output : int
        Index of the state whose maxima are recorded.
    dt, t_transient, t_total : float
        RK4 step, discarded transient and total integrated time [time unit of f].
    final : numpy.ndarray, shape (k,)
        Last recorded value of the output per parameter value (nan where diverged): where there are no peaks
        the trajectory has settled, and this is the fixed point's value to plot.
    """

    param_values: np.ndarray
    param: np.ndarray
    peak: np.ndarray
    peaks: tuple
    diverged: np.ndarray
    param_index: int
    output: int
    dt: float
    t_transient: float
    t_total: float
    final: np.ndarray | None = None

    def plot_points(self) -> tuple[np.ndarray, np.ndarray]:
        """(param, value) pairs for a bifurcation diagram: every peak, and the final value where none."""
        settled = np.array([p.size == 0 for p in self.peaks]) & ~self.diverged
        final = np.full(self.param_values.size, np.nan) if self.final is None else self.final
        return (np.concatenate([self.param, self.param_values[settled]]),
                np.concatenate([self.peak, final[settled]]))


def local_maxima(y) -> list[np.ndarray]:
    """Strict local maxima of sampled signals, refined by a parabola through the three samples at each.

    Parameters
    ----------
    y : array_like, shape (time,) or (signals, time)
        Uniformly sampled signals.

    Returns
    -------
    list of numpy.ndarray
        Per signal, its interior maxima (``y[i-1] < y[i] >= y[i+1]``) in time order, each replaced by the
        vertex of the parabola through ``y[i-1], y[i], y[i+1]`` (error O(dt^3) instead of O(dt^2)).
    """
    y = np.atleast_2d(np.asarray(y, dtype=float))
    if y.ndim != 2:
        raise ValueError(f"y must be 1-D or 2-D (signals, time), got shape {y.shape}")
    left, mid, right = y[:, :-2], y[:, 1:-1], y[:, 2:]
    is_peak = (mid > left) & (mid >= right)
    curvature = left - 2.0 * mid + right            # < 0 at a strict maximum
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = mid - 0.125 * (left - right) ** 2 / curvature
    vertex = np.where(curvature < 0.0, vertex, mid)
    return [vertex[i, is_peak[i]] for i in range(y.shape[0])]


def distinct_values(values, *, tol: float) -> np.ndarray:
    """Cluster values that lie within ``tol`` of a neighbour and return the cluster means, ascending.

    Parameters
    ----------
    values : array_like, shape (n,)
        For instance the peaks of one parameter value: a period-k orbit gives k distinct values.
    tol : float
        Largest gap between sorted values that still joins them into one cluster, > 0 [unit of the values].

    Returns
    -------
    numpy.ndarray, shape (clusters,)
    """
    tol = _check_positive("tol", tol)
    v = np.sort(np.asarray(values, dtype=float).reshape(-1))
    if v.size == 0:
        return v
    breaks = np.nonzero(np.diff(v) > tol)[0] + 1
    return np.array([c.mean() for c in np.split(v, breaks)])


def bifurcation_peaks(f: ca.Function, x0, param_values, *, param_index: int, base_params, dt: float,
                      t_transient: float, t_total: float, output: int = 0,
                      parallelization: str = "serial") -> BifurcationPeaks:
    """Local maxima of one state after a transient, for each value of one parameter (one batched CasADi map).

    Parameters
    ----------
    f : casadi.Function
        Parametric autonomous vector field ``f(x, p) -> xdot`` (e.g. ``lorenz84(parametric=True)``).
    x0 : array_like, shape (n,) or (n, k)
        Initial state, shared by all parameter values or one column per value.
    param_values : array_like, shape (k,)
        Values of ``p[param_index]`` to sweep.
    param_index : int
        Which entry of ``p`` is swept.
    base_params : array_like, shape (n_p,)
        Values of the other entries of ``p``.
    dt : float
        RK4 step [time unit of f], > 0.
    t_transient : float
        Discarded transient [time unit], >= 0.
    t_total : float
        Total integrated time including the transient [time unit], > t_transient.
    output : int, optional
        Index of the state whose local maxima are recorded (default 0).
    parallelization : {"serial", "thread", "openmp"}, optional
        CasADi ``map`` evaluation mode (default "serial"). "thread" pays off only with several free cores;
        "openmp" falls back to serial (with a CasADi warning) when CasADi was built without OpenMP.

    Returns
    -------
    BifurcationPeaks
        Flat ``(param, peak)`` pairs for plotting, the per-value ``peaks``, and a ``diverged`` mask.

    Notes
    -----
    Peaks are the strict interior local maxima of the RK4 samples after ``t_transient``, refined by parabolic
    interpolation (:func:`local_maxima`). A period-k limit cycle gives k distinct peak values
    (:func:`distinct_values`), a chaotic attractor a continuum.
    """
    n, dt, values, base, X0 = _check_sweep_args(f, x0, param_values, param_index, base_params, dt, t_transient,
                                                t_total, output, parallelization)
    k = values.size
    t_transient, t_total = float(t_transient), float(t_total)
    n_transient = int(round(t_transient / dt))
    n_keep = int(round(t_total / dt)) - n_transient
    if n_keep < 3:
        raise ValueError(f"t_total - t_transient = {t_total - t_transient} must cover at least 3 steps of dt = {dt}")

    step = rk4_step(f, dt)
    xs = ca.MX.sym("x0", n)
    ps = ca.MX.sym("p", f.sparsity_in(1))
    x_start = step.fold(n_transient)(xs, ps) if n_transient > 0 else xs
    traj = step.mapaccum("record", n_keep)(x_start, ps)
    one = ca.Function("peaks_trajectory", [xs, ps], [traj[output, :]], ["x0", "p"], ["y"])
    batch = one.map(k, parallelization) if parallelization != "serial" else one.map(k)

    P = np.repeat(base[:, None], k, axis=1)
    P[param_index] = values
    y = np.asarray(batch(X0, P)).reshape(k, n_keep)

    diverged = ~np.all(np.isfinite(y), axis=1)
    peaks = local_maxima(np.where(diverged[:, None], 0.0, y))
    peaks = tuple(np.empty(0) if diverged[i] else peaks[i] for i in range(k))
    counts = np.array([p.size for p in peaks])
    return BifurcationPeaks(param_values=values, param=np.repeat(values, counts),
                            peak=np.concatenate(peaks) if counts.sum() else np.empty(0), peaks=peaks,
                            diverged=diverged, param_index=int(param_index), output=int(output), dt=dt,
                            t_transient=n_transient * dt, t_total=(n_transient + n_keep) * dt,
                            final=np.where(diverged, np.nan, y[:, -1]))


def _check_sweep_args(f, x0, param_values, param_index, base_params, dt, t_transient, t_total, output,
                      parallelization):
    """Validated (n, dt, values, base, X0) of :func:`bifurcation_peaks`; raises ValueError naming the argument."""
    n = check_vector_field(f, n_in=(2,))
    n_p = f.numel_in(1)
    dt = _check_positive("dt", dt)
    t_transient = float(t_transient)
    if not math.isfinite(t_transient) or t_transient < 0.0:
        raise ValueError(f"t_transient must be a finite number >= 0, got {t_transient!r}")
    t_total = float(t_total)
    if not math.isfinite(t_total) or t_total <= t_transient:
        raise ValueError(f"t_total must be finite and > t_transient = {t_transient}, got {t_total!r}")
    if isinstance(param_index, bool) or int(param_index) != param_index or not 0 <= param_index < n_p:
        raise ValueError(f"param_index must be an integer in [0, {n_p - 1}], got {param_index!r}")
    if isinstance(output, bool) or int(output) != output or not 0 <= output < n:
        raise ValueError(f"output must be an integer in [0, {n - 1}], got {output!r}")
    if parallelization not in _PARALLELIZATION:
        raise ValueError(f"parallelization must be one of {_PARALLELIZATION}, got {parallelization!r}")
    values = np.asarray(param_values, dtype=float).reshape(-1)
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError(f"param_values must be a non-empty array of finite numbers, got {param_values!r}")
    base = np.asarray(base_params, dtype=float).reshape(-1)
    if base.size != n_p:
        raise ValueError(f"base_params must have {n_p} elements (the size of f's input {f.name_in(1)!r}), "
                         f"got {base.size}")
    k = values.size
    X0 = np.asarray(x0, dtype=float)
    if X0.ndim == 1 and X0.size == n:
        X0 = np.repeat(X0[:, None], k, axis=1)
    if X0.shape != (n, k):
        raise ValueError(f"x0 must have shape ({n},) or ({n}, {k}), got {np.shape(x0)}")
    return n, dt, values, base, X0


@dataclass(frozen=True)
class SpeedSweepPeaks:
    """Result of :func:`speed_sweep_peaks`.

    Attributes
    ----------
    speeds : numpy.ndarray, shape (k,)
        Forward speeds [m/s].
    outputs : tuple of str
        State names whose peaks were taken (``model.STATE_NAMES``).
    peaks : dict
        Per output name, a tuple of k arrays: the local maxima after the transient, in time order [SI unit].
    max_abs : dict
        Per output name, max |output| after the transient, shape (k,) [SI unit].
    fell : numpy.ndarray of bool, shape (k,)
        The run fell (its peaks then cover the samples before the fall).
    duration, t_transient, dt : float
        Run length, discarded transient and RK4 step [s].
    controller, road : str
        What was run.
    """

    speeds: np.ndarray
    outputs: tuple
    peaks: dict
    max_abs: dict
    fell: np.ndarray
    duration: float
    t_transient: float
    dt: float
    controller: str
    road: str

    def points(self, output: str) -> tuple[np.ndarray, np.ndarray]:
        """Flat (speed, peak) pairs of one output, for a scatter plot."""
        per = self.peaks[output]
        counts = np.array([p.size for p in per])
        return np.repeat(self.speeds, counts), (np.concatenate(per) if counts.sum() else np.empty(0))


def speed_sweep_peaks(problem, road, speeds, *, outputs=("y", "theta"), controller=None, theta0_deg: float = 5.0,
                      duration: float = 60.0, t_transient: float = 30.0, dt: float = 1e-3,
                      progress=None) -> SpeedSweepPeaks:
    """Peaks of y and theta after a transient against forward speed: the vehicle's own bifurcation diagram.

    Parameters
    ----------
    problem : Problem
    road : Road
        The road (e.g. ``Road.sine`` for periodic forcing, or an ISO 8608 road), long enough for
        ``max(speeds) * duration`` metres or periodic.
    speeds : array_like, shape (k,)
        Forward speeds [m/s].
    outputs : sequence of str, optional
        State names to take peaks of (default y and theta).
    controller : callable, optional
        ``controller(problem, speed) -> simulate.Controller``; default the LQR
        (``closed_loop.default_controller_factory``).
    theta0_deg : float, optional
        Initial pitch [deg] (default 5; at theta = 0 the road cannot excite pitch). Runs start at SPEC section 3a's
        start state (``controllers.start_state``).
    duration, t_transient : float, optional
        Run length and discarded transient [s] (defaults 60 and 30).
    dt : float, optional
        RK4 step and controller sample [s] (default 1 ms).
    progress : callable, optional
        Called with the simulated time.

    Returns
    -------
    SpeedSweepPeaks

    Notes
    -----
    Peaks are the strict local maxima after ``t_transient`` (:func:`local_maxima`). A period-1 forced response
    gives one value per speed, a period-k orbit k values, chaos a continuum. A transient that has not died out
    (the ``paper`` problem's vertical mode decays with a time constant 2 (m + mw) / c = 280 s) also spreads
    the peaks: compare ``t_transient`` with the slowest closed-loop time constant before reading a band as chaos.
    """
    speeds = np.asarray(speeds, dtype=float).reshape(-1)
    if speeds.size == 0 or not np.all(np.isfinite(speeds)):
        raise ValueError(f"speeds must be a non-empty array of finite numbers [m/s], got {speeds}")
    outputs = tuple(outputs)
    bad = [o for o in outputs if o not in STATE_NAMES]
    if bad or not outputs:
        raise ValueError(f"outputs must be state names from {STATE_NAMES}, got {outputs}")
    if not (math.isfinite(duration) and 0.0 <= t_transient < duration):
        raise ValueError(f"need 0 <= t_transient < duration, got t_transient = {t_transient!r}, "
                         f"duration = {duration!r}")
    base, ctrls = speed_controllers(problem, speeds, controller)
    results = simulate_batch(problem, [road], duration=duration, dt=dt, controller=base, progress=progress,
                             runs=batch_runs(speeds, theta0=math.radians(theta0_deg), controllers=ctrls))
    peaks, max_abs = {}, {}
    for name in outputs:
        i = STATE_NAMES.index(name)
        per, mx = [], np.full(speeds.size, np.nan)
        for j, res in enumerate(results):
            keep = res.t >= t_transient
            y = res.x[i, keep]
            per.append(local_maxima(y)[0] if y.size >= 3 else np.empty(0))
            if y.size:
                mx[j] = float(np.max(np.abs(y)))
        peaks[name] = tuple(per)
        max_abs[name] = mx
    return SpeedSweepPeaks(speeds=speeds, outputs=outputs, peaks=peaks, max_abs=max_abs,
                           fell=np.array([r.fell for r in results]), duration=float(duration),
                           t_transient=float(t_transient), dt=float(dt),
                           controller="open loop" if base is None else base.name, road=road.label)
