"""Building the NMPC: the compiled solve Functions (cached in memory and on disk) and the ``NMPC`` record.

Road preview: heights and slopes are sampled along the reference path ``s(t) = x(t_0) + v (t - t_0)`` on the
half-step grid of the horizon and enter the OCP as a parameter (``NMPC.preview``). The stored road is a cubic
Hermite spline through tables of heights and slopes (``road``: C1, its curvature jumping at the grid nodes),
so reading it at the predicted positions would put those jumps into the Jacobians; the sampled preview does
not depend on the predicted states.

Compiled code is kept on disk: the C source of every Function of one NMPC is generated into one shared
library under ``cache_dir()`` named by a digest of the serialised Functions, the CasADi version and the compiler
flags, and loaded with ``casadi.external``; a second run with the same model and options skips gcc.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .._casadi import BoundedCache, cache_dir, compile_library, dense_call, digest
from ..model import n_state, params
from ..problem import Problem
from ..road import Road
from ..sample import plant_start
from .ipopt import IpoptSolve
from .ocp import NU, OCP, NMPCOptions, dlqr
from .sqp import SOLVE_OUTPUTS, sqp_function

__all__ = ["NMPC", "build_nmpc", "cache_dir", "FunctionSolve"]

_BUILT = BoundedCache(8)
_DESIGNS = BoundedCache(64)  # DLQR designs (small arrays) by problem, options and design speed


class FunctionSolve:
    """A compiled solve Function called on numpy arrays; returns its named outputs as a dict."""

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self._call = dense_call(fn)

    def __call__(self, x0, ref, preview, plan, u_prev) -> dict:
        outs = self._call(x0, ref, preview, plan, u_prev)
        d = {}
        for name, o in zip(SOLVE_OUTPUTS, outs):
            a = np.asarray(o, dtype=float)
            d[name] = a.ravel(order="F").copy() if a.size > 1 else float(a.ravel()[0])
        d["status"] = int(d["status"]) if np.isfinite(d["status"]) else 3
        return d


def _compile(fns: list[ca.Function], jit: bool, on_compile=None) -> tuple[list[ca.Function], bool]:
    """The NMPC's Functions in one shared library (``_casadi.compile_library``, cached on disk)."""
    return compile_library(fns, jit=jit, prefix="nmpc", on_compile=on_compile)


