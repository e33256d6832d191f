"""Stability maps: Monte Carlo over road class x speed x road seed, with rider comfort and lift-off, local or on Dask.

For one problem and one controller, every run starts at the one start state of SPEC section 3a,
``controllers.start_state(v, theta0) = [0, 0, theta0, v, 0, 0]`` (the model's road cannot excite pitch at
theta = 0), and rides an ISO 8608 road at a constant reference speed for ``duration`` seconds. Each run gives a
record; the records fill an ``xarray.Dataset`` with dims ``class`` x ``speed`` [km/h] x ``seed``, summarised per
cell (class, speed) and per class (``analysis.stability_stats``).

Conventions
-----------
- Speeds are km/h in the Dataset, the CSV and on the command line (m/s inside the simulator, SPEC section 1).
- Roads: one profile per (class, seed), ``Road.iso8608(class, length, seed)``, faded in over the road's lead-in
  (SPEC section 3a), ``length = v_max duration + 10 m`` for the fastest speed of the sweep (the profile is
  periodic beyond it); every class sees the same realisation per seed. Where the roads are linear in their
  height (no wheel envelope) the smoothest class's roads, scaled by sqrt(Gd_c / Gd_ref) inside the loop, serve
  every class; enveloped roads (``gradient`` problems) are each class's own roads, unscaled, in their own table
  columns (``sweep_roads``, ``sweep_table``): a table is data, so neither needs a compile of its own.

Per-run record (``RUN_VARIABLES``)
----------------------------------
fell and when, pitch max/RMS, speed error, torque RMS and peaks, saturated fraction, flight fraction and
lift-offs (``SimResult.metrics``), the dynamic load coefficient DLC = std(F_c) / F_static over the run (F_static
the tyre force of ``model.contact_force`` at the flat-road equilibrium), and ISO 2631-1 comfort at the body mass:
its acceleration (``body_acceleration``) weighted with Wk (vertical) and Wd (fore-aft), evaluated after
``settle_s`` (the initial tilt recovery and the filters' start-up): a_w, VDV, MTVV, crest factor per axis, the
vibration total value a_v = (a_wx^2 + a_wz^2)^(1/2) (ISO 2631-1 8.2.3, comfort: k = 1 on every axis; the model
is planar, a_wy = 0) and its Annex C band. ``comfort_status`` (``ComfortStatus``) says whether comfort was
computed, and if not why; its measures are NaN then. The plant step ``dt`` is at most 5 ms, so every comfort
record is sampled at 200 Hz or more, as the weightings (to 80-100 Hz) need.

Tasks and scale
---------------
A task is pure: ``run_task(spec, task) -> records``, one cell: all seeds of one (class, speed) as one batch of
runs on the compiled closed loop of a ``registry`` controller (``analysis.stability_loop``, ``sample.Loop``; the
runs on threads). The roads are data: the cell's roads are columns of a ``loop.RoadTable`` and every table of
one capacity runs on the same compiled code, so the fixed-gain laws (``lqr``, ``pd``, ``open``: one
``linear_feedback`` structure, the gains per run) compile once per sweep, the NMPC once per DLQR design (its
terminal cost and fallback are designed at the speed), never per road or class, and cached on disk between
processes. A cell is the unit of checkpointing (``analysis.checkpoints``), so an interrupted sweep loses at most
the cells in flight. No record depends on the machine's load: time is never part of a run. ``nmpc-nopreview`` is
the same compiled NMPC with its preview flag off: the road ahead flat at the height under the wheel now; the
plant rides the real road. The NMPC samples at 50 Hz, too slow for the comfort weightings: comfort and DLC come
from the plant at every step of ``dt``, recorded by the sample itself (``sample.PLANT_OUTPUTS``).

Execution: in-process (tasks in order, each batch's map on threads), or on Dask: a ``distributed.Client``
(``local_client``: a LocalCluster with one single-threaded worker process per core, or an existing cluster by
address, ``connect``); a lost worker's tasks are rerun (``retries``), results are placed by (class, speed,
seed), so the Dataset equals the in-process one exactly (same code, same compiler).

Notes
-----
With ``road_force = "vertical"`` (the seed's law, the ``paper`` problem) the road acts only vertically and
enters the pitch equation only through -m L sin(theta) ydd: once the controller has removed the initial tilt the
road can destabilise the pitch only parametrically. With ``"gradient"`` (the ``transporter``) the tyre force also
pushes the wheel back on every slope (SPEC section 2a), which reaches the pitch directly.
"""

