"""The runs of the stability sweeps and obstacle maps on the compiled closed loop (``nmpc.compiled_loop``).

Every controller of the sweeps runs here: the fixed-gain laws (``lqr``, ``pd``, ``open``: one compiled
``controllers.linear_feedback`` structure, each run's gains in its ``Run.c``) and the NMPC (``nmpc`` and
``nmpc-nopreview``: one compiled loop per design speed, the preview a flag of the run). The roads are data: a
``loop.RoadTable`` holds one column per road, every table of one capacity runs on the same compiled code, so a
sweep compiles once per problem and controller set-up (the NMPC once per speed: its DLQR terminal cost and
fallback are designed at the run's speed), never per road, class or speed.

Records
-------
``law_result`` and ``nmpc_result`` turn one run of a ``LoopBatch`` into the ``SimResult`` that ``simulate`` and
``run_nmpc`` give for that run (same conventions: the final state's road and tyre force, the last input held,
saturation at the bound), so ``run_records.run_record`` summarises it unchanged. The NMPC's batch holds its
samples (50 Hz): its comfort and DLC come from the plant between the samples, ``replay``: every sample is
integrated again from the recorded state with its held input by the compiled loop's own plant (``loop.plant_sample``
reading the same road table), one step of ``dt`` at a time, in one compiled Function mapped over a block of
samples (``_casadi.compile_library``, cached on disk); the end of every sample is checked against the record.

``batch_records`` does not build those ``SimResult``: ``law_tracks`` and ``nmpc_tracks`` hold every run of the
batch in padded arrays (``run_records.Tracks``, the same values, each run's valid columns counted), and
``run_records.batch_run_records`` computes all the records at once (numpy along the time axis, one pass of the
body acceleration and of the weighting filters over the runs); the NMPC's replay stays per run (its road
column). ``law_result``, ``nmpc_result`` and ``replay`` stay for the obstacle maps and as the tests' reference.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .._casadi import BoundedCache, compile_library, dense_call, digest
from ..controllers import Controller, Run
from ..loop import NX, RoadTable, plant_sample, road_at
from ..model import contact_force, params
from ..nmpc.compiled_loop import CompiledLoop, LoopBatch, compiled_loop
from ..nmpc.ocp import NMPCOptions
from ..results import SimResult
from ..road import Road
from .run_records import _REPLAY_RTOL, Tracks, batch_run_records

__all__ = ["NMPC_CONTROLLERS", "loop_for", "law_result", "nmpc_result", "replay", "batch_records",
           "scaled_road", "prepare_replay", "REPLAY_BLOCK", "law_tracks", "nmpc_tracks"]

NMPC_CONTROLLERS = ("nmpc", "nmpc-nopreview")
REPLAY_BLOCK = 50  #: NMPC samples per call of the compiled replay
_REPLAYS = BoundedCache(4)
_CONTACT = BoundedCache(8)
_CONTACT_BLOCK = 1024  # states per call of the mapped tyre force of a batch's records


def loop_for(spec, capacity: int, speed: float, controller: Controller | None = None) -> CompiledLoop:
    """The compiled loop of ``spec.controller`` for road tables of ``capacity``.

    Parameters
    ----------
    spec : SweepSpec-like
        ``problem``, ``controller``, ``dt`` [s] (the plant step) and ``jit`` are read.
    capacity : int
        Rows of the road table (``RoadTable.capacity``).
    speed : float
        The NMPC's design speed [m/s] (its DLQR terminal cost and fallback); unused by a law.
    controller : Controller, optional
        The law (``lqr``, ``pd``, ``open``); the runs carry their own parameters ``c``.

    Returns
    -------
    CompiledLoop
    """
    if spec.controller in NMPC_CONTROLLERS:
        opts = NMPCOptions.from_problem(spec.problem, mode="rti", jit=spec.jit)
        return compiled_loop(spec.problem, spec.controller, roads=capacity, plant_dt=spec.dt,
                             design_speed=float(speed), options=opts, jit=spec.jit)
    return compiled_loop(spec.problem, controller, roads=capacity, plant_dt=spec.dt, jit=spec.jit)


def scaled_road(tab: RoadTable, run: Run) -> Road:
    """The road a run rides: its table road with heights and slopes times ``run.scale``."""
    rd = tab.roads[run.road]
    if run.scale == 1.0:
        return rd
    return Road(s=rd.s, heights=run.scale * rd.heights, slopes=run.scale * rd.slopes, label=rd.label, meta=rd.meta)


def _contact(problem, n: int | None = None):
    """``model.contact_force`` (switching), mapped over ``n`` states when given (cached)."""
    f = _CONTACT.get(digest("contact", params(problem)), lambda: contact_force(problem, "switching"))
    if n is None:
        return f
    return _CONTACT.get(digest("contact", params(problem), n), lambda: f.map(n))


def _config(loop: CompiledLoop, b: LoopBatch, run: Run, road: Road, duration: float) -> dict:
    cfg = {"integrator": "rk4", "dt_s": loop.plant_dt, "sample_s": b.sample_time, "duration_s": duration,
           "speed_m_s": run.speed, "speed_kmh": 3.6 * run.speed, "contact": "switching", "road_label": road.label,
           "problem": loop.problem.name, "controller": loop.name, "loop": "compiled", **run.config}
    if loop.nmpc is not None:
        cfg.update(horizon=loop.nmpc.horizon, mode=loop.nmpc.mode, preview=b.meta.get("preview"))
    return cfg


def _finish(loop, b, i, x, u, road, F_c, sat, duration, cfg) -> SimResult:
    status = b.status[i]
    t = np.arange(x.shape[1]) * b.sample_time
    n_planned = int(round(duration / b.sample_time))
    return SimResult(t=t, x=x, u=u, road=road, contact=F_c > 0, F_c=F_c, saturated=sat,
                     fell=status.stopped_early, t_end=float(t[-1]),
                     success=not status.stopped_early and x.shape[1] == n_planned + 1,
                     message=status.describe(float(t[-1]), loop.problem.limits.fall_angle_deg), config=cfg,
                     stats=dict(b.counts(i), samples=int(b.samples[i]), loop="compiled"), status=status)


def law_result(loop: CompiledLoop, tab: RoadTable, b: LoopBatch, i: int, duration: float) -> SimResult:
    """Run ``i`` of a law's batch (``duration`` [s] asked) as ``simulate`` gives it: every plant step, the road
    and tyre force at each state (the final one's evaluated here), the last input held over the final sample."""
    run, m = b.runs[i], int(b.samples[i])
    o = b.outputs
    x = b.x[i, :, :m + 1]
    road = scaled_road(tab, run)
    rd_end = np.array([float(road.height(x[0, -1])), float(road.slope(x[0, -1]))])
    F_end = float(_contact(loop.problem)(x[:, -1], rd_end))
    U, S = o["u"][i, :, :m], o["saturated"][i, :, :m] > 0.5
    last = (lambda a: a[:, -1:]) if m else (lambda a: np.zeros((a.shape[0], 1), a.dtype))
    return _finish(loop, b, i, x, np.hstack([U, last(U)]), np.hstack([o["road"][i, :, :m], rd_end[:, None]]),
                   np.append(o["F_c"][i, 0, :m], F_end), np.hstack([S, last(S)]), duration,
                   _config(loop, b, run, road, duration))


def nmpc_result(loop: CompiledLoop, tab: RoadTable, b: LoopBatch, i: int, duration: float) -> SimResult:
    """Run ``i`` of an NMPC batch (``duration`` [s] asked) as ``run_nmpc`` gives it: the samples (the state that
    fell included), the road and tyre force at each, the last input held."""
    run, m = b.runs[i], int(b.samples[i])
    x, U = b.x[i, :, :m + 1], b.u[i, :, :m]
    road = scaled_road(tab, run)
    rd = np.vstack([road.height(x[0]), road.slope(x[0])])
    F_c = np.asarray(_contact(loop.problem, m + 1)(x, rd)).ravel()
    u = np.hstack([U, U[:, -1:] if m else np.zeros((2, 1))])
    lim = np.asarray(loop.problem.limits.u_max, float)
    sat = np.abs(u) >= lim[:, None] * (1 - 1e-9)
    return _finish(loop, b, i, x, u, rd, F_c, sat, duration, _config(loop, b, run, road, duration))


def _replay_function(problem, dt: float, n_plant: int, cap: int, jit: bool):
    """``(x (6, B), u (2, B), table, grid, rd) -> (x, road, F_c) before each of the B n_plant steps, x_end``."""

    def build():
        step = plant_sample(problem, dt, 1, cap)
        X, U, T = ca.MX.sym("x", NX), ca.MX.sym("u", 2), ca.MX.sym("table", cap)
        G, R = ca.MX.sym("grid", 2), ca.MX.sym("rd", 2)
        road, fc = road_at(T, G, R), contact_force(problem, "switching")
        xs, rds, fcs, x = [], [], [], X
        for _ in range(n_plant):
            rd = road(x[0])
            xs.append(x)
            rds.append(rd)
            fcs.append(fc(x, rd))
            x = step(x, U, T, G, R)
        one = ca.Function("replay_sample", [X, U, T, G, R], [ca.horzcat(*xs), ca.horzcat(*rds), ca.horzcat(*fcs), x],
                          ["x", "u", "table", "grid", "rd"], ["x_steps", "road", "F_c", "x_end"])
        # the samples called one by one in one graph: each call gets the table by pointer (a map would copy a
        # shared input once per sample; see ``loop.unroll``)
        Xb, Ub = ca.MX.sym("x", NX, REPLAY_BLOCK), ca.MX.sym("u", 2, REPLAY_BLOCK)
        outs = [one(Xb[:, j], Ub[:, j], T, G, R) for j in range(REPLAY_BLOCK)]
        block = ca.Function("replay_block", [Xb, Ub, T, G, R], [ca.horzcat(*[o[i] for o in outs]) for i in range(4)],
                            ["x", "u", "table", "grid", "rd"], ["x_steps", "road", "F_c", "x_end"])
        (fn,), _ = compile_library([block], jit=jit, prefix="replay")
        return dense_call(fn)

    return _REPLAYS.get(digest("replay", params(problem), dt, n_plant, cap, jit), build)


def prepare_replay(spec, loop: CompiledLoop, capacity: int) -> None:
    """Build (compile or load) the replay of ``loop``'s runs on road tables of ``capacity``."""
    _replay_function(loop.problem, loop.plant_dt, int(round(loop.sample_time / loop.plant_dt)), capacity, spec.jit)


def _replay_arrays(spec, loop: CompiledLoop, tab: RoadTable, x: np.ndarray, u: np.ndarray, sat: np.ndarray,
                   run: Run):
    """``replay`` on a run's samples ``x`` (6, m + 1), inputs ``u`` (2, >= m), saturation ``sat`` (2, m + 1):
    (X, U, road, F_c, saturated) at every plant step, or None (see ``replay``)."""
    n_plant = int(round(loop.sample_time / loop.plant_dt))
    m = x.shape[1] - 1
    if m < 1:
        return None
    call = _replay_function(loop.problem, loop.plant_dt, n_plant, tab.capacity, spec.jit)
    col, rdv = tab.table[:, run.road], np.array([0.0, run.scale])
    parts = []
    for k in range(0, m, REPLAY_BLOCK):
        q = min(REPLAY_BLOCK, m - k)
        Xb, Ub = np.zeros((NX, REPLAY_BLOCK)), np.zeros((2, REPLAY_BLOCK))
        Xb[:, :q], Ub[:, :q] = x[:, k:k + q], u[:, k:k + q]
        out = call(Xb, Ub, col, tab.grid, rdv)
        parts.append([o[:, :q * n] for o, n in zip(out, (n_plant, n_plant, n_plant, 1))])
    xs, rd, fc, x_end = (np.hstack([p[j] for p in parts]) for j in range(4))
    tol = _REPLAY_RTOL * (1.0 + np.max(np.abs(x), axis=1, keepdims=True))
    if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(x_end)) and np.all(np.abs(x_end - x[:, 1:]) <= tol)):
        return None
    road = scaled_road(tab, run)
    xe = x_end[:, -1]
    rd_end = np.array([float(road.height(xe[0])), float(road.slope(xe[0]))])
    X = np.hstack([xs, xe[:, None]])
    F_c = np.append(fc[0], float(_contact(loop.problem)(xe, rd_end)))
    U = np.repeat(u[:, :m], n_plant, axis=1)
    S = np.hstack([np.repeat(sat[:, :m], n_plant, axis=1), sat[:, m - 1:m]])
    return X, np.hstack([U, U[:, -1:]]), np.hstack([rd, rd_end[:, None]]), F_c, S


