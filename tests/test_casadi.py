"""Tests of segway_ocp._casadi: compiled Functions equal the virtual machine's, gcc runs without touching the
process (working folder, signal handlers), a Ctrl-C reaching gcc stops the build, and the caches are seen and
reset through the public calls ``segway_ocp.caches`` / ``segway_ocp.clear_caches``."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import segway_ocp
from segway_ocp import _casadi
from segway_ocp._casadi import BoundedCache, compiled_function

SRC = Path(__file__).resolve().parents[1] / "src"
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc")


def _small():
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    return [x, u], [ca.vertcat(ca.sin(x[0]) * u[0], x[1] ** 3 - u[1], ca.exp(-x[2]) + u[0] * u[1])]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv("SEGWAY_OCP_CACHE", str(folder))
    return folder


# ----------------------------------------------------------------------------------------------------------------
# caches


def test_caches_are_named_listed_and_cleared(cache):
    mine = BoundedCache(2)
    named = BoundedCache(5, name="test.named")
    assert mine.name == f"{__name__}.mine" and named.name == "test.named"  # derived from the declaring line
    built = []
    for key in ("a", "b", "a", "c"):  # least recently used evicted: "b"
        assert mine.get(key, lambda k=key: built.append(k) or k.upper()) == key.upper()
    assert built == ["a", "b", "c"] and len(mine) == 2
    assert mine.get("a", lambda: "rebuilt") == "A"
    named.get(1, lambda: 1)
    listed = segway_ocp.caches()
    assert listed[mine.name] == {"size": 2, "len": 2, "where": "memory"}
    assert listed["test.named"] == {"size": 5, "len": 1, "where": "memory"}
    assert listed[_casadi.DISK_CACHE] == {"size": None, "len": 0, "where": str(cache)}
    segway_ocp.clear_caches()
    assert len(mine) == 0 and len(named) == 0
    assert all(v["len"] == 0 for k, v in segway_ocp.caches().items() if k != _casadi.DISK_CACHE)


def test_the_package_caches_are_all_registered():
    import segway_ocp.nmpc.build  # noqa: F401 - imports the modules that hold caches (the package loads lazily)
    import segway_ocp.analysis.stability  # noqa: F401

    names = set(segway_ocp.caches())
    assert {"segway_ocp.sample._LOOPS", "segway_ocp.assemble._FORCES", "segway_ocp.nmpc.build._BUILT",
            "segway_ocp.analysis.stability._ROADS"} <= names


def test_two_live_caches_of_one_name_are_both_listed():
    a, b = BoundedCache(1, name="test.twice"), BoundedCache(3, name="test.twice")
    listed = segway_ocp.caches()
    assert {listed["test.twice"]["size"], listed["test.twice#2"]["size"]} == {a.size, b.size}


def test_a_cache_needs_room():
    with pytest.raises(ValueError, match="size = 0 is not allowed"):
        BoundedCache(0)


# ----------------------------------------------------------------------------------------------------------------
# compiling


@needs_gcc
def test_compiled_function_equals_the_vm_and_leaves_the_process_alone(cache, tmp_path, monkeypatch):
    work, tmp = tmp_path / "work", tmp_path / "tmp"
    work.mkdir()
    tmp.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))

    def no_chdir(*args):
        raise AssertionError("os.chdir called")

    monkeypatch.setattr(os, "chdir", no_chdir)
    handler, hook = signal.getsignal(signal.SIGINT), sys.unraisablehook
    ins, outs = _small()
    fn, compiled = compiled_function("small", ins, outs, ["x", "u"], ["y"])
    vm, vm_compiled = compiled_function("small", ins, outs, ["x", "u"], ["y"], jit=False)
    assert compiled and not vm_compiled and fn.is_a("External") and not vm.is_a("External")
    assert fn.name() == "small" and fn.name_in() == ["x", "u"] and fn.name_out() == ["y"]
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, u = rng.normal(size=3), rng.normal(size=2)
        np.testing.assert_allclose(np.asarray(fn(x, u)), np.asarray(vm(x, u)), rtol=1e-14, atol=1e-15)
    assert list(work.iterdir()) == [] and list(tmp.iterdir()) == []  # gcc's files gone, none in the cwd
    assert segway_ocp.caches()[_casadi.DISK_CACHE]["len"] == 0  # not kept between processes
    assert signal.getsignal(signal.SIGINT) is handler and sys.unraisablehook is hook


@needs_gcc
def test_libraries_are_kept_on_disk_and_cleared_on_request(cache, monkeypatch):
    ins, outs = _small()
    f = ca.Function("small", ins, outs, ["x", "u"], ["y"])
    (lib_fn,), compiled = _casadi.compile_library([f], prefix="test")
    assert compiled and segway_ocp.caches()[_casadi.DISK_CACHE]["len"] == 1
    monkeypatch.setattr(_casadi.subprocess, "run", lambda *a, **k: pytest.fail("gcc ran again"))
    (again,), compiled = _casadi.compile_library([f], prefix="test")  # a second build loads the library
    assert compiled and np.array_equal(np.asarray(again([1, 2, 3], [4, 5])), np.asarray(f([1, 2, 3], [4, 5])))
    segway_ocp.clear_caches(disk=True)
    assert segway_ocp.caches()[_casadi.DISK_CACHE]["len"] == 0 and not list(cache.iterdir())


@needs_gcc
def test_a_failed_gcc_falls_back_and_a_ctrl_c_in_gcc_stops(cache, monkeypatch):
    ins, outs = _small()
    monkeypatch.setattr(_casadi.subprocess, "run", lambda *a, **k: subprocess.CompletedProcess(a, 1))
    fn, compiled = compiled_function("small", ins, outs, ["x", "u"], ["y"])
    assert not compiled and fn.name() == "small"
    monkeypatch.setattr(_casadi.subprocess, "run", lambda *a, **k: subprocess.CompletedProcess(a, -signal.SIGINT))
    with pytest.raises(KeyboardInterrupt):
        compiled_function("small", ins, outs, ["x", "u"], ["y"])
    assert not list(cache.glob("*.so")) and not list(cache.glob(".*.tmp"))
    with pytest.raises(KeyboardInterrupt):  # the libraries kept on disk are built the same way
        _casadi.compile_library([ca.Function("small", ins, outs)], prefix="test")
    assert not cache.exists() or not list(cache.iterdir())


_BIG_BUILD = textwrap.dedent("""
    import casadi as ca
    from segway_ocp._casadi import compiled_function
    x = ca.SX.sym("x", 40)
    e = x
    for _ in range(120):
        e = ca.sin(e) * ca.cos(e[::-1]) + e
    try:
        fn, compiled = compiled_function("big", [x], [e], ["x"], ["y"])
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        raise SystemExit(130)
    print("compiled" if compiled else "fell back to the VM", flush=True)
