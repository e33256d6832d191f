"""Road identities: ISO 8608 PSD level and slope per class, reproducibility, CasADi form, errors."""

import casadi as ca
import numpy as np
import pytest
import scipy.signal

from segway_ocp import Road, RoadError
from segway_ocp.road import ISO8608_CLASSES, class_table, road_bank

from .problems import paper, transporter


def _fit(road: Road, band=(0.011, 2.83)):
    f, P = scipy.signal.welch(road.heights[:-1], fs=1.0 / road.ds, nperseg=2**15)
    m = (f >= band[0] * 1.5) & (f <= band[1] * 0.9)
    slope, icpt = np.polyfit(np.log(f[m] / 0.1), np.log(P[m]), 1)
    return np.exp(icpt), -slope


@pytest.mark.parametrize("cls", list("ABCDEFGH"))
def test_welch_psd_recovers_class_level_and_slope(cls):
    road = Road.iso8608(cls, 5000.0, seed=11)
    gd0, w = _fit(road)
    assert abs(gd0 / ISO8608_CLASSES[cls] - 1) <= 0.10
    assert abs(w - 2.0) <= 0.05


def test_rms_matches_spec_values():
    # SPEC section 3: RMS elevation over the band A 3.8 mm, C 15.2 mm, D 30.5 mm, H 487 mm
    expect = {"A": 3.8e-3, "C": 15.2e-3, "D": 30.5e-3, "H": 487e-3}
    for cls, rms in expect.items():
        assert Road.iso8608(cls, 3000.0, seed=2).rms() == pytest.approx(rms, rel=0.02)


def test_problem_table_overrides_standard():
    p = paper()
    assert class_table(p) == {"A": 16e-6, "D": 256e-6, "H": 4096e-6}
    assert class_table(transporter()) == ISO8608_CLASSES
    # the seed's "H" is ISO class E: the same seed gives the same profile
    a = Road.iso8608("H", 500.0, seed=3, problem=p)
    b = Road.iso8608("E", 500.0, seed=3)
    np.testing.assert_array_equal(a.heights, b.heights)
    with pytest.raises(RoadError, match="road class 'C' is not allowed; problem 'paper' has classes A, D, H"):
        Road.iso8608("C", 100.0, seed=0, problem=p)


def test_same_seed_same_profile_other_seed_different():
    a = Road.iso8608("D", 700.0, seed=5)
    b = Road.iso8608("D", 700.0, seed=5)
    c = Road.iso8608("D", 700.0, seed=6)
    np.testing.assert_array_equal(a.heights, b.heights)
    assert np.corrcoef(a.heights, c.heights)[0, 1] < 0.5


def test_classes_of_one_seed_differ_by_the_amplitude_factor():
    a = Road.iso8608("B", 400.0, seed=9)
    h = Road.iso8608("H", 400.0, seed=9)
    np.testing.assert_allclose(h.heights, a.heights * np.sqrt(ISO8608_CLASSES["H"] / ISO8608_CLASSES["B"]),
                               rtol=1e-12, atol=1e-15)


def test_long_enough_for_a_minute_at_40_kmh():
    road = Road.iso8608("C", 40 / 3.6 * 60, seed=0)
    assert road.period >= 40 / 3.6 * 60


def test_slope_is_derivative_of_height():
    """The Hermite spline's slope is the exact derivative of its height (central differences, h = 1e-5 m)."""
    road = Road.iso8608("E", 300.0, seed=1)
    s = np.linspace(10, 290, 5001) + 1e-3 * np.pi  # off the nodes
    d = (road.height(s + 1e-5) - road.height(s - 1e-5)) / 2e-5
    # error of the difference quotient: h^2 / 6 times the third derivative (~1e3 m^-2 here), plus rounding
    np.testing.assert_allclose(d, road.slope(s), rtol=0, atol=1e-6)


def test_casadi_form_matches_numpy_and_is_periodic():
    road = Road.iso8608("H", 200.0, seed=4)
    f = road.casadi_function()
    s = np.array([0.0, 0.123, 55.5, 199.99, road.period + 3.3, -7.1])
    got = np.array([np.asarray(f(si)).ravel() for si in s]).T
    np.testing.assert_allclose(got[0], road.height(s), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(got[1], road.slope(s), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(road.height(s[-2]), road.height(3.3), rtol=1e-12)
    # usable inside symbolic expressions
    x = ca.SX.sym("x")
    g = ca.Function("g", [x], [ca.jacobian(f(x)[0], x)])
    assert np.isfinite(float(g(1.0)))


def test_road_bank_selects_and_scales():
    r1 = Road.iso8608("C", 150.0, seed=1)
    r2 = Road.iso8608("C", 150.0, seed=2)
    bank = road_bank([r1, r2])
    s = 33.3
    np.testing.assert_allclose(np.asarray(bank(s, 1, 2.0)).ravel(), 2.0 * np.array([r2.height(s), r2.slope(s)]),
                               rtol=1e-12)


@pytest.mark.parametrize("kw,msg", [
    (dict(road_class="Z", length=100.0), "road class 'Z' is not allowed"),
    (dict(road_class="A", length=0.0), "length = 0.0 is not allowed"),
    (dict(road_class="A", length=-5.0), "length = -5.0 is not allowed"),
    (dict(road_class="A", length=float("nan")), "length = nan is not allowed"),
    (dict(road_class="A", length=100.0, seed=-1), "seed = -1 is not allowed"),
])
def test_bad_requests_are_clear_errors(kw, msg):
    with pytest.raises(RoadError, match=msg):
        Road.iso8608(**kw)


def test_sine_road_is_exact():
    road = Road.sine(0.01, 2.0, 100.0)
    s = np.linspace(0, 10, 11)
    np.testing.assert_allclose(road.height(s), 0.01 * np.sin(np.pi * s), atol=1e-15)
