"""Road identities of SPEC section 3a: Hermite interpolation, lead-in, obstacles, the wheel's envelope, parsing."""

import casadi as ca
import numpy as np
import pytest
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from segway_ocp import Road, RoadError
from segway_ocp.road import (DEFAULT_LEAD_IN, ISO8608_CLASSES, OBSTACLE_GAP, envelope, parse_road_spec,
                             road_bank)

from .problems import paper, transporter


def _fit(road: Road, band=(0.011, 2.83)):
    f, P = scipy.signal.welch(road.heights[:-1], fs=1.0 / road.ds, nperseg=2**15)
    m = (f >= band[0] * 1.5) & (f <= band[1] * 0.9)
    slope, icpt = np.polyfit(np.log(f[m] / 0.1), np.log(P[m]), 1)
    return np.exp(icpt), -slope


# ---------------------------------------------------------------------------------------------------------------
# interpolation

def test_hermite_spline_is_exact_for_cubics():
    """Node heights and slopes of a cubic give back the cubic and its derivative between the nodes."""
    s = np.linspace(0.0, 10.0, 1001)
    def p(z): return 0.3 - 0.2 * z + 0.05 * z**2 - 0.004 * z**3
    def dp(z): return -0.2 + 0.1 * z - 0.012 * z**2
    road = Road.from_samples(s, p(s), slopes=dp(s))
    q = np.random.default_rng(0).uniform(0, 9.999, 500)
    np.testing.assert_allclose(road.height(q), p(q), rtol=0, atol=1e-12)
    np.testing.assert_allclose(road.slope(q), dp(q), rtol=0, atol=1e-12)


@pytest.mark.parametrize("make", [
    lambda: Road.iso8608("H", 300.0, seed=4),
    lambda: Road.iso8608("F", 300.0, seed=4, problem=transporter()),
    lambda: Road.obstacle("curb:0.05", problem=transporter()),
    lambda: Road.obstacle("pothole:0.1:1.5", problem=paper()),
], ids=["iso", "iso-enveloped", "curb-enveloped", "pothole"])
def test_numpy_and_casadi_lookups_agree(make):
    road = make()
    f = road.casadi_function()
    s = np.r_[np.random.default_rng(1).uniform(-road.period, 2 * road.period, 400), 0.0, road.period,
              road.s[7], 10.0]
    got = np.asarray(f.map(s.size)(s)).reshape(2, -1)
    np.testing.assert_allclose(got[0], road.height(s), rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[1], road.slope(s), rtol=0, atol=1e-12)
    # the CasADi slope is the derivative of the CasADi height (AD through the spline)
    z = ca.SX.sym("z")
    dh = ca.Function("dh", [z], [ca.jacobian(f(z)[0], z)]).map(s.size)(s)
    np.testing.assert_allclose(np.asarray(dh).ravel(), got[1], rtol=1e-12, atol=1e-12)


