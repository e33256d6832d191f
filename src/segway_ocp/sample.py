"""The closed-loop sample: one CasADi Function per controller set-up, and every driver that runs it.

SPEC section 9. Every rule of the closed loop is written here once: the reference x_ref, the input checks (a
non-finite controller output is zeroed and flagged), the clip at the torque limits, the computation delay, the
plant's RK4 steps (``loop.stages``: the road read from the table), the guards (fall angle, divergence bound,
non-finite state), what a stopped run does, and the assembly of a run's arrays into a ``SimResult``.

The Function (``Loop.sample``)::

    sample(s, k, w, theta, table, grid) -> (s_next, x, u, road, F_c, run_status, saturated, bad_u, *controller's)

- ``s = [xp (nx), alive, u_last (2), u_pending (2), z (nz), e (ne)]``: the plant's state (nx = 6, or 7 with
  ``traction = "slip"``: the wheel's spin rate last), whether the run goes on, the input applied last, the
  input waiting for its sample (``delay``), the controller's own state z and, with sensing, the filter's prior
  e (``estimator.loop_estimator``: the controller then acts on the estimate, never on xp);
- ``k`` the sample index, ``w = [fault, u_ff (2), noise (NZ, with sensing)]`` what is injected at this sample
  (a declared solver failure, an open-loop input added to the controller's [N m], the sensors' noise drawn
  from the run's ``Run.seed``; nz per plant step, ``estimator.LoopEstimator.nz``);
- ``table``: the run's road column (with sensing: then its scan, ``LoopEstimator.scan_column``, which the
  controller reads in its place: its preview comes from the scanner);
- ``theta = [v, s0, scale, road, preview, delay, c (nc)]``: the run's reference speed [m/s] and start position
  [m], its road's height factor and table column, the preview flag, the delay (0 or 1 samples), the
  controller's parameters;
- outputs: the plant state after the sample (the state that fell is kept; one that diverged is not), the input
  applied, the road [yr, yr'] and tyre force at the sample's start, the ``RunStatus`` of the sample (``STOPPED``
  once the run has ended), 1 where an input is at its bound, 1 if the controller's output was not finite, then
  the controller's own records (``LoopController.outputs``) and, with ``record_steps``, the plant at every RK4
  step inside the sample (``PLANT_OUTPUTS``).

A controller (``LoopController``) is a name, its state's start ``z0``, its default parameters ``c``, its record
names and its step, a CasADi Function::

    step(z, x, x_ref, u_last, k, t, fault, theta, table, grid, active) -> (z_next, u, rec)

Drivers: ``Loop.run`` (a batch: the compiled chunk through its C entry point on threads, ``loop.run_chunks``),
``Loop.run_each`` (one call of the compiled sample per sample from Python, each call timed), and the C export
(``export``). Time is measured, never acted on: a run's trajectory is a function of its inputs alone.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ._casadi import BoundedCache, compile_entries, dense_call, digest, usable_cores
from .loop import NU, NX, STATE, STOP, STOPPED, ChunkBatch, RoadTable, road_table, run_chunks, unroll
from .model import n_state, params
from .plant import plant_block, plant_steps
from .problem import Problem
from .results import RunStatus, SimResult
from .assemble import assemble, run_config, scaled_road, tyre_force
from .rules import DIVERGENCE_BOUND, guard_rule, input_rule
from .estimator import ESTIMATOR_OUTPUTS, loop_estimator

__all__ = ["LoopController", "Loop", "LoopBatch", "build_loop", "reference", "THETA", "COMMON_OUTPUTS",
           "STEP_INPUTS", "STEP_OUTPUTS", "PLANT_OUTPUTS", "DIVERGENCE_BOUND", "STOPPED", "S_BASE", "NX", "NU",
           "assemble", "run_config", "scaled_road", "samples_of", "s_base", "plant_start", "reference_radius", "input_rule",
           "guard_rule", "plant_steps",
           "tyre_force"]

THETA = ("v", "s0", "scale", "road", "preview", "delay")  #: the run's parameters before the controller's c
STEP_INPUTS = ("z", "x", "x_ref", "u_last", "k", "t", "fault", "theta", "table", "grid", "active")
STEP_OUTPUTS = ("z_next", "u", "rec")
COMMON_OUTPUTS = ("x", "u", "road", "F_c", "run_status", "saturated", "bad_u")
PLANT_OUTPUTS = ("x_steps", "road_steps", "F_c_steps")
S_BASE = NX + 1 + 2 * NU  #: rows of the loop state before the controller's state (rolling; ``s_base(nx)``)
BLOCK = (10, 10)  #: a chunk of a controller with its own sample time: 10 samples unrolled, 10 times
LAW_BLOCK = (25, 40)  #: a static law's chunk (1000 samples per call)
_LOOPS = BoundedCache(8)
LOOP_CFLAGS = ("-O3", "-march=native", "-shared", "-fPIC")  #: gcc flags of the loops' libraries (no fast-math)


def reference(t, v, s0=0.0, r=None):
    """x_ref(t) = [s0 + v t, 0, 0, v, 0, 0]: upright at the reference speed v [m/s] (CasADi or numbers); with the
    wheel radius ``r`` [m] (slip: a 7-state plant) the wheel's spin rate v / r appended (rolling without slip)."""
    if r is not None:
        return ca.vertcat(s0 + v * t, 0, 0, v, 0, 0, v * (1 / r))
    return ca.vertcat(s0 + v * t, 0, 0, v, 0, 0)


