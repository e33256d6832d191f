"""The NMPC's real-time-iteration step as standalone C, with its closed loop on a recorded road.

What is exported (``export_nmpc``): the solve Function, ``solve(x0, ref, preview, plan, u_prev) -> (u0,
plan_out, status, info)``, as ``segway_controller_step``; the plan helpers ``shift`` and ``initial`` and the
first-sample solver ``first`` as ``segway_<name>``; and the closed loop's own sample (``sample.Loop``, the
NMPC as ``nmpc.controller.nmpc_controller``: preview, warm start, solve, the fallback rule, the plant's RK4 on
the switching contact, the guards) with the road and the run's parameters embedded, ``(z, k) -> (z_next, y)``:
z the loop state (``sample`` module notes), ``y = [x (6), u (2), solve status, fallback, objective, kkt, SQP
and QP iterations]``. The C loop is the Python run, fallbacks included.

The controller object is read through a narrow protocol: ``solve``, ``shift``, ``initial``, ``first``
(Functions), ``dt``, ``horizon``, ``n_sub``, ``n_plan``, ``limits``, ``K``, ``preview_times()`` and
``problem`` (``segway_ocp.nmpc.NMPC``).
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from ..controllers import Run
from ..loop import road_table
from ..model import n_state
from ..road import Road
from .codegen import ExportMeta, export_c

__all__ = ["export_nmpc", "nmpc_loop_function", "source_functions", "PREVIEW_DOC"]

PREVIEW_DOC = (
    "road preview [2 x M]: row 0 the road height yr [m], row 1 its slope yr' = d yr / ds [-], sampled along the "
    "reference path s_i = x0[0] + v t_i at t_i = i SEGWAY_PREVIEW_DT, i = 0 .. M - 1 (M = SEGWAY_N_PREVIEW = "
    "2 N n_sub + 1: the half-step grid of the RK4 stages over the horizon, t_{M-1} = N dt); v = ref[1]. The "
    "heights are those of the road under the wheel's reference path, with the same origin of s as x[0].")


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


def nmpc_loop_function(nm, road: Road, speed: float, *, x0=None, plant_dt: float = 1e-3, compute_delay: int = 0,
                       sensing=None, seed: int = 0, samples: int = 1):
    """(``nmpc_loop(z, k) -> (z_next, y)``, z0): the closed loop's sample (module notes) on ``road`` at the
    reference ``speed`` [m/s] from ``x0`` (default ``start_state(speed)``), the plant's RK4 step ``plant_dt`` [s],
    the input applied ``compute_delay`` samples (0 or 1) after the state it is computed from; ``sensing``: the
    EKF in the loop, the run's noise of ``seed`` over ``samples`` samples embedded."""
    from ..nmpc.closed_loop import nmpc_loop  # noqa: PLC0415 - the NMPC package imports this one

    tab = road_table([road])
    loop = nmpc_loop(nm, tab.capacity, plant_dt, jit=False, sensing=sensing)  # generated, not this process's
    run = Run(speed=float(speed), start=x0, seed=int(seed))
    return (loop.export_function(tab, run, name="nmpc_loop", delay=int(compute_delay), samples=samples),
            loop.start(run))


def _docs(nm) -> dict:
    N, nw, nx, npl = nm.horizon, nm.n_plan, nm.nx, n_state(nm.problem)  # predicted, plant states
    plan = (f"plan [{nw}]: states x_0..x_N ({nx} x {N + 1}, column-major: x_j at {nx} j) then inputs "
            f"u_0..u_{{N-1}} (2 x {N}, at {nx * (N + 1)} + 2 j) [SI]")
    slip = nx > 6
    return {"x0": "measured state [x, y, theta, xdot, ydot, thetadot" + (", omega" if slip else "") +
                  "] (m, m, rad, m/s, m/s, rad/s" + (", rad/s: the wheel's spin rate" if slip else "") + ")",
            "ref": "[s_ref, v]: reference position now [m] and speed [m/s]; x_ref(t) = [s_ref + v t, 0, 0, v, 0, 0"
                   + (", v / r" if slip else "") + "]",
            "preview": PREVIEW_DOC,
            "plan": "warm start aligned to now: segway_shift(previous plan_out) (segway_initial at the first "
                    "sample); " + plan,
            "u_prev": "input applied over the previous sample [N m] (zeros at the first)",
            "u0": "input to apply now [tau, tau_w] [N m]",
            "plan_out": "the new plan; " + plan,
            "status": "0 solved (the QP's KKT residual below its tolerance); otherwise failed (segway_ocp's "
                      "SolveStatus: 1 iteration cap, 2 QP not converged, 3 non-finite): apply a fallback (e.g. "
                      "u = clip(-K (x - x_ref)) with SEGWAY_K)",
            "info": "[objective, max |QP step u| / limit, projected-gradient norm, SQP iterations]",
            "objective": "objective at the linearisation point [-]",
            "kkt": "KKT residual of the last QP [-]",
            "sqp_iterations": "SQP iterations taken [-]", "qp_iterations": "QP iterations taken [-]",
            "step_inf": "max |step| of the last SQP iteration [SI]",
            "z": f"loop state [x ({npl}), alive, u_last (2), u_pending (2), plan ({nw}), has_plan, streak]",
            "k": "sample index; t = k SEGWAY_DT", "z_next": "z one sample later",
            "y": f"[x_k ({npl}), u_k (2), solve status, fallback (0 the solve, 1 the shifted plan, 2 the DLQR), "
                 "objective, kkt, SQP iterations, QP iterations]: the state at the sample, the input applied, "
                 "how the solve went"}


def export_nmpc(nm, out_dir, *, road: Road, speed: float, x0=None, duration: float = 5.0,
                plant_dt: float = 1e-3, compute_delay: int = 0, reference=None, sensing=None, seed: int = 0) -> Path:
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
    compute_delay : {0, 1}
        Samples between the state an input is computed from and the sample it is applied in (as the run's).
    reference : (n, 2) array, optional
        The inputs [N m] the Python run of this loop applied (``SimResult.u[:, :n].T``): ``make run`` prints
        the C loop's agreement with them (``codegen.export_c``).
    sensing, seed : sensors.Sensing or None, int
        The loop's NMPC acts on the EKF's estimate and the scan (exported with it), the run's noise of ``seed``.

    Returns
    -------
    Path
        ``out_dir``.
    """
    if getattr(nm, "mode", "rti") == "ipopt":
        raise ValueError("mode = 'ipopt' cannot be exported: IPOPT is not code-generated; use 'rti'")
    loop, z0 = nmpc_loop_function(nm, road, speed, x0=x0, plant_dt=plant_dt, compute_delay=compute_delay,
                                  sensing=sensing, seed=seed, samples=int(round(duration / nm.dt)))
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
        loop_doc=(f"One closed-loop sample on road {road.label!r} at {speed:g} m/s, the plant RK4 at "
                  f"{plant_dt:g} s, the fallbacks of the Python loop included."))
    return export_c(fns["solve"], out_dir, meta=meta, loop=loop, extra=extra, z0=z0,
                    samples=int(round(duration / nm.dt)), reference=reference, u_offset=n_state(nm.problem))
