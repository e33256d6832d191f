"""The command-line contract of every job (SPEC section 5, issue 13), as one parametrised set of tests.

- ``--help`` exits 0;
- a bad flag exits 2 with one line on stderr naming it, and no traceback;
- ``--json`` prints strict JSON (no NaN, no Infinity) on the last line of standard output;
- Ctrl-C is one line and exit 130.

Each job is reached through ``segway_ocp.cli.<job>.main`` when that module exists, else ``segway_ocp.<job>.main``
(jobs still being restructured). Job-specific paths (CVODES, the discrete LQR, the smooth contact) follow.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import segway_ocp
from segway_ocp.results import load_result

JOBS = ("simulate", "linear", "lqr", "nmpc", "paper", "stability")

# small, fast arguments that make each job run
FAST = {
    "simulate": ["--duration", "0.2", "--controller", "pd", "--speed", "10"],
    "linear": ["--speed", "10", "--no-lqr"],
    "lqr": ["--duration", "0.2", "--speed", "10"],
    "nmpc": ["--duration", "0.2", "--speed", "10", "--horizon", "10"],
    "paper": ["--quick"],
    "stability": ["--controller", "pd", "--classes", "A", "--speeds", "10", "--seeds", "2", "--duration", "1.5",
                  "--settle", "0.2"],
}

# which common flags a job has
HAS_SPEED = {"simulate", "linear", "lqr", "nmpc"}
HAS_DURATION = {"simulate", "lqr", "nmpc", "stability"}
HAS_THETA0 = {"simulate", "lqr", "nmpc", "stability"}

SPEC6_KEYS = {"problem", "road", "speed_kmh", "seed", "duration_s", "controller", "fell", "t_end_s",
              "max_abs_theta_deg", "rms_theta_deg", "speed_rms_error_kmh", "max_abs_tau", "max_abs_tau_w",
              "saturated_fraction", "flight_fraction", "solve_ms_median", "solve_ms_p95", "solve_ms_max",
              "solver_failures", "step_ms_median", "step_ms_p99", "fallbacks", "overruns", "closed_loop_cost",
              "compiled", "wall_s"}


def job_main(job: str):
    """The job's ``main``: from ``segway_ocp.cli.<job>`` if it exists, else from ``segway_ocp.<job>``."""
    name = f"segway_ocp.cli.{job}"
    module = importlib.import_module(name if importlib.util.find_spec(name) else f"segway_ocp.{job}")
    return module.main


def _strict(text: str):
    def refuse(const):
        raise ValueError(f"non-strict JSON constant {const}")

    return json.loads(text, parse_constant=refuse)


def _bad_cases():
    cases = []
    for job in JOBS:
        cases += [(job, ["--frobnicate"], "--frobnicate"), (job, ["--problem", "nope"], "nope"),
                  (job, ["--out", "{file}"], "--out"), (job, ["--out", "/dev/null"], "--out")]
        if job in HAS_SPEED:
            cases += [(job, ["--speed", "-5"], "--speed"),
                      (job, ["--speed", "abc"], "--speed 'abc' is not allowed; expected a number in [0, 200] km/h: forward speed")]
        if job in HAS_DURATION:
            cases += [(job, ["--duration", "0.0005"], "--duration")]
        if job in HAS_THETA0:
            cases += [(job, ["--theta0", "89"], "--theta0"), (job, ["--theta0", "nan"], "--theta0")]
    cases += [("simulate", ["--dt", "1e-5", "--duration", "3600"], "--duration"),
              ("simulate", ["--integrator", "euler"], "--integrator"),
              ("simulate", ["--controller", "pid"], "--controller"),
              ("simulate", ["--road", "Q"], "--road"),
              ("lqr", ["--design", "magic"], "--design"),
              ("linear", ["--contact", "rigid"], "--contact"),
              ("stability", ["--seeds", "1.5"], "--seeds '1.5' is not allowed; expected an integer"),
              ("stability", ["--controller", "nmpc", "--problem", "transporter", "--dt", "0.003"],
               "--dt 0.003 is not allowed with --controller nmpc"),
              ("nmpc", ["--road", "Z"], "of problem 'paper'")]
    return cases