@dataclass(frozen=True, eq=False)
class NMPC:
    """A built NMPC: its solve callables and what the closed loop needs around them.

    Attributes
    ----------
    problem : Problem
    options : NMPCOptions
    solve : callable
        ``solve(x0, ref, preview, plan, u_prev) -> dict`` with the named outputs ``sqp.SOLVE_OUTPUTS``
        (``status`` a ``SolveStatus`` code). ``ref = [s_ref, v]`` (reference position [m], speed [m/s]).
    first : callable
        The solve of the first sample (``converged`` for ``rti``; otherwise ``solve``).
    shift : casadi.Function
        ``shift(plan, ref, preview) -> plan``: drops the first interval and appends one DLQR step.
    initial : casadi.Function
        ``initial(x0, ref, preview) -> plan``: a DLQR rollout from x0 (the guess of the first sample).
    K, P : ndarray
        DLQR gain (2 x nx) and terminal cost (nx x nx).
    limits : ndarray
        Torque limits [tau_max, tau_w_max] [N m].
    compiled : bool
        True when the solve runs compiled code (JIT), False on CasADi's virtual machine.
    build_s : float
        Build time [s].
    design_speed : float
        Speed [m/s] the DLQR terminal cost was designed at.
    graph_key : str
        Digest of everything the solve graphs are built from (parameters, contact law, limits, weights,
        options, the DLQR's K and P): NMPCs with equal keys share their Functions, e.g. two design speeds
        whose DLQR designs are equal.
    """

    problem: Problem
    options: NMPCOptions
    solve: object
    first: object
    shift: ca.Function
    initial: ca.Function
    K: np.ndarray
    P: np.ndarray
    limits: np.ndarray
    compiled: bool
    build_s: float
    design_speed: float = 0.0
    extra: dict = field(default_factory=dict)
    graph_key: str = ""

    mode = property(lambda self: self.options.mode)
    horizon = property(lambda self: self.options.horizon)
    dt = property(lambda self: self.options.dt)
    n_sub = property(lambda self: self.options.n_sub)
    n_micro = property(lambda self: int(self.extra.get("n_micro", 1)))  #: RK4 steps per prediction step

    @property
    def nx(self) -> int:
        """The predicted state's size (``model.n_state`` of the prediction: 6 rolling, 7 with slip)."""
        return n_state(prediction_problem(self.problem, self.options.prediction))

    @property
    def n_plan(self) -> int:
        """Length of the plan vector: states nx x (N + 1) then inputs 2 x N, column-major."""
        return self.nx * (self.horizon + 1) + NU * self.horizon

    @property
    def n_preview(self) -> int:
        """Preview samples per row: the half-step grid of the horizon, 2 n_sub N + 1."""
        return 2 * self.n_sub * self.horizon + 1

    def preview_times(self) -> np.ndarray:
        """Times of the preview samples relative to now [s]."""
        return np.arange(self.n_preview) * (self.dt / self.n_sub / 2)

    def preview(self, road: Road, x_pos: float, speed: float) -> np.ndarray:
        """Road heights and slopes (2, 2 n_sub N + 1) along the reference path s = x_pos + speed t [m]."""
        s = x_pos + speed * self.preview_times()
        return np.vstack([road.height(s), road.slope(s)])

    def states(self, plan) -> np.ndarray:
        """Planned states (nx, N + 1)."""
        nx = self.nx
        return np.asarray(plan, dtype=float).ravel()[:nx * (self.horizon + 1)].reshape(self.horizon + 1, nx).T

    def inputs(self, plan) -> np.ndarray:
        """Planned inputs (2, N) [N m]."""
        return np.asarray(plan, dtype=float).ravel()[self.nx * (self.horizon + 1):].reshape(self.horizon, NU).T

    def first_move(self, x0, *, road: Road | None = None, speed: float = 0.0, u_prev=(0.0, 0.0),
                   converged: bool = True, guess=None) -> dict:
        """Solve once from the state x0 (nx, or the 6 of ``start_state`` on a slip problem: the wheel then rolls;
        SI: m, rad, m/s, rad/s) at t = 0 (reference position 0 m), speed [m/s].

        Returns the solve's named outputs (numpy) plus ``plan``.

        ``converged`` uses the first-sample solver (``converged`` for ``rti``); ``guess`` a plan (default
        the DLQR rollout).
        """
        x0 = plant_start(self.problem, np.asarray(x0, dtype=float))[:self.nx]
        ref = np.array([0.0, speed])
        pv = self.preview(road, x0[0], speed) if road is not None else np.zeros((2, self.n_preview))
        if guess is None:
            guess = np.asarray(self.initial(x0, ref, pv)).ravel()
        fn = self.first if converged else self.solve
        out = dict(fn(x0, ref, pv, np.asarray(guess, float), np.asarray(u_prev, float)))
        out["plan"] = out["plan_out"]
        return out