from __future__ import annotations

import functools
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from .._casadi import BoundedCache, check_interrupt, digest
from .. import registry
from ..controllers import batch_runs
from ..loop import RoadTable, road_table
from ..model import ode
from ..problem import Problem
from ..road import Road, class_table
from . import checkpoints, comfort, variation
from . import stability_loop as _sl
from .cluster import WORKER_ENVIRON, connect, local_client, submit_tasks
from .run_records import _acceleration_function as body_acceleration_function
from .run_records import (RUN_VARIABLES, ComfortStatus, body_acceleration, dtype_of, plant_trajectory, run_record,
                          static_load)
from .sweep_checks import _check_grid, _check_times, check_plant_dt
from .stability_stats import CELL_VARIABLES, critical_speeds, summarize, summary_csv, wilson_interval

__all__ = ["CONTROLLERS", "RUN_VARIABLES", "CELL_VARIABLES", "ComfortStatus", "SweepSpec", "Task", "SweepResult",
           "plan_tasks", "sweep_roads", "sweep_table", "prepare_loops",
           "run_task", "run_sweep", "body_acceleration", "plant_trajectory", "run_record", "static_load", "summarize",
           "summary_csv", "wilson_interval", "critical_speeds", "connect", "local_client", "WORKER_ENVIRON"]

#: controller names: fixed-gain feedback and the NMPC, all on the compiled closed loop
#: (``nmpc-nopreview``: the same NMPC told that the road ahead is flat at the height under the wheel now)
CONTROLLERS = registry.CONTROLLERS  #: the registry's controllers (names)


def _shared(name: str) -> bool:
    """One compiled loop serves every speed (a law whose gains are run parameters)."""
    return registry.CONTROLLERS[name].shared

# ----------------------------------------------------------------------------------------------------------------
# the sweep's definition


