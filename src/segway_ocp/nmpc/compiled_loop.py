"""The closed loop as one compiled CasADi Function for every controller, with the roads as data.

One *sample* Function holds the controller (the NMPC's RTI step with its road preview read from the road
table, or a ``controllers.Controller`` law such as the LQR or PD) and the plant's RK4 steps (switching contact,
the road read from the same table). Samples are chained into a *chunk* (calls unrolled in two levels, so the
road table is passed by pointer, never copied per sample: a ``mapaccum`` would repeat a non-accumulated input
once per sample), the chunk is generated into one C library with the NMPC's solver (``_casadi.compile_entries``,
cached on disk between processes) and called per run through its C entry point on threads (``loop.run_chunks``:
each run reads its road's table column in place, outputs are written in place, nothing is copied per call).
The Python loop runs over chunks only.

Roads as data: the Hermite coefficients c0..c3 of every road (``Road.coefficients``) stacked into one table of
a fixed capacity (a power of two, zero padded; each run gets its road's column) plus the grid [n, ds]; a run
names its road by index and a height scale ``a``. One compile serves every road of that capacity (per problem,
controller set-up, horizon and sample time).

Recorded inside the loop as named per-sample outputs: the run status (``results.RunStatus``; -1 once
stopped), the solve status (``SolveStatus``; a fault injected by the caller is ``INJECTED``), the fallback
(``Fallback``: the shifted plan while safe, else the DLQR input) and the solver's objective, KKT residual and
iteration counts. Overruns cannot be timed inside one compiled call: the time per sample reported is the
wall time of the batch over its samples (``stats["solve_ms_per_sample"]``); per-step timing and
``mode="ipopt"`` stay with the Python loop (``run_nmpc``), the reference this loop matches to rounding.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .._casadi import BoundedCache, compile_entries, digest, usable_cores
from ..controllers import Controller, Run, as_run
from ..loop import LAW_BLOCK, LAW_OUTPUTS, STATE, STOP, ChunkBatch, RoadTable, guards, law_chunk, locate, \
    plant_sample, road_table, run_chunks, spline, unroll
from ..model import contact_force, params
from ..problem import Problem
from ..results import RunStatus, SimResult
from ..road import Road
from .build import NMPC, build_nmpc
from .ocp import NU, NX, NMPCOptions
from .status import Fallback, SolveStatus

__all__ = ["RoadTable", "road_table", "CompiledLoop", "LoopBatch", "compiled_loop", "LOOP_CONTROLLERS",
           "NMPC_OUTPUTS", "LAW_OUTPUTS"]

LOOP_CONTROLLERS = ("nmpc", "nmpc-nopreview")  #: named controllers; any ``Controller`` is accepted too
NMPC_OUTPUTS = ("x", "u", "run_status", "solve_status", "fallback", "objective", "kkt", "sqp_iterations",
                "qp_iterations")
_LOOPS = BoundedCache(6)


def _preview(nm: NMPC, cap: int) -> ca.Function:
    """``preview(x_pos, run, table, grid) -> (2, n_preview)``: ``NMPC.preview`` on the table; with the flag 0
    the road ahead flat at the height under the wheel now (zero slope), as ``run_nmpc(preview=False)``."""
    xp, run, grid = ca.SX.sym("x_pos"), ca.SX.sym("run", 4), ca.SX.sym("grid", 2)
    s = xp + run[0] * ca.DM(nm.preview_times()).T
    idx, t = locate(s, grid, run[2])
    loc = ca.Function("preview_locate", [xp, run, grid], [idx, t])
    c, tt = ca.SX.sym("c", 4, nm.n_preview), ca.SX.sym("t", 1, nm.n_preview)
    full = spline(c, tt, grid[1], run[1])
    flat = ca.vertcat(ca.repmat(full[0, 0], 1, nm.n_preview), ca.SX.zeros(1, nm.n_preview))
    pv = ca.if_else(run[3] > 0.5, full, flat)
    spl = ca.Function("preview_spline", [c, tt, run, grid], [pv])
    Xp, R, T, G = ca.MX.sym("x_pos"), ca.MX.sym("run", 4), ca.MX.sym("table", cap), ca.MX.sym("grid", 2)
    idx, t = loc(Xp, R, G)
    return ca.Function("preview", [Xp, R, T, G], [spl(ca.reshape(T[idx], 4, nm.n_preview), t, R, G)])


def _solver_switch(nm: NMPC) -> ca.Function:
    """``solve(index, x0, ref, preview, plan, u_prev)``: 0 the RTI step, 1 the first (converged), else idle."""
    fns = nm.extra["functions"]
    rti = fns.get("nmpc_rti", fns.get("nmpc_converged"))
    first = fns.get("nmpc_first", rti)
    syms = [ca.MX.sym(rti.name_in(i), rti.sparsity_in(i)) for i in range(rti.n_in())]
    idle_outs = [ca.MX.zeros(rti.sparsity_out(i)) for i in range(rti.n_out())]
    idle_outs[1] = syms[3]
    idle = ca.Function("nmpc_idle", syms, idle_outs, rti.name_in(), rti.name_out())
    return ca.Function.conditional("nmpc_solve", [rti, first], idle)


def _guess_switch(nm: NMPC) -> ca.Function:
    """``guess(has_plan, plan, x0, ref, preview)``: the DLQR rollout (0) or the shifted plan (1)."""
    fns = nm.extra["functions"]
    plan, x0 = ca.MX.sym("plan", nm.n_plan), ca.MX.sym("x0", NX)
    ref, pv = ca.MX.sym("ref", 2), ca.MX.sym("preview", 2, nm.n_preview)
    init = ca.Function("guess_initial", [plan, x0, ref, pv], [fns["initial"](x0, ref, pv)])
    shift = ca.Function("guess_shift", [plan, x0, ref, pv], [fns["shift"](plan, ref, pv)])
    return ca.Function.conditional("nmpc_guess", [init], shift)


def _nmpc_control(nm: NMPC, z, k, fault, pv, ref):
    """The controller half of an NMPC sample (``closed_loop._controller_step`` without timing)."""
    npl = nm.n_plan
    x, alive, plan = z[:NX], z[NX], z[NX + 1:NX + 1 + npl]
    has, streak, u_prev = z[NX + 1 + npl], z[NX + 2 + npl], z[NX + 3 + npl:]
    guess = _guess_switch(nm)(has, plan, x, ref, pv)
    index = ca.if_else(alive < 0.5, 2, k < 0.5)
    u0, plan_out, status, obj, kkt, sqp_it, qp_it, _ = _solver_switch(nm)(index, x, ref, pv, guess, u_prev)
    status = ca.if_else(fault > 0.5, int(SolveStatus.INJECTED), status)
    finite = ca.logic_and(ca.sum1(ca.fabs(u0)) < ca.inf, ca.sum1(ca.fabs(plan_out)) < ca.inf)
    status = ca.if_else(ca.logic_and(status == int(SolveStatus.SUCCESS), ca.logic_not(finite)),
                        int(SolveStatus.NONFINITE), status)
    ok = status == int(SolveStatus.SUCCESS)
    lim = ca.DM(nm.limits)
    x_plan = guess[:NX]
    close = 1
    for i, tol in enumerate(nm.options.replay_tol):
        close = ca.logic_and(close, ca.fabs(x[i] - x_plan[i]) <= tol)
    replay = ca.logic_and(ca.logic_and(has > 0.5, streak < nm.options.replay_samples), close)
    xr = ca.vertcat(ref[0], 0, 0, ref[1], 0, 0)
    u_lqr = ca.fmin(ca.fmax(-ca.mtimes(ca.DM(nm.K), x - xr), -lim), lim)
    u_plan = guess[NX * (nm.horizon + 1):NX * (nm.horizon + 1) + NU]
    u = ca.if_else(ok, ca.fmin(ca.fmax(u0, -lim), lim), ca.if_else(replay, u_plan, u_lqr))
    fb = ca.if_else(ok, int(Fallback.NONE), ca.if_else(replay, int(Fallback.PLAN), int(Fallback.LQR)))
    new_plan = ca.if_else(ok, plan_out, guess)
    new_has = ca.logic_or(ok, replay)
    new_streak = ca.if_else(ok, 0, streak + 1)
    injected = fault > 0.5
    rec = [ca.if_else(injected, np.nan, v) for v in (obj, kkt, sqp_it, qp_it)]
    return u, status, fb, (new_plan, new_has, new_streak), rec


def _nmpc_sample(nm: NMPC, plant_dt: float, cap: int) -> ca.Function:
    """The NMPC closed-loop sample: z = [x, alive, plan, has_plan, streak, u_prev]; run = [v, a, j, flag]."""
    n_steps = int(round(nm.dt / plant_dt))
    plant = plant_sample(nm.problem, plant_dt, n_steps, cap)
    nz = NX + 3 + nm.n_plan + NU
    z, k, fault, run = ca.MX.sym("z", nz), ca.MX.sym("k"), ca.MX.sym("fault"), ca.MX.sym("run", 4)
    c, T, G = ca.MX.sym("c", 1), ca.MX.sym("table", cap), ca.MX.sym("grid", 2)
    x, alive = z[:NX], z[NX]
    v = run[0]
    ref = ca.vertcat(v * k * nm.dt, v)
    pv = _preview(nm, cap)(x[0], run, T, G)
    u, sstat, fb, (plan, has, streak), rec = _nmpc_control(nm, z, k, fault, pv, ref)
    xn = plant(x, u, T, G, ca.vertcat(run[2], run[1]))
    finite, upright, status = guards(xn, alive, nm.problem.limits.fall_angle)
    live = ca.logic_and(alive > 0.5, finite)
    x_rec = ca.if_else(live, xn, x)
    zn = ca.vertcat(x_rec, ca.logic_and(live, upright), ca.if_else(live, plan, z[NX + 1:NX + 1 + nm.n_plan]),
                    ca.if_else(live, has, z[NX + 1 + nm.n_plan]), ca.if_else(live, streak, z[NX + 2 + nm.n_plan]),
                    ca.if_else(live, u, z[NX + 3 + nm.n_plan:]))
    active = alive > 0.5
    outs = [zn, x_rec, u, status, ca.if_else(active, sstat, -1), ca.if_else(active, fb, -1), *rec]
    return ca.Function("nmpc_sample", [z, k, fault, run, c, T, G], outs,
                       ["z", "k", "fault", "run", "c", "table", "grid"], ["z_next", *NMPC_OUTPUTS])


# ----------------------------------------------------------------------------------------------------------------
# the compiled loop and its runs

@dataclass(frozen=True, eq=False)
class LoopBatch:
    """The raw outputs of one batch of runs (arrays indexed [run, row, sample]).

    Attributes
    ----------
    x : ndarray (runs, 6, samples + 1)
        States after each sample (column 0 the start) [SI]; frozen after a run stopped.
    u : ndarray (runs, 2, samples)
        Inputs applied [N m].
    outputs : dict
        Every named per-sample output (``NMPC_OUTPUTS`` or ``LAW_OUTPUTS``), (runs, rows, samples).
    samples : ndarray (runs,)
        Valid samples per run (up to the first that fell or diverged, that one included).
    status : list of RunStatus
        How each run ended.
    wall_s : float
        Wall time of the batch (after the build) [s].
    """

    x: np.ndarray
    u: np.ndarray
    outputs: dict
    samples: np.ndarray
    status: list
    wall_s: float
    sample_time: float
    runs: tuple = ()
    meta: dict = field(default_factory=dict)

    @property
    def simulated_s(self) -> float:
        """Simulated closed-loop time of all runs, up to each run's end [s]."""
        return float(np.sum(self.samples) * self.sample_time)

    def counts(self, i: int) -> dict:
        """Run i's counts: fallbacks (plan, DLQR), solver failures, statuses by name (NMPC), bad inputs (laws)."""
        m = int(self.samples[i])
        o = {k: v[i, :, :m] for k, v in self.outputs.items()}
        if "fallback" in o:
            fb, st = o["fallback"][0], o["solve_status"][0]
            return {"fallback_plan": int(np.sum(fb == int(Fallback.PLAN))),
                    "fallback_lqr": int(np.sum(fb == int(Fallback.LQR))),
                    "fallbacks": int(np.sum(fb > 0)), "solver_failures": int(np.sum(st != int(SolveStatus.SUCCESS))),
                    "statuses": {s.name: int(np.sum(st == int(s))) for s in SolveStatus}}
        return {"controller_bad_outputs": int(np.sum(o["bad_u"] > 0.5))}


