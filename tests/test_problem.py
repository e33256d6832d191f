"""Problem files: both bundled problems load; every kind of bad file gives a clear error naming file and key."""

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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
    # issue 13: names, magnitudes, the NMPC's horizon and sample time as the CLI holds them, the road force
    (lambda s: s.replace('name = "transporter"', 'name = "../../evil/x"'),
     r"bad.toml: name = '../../evil/x' is not allowed; expected a plain identifier"),
    (lambda s: s.replace('name = "transporter"', 'name = "a/b"'), r"name = 'a/b' is not allowed"),
    (lambda s: s.replace('name = "transporter"', 'name = ".."'), r"name = '..' is not allowed"),
    (lambda s: s.replace('name = "transporter"', 'name = ""'), r"name = '' is not allowed"),
    (lambda s: s.replace("m = 85.0", "m = 1e300"), r"vehicle.m = 1e\+300 is not allowed; expected a number in "
                                                   r"\[1e-06, 100000\]"),
    (lambda s: s.replace("k = 150000.0", "k = 1e12"), r"vehicle.k = 1000000000000.0 is not allowed; expected a "
                                                      r"number in \[1e-06, 1e\+09\]"),
    (lambda s: s.replace("L = 0.8", "L = 1000.0"), r"vehicle.L = 1000.0 is not allowed; expected a number in "
                                                   r"\[0.0001, 100\]"),
    (lambda s: s.replace("Iw = 0.6", "Iw = 1e-300"), r"vehicle.Iw = 1e-300 is not allowed"),
    (lambda s: s.replace("tau_max = 100.0", "tau_max = 1e9"), r"limits.tau_max = 1000000000.0 is not allowed"),
    (lambda s: s.replace("horizon = 40", "horizon = 100000000"),
     r"nmpc.horizon = 100000000 is not allowed; expected an integer in \[2, 400\]"),
    (lambda s: s.replace("horizon = 40", "horizon = 1"), r"nmpc.horizon = 1 is not allowed"),
    (lambda s: s.replace("dt = 0.02", "dt = 0.0005"),
     r"nmpc.dt = 0.0005 is not allowed; expected a multiple of 0.001 s in \[0.001, 0.2\]"),
    (lambda s: s.replace("dt = 0.02", "dt = 0.0215"), r"nmpc.dt = 0.0215 is not allowed"),
    (lambda s: s.replace("dt = 0.02", "dt = 0.5"), r"nmpc.dt = 0.5 is not allowed"),
    (lambda s: s.replace('road_force = "gradient"', 'road_force = "sideways"'),
     r"bad.toml: contact.road_force = 'sideways' is not allowed; expected one of 'gradient', 'vertical'"),
    (lambda s: s.replace('road_force = "gradient"', 'road_force = 1'), r"contact.road_force = 1 is not allowed"),
    (lambda s: s.replace('road_force = "gradient"', 'road_forces = "gradient"'),
     r"unknown key 'contact.road_forces'"),
    (lambda s: s.replace('road_force = "gradient"', ''), r"missing key 'contact.road_force'"),
    (lambda s: s.replace("[road.classes]", "[road.classes]").replace("# no [road.classes]", "[road.classes]\nA = 5.0\n#"),
     r"road.classes.A = 5.0 is not allowed"),
])
def test_bad_files_name_file_key_value_and_range(tmp_path, transform, msg):
    with pytest.raises(ProblemError, match=msg):
        load_problem(_write(tmp_path, transform))


def test_a_file_that_is_not_utf8_is_a_one_line_error(tmp_path):
    f = tmp_path / "latin.toml"
    f.write_bytes((problem_dir() / "transporter.toml").read_bytes().replace(b"rider", b"r\xe9der"))
    with pytest.raises(ProblemError) as exc:
        load_problem(f)
    assert str(exc.value).startswith("latin.toml: not a UTF-8 text file") and "\n" not in str(exc.value)