def replay(spec, loop: CompiledLoop, tab: RoadTable, res: SimResult, run: Run) -> SimResult | None:
    """The plant of an NMPC run (``nmpc_result``) at its own step ``spec.dt`` between the samples.

    Returns
    -------
    SimResult or None
        Every plant step (states, held inputs, road, tyre force, saturation held per sample), or None if the
        end of some sample differs from the run's record by more than 1e-6 (1 + max |x|) per state.
    """
    got = _replay_arrays(spec, loop, tab, res.x, res.u, res.saturated, run)
    if got is None:
        return None
    X, U, rd, F_c, sat = got
    m = res.x.shape[1] - 1
    n_plant = int(round(loop.sample_time / loop.plant_dt))
    return SimResult(t=np.arange(X.shape[1]) * loop.plant_dt, x=X, u=U, road=rd, contact=F_c > 0, F_c=F_c,
                     saturated=sat, fell=False, t_end=float(m * n_plant * loop.plant_dt), success=True,
                     message="the plant between the NMPC's samples", config=dict(res.config, sample_s=loop.plant_dt),
                     stats={})


def _contact_columns(problem, x: np.ndarray, rd: np.ndarray) -> np.ndarray:
    """``model.contact_force`` (switching) at every column of x (6, n), rd (2, n): (n,) [N], in blocks of a map
    built once per problem (``_contact``)."""
    f = _contact(problem, _CONTACT_BLOCK)
    n = x.shape[1]
    out = np.empty(n)
    for k in range(0, n, _CONTACT_BLOCK):
        q = min(_CONTACT_BLOCK, n - k)
        Xb, Rb = np.zeros((NX, _CONTACT_BLOCK)), np.zeros((2, _CONTACT_BLOCK))
        Xb[:, :q], Rb[:, :q] = x[:, k:k + q], rd[:, k:k + q]
        out[k:k + q] = np.asarray(f(Xb, Rb)).ravel()[:q]
    return out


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


