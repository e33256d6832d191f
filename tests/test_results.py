"""results: run statuses with messages, the one atomic writer, strict JSON, save/load round trip."""

from __future__ import annotations

import json
import math
import os
import stat
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from segway_ocp import Road
from segway_ocp.plots import plt, save_figure
from segway_ocp.results import (RunStatus, json_safe, load_result, save_result, strict_json, temporary_name,
                                temporary_owner, write_atomic, write_json_atomic, write_text_atomic, writer_id)
from segway_ocp.simulate import simulate

from .problems import transporter


def test_statuses_have_messages():
    assert RunStatus.COMPLETED.describe(1.0) == "completed" and not RunStatus.COMPLETED.stopped_early
    assert RunStatus.FELL.describe(1.23456, 60.0) == "fell: |theta| passed 60 deg after t = 1.235 s"
    assert "diverged" in RunStatus.DIVERGED.describe(0.5) and RunStatus.DIVERGED.stopped_early
    assert "CVODES" in RunStatus.INTEGRATOR_FAILED.describe(0.5)
    assert len({int(s) for s in RunStatus}) == len(RunStatus)  # one value per status (they cross CasADi)


def test_strict_json_has_no_nan_or_infinity():
    text = strict_json({"a": math.nan, "b": [np.float64(math.inf), np.int64(3)], "c": RunStatus.FELL,
                        "d": np.array([1.0, -math.inf]), "e": np.bool_(True)})

    def refuse(const):
        raise ValueError(const)

    assert json.loads(text, parse_constant=refuse) == {"a": None, "b": [None, 3], "c": "fell", "d": [1.0, None],
                                                       "e": True}
    assert json_safe((1, 2.5)) == [1, 2.5]


def test_atomic_writer_leaves_nothing_behind_on_failure_or_interrupt(tmp_path):
    target = tmp_path / "out.txt"
    for exc in (RuntimeError("disk full"), KeyboardInterrupt()):
        def write(fh, exc=exc):
            fh.write(b"partial")
            raise exc

        with pytest.raises(type(exc)):
            write_atomic(target, write)
        assert list(tmp_path.iterdir()) == []
    write_text_atomic(target, "done\n")
    assert target.read_text() == "done\n" and [p.name for p in tmp_path.iterdir()] == ["out.txt"]


_UMASK_PROBE = """
import os, sys
os.umask(int(sys.argv[2], 8))
from segway_ocp.results import write_atomic, write_text_atomic
write_text_atomic(sys.argv[1] + "/a.txt", "a")
write_atomic(sys.argv[1] + "/b.bin", lambda name: open(name, "wb").write(b"b"), by_name=True)
"""


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_written_files_get_the_processs_umask(tmp_path, umask):
    """The kernel applies the writer's umask (a new file's mode is 0666 & ~umask), nothing toggles it."""
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    subprocess.run([sys.executable, "-c", _UMASK_PROBE, str(tmp_path), oct(umask)], env=env, check=True,
                   timeout=120)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.bin"]
    for name, content in (("a.txt", b"a"), ("b.bin", b"b")):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o666 & ~umask
        assert (tmp_path / name).read_bytes() == content


def test_temporary_names_say_whose_they_are(tmp_path):
    a, b = temporary_name(tmp_path / "x.nc"), temporary_name(tmp_path / "x.nc")
    assert a != b and a.parent == tmp_path and a.name.startswith(".x.nc.") and a.suffix == ".tmp"
    assert temporary_owner(a.name) == writer_id() == (writer_id()[0], os.getpid())
    assert "." not in writer_id()[0]  # a dotted host name would break the name's fields
    assert temporary_owner("x.nc") is None and temporary_owner(".x.nc.host.pid.abc.tmp") is None


def test_two_writers_into_one_folder_do_not_collide(tmp_path):
    """Concurrent writers of the same names (text, JSON, figures) all succeed; no temporary file is left."""
    errors = []

    def job(i):
        try:
            for _ in range(5):
                write_json_atomic(tmp_path / "same.json", {"writer": i})
                fig, ax = plt.subplots()
                ax.plot([0, 1], [0, i])
                save_figure(fig, tmp_path / "same.png")
        except Exception as exc:  # pragma: no cover - what the test looks for
            errors.append(exc)

    threads = [threading.Thread(target=job, args=(i,)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert sorted(p.name for p in tmp_path.iterdir()) == ["same.json", "same.png"]
    assert json.loads((tmp_path / "same.json").read_text())["writer"] in (0, 1, 2)


def test_save_and_load_round_trip(tmp_path):
    p = transporter()
    res = simulate(p, Road.flat(10.0), duration=0.05, speed=1.0, jit=False, config={"seed": 3})
    npz, js = save_result(res, tmp_path / "run")
    back = load_result(tmp_path / "run")
    np.testing.assert_array_equal(back.x, res.x)
    np.testing.assert_array_equal(back.saturated, res.saturated)
    assert back.status is RunStatus.COMPLETED and back.message == res.message and back.config["seed"] == 3


def test_to_xarray_round_trips_through_netcdf(tmp_path):
    """Every signal, its units and the run's metadata survive to_xarray -> NetCDF -> from_xarray exactly."""
    import xarray as xr

    road = Road.sine(0.01, 2.0, 50.0)
    res = simulate(transporter(), road, duration=0.3, speed=3.0, dt=1e-3, jit=False,
                   u_ff=np.vstack([np.full(300, 150.0), np.zeros(300)]), config={"road": "sine"})
    ds = res.to_xarray()
    assert ds["theta"].attrs["units"] == "rad" and ds["tau"].attrs["units"] == "N m" and ds["time"].size == res.t.size
    path = tmp_path / "run.nc"
    ds.to_netcdf(path, engine="h5netcdf")
    with xr.open_dataset(path, engine="h5netcdf") as back:
        again = type(res).from_xarray(back.load())
    for name in ("t", "x", "u", "road", "F_c"):
        np.testing.assert_array_equal(getattr(again, name), getattr(res, name))
    np.testing.assert_array_equal(again.contact, res.contact)
    np.testing.assert_array_equal(again.saturated, res.saturated)
    assert again.saturated[0].sum() == res.saturated[0].sum() > 0  # the 150 N m input is beyond tau_max = 100
    assert (again.fell, again.status, again.message, again.config) == (res.fell, res.status, res.message,
                                                                      json_safe(res.config))