def test_contact_table_is_optional_and_defaults_to_vertical(tmp_path):
    src = (problem_dir() / "transporter.toml").read_text()
    start = src.index("[contact]")
    f = tmp_path / "old.toml"
    f.write_text(src[:start] + src[src.index("[lqr]"):])
    p = load_problem(f)
    assert p.contact.road_force == "vertical"
    assert load_problem("transporter").contact.road_force == "gradient"
    assert load_problem("paper").contact.road_force == "vertical"


def test_limit_vector_is_a_fresh_array():
    lim = load_problem("transporter").limits
    u = lim.u_max
    assert u.tolist() == [lim.tau_max, lim.tau_w_max]
    u[0] = 0.0
    assert lim.u_max[0] == lim.tau_max


def test_problem_names_cannot_leave_the_problem_folder():
    with pytest.raises(ProblemError, match="problem '../paper' not found"):
        load_problem("../paper")


def test_unknown_problem_name_lists_the_bundled_ones():
    with pytest.raises(ProblemError, match="problem 'papr' not found; bundled problems: paper, transporter"):
        load_problem("papr")


def test_overrides_make_new_objects():
    p = load_problem("paper")
    q = p.with_vehicle(c=0.0)
    assert q.vehicle.c == 0.0 and p.vehicle.c == 0.01
    with pytest.raises(ValueError, match="vehicle.m = -2"):
        p.with_vehicle(m=-2.0)


def test_bundled_files_ship_inside_the_package():
    """The package's ``problems`` folder (package data, so a wheel carries it) holds the repository's files."""
    import segway_ocp

    pkg = Path(segway_ocp.__file__).resolve().parent / "problems"
    assert problem_dir().resolve() == pkg.resolve()
    repo = Path(__file__).resolve().parents[1] / "problems"
    if repo.is_dir():  # a source checkout: the top-level problems/ is the same content
        assert sorted(p.name for p in repo.glob("*.toml")) == sorted(p.name for p in pkg.glob("*.toml"))
        for f in repo.glob("*.toml"):
            assert (pkg / f.name).read_bytes() == f.read_bytes()


_KEYS = ["m = 85.0", "L = 0.8", "k = 150000.0", "c = 400.0", "tau_max = 100.0", "horizon = 40", "dt = 0.02",
         "slack_weight = 1e5", "n0 = 0.1", 'road_force = "gradient"']


@given(key=st.sampled_from(_KEYS),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**20, 10**20),
                       st.text(max_size=8), st.booleans()))
@settings(max_examples=200, deadline=None)
def test_random_edits_load_or_fail_with_one_line(tmp_path_factory, key, value):
    import json

    src = (problem_dir() / "transporter.toml").read_text()
    # TOML literals: strings quoted, booleans lower case; Python's float repr (inf, nan, 1e+300) is valid TOML
    lit = json.dumps(value) if isinstance(value, str) else str(value).lower() if isinstance(value, bool) else \
        repr(value)
    f = tmp_path_factory.mktemp("fuzz") / "fuzz.toml"
    f.write_text(src.replace(key, key.split(" = ")[0] + " = " + lit))
    try:
        p = load_problem(f)
    except ProblemError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("fuzz.toml: ")
    else:
        assert p.vehicle.m <= 1e5 and 2 <= p.nmpc.horizon <= 400 and p.contact.road_force in ("gradient",
                                                                                              "vertical")


@pytest.mark.parametrize("text", ["a = " + "[" * 100_000 + "]" * 100_000,
                                  "a = " + "{b = " * 50_000 + "1" + "}" * 50_000, "x = [[[[[[[[[[" * 20_000])
def test_any_unreadable_toml_is_one_line(tmp_path, text):
    """Cause: only the parser's decode error was turned into a ProblemError; deep nesting raised RecursionError."""
    path = tmp_path / "deep.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ProblemError, match="deep.toml: not valid TOML") as exc:
        load_problem(path)
    assert "\n" not in str(exc.value)


def test_a_byte_order_mark_is_skipped(tmp_path):
    """A BOM (some editors write one) is not part of the TOML: the file loads as without it."""
    src = problem_dir() / "transporter.toml"
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + src.read_bytes())
    assert load_problem(path) == load_problem(src)
