"""Variation and mismatch (issue 19, SPEC section 2b's "riders that differ"): a parameter varied along a map axis,
or drawn per run.

- ``--vary NAME=v1,v2,...``: any scalar of the problem file by its dotted name (``problem.NUMERIC_PARAMETERS``);
  each value is a problem of its own (``problem.with_parameter``: the file's own checks), so every controller is
  designed on it; the map gains a dimension named after the parameter.
- ``--perturb NAME=uniform:LO:HI``: a plant parameter (``problem.PLANT_PARAMETERS``) drawn per road seed. The
  draw is a function of the seed and the name alone (``draw``), so every class and speed of a map sees the same
  vehicle on the same seed, and a resumed map draws the same. The plant runs on its drawn value (the compiled
  loop takes the plant's parameters per run: ``sample.build_loop(..., plant_parameters=True)``); every controller
  keeps its design on the nominal problem (mismatch) unless ``redesign``: then a law whose gains are run
  parameters (``lqr``, ``pd``) is designed on each run's drawn vehicle. The NMPC's OCP is one compiled graph per
  design, so it has no per-run redesign (refused).

The maps along ``--vary`` are ``analysis.stability_compare.run_varied``.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass

import numpy as np

from .. import registry
from ..model import params, rk4_substeps
from ..problem import BOUNDS, PLANT_PARAMETERS, Problem, ProblemError, parameter_value, with_parameter

__all__ = ["perturbed_runs", "Perturbation", "parse_perturbation", "parse_vary", "draw", "drawn_problem",
           "loop_substeps", "DISTRIBUTIONS", "with_parameter"]

DISTRIBUTIONS = ("uniform",)  #: the draws ``--perturb`` offers (bounded: every value physical)


@dataclass(frozen=True)
class Perturbation:
    """A plant parameter drawn per run: ``name`` (dotted) uniform on [``low``, ``high``] (SI)."""

    name: str
    low: float
    high: float
    distribution: str = "uniform"

    def text(self) -> str:
        """The request as the command line writes it."""
        return f"{self.name}={self.distribution}:{self.low:g}:{self.high:g}"


def _fmt(v) -> str:
    return repr(v) if not isinstance(v, float) else f"{v:g}"


def parse_perturbation(text: str, problem: Problem, flag: str = "--perturb") -> Perturbation:
    """``NAME=uniform:LO:HI`` for ``problem``; a ProblemError (one line, naming ``flag``) for a name that is not a
    plant parameter, a distribution not offered, or a range outside the parameter's physical bounds."""
    name, sep, dist = str(text).partition("=")
    name = name.strip()
    if not sep or not name or not str(text).isascii():  # float() reads other scripts' digits too
        raise ProblemError(f"{flag} {text!r} is not allowed; expected NAME=uniform:LO:HI with digits 0-9, e.g. "
                           "vehicle.m=uniform:65:135")
    if name not in PLANT_PARAMETERS:
        raise ProblemError(f"{flag} {name!r} is not allowed; expected a plant parameter drawn per run, one of "
                           f"{', '.join(PLANT_PARAMETERS)} (--vary takes the others)")
    parameter_value(problem, name, flag)
    if name == "vehicle.r" and problem.motor is not None:
        raise ProblemError(f"{flag} {name!r} is not allowed for problem {problem.name!r}: its [motor] envelope "
                           "reads the wheel radius of the design (vary it with --vary instead)")
    kind, *nums = dist.split(":")
    if kind not in DISTRIBUTIONS or len(nums) != 2:
        raise ProblemError(f"{flag} {text!r} is not allowed; expected {name}=uniform:LO:HI (a bounded draw: an "
                           f"unbounded one such as a normal can give a non-physical {name})")
    try:
        lo, hi = (float(v) for v in nums)
    except ValueError:
        raise ProblemError(f"{flag} {text!r} is not allowed; LO and HI must be numbers") from None
    b_lo, b_hi, inc = BOUNDS[name]
    ok = all(math.isfinite(v) and (v >= b_lo if inc else v > b_lo) and v <= b_hi for v in (lo, hi))
    if not (ok and lo < hi):
        raise ProblemError(f"{flag} {text!r} is not allowed; expected LO < HI, both in "
                           f"{'[' if inc else '('}{b_lo:g}, {b_hi:g}] ({name}'s physical range)")
    for v in (lo, hi):  # the file's own rules at both ends (a uniform draw stays between them)
        with_parameter(problem, name, v, flag)
    return Perturbation(name, lo, hi)


def parse_vary(text: str, problem: Problem, flag: str = "--vary") -> tuple[str, tuple[float, ...]]:
    """``NAME=v1,v2,...`` for ``problem``: the dotted name and its values (distinct, in the order given; each one
    a problem the file's checks accept). A ProblemError (one line) otherwise."""
    name, sep, vals = str(text).partition("=")
    name = name.strip()
    if not sep or not name or not vals.strip() or not str(text).isascii():  # float() reads other scripts' digits
        raise ProblemError(f"{flag} {text!r} is not allowed; expected NAME=V1,V2,... with digits 0-9, e.g. "
                           "contact.mu=0.2,0.5,0.8")
    parameter_value(problem, name, flag)
    items = [v.strip() for v in vals.split(",")]
    values = []
    for item in items:
        try:
            v = float(item)
        except ValueError:
            raise ProblemError(f"{flag} {name}: value {item!r} is not allowed; expected numbers, comma-separated"
                               ) from None
        values.append(int(v) if name == "nmpc.horizon" and v == int(v) else v)
    if len(set(values)) != len(values):
        raise ProblemError(f"{flag} {text!r} is not allowed; the values must be distinct")
    for v in values:
        with_parameter(problem, name, v, flag)
    return name, tuple(values)


def draw(p: Perturbation, seed: int) -> float:
    """The value of ``p`` for road seed ``seed``: a function of (seed, name) alone (NumPy's PCG64 seeded by both)."""
    rng = np.random.default_rng([int(seed), zlib.crc32(p.name.encode())])
    return float(p.low + (p.high - p.low) * rng.random())


def drawn_problem(problem: Problem, perturbations, seed: int) -> Problem:
    """``problem`` with every perturbation's draw for ``seed``."""
    for p in perturbations:
        problem = with_parameter(problem, p.name, draw(p, seed), "--perturb")
    return problem


def loop_substeps(problem: Problem, perturbations, dt: float) -> int:
    """RK4 steps per plant step ``dt`` [s] that hold for every vehicle of the draws: the most of the ranges'
    corners (the slip pole grows with the load; 1 without slip)."""
    corners = [problem]
    for p in perturbations:
        corners = [with_parameter(c, p.name, v, "--perturb") for c in corners for v in (p.low, p.high)]
    return max(rk4_substeps(c, dt) for c in corners)


def perturbed_runs(spec, runs, seeds) -> list:
    """``runs`` (one per seed of ``seeds``) on their seeds' drawn vehicles (``Run.plant``) and, with
    ``spec.redesign``, with the controller designed on that vehicle at the run's speed (``Run.c``)."""
    out = []
    for r, s in zip(runs, seeds):
        drawn = drawn_problem(spec.problem, spec.perturb, s)
        c = registry.make(spec.controller, drawn, r.speed, jit=spec.jit).c if spec.redesign else None
        out.append(dataclasses.replace(r, plant=params(drawn), c=c))
    return out