@dataclass(frozen=True, kw_only=True)
class SweepSpec:
    """What a sweep computes (everything a record depends on).

    Attributes
    ----------
    problem : Problem
    controller : str
        A ``registry`` name: ``lqr`` (``lqr.design_lqr(problem, v).K`` per speed), ``pd``
        (``controllers.pd_balance``), ``open`` (no input), ``nmpc`` (``nmpc.build_nmpc(problem, v, mode="rti")``
        per speed), ``nmpc-nopreview`` (the same NMPC told the road ahead is flat), or one registered by the user.
    classes : tuple of str
        Road classes of the problem's table.
    speeds_kmh : tuple of float
        Reference speeds [km/h], increasing, in [0, 200].
    seeds : tuple of int
        Road seeds (one profile each, shared by all classes and speeds).
    duration : float
        Simulated time per run [s].
    dt : float
        RK4 step of the plant [s], at most 5 ms; the comfort records are sampled at 1 / dt. With ``nmpc`` the
        NMPC's sample time must be a whole number of steps.
    theta0_deg : float
        Initial pitch [deg].
    settle_s : float
        Start of every record left out of the comfort measures [s] (at least 1 s must remain).
    threshold : float
        P(fall) above which a speed is critical [-].
    jit : bool
        JIT-compile the simulation loops and the NMPC (False: CasADi's virtual machine, for quick tests).
    perturb : tuple of variation.Perturbation
        Plant parameters drawn per road seed (``analysis.variation``): each run's plant on its own vehicle.
    redesign : bool
        With ``perturb``: the controller designed on each run's drawn vehicle (a law with run gains only);
        False: on the nominal problem (mismatch).
    """

    problem: Problem
    controller: str
    classes: tuple
    speeds_kmh: tuple
    seeds: tuple
    duration: float = 20.0
    dt: float = 1e-3
    theta0_deg: float = 5.0
    settle_s: float = 3.0
    threshold: float = 0.05
    jit: bool = True
    perturb: tuple = ()
    redesign: bool = False
    sensing: str = "ideal"  #: ``sensors.load_sensing``'s name or file: what the controllers read
    compute_delay: int = 0  #: samples between the state an input is computed from and the sample it is applied in

    def __post_init__(self):
        object.__setattr__(self, "sensing", str(self.sensing))
        if self.compute_delay not in (0, 1) or isinstance(self.compute_delay, bool):
            raise ValueError(f"compute_delay = {self.compute_delay!r} is not allowed; expected 0 or 1 samples")
        if self.sensing != "ideal":
            from ..sensors import load_sensing  # noqa: PLC0415 - refused in one line (ProblemError) before work

            load_sensing(self.sensing)
        classes, speeds, seeds = _check_grid(self)
        _check_times(self)
        object.__setattr__(self, "perturb", tuple(self.perturb))
        if self.redesign and not self.perturb:
            raise ValueError("redesign = True is not allowed without perturb; expected a parameter drawn per run")
        if self.redesign and not _shared(self.controller):
            raise ValueError(f"redesign = True is not allowed with controller {self.controller!r}: its design is one "
                             "compiled graph, not a run parameter; expected a law with run gains (lqr, pd)")
        object.__setattr__(self, "classes", classes)
        object.__setattr__(self, "speeds_kmh", speeds)
        object.__setattr__(self, "seeds", seeds)

    @property
    def ref_class(self) -> str:
        """The problem's smoothest class: the road bank is built at it and scaled to the others."""
        table = class_table(self.problem)
        return min(table, key=lambda c: (table[c], c))

    def scale(self, road_class: str) -> float:
        """Height factor sqrt(Gd_class / Gd_ref) of a class [-]."""
        table = class_table(self.problem)
        return math.sqrt(table[road_class] / table[self.ref_class])

    @property
    def road_length(self) -> float:
        """Length of the road bank's profiles [m]: the fastest run's distance plus 10 m."""
        return max(self.speeds_kmh) / 3.6 * self.duration + 10.0

    @property
    def n_runs(self) -> int:
        """Runs in the sweep: classes x speeds x seeds."""
        return len(self.classes) * len(self.speeds_kmh) * len(self.seeds)

    @functools.cached_property
    def _key(self) -> str:
        from .. import __version__

        parts = (checkpoints.FORMAT, __version__, checkpoints.code_digest(self.controller),
                 digest(ode(self.problem, "switching").serialize()), _controller_setup(self), repr(self.problem),
                 self.controller, float(self.duration), float(self.dt), float(self.theta0_deg),
                 float(self.settle_s), round(self.road_length, 9), self.seeds, self.ref_class, bool(self.jit),
                 *((tuple(p.text() for p in self.perturb), bool(self.redesign)) if self.perturb else ()),
                 *(("sensing", repr(self.sensors)) if self.sensing != "ideal" else ()),
                 *(("compute delay", self.compute_delay) if self.compute_delay else ()))
        return digest(*parts)[:16]

    @property
    def sensors(self):
        """The ``sensors.Sensing`` of ``sensing`` (None: ideal)."""
        from ..sensors import load_sensing  # noqa: PLC0415

        return load_sensing(self.sensing)

    def key(self) -> str:
        """Digest of everything a cell's records depend on, the code and its version included (not the class
        and speed lists themselves, nor the threshold)."""
        return self._key

    def describe(self) -> dict:
        """The spec as JSON-able metadata."""
        return {"problem": self.problem.name, "controller": self.controller, "classes": list(self.classes),
                "speeds_kmh": list(self.speeds_kmh), "seeds": list(self.seeds), "duration_s": self.duration,
                "dt_s": self.dt, "theta0_deg": self.theta0_deg, "settle_s": self.settle_s,
                "threshold": self.threshold, "ref_class": self.ref_class, "road_length_m": self.road_length,
                **({"perturb": [p.text() for p in self.perturb], "redesign": self.redesign} if self.perturb else {}),
                **({"sensing": self.sensing, "sensing_set": repr(self.sensors)} if self.sensing != "ideal" else {}),
                **({"compute_delay": self.compute_delay} if self.compute_delay else {}), "key": self.key()}