def test_road_bank_of_enveloped_roads_selects_and_scales():
    tp = transporter()
    roads = [Road.iso8608("E", 150.0, seed=k, problem=tp) for k in (1, 2)]
    bank = road_bank(roads)
    s = np.linspace(0, 300, 77)
    for j, r in enumerate(roads):
        got = np.asarray(bank.map(s.size)(s, j, 0.5)).reshape(2, -1)
        np.testing.assert_allclose(got, 0.5 * np.vstack([r.height(s), r.slope(s)]), rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------------------------
# lead-in

@pytest.mark.parametrize("make", [
    lambda: Road.iso8608("H", 200.0, seed=3),
    lambda: Road.iso8608("G", 200.0, seed=3, problem=transporter()),
    lambda: Road.obstacle("curb:0.1"),
    lambda: Road.obstacle("bump:0.05:0.5", problem=transporter()),
], ids=["iso", "iso-enveloped", "curb", "bump-enveloped"])
def test_lead_in_starts_flat_and_the_period_wraps_continuously(make):
    road = make()
    assert road.meta["lead_in_m"] == DEFAULT_LEAD_IN
    assert road.height(0.0) == 0.0 and road.slope(0.0) == 0.0
    P, e = road.period, 1e-9
    assert abs(road.height(P - e) - road.height(e)) < 1e-12 and abs(road.slope(P - e) - road.slope(e)) < 1e-7
    q = np.linspace(0, 0.5, 51)
    w = 0.5 * (1 - np.cos(np.pi * q / DEFAULT_LEAD_IN))
    assert np.all(np.abs(road.height(q)) <= 1.01 * w * np.abs(road.heights).max())  # faded in


def test_lead_in_window_is_the_raised_cosine():
    raw = Road.iso8608("D", 200.0, seed=7, lead_in=0.0)
    faded = Road.iso8608("D", 200.0, seed=7)
    s = raw.s[:400]  # the first 4 m: inside the 5 m lead-in
    w = 0.5 * (1 - np.cos(np.pi * s / DEFAULT_LEAD_IN))
    dw = 0.5 * np.pi / DEFAULT_LEAD_IN * np.sin(np.pi * s / DEFAULT_LEAD_IN)
    np.testing.assert_allclose(faded.heights[:400], w * raw.heights[:400], rtol=1e-14, atol=1e-18)
    np.testing.assert_allclose(faded.slopes[:400], dw * raw.heights[:400] + w * raw.slopes[:400], rtol=1e-13,
                               atol=1e-18)
    mid = slice(1000, 2000)
    np.testing.assert_array_equal(faded.heights[mid], raw.heights[mid])


@pytest.mark.parametrize("cls", ["A", "E", "H"])
def test_raw_profile_still_passes_the_psd_fit(cls):
    for road in (Road.iso8608(cls, 5000.0, seed=11, lead_in=0.0),
                 Road.iso8608(cls, 5000.0, seed=11, problem=transporter(), envelope=False)):
        gd0, w = _fit(road)
        assert abs(gd0 / ISO8608_CLASSES[cls] - 1) <= 0.10 and abs(w - 2.0) <= 0.05


# ---------------------------------------------------------------------------------------------------------------
# obstacles and their text form

def test_obstacles_have_their_shape_and_place():
    s0 = DEFAULT_LEAD_IN + OBSTACLE_GAP
    bump = Road.obstacle("bump:0.08:2")
    assert bump.height(s0 + 1.0) == pytest.approx(0.08, rel=1e-12) and bump.height(s0 - 0.01) == 0.0
    assert bump.height(s0 + 2.01) == 0.0 and bump.slope(s0 + 0.5) == pytest.approx(0.08 * np.pi / 2, rel=1e-9)
    hole = Road.obstacle("pothole:0.1:1")
    assert hole.height(s0 + 0.5) == pytest.approx(-0.1, rel=1e-12) and hole.heights.max() == 0.0
    curb = Road.obstacle("curb:0.05", length=80.0)
    assert curb.period >= 80.0 and curb.height(s0 - 0.01) == 0.0
    np.testing.assert_array_equal(curb.height(np.linspace(s0, curb.period - DEFAULT_LEAD_IN, 200)), 0.05)
    assert curb.height(curb.period - 1e-9) < 1e-12  # it comes down over the fade-out, not in a step


def test_enveloped_only_for_gradient_problems():
    assert "envelope_radius_m" in Road.iso8608("C", 100.0, problem=transporter()).meta
    assert "envelope_radius_m" not in Road.iso8608("D", 100.0, problem=paper()).meta
    assert "envelope_radius_m" not in Road.iso8608("C", 100.0, problem=transporter(), envelope=False).meta
    with pytest.raises(RoadError, match="envelope = True needs a problem"):
        Road.iso8608("C", 100.0, envelope=True)


@pytest.mark.parametrize("text,expect", [
    ("F", ("iso", "F", None, None)), ("h", ("iso", "H", None, None)),
    ("bump:0.05:1", ("bump", None, 0.05, 1.0)), ("curb:0.04", ("curb", None, 0.04, None)),
    ("pothole:1:50", ("pothole", None, 1.0, 50.0)), (" CURB:0.1 ", ("curb", None, 0.1, None)),
])
def test_parse_road_spec_accepts_the_allowed_forms(text, expect):
    c = parse_road_spec(text)
    assert (c.kind, c.road_class, c.height, c.length) == expect


@pytest.mark.parametrize("text", ["curb:x", "Z", "bump:0.1", "curb:0", "curb:-0.1", "curb:1.5", "bump:0.1:0.01",
                                  "bump:0.1:51", "pothole:0.1:nan", "curb:inf", "wall:1", "", "curb:0.1:2", "FF"])
def test_parse_road_spec_rejects_with_one_line_naming_the_forms(text):
    with pytest.raises(RoadError) as exc:
        parse_road_spec(text)
    msg = str(exc.value)
    assert msg == (f"road {text!r} is not allowed; expected a class letter A-H or bump:H:L, curb:H, pothole:D:L "
                   "with H, D in (0, 1] m and L in [0.05, 50] m")


def test_parse_road_spec_uses_the_problems_classes():
    assert parse_road_spec("D", paper()).road_class == "D"
    with pytest.raises(RoadError, match=r"expected a class letter \(A, D, H\) of problem 'paper'"):
        parse_road_spec("C", paper())
    road = Road.from_spec("curb:0.04", 50.0, problem=transporter())
    assert road.meta["obstacle"] == "curb" and "envelope_radius_m" in road.meta


# ---------------------------------------------------------------------------------------------------------------
# the wheel's envelope

@pytest.mark.parametrize("h", [0.02, 0.05, 0.12])
def test_envelope_of_a_step_is_the_circular_arc(h):
    """Step up of height h at s_step: y_env = max(0, h - r + sqrt(r^2 - d^2)), d = s_step - s (closed form).

    The arc starts at d = sqrt(2 r h - h^2) with the steepest slope sqrt(2 r h - h^2) / (r - h) (0.77 for
    h = 0.05, r = 0.24); at the nodes the envelope and its slope d / sqrt(r^2 - d^2) are exact.
    """
    r, ds = 0.24, 1e-3
    n = 20000
    s = np.arange(n) * ds
    i0 = 5000
    y = np.where((np.arange(n) >= i0) & (np.arange(n) < 15000), h, 0.0)  # a plateau: periodic
    env, sl = envelope(y, ds, r)
    d = s[i0] - s[i0 - 400:i0 + 1]
    arc = np.where(d < r, h - r + np.sqrt(np.maximum(r * r - d * d, 0.0)), -1.0)
    expect = np.maximum(0.0, arc)
    np.testing.assert_allclose(env[i0 - 400:i0 + 1], expect, rtol=0, atol=1e-12)
    on_arc = arc > 0
    da = d[on_arc]
    np.testing.assert_allclose(sl[i0 - 400:i0 + 1][on_arc], da / np.sqrt(r * r - da * da), rtol=1e-12)
    np.testing.assert_array_equal(sl[i0 - 400:i0 + 1][~on_arc], 0.0)
    np.testing.assert_allclose(env[i0:i0 + 4000], h, rtol=0, atol=1e-15)  # on top of the plateau
    steepest = np.sqrt(2 * r * h - h * h) / (r - h)
    # the node nearest the arc's start lies within ds of it; the slope's derivative there is r^2 / (r - h)^3
    assert steepest - r * r / (r - h) ** 3 * ds <= sl.max() <= steepest
    if h == 0.05:
        assert steepest == pytest.approx(0.772, abs=1e-3)


def test_curb_for_the_transporter_is_climbed_on_the_arc():
    tp = transporter()
    road = Road.obstacle("curb:0.05", problem=tp)
    r, h = tp.vehicle.r, 0.05
    steepest = np.sqrt(2 * r * h - h * h) / (r - h)
    assert steepest - r * r / (r - h) ** 3 * road.ds <= road.slopes.max() <= steepest
    assert np.all(np.diff(road.heights[:road.s.size // 2]) >= 0)  # it only climbs up to the fade-out
    np.testing.assert_array_equal(road.heights[:int(9.5 / road.ds)], 0.0)  # flat before the arc


def test_envelope_leaves_a_long_sine_unchanged():
    """Wavelength 50 m >> r: the envelope differs by r (sqrt(1 + yr'^2) - 1) + O(r^2 yr'') < 1e-6."""
    road = Road.sine(0.02, 50.0, 200.0)
    env = road.enveloped(0.24)
    s = np.linspace(0, 200, 4001) + 0.003
    np.testing.assert_allclose(env.height(s), road.height(s), rtol=0, atol=1e-6)
    np.testing.assert_allclose(env.slope(s), road.slope(s), rtol=0, atol=1e-5)


@given(st.text(max_size=20))
@settings(max_examples=300, deadline=None)
def test_parse_road_spec_answers_any_text_with_a_choice_or_a_road_error(text):
    try:
        c = parse_road_spec(text)
    except RoadError as exc:
        assert "\n" not in str(exc)
    else:
        assert c.kind in ("iso", "bump", "curb", "pothole")
