"""segway_ocp: a self-balancing two-wheeler (cart-inverted pendulum, Kelvin-Voigt tyre) over ISO 8608 roads.

One CasADi model derived from a Lagrangian (``model``), ISO 8608 roads (``road``), RK4/CVODES simulation
(``simulate``), linearisation and LQR, NMPC, the seed paper's analyses and stability maps.

Public API (SPEC section 4)::

    from segway_ocp import load_problem, ode, energy, Road

The caches of compiled code, roads and designs: ``caches()`` (name -> size, entries held, where) and
``clear_caches()`` (``disk=True`` also removes the compiled libraries kept between processes).
"""

from ._casadi import caches, clear_caches
from ._version import __version__
from .model import energy, ode
from .problem import Problem, ProblemError, load_problem
from .road import Road, RoadError

__all__ = ["__version__", "load_problem", "Problem", "ProblemError", "ode", "energy", "Road", "RoadError", "caches",
           "clear_caches"]