@dataclass(frozen=True)
class Task:
    """One unit of work: the runs of ``seeds`` at (``road_class``, ``speed_kmh``)."""

    road_class: str
    speed_kmh: float
    seeds: tuple


@dataclass(frozen=True, eq=False)
class SweepResult:
    """A finished sweep.

    Attributes
    ----------
    dataset : xarray.Dataset
        Run variables (class, speed, seed), cell variables (class, speed), ``critical_speed_kmh`` (class).
    computed, resumed : tuple of (class, speed_kmh)
        Cells computed by this call, and cells loaded from checkpoints.
    messages : tuple of str
        One line per checkpoint that could not be used or written, and per stale temporary file removed.
    wall_s : float
        Wall time of the call [s].
    """

    dataset: object
    computed: tuple
    resumed: tuple
    messages: tuple
    wall_s: float


def plan_tasks(spec: SweepSpec) -> list[Task]:
    """The sweep's tasks: one per cell (all seeds in one batch), class by class for the fixed-gain laws, speed by
    speed for the NMPC (its compiled loop is built per speed and kept while the speed's cells go by)."""
    if _shared(spec.controller):
        return [Task(c, v, spec.seeds) for c in spec.classes for v in spec.speeds_kmh]
    return [Task(c, v, spec.seeds) for v in spec.speeds_kmh for c in spec.classes]


# ----------------------------------------------------------------------------------------------------------------
# controllers, roads

# the reference roads and every class's (enveloped) roads, and their tables: the NMPC's tasks go speed by speed,
# each speed through every class (the default map: 8 classes x 20 roads, about 200 MB of tables)
_ROADS = BoundedCache(9)
_TABLES = BoundedCache(8)
_ENVELOPED = BoundedCache(8)


def _controller_setup(spec: SweepSpec) -> str:
    """Digest of the controller's structure (its graph at the first speed; its gains follow from the problem)."""
    return digest(spec.controller, "sample loop", registry.make(spec.controller, spec.problem,
                                                                spec.speeds_kmh[0] / 3.6, jit=spec.jit).key)


def _bank(spec: SweepSpec, road_class: str) -> list[Road]:
    key = digest(repr(spec.problem), road_class, round(spec.road_length, 9), spec.seeds)
    return _ROADS.get(key, lambda: [Road.iso8608(road_class, spec.road_length, seed=s, problem=spec.problem)
                                    for s in spec.seeds])


def sweep_roads(spec: SweepSpec, road_class: str) -> tuple[list[Road], float]:
    """The roads of ``road_class`` for every seed of the sweep, as the loop's table holds them, and their factor.

    Returns
    -------
    (roads, scale)
        ISO 8608 roads (``Road.iso8608``, ``spec.road_length`` long, one per seed) and the factor [-] the loop
        multiplies their heights with. Where the problem's roads are linear in their height (faded, not
        enveloped) the reference class's roads serve every class: ``scale = spec.scale(road_class)``. A wheel
        envelope (``gradient`` problems, SPEC section 3a) is not linear in the height: each class then has its
        own enveloped roads and ``scale = 1`` (a table's columns: no compile of their own).
    """
    if not _enveloped(spec.problem):
        return _bank(spec, spec.ref_class), spec.scale(road_class)
    return _bank(spec, road_class), 1.0


