"""Simulation: fixed-step RK4 (compiled CasADi loops) and CVODES, open or closed loop, over a road.

The job's library: everything is in ``simulate.runs`` (its module notes: conventions, methods, limits); its names load
from there on first use, so ``python -m segway_ocp.simulate --help`` and a bad flag import no CasADi, SciPy or
python-control. The command line is ``segway_ocp.cli.simulate`` (``python -m segway_ocp.simulate``).
"""

__all__ = ["simulate", "simulate_batch", "batch_runs", "plant_step", "check_run_length", "INTEGRATORS",
           "MAX_SAMPLES", "MAX_STEPS", "EVENT_CAP"]


def __getattr__(name):
    """The package's names, imported from ``simulate.runs`` on first use (a submodule reached as an attribute too)."""
    import importlib

    if name in __all__:
        value = getattr(importlib.import_module(".runs", __name__), name)
        globals()[name] = value
        return value
    try:
        return importlib.import_module(f".{name}", __name__)
    except ModuleNotFoundError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
