"""Animation: the GIF has the frames the subsampling rule says, and the wheel where the state puts it.

Identities: ``vehicle_geometry`` against the definition (wheel centre (x, y + r), body (x + L sin theta,
y + r + L cos theta)), its body point at distance L from the wheel centre; the number of frames of the written
GIF equals ``frame_indices``'s count by the rule; the wheel's pixels in the first frame are centred where the
state and the camera window put the wheel centre (within 1.5 px).
"""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from segway_ocp.controllers import start_state
from segway_ocp.lqr import design_lqr
from segway_ocp.plots.animation import FRAME_PX, animate_run, camera_window, frame_indices, vehicle_geometry
from segway_ocp.road import Road
from segway_ocp.simulate import simulate
from tests.problems import random_states, transporter


@pytest.fixture(scope="module")
def problem():
    return transporter()


@pytest.fixture(scope="module")
def run(problem):
    road = Road.iso8608("D", 60.0, seed=2)
    return simulate(problem, road, duration=1.0, speed=4.0, dt=2e-3, controller=design_lqr(problem, 4.0).controller(),
                    x0=start_state(4.0, 0.15))


def test_geometry_is_the_definition(problem):
    v = problem.vehicle
    x = random_states(np.random.default_rng(0), 100, problem)
    g = vehicle_geometry(x, v.r, v.L)
    np.testing.assert_allclose(g["wheel"][1], x[1] + v.r, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g["body"][0], x[0] + v.L * np.sin(x[2]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(g["body"][1], x[1] + v.r + v.L * np.cos(x[2]), rtol=0, atol=1e-12)
    dist = np.hypot(g["body"][0] - g["wheel"][0], g["body"][1] - g["wheel"][1])
    np.testing.assert_allclose(dist, v.L, rtol=1e-12)


@pytest.mark.parametrize("duration, fps, max_s, expected", [(1.0, 20, 8, 21), (100.0, 20, 5, 100),
                                                            (0.01, 20, 5, 2), (3.0, 10, 8, 31)])
def test_frame_rule(duration, fps, max_s, expected):
    t = np.linspace(0.0, duration, 1001)
    idx = frame_indices(t, fps, max_s)
    assert idx.size == expected and idx[0] == 0 and idx[-1] == t.size - 1
    assert np.all(np.diff(idx) > 0)


def _wheel_centre_px(frame: Image.Image) -> tuple[float, float]:
    rgb = np.asarray(frame.convert("RGB")).astype(int)
    mask = (rgb[..., 2] > 200) & (rgb[..., 0] < 90) & (rgb[..., 1] < 120)
    rows, cols = np.nonzero(mask)
    assert rows.size > 50, "no wheel pixels found"
    return cols.mean() + 0.5, rows.mean() + 0.5


def test_gif_frames_and_wheel_position(problem, run, tmp_path):
    calls = []
    path = animate_run(run, tmp_path / "run.gif", problem=problem, fps=20, max_seconds=8,
                       progress=lambda done, total: calls.append((done, total)))
    expected = frame_indices(run.t, 20, 8).size
    assert expected == int(np.floor((run.t[-1] - run.t[0]) * 20 + 1e-9)) + 1
    with Image.open(path) as im:
        assert im.size == FRAME_PX
        assert im.n_frames == expected
        im.seek(0)
        cx, cy = _wheel_centre_px(im)
    assert calls[-1] == (expected, expected) and len(calls) == expected
    v = problem.vehicle
    x_lo, x_hi, y_lo, y_hi = camera_window(run, 0, problem)
    wx, wy = vehicle_geometry(run.x[:, 0], v.r, v.L)["wheel"]
    assert abs(cx - (wx - x_lo) / (x_hi - x_lo) * FRAME_PX[0]) < 1.5
    assert abs(cy - (y_hi - wy) / (y_hi - y_lo) * FRAME_PX[1]) < 1.5


def test_preview_and_plan_are_drawn(problem, run, tmp_path):
    n = run.t.size
    s = run.x[0][:, None] + np.linspace(0, 3, 30)[None, :]
    preview = np.stack([s, 0.01 * np.sin(s)], axis=1)
    predicted = np.repeat(run.x[:, :, None], 5, axis=2).transpose(1, 0, 2)
    path = animate_run(run, tmp_path / "nmpc.gif", problem=problem, fps=5, max_seconds=1, preview=preview,
                       predicted=predicted)
    with Image.open(path) as im:
        assert im.n_frames == 5
    assert preview.shape == (n, 2, 30)


def test_bad_inputs(problem, run, tmp_path):
    with pytest.raises(ValueError, match="expected a file ending .gif or .mp4"):
        animate_run(run, tmp_path / "run.avi", problem=problem)
    with pytest.raises(ValueError, match="preview has shape"):
        animate_run(run, tmp_path / "run.gif", problem=problem, preview=np.zeros((3, 2, 4)))
    with pytest.raises(ValueError, match="fps"):
        frame_indices(run.t, 0.0, 5.0)


def test_cli_animate_flag(problem, run, tmp_path):
    """``--animate`` parses to a path next to the results, and a bad suffix is a one-line usage error."""
    from segway_ocp.cli.common import ArgParser, UsageError
    from segway_ocp.cli.export import add_animate, animation_path, write_animation

    parser = ArgParser()
    add_animate(parser)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(["--animate", "--json"])
    assert animation_path(args, tmp_path / "run_stem") == tmp_path / "run_stem.gif"
    path = write_animation(run, args, tmp_path / "run_stem", problem=problem)
    with Image.open(path) as im:
        assert im.n_frames == frame_indices(run.t, 20, 8).size
    with pytest.raises(UsageError, match="--animate"):
        animation_path(parser.parse_args(["--animate", "x.png"]), tmp_path / "s")


def test_nmpc_overlays(problem, run):
    """Preview rows: positions x_k + v t_i and the road's heights there; plans unpacked state by state."""
    from dataclasses import replace

    from segway_ocp.plots.animation import nmpc_overlays
    from segway_ocp.nmpc import build_nmpc

    nm = build_nmpc(problem, 4.0, jit=False, horizon=4)
    road = Road.iso8608("D", 60.0, seed=2)
    preview, predicted = nmpc_overlays(run, nm, road, 4.0)
    assert predicted is None and preview.shape == (run.t.size, 2, nm.preview_times().size)
    np.testing.assert_allclose(preview[7, 0], run.x[0, 7] + 4.0 * nm.preview_times(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(preview[7, 1], road.height(preview[7, 0]), rtol=0, atol=1e-12)
    plans = np.random.default_rng(0).normal(size=(run.t.size - 1, nm.n_plan))
    _, predicted = nmpc_overlays(replace(run, extra={"plan": plans}), nm, road, 4.0)
    assert predicted.shape == (run.t.size, 6, nm.horizon + 1)
    np.testing.assert_array_equal(predicted[3][:, 2], plans[3][12:18])