def _enveloped(problem: Problem) -> bool:
    """Whether the problem's ISO roads carry a wheel envelope (a short probe road of the smoothest class)."""
    def probe():
        table = class_table(problem)
        ref = min(table, key=lambda c: (table[c], c))
        return "envelope_radius_m" in Road.iso8608(ref, 20.0, seed=0, problem=problem).meta

    return _ENVELOPED.get(repr(problem), probe)


def sweep_table(spec: SweepSpec, classes) -> tuple[RoadTable, dict]:
    """One road table for ``classes``: a column per (class, seed), and (class, seed) -> (column, scale).

    Linear roads: the reference class's column per seed serves every class with its factor
    ``spec.scale(class)``; enveloped roads: each class's own roads, scale 1 (``sweep_roads``). Every table of a
    sweep has the same capacity (one road length and grid), so one compiled loop serves all of them.
    """
    classes = tuple(classes)

    def build():
        roads, where = [], {}
        for c in classes:
            bank, scale = sweep_roads(spec, c)
            if scale == 1.0 or not roads:
                base = len(roads)
                roads.extend(bank)
            for j, s in enumerate(spec.seeds):
                where[(c, s)] = (base + j, float(scale))
        return road_table(roads), where

    return _TABLES.get(digest(repr(spec.problem), classes, round(spec.road_length, 9), spec.seeds), build)


def _capacity(spec: SweepSpec) -> int:
    """The road tables' capacity of a sweep (one road of its length on its grid)."""
    road = Road.iso8608(spec.ref_class, spec.road_length, seed=spec.seeds[0], problem=spec.problem)
    return road_table([road]).capacity


def prepare_loops(spec: SweepSpec) -> float:
    """Build (compile, or load from the disk cache) every compiled loop the sweep uses; returns the wall time [s].

    Called by the client before a Dask sweep: the workers then load the libraries from the disk cache instead of
    each compiling its own (a worker on another machine without that cache still compiles its own once).
    """
    t0 = time.perf_counter()
    cap = _capacity(spec)
    for v in spec.speeds_kmh[:1] if _shared(spec.controller) else spec.speeds_kmh:
        _sl.loop_for(spec, cap, v / 3.6)
    body_acceleration_function(spec.problem, "switching")  # the records' compiled library
    return time.perf_counter() - t0


def _task_runs(spec: SweepSpec, task: Task, where: dict) -> list:
    """The runs of one cell (``controllers.batch_runs``: the one start state), each on its (class, seed) column;
    with ``spec.perturb`` each on its seed's drawn vehicle (``Run.plant``; with ``redesign`` its gains too)."""
    cfg = {"road": task.road_class, "problem": spec.problem.name, "controller": spec.controller}
    cols = [where[(task.road_class, s)] for s in task.seeds]
    runs = batch_runs([task.speed_kmh / 3.6] * len(task.seeds), theta0=math.radians(spec.theta0_deg),
                      road=[c[0] for c in cols], scale=[c[1] for c in cols],
                      config=[dict(cfg, seed=s) for s in task.seeds])
    runs = [replace(r, seed=s) for r, s in zip(runs, task.seeds)]  # the sensors' noise: the road's seed
    return variation.perturbed_runs(spec, runs, task.seeds) if spec.perturb else runs


def _cell_records(spec: SweepSpec, task: Task, progress) -> list[dict]:
    """The records of one cell: its seeds as one batch on the compiled loop."""
    v = task.speed_kmh / 3.6
    tab, where = sweep_table(spec, (task.road_class,))
    loop = _sl.loop_for(spec, tab.capacity, v)
    recs, _ = _sl.batch_records(spec, loop, tab, _task_runs(spec, task, where), spec.duration, progress)
    return recs


