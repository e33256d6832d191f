"""The runs of the stability sweeps and obstacle maps: a registered controller's closed loop and its records.

Every controller of the sweeps runs on its ``sample.Loop`` (``registry.loop``): the fixed-gain laws (``lqr``,
``pd``, ``open``: one compiled structure, each run's gains in its ``Run.c``) and the NMPC (``nmpc`` and
``nmpc-nopreview``: one compiled loop per DLQR design, the preview a flag of the run). The roads are data: a
``loop.RoadTable`` holds one column per road, every table of one capacity runs on the same compiled code.

Records: ``batch_records`` runs a batch and turns it into padded arrays (``run_records.Tracks``), the samples as
``sample.assemble`` gives each run (``tracks``) and, for a controller whose sample spans several plant steps (the
NMPC at 20 ms on a 1 ms plant), the plant at every step as the sample itself recorded it (``plant_tracks``:
``sample.PLANT_OUTPUTS``); ``run_records.batch_run_records`` computes all the records at once.
"""

from __future__ import annotations

import numpy as np

from .. import registry
from ..loop import RoadTable
from ..model import params
from ..assemble import estimator_stats
from ..sample import Loop, LoopBatch, scaled_road, tyre_force
from .run_records import Tracks, batch_run_records, run_health

__all__ = ["loop_for", "batch_records", "batch_health", "tracks", "plant_tracks"]


def loop_for(spec, capacity: int, speed: float) -> Loop:
    """The compiled loop of ``spec.controller`` (a ``registry`` name) at ``speed`` [m/s] for road tables of
    ``capacity``; ``spec.problem``, ``spec.dt`` [s] (the plant step) and ``spec.jit`` are read. A spec with
    ``perturb`` (``analysis.variation``) gets the loop that takes each run's plant parameters, one with
    ``sensing`` the loop whose controller acts on the EKF's estimate."""
    per_run = {}
    if getattr(spec, "perturb", ()):
        from .variation import loop_substeps  # noqa: PLC0415

        per_run = {"plant_parameters": True, "substeps": loop_substeps(spec.problem, spec.perturb, spec.dt)}
    return registry.loop(spec.controller, spec.problem, speed, capacity=capacity, plant_dt=spec.dt, jit=spec.jit,
                         record_steps=True, sensing=getattr(spec, "sensors", None), **per_run)


def _held(a: np.ndarray, m: np.ndarray, N: int) -> np.ndarray:
    """(runs, rows, >= N - 1) per-sample values -> (runs, rows, N): run i's column m_i holds its last value (zeros
    if it applied none), as ``SimResult`` holds the last input over the final state."""
    R, idx = a.shape[0], np.arange(a.shape[0])
    out = np.zeros((R, a.shape[1], N), a.dtype)
    out[:, :, :N - 1] = a[:, :, :N - 1]
    last = a[idx, :, np.maximum(m - 1, 0)]
    out[idx, :, m] = np.where((m > 0)[:, None], last, np.zeros_like(last))
    return out


def _end_road(tab: RoadTable, runs, xs: np.ndarray) -> np.ndarray:
    """(runs, 2) road height and slope of each run's own (scaled) road at positions xs (runs,) [m]."""
    return np.array([[float(rd.height(s)), float(rd.slope(s))]
                     for rd, s in ((scaled_road(tab, r), s) for r, s in zip(runs, xs))])


def tracks(loop: Loop, tab: RoadTable, b: LoopBatch) -> Tracks:
    """Every run of a batch as ``sample.assemble`` gives it, as padded arrays (``run_records.Tracks``)."""
    m = np.asarray(b.samples, int)
    N, idx, o = int(m.max()) + 1, np.arange(len(b.runs)), b.outputs
    x = b.x[:, :, :N]
    xe = x[idx, :, m]  # (runs, 6): each run's final state
    rd_end = _end_road(tab, b.runs, xe[:, 0])
    road = _held(o["road"], m, N)
    road[idx, :, m] = rd_end
    F_c = _held(o["F_c"], m, N)[:, 0]
    force = tyre_force(loop.problem, loop.contact, loop.smoothing)
    if any(r.plant is not None for r in b.runs):  # each run's own vehicle (a perturbed map)
        from ..model import contact_force  # noqa: PLC0415

        own = contact_force(loop.problem, loop.contact, smoothing=loop.smoothing, parametric=True)
        F_c[idx, m] = [float(force(xe[i], rd_end[i]) if r.plant is None else own(xe[i], rd_end[i], r.plant))
                       for i, r in zip(idx, b.runs)]
    else:
        F_c[idx, m] = [float(force(xe[i], rd_end[i])) for i in idx]
    return Tracks(x=x, u=_held(o["u"], m, N), road=road, F_c=F_c, saturated=_held(o["saturated"] > 0.5, m, N),
                  n=m + 1, dt=b.sample_time)


