"""segway_ocp: a self-balancing two-wheeler (cart-inverted pendulum, Kelvin-Voigt tyre) over ISO 8608 roads.

One CasADi model derived from a Lagrangian (``model``), ISO 8608 roads (``road``), RK4/CVODES simulation
(``simulate``), linearisation and LQR, NMPC, the seed paper's analyses and stability maps.

Public API (SPEC section 4)::

    from segway_ocp import load_problem, ode, energy, Road

The caches of compiled code, roads and designs: ``caches()`` (name -> size, entries held, where) and
``clear_caches()`` (``disk=True`` also removes the compiled libraries kept between processes).
"""

from ._version import __version__
from .problem import Problem, ProblemError, load_problem

__all__ = ["__version__", "load_problem", "Problem", "ProblemError", "ode", "energy", "Road", "RoadError", "caches",
           "clear_caches"]

# the CasADi parts load on first use: ``python -m segway_ocp.<job> --help`` does not wait seconds for casadi
_LAZY = {"ode": "model", "energy": "model", "Road": "road", "RoadError": "road", "caches": "_casadi",
         "clear_caches": "_casadi"}


def __getattr__(name):
    """``ode``, ``energy``, ``Road``, ``RoadError``, ``caches`` and ``clear_caches``, imported on first use."""
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
