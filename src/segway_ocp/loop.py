"""Roads as data and the compiled closed loop's plant: the pieces every controller's loop is built from.

- ``road_table``: the Hermite coefficients c0..c3 of roads on one grid (``Road.coefficients``), one column
  per road of a fixed capacity (a power of two, zero padded), plus the grid [n, ds]. Each run of a batch reads
  its road's column in place (the column's address is passed to the compiled chunk, nothing is copied) with a
  height scale ``a``. A loop is compiled per capacity, never per road.
- ``plant_sample`` / ``rk4_steps``: RK4 steps of the switching-contact ``model.ode`` with the road read from
  the table by index arithmetic (``Road._locate``'s formula; the generated C reads the table through the
  input's pointer, no copy), the same arithmetic as ``road.road_bank`` and ``_casadi.rk4``: four SX stage
  Functions per step, each reading its 4 coefficients, the last one locating the next step.
- ``law_sample``: one closed-loop sample of a ``controllers.Controller`` law with ``simulate``'s semantics
  (non-finite inputs zeroed and flagged, saturation, fall and divergence guards) as three SX Functions around
  the stages.
- ``unroll``: a sample chained m times as one Function (what ``mapaccum`` does, but a non-accumulated input
  such as the road table is passed by pointer instead of being repeated once per sample).
- ``run_chunks``: the driver: a chunk per run and call through its C entry point (``_casadi.CEntry``, ctypes
  releases the GIL), the runs split over threads, every output written in place into one array per output;
  a run that stopped is not evaluated again. ``law_runs`` is that for a law on a table (``simulate``,
  ``simulate_batch``).

The NMPC's sample and the driver over runs are in ``nmpc.compiled_loop``.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ._casadi import BoundedCache, compile_entries, dense_call, digest
from .controllers import Controller
from .model import contact_force, ode, params
from .problem import Problem
from .results import RunStatus
from .road import Road, RoadError

__all__ = ["RoadTable", "road_table", "locate", "spline", "plant_sample", "guards", "law_sample", "unroll",
           "road_at", "law_chunk", "LAW_OUTPUTS", "LAW_BLOCK", "STOPPED", "NX", "NU", "ChunkBatch", "run_chunks",
           "STATE", "STOP", "law_runs", "law_run_arrays"]

NX, NU = 6, 2
LAW_OUTPUTS = ("x", "u", "road", "F_c", "run_status", "saturated", "bad_u")
STOPPED = -1.0  #: run status of a sample after the run has stopped (not a RunStatus)
LAW_BLOCK = (25, 40)  #: a law's chunk: 25 samples unrolled, 40 times (1000 samples per call)
_CHUNKS = BoundedCache(6)
LOOP_CFLAGS = ("-O3", "-march=native", "-shared", "-fPIC")  #: gcc flags of the loops' libraries (no fast-math)
_FINITE_BOUND = 1e8  # a state entry beyond this counts as divergence [SI] (as in simulate and run_nmpc)

# ----------------------------------------------------------------------------------------------------------------
# roads as data

@dataclass(frozen=True, eq=False)
class RoadTable:
    """The Hermite coefficients of roads on one grid, stacked for the compiled loop.

    Attributes
    ----------
    table : ndarray (capacity, roads), Fortran order
        Column j: c0..c3 of every interval of road j, then zeros.
    n : int
        Intervals per road.
    ds : float
        Grid step [m].
    roads : tuple of Road
    """

    table: np.ndarray
    n: int
    ds: float
    roads: tuple

    @property
    def capacity(self) -> int:
        """Rows of ``table`` (a power of two): the compiled loop is built per capacity."""
        return int(self.table.shape[0])

    def columns(self, roads) -> np.ndarray:
        """The columns of the road indices ``roads`` (capacity, len(roads)), Fortran order (one gather)."""
        return np.asfortranarray(self.table[:, list(roads)])

    @property
    def grid(self) -> np.ndarray:
        """[n, ds] as the loop reads it."""
        return np.array([float(self.n), self.ds])


def road_table(roads) -> RoadTable:
    """Stack roads on a common grid (``Road.grid_key``) into a ``RoadTable``."""
    roads = tuple(roads)
    if not roads or not all(isinstance(r, Road) for r in roads):
        raise RoadError("road_table needs at least one Road")
    if any(r.grid_key() != roads[0].grid_key() for r in roads):
        raise RoadError("road_table needs roads on a common grid (same length and ds)")
    size = roads[0].coefficients.size + 4  # one zero pad row: no end case
    cap = 1 << max(10, int(math.ceil(math.log2(size))))
    table = np.zeros((cap, len(roads)), order="F")
    for j, r in enumerate(roads):
        table[:size - 4, j] = r.coefficients.ravel()
    return RoadTable(table=table, n=roads[0].s.size - 1, ds=roads[0].ds, roads=roads)


def locate(s, grid, j):
    """Table indices (4 per point, point after point) and t of the points s [m] (SX), as ``Road._locate``."""
    n, ds = grid[0], grid[1]
    period = n * ds
    sw = s - period * ca.floor(s / period)
    u = sw / ds
    i = ca.fmin(ca.floor(u), n - 1)
    base = ca.reshape(4 * (j * n + i), 1, s.numel())
    idx = ca.vec(ca.repmat(base, 4, 1) + ca.repmat(ca.DM([0, 1, 2, 3]), 1, s.numel()))
    return idx, u - i


def spline(c, t, ds, a):
    """a [yr, yr'] from the coefficients c (4, m) at t (1, m), as ``Road.height``/``Road.slope``."""
    yr = c[0, :] + t * (c[1, :] + t * (c[2, :] + t * c[3, :]))
    sl = (c[1, :] + t * (2 * c[2, :] + 3 * t * c[3, :])) / ds
    return a * ca.vertcat(yr, sl)


# ----------------------------------------------------------------------------------------------------------------
# plant: RK4 steps on the switching contact, the road read from the table

def _stages(problem: Problem, dt: float) -> tuple:
    """The four RK4 stages of a ``dt`` [s] step as SX Functions ``(x0, xs, acc, u, c, t, grid, rd) -> (xn, acc,
    idx, t)``: each evaluates ``model.ode`` at its state with the road from the coefficients c at t, and locates
    the next stage's state in the table (the last stage: the next step's start)."""
    f = ode(problem, "switching")
    grid, rd = ca.SX.sym("grid", 2), ca.SX.sym("rd", 2)
    x0, xs, acc, u = ca.SX.sym("x0", NX), ca.SX.sym("xs", NX), ca.SX.sym("acc", NX), ca.SX.sym("u", NU)
    c, t = ca.SX.sym("c", 4), ca.SX.sym("t")
    stages = []
    for st, (w, h) in enumerate(zip((1, 2, 2, 1), (0.5 * dt, 0.5 * dt, dt, None))):
        k = f(xs, u, spline(c, t, grid[1], rd[1]))
        accn = k if st == 0 else acc + w * k
        xn = x0 + h * k if h is not None else x0 + (dt / 6.0) * accn
        idx, tn = locate(xn[0], grid, rd[0])
        stages.append(ca.Function(f"rk4_stage{st}", [x0, xs, acc, u, c, t, grid, rd], [xn, accn, idx, tn]))
    return tuple(stages)


def rk4_steps(stages: tuple, x, u, T, G, R, n_steps: int, idx, t):
    """``n_steps`` RK4 steps (MX) from the state x [SI] under the input u [N m], the road at x given by its table
    indices ``idx`` and its position ``t`` in the interval [-]; each stage reads its 4 coefficients from T (a
    gather through the input's pointer): 4 calls and 4 reads per step."""
    for _ in range(n_steps):
        xs, acc = x, ca.MX.zeros(NX)
        for st in stages:
            xs, acc, idx, t = st(x, xs, acc, u, T[idx], t, G, R)
        x = xs
    return x


def plant_sample(problem: Problem, dt: float, n_steps: int, cap: int) -> ca.Function:
    """``plant(x, u, table, grid, road=[j, a]) -> x_next``: ``n_steps`` RK4 steps of ``dt`` [s] (``_casadi.rk4``)."""
    x0, grid, rd = ca.SX.sym("x0", NX), ca.SX.sym("grid", 2), ca.SX.sym("rd", 2)
    loc = ca.Function("road_locate", [x0, grid, rd], list(locate(x0[0], grid, rd[0])))
    X, U, T = ca.MX.sym("x", NX), ca.MX.sym("u", NU), ca.MX.sym("table", cap)
    G, R = ca.MX.sym("grid", 2), ca.MX.sym("rd", 2)
    idx, t = loc(X, G, R)
    x = rk4_steps(_stages(problem, dt), X, U, T, G, R, n_steps, idx, t)
    return ca.Function("plant_sample", [X, U, T, G, R], [x], ["x", "u", "table", "grid", "rd"], ["x_next"])


def guards(xn, alive, fall):
    """(finite, upright, run status of the sample) as in ``simulate``: NaN compares false."""
    finite = 1
    for i in range(NX):
        finite = ca.logic_and(finite, ca.fabs(xn[i]) < _FINITE_BOUND)
    upright = ca.fabs(xn[2]) <= fall
    status = ca.if_else(alive < 0.5, STOPPED,
                        ca.if_else(finite, ca.if_else(upright, int(RunStatus.COMPLETED), int(RunStatus.FELL)),
                                   int(RunStatus.DIVERGED)))
    return finite, upright, status


# ----------------------------------------------------------------------------------------------------------------
# one sample of each controller kind: inputs (z, k, fault, run, c, table, grid)

def law_sample(problem: Problem, ctrl: Controller, h: float, n_steps: int, cap: int, fall: float):
    """A ``Controller`` law (``simulate``'s semantics): z = [x, alive]; run = [v, a, j, flag] (v, flag unused).

    Three SX Functions around the RK4 stages: the law (saturation, non-finite inputs zeroed and flagged, the
    road located at the sample's start), the stages, and the guards with the recorded road and tyre force at
    the sample's start (from the coefficients the first stage read).
    """
    nc = max(1, ctrl.fn.size1_in(2))
    lim = np.asarray(problem.limits.u_max, float)
    zs, ks, cs = ca.SX.sym("z", NX + 1), ca.SX.sym("k"), ca.SX.sym("c", nc)
    gs, rs, urs = ca.SX.sym("grid", 2), ca.SX.sym("run", 4), ca.SX.sym("u_raw", NU)
    inline = ctrl.fn.is_a("SXFunction")
    u_raw = ctrl.fn(ks * h, zs[:NX], cs[:ctrl.fn.size1_in(2)]) if inline else urs
    fin = ca.fabs(u_raw) < ca.inf
    bad = ca.logic_or(ca.logic_not(fin[0]), ca.logic_not(fin[1]))
    u_raw = ca.if_else(fin, u_raw, 0)
    u = ca.fmin(ca.fmax(u_raw, -lim), lim)
    idx0, t0 = locate(zs[0], gs, rs[2])
    pre = ca.Function("law_input", [zs, ks, cs, gs, rs, urs], [u, ca.fabs(u_raw) >= lim, bad, idx0, t0])
    xn, c0, t0s = ca.SX.sym("xn", NX), ca.SX.sym("c0", 4), ca.SX.sym("t0")
    finite, upright, status = guards(xn, zs[NX], fall)
    ok = ca.logic_and(ca.logic_and(zs[NX] > 0.5, finite), upright)
    zn = ca.vertcat(ca.if_else(ok, xn, zs[:NX]), ok)
    rd = spline(c0, t0s, gs[1], rs[1])  # the road and tyre force at the sample's start
    post = ca.Function("law_guard", [zs, xn, c0, t0s, gs, rs],
                       [zn, rd, contact_force(problem, "switching")(zs[:NX], rd), status])
    z, k, fault, run = ca.MX.sym("z", NX + 1), ca.MX.sym("k"), ca.MX.sym("fault"), ca.MX.sym("run", 4)
    c, T, G = ca.MX.sym("c", nc), ca.MX.sym("table", cap), ca.MX.sym("grid", 2)
    ur = ca.MX.zeros(NU) if inline else ctrl.fn(k * h, z[:NX], c[:ctrl.fn.size1_in(2)])
    u, sat, bad, idx0, t0 = pre(z, k, c, G, run, ur)
    c0 = T[idx0]
    R = ca.vertcat(run[2], run[1])
    stages = _stages(problem, h / n_steps)
    xs, acc, idx, t = stages[0](z[:NX], z[:NX], ca.MX.zeros(NX), u, c0, t0, G, R)
    for st in stages[1:]:
        xs, acc, idx, t = st(z[:NX], xs, acc, u, T[idx], t, G, R)
    x = rk4_steps(stages, xs, u, T, G, R, n_steps - 1, idx, t)
    zn, rd, fc, status = post(z, x, c0, t0, G, run)
    outs = [zn, zn, u, rd, fc, status, sat, bad]
    return ca.Function("law_sample", [z, k, fault, run, c, T, G], outs,
                       ["z", "k", "fault", "run", "c", "table", "grid"], ["z_next", *LAW_OUTPUTS])


def road_at(T, G, R):
    """``road(s) -> a [yr, yr']`` (MX) of road R = [j, a] in the table T on the grid G."""
    s, grid, rd = ca.SX.sym("s"), ca.SX.sym("grid", 2), ca.SX.sym("rd", 2)
    idx, t = locate(s, grid, rd[0])
    loc = ca.Function("road_locate_s", [s, grid, rd], [idx, t])
    c, tt = ca.SX.sym("c", 4), ca.SX.sym("t")
    spl = ca.Function("road_spline", [c, tt, grid, rd], [spline(c, tt, grid[1], rd[1])])

    def road(sv):
        i, tv = loc(sv, G, R)
        return spl(T[i], tv, G, R)

    return road


def law_chunk(problem: Problem, ctrl: Controller, dt: float, n_steps: int, cap: int, fall: float, jit: bool,
              on_compile=None, compiler=None, cache: BoundedCache | None = None, cflags: tuple | None = None):
    """The compiled chunk of ``LAW_BLOCK`` samples of a law (cached in memory and on disk).

    ``dt`` [s] the plant step, ``n_steps`` steps per sample, ``fall`` the fall angle [rad]. ``compiler(fn,
    jit) -> (fn, compiled)`` replaces the disk-cached library (``_casadi.compile_entries`` with ``cflags``,
    default ``LOOP_CFLAGS``) and ``cache`` the module's in-memory cache.

    Returns
    -------
    (casadi.Function, bool, float, CEntry or None)
        The chunk ``(z, k, fault, run, c, table, grid) -> (z_next, *LAW_OUTPUTS)``, whether it is compiled, its
        build time [s] (of the first build, when cached) and its C entry point (for ``run_chunks``).
    """
    flags = LOOP_CFLAGS if cflags is None else tuple(cflags)
    key = digest("law", params(problem), problem.limits, ctrl.fn.serialize(), cap, dt, n_steps, fall, jit,
                 compiler is None, flags)

    def build():
        t0 = time.perf_counter()
        sample = law_sample(problem, ctrl, dt * n_steps, n_steps, cap, fall)
        chunk = unroll(unroll(sample, LAW_BLOCK[0], "law_block"), LAW_BLOCK[1], "law_chunk")
        entry = None
        if compiler is not None:
            fn, compiled = compiler(chunk, jit)
        else:
            (fn,), compiled, (entry,) = compile_entries([chunk], jit=jit, prefix="loop_law", on_compile=on_compile,
                                                        cflags=flags)
        return fn, compiled, time.perf_counter() - t0, entry

    return (_CHUNKS if cache is None else cache).get(key, build)


def unroll(fn: ca.Function, m: int, name: str) -> ca.Function:
    """``fn`` chained ``m`` times: per-sample inputs ``k``, ``fault`` and outputs become rows of m columns."""
    ins = [ca.MX.sym(fn.name_in(i), fn.size1_in(i), fn.size2_in(i) * (m if i in (1, 2) else 1))
           for i in range(fn.n_in())]
    w = fn.size2_in(1)
    z, rows = ins[0], [[] for _ in range(fn.n_out() - 1)]
    for j in range(m):
        out = fn(z, ins[1][:, j * w:(j + 1) * w], ins[2][:, j * w:(j + 1) * w], *ins[3:])
        z = out[0]
        for r, o in zip(rows, out[1:]):
            r.append(o)
    return ca.Function(name, ins, [z] + [ca.horzcat(*r) for r in rows], fn.name_in(), fn.name_out())


# ----------------------------------------------------------------------------------------------------------------
# the driver: chunks of every run, runs on threads, outputs written in place

STATE, STOP = "state", "stop"  #: fills of a chunk never evaluated (its run had stopped): frozen state / STOPPED


@dataclass
class ChunkBatch:
    """The inputs of a batch of runs for ``run_chunks`` (every array dense float64, C order).

    Attributes
    ----------
    z : ndarray (runs, nz)
        Start of the loop state of each run (its row ``alive`` is the alive flag).
    run : ndarray (runs, 4)
        [v, a, j, flag] of each run (j the road index within the run's table column: 0).
    c : ndarray (runs, nc)
        Controller parameters of each run.
    faults : ndarray (runs, chunks * m)
        Per-sample fault flags.
    columns : list of ndarray
        Each run's road column (capacity doubles; a view into the road table, not a copy).
    grid : ndarray (2,)
        [n, ds] of the table.
    """

    z: np.ndarray
    run: np.ndarray
    c: np.ndarray
    faults: np.ndarray
    columns: list
    grid: np.ndarray


def run_chunks(fn: ca.Function, entry, batch: ChunkBatch, n_chunks: int, fills: tuple, *, alive: int = NX,
               threads: int = 1, progress=None):
    """Evaluate ``n_chunks`` chunks of ``fn`` (``(z, k, fault, run, c, table, grid) -> (z_next, *outputs)``)
    for every run: runs split over ``threads`` threads, each output written in place.

    ``entry`` is ``fn``'s ``_casadi.CEntry`` (called through ctypes with the buffers' addresses: no copies, the
    GIL released) or None (``fn`` called through ``dense_call``, serially). A run whose alive flag is 0 after
    a chunk is not evaluated again; its later samples are filled per output (``fills``: ``STATE`` the frozen
    loop state's rows, ``STOP`` ``STOPPED``, else 0). ``progress(q)`` is called after chunk q (0-based).

    Returns
    -------
    (ndarray (runs, nz), list of ndarray (runs, 1 + chunks * m, rows), int)
        The loop states after the last chunk, the outputs (sample-major: a CasADi (rows, m) block per chunk,
        written from sample 1 on; sample 0 holds the start state's first rows), and the chunks evaluated.
    """
    nr, nz = batch.z.shape
    m = fn.size2_in(1)
    for a in (batch.run, batch.c, batch.faults, batch.grid, *batch.columns):
        if not (a.dtype == np.float64 and a.flags.c_contiguous):
            raise ValueError("run_chunks needs dense float64 C-order arrays (their addresses are passed)")
    rows = [fn.size1_out(j) for j in range(1, fn.n_out())]
    outs = [np.empty((nr, 1 + n_chunks * m, r)) for r in rows]
    zbuf = [np.array(batch.z, dtype=float, order="C"), np.empty((nr, nz))]  # batch.z is left as given
    for o in outs:
        o[:, 0] = zbuf[0][:, :o.shape[2]]
    ks = np.arange(n_chunks * m, dtype=float)
    live = np.ones(nr, bool)
    groups = [g for g in np.array_split(np.arange(nr), max(1, min(threads, nr))) if g.size]
    workers = [_Worker(fn, entry, batch, outs, zbuf, ks, m) for _ in groups]
    pool = ThreadPoolExecutor(len(groups)) if len(groups) > 1 else None
    q = 0
    try:
        for q in range(n_chunks):
            jobs = [(w, g[live[g]]) for w, g in zip(workers, groups)]
            if pool is None:
                jobs[0][0].step(jobs[0][1], q)
            else:
                for f in [pool.submit(w.step, g, q) for w, g in jobs]:
                    f.result()
            src = zbuf[(q + 1) % 2]
            stopped = live & (src[:, alive] < 0.5)
            for i in np.flatnonzero(stopped):
                _fill(outs, fills, src[i], i, 1 + (q + 1) * m)
            live &= ~stopped
            if progress is not None:
                progress(q)
            if not live.any():
                break
            zbuf[q % 2][~live] = src[~live]  # stopped runs keep their state in both buffers
    finally:
        if pool is not None:
            pool.shutdown()
    return zbuf[(q + 1) % 2], outs, q + 1


def _fill(outs, fills, z, i, start):
    """Samples from ``start`` on of run ``i`` (never evaluated: it stopped) as ``fills`` says."""
    for o, how in zip(outs, fills):
        o[i, start:] = z[:o.shape[2]] if how == STATE else (STOPPED if how == STOP else 0.0)


def _address(a: np.ndarray) -> int:
    return int(a.__array_interface__["data"][0])


class _Worker:
    """One thread's calls: a ``CWorkspace`` with the buffers' addresses, or ``dense_call``."""

    def __init__(self, fn, entry, batch, outs, zbuf, ks, m):
        self.fn, self.batch, self.outs, self.zbuf, self.ks, self.m = fn, batch, outs, zbuf, ks, m
        self.ws = entry.workspace() if entry is not None else None
        self.call = dense_call(fn) if entry is None else None
        f8 = 8  # bytes per double; every buffer is C order: addresses by arithmetic, computed once
        nz = zbuf[0].shape[1]
        self.z = [(_address(zb), f8 * nz) for zb in zbuf]
        self.k, self.f = _address(ks), (_address(batch.faults), f8 * batch.faults.shape[1])
        self.rc = [(_address(a), f8 * a.shape[1]) for a in (batch.run, batch.c)]
        self.cols = [_address(col) for col in batch.columns]
        self.grid = _address(batch.grid)
        self.o = [(_address(o), f8 * o.shape[1] * o.shape[2], f8 * o.shape[2]) for o in outs]

    def step(self, runs, q):
        b, m, zin, zout = self.batch, self.m, self.zbuf[q % 2], self.zbuf[(q + 1) % 2]
        if self.ws is not None:
            f8 = 8
            kp, (zi, zs), (zo, _) = self.k + f8 * q * m, self.z[q % 2], self.z[(q + 1) % 2]
            (fb, fs), ((rb, rs), (cb, cs)) = self.f, self.rc
            for i in map(int, runs):
                ins = (zi + zs * i, kp, fb + fs * i + f8 * q * m, rb + rs * i, cb + cs * i, self.cols[i], self.grid)
                self.ws(ins, [zo + zs * i] + [ob + os_ * i + orow * (1 + q * m) for ob, os_, orow in self.o])
            return
        for i in runs:
            res = self.call(zin[i], self.ks[q * m:(q + 1) * m][None, :], b.faults[i, q * m:(q + 1) * m][None, :],
                            b.run[i], b.c[i], b.columns[i], b.grid)
            zout[i] = np.ravel(res[0])
            for o, r in zip(self.outs, res[1:]):
                o[i, 1 + q * m:1 + (q + 1) * m] = np.asarray(r).T


def law_runs(problem: Problem, ctrl: Controller, tab: RoadTable, runs, n: int, dt: float, n_steps: int,
             fall: float, jit: bool, *, threads: int = 1, progress=None):
    """Runs of a compiled law on the table's roads for ``n`` samples (``law_chunk`` + ``run_chunks``).

    ``runs``: (x0 (6,) [SI], c (controller parameters), road index, height scale) per run; ``dt`` [s] the
    plant step, ``n_steps`` per sample, ``fall`` [rad]. ``progress(samples)`` after each chunk.

    Returns
    -------
    (dict, int, bool, float)
        ``LAW_OUTPUTS`` name -> (runs, 1 + samples, rows) sample-major arrays (sample 0: the start; samples
        computed: the int), whether the chunk is compiled, and its build time [s].
    """
    fn, compiled, build_s, entry = law_chunk(problem, ctrl, dt, n_steps, tab.capacity, fall, jit)
    m = fn.size2_in(1)
    n_chunks = -(-n // m)
    nc = max(1, ctrl.c.size)
    z, rr, cc = np.zeros((len(runs), NX + 1)), np.zeros((len(runs), 4)), np.zeros((len(runs), nc))
    for i, (x0, c, _, a) in enumerate(runs):
        z[i, :NX], z[i, NX], rr[i, 1] = x0, 1.0, a
        cc[i, :np.size(c)] = c
    batch = ChunkBatch(z=z, run=rr, c=cc, faults=np.zeros((len(runs), n_chunks * m)), grid=tab.grid,
                       columns=[np.ascontiguousarray(tab.table[:, j], dtype=float) for _, _, j, _ in runs])
    tick = None if progress is None else (lambda q: progress(min(n, (q + 1) * m)))
    fills = tuple(STATE if k == "x" else STOP if k == "run_status" else 0.0 for k in LAW_OUTPUTS)
    _, raw, done = run_chunks(fn, entry, batch, n_chunks, fills, threads=threads, progress=tick)
    return dict(zip(LAW_OUTPUTS, raw)), min(n, done * m), compiled, build_s


def law_run_arrays(raw: dict, i: int, k: int):
    """Run i of ``law_runs``: states [x; alive] (7, 1 + k) and ``simulate``'s named sample outputs (., k)."""
    out = {name: o[i, 1:k + 1].T for name, o in raw.items()}
    Y = {"u": out["u"], "road": out["road"], "F_c": out["F_c"], "saturated": out["saturated"],
         "status": out["run_status"], "bad_u": out["bad_u"]}
    return raw["x"][i, :k + 1].T, Y  # sample 0: the start
