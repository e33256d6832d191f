"""The one registry of controllers: a name, how to make the controller at a speed, and its loop.

Every job that takes a controller by name (the command lines, the stability maps, the obstacle search) reads
``CONTROLLERS``. A new controller is one file with a ``make`` function and one ``register`` call::

    def make(problem, speed, settings) -> sample.LoopController: ...
    register("pd-soft", make, description="PD balance, half the bandwidth")

``make`` returns the controller designed for ``speed`` [m/s]; ``settings`` holds what a job passes through
(``jit``, the NMPC's ``options``, the LQR's sample time ``dt``). This module imports nothing heavy: a command
line can list the names without loading CasADi. ``shared`` says whether one compiled loop serves every speed (a law whose
gains are run parameters: its loop is compiled once, every run carries its own ``c``); otherwise the map
builds the controller per speed (the NMPC: its DLQR terminal cost and fallback are designed at the speed).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
    from .problem import Problem
    from .sample import Loop, LoopController

__all__ = ["Entry", "CONTROLLERS", "register", "make", "loop", "names"]


@dataclass(frozen=True)
class Entry:
    """A registered controller: ``make(problem, speed, settings) -> LoopController``."""

    name: str
    make: Callable
    shared: bool = True
    description: str = ""


CONTROLLERS: dict[str, Entry] = {}
_GAINS: dict = {}  # LQR gains per (problem, speed, sample time): small arrays


def register(name: str, make_fn: Callable, *, shared: bool = True, description: str = "") -> Entry:
    """Add (or replace) the controller ``name``; returns its entry."""
    if not (isinstance(name, str) and name and "," not in name and name.strip() == name):
        raise ValueError(f"name = {name!r} is not allowed; expected a non-empty name without commas or spaces")
    CONTROLLERS[name] = Entry(name, make_fn, shared, description)
    return CONTROLLERS[name]


def names() -> tuple:
    """The registered names, in registration order."""
    return tuple(CONTROLLERS)


def _entry(name: str) -> Entry:
    if name not in CONTROLLERS:
        raise ValueError(f"controller = {name!r} is not allowed; expected one of {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name]


def make(name: str, problem: Problem, speed: float, **settings) -> LoopController:
    """The controller ``name`` designed for ``problem`` at ``speed`` [m/s]."""
    return _entry(name).make(problem, float(speed), settings)


def loop(name: str, problem: Problem, speed: float, *, capacity: int, plant_dt: float = 1e-3,
         sample_time: float | None = None, jit: bool = True, stop_on_fall: bool = True, on_compile=None,
         record_steps: bool = False, plant_parameters: bool = False, substeps: int | None = None,
         sensing=None, **settings) -> Loop:
    """The closed loop of controller ``name`` at ``speed`` [m/s] on road tables of ``capacity``.

    The sample time is the controller's own (the NMPC's ``dt``) or ``sample_time`` (default ``plant_dt``) [s],
    a whole number of plant steps ``plant_dt`` [s]. ``record_steps``: the plant at every step too, where a
    sample spans several (``sample.PLANT_OUTPUTS``). ``plant_parameters``, ``substeps``: ``sample.build_loop``'s
    (each run's own plant parameters); ``sensing`` (a ``sensors.Sensing``): the controller acts on the EKF's
    estimate (``sample.build_loop``).
    """
    ctrl = make(name, problem, speed, jit=jit, on_compile=on_compile, sensing=sensing, **settings)
    h = ctrl.sample_time or (plant_dt if sample_time is None else float(sample_time))
    n_steps = int(round(h / plant_dt))
    if n_steps < 1 or abs(n_steps * plant_dt - h) > 1e-9 * h:
        raise ValueError(f"plant_dt = {plant_dt!r} is not allowed; the sample time {h:g} s must be a whole number "
                         "of plant steps")
    from .sample import build_loop  # noqa: PLC0415 - CasADi only when a loop is built

    fall = problem.limits.fall_angle if stop_on_fall else math.inf
    return build_loop(problem, ctrl, capacity=capacity, plant_dt=plant_dt, n_steps=n_steps, fall=fall, jit=jit,
                      on_compile=on_compile, record_steps=record_steps and n_steps > 1,
                      plant_parameters=plant_parameters, substeps=substeps, sensing=sensing)


# ----------------------------------------------------------------------------------------------------------------
# the controllers of the package

def _lqr(problem: Problem, speed: float, settings) -> LoopController:
    """The LQR at ``speed``: continuous (``lqr.design_lqr``), or discrete at ``settings["dt"]`` [s]."""
    from .controllers import linear_feedback  # noqa: PLC0415 - the heavy imports only when a controller is made
    from .lqr import design_dlqr, design_lqr  # noqa: PLC0415

    dt = settings.get("dt")
    key = (repr(problem), speed, dt)
    if key not in _GAINS:
        if len(_GAINS) >= 4096:  # a --perturb --redesign map: one design per (seed, speed)
            _GAINS.pop(next(iter(_GAINS)))
        _GAINS[key] = (design_lqr(problem, speed) if dt is None else design_dlqr(problem, dt, speed)).K
    name = "LQR" if dt is None else f"DLQR (dt = {dt:g} s)"
    return linear_feedback(_GAINS[key], name=name).loop_controller()


def _pd(problem: Problem, speed: float, settings) -> LoopController:
    from .controllers import pd_balance  # noqa: PLC0415

    return pd_balance(problem).loop_controller()


def _open(problem: Problem, speed: float, settings) -> LoopController:
    from .controllers import linear_feedback  # noqa: PLC0415

    # zero gains: u = 0 exactly, through the same compiled loop as the other fixed-gain laws
    return linear_feedback([[0.0] * 6] * 2, name="open loop").loop_controller()


def _nmpc(preview: bool, prediction: str = "model", name: str = "nmpc"):
    def make_nmpc(problem: Problem, speed: float, settings) -> LoopController:
        from .nmpc import NMPCOptions, build_nmpc  # noqa: PLC0415 - the NMPC sits above this module
        from .nmpc.controller import nmpc_controller  # noqa: PLC0415

        opts = settings.get("options") or NMPCOptions.from_problem(problem, mode="rti",
                                                                   jit=settings.get("jit", True))
        if settings.get("sensing") is not None:  # the preview from the scanner: as far as it reaches
            from .sensors import scanner_reach  # noqa: PLC0415

            opts = opts.replace(preview_reach=scanner_reach(settings["sensing"], speed))
        nm = build_nmpc(problem, speed, options=opts.replace(prediction=prediction),
                        on_compile=settings.get("on_compile"))
        ctrl = nmpc_controller(nm, name=name)
        if not preview:
            ctrl = dataclasses.replace(ctrl, meta={**ctrl.meta, "preview": False})
        return ctrl

    return make_nmpc


register("lqr", _lqr, description="continuous-time LQR about upright at the run's speed (python-control)")
register("pd", _pd, description="PD balance of the pitch, proportional speed hold")
register("open", _open, description="zero torques")
register("nmpc", _nmpc(True), shared=False, description="the NMPC (RTI) with the road previewed")
register("nmpc-nopreview", _nmpc(False, name="nmpc-nopreview"), shared=False,
         description="the same NMPC told that the road ahead is flat at the height under the wheel")
register("nmpc-rolling", _nmpc(True, "rolling", "nmpc-rolling"), shared=False,
         description="the NMPC predicting with a rolling wheel (on a slip plant: 6 states, no slip law; "
                     "on a rolling plant the same as nmpc)")
