"""The simulate job's command line: help, one-line errors with exit status 2, the JSON record, saved results."""

import json

import numpy as np
import pytest

from segway_ocp import simulate as sim
from segway_ocp.results import load_result

SPEC6_KEYS = {"problem", "road", "speed_kmh", "seed", "duration_s", "controller", "fell", "t_end_s",
              "max_abs_theta_deg", "rms_theta_deg", "speed_rms_error_kmh", "max_abs_tau", "max_abs_tau_w",
              "saturated_fraction", "flight_fraction", "solve_ms_median", "solve_ms_p95", "solve_ms_max",
              "solver_failures", "wall_s"}


def test_help_exits_zero(capsys):
    with pytest.raises(SystemExit) as e:
        sim.main(["--help"])
    assert e.value.code == 0
    assert "km/h" in capsys.readouterr().out


@pytest.mark.parametrize("argv,needle", [
    (["--road", "Q"], "--road 'Q' is not allowed; problem 'paper' has classes A, D, H"),
    (["--speed", "abc"], "argument --speed: invalid float value: 'abc'"),
    (["--speed", "-5"], "--speed -5 is not allowed"),
    (["--duration", "0"], "--duration 0 is not allowed"),
    (["--problem", "nope"], "problem 'nope' not found"),
    (["--integrator", "euler"], "argument --integrator: invalid choice: 'euler'"),
    (["--dt", "1"], "--dt 1 is not allowed"),
    (["--seed", "-3"], "--seed -3 is not allowed"),
    (["--theta0", "100"], "--theta0 100 is not allowed; expected a pitch in (-90, 90) deg"),
    (["--theta0", "nan"], "--theta0 nan is not allowed"),
    (["--controller", "pid"], "argument --controller: invalid choice: 'pid'"),
    (["--frobnicate"], "unrecognized arguments: --frobnicate"),
])
def test_bad_arguments_exit_2_with_one_line(capsys, tmp_path, argv, needle):
    assert sim.main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err


def test_json_record_and_loadable_results(capsys, tmp_path):
    rc = sim.main(["--road", "H", "--speed", "30", "--duration", "2", "--controller", "pd", "--json",
                   "--out", str(tmp_path)])
    assert rc == 0
    rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert SPEC6_KEYS <= set(rec)
    assert rec["problem"] == "paper" and rec["road"] == "H" and rec["speed_kmh"] == 30.0 and not rec["fell"]
    res = load_result(tmp_path / "paper_H_30kmh_seed0_rk4")
    assert res.t[-1] == pytest.approx(2.0)
    assert np.degrees(np.max(np.abs(res.x[2]))) == pytest.approx(rec["max_abs_theta_deg"])
    assert (tmp_path / "paper_H_30kmh_seed0_rk4.png").stat().st_size > 10_000
