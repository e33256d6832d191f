"""The examples keep working: each runs with tiny sizes and writes what it says it writes.

Identities: the example's LQR is stable with a small Riccati residual, its C export builds; the simulated
run completes and its saved result loads back equal.
"""

from __future__ import annotations

import runpy
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from segway_ocp.results import load_result

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _main(name):
    return runpy.run_path(str(EXAMPLES / name), run_name="example")["main"]


def test_design_lqr(tmp_path):
    out = _main("design_lqr.py")(tmp_path, quick=True)
    d = out["design"]
    assert np.all(d.closed_loop_eigenvalues.real < 0) and d.riccati_residual < 1e-9
    assert (out["c_dir"] / "segway_controller.h").is_file()
    if shutil.which("gcc") and shutil.which("make"):
        assert subprocess.run(["make", "-s", "-C", str(out["c_dir"])]).returncode == 0


def test_simulate_road(tmp_path):
    out = _main("simulate_road.py")(tmp_path, quick=True)
    res = out["result"]
    assert res.success and out["png"].is_file() and out["gif"].is_file()
    back = load_result(tmp_path / "simulate_D")
    np.testing.assert_array_equal(back.x, res.x)


def test_run_nmpc(tmp_path):
    out = _main("run_nmpc.py")(tmp_path, quick=True)
    res = out["result"]
    assert res.success and res.stats["fallbacks"] == 0 and out["gif"].is_file()
    assert "SEGWAY_N_PREVIEW" in (out["c_dir"] / "segway_controller.h").read_text()


def test_stability_map(tmp_path):
    pytest.importorskip("segway_ocp.analysis.stability", reason="the stability library (analysis.stability) is "
                        "not on this branch yet")
    import xarray as xr

    out = _main("stability_map.py")(tmp_path, quick=True)
    ds = out["dataset"]
    with xr.open_dataset(out["netcdf"]) as back:
        np.testing.assert_array_equal(back["p_fall"].values, ds["p_fall"].values)
        np.testing.assert_array_equal(back["n_fell"].values, ds["fell"].values.sum(axis=2))
    assert out["png"].is_file()