def reference_radius(problem: Problem):
    """The wheel radius [m] ``reference`` takes for ``problem``'s plant: r with slip (x_ref holds the rolling wheel's
    spin rate v / r), None for the rolling 6-state plant."""
    return problem.vehicle.r if problem.contact.slip else None


def s_base(nx: int) -> int:
    """Rows of the loop state before the controller's state: the plant's nx, alive, u_last, u_pending."""
    return nx + 1 + 2 * NU


def plant_start(problem: Problem, x0, r: float | None = None) -> np.ndarray:
    """A run's start state x0 [SI: m, rad, m/s, rad/s] for ``problem``'s plant: the 6 entries of ``start_state``
    (or a full state) and, on a 7-state (slip) plant given 6, the wheel rolling without slip (omega = xdot / r;
    ``r`` [m] a run's own wheel radius, default the problem's)."""
    x0 = np.asarray(x0, dtype=float).ravel()
    nx = n_state(problem)
    if x0.size == 6 and nx == 7:
        return np.append(x0, x0[3] / (problem.vehicle.r if r is None else r))
    if x0.size != nx:
        raise ValueError(f"a start state of {x0.size} entries is not allowed for problem {problem.name!r}; "
                         f"expected {nx} (or the 6 of start_state)")
    return x0


@dataclass(frozen=True, eq=False)
class LoopController:
    """What the sample needs of a controller (see the module notes for ``step``'s signature).

    Attributes
    ----------
    name : str
        Shown in results.
    make_step : callable
        ``make_step(capacity) -> casadi.Function`` ``(z, x, x_ref, u_last, k, t, fault, theta, table, grid,
        active) -> (z_next, u, rec)`` (``STEP_INPUTS``, ``PLANT_OUTPUTS``).
    z0 : ndarray
        Start of the controller's state.
    c : ndarray
        Default parameters (a run's ``Run.c`` replaces them).
    key : str
        Digest of everything the step's graph is built from: loops of equal keys share their compiled code.
    outputs : tuple of str
        Names of the rows of ``rec`` (one row each).
    sample_time : float or None
        The controller's own sample time [s] (None: any).
    meta : dict
        Settings shown in the results' ``config`` (horizon, mode, ...).
    counts : callable, optional
        ``counts(outputs) -> dict``: the run's counts from its records (name -> (rows, samples) arrays).
    compilable : bool
        False when the step calls Python (a ``casadi.Callback``): the loop then runs on CasADi's VM.
    """

    name: str
    make_step: object
    z0: np.ndarray
    c: np.ndarray
    key: str
    outputs: tuple = ()
    sample_time: float | None = None
    meta: dict = field(default_factory=dict)
    counts: object = None
    compilable: bool = True
    keep: object = None  #: what the step's Function needs kept alive (a ``casadi.Callback``)

    def step(self, capacity: int) -> ca.Function:
        """The step Function for road tables of ``capacity`` rows."""
        return self.make_step(capacity)


