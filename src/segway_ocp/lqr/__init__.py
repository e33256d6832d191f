"""LQR about the upright operating point, designed with python-control.

The job's library: everything is in ``lqr.design`` (its module notes: conventions, methods, limits); its names load
from there on first use, so ``python -m segway_ocp.lqr --help`` and a bad flag import no CasADi, SciPy or
python-control. The command line is ``segway_ocp.cli.lqr`` (``python -m segway_ocp.lqr``).
"""

from .._lazy import lazy_getattr

__all__ = ["LQRDesign", "LoopMargin", "design_lqr", "design_dlqr", "lqr_controller", "lqr_gain", "dlqr_gain",
           "riccati_residual", "GAIN_MARGIN_RTOL"]


__getattr__ = lazy_getattr(__name__, dict.fromkeys(__all__, 'design'), globals())