def plant_tracks(loop: Loop, res: Tracks, b: LoopBatch) -> Tracks:
    """The plant at every RK4 step of each run (lists of per-run arrays), from the sample's ``PLANT_OUTPUTS``."""
    q, o = loop.n_steps, b.outputs
    cols = [[], [], [], [], []]
    for i, n in enumerate(res.n):
        m = n - 1
        xs = o["x_steps"][i, :, :m].reshape(loop.nx, q * m, order="F")
        rd = o["road_steps"][i, :, :m].reshape(2, q * m, order="F")
        fc = o["F_c_steps"][i, :, :m].ravel(order="F")
        U = np.repeat(res.u[i, :, :m], q, axis=1)
        S = np.repeat(res.saturated[i, :, :m], q, axis=1)
        cols[0].append(np.hstack([res.x[i, :, :1], xs]))
        cols[1].append(np.hstack([U, res.u[i, :, m:m + 1]]))
        cols[2].append(np.hstack([rd, res.road[i, :, m:m + 1]]))
        cols[3].append(np.append(fc, res.F_c[i, m]))
        cols[4].append(np.hstack([S, res.saturated[i, :, m:m + 1]]))
    return Tracks(*cols, n=np.array([c.shape[-1] for c in cols[3]]), dt=loop.plant_dt)


def batch_records(spec, loop: Loop, tab: RoadTable, runs: list, duration: float,
                  progress=None) -> tuple[list[dict], LoopBatch]:
    """Run a batch of ``duration`` [s] on ``loop``; every run's ``RUN_VARIABLES`` record (and the batch).

    A controller sampled slower than the plant gets its comfort and DLC from the plant at every step
    (``plant_tracks``) for the runs that did not fall; a law's from its own samples (one plant step each).
    """
    b = loop.run(tab, runs, duration=duration, progress=progress, delay=getattr(spec, "compute_delay", 0))
    fell = np.array([st.stopped_early for st in b.status], bool)
    t_end = np.asarray(b.samples, int) * b.sample_time
    speed = np.array([r.speed for r in b.runs], float)
    res = tracks(loop, tab, b)
    health = batch_health(b)
    vehicles = None if all(r.plant is None for r in b.runs) else np.array([
        r.plant if r.plant is not None else params(loop.problem) for r in b.runs])
    if loop.n_steps == 1:
        recs = batch_run_records(spec, res, fell, t_end, speed, health=health, vehicles=vehicles)
    else:
        recs = batch_run_records(spec, res, fell, t_end, speed, plant_tracks(loop, res, b), ~fell, health=health,
                                 vehicles=vehicles)
    for i, r in enumerate(recs):  # the filter's figures (sensed), as each run's SimResult states them
        r.update(_estimator_record(b, i))
    return recs, b


def _estimator_record(b: LoopBatch, i: int) -> dict:
    """Run i's ``theta_estimate_rms_deg`` and ``nis_mean`` (``assemble.estimator_stats``); NaN ideal."""
    if "x_hat" not in b.outputs:
        return {"theta_estimate_rms_deg": np.nan, "nis_mean": np.nan}
    m = int(b.samples[i])
    st = estimator_stats(b.outputs["x_hat"][i][:, :m], b.x[i, :, :m], b.outputs["nis"][i][0, :m])
    return {k: np.nan if st[k] is None else st[k] for k in ("theta_estimate_rms_deg", "nis_mean")}


def batch_health(b: LoopBatch) -> list:
    """Every run's ``run_records.run_health``: its status and its solver figures from its counts (the NMPC's
    failures, fallbacks and iteration caps; 0 for a law)."""
    return [run_health(b.status[i], {**b.counts(i), "samples": int(b.samples[i])}) for i in range(len(b.runs))]