def _sample(problem: Problem, ctrl: LoopController, plant_dt: float, n_steps: int, cap: int, fall: float,
            contact: str, smoothing, record: bool, substeps: int | None = None,
            parametric: bool = False, est=None) -> ca.Function:
    """The one sample Function (module notes); ``parametric``: theta ends with the run's plant parameters;
    ``est``: the controller acts on the estimate of this ``estimator.LoopEstimator``."""
    nz, nc, nx = ctrl.z0.size, ctrl.c.size, n_state(problem)
    h, sb, ne = plant_dt * n_steps, s_base(nx), 0 if est is None else est.ne
    s, k, w = ca.MX.sym("s", sb + nz + ne), ca.MX.sym("k"), ca.MX.sym("w", 3 + (0 if est is None else est.nz * n_steps))
    n_th, n_p = len(THETA) + max(1, nc), len(params(problem)) if parametric else 0
    thp, Tin, G = ca.MX.sym("theta", n_th + n_p), ca.MX.sym("table", cap * (1 if est is None else 2)), ca.MX.sym(
        "grid", 2)
    T = Tin
    th, p = (thp[:n_th], thp[n_th:]) if parametric else (thp, None)
    x, alive, u_last, u_pend, z, e = s[:nx], s[nx], s[nx + 1:nx + 3], s[nx + 3:nx + 5], s[sb:sb + nz], s[sb + nz:]
    xref = reference(k * h, th[0], th[1], reference_radius(problem))
    R = ca.vertcat(th[3], th[2])
    xc, Tc, thc = x, T, th  # what the controller reads: the state and the road, or the estimate and the scan
    if est is not None:  # the table: the road's column, then the scanned road's (its scale in its numbers)
        T, Tc, thc = T[:cap], T[cap:], ca.vertcat(th[:2], 1, 0, th[4:])
        xi, P, pos, xc, bias, nis = est.sense(e, x, u_last, w[3:3 + est.nz], T, G, R, p, k * n_steps)
    step = ctrl.step(cap)
    nxc = step.size1_in(1)  # a controller of the rolling model (6) reads the first six: their meaning is the same
    if nxc not in (6, nx):
        raise ValueError(f"controller {ctrl.name!r} reads {nxc} states; the plant of {problem.name!r} has {nx}")
    z1, u_raw, rec = step(z, xc[:nxc], xref[:nxc], u_last, k, k * h, w[0], thc, Tc, G, alive)
    u, u_new, bad, sat = input_rule(problem)(u_raw, w[1:3], u_pend, th[5], x)
    xn, rd, fc, steps = plant_block(problem, plant_dt, n_steps, contact, smoothing, record or est is not None,
                                    substeps, parametric)(x, u, T, G, R, p)
    x_rec, alive_next, live, status = guard_rule(fall, nx)(x, xn, alive)
    s_next = ca.vertcat(x_rec, alive_next, ca.if_else(live, u, u_last), ca.if_else(live, u_new, u_pend),
                        ca.if_else(live, z1, z))
    if est is not None:  # the filter at every plant step: its prior at the next sample's start
        s_next = ca.vertcat(s_next, ca.if_else(live, est.follow(xi, P, pos, u, steps[0], w[3 + est.nz:], T, G, R, p,
                                                                    k * n_steps),
                                               e))
    outs = [s_next, x_rec, u, rd, fc, status, sat, ca.if_else(alive > 0.5, bad, 0)]
    outs += [rec[i] for i in range(len(ctrl.outputs))]
    names = list(COMMON_OUTPUTS) + list(ctrl.outputs)
    if est is not None:
        outs += [xc, bias, nis]
        names += list(ESTIMATOR_OUTPUTS)
    if record:
        outs += list(steps)
        names += list(PLANT_OUTPUTS)
    return ca.Function("sample", [s, k, w, thp, Tin, G], outs, ["s", "k", "w", "theta", "table", "grid"],
                       ["s_next", *names])