def law_tracks(loop: CompiledLoop, tab: RoadTable, b: LoopBatch) -> Tracks:
    """Every run of a law's batch as ``law_result`` gives it, as padded arrays (``run_records.Tracks``)."""
    m = np.asarray(b.samples, int)
    N, idx, o = int(m.max()) + 1, np.arange(len(b.runs)), b.outputs
    x = b.x[:, :, :N]
    xe = x[idx, :, m]  # (runs, 6): each run's final state
    rd_end = _end_road(tab, b.runs, xe[:, 0])
    road = _held(o["road"], m, N)
    road[idx, :, m] = rd_end
    F_c = _held(o["F_c"], m, N)[:, 0]
    F_c[idx, m] = _contact_columns(loop.problem, xe.T, rd_end.T)
    return Tracks(x=x, u=_held(o["u"], m, N), road=road, F_c=F_c, saturated=_held(o["saturated"] > 0.5, m, N),
                  n=m + 1, dt=b.sample_time)


def nmpc_tracks(loop: CompiledLoop, tab: RoadTable, b: LoopBatch) -> Tracks:
    """Every run of an NMPC batch as ``nmpc_result`` gives it, as padded arrays (``run_records.Tracks``)."""
    m = np.asarray(b.samples, int)
    N = int(m.max()) + 1
    x, u = b.x[:, :, :N], _held(b.u, m, N)
    road = np.zeros((len(b.runs), 2, N))
    for i, run in enumerate(b.runs):
        rd = scaled_road(tab, run)
        road[i, :, :m[i] + 1] = np.vstack([rd.height(x[i, 0, :m[i] + 1]), rd.slope(x[i, 0, :m[i] + 1])])
    valid = np.arange(N)[None, :] <= m[:, None]
    F_c = np.zeros((len(b.runs), N))
    F_c[valid] = _contact_columns(loop.problem, np.moveaxis(x, 1, 0)[:, valid], np.moveaxis(road, 1, 0)[:, valid])
    lim = np.asarray(loop.problem.limits.u_max, float)
    sat = np.abs(u) >= lim[None, :, None] * (1 - 1e-9)
    return Tracks(x=x, u=u, road=road, F_c=F_c, saturated=sat, n=m + 1, dt=b.sample_time)


