"""Linearisation about the upright operating point, natural frequencies and critical speeds.

The job's library: everything is in ``linear.analysis`` (its module notes: conventions, methods, limits); its names load
from there on first use, so ``python -m segway_ocp.linear --help`` and a bad flag import no CasADi, SciPy or
python-control. The command line is ``segway_ocp.cli.linear`` (``python -m segway_ocp.linear``).
"""

__all__ = ["Linearization", "Mode", "linearize", "natural_modes", "closed_loop_modes", "critical_speed",
           "excitation_band", "seed_claim", "controllability", "report", "markdown", "SEED_CRITICAL_SPEED",
           "COORDINATES"]


def __getattr__(name):
    """The package's names, imported from ``linear.analysis`` on first use (a submodule reached as an attribute too)."""
    import importlib

    if name in __all__:
        value = getattr(importlib.import_module(".analysis", __name__), name)
        globals()[name] = value
        return value
    try:
        return importlib.import_module(f".{name}", __name__)
    except ModuleNotFoundError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