# ----------------------------------------------------------------------------------------------------------------
# the loop and its drivers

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
        Every named per-sample output, (runs, rows, samples).
    samples : ndarray (runs,)
        Valid samples per run (up to the first that fell, that one included; a diverged one excluded).
    status : list of RunStatus
        How each run ended.
    wall_s : float
        Wall time of the batch (after the build) [s].
    step_ms : ndarray (runs, samples) or None
        Wall time of each sample's call [ms] (``Loop.run_each`` only).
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
    step_ms: np.ndarray | None = None

    @property
    def simulated_s(self) -> float:
        """Simulated closed-loop time of all runs, up to each run's end [s]."""
        return float(np.sum(self.samples) * self.sample_time)

    def counts(self, i: int) -> dict:
        """Run i's counts: bad controller outputs, and the NMPC's fallbacks and solver failures."""
        m = int(self.samples[i])
        o = {k: v[i, :, :m] for k, v in self.outputs.items()}
        out = {"controller_bad_outputs": int(np.sum(o["bad_u"] > 0.5))}
        hook = self.meta.get("counts")
        if hook is not None:
            out.update(hook(o))
        return out


@dataclass(frozen=True, eq=False)
class Loop:
    """A closed loop: one controller on the plant, for every road table of one capacity (``build_loop``).

    ``sample`` is the one sample Function; ``chunk`` the samples chained ``BLOCK`` times (compiled when
    ``compiled``, with ``entry`` its C entry point) and ``single`` the compiled sample itself (``single_entry``).
    """

    problem: Problem
    controller: LoopController
    sample: ca.Function
    chunk: ca.Function
    single: ca.Function
    plant_dt: float
    n_steps: int
    capacity: int
    compiled: bool
    build_s: float
    contact: str = "switching"
    smoothing: float | None = None
    fall: float = math.inf
    entry: object = None
    single_entry: object = None
    parametric: bool = False  #: the plant's parameters are per run (``Run.plant``), the last rows of theta
    estimator: object = None  #: ``estimator.LoopEstimator`` (with sensing) or None (the controller reads xp)

    name = property(lambda self: self.controller.name)
    sample_time = property(lambda self: self.plant_dt * self.n_steps)
    chunk_samples = property(lambda self: self.chunk.size2_in(1))
    output_names = property(lambda self: tuple(self.sample.name_out())[1:])
    nx = property(lambda self: n_state(self.problem))  #: the plant's state size (6, or 7 with slip)
    s_base = property(lambda self: s_base(self.nx))  #: rows of the loop state before the controller's
    n_w = property(lambda self: self.sample.size1_in(2))  #: rows of w per sample (3, plus the noise with sensing)
    n_s = property(lambda self: self.sample.size1_in(0))  #: rows of the loop state s
    sensing = property(lambda self: None if self.estimator is None else self.estimator.sensing)

    def replaced(self, controller: LoopController) -> "Loop":
        """This compiled loop with another controller of the same graph (another name, meta or default c)."""
        if controller.key != self.controller.key:
            raise ValueError(f"controller {controller.name!r} has another graph than {self.controller.name!r}")
        return Loop(**{**{f: getattr(self, f) for f in self.__dataclass_fields__}, "controller": controller})

    # -- inputs ------------------------------------------------------------------------------------------------
    def _inputs(self, tab: RoadTable, runs, n: int, m: int, *, faults=None, u_ff=None, delay=0, preview=None):
        """(runs, n) checked; the batch's ChunkBatch for chunks of m samples."""
        if preview is None:
            preview = self.controller.meta.get("preview", True)
        runs = list(runs)
        if not runs:
            raise ValueError("runs is empty; expected at least one run")
        if tab.capacity != self.capacity:
            raise ValueError(f"the road table has capacity {tab.capacity}; this loop was built for {self.capacity}")
        if max(r.road for r in runs) >= len(tab.roads):
            raise ValueError(f"a run names road {max(r.road for r in runs)}; only {len(tab.roads)} roads are given")
        if delay not in (0, 1):
            raise ValueError(f"delay = {delay!r} is not allowed; expected 0 or 1 samples")
        ctrl, nr = self.controller, len(runs)
        n_chunks = -(-n // m)
        nx, sb = self.nx, self.s_base
        S, est = np.zeros((nr, self.n_s)), self.estimator
        TH = np.zeros((nr, self.sample.size1_in(3)))
        p_nom = params(self.problem)
        for i, r in enumerate(runs):
            p = p_nom if r.plant is None else np.asarray(r.plant, float).ravel()
            if r.plant is not None and (not self.parametric or p.shape != p_nom.shape):
                raise ValueError(f"Run.plant has {p.size} entries; " + (
                    f"expected {p_nom.size} (model.params)" if self.parametric else
                    "this loop takes the problem's own plant (build_loop(..., plant_parameters=True) takes one per run)"))
            if self.parametric:
                TH[i, -p.size:] = p
            S[i, :nx] = plant_start(self.problem, r.x0, p[3])
            S[i, nx] = 1.0
            S[i, sb:sb + ctrl.z0.size] = ctrl.z0
            if est is not None:
                S[i, sb + ctrl.z0.size:] = est.start(S[i, :nx])
            TH[i, :len(THETA)] = [r.speed, 0.0, r.scale, 0.0, float(preview), float(delay)]
            c = ctrl.c if r.c is None else np.asarray(r.c, float).ravel()
            if c.size != ctrl.c.size:
                raise ValueError(f"Run.c has {c.size} entries; controller {ctrl.name!r} takes {ctrl.c.size}")
            TH[i, len(THETA):len(THETA) + c.size] = c
        W = np.zeros((nr, n_chunks * m, self.n_w))
        if est is not None:
            for i, r in enumerate(runs):
                W[i, :n, 3:] = est.noise_rows(r.seed, n * self.n_steps).reshape(n, -1)
        if faults is not None:
            fa = np.asarray(faults, float).reshape(nr, -1)
            W[:, :min(n, fa.shape[1]), 0] = fa[:, :n]
        if u_ff is not None:
            W[:, :n, 1:] = np.asarray(u_ff, float).reshape(nr, 2, -1)[:, :, :n].transpose(0, 2, 1)
        cols = [np.ascontiguousarray(tab.table[:, r.road], dtype=float) for r in runs]
        if est is not None:  # each run's scan of its road after its own
            cols = [np.concatenate([c, est.scan_column(tab, r)]) for c, r in zip(cols, runs)]
        return runs, ChunkBatch(s=S, theta=TH, w=W.reshape(nr, -1), columns=cols, grid=tab.grid), n_chunks

    def _fills(self) -> tuple:
        return tuple(STATE if k == "x" else STOP if k == "run_status" else
                     (-1.0 if k in ("solve_status", "fallback") else 0.0) for k in self.output_names)

    # -- drivers -----------------------------------------------------------------------------------------------
    def run(self, roads, runs, *, duration: float, threads: int | None = None, progress=None,
            **inputs) -> "LoopBatch":
        """A batch of runs through the compiled chunk on threads (``loop.run_chunks``).

        Parameters
        ----------
        roads : RoadTable or sequence of Road
            Roads on one grid; each ``Run.road`` indexes them, scaled by ``Run.scale``.
        runs : sequence of controllers.Run
        duration : float
            Simulated time of every run [s].
        threads : int, optional
            Threads the runs are split over (default: the usable cores); the results do not depend on it.
        progress : callable, optional
            Called with the simulated time [s] after each chunk.
        **inputs
            ``faults`` (runs, samples) 0/1 declared solver failures, ``u_ff`` (runs, 2, samples) open-loop inputs
            [N m], ``delay`` 0 or 1 samples (the input computed at k applied at k + 1), ``preview`` (a flag the
            NMPC reads: False, the road ahead flat at the height under the wheel).

        Returns
        -------
        LoopBatch
        """
        tab = roads if isinstance(roads, RoadTable) else road_table(roads)
        n = samples_of(duration, self.sample_time)
        if threads is not None and not (isinstance(threads, int) and threads >= 1):
            raise ValueError(f"threads = {threads!r} is not allowed; expected an integer >= 1")
        m = self.chunk_samples
        runs, batch, n_chunks = self._inputs(tab, runs, n, m, **inputs)
        tick = None if progress is None else (lambda q: progress(min(n, (q + 1) * m) * self.sample_time))
        wall0 = time.perf_counter()
        _, raw, _ = run_chunks(self.chunk, self.entry, batch, n_chunks, self._fills(), progress=tick,
                               threads=usable_cores() if threads is None else threads, alive=self.nx)
        return self._batch(raw, n, time.perf_counter() - wall0, runs, inputs)

    def run_each(self, roads, run, *, duration: float, progress=None, keep_state: bool = False,
                 **inputs) -> "LoopBatch":
        """One run, one call of the compiled sample per sample from Python, each call timed (``step_ms``).

        The times are measured and reported, never used: the trajectory equals ``run``'s. ``keep_state`` keeps
        the loop state after every sample (``meta["s"]``, (samples, rows)). Other arguments as ``run``.
        """
        tab = roads if isinstance(roads, RoadTable) else road_table(roads)
        n = samples_of(duration, self.sample_time)
        runs, b, _ = self._inputs(tab, [run], n, 1, **inputs)
        fn = self.single
        rows = [fn.size1_out(j) for j in range(1, fn.n_out())]
        outs = [np.zeros((1, 1 + n, r)) for r in rows]
        s = b.s[0].copy()
        for o in outs:
            o[0, 0, :min(o.shape[2], s.size)] = s[:o.shape[2]]
        step_ms, states = np.zeros(n), (np.zeros((n, s.size)) if keep_state else None)
        call = _single_call(self, b, s, rows)
        wall0, k = time.perf_counter(), 0
        for k in range(n):
            t0 = time.perf_counter()
            s, res = call(k)
            step_ms[k] = 1e3 * (time.perf_counter() - t0)
            for o, r in zip(outs, res):
                o[0, 1 + k] = r
            if keep_state:
                states[k] = s
            if progress is not None and k % 25 == 0:
                progress(k * self.sample_time)
            if s[self.nx] < 0.5:
                break
        for o, how in zip(outs[:], self._fills()):
            o[0, k + 2:] = s[:o.shape[2]] if how == STATE else (STOPPED if how == STOP else how)
        batch = self._batch(outs, n, time.perf_counter() - wall0, runs, inputs)
        m = int(batch.samples[0])
        meta = dict(batch.meta, s=None if states is None else states[:m])
        return LoopBatch(**{**{f: getattr(batch, f) for f in batch.__dataclass_fields__},
                            "step_ms": step_ms[None, :m], "meta": meta})

    def _batch(self, raw, n: int, wall: float, runs, inputs) -> "LoopBatch":
        names = self.output_names
        x = raw[0].transpose(0, 2, 1)[:, :self.nx, :n + 1]  # sample 0: the start state
        outs = {k: o.transpose(0, 2, 1)[:, :, 1:n + 1] for k, o in zip(names, raw)}
        st = outs["run_status"][:, 0, :]
        samples, status = np.zeros(len(runs), int), []
        for i in range(len(runs)):
            bad = np.flatnonzero(st[i] > 0)
            status.append(RunStatus(int(st[i, bad[0]])) if bad.size else RunStatus.COMPLETED)
            # the state that fell is a state (kept); one that diverged is not
            samples[i] = bad[0] + int(status[-1] is RunStatus.FELL) if bad.size else n
        meta = {"controller": self.name, "compiled": self.compiled, "build_s": self.build_s,
                "preview": bool(self.controller.meta.get("preview", True) if inputs.get("preview") is None
                                else inputs["preview"]), "delay": int(inputs.get("delay", 0)),
                "counts": self.controller.counts}
        return LoopBatch(x=x, u=outs["u"], outputs=outs, samples=samples, status=status, wall_s=wall,
                         sample_time=self.sample_time, runs=tuple(runs), meta=meta)

    def export_function(self, roads, run, *, name: str = "segway_loop", samples: int = 1,
                        **inputs) -> ca.Function:
        """``name(z, k) -> (z_next, y)``: the sample on ``run``'s road, the road and the run's parameters embedded
        (what the C export's closed loop runs). ``z`` is the loop state (``start``), ``y = [x at the sample (nx),
        u applied over it (2), the controller's records]``. ``inputs`` as ``run`` (no ``faults``, ``u_ff``). With
        sensing, the run's sensor noise of ``samples`` samples is embedded too (read at k; the last beyond)."""
        tab = roads if isinstance(roads, RoadTable) else road_table(roads)
        n = max(1, int(samples)) if self.estimator is not None else 1
        _, b, _ = self._inputs(tab, [run], n, 1, **inputs)
        z, k = ca.MX.sym("z", b.s.shape[1]), ca.MX.sym("k")
        w = ca.MX.zeros(self.n_w)
        if self.estimator is not None:  # the run's noise table, row k
            W = ca.MX(ca.DM(b.w[0][:n * self.n_w]))
            w = W[ca.fmin(k, n - 1) * self.n_w + ca.DM(np.arange(self.n_w))]
        outs = self.sample(z, k, w, ca.MX(ca.DM(b.theta[0])), ca.MX(ca.DM(b.columns[0])), ca.MX(ca.DM(b.grid)))
        names = self.output_names
        y = [z[:self.nx], outs[1 + names.index("u")]]
        y += [outs[1 + names.index(r)] for r in self.controller.outputs]
        return ca.Function(name, [z, k], [outs[0], ca.vertcat(*y)], ["z", "k"], ["z_next", "y"])

    def start(self, run) -> np.ndarray:
        """The loop state ``s`` at the start of ``run`` (its start state, alive, no input yet, ``z0``, the
        filter's start)."""
        x0 = plant_start(self.problem, run.x0)
        e0 = [] if self.estimator is None else self.estimator.start(x0)
        return np.concatenate([x0, [1.0], np.zeros(2 * NU), self.controller.z0, e0])

    def results(self, roads, runs, *, duration: float, config: dict | None = None, **kw) -> list[SimResult]:
        """``run`` (``duration`` [s]) as one ``SimResult`` per run (``assemble``)."""
        tab = roads if isinstance(roads, RoadTable) else road_table(roads)
        b = self.run(tab, runs, duration=duration, **kw)
        return [assemble(self, tab, b, i, duration, config) for i in range(len(b.runs))]


def _single_call(loop: Loop, b: ChunkBatch, s: np.ndarray, rows):
    """``call(k) -> (s_next, outputs)`` of the compiled sample (its C entry) or of the Function (CasADi)."""
    col, th, grid = b.columns[0], b.theta[0], b.grid
    w = b.w[0].reshape(-1, loop.n_w)
    if loop.single_entry is None:
        fn = dense_call(loop.single)
        state = {"s": s}

        def call_vm(k):
            out = fn(state["s"], float(k), w[k], th, col, grid)
            state["s"] = np.asarray(out[0], float).ravel()
            return state["s"], [np.asarray(o, float).ravel() for o in out[1:]]

        return call_vm
    ws = loop.single_entry.workspace()
    bufs = [np.zeros(loop.n_s), np.zeros(loop.n_s)]
    bufs[0][:] = s
    kbuf = np.zeros(1)
    outs = [np.zeros(r) for r in rows]
    a = [x.ctypes.data for x in bufs]
    fixed = (th.ctypes.data, col.ctypes.data, grid.ctypes.data)
    optr = [o.ctypes.data for o in outs]
    state = {"i": 0}

    def call_c(k):
        i = state["i"]
        kbuf[0] = k
        ws((a[i], kbuf.ctypes.data, w[k].ctypes.data, *fixed), [a[1 - i], *optr])
        state["i"] = 1 - i
        return bufs[1 - i].copy(), [o.copy() for o in outs]

    return call_c


def samples_of(duration: float, sample_time: float) -> int:
    """round(duration / sample_time) (both [s]), at least 1; ValueError naming ``duration`` otherwise."""
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} is not allowed; expected a number > 0 [s]")
    n = int(round(duration / sample_time))
    if n < 1:
        raise ValueError(f"duration = {duration!r} is shorter than one sample ({sample_time:g} s)")
    return n


