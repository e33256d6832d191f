"""Linearisation about the upright operating point, natural frequencies and critical speeds.

The job's library: everything is in ``linear.analysis`` (its module notes: conventions, methods, limits); its names load
from there on first use, so ``python -m segway_ocp.linear --help`` and a bad flag import no CasADi, SciPy or
python-control. The command line is ``segway_ocp.cli.linear`` (``python -m segway_ocp.linear``).
"""

from .._lazy import lazy_getattr

__all__ = ["Linearization", "Mode", "linearize", "natural_modes", "closed_loop_modes", "critical_speed",
           "excitation_band", "seed_claim", "controllability", "report", "markdown", "SEED_CRITICAL_SPEED",
           "COORDINATES"]


__getattr__ = lazy_getattr(__name__, dict.fromkeys(__all__, 'analysis'), globals())