def run_task(spec: SweepSpec, task: Task, progress: Callable[[float], None] | None = None) -> dict:
    """Run one task; pure (same arguments, same records, in any process).

    Parameters
    ----------
    spec : SweepSpec
    task : Task
    progress : callable, optional
        Called with the simulated time reached by the task's batch [s].

    Returns
    -------
    dict
        ``RUN_VARIABLES`` name -> ndarray (len(task.seeds),), in the order of ``task.seeds``.
    """
    recs = _cell_records(spec, task, progress)
    return {k: np.array([r[k] for r in recs], dtype=dtype_of(k)) for k in RUN_VARIABLES}


# ----------------------------------------------------------------------------------------------------------------
# the sweep


def _empty_dataset(spec: SweepSpec):
    import xarray as xr

    shape = (len(spec.classes), len(spec.speeds_kmh), len(spec.seeds))
    data = {}
    for name, (unit, desc) in RUN_VARIABLES.items():
        dt = dtype_of(name)
        fill = False if dt is bool else (-1 if np.issubdtype(dt, np.integer) else np.nan)
        data[name] = (("class", "speed", "seed"), np.full(shape, fill, dtype=dt), {"units": unit,
                                                                                     "long_name": desc})
    coords = {"class": ("class", np.array(spec.classes, dtype=object)),
              "speed": ("speed", np.array(spec.speeds_kmh, dtype=float), {"units": "km/h"}),
              "seed": ("seed", np.array(spec.seeds, dtype=np.int64))}
    for p in spec.perturb:  # each seed's drawn value: a coordinate along seed named after the parameter
        coords[p.name] = ("seed", np.array([variation.draw(p, s) for s in spec.seeds]),
                          {"long_name": f"drawn per seed: {p.text()}", "redesign": int(spec.redesign)})
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update({"title": f"stability map: {spec.problem.name}, controller {spec.controller}",
                     "spec": json.dumps(spec.describe()),
                     "comfort_labels": json.dumps(list(comfort.COMFORT_LABELS))})
    return ds


class _Collector:
    """Places finished tasks into the Dataset, checkpoints finished cells, reports progress and messages."""

    def __init__(self, spec, ds, folder, tasks, progress, on_cell, on_message):
        self.spec, self.ds, self.folder = spec, ds, folder
        self.progress, self.on_cell, self.on_message = progress, on_cell, on_message
        self.remaining = {}
        for t in tasks:
            cell = (t.road_class, t.speed_kmh)
            self.remaining[cell] = self.remaining.get(cell, 0) + 1
        self.computed, self.resumed, self.messages = [], [], []
        self.done_s = 0.0

    def message(self, text: str) -> None:
        self.messages.append(text)
        if self.on_message is not None:
            self.on_message(text)

    def place(self, task: Task, records: dict) -> None:
        i = self.spec.classes.index(task.road_class)
        j = self.spec.speeds_kmh.index(task.speed_kmh)
        ks = [self.spec.seeds.index(s) for s in task.seeds]
        for name, values in records.items():
            self.ds[name].values[i, j, ks] = values

    def tick(self, n_runs: int) -> None:
        self.done_s += n_runs * self.spec.duration
        if self.progress is not None:
            self.progress(self.done_s)

    def resume(self, cell) -> bool:
        """Load a checkpointed cell; True if it was valid and placed."""
        rec, msg = checkpoints.load_cell(self.folder, key=self.spec.key(), seeds=self.spec.seeds,
                                         road_class=cell[0], speed_kmh=cell[1],
                                         dtypes={k: dtype_of(k) for k in RUN_VARIABLES})
        if msg:
            self.message(msg)
        if rec is None:
            return False
        self.place(Task(cell[0], cell[1], self.spec.seeds), rec)
        self.resumed.append(cell)
        del self.remaining[cell]
        return True

    def finish(self, task: Task, records: dict) -> None:
        self.place(task, records)
        self.tick(len(task.seeds))
        cell = (task.road_class, task.speed_kmh)
        self.remaining[cell] -= 1
        if self.remaining[cell]:
            return
        if self.folder is not None:
            i, j = self.spec.classes.index(cell[0]), self.spec.speeds_kmh.index(cell[1])
            msg = checkpoints.save_cell(self.folder, key=self.spec.key(), seeds=self.spec.seeds,
                                        road_class=cell[0], speed_kmh=cell[1],
                                        records={k: self.ds[k].values[i, j] for k in RUN_VARIABLES})
            if msg:
                self.message(msg)
        self.computed.append(cell)
        if self.on_cell is not None:
            self.on_cell(*cell)


