"""Problem files: both bundled problems load; every kind of bad file gives a clear error naming file and key."""

import math

import pytest

from segway_ocp import ProblemError, load_problem
from segway_ocp.problem import available_problems, problem_dir


def test_bundled_problems_load():
    assert {"paper", "transporter"} <= set(available_problems())
    p = load_problem("paper")
    assert (p.vehicle.m, p.vehicle.mw, p.vehicle.Iw, p.vehicle.r) == (1.2, 0.2, 0.02e-3, 0.032)
    assert (p.vehicle.L, p.vehicle.k, p.vehicle.c) == (1.0, 0.29, 0.01)
    # SPEC section 2: the seed's k gives a static deflection of about 47 m
    assert p.vehicle.static_deflection == pytest.approx(47.36, rel=1e-3)
    t = load_problem("transporter")
    assert 80 <= t.vehicle.m + t.vehicle.mw <= 120 and 0.2 <= t.vehicle.r <= 0.25
    assert t.limits.tau_w_max > 0 and 0 < t.limits.fall_angle < math.pi / 2


def test_path_and_name_give_the_same_problem():
    assert load_problem(problem_dir() / "paper.toml") == load_problem("paper")


def _write(tmp_path, text_transform):
    src = (problem_dir() / "transporter.toml").read_text()
    f = tmp_path / "bad.toml"
    f.write_text(text_transform(src))
    return f


@pytest.mark.parametrize("transform,msg", [
    (lambda s: s.replace("m = 85.0", "mm = 85.0"), r"bad.toml: unknown key 'vehicle.mm'"),
    (lambda s: s.replace("m = 85.0", ""), r"bad.toml: missing key 'vehicle.m'"),
    (lambda s: s.replace("m = 85.0", 'm = "heavy"'), r"bad.toml: vehicle.m = 'heavy' is not allowed; expected a number in \[1e-06, 100000\]"),
    (lambda s: s.replace("m = 85.0", "m = -1.0"), r"bad.toml: vehicle.m = -1.0 is not allowed"),
    (lambda s: s.replace("L = 0.8", "L = 0.0"), r"bad.toml: vehicle.L = 0.0 is not allowed"),
    (lambda s: s.replace("k = 150000.0", "k = nan"), r"bad.toml: vehicle.k = nan is not allowed"),
    (lambda s: s.replace("r = 0.24", "r = inf"), r"bad.toml: vehicle.r = inf is not allowed"),
    (lambda s: s.replace("fall_angle_deg = 30.0", "fall_angle_deg = 200.0"), r"limits.fall_angle_deg = 200.0"),
    (lambda s: s.replace("horizon = 40", "horizon = 4.5"), r"nmpc.horizon = 4.5 is not allowed"),
    (lambda s: s.replace("r = [0.001, 0.001]\n\n[nmpc]", "r = [0.001]\n\n[nmpc]"), r"lqr.r = \[0.001\]"),
    (lambda s: "colour = 'red'\n" + s, r"unknown key 'colour'"),
    (lambda s: s + "\ncolour = 'red'\n", r"unknown key 'nmpc.colour'"),
    (lambda s: s.replace("[limits]", "[limitz]"), r"unknown key 'limitz'"),
    (lambda s: s.replace("[lqr]", "[road.classes]\nZ = 1e-6\n\n[lqr]"), r"unknown road class 'road.classes.Z'"),
    (lambda s: s + "\n[[[", r"bad.toml: not valid TOML"),
])
def test_bad_files_name_file_key_value_and_range(tmp_path, transform, msg):
    with pytest.raises(ProblemError, match=msg):
        load_problem(_write(tmp_path, transform))


def test_unknown_problem_name_lists_the_bundled_ones():
    with pytest.raises(ProblemError, match="problem 'papr' not found; bundled problems: paper, transporter"):
        load_problem("papr")


def test_overrides_make_new_objects():
    p = load_problem("paper")
    q = p.with_vehicle(c=0.0)
    assert q.vehicle.c == 0.0 and p.vehicle.c == 0.01
    with pytest.raises(ValueError, match="vehicle.m = -2"):
        p.with_vehicle(m=-2.0)