def build_nmpc(problem: Problem, speed: float = 0.0, *, options: NMPCOptions | None = None,
               ipopt_options: dict | None = None, on_compile=None, **changes) -> NMPC:
    """Build (and compile) the NMPC of ``problem``.

    Parameters
    ----------
    problem : Problem
        Weights and soft bound from ``problem.nmpc``, limits from ``problem.limits``.
    speed : float
        Speed [m/s] of the equilibrium the DLQR terminal cost is designed at (the reference speed itself is an
        input of the solve). Builds are cached in memory by what goes into the graphs (``NMPC.graph_key``):
        speeds with equal DLQR designs share one build.
    options : NMPCOptions, optional
        How to solve (default ``NMPCOptions.from_problem(problem)``).
    ipopt_options : dict, optional
        Extra IPOPT options for ``mode="ipopt"``.
    on_compile : callable, optional
        Called (no arguments) just before gcc runs (not when the compiled library is on disk already).
    **changes
        Fields of ``NMPCOptions`` to override (``mode=``, ``horizon=``, ``dt=``, ``jit=``, ...; None keeps).

    Returns
    -------
    NMPC
    """
    opts = options if options is not None else NMPCOptions.from_problem(problem)
    if changes:
        opts = opts.replace(**{k: (float(v) if k == "dt" else v) for k, v in changes.items() if v is not None})
    model = prediction_problem(problem, opts.prediction)
    lq = _design(model, float(speed), opts)
    key = digest(params(problem), problem.contact, problem.limits, problem.motor, problem.nmpc, opts, lq["K"],
                 lq["P"], lq["n_micro"], repr(sorted((ipopt_options or {}).items())))
    nm = _BUILT.get(key, lambda: dataclasses.replace(
        _build(model, float(speed), opts, lq, ipopt_options, on_compile, key), problem=problem))
    if nm.design_speed != float(speed):  # the same graphs (equal DLQR design), another design speed
        nm = dataclasses.replace(nm, design_speed=float(speed))
    return nm


def prediction_problem(problem: Problem, prediction: str = "model") -> Problem:
    """The problem the NMPC predicts with: ``problem`` itself, its traction included (on a slip plant the OCP has
    the slip law and the wheel's spin rate as its 7th state, ``ocp`` module notes), or with ``prediction =
    "rolling"`` on a slip plant the same vehicle with a rolling wheel: the NMPC then reads the first six states
    (a model mismatch, stated in the controller's meta ``prediction_traction``). ``problem.motor`` is kept."""
    if prediction == "model" or not problem.contact.slip:
        return problem
    return problem.replace(contact=dataclasses.replace(problem.contact, traction="rolling"))


def _design(problem: Problem, speed: float, opts: NMPCOptions) -> dict:
    """``ocp.dlqr`` at the design speed [m/s], cached in memory (a sweep over speeds designs each once)."""
    key = digest(params(problem), problem.contact, problem.nmpc, opts.dt, opts.n_sub, opts.smoothing, speed)
    return _DESIGNS.get(key, lambda: dlqr(problem, speed, dt=opts.dt, n_sub=opts.n_sub, smoothing=opts.smoothing))


def _build(problem, speed, opts: NMPCOptions, lq: dict, ipopt_options, on_compile, key: str) -> NMPC:
    t0 = time.perf_counter()
    ocp = OCP(problem, opts, lq)
    fns = [ocp.shift_function(), ocp.initial_function()]
    qp = {"qp_iter": opts.qp_iter, "qp_tol": opts.qp_tol}
    if opts.mode != "ipopt":
        fns.insert(0, sqp_function(ocp, "nmpc_" + opts.mode, max_iter=None if opts.mode == "rti" else
                                   opts.max_iter, tol=opts.tol, line_search=opts.mode == "converged", **qp))
        if opts.mode == "rti":
            fns.insert(1, sqp_function(ocp, "nmpc_first", max_iter=opts.max_iter, tol=opts.tol, **qp))
    raw = {f.name(): f for f in fns}  # uncompiled, for the closed loop's own library (nmpc.controller)
    fns, compiled = _compile(fns, opts.jit, on_compile)
    if opts.mode == "ipopt":
        solve = first = IpoptSolve(ocp, ipopt_options)
        compiled = False
        shift, initial = fns
    else:
        solve = FunctionSolve(fns[0])
        first = FunctionSolve(fns[1]) if opts.mode == "rti" else solve
        shift, initial = fns[-2:]
    return NMPC(problem=problem, options=opts, solve=solve, first=first, shift=shift, initial=initial, K=lq["K"],
                P=lq["P"], limits=ocp.lim.copy(), compiled=compiled, build_s=time.perf_counter() - t0,
                design_speed=speed, extra={"functions": raw, "n_micro": ocp.n_micro}, graph_key=key)