def _run_in_process(spec, todo, col: _Collector) -> None:
    for task in todo:
        base = col.done_s
        cb = None if col.progress is None else (lambda t, b=base, n=len(task.seeds): col.progress(b + n * t))
        col.finish(task, run_task(spec, task, cb))
        check_interrupt()  # a Ctrl-C that CasADi turned into an error of its own still stops the sweep


def _run_on_dask(spec, todo, col: _Collector, client, retries: int) -> None:
    if todo:
        prepare_loops(spec)  # compiled here once (disk cache): the workers load the libraries, none compiles
    # tasks sharing work (a class's road bank for the laws, a speed's NMPC loop) prefer one worker
    group = (lambda t: t.road_class) if _shared(spec.controller) else (lambda t: t.speed_kmh)
    submit_tasks(client, run_task, spec, todo, col.finish, retries=retries, group=group,
                 name=lambda k, t: f"stability-{spec.key()}-{{call}}-{k}-{t.road_class}-{t.speed_kmh!r}-{t.seeds[0]}")


def run_sweep(spec: SweepSpec, *, client=None, checkpoint: str | Path | None = None, resume: bool = True,
              retries: int = 3, progress: Callable[[float], None] | None = None,
              on_cell: Callable[[str, float], None] | None = None,
              on_message: Callable[[str], None] | None = None,
              on_plan: Callable[[int, int], None] | None = None) -> SweepResult:
    """Run (or resume) a sweep.

    Parameters
    ----------
    spec : SweepSpec
    client : distributed.Client, optional
        Run the tasks on this Dask cluster; None runs them in this process, in order.
    checkpoint : path, optional
        Folder for the cell checkpoints (a subfolder named ``spec.key()`` is used). None: no checkpoints.
    resume : bool
        Load the valid checkpoints found there instead of recomputing their cells (False: compute every cell;
        the checkpoints are then overwritten cell by cell as the new ones finish, none is deleted up front).
    retries : int
        Dask retries of a task whose worker failed or that raised.
    progress : callable, optional
        Called with the simulated seconds run so far by this call (cells read from checkpoints not counted).
    on_cell : callable, optional
        Called with (class, speed_kmh) after each finished cell is stored (and checkpointed).
    on_message : callable, optional
        Called with each one-line message as it arises (also collected in ``SweepResult.messages``).
    on_plan : callable, optional
        Called once before any run with the number of cells read from checkpoints and the number in the map.

    Returns
    -------
    SweepResult
    """
    t0 = time.perf_counter()
    folder = Path(checkpoint) / spec.key() if checkpoint is not None else None
    tasks = plan_tasks(spec)
    col = _Collector(spec, _empty_dataset(spec), folder, tasks, progress, on_cell, on_message)
    if folder is not None:
        for f in checkpoints.clean_stale_temporaries(folder):
            col.message(f"removed {f}, a temporary file left by an interrupted checkpoint write")
        if resume:
            for cell in list(col.remaining):
                col.resume(cell)
    todo = [t for t in tasks if (t.road_class, t.speed_kmh) in col.remaining]
    if on_plan is not None:
        on_plan(len(col.resumed), len(spec.classes) * len(spec.speeds_kmh))
    if client is None:
        _run_in_process(spec, todo, col)
    else:
        _run_on_dask(spec, todo, col, client, retries)
    summarize(col.ds, spec.threshold)
    return SweepResult(dataset=col.ds, computed=tuple(col.computed), resumed=tuple(col.resumed),
                       messages=tuple(col.messages), wall_s=time.perf_counter() - t0)