def _nmpc_plant(spec, loop: CompiledLoop, tab: RoadTable, b: LoopBatch, res: Tracks, fell: np.ndarray):
    """The replayed plant of every NMPC run that did not fall (``Tracks`` of per-run arrays, not copied into one
    padded array; one zero column for the other runs) and whether its replay matched."""
    got = [None if fell[i] else _replay_arrays(spec, loop, tab, res.x[i, :, :n], res.u[i, :, :n],
                                               res.saturated[i, :, :n], run)
           for i, (run, n) in enumerate(zip(b.runs, res.n))]
    ok = np.array([g is not None for g in got])
    empty = (np.zeros((NX, 1)), np.zeros((2, 1)), np.zeros((2, 1)), np.zeros(1), np.zeros((2, 1), bool))
    cols = [[empty[j] if g is None else g[j] for g in got] for j in range(5)]
    n = np.array([c.shape[-1] for c in cols[3]])
    return Tracks(*cols, n=n, dt=loop.plant_dt), ok


def batch_records(spec, loop: CompiledLoop, tab: RoadTable, runs: list, duration: float,
                  progress=None) -> tuple[list[dict], LoopBatch]:
    """Run a batch of ``duration`` [s] on ``loop``; every run's ``RUN_VARIABLES`` record (and the batch).

    NMPC runs that did not fall get their comfort and DLC from ``replay`` (``ComfortStatus.REPLAY_MISMATCH``
    if the replay is not the run); the laws' from their own steps.
    """
    preview = spec.controller == "nmpc" if loop.kind == "nmpc" else None
    b = loop.run(tab, runs, duration=duration, preview=preview, progress=progress)
    fell = np.array([st.stopped_early for st in b.status], bool)
    t_end = np.asarray(b.samples, int) * b.sample_time
    speed = np.array([r.speed for r in b.runs], float)
    if loop.kind != "nmpc":
        return batch_run_records(spec, law_tracks(loop, tab, b), fell, t_end, speed), b
    res = nmpc_tracks(loop, tab, b)
    plant, ok = _nmpc_plant(spec, loop, tab, b, res, fell)
    return batch_run_records(spec, res, fell, t_end, speed, plant, ok), b
