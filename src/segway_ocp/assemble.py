"""One assembler: any closed-loop driver's arrays of a run as a ``SimResult`` (``sample.Loop``'s batches).

The states after each sample (the start first), the inputs applied, the road and tyre force at each sample's
start (the final state's evaluated here), the last input held over the final state, the run's status and
counts, ``success`` (``results.run_success``; the reasons it is false in the message), and ``config``: what was
run.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._casadi import BoundedCache, digest
from .model import contact_force, params
from .problem import Problem
from .results import SimResult, run_success
from .road import Road

__all__ = ["assemble", "run_config", "scaled_road", "tyre_force", "estimator_stats"]

_OWN = ("x", "u", "road", "F_c", "run_status", "saturated", "bad_u")  # the sample's common outputs


_FORCES = BoundedCache(4)


def tyre_force(problem: Problem, contact: str = "switching", smoothing=None):
    """``model.contact_force`` of the plant's law (``smoothing`` [-] of the smooth law; built once per problem
    and law)."""
    return _FORCES.get(digest(params(problem), problem.contact, contact, smoothing),
                       lambda: contact_force(problem, contact, smoothing=smoothing))


def estimator_stats(x_hat: np.ndarray, x: np.ndarray, nis: np.ndarray) -> dict:
    """A run's filter figures: the RMS estimation error of the pitch [deg] and pitch rate [deg/s] and the mean NIS
    with the share of samples beyond the chi-square 95 % quantile of 4 degrees of freedom (9.488)."""
    if nis.size == 0:
        return {"theta_estimate_rms_deg": None, "thetadot_estimate_rms_deg_s": None, "nis_mean": None,
                "nis_above_95": None}
    e = x_hat - x
    return {"theta_estimate_rms_deg": float(np.degrees(np.sqrt(np.mean(e[2] ** 2)))),
            "thetadot_estimate_rms_deg_s": float(np.degrees(np.sqrt(np.mean(e[5] ** 2)))),
            "nis_mean": float(np.mean(nis)), "nis_above_95": float(np.mean(nis > 9.488))}


def scaled_road(tab, run) -> Road:
    """The road a run rides: its table road with heights and slopes times ``run.scale``."""
    rd = tab.roads[run.road]
    if run.scale == 1.0:
        return rd
    return Road(s=rd.s, heights=run.scale * rd.heights, slopes=run.scale * rd.slopes, label=rd.label, meta=rd.meta)


def run_config(loop, b, run, road: Road, duration: float) -> dict:
    """The ``config`` of a run's result (``duration`` [s] asked): what was run."""
    cfg = {"integrator": "rk4", "dt_s": loop.plant_dt, "sample_s": b.sample_time, "duration_s": duration,
           "speed_m_s": run.speed, "speed_kmh": 3.6 * run.speed, "contact": loop.contact,
           "smoothing": loop.smoothing, "road_label": road.label, "problem": loop.problem.name,
           "controller": loop.name, "compute_delay": b.meta.get("delay", 0), **loop.controller.meta, **run.config}
    if getattr(loop, "estimator", None) is not None:
        sens = loop.estimator.sensing
        cfg.update(sensing=sens.name, sensing_set=dataclasses.asdict(sens), noise_seed=run.seed)
    if "preview" in loop.controller.meta:
        cfg["preview"] = b.meta.get("preview")
    return cfg


def assemble(loop, tab, b, i: int, duration: float, config: dict | None = None,
             stats: dict | None = None) -> SimResult:
    """Run ``i`` of a ``sample.LoopBatch`` of ``loop`` on the road table ``tab`` (``duration`` [s] asked) as a
    ``SimResult`` (module notes); ``config`` and ``stats`` add entries."""
    problem, run, m = loop.problem, b.runs[i], int(b.samples[i])
    o = {k: v[i, :, :m] for k, v in b.outputs.items()}
    x = b.x[i, :, :m + 1]
    road = scaled_road(tab, run)
    rd_end = np.array([float(road.height(x[0, -1])), float(road.slope(x[0, -1]))])
    F_end = float(tyre_force(problem, loop.contact, loop.smoothing)(x[:, -1], rd_end))

    def held(a):
        return np.hstack([a, a[:, -1:] if m else np.zeros((a.shape[0], 1), a.dtype)])

    u, sat = held(o["u"]), held(o["saturated"] > 0.5)
    rd = np.hstack([o["road"], rd_end[:, None]])
    F_c = np.append(o["F_c"][0], F_end)
    # the smooth law never reaches exactly zero force: there contact means a compressed tyre
    contact = F_c > 0 if loop.contact == "switching" else rd[0] - x[1] + problem.vehicle.static_deflection > 0
    status = b.status[i]
    t = np.arange(m + 1) * b.sample_time
    n_planned = int(round(duration / b.sample_time))
    st = {**b.counts(i), "compiled": loop.compiled, "build_s": loop.build_s, "samples": m,
          "batch_wall_s": b.wall_s, "batch_runs": len(b.runs), **(stats or {})}
    extra = {k: v[0] for k, v in o.items() if v.shape[0] == 1 and k not in _OWN}
    if "x_hat" in o:  # the filter's estimate after its correction at each sample, beside the state it estimates
        extra["x_hat"] = o["x_hat"]
        st.update(estimator_stats(o["x_hat"], x[:, :m], o["nis"][0]))
    if b.step_ms is not None:
        extra["step_ms"] = b.step_ms[i, :m]
    cfg = dict(run_config(loop, b, run, road, duration), **(config or {}))
    ok, why = run_success(status, m == n_planned, st)
    message = status.describe(float(t[-1]), problem.limits.fall_angle_deg)
    extra_why = [w for w in why if w != status.word]
    if extra_why:
        message += "; not a success: " + ", ".join(extra_why)
    return SimResult(t=t, x=x, u=u, road=rd, contact=contact, F_c=F_c, saturated=sat, fell=status.stopped_early,
                     t_end=float(t[-1]), success=ok, message=message, config=cfg, stats=st, status=status,
                     extra=extra)
