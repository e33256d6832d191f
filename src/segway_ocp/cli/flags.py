"""Flags that cannot be wrong silently: numbers within declared limits (ASCII digits only), no empty values, the
flags a command line set (so a job can refuse those it would ignore), and one-line errors (exit status 2).

``ArgParser.add_argument(..., type=float, limits=Limits(0, 200, unit="km/h"))``: a numeric flag without limits is
a programming error, so every number a job reads has been checked against what it allows before any work.
"""

from __future__ import annotations

import argparse
import math
import re
import sys

__all__ = ["UsageError", "Limits", "ArgParser", "parse", "fail", "refuse_unused", "MAX_SEED", "EXIT_USAGE",
           "EXIT_INTERRUPTED"]

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """A bad command-line value; reported as one line with exit status 2."""


class Limits:
    """The values a numeric flag allows: ``lo <= x <= hi`` (``open_lo``/``open_hi``: strict), said in messages."""

    def __init__(self, lo: float, hi: float, *, open_lo: bool = False, open_hi: bool = False, unit: str = ""):
        self.lo, self.hi, self.open_lo, self.open_hi, self.unit = lo, hi, open_lo, open_hi, unit

    def __contains__(self, x: float) -> bool:
        return (math.isfinite(x) and (x > self.lo if self.open_lo else x >= self.lo)
                and (x < self.hi if self.open_hi else x <= self.hi))

    def text(self, kind: type) -> str:
        """What is allowed, for messages: ``a number in (0, 3600] s``, ``an integer in [1, 200]``."""
        what = "an integer" if kind is int else "a number"
        unit = f" {self.unit}" if self.unit else ""
        return f"{what} in {'(' if self.open_lo else '['}{self.lo:g}, {self.hi:g}{')' if self.open_hi else ']'}{unit}"


#: the largest seed any job takes: a road seed is used as a C long on every platform (and by numpy) [-]
MAX_SEED = 2**31 - 1
# a value argparse must read as a value although it starts with '-': -5, -.5, -1e3, -inf, -nan
_NEGATIVE = re.compile(r"^-(\d+\.?\d*([eE][+-]?\d+)?|\.\d+([eE][+-]?\d+)?|inf|infinity|nan)$", re.IGNORECASE)
_ASCII_INT = re.compile(r"[+-]?[0-9]+")
_ASCII_FLOAT = re.compile(r"[+-]?(([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?|inf|infinity|nan)", re.IGNORECASE)


def _numeric_type(kind: type, flag: str, limits: Limits, help_text: str | None):
    """The argparse ``type`` of a numeric flag: ASCII digits only (``float`` and ``int`` read other scripts'
    digits too), within ``limits``; a bad value raises ArgumentTypeError naming the flag, the value and what is
    allowed."""
    pattern = _ASCII_INT if kind is int else _ASCII_FLOAT
    allowed = limits.text(kind) + (f": {help_text}" if help_text else "")

    def convert(text: str):
        if not pattern.fullmatch(str(text).strip()):
            raise argparse.ArgumentTypeError(f"{flag} {text!r} is not allowed; expected {allowed}")
        value = kind(str(text).strip())
        if float(value) not in limits:
            raise argparse.ArgumentTypeError(f"{flag} {text} is not allowed; expected {allowed}")
        return value

    convert.__name__ = kind.__name__
    return convert


class ArgParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (``prog: error: ...``) and raise ``UsageError``.

    Every numeric flag declares its ``limits`` (``add_argument(..., type=float, limits=Limits(0, 200))``; a
    numeric flag without them is a programming error), so no number reaches a job unchecked. Values that start
    with '-' (``--speed -inf``, ``-1e3``) are read as values.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE

    def add_argument(self, *names, limits: Limits | None = None, **kwargs):
        """``argparse.ArgumentParser.add_argument``; ``type=float`` or ``int`` needs ``limits``."""
        kind = kwargs.get("type")
        if kind in (int, float):
            if limits is None:
                raise TypeError(f"numeric flag {names[0]} needs limits")
            kwargs["type"] = _numeric_type(kind, names[0], limits, kwargs.get("help"))
        elif limits is not None:
            raise TypeError(f"limits given for the non-numeric flag {names[0]}")
        action = super().add_argument(*names, **kwargs)
        action.limits = limits
        return action

    def error(self, message):  # noqa: D401 - argparse API
        """Raise UsageError(message) instead of printing the usage and exiting.

        A value of the wrong type (argparse's "argument --speed: invalid float value: 'abc'") is said as every
        other bad value is: the flag, the value and what is allowed (the flag's help).
        """
        bad = re.fullmatch(r"argument (\S+): invalid (float|int) value: (.*)", message)
        if bad:
            flag, kind, value = bad.groups()
            what = "a number" if kind == "float" else "an integer"
            helps = [a.help for a in self._actions if flag in a.option_strings and a.help]
            raise UsageError(f"{flag} {value} is not allowed; expected {what}" + (f": {helps[0]}" if helps else ""))
        own = re.fullmatch(r"argument (\S+): (\1 .*)", message, re.DOTALL)  # a message of _numeric_type
        raise UsageError(own.group(2) if own else message)


def fail(parser: argparse.ArgumentParser, exc) -> int:
    """Print ``prog: error: message`` on one line to stderr; return exit status 2."""
    msg = " ".join(str(exc).split())
    print(f"{parser.prog}: error: {msg}", file=sys.stderr)
    return EXIT_USAGE


_UNSET = object()  # the value of a flag not on the command line, while parsing


def _refuse_empty(parser: argparse.ArgumentParser, argv: list) -> None:
    """An empty value (``--speeds ""``, ``--export-c=``) is refused: no flag has an empty value that means
    something, and taking it for the default would run something else than what was asked."""
    for i, tok in enumerate(argv):
        flag = argv[i - 1] if tok == "" and i > 0 else (tok[:-1] if tok.startswith("--") and tok.endswith("=")
                                                          else None)
        if tok == "" and flag is None:
            raise UsageError("an empty argument '' is not allowed; expected flags and their values")
        if flag is not None:
            helps = [a.help for a in parser._actions if flag in a.option_strings and a.help]
            raise UsageError(f"{flag} '' is not allowed; expected a value" + (f": {helps[0]}" if helps else ""))


def parse(parser: argparse.ArgumentParser, argv):
    """Parse; returns the namespace, or None after printing a one-line error. ``--help`` exits 0.

    The namespace's ``_given`` is the set of the flags' ``dest`` that the command line set (a job refuses flags
    it would ignore).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        _refuse_empty(parser, argv)
        # a repeatable flag (action "append") collects into a list of its own: it starts as None
        args = parser.parse_args(argv, namespace=argparse.Namespace(
            **{a.dest: None if isinstance(a, argparse._AppendAction) else _UNSET for a in parser._actions
               if a.dest != argparse.SUPPRESS}))
    except UsageError as exc:
        fail(parser, exc)
        return None
    given = set()
    for a in parser._actions:
        if a.dest == argparse.SUPPRESS:
            continue
        if getattr(args, a.dest) is _UNSET or (isinstance(a, argparse._AppendAction) and getattr(args, a.dest) is None):
            setattr(args, a.dest, a.default)
        else:
            given.add(a.dest)
    args._given = frozenset(given)
    return args


def refuse_unused(args, parser: argparse.ArgumentParser, unused, why: str) -> None:
    """Raise UsageError naming the first flag of ``unused`` (dests) that the command line set: ``why`` says
    which mode does not use it (a flag silently ignored runs something else than what was asked)."""
    for a in parser._actions:
        if a.dest in unused and a.dest in getattr(args, "_given", ()):
            raise UsageError(f"{a.option_strings[0]} is not allowed {why}; it is not used there")