""")


@needs_gcc
def test_a_real_ctrl_c_during_gcc_is_a_keyboard_interrupt(tmp_path):
    """Ctrl-C to the process group while gcc runs (as a terminal sends it): never a silent VM fallback."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, PYTHONPATH=str(SRC), TMPDIR=str(tmp), SEGWAY_OCP_CACHE=str(tmp_path / "cache"))
    # SIGINT at its default in the child (a test runner started in the background may ignore it)
    proc = subprocess.Popen([sys.executable, "-c", _BIG_BUILD], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline and proc.poll() is None and not list(tmp.glob("segway_ocp_lib_*/*.c")):
        time.sleep(0.05)
    time.sleep(0.5)  # gcc started
    assert proc.poll() is None, "the build ended before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and out.strip() == "interrupted", (out, err)
    assert not list((tmp_path / "cache").glob("*.so")) and not list(tmp.glob("segway_ocp_lib_*"))  # no leftovers


def test_check_interrupt_reads_the_front_ends_note():
    _casadi.INTERRUPT.clear()
    _casadi.check_interrupt()  # nothing noted: returns
    _casadi.INTERRUPT.set()
    try:
        with pytest.raises(KeyboardInterrupt):
            _casadi.check_interrupt()
    finally:
        _casadi.INTERRUPT.clear()


@needs_gcc
def test_ctrl_c_during_a_jobs_compile_exits_130_in_one_line(cache, tmp_path, monkeypatch, capsys):
    from segway_ocp.cli.simulate import main

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    segway_ocp.clear_caches()  # nothing compiled in memory, nothing on disk (``cache``): the job must build
    monkeypatch.setattr(_casadi.subprocess, "run", interrupted)
    argv = ["--duration", "0.2", "--speed", "10", "--out", str(tmp_path / "out")]
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.strip().endswith("interrupted") and "Traceback" not in err
    assert not list(cache.glob("*.so")) and not (tmp_path / "out").exists()  # the folder it made went too


def test_a_function_without_c_code_runs_on_the_vm():
    """CasADi cannot generate C for a Python callback: compiled_function says so instead of failing."""

    class Twice(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("twice", {})

        def eval(self, arg):
            return [2 * arg[0]]

    cb = Twice()
    x = ca.MX.sym("x")
    fn, compiled = compiled_function("uses_callback", [x], [cb(x) + 1], ["x"], ["y"])
    assert not compiled and float(fn(3.0)) == 7.0
