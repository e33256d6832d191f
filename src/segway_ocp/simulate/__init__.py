"""Simulation: fixed-step RK4 (compiled CasADi loops) and CVODES, open or closed loop, over a road.

The job's library: everything is in ``simulate.runs`` (its module notes: conventions, methods, limits); its names load
from there on first use, so ``python -m segway_ocp.simulate --help`` and a bad flag import no CasADi, SciPy or
python-control. The command line is ``segway_ocp.cli.simulate`` (``python -m segway_ocp.simulate``).
"""

from .._lazy import lazy_getattr

__all__ = ["simulate", "simulate_batch", "batch_runs", "plant_step", "check_run_length", "INTEGRATORS",
           "MAX_SAMPLES", "MAX_STEPS", "EVENT_CAP"]


__getattr__ = lazy_getattr(__name__, dict.fromkeys(__all__, 'runs'), globals())
