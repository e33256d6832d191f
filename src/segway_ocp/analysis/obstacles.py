"""Obstacle maps: the highest curb (or bump) a controller survives against speed, by bisection on the height.

A second kind of stability boundary beside the ISO maps (``analysis.stability``): for one problem, one
controller and one speed, the vehicle starts at SPEC section 3a's start state ``start_state(v, theta0)`` on a
flat road with one obstacle (``Road.obstacle``: ``curb:H`` or ``bump:H:L``, after the 5 m lead-in and gap, so at
``start_m`` = 10 m; enveloped for ``gradient`` problems) and rides at constant reference speed until
``after_s`` seconds after the time v t = start_m at which the wheel reaches the obstacle. The run survives
if it does not fall (|theta| <= the fall angle) and does not diverge.

The boundary is found on the grid of heights k ``resolution`` (k = 1, 2, ...), up to ``h_max``: with
survival assumed monotone in the height (lower obstacles are survived if higher ones are), a search between a
survived k_lo (k = 0: the flat road) and a failed k_hi gives the highest survived grid height k_lo
``resolution`` and the lowest failed (k_lo + 1) ``resolution``. ``highest_passing`` bisects (one height per
step, about log2(h_max / resolution) runs); ``highest_passing_batched`` tests ``width`` heights spread over the
bracket per round, one batch of runs per round (about log_(width + 1)(h_max / resolution) rounds), and finds
the same bracket for a monotone survival. Both neighbours are run, so the answer is checked at its edge (not
assumed from the search's path).

The runs are those of the sweeps, on the compiled closed loop (``analysis.stability_loop``): the heights of a
round are columns of one road table (roads as data: no compile per height), every speed's roads of one length
(that of the fastest speed; the run ends long before the road does), so one compile serves every height and
speed of a law (``lqr``, ``pd``), and one per speed the NMPC (``nmpc``, ``nmpc-nopreview``: the preview flag).
``reference_run`` is the same run on the run's own road, one sample at a time from Python (``Loop.run_each``),
for checks.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .. import registry
from ..controllers import Run
from ..loop import road_table
from ..problem import Problem
from ..road import OBSTACLE_HEIGHT_RANGE, Road
from ..sample import assemble
from . import stability_loop as _sl
from .stability import check_plant_dt

__all__ = ["BoundStatus", "Bisection", "ObstacleSpec", "ObstacleRun", "highest_passing", "highest_passing_batched",
           "obstacle_road", "obstacle_run", "obstacle_runs", "reference_run", "obstacle_limit", "obstacle_limits"]


class BoundStatus(enum.IntEnum):
    """How a bisection ended."""

    BRACKETED = 0  #: the highest passing grid height and the next one (failing) are both known
    ABOVE_RANGE = 1  #: even ``upper`` passes: the boundary is above the range searched
    NONE_PASS = 2  #: even the first grid height fails: the boundary is below ``resolution``

    @property
    def message(self) -> str:
        """One line saying how the bisection ended."""
        return {0: "bracketed: the next grid height fails", 1: "every height up to the upper bound passes",
                2: "the lowest grid height already fails"}[int(self)]


@dataclass(frozen=True)
class Bisection:
    """The result of ``highest_passing``.

    Attributes
    ----------
    highest : float
        Highest grid height that passes (0.0 when none does) [same unit as ``resolution``].
    lowest_failing : float
        Lowest grid height that fails (NaN when every height up to ``upper`` passes).
    status : BoundStatus
    evaluations : dict
        Every height evaluated -> its outcome (True: passes).
    """

    highest: float
    lowest_failing: float
    status: BoundStatus
    evaluations: dict = field(default_factory=dict)


def highest_passing(passes: Callable[[float], bool], resolution: float, upper: float) -> Bisection:
    """The highest grid height k ``resolution`` <= ``upper`` for which ``passes`` holds, by integer bisection.

    Parameters
    ----------
    passes : callable
        height -> bool, assumed monotone (True up to a threshold, False above); 0 is taken to pass.
    resolution : float
        Grid step of the heights (> 0) [m, or the unit of the heights].
    upper : float
        Largest height searched (>= resolution) [m, as resolution]; the grid ends at floor(upper / resolution)
        steps.

    Returns
    -------
    Bisection
    """
    if not (math.isfinite(resolution) and resolution > 0):
        raise ValueError(f"resolution = {resolution!r} is not allowed; expected a step > 0")
    if not (math.isfinite(upper) and upper >= resolution):
        raise ValueError(f"upper = {upper!r} is not allowed; expected a height >= resolution {resolution:g}")
    seen: dict = {}

    def ok(k: int) -> bool:
        h = round(k * resolution, 12)
        if h not in seen:
            seen[h] = bool(passes(h))
        return seen[h]

    k_top = int(math.floor(upper / resolution + 1e-9))
    if ok(k_top):
        return Bisection(round(k_top * resolution, 12), math.nan, BoundStatus.ABOVE_RANGE, seen)
    lo, hi = 0, k_top
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if ok(mid):
            lo = mid
        else:
            hi = mid
    status = BoundStatus.NONE_PASS if lo == 0 else BoundStatus.BRACKETED
    return Bisection(round(lo * resolution, 12), round(hi * resolution, 12), status, seen)


def _spread(lo: int, hi: int, width: int) -> list[int]:
    """Up to ``width`` grid indices spread evenly strictly between lo and hi (all of them if fewer)."""
    if hi - lo - 1 <= width:
        return list(range(lo + 1, hi))
    return sorted({lo + max(1, min(hi - lo - 1, round(j * (hi - lo) / (width + 1)))) for j in range(1, width + 1)})


def highest_passing_batched(passes: Callable[[list], list], resolution: float, upper: float,
                            width: int = 8) -> Bisection:
    """``highest_passing`` with ``width`` heights evaluated per call of ``passes`` (a batch of runs per round).

    Parameters
    ----------
    passes : callable
        list of heights -> list of bool (each assumed monotone in the height, as for ``highest_passing``).
    resolution, upper : float
        As ``highest_passing`` [m].
    width : int
        Heights per round (>= 1); the first round holds the top of the range and ``width - 1`` heights below.

    Returns
    -------
    Bisection
        The bracket ``highest_passing`` finds for a monotone predicate.
    """
    highest_passing(lambda h: True, resolution, upper)  # the same checks of resolution and upper
    if not (isinstance(width, int) and width >= 1):
        raise ValueError(f"width = {width!r} is not allowed; expected an integer >= 1")
    seen: dict = {}
    k_top = int(math.floor(upper / resolution + 1e-9))
    lo, hi = 0, k_top + 1  # hi = k_top + 1: no failing height known yet
    ks = sorted({k_top, *_spread(0, k_top, width - 1)}) if width > 1 else [k_top]
    while True:
        todo = [round(k * resolution, 12) for k in ks if round(k * resolution, 12) not in seen]
        for h, ok in zip(todo, passes(todo)):
            seen[h] = bool(ok)
        ok_k = {k: seen[round(k * resolution, 12)] for k in ks}
        hi = min([k for k, ok in ok_k.items() if not ok and k > lo] + [hi])
        lo = max([k for k, ok in ok_k.items() if ok and k < hi] + [lo])
        if hi - lo <= 1:
            break
        ks = _spread(lo, hi, width)
    if hi > k_top:
        return Bisection(round(k_top * resolution, 12), math.nan, BoundStatus.ABOVE_RANGE, seen)
    status = BoundStatus.NONE_PASS if lo == 0 else BoundStatus.BRACKETED
    return Bisection(round(lo * resolution, 12), round(hi * resolution, 12), status, seen)


@dataclass(frozen=True, kw_only=True)
class ObstacleSpec:
    """What an obstacle map computes.

    Attributes
    ----------
    problem : Problem
    controller : str
        A ``registry`` name.
    kind : {"curb", "bump"}
    length : float or None
        Bump length L [m] (``bump`` only).
    speeds_kmh : tuple of float
        Reference speeds [km/h], each > 0.
    after_s : float
        Simulated time after the wheel reaches the obstacle [s].
    dt : float
        Plant RK4 step [s] (with an NMPC, a divisor of its sample time).
    theta0_deg : float
        Initial pitch [deg] (default 0).
    resolution, h_max : float
        Height grid step and largest height searched [m].
    jit : bool
        Compile the NMPC (the plants run on CasADi's virtual machine in any case).
    """

    problem: Problem
    controller: str
    kind: str = "curb"
    length: float | None = None
    speeds_kmh: tuple = (5.0, 10.0, 15.0, 20.0)
    after_s: float = 5.0
    dt: float = 1e-3
    theta0_deg: float = 0.0
    resolution: float = 0.005
    h_max: float = 0.3
    jit: bool = True
    sensing: str = "ideal"  #: what the controller reads (``sensors.load_sensing``)
    noise_seed: int = 0  #: with sensing: the seed of every run's noise and scan (``Run.seed``)

    @property
    def sensors(self):
        """The ``sensors.Sensing`` of ``sensing`` (None: ideal)."""
        from ..sensors import load_sensing  # noqa: PLC0415

        return load_sensing(self.sensing)

    def __post_init__(self):
        self.sensors  # noqa: B018 - a bad sensor set is refused here, in one line (ProblemError)
        if self.controller not in registry.CONTROLLERS:
            raise ValueError(f"controller = {self.controller!r} is not allowed; expected one of "
                             f"{', '.join(registry.names())}")
        if self.kind not in ("curb", "bump") or (self.kind == "bump") != (self.length is not None):
            raise ValueError(f"road = {self.kind!r} (length {self.length!r}) is not allowed; expected curb, or "
                             "bump with a length L [m]")
        speeds = tuple(float(v) for v in self.speeds_kmh)
        if not speeds or not all(math.isfinite(v) and 0 < v <= 200 for v in speeds):
            raise ValueError(f"speeds_kmh = {speeds!r} is not allowed; expected speeds in (0, 200] km/h")
        if not (math.isfinite(self.after_s) and 0 < self.after_s <= 600):
            raise ValueError(f"after_s = {self.after_s!r} is not allowed; expected a time in (0, 600] s")
        if not (math.isfinite(self.h_max) and self.resolution <= self.h_max <= OBSTACLE_HEIGHT_RANGE[1]):
            raise ValueError(f"h_max = {self.h_max!r} is not allowed; expected a height in [resolution, "
                             f"{OBSTACLE_HEIGHT_RANGE[1]:g}] m")
        check_plant_dt(self.problem, self.controller, self.dt)
        object.__setattr__(self, "speeds_kmh", speeds)

    def road_text(self, height: float) -> str:
        """The ``--road`` text of the obstacle of ``height`` [m]."""
        return f"curb:{height:.12g}" if self.kind == "curb" else f"bump:{height:.12g}:{self.length:.12g}"

    def describe(self) -> dict:
        """The spec as JSON-able metadata."""
        return {"problem": self.problem.name, "road_force": self.problem.contact.road_force,
                "controller": self.controller, "kind": self.kind, "length_m": self.length,
                "speeds_kmh": list(self.speeds_kmh), "after_s": self.after_s, "dt_s": self.dt,
                "theta0_deg": self.theta0_deg, "resolution_m": self.resolution, "h_max_m": self.h_max,
                **({"sensing": self.sensing, "sensing_set": repr(self.sensors), "noise_seed": self.noise_seed}
                   if self.sensing != "ideal" else {})}


@dataclass(frozen=True)
class ObstacleRun:
    """One run over one obstacle: ``survived`` (no fall, no divergence), max |theta| [deg], the run."""

    height: float
    speed_kmh: float
    survived: bool
    max_abs_theta_deg: float
    result: object


def _probe(spec: ObstacleSpec, height: float) -> Road:
    return Road.obstacle(spec.road_text(height), problem=spec.problem, length=20.0, envelope=False)


def obstacle_road(spec: ObstacleSpec, height: float, speed_kmh: float) -> tuple[Road, float]:
    """The obstacle road of ``height`` [m] and the run's duration [s] at ``speed_kmh``: the road as long as the
    run needs plus 10 m (``reference_run``)."""
    v = speed_kmh / 3.6
    probe = _probe(spec, height)
    duration = probe.meta["start_m"] / v + spec.after_s
    length = v * duration + probe.meta["start_m"] + 10.0
    return Road.obstacle(spec.road_text(height), problem=spec.problem, length=length), duration


def _common_length(spec: ObstacleSpec) -> float:
    """The length [m] of every road of the spec: the fastest speed's (``obstacle_road``)."""
    probe = _probe(spec, spec.resolution)
    return max(v / 3.6 * spec.after_s for v in spec.speeds_kmh) + 2 * probe.meta["start_m"] + 10.0


def _outcome(height, speed_kmh, res) -> ObstacleRun:
    ok = bool(not res.fell and np.all(np.isfinite(res.x)))
    return ObstacleRun(float(height), float(speed_kmh), ok, float(np.degrees(np.max(np.abs(res.x[2])))), res)


def _runs(spec: ObstacleSpec, heights, v: float) -> list[Run]:
    theta0 = math.radians(spec.theta0_deg)
    return [Run(speed=v, theta0=theta0, road=j, config={"road": spec.road_text(h)}, seed=spec.noise_seed)
            for j, h in enumerate(heights)]


def obstacle_runs(spec: ObstacleSpec, heights, speed_kmh: float) -> list[ObstacleRun]:
    """Run ``spec.controller`` at ``speed_kmh`` over the obstacles of ``heights`` [m]: one batch on the compiled
    loop (module notes), in the order of ``heights``."""
    heights = [float(h) for h in heights]
    v = speed_kmh / 3.6
    duration = _probe(spec, spec.resolution).meta["start_m"] / v + spec.after_s
    length = _common_length(spec)
    tab = road_table([Road.obstacle(spec.road_text(h), problem=spec.problem, length=length) for h in heights])
    loop = _sl.loop_for(spec, tab.capacity, v)
    b = loop.run(tab, _runs(spec, heights, v), duration=duration)
    return [_outcome(h, speed_kmh, assemble(loop, tab, b, j, duration)) for j, h in enumerate(heights)]


def obstacle_run(spec: ObstacleSpec, height: float, speed_kmh: float) -> ObstacleRun:
    """Run ``spec.controller`` at ``speed_kmh`` over the obstacle of ``height`` [m] (``obstacle_runs``)."""
    return obstacle_runs(spec, [height], speed_kmh)[0]


def reference_run(spec: ObstacleSpec, height: float, speed_kmh: float) -> ObstacleRun:
    """``obstacle_run`` (``height`` [m], ``speed_kmh`` [km/h]) on the run's own road (``obstacle_road``), one
    sample at a time from Python (``Loop.run_each``)."""
    road, duration = obstacle_road(spec, height, speed_kmh)
    v = speed_kmh / 3.6
    tab = road_table([road])
    loop = _sl.loop_for(spec, tab.capacity, v)
    b = loop.run_each(tab, _runs(spec, [height], v)[0], duration=duration)
    return _outcome(height, speed_kmh, assemble(loop, tab, b, 0, duration))


def obstacle_limit(spec: ObstacleSpec, speed_kmh: float, width: int = 8) -> tuple[Bisection, dict]:
    """The highest obstacle survived at ``speed_kmh`` [km/h]: (``Bisection`` in m, height [m] -> ``ObstacleRun``),
    ``width`` heights per batch (``highest_passing_batched``)."""
    runs: dict = {}

    def passes(hs: list) -> list:
        out = obstacle_runs(spec, hs, speed_kmh)
        runs.update({h: r for h, r in zip(hs, out)})
        return [r.survived for r in out]

    return highest_passing_batched(passes, spec.resolution, spec.h_max, width), runs


def obstacle_limits(spec: ObstacleSpec, progress: Callable[[float, Bisection], None] | None = None) -> dict:
    """``obstacle_limit`` at every speed of ``spec``: speed_kmh -> ``Bisection``; ``progress(speed, b)``."""
    out = {}
    for v in spec.speeds_kmh:
        out[v] = obstacle_limit(spec, v)[0]
        if progress is not None:
            progress(v, out[v])
    return out
