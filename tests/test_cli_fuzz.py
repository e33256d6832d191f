"""Fuzz every job's argument checking: random flag values give exit 2 with one line, or reach the work.

The work itself (a simulation, a design, a sweep) is replaced by a stub that raises ``Reached`` the moment the
job starts it, so each example costs only the parsing and validation. Anything else — a traceback, an exit 2
with several lines, an uncaught exception — fails the test. (Problem-file edits are fuzzed in test_problem.py,
road strings in test_road_obstacles.py.)
"""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from segway_ocp.cli import common as cli_common
from segway_ocp.cli import linear as cli_linear
from segway_ocp.cli import lqr as cli_lqr
from segway_ocp.cli import nmpc as cli_nmpc
from segway_ocp.cli import paper as cli_paper
from segway_ocp.cli import simulate as cli_simulate
from segway_ocp.cli import stability as cli_stability


class Reached(Exception):
    """The job got past its checks and started the work."""


def _reached(*args, **kwargs):
    raise Reached


# where each job's work starts (patched to raise Reached)
WORK = {
    "simulate": [(cli_common, "make_road")],
    "lqr": [(cli_lqr, "design_lqr"), (cli_lqr, "design_dlqr")],
    "linear": [(cli_linear, "linearize")],
    "nmpc": [(cli_nmpc, "_run")],
    "paper": [(cli_paper, "run")],
    "stability": [(cli_stability, "_run"), (cli_stability, "_compare_main"), (cli_stability, "_obstacle_main")],
}
MAIN = {"simulate": cli_simulate.main, "lqr": cli_lqr.main, "linear": cli_linear.main, "nmpc": cli_nmpc.main,
        "paper": cli_paper.main, "stability": cli_stability.main}

_numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                     st.sampled_from([0, -1, 1, 5, 10, 30, 200, 201, 1e-9, 1e300, 0.001, 0.003, 0.02, 3600, 4000]),
                     st.integers(-10, 10**9))
_text = st.one_of(st.text(alphabet="abcdefxyzAH:0123456789.-,/ ", max_size=12),
                  st.sampled_from(["A", "H", "Z", "curb:0.04", "curb:x", "bump:0.1:1", "bump:0.1", "pothole:0.1:2",
                                   "paper", "transporter", "../x", "", "lqr", "nmpc", "lqr,nmpc", "pd", "A-H", "H-A",
                                   "5:40:5", "10", "rti", "ipopt", "cvodes"]))


def _value(v) -> str:
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return f"{v:g}" if isinstance(v, float) else str(v)


FLAGS = {
    "simulate": {"--speed": _numbers, "--duration": _numbers, "--theta0": _numbers, "--seed": _numbers,
                 "--dt": _numbers, "--road": _text, "--problem": _text, "--controller": _text, "--integrator": _text},
    "lqr": {"--speed": _numbers, "--duration": _numbers, "--theta0": _numbers, "--dt": _numbers, "--road": _text,
            "--design": _text, "--seed": _numbers},
    "linear": {"--speed": _numbers, "--problem": _text, "--contact": _text},
    "nmpc": {"--speed": _numbers, "--duration": _numbers, "--theta0": _numbers, "--horizon": _numbers,
             "--dt": _numbers, "--n-sub": _numbers, "--mode": _text, "--road": _text, "--seed": _numbers},
    "paper": {"--problem": _text, "--seed": _numbers},
    "stability": {"--controller": _text, "--classes": _text, "--speeds": _text, "--seeds": _numbers,
                  "--duration": _numbers, "--dt": _numbers, "--theta0": _numbers, "--road": _text,
                  "--threshold": _numbers, "--first-seed": _numbers},
}


@pytest.mark.parametrize("job", sorted(MAIN))
def test_random_flag_values_exit_2_in_one_line_or_reach_the_work(job, monkeypatch, capsys, tmp_path):
    for module, name in WORK[job]:
        monkeypatch.setattr(module, name, _reached)
    flags = FLAGS[job]

    @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.dictionaries(st.sampled_from(sorted(flags)), st.none(), min_size=1, max_size=4).flatmap(
        lambda keys: st.fixed_dictionaries({k: flags[k] for k in keys})))
    def check(values):
        argv = ["--out", str(tmp_path / "out")]
        for flag, v in values.items():
            argv += [f"{flag}={_value(v)}"]
        capsys.readouterr()
        try:
            code = MAIN[job](argv)
        except Reached:
            return
        err = capsys.readouterr().err
        assert code == 2, f"{job} {argv}: exit {code}"
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and "Traceback" not in err, f"{job} {argv}: {err!r}"
        assert "error" in lines[0] or "not allowed" in lines[0], f"{job} {argv}: {err!r}"

    check()