@pytest.mark.parametrize("job", JOBS)
def test_help_exits_0(job, capsys):
    with pytest.raises(SystemExit) as exc:
        job_main(job)(["--help"])
    assert exc.value.code == 0
    assert "usage:" in capsys.readouterr().out


@pytest.mark.parametrize("job,argv,needle", _bad_cases(), ids=lambda v: " ".join(v) if isinstance(v, list) else v)
def test_bad_flag_exits_2_with_one_line(job, argv, needle, tmp_path, capsys):
    existing = tmp_path / "a_file"
    existing.write_text("not a folder")
    argv = [a.replace("{file}", str(existing)) for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "out")]
    assert job_main(job)(FAST[job] + argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert "error" in err and needle in err, err


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root may write anywhere")
@pytest.mark.parametrize("job", ["simulate", "linear", "lqr"])
def test_unwritable_out_exits_2(job, tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        assert job_main(job)(FAST[job] + ["--out", str(locked / "sub")]) == 2
    finally:
        locked.chmod(0o700)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err


@pytest.mark.parametrize("job", [pytest.param(j, marks=pytest.mark.slow) if j == "paper" else j for j in JOBS])
def test_json_last_line_is_strict(job, tmp_path, capsys):
    assert job_main(job)(FAST[job] + ["--json", "--out", str(tmp_path)]) == 0
    rec = _strict(capsys.readouterr().out.strip().splitlines()[-1])
    assert isinstance(rec, dict)
    if job in ("simulate", "lqr", "nmpc"):
        assert SPEC6_KEYS <= set(rec), SPEC6_KEYS - set(rec)
        assert rec["t_end_s"] == pytest.approx(0.2) and rec["fell"] is False
        assert isinstance(rec["compiled"], bool)
    if job == "nmpc":  # what the controller predicts with (the paper problem rolls: one RK4 step per substep)
        assert rec["prediction_traction"] == "rolling" and rec["prediction_micro_steps"] == 1


@pytest.mark.parametrize("job", ["simulate", "lqr"])
def test_interrupt_is_one_line_and_exit_130(job, tmp_path, capsys, monkeypatch):
    module = importlib.import_module(f"segway_ocp.cli.{job}")

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(module, "simulate", interrupted)
    assert module.main(FAST[job] + ["--out", str(tmp_path)]) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "interrupted" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_python_m_entry_points_run(tmp_path):
    """``python -m segway_ocp.<job>`` reaches the job's command line (a subprocess, as a user runs it)."""
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    for job in JOBS:  # every job, packages and simulate's __main__ block alike
        r = subprocess.run([sys.executable, "-m", f"segway_ocp.{job}", "--help"], capture_output=True, text=True,
                           env=env, timeout=120)
        assert r.returncode == 0 and "usage: python -m segway_ocp." + job in r.stdout, r.stderr


# ----------------------------------------------------------------------------------------------------------------
# job-specific paths

def _last_json(capsys):
    return _strict(capsys.readouterr().out.strip().splitlines()[-1])


def test_simulate_cvodes_and_loadable_results(tmp_path, capsys):
    """--integrator cvodes runs, records its event counts, and writes results that load back."""
    argv = ["--duration", "0.3", "--controller", "pd", "--integrator", "cvodes", "--json", "--out", str(tmp_path)]
    assert job_main("simulate")(argv) == 0
    rec = _last_json(capsys)
    assert rec["integrator"] == "cvodes" and rec["event_cap_hits"] == 0 and rec["compiled"] is False
    stem = Path(rec["files"][0]).with_suffix("")
    assert stem.parent == tmp_path and "cvodes" in stem.name
    res = load_result(stem)
    assert res.t[-1] == pytest.approx(0.3)
    assert np.degrees(np.max(np.abs(res.x[2]))) == pytest.approx(rec["max_abs_theta_deg"])
    assert Path(rec["files"][2]).stat().st_size > 10_000


def test_outputs_are_named_by_what_was_run(tmp_path, capsys):
    """simulate with pd and with lqr, or at two speeds, write different files into one --out."""
    files = []
    for extra in (["--controller", "pd"], ["--controller", "lqr"], ["--controller", "pd", "--speed", "11"]):
        assert job_main("simulate")(["--duration", "0.1", "--json", "--out", str(tmp_path)] + extra) == 0
        files.append(tuple(_last_json(capsys)["files"]))
    assert len(set(files)) == 3
    assert all(Path(f).is_file() for fs in files for f in fs)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_lqr_discrete_design(tmp_path, capsys):
    argv = ["--design", "discrete", "--dt", "0.002", "--duration", "0.5", "--json", "--out", str(tmp_path)]
    assert job_main("lqr")(argv) == 0
    rec = _last_json(capsys)
    assert rec["lqr"]["design"] == "discrete" and rec["lqr"]["dt_s"] == 0.002
    assert rec["lqr"]["riccati_residual"] <= 1e-8 and rec["sampled_spectral_radius"] < 1
    assert all(m["gm"] is None or m["gm"] > 0 for m in rec["lqr"]["margins"])


def test_linear_smooth_contact_and_speed_in_the_name(tmp_path, capsys):
    for speed in ("10", "20"):
        assert job_main("linear")(["--contact", "smooth", "--speed", speed, "--json", "--out", str(tmp_path)]) == 0
        rec = _last_json(capsys)
        assert rec["contact"] == "smooth" and {m["label"] for m in rec["modes"]} == {"x", "y", "theta"}
        assert all(re < 0 for re, _ in rec["closed_loop_eigenvalues"])
        md = Path(rec["files"][0])
        assert md.parent == tmp_path and f"{speed}kmh" in md.name and "19.165" in md.read_text()
    assert len(list(tmp_path.glob("*.md"))) == 2


def test_problem_name_cannot_leave_out(tmp_path, capsys):
    """A problem file whose name is a path never makes a job write outside --out."""
    src = Path(__file__).resolve().parents[1] / "problems" / "transporter.toml"
    text = src.read_text(encoding="utf-8")
    bad = tmp_path / "evil.toml"
    bad.write_text(text.replace('name = "transporter"', 'name = "../../escaped/x"'), encoding="utf-8")
    out = tmp_path / "deep" / "out"
    rc = job_main("linear")(["--problem", str(bad), "--json", "--out", str(out)])
    capsys.readouterr()
    assert rc in (0, 2)  # the problem loader may refuse the name; if not, nothing escapes
    assert not (tmp_path / "escaped").exists() and not (tmp_path / "deep" / "escaped").exists()
    if rc == 0:
        assert all(p.parent == out for p in out.iterdir())


def test_failed_jit_build_is_reported(tmp_path, capsys, monkeypatch):
    """A JIT build that falls back to CasADi's VM says so: ``compiled`` false in --json, a warning line and
    "CasADi VM" in the summary."""
    from segway_ocp import sample
    from segway_ocp.simulate import runs as sim  # the module simulate() reads jit_options from

    # a failed gcc gives the Functions uncompiled
    monkeypatch.setattr(sample, "compile_entries", lambda fns, **kw: (list(fns), False, [None] * len(fns)))
    monkeypatch.setattr(sim, "jit_options", lambda jit=True: {"jit": True})  # as if a compiler were there
    segway_ocp.clear_caches()  # built afresh by the patched builders (in memory only: the disk stays)
    argv = FAST["simulate"] + ["--out", str(tmp_path)]
    assert job_main("simulate")(argv + ["--json"]) == 0
    assert _last_json(capsys)["compiled"] is False
    segway_ocp.clear_caches()
    assert job_main("simulate")(argv) == 0
    out, err = capsys.readouterr()
    segway_ocp.clear_caches()  # no VM-only chunk left for the tests after this one
    assert "CasADi VM" in out and "JIT build failed" in err


def test_simulate_over_an_obstacle(tmp_path, capsys):
    """--road takes obstacles (SPEC 3a); the record names the road as given and the file name carries it."""
    argv = ["--road", "curb:0.02", "--speed", "5", "--duration", "2", "--controller", "pd", "--problem",
            "transporter", "--json", "--out", str(tmp_path)]
    assert job_main("simulate")(argv) == 0
    rec = _last_json(capsys)
    assert rec["road"] == "curb:0.02" and rec["fell"] is False and "curb-0-02" in rec["files"][0]
    assert job_main("simulate")(argv[:1] + ["curb:-1"] + argv[2:]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--road" in err
