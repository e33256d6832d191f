"""The checks of a stability sweep's definition (``analysis.stability.SweepSpec``): its grid, its times and its
plant step, each refused with ValueError naming the field, the value and what is allowed."""

from __future__ import annotations

import math

from .. import registry
from ..problem import Problem
from ..road import class_table

__all__ = ["check_plant_dt"]

CONTROLLERS = registry.CONTROLLERS


def _shared(name: str) -> bool:
    return registry.CONTROLLERS[name].shared


def _fmt(x) -> str:
    return f"{x:g}" if isinstance(x, (int, float)) and not isinstance(x, bool) else repr(x)


def _check_grid(spec) -> tuple:
    """Validated (classes, speeds, seeds) of a spec; raises ValueError naming the field."""
    table = class_table(spec.problem)
    if spec.controller not in CONTROLLERS:
        raise ValueError(f"controller = {spec.controller!r} is not allowed; expected one of "
                         f"{', '.join(registry.names())}")
    classes = tuple(spec.classes)
    if not classes or any(c not in table for c in classes) or len(set(classes)) != len(classes):
        raise ValueError(f"classes = {classes!r} is not allowed; expected distinct classes of problem "
                         f"{spec.problem.name!r}: {', '.join(sorted(table))}")
    speeds = tuple(float(v) for v in spec.speeds_kmh)
    if not speeds or not all(math.isfinite(v) and 0 <= v <= 200 for v in speeds) or any(
            b <= a for a, b in zip(speeds, speeds[1:])):
        raise ValueError(f"speeds_kmh = {speeds!r} is not allowed; expected increasing speeds in [0, 200]")
    seeds = tuple(int(s) for s in spec.seeds)
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds = {spec.seeds!r} is not allowed; expected distinct integers >= 0")
    return classes, speeds, seeds


def check_plant_dt(problem: Problem, controller: str, dt: float) -> None:
    """The plant RK4 step ``dt`` [s] of a sweep: in (0, 0.005] s, and for the NMPC a whole fraction of its sample
    time; raises ValueError naming ``dt``."""
    if not (math.isfinite(dt) and 0 < dt <= 5e-3):
        raise ValueError(f"dt = {_fmt(dt)} is not allowed; expected a step in (0, 0.005] s (comfort needs "
                         "a sampling rate of 200 Hz or more)")
    if not _shared(controller):  # a controller with a sample time of its own (the NMPC's)
        h = problem.nmpc.dt
        n = round(h / dt)
        if n < 1 or abs(n * dt - h) > 1e-9 * h:
            largest = h / math.ceil(h / 5e-3)
            raise ValueError(f"dt = {_fmt(dt)} is not allowed with controller {controller!r}: the NMPC sample time "
                             f"{h:g} s must be a whole number of plant steps, e.g. dt = {largest:g}")


def _check_times(spec) -> None:
    """Validate duration, dt, theta0, settle and threshold; raises ValueError naming the field."""
    if not (math.isfinite(spec.duration) and 1 <= spec.duration <= 3600):
        raise ValueError(f"duration = {_fmt(spec.duration)} is not allowed; expected a time in [1, 3600] s (comfort "
                         "needs a record of 1 s)")
    check_plant_dt(spec.problem, spec.controller, spec.dt)
    fall = spec.problem.limits.fall_angle_deg
    if not (math.isfinite(spec.theta0_deg) and abs(spec.theta0_deg) < fall):
        raise ValueError(f"theta0_deg = {_fmt(spec.theta0_deg)} is not allowed; expected |theta0| below the fall "
                         f"angle {fall:g} deg")
    if not (math.isfinite(spec.settle_s) and 0 <= spec.settle_s <= spec.duration - 1.0):
        raise ValueError(f"settle_s = {_fmt(spec.settle_s)} is not allowed; expected a time in [0, duration - 1 "
                         f"s] = [0, {spec.duration - 1.0:g}] s (comfort needs 1 s after it)")
    if not (math.isfinite(spec.threshold) and 0 <= spec.threshold < 1):
        raise ValueError(f"threshold = {_fmt(spec.threshold)} is not allowed; expected a probability in [0, 1)")