def build_loop(problem: Problem, controller: LoopController, *, capacity: int, plant_dt: float = 1e-3,
               n_steps: int = 1, fall: float | None = None, contact: str = "switching",
               smoothing: float | None = None, record_steps: bool = False, jit: bool = True,
               on_compile=None, plant_parameters: bool = False, substeps: int | None = None,
               sensing=None) -> Loop:
    """The closed loop of ``controller`` on ``problem``'s plant (built once per graph, cached in memory and on disk).

    Parameters
    ----------
    capacity : int
        Rows of the road tables it runs on (``RoadTable.capacity``).
    plant_dt : float
        Plant RK4 step [s]; ``n_steps`` steps per sample (the sample time ``plant_dt * n_steps``).
    fall : float, optional
        Fall angle [rad] (default the problem's; ``math.inf`` never stops at a fall).
    contact, smoothing
        The plant's tyre law (``model.contact_force``).
    record_steps : bool
        Also record the plant at every RK4 step inside a sample (``PLANT_OUTPUTS``).
    jit : bool
        Compile with gcc (a failed build runs on CasADi's VM and says so: ``compiled`` False).
    on_compile : callable, optional
        Called just before gcc runs.
    plant_parameters : bool
        The plant's parameters (``model.params``) are an input of every run (``Run.plant``; default the
        problem's) instead of numbers compiled into the loop: riders and tyres that differ, on one library.
    substeps : int, optional
        RK4 steps per plant step (default ``model.rk4_substeps`` of the problem; per-run parameters that make
        the slip mode faster than the problem's need more).
    sensing : sensors.Sensing, optional
        The controller acts on an EKF's estimate from these sensors (``estimator.loop_estimator``), their noise
        drawn from each run's ``Run.seed``; None (ideal): on the plant's state.
    """
    fall = problem.limits.fall_angle if fall is None else float(fall)
    key = digest("loop", params(problem), problem.contact, problem.limits, problem.motor, controller.key, capacity,
                 plant_dt, n_steps, fall, contact, smoothing, record_steps, jit and controller.compilable,
                 *(("plant parameters", substeps) if plant_parameters or substeps is not None else ()),
                 *(("sensing", repr(sensing)) if sensing is not None else ()))

    def build() -> Loop:
        t0 = time.perf_counter()
        est = None if sensing is None else loop_estimator(problem, sensing, plant_dt,
                                                          parametric=plant_parameters, contact=contact)
        sample = _sample(problem, controller, plant_dt, n_steps, capacity, fall, contact, smoothing, record_steps,
                         substeps, plant_parameters, est)
        m1, m2 = BLOCK if controller.sample_time else LAW_BLOCK
        chunk = unroll(unroll(sample, m1, "sample_block"), m2, "sample_chunk")
        (fn, single), compiled, (entry, single_entry) = compile_entries(
            [chunk, sample], jit=jit and controller.compilable, prefix="loop", on_compile=on_compile,
            cflags=LOOP_CFLAGS)
        return Loop(problem=problem, controller=controller, sample=sample, chunk=fn, single=single,
                    plant_dt=plant_dt, n_steps=n_steps, capacity=capacity, compiled=compiled,
                    build_s=time.perf_counter() - t0, contact=contact, smoothing=smoothing, fall=fall, entry=entry,
                    single_entry=single_entry, parametric=plant_parameters, estimator=est)

    loop = _LOOPS.get(key, build)
    return loop if loop.controller is controller else loop.replaced(controller)
