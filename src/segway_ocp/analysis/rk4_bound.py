"""How often a slip plant's RK4 step left its stability interval along a run (the ``slip_rk4_outside`` record).

The slip mode's pole at the tyre load F_c and forward speed xdot of a step is
lambda = slip_pole(problem, F_c, xdot) = -C_kappa F_c / max(|xdot|, v_low) g' M^-1 g (``model.slip_pole``, the
upright mass matrix); RK4 with the plant's substep h is stable on it while |lambda| h <= RK4_REAL_LIMIT. The
plant's substeps (``model.rk4_substeps``) hold that up to ``SLIP_LOAD_FACTOR`` times the static load at rest;
harder landings leave the interval for a moment (the friction then chatters within +-mu F_c). This module counts
those steps, so a map says where its slip plant was outside the bound instead of a README sentence.
"""

from __future__ import annotations

import numpy as np

from ..model import RK4_REAL_LIMIT, rk4_substeps, slip_pole
from ..problem import Problem

__all__ = ["plant_substep", "pole_per_load", "outside_share"]


def plant_substep(spec) -> float:
    """The plant's RK4 substep [s] of a sweep: ``spec.dt`` over the loop's substeps (the most over a perturbed
    range's corners, ``variation.loop_substeps``)."""
    if getattr(spec, "perturb", ()):
        from .variation import loop_substeps  # noqa: PLC0415

        return spec.dt / loop_substeps(spec.problem, spec.perturb, spec.dt)
    return spec.dt / rk4_substeps(spec.problem, spec.dt)


def pole_per_load(problem: Problem) -> float:
    """|lambda| max(|xdot|, v_low) / F_c [1/(s N) m/s]: the slip pole per unit load and inverse speed (0 without
    slip). It builds a CasADi Function (``model.slip_pole``): call it once, outside threads (CasADi's graph
    construction is not thread-safe)."""
    if not problem.contact.slip:
        return 0.0
    return abs(slip_pole(problem, 1.0, 0.0)) * problem.contact.v_low


def outside_share(problem: Problem, xdot, F_c, h: float, per_load: float) -> float:
    """The share of the steps (arrays xdot [m/s] and F_c [N] of one run) whose slip pole times the substep ``h``
    [s] lies outside RK4's real stability interval (``per_load`` from ``pole_per_load``); 0.0 on a rolling plant
    (no slip mode) or an empty run. NumPy only: safe in the records' threads."""
    if not problem.contact.slip:
        return 0.0
    xdot, F_c = np.asarray(xdot, float).ravel(), np.asarray(F_c, float).ravel()
    if not xdot.size:
        return 0.0
    lam = per_load * np.maximum(F_c, 0.0) / np.maximum(np.abs(xdot), problem.contact.v_low)
    return float(np.mean(lam * h > RK4_REAL_LIMIT))