@dataclass(frozen=True, eq=False)
class CompiledLoop:
    """A compiled closed loop: one controller set-up on the plant, for any roads of one table capacity.

    Build with ``compiled_loop``; call ``run`` (raw arrays) or ``results`` (``SimResult`` per run).
    """

    problem: Problem
    name: str
    kind: str  # "nmpc" or "law"
    chunk: ca.Function
    chunk_samples: int
    sample_time: float
    plant_dt: float
    capacity: int
    compiled: bool
    build_s: float
    nmpc: NMPC | None = None
    controller: Controller | None = None
    preview: bool = True
    entry: object = None  #: the chunk's ``_casadi.CEntry`` (None: not compiled, called through CasADi)

    def _start(self, runs: list[Run], preview: bool):
        """Per-run rows (runs, .): loop state, [v, a, j, flag] and controller parameters."""
        nr = len(runs)
        nz = self.chunk.size1_in(0)
        Z, R = np.zeros((nr, nz)), np.zeros((nr, 4))
        C = np.zeros((nr, self.chunk.size1_in(4)))
        for i, r in enumerate(runs):
            Z[i, :NX], Z[i, NX] = r.x0, 1.0
            R[i] = [r.speed, r.scale, 0.0, float(preview)]  # the run's own table column: index 0
            if self.controller is not None and self.controller.c.size:
                C[i] = self.controller.c if r.c is None else r.c
        return Z, R, C

    def run(self, roads, runs, *, duration: float, preview: bool | None = None, faults=None,
            progress=None, group: int | None = None, threads: int | None = None) -> LoopBatch:
        """Run a batch: every run on its road (``Run.road`` index into ``roads``, scaled by ``Run.scale``).

        Parameters
        ----------
        roads : RoadTable or sequence of Road
            Roads on one grid (``road_table``); build the table once to reuse it across batches.
        runs : sequence of Run
            Speed [m/s] (reference and start), tilt [rad], road index, scale, controller parameters ``c``.
        duration : float
            Simulated time of every run [s].
        preview : bool, optional
            NMPC only: False assumes the road ahead flat (default: this loop's ``preview``).
        faults : array (runs, samples) of 0/1, optional
            NMPC only: samples whose solve is declared failed (``SolveStatus.INJECTED``).
        progress : callable, optional
            Called with the simulated time [s] after each chunk.
        group : int, optional
            Runs per evaluation (default: all at once; nothing per run is copied, so grouping saves nothing
            but is kept for old callers): the groups' outputs are joined in order.
        threads : int, optional
            Threads the runs are split over (default: the usable cores); each run reads its road's table
            column in place (no copies).

        Returns
        -------
        LoopBatch
        """
        runs = list(runs)
        tab = roads if isinstance(roads, RoadTable) else road_table(roads)
        if tab.capacity != self.capacity:
            raise ValueError(f"the road table has capacity {tab.capacity}; this loop was built for "
                             f"{self.capacity} (build it with compiled_loop(..., roads=...))")
        runs = [as_run(r) for r in runs]
        if not runs:
            raise ValueError("runs is empty; expected at least one run")
        if max(r.road for r in runs) >= len(tab.roads):
            raise ValueError(f"a run names road {max(r.road for r in runs)}; only {len(tab.roads)} roads given")
        if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration = {duration!r} is not allowed; expected a number > 0 [s]")
        n = max(1, int(round(duration / self.sample_time)))
        nr, m = len(runs), self.chunk_samples
        n_chunks = -(-n // m)
        F = np.zeros((nr, n_chunks * m))
        if faults is not None:
            fa = np.asarray(faults, float)
            F[:, :min(n, fa.shape[1])] = fa[:, :n]
        preview = self.preview if preview is None else bool(preview)
        Z, R, C = self._start(runs, preview)
        names = NMPC_OUTPUTS if self.kind == "nmpc" else LAW_OUTPUTS
        fills = tuple(STATE if k == "x" else STOP if k in ("run_status", "solve_status", "fallback") else 0.0
                      for k in names)
        # each run reads its road's column of the table in place (F order: a column is contiguous)
        cols = [np.ascontiguousarray(tab.table[:, r.road], dtype=float) for r in runs]
        batch = ChunkBatch(z=Z, run=R, c=C, faults=F, columns=cols, grid=tab.grid)
        tick = None if progress is None else (lambda q: progress(min(n, (q + 1) * m) * self.sample_time))
        if threads is not None and not (isinstance(threads, int) and threads >= 1):
            raise ValueError(f"threads = {threads!r} is not allowed; expected an integer >= 1")
        if group is not None and not (isinstance(group, int) and group >= 1):
            raise ValueError(f"group = {group!r} is not allowed; expected an integer >= 1 (runs per evaluation)")
        size = nr if group is None else group
        wall0 = time.perf_counter()
        parts = [run_chunks(self.chunk, self.entry, _rows(batch, g), n_chunks, fills, progress=tick,
                            threads=usable_cores() if threads is None else threads)[1]
                 for g in (slice(i, i + size) for i in range(0, nr, size))]
        raw = parts[0] if len(parts) == 1 else [np.concatenate(o, axis=0) for o in zip(*parts)]
        wall = time.perf_counter() - wall0
        x = raw[0].transpose(0, 2, 1)[:, :NX, :n + 1]  # sample 0: the start state
        outs = {k: o.transpose(0, 2, 1)[:, :, 1:n + 1] for k, o in zip(names, raw)}
        b = self._batch(outs, x, n, wall, tuple(runs))
        b.meta["preview"] = preview if self.kind == "nmpc" else None
        return b

    def _batch(self, outs: dict, x, n: int, wall: float, runs: tuple) -> LoopBatch:
        st = outs["run_status"][:, 0, :]
        samples, status = np.zeros(len(runs), int), []
        for i in range(len(runs)):
            bad = np.flatnonzero(st[i] > 0)
            status.append(RunStatus(int(st[i, bad[0]])) if bad.size else RunStatus.COMPLETED)
            # run_nmpc keeps the state that fell (not one that diverged); simulate keeps neither
            keep = self.kind == "nmpc" and status[-1] is RunStatus.FELL
            samples[i] = bad[0] + int(keep) if bad.size else n
        return LoopBatch(x=x, u=outs["u"], outputs=outs, samples=samples, status=status, wall_s=wall,
                         sample_time=self.sample_time, runs=runs,
                         meta={"controller": self.name, "compiled": self.compiled, "build_s": self.build_s})

    def results(self, roads, runs, *, duration: float, **kw) -> list[SimResult]:
        """``run`` (``duration`` [s], the same arguments) as one ``SimResult`` per run (as ``run_nmpc`` gives)."""
        tab = roads if isinstance(roads, RoadTable) else road_table(roads)
        b = self.run(tab, runs, duration=duration, **kw)
        return [_result(self, tab, b, i, duration) for i in range(len(b.runs))]


def _rows(b: ChunkBatch, g: slice) -> ChunkBatch:
    """The runs ``g`` of a batch (views: no copies)."""
    return ChunkBatch(z=b.z[g], run=b.run[g], c=b.c[g], faults=b.faults[g], columns=b.columns[g], grid=b.grid)


def _result(loop: CompiledLoop, tab: RoadTable, b: LoopBatch, i: int, duration: float) -> SimResult:
    """Run i of a batch as a ``SimResult`` (the conventions of ``run_nmpc`` / ``simulate``)."""
    problem, r, m, h = loop.problem, b.runs[i], int(b.samples[i]), b.sample_time
    rd0 = tab.roads[r.road]
    road = Road(s=rd0.s, heights=r.scale * rd0.heights, slopes=r.scale * rd0.slopes, label=rd0.label,
                meta=rd0.meta)
    X, U = b.x[i, :, :m + 1], b.u[i, :, :m]
    t = np.arange(m + 1) * h
    rd = np.vstack([road.height(X[0]), road.slope(X[0])])
    Fc = np.asarray(contact_force(problem, "switching").map(m + 1)(X, rd)).ravel()
    u_full = np.hstack([U, U[:, -1:] if m else np.zeros((2, 1))])
    lim = np.asarray(problem.limits.u_max, float)
    status = b.status[i]
    stats = dict(b.counts(i), compiled=loop.compiled, build_s=loop.build_s, samples=m,
                 batch_wall_s=b.wall_s, batch_runs=len(b.runs),
                 solve_ms_per_sample=1e3 * b.wall_s / max(1, int(np.sum(b.samples))),
                 overruns=None, overruns_note="not timed inside the compiled loop; see run_nmpc")
    cfg = {"integrator": "rk4", "dt_s": loop.plant_dt, "sample_s": h, "duration_s": duration, "speed_m_s": r.speed,
           "speed_kmh": 3.6 * r.speed, "contact": "switching", "road_label": road.label, "problem": problem.name,
           "controller": loop.name, "loop": "compiled", **r.config}
    if loop.nmpc is not None:
        cfg.update(horizon=loop.nmpc.horizon, mode=loop.nmpc.mode, preview=b.meta["preview"])
    fell = status.stopped_early
    extra = {k: v[i, 0, :m] for k, v in b.outputs.items() if v.shape[1] == 1}
    return SimResult(t=t, x=X, u=u_full, road=rd, contact=Fc > 0, F_c=Fc,
                     saturated=np.abs(u_full) >= lim[:, None] * (1 - 1e-9), fell=fell, t_end=float(t[-1]),
                     success=not fell and m == int(round(duration / h)),
                     message=status.describe(float(t[-1]), problem.limits.fall_angle_deg), config=cfg,
                     stats=stats, status=status, extra=extra)


def compiled_loop(problem: Problem, controller, *, roads, plant_dt: float = 1e-3, sample_time: float | None = None,
                  design_speed: float = 0.0, options: NMPCOptions | None = None, stop_on_fall: bool = True,
                  jit: bool = True, on_compile=None) -> CompiledLoop:
    """The compiled closed loop of ``controller`` on ``problem``'s plant (built once, cached in memory and on disk).

    Parameters
    ----------
    problem : Problem
    controller : {"nmpc", "nmpc-nopreview"} or Controller
        The NMPC (RTI; ``nmpc-nopreview`` the same compiled loop with the preview flag off by default) or a
        compiled law (``controllers.linear_feedback`` for the LQR, ``pd_balance``); runs may carry their own
        ``Run.c`` for a law.
    roads : RoadTable, sequence of Road or int
        The table (or its capacity) the loop is built for: every table of that capacity runs without a compile.
    plant_dt : float
        Plant RK4 step [s].
    sample_time : float, optional
        A law's sample time [s] (default ``plant_dt``); the NMPC's is its ``options.dt``.
    design_speed : float
        Speed [m/s] of the NMPC's DLQR terminal cost and fallback (``build_nmpc``).
    options : NMPCOptions, optional
        The NMPC's options (default ``NMPCOptions.from_problem(problem)``); mode must be ``rti`` or
        ``converged``.
    stop_on_fall : bool
        A law's run ends at the fall angle (the NMPC's always does, as ``run_nmpc``).
    jit : bool
        Compile with gcc (False: CasADi's virtual machine, slow; for checks).
    on_compile : callable, optional
        Called just before gcc runs.

    Returns
    -------
    CompiledLoop
    """
    cap = roads if isinstance(roads, int) else (roads if isinstance(roads, RoadTable) else road_table(roads)).capacity
    if isinstance(controller, str):
        if controller not in LOOP_CONTROLLERS:
            raise ValueError(f"controller = {controller!r} is not allowed; expected one of "
                             f"{', '.join(LOOP_CONTROLLERS)} or a controllers.Controller")
        opts = options if options is not None else NMPCOptions.from_problem(problem)
        if opts.mode == "ipopt":
            raise ValueError("mode = 'ipopt' is not allowed in the compiled loop; use nmpc.run_nmpc")
        n_steps = int(round(opts.dt / plant_dt))
        if n_steps < 1 or abs(n_steps * plant_dt - opts.dt) > 1e-9 * opts.dt:
            raise ValueError(f"plant_dt = {plant_dt!r} is not allowed; the sample time {opts.dt:g} s must be a "
                             "whole number of plant steps")
        # keyed on what goes into the graph (the DLQR's K and P, not the speed they were designed at): a sweep
        # over speeds compiles once when the design does not depend on the speed (the upright linearisation)
        nm = build_nmpc(problem, design_speed, options=opts, on_compile=on_compile)
        key = digest("nmpc", nm.graph_key, cap, plant_dt, jit)
        loop = _LOOPS.get(key, lambda: _build_nmpc_loop(nm, plant_dt, cap, jit, on_compile))
        return _replaced(loop, name=controller, preview=controller == "nmpc", nmpc=nm)
    if not isinstance(controller, Controller):
        raise ValueError(f"controller = {controller!r} is not allowed; expected one of "
                         f"{', '.join(LOOP_CONTROLLERS)} or a controllers.Controller")
    h = plant_dt if sample_time is None else float(sample_time)
    n_steps = int(round(h / plant_dt))
    if n_steps < 1 or abs(n_steps * plant_dt - h) > 1e-9 * h:
        raise ValueError(f"sample_time = {sample_time!r} is not allowed; expected a whole number of plant_dt")
    fall = problem.limits.fall_angle if stop_on_fall else math.inf
    key = digest("law", params(problem), problem.limits, controller.fn.serialize(), cap, plant_dt, n_steps,
                 fall, jit)
    loop = _LOOPS.get(key, lambda: _build_law_loop(problem, controller, plant_dt, n_steps, cap, fall, jit,
                                                  on_compile))
    # one compiled structure serves every law of that Function: this controller's own c is the runs' default
    return _replaced(loop, name=controller.name, controller=controller)


def _replaced(loop: CompiledLoop, **changes) -> CompiledLoop:
    """The cached loop with other ``name``, ``preview`` or ``controller`` (the compiled chunk and maps shared)."""
    return CompiledLoop(**{**{f: getattr(loop, f) for f in loop.__dataclass_fields__}, **changes})


def _finish(problem, name, kind, sample: ca.Function, m1: int, m2: int, h, plant_dt, cap, jit, on_compile,
            t0, **kw) -> CompiledLoop:
    chunk = unroll(unroll(sample, m1, f"{kind}_block"), m2, f"{kind}_chunk")
    (fn,), compiled, (entry,) = compile_entries([chunk], jit=jit, prefix=f"loop_{kind}", on_compile=on_compile)
    return CompiledLoop(problem=problem, name=name, kind=kind, chunk=fn, chunk_samples=m1 * m2, sample_time=h,
                        plant_dt=plant_dt, capacity=cap, compiled=compiled, build_s=time.perf_counter() - t0,
                        entry=entry, **kw)


def _build_nmpc_loop(nm: NMPC, plant_dt, cap, jit, on_compile) -> CompiledLoop:
    t0 = time.perf_counter()
    sample = _nmpc_sample(nm, plant_dt, cap)
    return _finish(nm.problem, "nmpc", "nmpc", sample, 10, 10, nm.dt, plant_dt, cap, jit, on_compile,
                   t0 - nm.build_s, nmpc=nm)


def _build_law_loop(problem, ctrl, plant_dt, n_steps, cap, fall, jit, on_compile) -> CompiledLoop:
    fn, compiled, build_s, entry = law_chunk(problem, ctrl, plant_dt, n_steps, cap, fall, jit, on_compile)
    return CompiledLoop(problem=problem, name=ctrl.name, kind="law", chunk=fn,
                        chunk_samples=LAW_BLOCK[0] * LAW_BLOCK[1],
                        sample_time=plant_dt * n_steps, plant_dt=plant_dt, capacity=cap, compiled=compiled,
                        build_s=build_s, controller=ctrl, entry=entry)
