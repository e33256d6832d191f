"""The NMPC's real-time-iteration step as standalone C, with its closed loop on a recorded road.

What is exported (``export_nmpc``): the step Function the Python closed loop calls,
``solve(x0, ref, preview, plan, u_prev) -> (u0, plan_out, status, info)``, as ``segway_controller_step``;
the plan helpers ``shift`` and ``initial`` and the first-sample solver ``first`` as ``segway_<name>``; and
a closed-loop sample ``(z, k) -> (z_next, y)`` that runs one NMPC sample exactly as the Python loop does
when every solve succeeds:

    ref = [v k dt, v];  preview = road sampled along s_i = x[0] + v t_i (``preview_times``)
    guess = initial(x, ref, preview) if k == 0 else shift(plan, ref, preview)
    (u0, plan, status, info) = (first if k == 0 else solve)(x, ref, preview, guess, u_prev)
    u = clip(u0, -u_max, u_max);  x <- plant(x, u) (RK4 on the switching contact at plant_dt)

with ``z = [x (6), plan (n_plan), u_prev (2)]`` and ``y = [x (6), u (2), status, the solve's other
outputs]``. The Python loop's fallbacks (shifted plan, DLQR) after a failed solve and its deadline are not in
the C loop: ``status`` is logged per sample so a caller sees a failed solve; the comparison with the Python run
holds while no fallback was taken (``res.extra["fallback"] == 0``).

The controller object is read through a narrow protocol: ``solve``, ``shift``, ``initial``, ``first``
(Functions), ``dt``, ``horizon``, ``n_sub``, ``n_plan``, ``limits``, ``K``, ``preview_times()`` and
``problem`` (``segway_ocp.nmpc.NMPC``).
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from ..controllers import start_state
from ..road import Road
from ..simulate import plant_step
from .codegen import ExportMeta, export_c

__all__ = ["export_nmpc", "nmpc_loop_function", "nmpc_z0", "source_functions", "PREVIEW_DOC"]

PREVIEW_DOC = (
    "road preview [2 x M]: row 0 the road height yr [m], row 1 its slope yr' = d yr / ds [-], sampled along the "
    "reference path s_i = x0[0] + v t_i at t_i = i SEGWAY_PREVIEW_DT, i = 0 .. M - 1 (M = SEGWAY_N_PREVIEW = "
    "2 N n_sub + 1: the half-step grid of the RK4 stages over the horizon, t_{M-1} = N dt); v = ref[1]. The "
    "heights are those of the road under the wheel's reference path, with the same origin of s as x[0].")


def _preview_function(nm, road: Road) -> ca.Function:
    """``preview(s0, v) -> [yr; yr'] (2 x M)`` along s_i = s0 + v t_i, the road's table embedded."""
    times = np.asarray(nm.preview_times(), dtype=float)
    lookup = road.casadi_function().map(times.size)
    s0 = ca.SX.sym("s0")
    v = ca.SX.sym("v")
    return ca.Function("road_preview", [s0, v], [lookup(s0 + v * times[None, :])], ["s0", "v"], ["preview"])


def _function(obj) -> ca.Function:
    """The CasADi Function behind a solve callable (``FunctionSolve.fn``) or the Function itself."""
    fn = getattr(obj, "fn", obj)
    if not isinstance(fn, ca.Function):
        raise ValueError(f"{obj!r} is not a CasADi Function (an IPOPT solve cannot be exported; use mode 'rti')")
    return fn


def source_functions(nm) -> dict:
    """``solve``, ``first``, ``shift``, ``initial`` as symbolic CasADi Functions (code generation needs them).

    A compiled NMPC holds Functions loaded from a shared library (``casadi.external``), which cannot be
    generated again; it is rebuilt on CasADi's virtual machine (``jit=False``), the same expressions.
    """
    fns = {k: _function(getattr(nm, k)) for k in ("solve", "first", "shift", "initial")}
    if any("External" in f.class_name() for f in fns.values()):
        from ..nmpc import build_nmpc

        vm = build_nmpc(nm.problem, nm.design_speed, options=nm.options.replace(jit=False))
        fns = {k: _function(getattr(vm, k)) for k in fns}
    return fns


def _outputs(fn: ca.Function, outs) -> tuple:
    """(u0, plan_out, status, the other outputs stacked) of a solve's outputs, by name."""
    names = fn.name_out()
    for need in ("u0", "plan_out", "status"):
        if need not in names:
            raise ValueError(f"solve Function {fn.name()!r} has outputs {names}; expected u0, plan_out, status")
    rest = [ca.vec(o) for n, o in zip(names, outs) if n not in ("u0", "plan_out", "status")]
    return (outs[names.index("u0")], outs[names.index("plan_out")], outs[names.index("status")],
            ca.vertcat(*rest) if rest else ca.MX(0, 1))


def nmpc_loop_function(nm, road: Road, speed: float, *, plant_dt: float = 1e-3) -> ca.Function:
    """``nmpc_loop(z, k) -> (z_next, y)``: one closed-loop sample (module notes) on ``road``.

    ``speed`` is the reference speed [m/s], ``plant_dt`` the plant's RK4 step [s].
    """
    n_plant = int(round(nm.dt / plant_dt))
    if n_plant < 1 or abs(n_plant * plant_dt - nm.dt) > 1e-9 * nm.dt:
        raise ValueError(f"plant_dt = {plant_dt!r} is not allowed; the sample time {nm.dt:g} s must be a whole "
                         "number of plant steps")
    plant = plant_step(nm.problem, road, plant_dt, n_plant, jit=False)
    preview = _preview_function(nm, road)
    fns = source_functions(nm)
    solve = ca.Function.conditional("nmpc_select", [fns["solve"]], fns["first"])
    nw = int(nm.n_plan)
    z = ca.MX.sym("z", 6 + nw + 2)
    k = ca.MX.sym("k")
    x, plan, u_prev = z[:6], z[6:6 + nw], z[6 + nw:]
    v = float(speed)
    ref = ca.vertcat(v * nm.dt * k, v)
    pv = preview(x[0], v)
    guess = ca.if_else(k == 0, fns["initial"](x, ref, pv), fns["shift"](plan, ref, pv))
    u0, plan_new, status, info = _outputs(fns["solve"], solve(k == 0, x, ref, pv, guess, u_prev))
    lim = np.asarray(nm.limits, dtype=float)
    u = ca.fmin(ca.fmax(u0, -lim), lim)
    xn = plant(x, u)
    return ca.Function("nmpc_loop", [z, k], [ca.vertcat(xn, plan_new, u), ca.vertcat(x, u, status, info)],
                       ["z", "k"], ["z_next", "y"])


def nmpc_z0(nm, x0) -> np.ndarray:
    """Start of the C loop: ``[x0, zeros(n_plan), zeros(2)]`` (no plan yet, no previous input)."""
    return np.concatenate([np.asarray(x0, dtype=float).ravel(), np.zeros(int(nm.n_plan)), np.zeros(2)])


def _docs(nm) -> dict:
    N, nw = nm.horizon, nm.n_plan
    plan = (f"plan [{nw}]: states x_0..x_N (6 x {N + 1}, column-major: x_j at 6 j) then inputs u_0..u_{{N-1}} "
            f"(2 x {N}, at {6 * (N + 1)} + 2 j) [SI]")
    return {"x0": "measured state [x, y, theta, xdot, ydot, thetadot] (m, m, rad, m/s, m/s, rad/s)",
            "ref": "[s_ref, v]: reference position now [m] and speed [m/s]; x_ref(t) = [s_ref + v t, 0, 0, v, 0, 0]",
            "preview": PREVIEW_DOC,
            "plan": "warm start aligned to now: segway_shift(previous plan_out) (segway_initial at the first "
                    "sample); " + plan,
            "u_prev": "input applied over the previous sample [N m] (zeros at the first)",
            "u0": "input to apply now [tau, tau_w] [N m]",
            "plan_out": "the new plan; " + plan,
            "status": "0 solved, 1 not converged within the iteration cap, 2 garbage (non-finite or outside "
                      "the bounds): apply a fallback (e.g. u = clip(-K (x - x_ref)) with SEGWAY_K)",
            "info": "[objective, max |QP step u| / limit, projected-gradient norm, SQP iterations]",
            "objective": "objective at the linearisation point [-]",
            "kkt": "KKT residual of the last QP [-]",
            "sqp_iterations": "SQP iterations taken [-]", "qp_iterations": "QP iterations taken [-]",
            "step_inf": "max |step| of the last SQP iteration [SI]",
            "z": f"[x (6), plan ({nw}), u_prev (2)]", "k": "sample index; t = k SEGWAY_DT",
            "z_next": "z one sample later",
            "y": "[x_k (6), u_k (2), status, the solve's other outputs in order]: the state at the sample, the "
                 "input applied, how the solve went"}


def export_nmpc(nm, out_dir, *, road: Road, speed: float, x0=None, duration: float = 5.0,
                plant_dt: float = 1e-3) -> Path:
    """Export the NMPC step (and its closed loop over ``road`` at ``speed`` m/s) as standalone C.

    Parameters
    ----------
    nm : segway_ocp.nmpc.NMPC
        A built controller (``build_nmpc``; mode ``rti`` or ``converged``, not ``ipopt``).
    out_dir : path
        Folder to write; ``make -C out_dir`` builds ``driver``, ``make -C out_dir run`` runs the loop.
    road : Road
        The recorded road of the driver's loop.
    speed : float
        Reference speed [m/s].
    x0 : (6,) array, optional
        Start state of ``z0.bin`` (default ``start_state(speed)``).
    duration : float
        Simulated time of ``make run`` [s].
    plant_dt : float
        RK4 step of the loop's plant [s] (the Python loop's ``plant_dt``).

    Returns
    -------
    Path
        ``out_dir``.
    """
    if getattr(nm, "mode", "rti") == "ipopt":
        raise ValueError("mode = 'ipopt' cannot be exported: IPOPT is not code-generated; use 'rti'")
    x0 = start_state(speed) if x0 is None else np.asarray(x0, dtype=float)
    loop = nmpc_loop_function(nm, road, speed, plant_dt=plant_dt)
    fns = source_functions(nm)
    extra = [fns[k] for k in ("shift", "initial", "first") if fns[k].name() != fns["solve"].name()]
    meta = ExportMeta(
        dt=nm.dt, u_max=tuple(np.asarray(nm.limits, dtype=float)),
        description=(f"NMPC of problem {nm.problem.name!r} ({getattr(nm, 'mode', 'rti')}): one real-time "
                     f"iteration per sample, N = {nm.horizon} intervals of {nm.dt:g} s, {nm.n_sub} RK4 steps "
                     "each. Per sample: plan = segway_shift(plan_out, ref, preview) (segway_initial at the "
                     "first), then segway_controller_step(x0, ref, preview, plan, u_prev, <outputs>) and apply "
                     "clip(u0) when status == 0."),
        docs=_docs(nm),
        constants={"N": int(nm.horizon), "N_SUB": int(nm.n_sub), "N_PLAN": int(nm.n_plan),
                   "N_PREVIEW": int(len(nm.preview_times())),
                   "PREVIEW_DT": float(nm.dt / nm.n_sub / 2), "K": np.asarray(nm.K, dtype=float),
                   "SPEED": float(speed), "PLANT_DT": float(plant_dt)},
        loop_doc=(f"One NMPC sample on road {road.label!r} at {speed:g} m/s, the plant RK4 at {plant_dt:g} s "
                  "(no fallbacks: status is logged)."))
    return export_c(fns["solve"], out_dir, meta=meta, loop=loop, extra=extra, z0=nmpc_z0(nm, x0),
                    samples=int(round(duration / nm.dt)))
