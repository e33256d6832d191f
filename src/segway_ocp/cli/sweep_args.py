"""The sweep flags' parsers of ``python -m segway_ocp.stability``: speeds, classes, ``--vary`` and ``--perturb``
(each a one-line ``UsageError`` naming the flag, the value and what is allowed)."""

from __future__ import annotations

import math

from ..problem import Problem, ProblemError
from . import common as cli

__all__ = ["PROG", "exact_number", "parse_speeds", "parse_classes", "variation_args"]

PROG = "python -m segway_ocp.stability"


def exact_number(x) -> str:
    """``analysis.stability_stats.exact_number`` (imported on first use); a name (a sensor set) as it is."""
    from ..analysis.stability_stats import exact_number as exact

    if isinstance(x, str):
        return x
    return exact(x)


def parse_speeds(text: str) -> tuple:
    """``start:stop:step`` (stop included), ``a,b,c`` or one value, in km/h, each in [0, 200], increasing."""
    allowed = "expected START:STOP:STEP (stop included) or a comma list, in km/h within [0, 200], increasing"
    if not str(text).isascii():  # float() reads other scripts' digits
        raise cli.UsageError(f"--speeds {text!r} is not allowed; {allowed}, with digits 0-9")
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            a, b, st = parts
            if not (all(math.isfinite(x) for x in parts) and st > 0 and b >= a):
                raise ValueError
            n = int(math.floor((b - a) / st + 1e-9)) + 1
            if n > 1000:
                raise ValueError
            values = tuple(round(a + k * st, 9) for k in range(n))
        else:
            values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise cli.UsageError(f"--speeds {text!r} is not allowed; {allowed}") from None
    if not values or not all(math.isfinite(v) and 0 <= v <= 200 for v in values) or any(
            b <= a for a, b in zip(values, values[1:])):
        raise cli.UsageError(f"--speeds {text!r} is not allowed; {allowed}")
    return values


def parse_classes(text: str | None, problem: Problem) -> tuple:
    """``A-H`` (the problem's classes in that range), ``A,C,H`` or a mix; None: all of the problem's classes."""
    from ..road import class_table

    table = class_table(problem)
    allowed = sorted(table)
    if text is None:
        return tuple(allowed)
    chosen = []
    for item in str(text).upper().replace(" ", "").split(","):
        if len(item) == 3 and item[1] == "-" and item[0] in "ABCDEFGH" and item[2] in "ABCDEFGH" \
                and item[0] <= item[2]:
            picked = [c for c in allowed if item[0] <= c <= item[2]]
            if not picked:
                raise cli.UsageError(f"--classes {text!r}: problem {problem.name!r} has no class in {item}; it "
                                     f"has {', '.join(allowed)}")
        elif item in table:
            picked = [item]
        else:
            raise cli.UsageError(f"--classes {text!r} is not allowed; expected classes of problem "
                                 f"{problem.name!r} ({', '.join(allowed)}) as a range like A-H or a list like A,C,H")
        chosen.extend(c for c in picked if c not in chosen)
    return tuple(sorted(chosen))


def variation_args(args, problem) -> tuple:
    """(perturbations, (name, values) or None) of ``--perturb`` and ``--vary``, checked before any work."""
    from ..analysis import variation

    if args.vary is not None and len(args.vary) > 1:
        raise cli.UsageError(f"--vary {' --vary '.join(args.vary)} is not allowed; expected one --vary (one map "
                             "axis; the other parameters can be drawn per run with --perturb)")
    try:
        perturb = tuple(variation.parse_perturbation(t, problem) for t in (args.perturb or ()))
        vary = None if args.vary is None else variation.parse_vary(args.vary[0], problem)
    except ProblemError as exc:
        raise cli.UsageError(str(exc)) from None
    names = [p.name for p in perturb]
    if len(set(names)) != len(names):
        raise cli.UsageError(f"--perturb {', '.join(names)} is not allowed; each parameter at most once")
    controllers = getattr(args, "controllers", ())
    if vary is not None and vary[0].startswith("nmpc.") and not any(c.startswith("nmpc") for c in controllers):
        raise cli.UsageError(f"--vary {vary[0]} is not allowed with --controller {','.join(controllers)}: only the "
                             "NMPC reads [nmpc]; expected an nmpc controller among them")
    if vary is not None and vary[0] in names:
        raise cli.UsageError(f"--vary {vary[0]} is not allowed together with --perturb {vary[0]}; expected another "
                             "parameter")
    if args.redesign and not perturb:
        raise cli.UsageError("--redesign is not allowed without --perturb; expected a parameter drawn per run")
    from ..registry import CONTROLLERS  # noqa: PLC0415

    fixed = [c for c in controllers if args.redesign and (not CONTROLLERS[c].shared or c == "open")]
    if fixed:
        raise cli.UsageError(f"--redesign is not allowed with --controller {fixed[0]}: its design is "
                             + ("no design (zero torques)" if fixed[0] == "open" else
                                "one compiled graph, not a run parameter")
                             + "; expected laws with run gains designed on the problem (lqr, pd)")
    return perturb, vary
