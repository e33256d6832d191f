"""LQR about the upright operating point, designed with python-control.

The job's library: everything is in ``lqr.design`` (its module notes: conventions, methods, limits); its names load
from there on first use, so ``python -m segway_ocp.lqr --help`` and a bad flag import no CasADi, SciPy or
python-control. The command line is ``segway_ocp.cli.lqr`` (``python -m segway_ocp.lqr``).
"""

__all__ = ["LQRDesign", "LoopMargin", "design_lqr", "design_dlqr", "lqr_controller", "lqr_gain", "dlqr_gain",
           "riccati_residual", "GAIN_MARGIN_RTOL"]


def __getattr__(name):
    """The package's names, imported from ``lqr.design`` on first use (a submodule reached as an attribute too)."""
    import importlib

    if name in __all__:
        value = getattr(importlib.import_module(".design", __name__), name)
        globals()[name] = value
        return value
    try:
        return importlib.import_module(f".{name}", __name__)
    except ModuleNotFoundError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
