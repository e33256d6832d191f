"""The scripts in benchmarks/ as a user first meets them: ``--help`` prints the usage and exits 0, without running
the checks; an unknown flag is one line on stderr and exit status 2 (subprocesses, as a user runs them)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str, *argv: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / name), *argv], capture_output=True, text=True,
                          env=env, timeout=120)


@pytest.mark.parametrize("name", ["slip_checks.py", "scanner_range.py", "curb_noise.py", "slip_sensing.py"])
def test_help_prints_the_usage_and_runs_nothing(name):
    """Cause: slip_checks.py read no command line: ``--help`` ran every check and exited 0."""
    r = _script(name, "--help")
    assert r.returncode == 0 and r.stdout.startswith(f"usage: {name}"), (r.stdout, r.stderr)
    assert "power balance" not in r.stdout and r.stderr == ""


@pytest.mark.parametrize("name", ["slip_checks.py", "scanner_range.py", "curb_noise.py", "slip_sensing.py"])
def test_an_unknown_flag_is_one_line_and_exit_2(name):
    r = _script(name, "--no-such-flag")
    assert r.returncode == 2 and r.stdout == "", (r.stdout, r.stderr)
    assert r.stderr == f"{name}: error: unrecognized arguments: --no-such-flag\n"


def test_the_range_sweep_files_differ_from_ride_height_only_in_the_range(tmp_path):
    """benchmarks/scanner_range.py's sensor files: each reads back (``load_sensing``) as ``ride_height`` with the
    scanner's range replaced and nothing else (the IMU's own ``range`` entries untouched)."""
    import dataclasses
    import importlib.util

    from segway_ocp.sensors import load_sensing

    spec = importlib.util.spec_from_file_location("scanner_range", ROOT / "benchmarks" / "scanner_range.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    base = load_sensing("ride_height")
    for r, f in zip([0.5, 6.0], mod.sensor_files([0.5, 6.0], tmp_path)):
        s = load_sensing(f)
        assert s.scanner.range == r
        assert dataclasses.replace(s, name=base.name, scanner=dataclasses.replace(s.scanner, range=3.0)) == base


@pytest.mark.parametrize("name, argv, words", [
    ("scanner_range.py", ["--ranges", "abc"], "--ranges 'abc': expected comma-separated distances [m]"),
    ("scanner_range.py", ["--ranges", "0,1"], "expected distances in (0, 100] m"),
    ("curb_noise.py", ["--noise-seeds", "5:2"], "expected 0 <= FIRST < STOP"),
])
def test_a_bad_value_is_one_line_and_exit_2(name, argv, words):
    """The sweep scripts refuse a bad value before any run: one stderr line naming it, exit status 2."""
    r = _script(name, *argv)
    assert r.returncode == 2 and r.stdout == "" and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert words in r.stderr
