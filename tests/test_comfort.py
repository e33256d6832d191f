"""Identities of the ISO 2631-1 weightings and comfort measures (segway_ocp.analysis.comfort).

Tabulated values: ISO 8041-1:2017 Annex B (design-goal weighting factor and phase per one-third-octave band,
band n at 10^(n/10) Hz, 4 significant figures; Table B.3 Wd, Table B.8 Wk) and Table 1 (Wd at 100 rad/s), as
transcribed in the test data of the phonometry library (github.com/jmrplens/phonometry,
tests/reference_data/vibration.py).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import signal

from segway_ocp.analysis import comfort

FS = 1000.0  # sampling rate of the time-domain tests [Hz]
SETTLE_S = 5.0  # start-up transient left out [s]: slowest filter mode decays as exp(-t / 0.56 s)
EVAL_S = 20.0  # evaluated duration [s]; every test frequency makes whole periods in it


def _sine(amplitude: float, freq: float, fs: float = FS, duration: float = SETTLE_S + EVAL_S) -> np.ndarray:
    t = np.arange(round(duration * fs)) / fs
    return amplitude * np.sin(2.0 * math.pi * freq * t)


def _gain(freq: float, weighting: str) -> float:
    return float(abs(comfort.weighting_response(freq, weighting)))


def _half_unit_of_last_digit(value: float, digits: int) -> float:
    """Rounding bound of a value printed to ``digits`` significant figures."""
    return 0.5 * 10.0 ** (math.floor(math.log10(abs(value))) - digits + 1)


# ---------------------------------------------------------------------------------------------------------------
# analogue weighting against the standard

# ISO 8041-1:2017 Annex B: (band n, factor) at f = 10^(n/10) Hz, every third band and the reference bands
ANNEX_B_FACTORS = {
    "Wk": [(-10, 0.03121), (-7, 0.1207), (-4, 0.3504), (-1, 0.4767), (0, 0.4825), (2, 0.4935), (5, 0.8071),
           (7, 1.039), (8, 1.054), (9, 1.037), (11, 0.8989), (14, 0.5103), (17, 0.2451), (20, 0.08873),
           (23, 0.01528), (26, 0.001978)],
    "Wd": [(-10, 0.06242), (-7, 0.242), (-4, 0.7097), (-1, 0.9914), (0, 1.011), (2, 0.9707), (5, 0.6398),
           (8, 0.3226), (11, 0.1597), (14, 0.07958), (17, 0.03872), (20, 0.01414), (23, 0.002442),
           (26, 0.0003164)],
}
# ISO 8041-1:2017 Annex B: (band n, phase [deg]) as printed (one continuous branch, compared modulo 360)
ANNEX_B_PHASES = {
    "Wk": [(-10, 159.8), (0, 40.06), (8, -6.841), (16, -109.9), (26, -247.9)],
    "Wd": [(-5, 102.8), (0, 13.09), (8, -78.34), (20, -179.0)],
}


def test_wk_peak_is_1_054_near_6_hz():
    f = np.linspace(5.0, 7.0, 20001)
    gain = np.abs(comfort.weighting_response(f, "Wk"))
    i = int(np.argmax(gain))
    assert 0 < i < f.size - 1  # an interior maximum
    assert gain[i] == pytest.approx(1.054, abs=1e-3)
    assert 6.0 < f[i] < 6.4


def test_wd_at_1_hz_is_1_011():
    assert _gain(1.0, "Wd") == pytest.approx(1.011, abs=5e-4)


@pytest.mark.parametrize("weighting", comfort.WEIGHTINGS)
def test_annex_b_factors_within_print_rounding(weighting):
    for n, printed in ANNEX_B_FACTORS[weighting]:
        assert abs(_gain(10.0 ** (n / 10.0), weighting) - printed) <= _half_unit_of_last_digit(printed, 4), n


@pytest.mark.parametrize("weighting", comfort.WEIGHTINGS)
def test_annex_b_phases_within_print_rounding(weighting):
    for n, printed in ANNEX_B_PHASES[weighting]:
        phase = math.degrees(np.angle(comfort.weighting_response(10.0 ** (n / 10.0), weighting)))
        difference = (phase - printed + 180.0) % 360.0 - 180.0
        assert abs(difference) <= _half_unit_of_last_digit(printed, 4), n


def test_wd_at_100_rad_per_s_matches_iso_8041_table_1():
    assert _gain(100.0 / (2.0 * math.pi), "Wd") == pytest.approx(0.1261, abs=5e-5)


def test_weightings_reject_dc_and_keep_shape():
    f = np.array([[0.0, 1.0], [2.0, 4.0]])
    h = comfort.weighting_response(f, "Wk")
    assert h.shape == f.shape and h.dtype == complex
    assert h[0, 0] == 0.0


# ---------------------------------------------------------------------------------------------------------------
# digital filters against the analogue response


@pytest.mark.parametrize("method", comfort.FILTER_METHODS)
@pytest.mark.parametrize("weighting", comfort.WEIGHTINGS)
def test_digital_magnitude_matches_analogue_at_1_khz(weighting, method):
    f = np.array([0.5, 1.0, 2.0, 4.0, 6.3, 8.0, 16.0])
    sos = comfort.weighting_filter(FS, weighting, method=method)
    _, h = signal.sosfreqz(sos, worN=f, fs=FS)
    np.testing.assert_allclose(np.abs(h), np.abs(comfort.weighting_response(f, weighting)), rtol=0.01)


@pytest.mark.parametrize("fs", [200.0, 320.0, 1000.0, 5000.0])
@pytest.mark.parametrize("weighting", comfort.WEIGHTINGS)
def test_matched_filter_within_half_percent_up_to_quarter_fs(weighting, fs):
    sos = comfort.weighting_filter(fs, weighting)
    assert sos.shape == (4 if weighting == "Wk" else 3, 6)
    assert np.all(sos[:, 3] == 1.0)
    for section in sos:  # stable, minimum phase (the high-pass's zeros sit on z = 1)
        assert np.max(np.abs(np.roots(section[3:]))) < 1.0
        assert np.max(np.abs(np.roots(section[:3]))) <= 1.0 + 1e-6
    f = np.geomspace(0.1, fs / 4.0, 2000)
    _, h = signal.sosfreqz(sos, worN=f, fs=fs)
    ratio = h / comfort.weighting_response(f, weighting)
    assert np.max(np.abs(np.abs(ratio) - 1.0)) < 0.005
    # the phase error is a time advance of about one sample plus a few degrees
    phase = np.unwrap(np.angle(ratio))
    omega = 2.0 * math.pi * f
    advance = np.sum(phase * omega) / np.sum(omega * omega)  # [s]
    assert 0.7 < advance * fs < 1.3
    assert np.max(np.abs(np.degrees(phase - omega * advance))) < 3.5


# ---------------------------------------------------------------------------------------------------------------
# measures on sinusoids


SINES = [("Wk", 1.0), ("Wk", 6.3), ("Wk", 16.0), ("Wd", 0.5), ("Wd", 1.0), ("Wd", 4.0)]


@pytest.mark.parametrize("weighting, freq", SINES)
def test_weighted_rms_of_a_sine(weighting, freq):
    amplitude = 1.3  # [m/s^2]
    a_w = comfort.weighted_rms(_sine(amplitude, freq), FS, weighting, discard_s=SETTLE_S)
    assert isinstance(a_w, float)
    assert a_w == pytest.approx(_gain(freq, weighting) * amplitude / math.sqrt(2.0), rel=0.01)


@pytest.mark.parametrize("weighting, freq", SINES)
def test_vdv_of_a_sine_against_closed_form(weighting, freq):
    amplitude = 0.8  # [m/s^2]
    value = comfort.vdv(_sine(amplitude, freq), FS, weighting, discard_s=SETTLE_S)
    closed_form = _gain(freq, weighting) * amplitude * (3.0 * EVAL_S / 8.0) ** 0.25
    assert value == pytest.approx(closed_form, rel=0.02)


@pytest.mark.parametrize("weighting, freq", [("Wk", 4.0), ("Wk", 6.3), ("Wd", 1.0), ("Wd", 2.5)])
def test_mtvv_of_a_stationary_sine_is_a_w(weighting, freq):
    a = _sine(1.0, freq)
    a_w = comfort.weighted_rms(a, FS, weighting, discard_s=SETTLE_S)
    value = comfort.mtvv(a, FS, weighting, discard_s=SETTLE_S)
    # a 1 s window holds a whole number of periods at 1, 2.5 (2 s) and 4 Hz; else the windowed mean of sin^2
    # departs from 1/2 by at most 1 / (2 omega tau), the r.m.s. by at most 1 / (4 pi f tau)
    bound = 1.0 / (4.0 * math.pi * freq * 1.0)
    assert a_w * (1.0 - 1e-3) <= value <= a_w * (1.0 + bound + 1e-3)
    if freq == 4.0:
        assert value == pytest.approx(a_w, rel=1e-3)


def test_mtvv_of_a_burst_is_its_rms():
    # 3 s of silence, 3 s of 8 Hz at 1 m/s^2, 3 s of silence: a 1 s window fits inside the burst
    burst = _sine(1.0, 8.0, duration=3.0)
    a = np.concatenate([np.zeros(3000), burst, np.zeros(3000)])
    value = comfort.mtvv(a, FS, "Wk")
    assert value == pytest.approx(_gain(8.0, "Wk") / math.sqrt(2.0), rel=0.03)
    # the whole 9 s record holds the burst's energy: a_w^2 9 s = MTVV^2 3 s
    assert comfort.weighted_rms(a, FS, "Wk") == pytest.approx(value * math.sqrt(3.0 / 9.0), rel=0.03)


@pytest.mark.parametrize("weighting", comfort.WEIGHTINGS)
def test_crest_factor_of_a_sine_is_sqrt2(weighting):
    value = comfort.crest_factor(_sine(2.0, 4.0), FS, weighting, discard_s=SETTLE_S)
    assert value == pytest.approx(math.sqrt(2.0), rel=0.01)


def test_crest_factor_of_silence_is_nan():
    assert math.isnan(comfort.crest_factor(np.zeros(500), FS, "Wk"))


def test_gravity_offset_is_removed():
    # the band-limiting high-pass has a double zero at DC: a constant 9.81 m/s^2 weighs to nothing
    a = np.full(round((SETTLE_S + EVAL_S) * FS), 9.81)
    for weighting in comfort.WEIGHTINGS:
        assert comfort.weighted_rms(a, FS, weighting, discard_s=15.0) < 1e-6


def test_rows_of_a_2d_record_are_independent_signals():
    a = np.stack([_sine(1.0, 2.0), _sine(0.5, 8.0), 0.1 * _sine(1.0, 1.0) + 0.3 * _sine(1.0, 16.0)])
    for measure in (comfort.weighted_rms, comfort.vdv, comfort.mtvv, comfort.crest_factor):
        together = measure(a, FS, "Wk", discard_s=SETTLE_S)
        assert together.shape == (3,)
        separately = [measure(row, FS, "Wk", discard_s=SETTLE_S) for row in a]
        np.testing.assert_allclose(together, separately, rtol=1e-12)
    np.testing.assert_allclose(comfort.weighted_signal(a, FS, "Wd")[1], comfort.weighted_signal(a[1], FS, "Wd"))


# ---------------------------------------------------------------------------------------------------------------
# Annex C comfort reactions


@pytest.mark.parametrize("a_w, label", [
    (0.0, "not uncomfortable"), (0.3, "not uncomfortable"), (0.315, "a little uncomfortable"),
    (0.45, "a little uncomfortable"), (0.5, "fairly uncomfortable"), (0.7, "fairly uncomfortable"),
    (0.8, "uncomfortable"), (1.2, "uncomfortable"), (1.25, "very uncomfortable"), (1.9, "very uncomfortable"),
    (2.0, "extremely uncomfortable"), (10.0, "extremely uncomfortable"),
])
def test_comfort_band_labels(a_w, label):
    assert comfort.comfort_band(a_w) == label


@given(st.floats(min_value=0.0, max_value=10.0), st.floats(min_value=0.0, max_value=10.0))
def test_comfort_band_lies_in_its_printed_range_and_grows_with_a_w(x, y):
    ranges = {label: (low, high) for label, low, high in comfort._ANNEX_C}
    for value in (x, y):
        low, high = ranges[comfort.comfort_band(value)]
        assert (low is None or value >= low) and (high is None or value <= high)
    severity = comfort.COMFORT_LABELS.index
    if x <= y:
        assert severity(comfort.comfort_band(x)) <= severity(comfort.comfort_band(y))


def test_comfort_band_of_an_array():
    labels = comfort.comfort_band(np.array([[0.1, 0.6], [1.0, 3.0]]))
    assert labels.shape == (2, 2)
    assert list(labels.ravel()) == ["not uncomfortable", "fairly uncomfortable", "uncomfortable",
                                    "extremely uncomfortable"]


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf, [0.2, -1.0]])
def test_comfort_band_rejects_bad_values(bad):
    with pytest.raises(ValueError, match="a_w"):
        comfort.comfort_band(bad)


# ---------------------------------------------------------------------------------------------------------------
# argument checks

MEASURES = [comfort.weighted_signal, comfort.weighted_rms, comfort.vdv, comfort.mtvv, comfort.crest_factor]


@pytest.mark.parametrize("bad", ["wk", "Wb", "", None, 3])
def test_unknown_weighting_is_named_in_the_error(bad):
    pattern = rf"weighting must be one of 'Wk', 'Wd'; got {re.escape(repr(bad))}"
    with pytest.raises(ValueError, match=pattern):
        comfort.weighting_response(1.0, bad)
    with pytest.raises(ValueError, match=pattern):
        comfort.weighting_filter(FS, bad)
    for measure in MEASURES:
        with pytest.raises(ValueError, match=pattern):
            measure(np.zeros(2000), FS, bad)


@pytest.mark.parametrize("bad", [0.0, -100.0, math.nan, math.inf])
def test_bad_fs_raises(bad):
    with pytest.raises(ValueError, match="fs must be finite and > 0"):
        comfort.weighting_filter(bad, "Wk")
    for measure in MEASURES:
        with pytest.raises(ValueError, match="fs must be finite and > 0"):
            measure(np.zeros(2000), bad, "Wk")
    with pytest.raises(TypeError, match="fs must be a real number"):
        comfort.weighting_filter(None, "Wk")


def test_bad_method_raises():
    with pytest.raises(ValueError, match="method must be one of 'matched', 'bilinear'; got 'exact'"):
        comfort.weighting_filter(FS, "Wd", method="exact")


@pytest.mark.parametrize("bad", [[1.0, math.nan, 0.0], np.array([[0.0, math.inf]])])
def test_non_finite_record_raises(bad):
    for measure in MEASURES:
        with pytest.raises(ValueError, match="a must be finite"):
            measure(bad, FS, "Wk")


@pytest.mark.parametrize("bad", [np.zeros((2, 2, 2)), np.zeros(0), 1.0])
def test_badly_shaped_record_raises(bad):
    with pytest.raises(ValueError, match="a must be 1-D"):
        comfort.weighted_rms(bad, FS, "Wk")


def test_windows_and_discard_must_fit_the_record():
    a = np.zeros(1500)  # 1.5 s
    with pytest.raises(ValueError, match="window_s must not exceed"):
        comfort.mtvv(a, FS, "Wk", window_s=2.0)
    with pytest.raises(ValueError, match="window_s must not exceed"):
        comfort.mtvv(a, FS, "Wk", discard_s=1.0)
    with pytest.raises(ValueError, match="window_s must be finite and > 0"):
        comfort.mtvv(a, FS, "Wk", window_s=0.0)
    with pytest.raises(ValueError, match="discard_s must be >= 0"):
        comfort.weighted_rms(a, FS, "Wk", discard_s=1.5)
    with pytest.raises(ValueError, match="discard_s must be >= 0"):
        comfort.vdv(a, FS, "Wk", discard_s=-1.0)


# ---------------------------------------------------------------------------------------------------------------
# one-pass measures


def test_weighted_measures_equal_the_single_measures():
    rng = np.random.default_rng(3)
    a = np.stack([_sine(1.0, 3.0) + 0.2 * rng.standard_normal(round((SETTLE_S + EVAL_S) * FS)),
                  _sine(0.4, 1.0)])
    for weighting in comfort.WEIGHTINGS:
        for record in (a, a[0]):
            got = comfort.weighted_measures(record, FS, weighting, 2.0, discard_s=SETTLE_S)
            np.testing.assert_array_equal(got["a_w"], comfort.weighted_rms(record, FS, weighting,
                                                                           discard_s=SETTLE_S))
            np.testing.assert_array_equal(got["vdv"], comfort.vdv(record, FS, weighting, discard_s=SETTLE_S))
            np.testing.assert_array_equal(got["mtvv"], comfort.mtvv(record, FS, weighting, 2.0,
                                                                    discard_s=SETTLE_S))
            np.testing.assert_array_equal(got["crest_factor"], comfort.crest_factor(record, FS, weighting,
                                                                                    discard_s=SETTLE_S))


def test_filter_design_is_cached_but_returned_as_a_copy():
    sos = comfort.weighting_filter(FS, "Wk")
    sos[0, 0] = 123.0  # the caller's copy; the cached design is untouched
    np.testing.assert_array_equal(comfort.weighting_filter(FS, "Wk")[0, 0] != 123.0, True)
    with pytest.raises(ValueError, match="window_s must not exceed"):
        comfort.weighted_measures(np.zeros(1500), FS, "Wk", 2.0)
