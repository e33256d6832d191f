"""Roads as data and the compiled closed loop's plant: the pieces every controller's loop is built from.

- ``road_table``: the Hermite coefficients c0..c3 of roads on one grid (``Road.coefficients``), one column
  per road of a fixed capacity (a power of two, zero padded), plus the grid [n, ds]. Each run of a batch reads
  its road's column in place (the column's address is passed to the compiled chunk, nothing is copied) with a
  height scale ``a``. A loop is compiled per capacity, never per road.
- ``stages``: the four stages of an RK4 step of ``model.ode`` with the road read from the table by index
  arithmetic (``Road._locate``'s formula; the generated C reads the table through the input's pointer, no
  copy): four SX Functions per step, each reading its 4 coefficients, the last one locating the next step.
  ``sample`` chains them into the closed loop's plant.
- ``unroll``: a sample chained m times as one Function (what ``mapaccum`` does, but a non-accumulated input
  such as the road table is passed by pointer instead of being repeated once per sample).
- ``run_chunks``: the driver: a chunk per run and call through its C entry point (``_casadi.CEntry``, ctypes
  releases the GIL), the runs split over threads, every output written in place into one array per output;
  a run that stopped is not evaluated again.

The closed-loop sample itself (controller, guards, reference, clip) is ``sample``.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ._casadi import dense_call
from .model import ode
from .problem import Problem
from .road import Road, RoadError

__all__ = ["RoadTable", "road_table", "locate", "spline", "stages", "unroll", "STOPPED", "NX", "NU",
           "ChunkBatch", "run_chunks", "STATE", "STOP"]

NX, NU = 6, 2
STOPPED = -1.0  #: run status of a sample after the run has stopped (not a RunStatus)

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

def stages(problem: Problem, dt: float, contact: str = "switching", smoothing: float | None = None, *,
           parametric: bool = False) -> tuple:
    """The four RK4 stages of a ``dt`` [s] step as SX Functions ``(x0, xs, acc, u, c, t, grid, rd) -> (xn, acc,
    idx, t)``: each evaluates ``model.ode`` (tyre law ``contact``) at its state with the road from the
    coefficients c at t, and locates the next stage's state in the table (the last stage: the next step's
    start). The closed loop's only RK4 (``sample``). ``parametric``: the plant's parameters ``p``
    (``model.params``) are a last input instead of numbers in the graph (a run's own vehicle)."""
    f = ode(problem, contact, smoothing=smoothing, parametric=parametric)
    nx = f.size1_in(0)  # 6, or 7 with slip
    grid, rd = ca.SX.sym("grid", 2), ca.SX.sym("rd", 2)
    x0, xs, acc, u = ca.SX.sym("x0", nx), ca.SX.sym("xs", nx), ca.SX.sym("acc", nx), ca.SX.sym("u", NU)
    c, t = ca.SX.sym("c", 4), ca.SX.sym("t")
    p = [ca.SX.sym("p", f.size1_in(3))] if parametric else []
    stages = []
    for st, (w, h) in enumerate(zip((1, 2, 2, 1), (0.5 * dt, 0.5 * dt, dt, None))):
        k = f(xs, u, spline(c, t, grid[1], rd[1]), *p)
        accn = k if st == 0 else acc + w * k
        xn = x0 + h * k if h is not None else x0 + (dt / 6.0) * accn
        idx, tn = locate(xn[0], grid, rd[0])
        stages.append(ca.Function(f"rk4_stage{st}", [x0, xs, acc, u, c, t, grid, rd, *p], [xn, accn, idx, tn]))
    return tuple(stages)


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
    s : ndarray (runs, ns)
        Start of the loop state of each run (its row ``alive`` is the alive flag).
    theta : ndarray (runs, ntheta)
        The run's parameters (``sample.THETA`` and the controller's).
    w : ndarray (runs, chunks * m * nw)
        Per-sample injected inputs, sample after sample (``nw`` rows each).
    columns : list of ndarray
        Each run's road column (capacity doubles).
    grid : ndarray (2,)
        [n, ds] of the table.
    """

    s: np.ndarray
    theta: np.ndarray
    w: np.ndarray
    columns: list
    grid: np.ndarray


def run_chunks(fn: ca.Function, entry, batch: ChunkBatch, n_chunks: int, fills: tuple, *, alive: int = NX,
               threads: int = 1, progress=None):
    """Evaluate ``n_chunks`` chunks of ``fn`` (``(s, k, w, theta, table, grid) -> (s_next, *outputs)``) for
    every run: runs split over ``threads`` threads, each output written in place.

    ``entry`` is ``fn``'s ``_casadi.CEntry`` (called through ctypes with the buffers' addresses: no copies, the
    GIL released) or None (``fn`` called through ``dense_call``, serially). A run whose alive flag is 0 after
    a chunk is not evaluated again; its later samples are filled per output (``fills``: ``STATE`` the frozen
    loop state's rows, ``STOP`` ``STOPPED``, else that number). ``progress(q)`` is called after chunk q.
    The outputs do not depend on ``threads``.

    Returns
    -------
    (ndarray (runs, ns), list of ndarray (runs, 1 + chunks * m, rows), int)
        The loop states after the last chunk, the outputs (sample-major: a CasADi (rows, m) block per chunk,
        written from sample 1 on; sample 0 holds the start state's first rows), and the chunks evaluated.
    """
    nr, ns = batch.s.shape
    m = fn.size2_in(1)
    for a in (batch.theta, batch.w, batch.grid, *batch.columns):
        if not (a.dtype == np.float64 and a.flags.c_contiguous):
            raise ValueError("run_chunks needs dense float64 C-order arrays (their addresses are passed)")
    rows = [fn.size1_out(j) for j in range(1, fn.n_out())]
    outs = [np.empty((nr, 1 + n_chunks * m, r)) for r in rows]
    sbuf = [np.array(batch.s, dtype=float, order="C"), np.empty((nr, ns))]  # batch.s is left as given
    for o in outs:
        r = min(o.shape[2], ns)
        o[:, 0] = 0.0
        o[:, 0, :r] = sbuf[0][:, :r]
    ks = np.arange(n_chunks * m, dtype=float)
    live = np.ones(nr, bool)
    groups = [g for g in np.array_split(np.arange(nr), max(1, min(threads, nr))) if g.size]
    workers = [_Worker(fn, entry, batch, outs, sbuf, ks, m) for _ in groups]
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
            src = sbuf[(q + 1) % 2]
            stopped = live & (src[:, alive] < 0.5)
            for i in np.flatnonzero(stopped):
                _fill(outs, fills, src[i], i, 1 + (q + 1) * m)
            live &= ~stopped
            if progress is not None:
                progress(q)
            if not live.any():
                break
            sbuf[q % 2][~live] = src[~live]  # stopped runs keep their state in both buffers
    finally:
        if pool is not None:
            pool.shutdown()
    return sbuf[(q + 1) % 2], outs, q + 1


def _fill(outs, fills, s, i, start):
    """Samples from ``start`` on of run ``i`` (never evaluated: it stopped) as ``fills`` says."""
    for o, how in zip(outs, fills):
        o[i, start:] = s[:o.shape[2]] if how == STATE else (STOPPED if how == STOP else how)


def _address(a: np.ndarray) -> int:
    return int(a.__array_interface__["data"][0])


class _Worker:
    """One thread's calls: a ``CWorkspace`` with the buffers' addresses, or ``dense_call``."""

    def __init__(self, fn, entry, batch, outs, sbuf, ks, m):
        self.fn, self.batch, self.outs, self.sbuf, self.ks, self.m = fn, batch, outs, sbuf, ks, m
        self.nw = fn.size1_in(2)
        self.ws = entry.workspace() if entry is not None else None
        self.call = dense_call(fn) if entry is None else None
        f8 = 8  # bytes per double; every buffer is C order: addresses by arithmetic, computed once
        ns = sbuf[0].shape[1]
        self.s = [(_address(sb), f8 * ns) for sb in sbuf]
        self.k, self.w = _address(ks), (_address(batch.w), f8 * batch.w.shape[1])
        self.th = (_address(batch.theta), f8 * batch.theta.shape[1])
        self.cols = [_address(col) for col in batch.columns]
        self.grid = _address(batch.grid)
        self.o = [(_address(o), f8 * o.shape[1] * o.shape[2], f8 * o.shape[2]) for o in outs]

    def step(self, runs, q):
        b, m, nw, sin, sout = self.batch, self.m, self.nw, self.sbuf[q % 2], self.sbuf[(q + 1) % 2]
        if self.ws is not None:
            f8 = 8
            kp, (si, ss), (so, _) = self.k + f8 * q * m, self.s[q % 2], self.s[(q + 1) % 2]
            (wb, wsz), (tb, ts) = self.w, self.th
            for i in map(int, runs):
                ins = (si + ss * i, kp, wb + wsz * i + f8 * q * m * nw, tb + ts * i, self.cols[i], self.grid)
                self.ws(ins, [so + ss * i] + [ob + os_ * i + orow * (1 + q * m) for ob, os_, orow in self.o])
            return
        for i in runs:
            w = b.w[i, q * m * nw:(q + 1) * m * nw].reshape(m, nw).T
            res = self.call(sin[i], self.ks[q * m:(q + 1) * m][None, :], w, b.theta[i], b.columns[i], b.grid)
            sout[i] = np.ravel(res[0])
            for o, r in zip(self.outs, res[1:]):
                o[i, 1 + q * m:1 + (q + 1) * m] = np.asarray(r).T
