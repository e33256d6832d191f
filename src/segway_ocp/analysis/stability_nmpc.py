"""The NMPC runs of the stability sweeps and obstacle maps: ``nmpc`` (RTI with the road preview) and
``nmpc-nopreview`` (the same NMPC told that the road ahead is flat at the height under the wheel now).

``spec`` is any object with the ``SweepSpec`` fields ``problem``, ``controller``, ``duration``, ``dt``,
``theta0_deg``, ``settle_s`` and ``jit`` (``analysis.stability.SweepSpec``, ``analysis.obstacles``).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .. import nmpc as _nmpc
from .._casadi import BoundedCache, digest
from ..controllers import start_state
from ..model import contact_force
from ..problem import Problem
from ..road import Road
from ..simulate import plant_step
from .run_records import ComfortStatus, plant_trajectory, run_record, undefined_comfort

__all__ = ["FlatAhead", "nmpc_run", "nmpc_record"]

_NMPCS = BoundedCache(1)  # one built NMPC at a time: each holds compiled code


class FlatAhead:
    """The road as ``nmpc-nopreview``'s preview sees it: flat ahead at the height under the wheel now.

    Duck-types the two ``Road`` reads of the NMPC's preview (``NMPC.preview(road, x_pos, speed)`` reads
    heights and slopes along ``s = x_pos + speed t``, ``s[0] = x_pos``): the height is ``road.height(s[0])``
    everywhere [m] and the slope 0 [-]. The plant rides ``road`` itself.
    """

    def __init__(self, road: Road):
        self.road = road
        self.label = f"{road.label}, previewed as flat ahead"

    def height(self, s) -> np.ndarray:
        """The height under the wheel, ``road.height(s[0])`` [m], at every s [m]."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        return np.full(s.shape, float(self.road.height(s[:1])[0]))

    def slope(self, s) -> np.ndarray:
        """Zero slope [-] at every s [m]."""
        return np.zeros(np.atleast_1d(np.asarray(s, dtype=float)).shape)


def _on_road(problem: Problem, res, road: Road):
    """An NMPC run's record with the road, tyre force and contact of the road the plant rode."""
    rd = np.vstack([road.height(res.x[0]), road.slope(res.x[0])])
    F_c = np.asarray(contact_force(problem, "switching").map(res.x.shape[1])(res.x, rd)).ravel()
    return replace(res, road=rd, F_c=F_c, contact=F_c > 0, config=dict(res.config, road_label=road.label))


def nmpc_run(spec, road: Road, speed: float):
    """One NMPC run of the sweep's controller on ``road`` at ``speed`` [m/s] (RTI, plant at ``spec.dt``, no solve
    deadline, from ``start_state(speed, theta0)``); ``nmpc-nopreview`` previews ``FlatAhead(road)``.

    The NMPC is compiled (``spec.jit``) once per speed; the plant of each road runs on CasADi's virtual machine
    (``simulate.plant_step(..., jit=False)``: no compile per road, the steps ``plant_trajectory`` replays).
    """
    v = float(speed)
    nm = _NMPCS.get(digest(repr(spec.problem), v, spec.jit),
                    lambda: _nmpc.build_nmpc(spec.problem, v, mode="rti", jit=spec.jit))
    x0 = start_state(v, math.radians(spec.theta0_deg))
    cfg = {"problem": spec.problem.name, "controller": spec.controller}
    plant = plant_step(spec.problem, road, spec.dt, round(nm.dt / spec.dt), jit=False)
    seen = road if spec.controller == "nmpc" else FlatAhead(road)
    res = _nmpc.run_nmpc(spec.problem, seen, duration=spec.duration, speed=v, x0=x0, nmpc=nm, deadline=None,
                         plant_dt=spec.dt, jit=spec.jit, config=cfg, plant=plant)
    return res if seen is road else _on_road(spec.problem, res, road)


def nmpc_record(spec, road: Road, speed: float) -> dict:
    """The ``RUN_VARIABLES`` of ``nmpc_run`` at ``speed`` [m/s] (comfort from the plant replayed at ``spec.dt``)."""
    res = nmpc_run(spec, road, speed)
    if res.fell:
        return run_record(spec, res)
    plant = plant_trajectory(spec, road, res)
    if plant is None:
        return {**run_record(spec, res), **undefined_comfort(ComfortStatus.REPLAY_MISMATCH)}
    return run_record(spec, res, plant)
