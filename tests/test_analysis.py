"""Identities for segway_ocp.analysis: spectra, KDE, Lyapunov exponents, Lorenz models, bifurcation peaks, and the
vehicle's Lyapunov function, stability indicator, closed-loop exponents and speed sweep."""
import dataclasses

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

import segway_ocp
from segway_ocp import Road
from segway_ocp.analysis.bifurcation import bifurcation_peaks, distinct_values, local_maxima, speed_sweep_peaks
from segway_ocp.analysis.kde import gaussian_kernel, kde, kde_waterfall, silverman_bandwidth, triangular_kernel
from segway_ocp.analysis.lorenz84 import (LORENZ84_CLASSICAL, lorenz63, lorenz84, rk4_step, simulate_autonomous,
                                          table1_parameters)
from segway_ocp.analysis.lyapunov import lyapunov_exponents
from segway_ocp.analysis.spectra import amplitude_spectrum, road_temporal_frequency
from segway_ocp.analysis.closed_loop import (closed_loop_field, closed_loop_jacobian, closed_loop_lyapunov,
                                             default_controller_factory)
from segway_ocp.analysis.stability_indicator import (energy_rate_function, growth_rate, perturbation_energy,
                                                     sign_changes, stability_indicator, upright_mass_matrix)
from segway_ocp.controllers import linear_feedback, pd_balance
from segway_ocp.lqr import design_lqr
from segway_ocp.model import contact_force

from .problems import paper, random_states, spec_accelerations, transporter

SEED_VEHICLE = dict(m=1.2, mw=0.2, Iw=0.02e-3, r=0.032, L=1.0, c=0.01, g=9.81, k=0.29)


def linear_field(A):
    x = ca.SX.sym("x", A.shape[0])
    return ca.Function("linear", [x], [ca.DM(A) @ x], ["x"], ["xdot"])


def rossler():
    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p", 3)   # a, b, c
    xdot = ca.vertcat(-x[1] - x[2], x[0] + p[0] * x[1], p[1] + x[2] * (x[0] - p[2]))
    return ca.Function("rossler", [x, p], [xdot], ["x", "p"], ["xdot"])


# ---------------------------------------------------------------- spectra

@pytest.mark.parametrize("window", [None, "hann"])
def test_sinusoid_reads_its_amplitude_and_frequency(window):
    fs, n = 200.0, 2000                       # bin spacing 0.1 Hz
    t = np.arange(n) / fs
    x = np.vstack([2.5 * np.cos(2 * np.pi * 12.3 * t + 0.7) + 4.0,
                   0.8 * np.sin(2 * np.pi * 40.0 * t)])
    s = amplitude_spectrum(x, fs, window=window)
    assert s.amplitude.shape == (2, n // 2 + 1)
    assert s.freq[1] == pytest.approx(fs / n)
    for row, amp, freq in ((0, 2.5, 12.3), (1, 0.8, 40.0)):
        k = int(np.argmax(s.amplitude[row]))
        assert s.freq[k] == pytest.approx(freq, abs=1e-9)
        assert s.amplitude[row, k] == pytest.approx(amp, rel=1e-9)
    assert s.amplitude[0, 0] == pytest.approx(0.0, abs=1e-9)          # mean removed by detrend
    raw = amplitude_spectrum(x[0], fs, window=window, detrend=False)
    assert raw.amplitude[0] == pytest.approx(4.0, rel=1e-9)           # a constant reads its value at 0 Hz


@pytest.mark.parametrize("n", [1000, 1001])
def test_parseval(n):
    x = np.random.default_rng(1).standard_normal(n) + 0.3
    a = amplitude_spectrum(x, 50.0, detrend=False).amplitude
    nyquist = a[-1] ** 2 if n % 2 == 0 else 0.0
    inner = a[1:-1] if n % 2 == 0 else a[1:]
    assert np.mean(x**2) == pytest.approx(a[0] ** 2 + 0.5 * np.sum(inner**2) + nyquist, rel=1e-12)


def test_road_temporal_frequency_and_bad_arguments():
    assert np.allclose(road_temporal_frequency([0.1, 2.0], 25 / 3.6), [0.1 * 25 / 3.6, 2.0 * 25 / 3.6])
    with pytest.raises(ValueError, match="window must be None or 'hann', got 'hamming'"):
        amplitude_spectrum(np.ones(8), 10.0, window="hamming")
    with pytest.raises(ValueError, match="fs must be"):
        amplitude_spectrum(np.ones(8), -1.0)


# ---------------------------------------------------------------- KDE

def test_triangular_kernel_exact_values():
    assert np.allclose(triangular_kernel([-2, -1, -0.25, 0, 0.5, 1, 3]), [0, 0, 0.75, 1, 0.5, 0, 0])
    r = kde([0.0, 1.0], [-1.5, -1, -0.5, 0, 0.5, 1, 1.5, 2], bandwidth=1.0)
    # (K(g) + K(g - 1)) / 2
    assert np.allclose(r.density, [0, 0, 0.25, 0.5, 0.5, 0.5, 0.25, 0])


@pytest.mark.parametrize("kernel", ["triangular", "gaussian"])
def test_kde_integrates_to_one_and_equals_its_definition(kernel):
    rng = np.random.default_rng(2)
    x = np.concatenate([rng.normal(-2, 0.5, 3000), rng.normal(3, 1.0, 2000)])
    grid = np.linspace(-8, 10, 4001)
    r = kde(x, grid, kernel=kernel)
    assert np.trapezoid(r.density, grid) == pytest.approx(1.0, abs=1e-6)
    assert r.bandwidth == pytest.approx((4 * np.std(x, ddof=1) ** 5 / (3 * x.size)) ** 0.2)
    K = triangular_kernel if kernel == "triangular" else gaussian_kernel
    brute = K((grid[::40, None] - x[None, :]) / r.bandwidth).sum(axis=1) / (x.size * r.bandwidth)
    assert np.allclose(r.density[::40], brute, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("kernel", ["triangular", "gaussian"])
def test_kde_agrees_with_fine_histogram_for_large_n(kernel):
    x = np.random.default_rng(3).standard_normal(200_000)
    counts, edges = np.histogram(x, bins=np.linspace(-4, 4, 161), density=True)
    centres = 0.5 * (edges[1:] + edges[:-1])
    r = kde(x, centres, kernel=kernel)
    assert silverman_bandwidth(x) == pytest.approx(1.0592 * np.std(x, ddof=1) * x.size ** -0.2, rel=1e-4)
    assert np.max(np.abs(r.density - counts)) < 0.015                 # histogram noise ~ 0.006 at the mode
    assert np.max(np.abs(r.density - np.exp(-centres**2 / 2) / np.sqrt(2 * np.pi))) < 0.01


def test_kde_waterfall_windows_are_densities_of_their_samples():
    t = np.arange(0.0, 60.0, 0.01)
    y = np.where(t < 30, 0.0, 5.0) + 0.3 * np.sin(2 * np.pi * 1.3 * t) + 0.01 * t
    grid = np.linspace(-2, 8, 1001)
    w = kde_waterfall(y, t, window_s=10.0, step_s=5.0, grid=grid)
    assert w.density.shape == (11, grid.size)
    assert np.allclose(w.t_centres, 5.0 + 5.0 * np.arange(11))
    assert np.allclose(np.trapezoid(w.density, grid, axis=1), 1.0, atol=1e-4)     # trapezoid error, h/dx ~ 6
    inside = (t >= 20.0) & (t < 30.0)                                 # window 4
    assert np.allclose(w.density[4], kde(y[inside], grid).density)
    means = np.trapezoid(w.density * grid, grid, axis=1)
    assert means[0] < 1.0 and means[-1] > 4.0                         # the jump at 30 s moves the ridge


def test_kde_bad_arguments():
    with pytest.raises(ValueError, match="kernel must be one of .* got 'box'"):
        kde([1.0, 2.0], [0.0], kernel="box")
    with pytest.raises(ValueError, match="bandwidth must be a finite number > 0, got -1"):
        kde([1.0, 2.0], [0.0], bandwidth=-1)
    with pytest.raises(ValueError, match="standard deviation 0"):
        kde([1.0, 1.0, 1.0], [0.0])
    assert kde([1.0], [1.0], bandwidth=0.5).density[0] == pytest.approx(2.0)    # K(0)/h


# ---------------------------------------------------------------- Lyapunov exponents

def test_lorenz63_lyapunov_spectrum():
    r = lyapunov_exponents(lorenz63(), [1.0, 1.0, 1.0], dt=0.01, t_transient=20.0, t_total=5020.0,
                           renorm_every=5)
    assert r.exponents[0] == pytest.approx(0.9056, abs=0.02)
    assert r.exponents[1] == pytest.approx(0.0, abs=0.01)
    assert r.exponents[2] == pytest.approx(-14.572, abs=0.05)
    assert r.sum == pytest.approx(-(10 + 1 + 8 / 3), abs=1e-3)       # constant divergence
    assert r.history.shape == (200, 3) and np.allclose(r.history[-1], r.exponents)
    assert 2.05 < r.kaplan_yorke_dimension < 2.07                      # 2.06 in the literature


@pytest.mark.parametrize("renorm_every", [10, 25])          # unrolled and folded stages
def test_renormalisation_interval_does_not_change_the_exponents(renorm_every):
    # The product of the R factors is the same whatever the QR interval: only rounding differs.
    kw = dict(dt=0.01, t_transient=10.0, t_total=110.0)
    a = lyapunov_exponents(lorenz63(), [1.0, 1.0, 1.0], renorm_every=1, **kw)
    b = lyapunov_exponents(lorenz63(), [1.0, 1.0, 1.0], renorm_every=renorm_every, **kw)
    assert np.allclose(a.exponents, b.exponents, atol=1e-8)


def test_linear_system_exponents_are_real_parts_of_eigenvalues():
    rng = np.random.default_rng(4)
    block = np.array([[0.3, 0, 0, 0], [0, -0.5, 2.0, 0], [0, -2.0, -0.5, 0], [0, 0, 0, -1.5]])
    S = np.eye(4) + 0.3 * rng.standard_normal((4, 4))
    A = S @ block @ np.linalg.inv(S)
    r = lyapunov_exponents(linear_field(A), np.zeros(4), dt=0.01, t_transient=0.0, t_total=400.0,
                           renorm_every=10)
    expected = np.sort(np.linalg.eigvals(A).real)[::-1]
    assert np.allclose(r.exponents, expected, atol=0.01)
    assert r.sum == pytest.approx(np.trace(A), abs=1e-6)


def test_lorenz84_classical_is_chaotic():
    r = lyapunov_exponents(lorenz84(), [1.0, 0.0, 0.0], dt=0.01, t_transient=100.0, t_total=2100.0,
                           renorm_every=5)
    assert r.exponents[0] > 0.1                                        # about 0.17-0.18
    assert r.exponents[1] == pytest.approx(0.0, abs=0.01)
    assert r.exponents[2] < 0.0


def test_lyapunov_bad_arguments():
    with pytest.raises(ValueError, match="f has a parameter input 'p': pass its values as p"):
        lyapunov_exponents(lorenz84(parametric=True), [1, 0, 0], dt=0.01, t_transient=0, t_total=1)
    with pytest.raises(ValueError, match="p was given but f has no parameter input"):
        lyapunov_exponents(lorenz84(), [1, 0, 0], dt=0.01, t_transient=0, t_total=1, p=[1.0])
    with pytest.raises(ValueError, match=r"t_total must be finite and > t_transient \+ t_align = 5.0, got 2.0"):
        lyapunov_exponents(lorenz84(), [1, 0, 0], dt=0.01, t_transient=5, t_total=2)
    with pytest.raises(ValueError, match="x0 must have 3 elements"):
        lyapunov_exponents(lorenz84(), [1, 0], dt=0.01, t_transient=0, t_total=1)


# ---------------------------------------------------------------- Lorenz models and RK4

def test_lorenz_fields_match_their_equations():
    s = np.array([0.7, -1.2, 2.3])
    x, y, z = s
    a, b, F, G = 0.3, 3.5, 6.0, 1.5
    expected84 = [-y**2 - z**2 - a * x + a * F, x * y - b * x * z - y + G, b * x * y + x * z - z]
    assert np.allclose(np.asarray(lorenz84(a, b, F, G)(x=s)["xdot"]).ravel(), expected84)
    assert np.allclose(np.asarray(lorenz84(parametric=True)(s, [a, b, F, G])).ravel(), expected84)
    expected63 = [10 * (y - x), x * (28 - z) - y, x * y - 8 / 3 * z]
    assert np.allclose(np.asarray(lorenz63()(x=s)["xdot"]).ravel(), expected63)


def test_simulate_autonomous_matches_expm_with_fourth_order_error():
    A = np.array([[0.0, 1.0], [-4.0, -0.4]])
    x0 = np.array([1.0, 0.0])
    errors = []
    for dt in (0.1, 0.05):
        X = simulate_autonomous(linear_field(A), x0, dt, int(round(4.0 / dt)))
        assert X.shape == (2, int(round(4.0 / dt)) + 1) and np.allclose(X[:, 0], x0)
        errors.append(np.max(np.abs(X[:, -1] - expm(4.0 * A) @ x0)))
    assert errors[0] < 1e-3
    assert np.log2(errors[0] / errors[1]) == pytest.approx(4.0, abs=0.2)
    step = rk4_step(linear_field(A), 0.1)
    assert step.name_in() == ["x0"] and step.name_out() == ["xf"]
    # n_sub sub-steps of dt / n_sub are n_sub steps of the project's one RK4 (_casadi.rk4) of length dt / n_sub
    two = np.asarray(rk4_step(linear_field(A), 0.1, n_sub=2)(x0)).ravel()
    half = rk4_step(linear_field(A), 0.05)
    assert np.allclose(two, np.asarray(half(half(x0))).ravel(), rtol=0, atol=1e-15)
    # one RK4 step of a linear field is the degree-4 Taylor polynomial of expm(A dt)
    Z = 0.1 * A
    taylor = (np.eye(2) + Z + Z @ Z / 2 + Z @ Z @ Z / 6 + Z @ Z @ Z @ Z / 24) @ x0
    assert np.allclose(np.asarray(step(x0)).ravel(), taylor, rtol=0, atol=1e-14)


def test_table1_readings_reproduce_spec_numbers():
    kw = dict(SEED_VEHICLE, tau_w=0.0, tau=0.0, Fy=0.0, yr=0.0, ydot_r=0.0)
    d = table1_parameters(**kw)
    lit = table1_parameters(**kw, reading="literal")
    assert d.a == pytest.approx(222.3, abs=0.05) and d.b == pytest.approx(185.3, abs=0.05)
    assert lit.a == pytest.approx(22.66, abs=0.01) and lit.b == pytest.approx(18.89, abs=0.01)
    # The two readings differ by the factor g/L in a and b alike.
    assert d.a / lit.a == pytest.approx(9.81) and d.b / lit.b == pytest.approx(9.81)
    assert d.G == pytest.approx(-1.2 * 9.81 / (0.01 * np.sqrt(9.81)))
    torque = table1_parameters(**dict(kw, tau_w=1.2 * 9.81))
    assert torque.F == pytest.approx(1.0)
    with pytest.raises(ValueError, match="reading must be one of"):
        table1_parameters(**kw, reading="other")


# ---------------------------------------------------------------- bifurcation peaks

def test_local_maxima_parabolic_refinement():
    t = np.arange(0.0, 20.0, 0.1)
    peaks = local_maxima(3.0 * np.cos(t - 0.05))
    assert len(peaks) == 1 and peaks[0].size == 3                      # t = 2π, 4π, 6π
    assert np.allclose(peaks[0], 3.0, atol=1e-4)
    assert np.allclose(distinct_values([1.0, 1.0005, 2.0, 2.0002, 5.0], tol=1e-3), [1.00025, 2.0001, 5.0])


def test_rossler_period_doubling():
    r = bifurcation_peaks(rossler(), [1.0, 1.0, 0.0], [2.5, 3.5, 4.0], param_index=2,
                          base_params=[0.2, 0.2, 0.0], dt=0.02, t_transient=1000.0, t_total=1300.0)
    periods = [distinct_values(p, tol=1e-3).size for p in r.peaks]
    assert periods == [1, 2, 4]
    assert not r.diverged.any()
    assert r.param.shape == r.peak.shape == (sum(p.size for p in r.peaks),)
    assert np.all(r.param[: r.peaks[0].size] == 2.5)


def test_batched_sweep_equals_single_trajectories():
    f = lorenz84(parametric=True)
    values = np.array([0.8, 1.7, 2.6])
    r = bifurcation_peaks(f, [1.0, 0.0, 0.0], values, param_index=1, base_params=LORENZ84_CLASSICAL, dt=0.02,
                          t_transient=10.0, t_total=60.0, output=2)
    for v, peaks in zip(values, r.peaks):
        p = np.array(LORENZ84_CLASSICAL)
        p[1] = v
        z = simulate_autonomous(f, [1.0, 0.0, 0.0], 0.02, 3000, p=p)[2, 501:]
        assert np.allclose(peaks, local_maxima(z)[0], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("index,lo,hi", [(0, 8.0, 40.0), (1, 0.5, 3.0), (2, 1.0, 1.5), (3, -2.8, 2.8)])
def test_seed_fig10_lorenz84_sweeps_run(index, lo, hi):
    r = bifurcation_peaks(lorenz84(parametric=True), [1.0, 0.0, 0.0], np.linspace(lo, hi, 40),
                          param_index=index, base_params=LORENZ84_CLASSICAL, dt=0.02, t_transient=100.0,
                          t_total=200.0, output=2)
    assert not r.diverged.any() and np.all(np.isfinite(r.peak))
    assert len(r.peaks) == 40 and r.peak.size == sum(p.size for p in r.peaks)


def test_bifurcation_bad_arguments():
    f = lorenz84(parametric=True)
    kw = dict(base_params=LORENZ84_CLASSICAL, dt=0.02, t_transient=1.0, t_total=2.0)
    with pytest.raises(ValueError, match=r"param_index must be an integer in \[0, 3\], got 4"):
        bifurcation_peaks(f, [1, 0, 0], [1.0], param_index=4, **kw)
    with pytest.raises(ValueError, match="parallelization must be one of"):
        bifurcation_peaks(f, [1, 0, 0], [1.0], param_index=0, parallelization="gpu", **kw)
    with pytest.raises(ValueError, match=r"f must have 2 input\(s\)"):
        bifurcation_peaks(lorenz84(), [1, 0, 0], [1.0], param_index=0, **kw)


# ---------------------------------------------------------------- Lyapunov exponents: parameters, basis, JIT

def damped_oscillator_field():
    """A lightly damped oscillator (pair -0.01 +- 3i, strongly elliptic in x, v) and a real mode -2."""
    x = ca.SX.sym("x", 3)
    A = np.array([[0.0, 1.0, 0.0], [-9.0001, -0.02, 0.0], [0.5, 0.0, -2.0]])
    return ca.Function("osc", [x], [ca.DM(A) @ x], ["x"], ["xdot"]), A


def test_modal_basis_removes_the_oscillation_bias_of_a_lightly_damped_pair():
    f, A = damped_oscillator_field()
    kw = dict(dt=0.01, t_transient=0.0, t_total=20.0, renorm_every=5)
    plain = lyapunov_exponents(f, [1.0, 0.0, 0.0], **kw)
    lam, vec = np.linalg.eig(A)
    k = int(np.argmax(lam.imag))
    v = vec[:, k] / np.linalg.norm(vec[:, k])
    j = int(np.argmin(np.abs(lam.imag) + (lam.real > -1)))            # the real mode -2
    V = np.column_stack([v.real, v.imag, vec[:, j].real])
    modal = lyapunov_exponents(f, [1.0, 0.0, 0.0], basis=V, **kw)
    expected = np.sort(lam.real)[::-1]
    # identity frame: the pair's estimates wobble with the ellipse (error ~ log(axis ratio) / t)
    assert np.max(np.abs(plain.exponents[:2] - expected[:2])) > 1e-3
    # modal frame: the pair's block is a rotation with decay, so its estimates are exact up to RK4 error
    assert np.allclose(modal.exponents, expected, atol=1e-6)
    with pytest.raises(ValueError, match="basis must be a finite, invertible 3 x 3 matrix"):
        lyapunov_exponents(f, [1.0, 0.0, 0.0], basis=np.zeros((3, 3)), **kw)


def test_parametric_field_and_jit_give_the_fixed_field_exponents():
    # a short horizon: on the chaotic attractor rounding differences grow like exp(0.9 t)
    kw = dict(dt=0.01, t_transient=1.0, t_total=6.0, renorm_every=5)
    fixed = lyapunov_exponents(lorenz63(), [1.0, 1.0, 1.0], **kw)
    param = lyapunov_exponents(lorenz63(parametric=True), [1.0, 1.0, 1.0], p=[10.0, 28.0, 8.0 / 3.0], **kw)
    compiled = lyapunov_exponents(lorenz63(), [1.0, 1.0, 1.0], jit=True, **kw)
    assert np.allclose(param.exponents, fixed.exponents, rtol=0, atol=1e-10)
    assert np.allclose(compiled.exponents, fixed.exponents, rtol=0, atol=1e-8)


def test_alignment_discards_the_initial_frame():
    # the frame aligned for t_align, then averaged: the average covers t_total - t_transient - t_align
    r = lyapunov_exponents(lorenz84(), [1.0, 0.0, 0.0], dt=0.01, t_transient=10.0, t_total=60.0, renorm_every=5,
                           t_align=20.0)
    assert r.t_align == pytest.approx(20.0) and r.t_average == pytest.approx(30.0)


# ---------------------------------------------------------------- bifurcation: settled values

def test_settled_sweeps_plot_their_fixed_point():
    # Lorenz-84 at F = 1.0 (others classical) settles on a fixed point: no peaks, the final value is plotted
    r = bifurcation_peaks(lorenz84(parametric=True), [1.0, 0.0, 0.0], [1.0], param_index=2,
                          base_params=LORENZ84_CLASSICAL, dt=0.02, t_transient=400.0, t_total=450.0, output=0)
    assert r.peaks[0].size == 0
    px, py = r.plot_points()
    x_fixed = np.asarray(simulate_autonomous(lorenz84(0.25, 4.0, 1.0, 1.0), [1.0, 0.0, 0.0], 0.02, 22500))[0, -1]
    assert px.tolist() == [1.0] and py[0] == pytest.approx(x_fixed, abs=1e-9)
    # the fixed point satisfies xdot = 0
    z = np.asarray(simulate_autonomous(lorenz84(0.25, 4.0, 1.0, 1.0), [1.0, 0.0, 0.0], 0.02, 22500))[:, -1]
    assert np.max(np.abs(np.asarray(lorenz84(0.25, 4.0, 1.0, 1.0)(z)))) < 1e-8


# ---------------------------------------------------------------- the vehicle: V = T + U, indicator, exponents

def _with_road_force(problem, law):
    return dataclasses.replace(problem, contact=dataclasses.replace(problem.contact, road_force=law))


@pytest.mark.parametrize("law", ["vertical", "gradient"])
@pytest.mark.parametrize("base", [paper(), transporter()], ids=lambda p: p.name)
def test_energy_rate_obeys_the_power_balance(base, law):
    # dV/dt (automatic differentiation along f) = P_in - c delta_dot^2 + F_c yr' xdot in contact with the vertical
    # law (the road does work through delta_dot); with the gradient law the road term is gone (SPEC section 2a)
    problem = _with_road_force(base, law)
    rng = np.random.default_rng(5)
    fn = energy_rate_function(problem)
    Fc = contact_force(problem)
    v = problem.vehicle
    X = random_states(rng, 100, problem)
    for i in range(X.shape[1]):
        x, u, road = X[:, i], rng.uniform(-5, 5, 2), rng.uniform(-0.05, 0.05, 2)
        F = float(Fc(x, road))
        delta = road[0] - x[1] + v.static_deflection
        delta_dot = road[1] * x[3] - x[4]
        if not (delta > 0 and v.k * delta + v.c * delta_dot > 0):
            continue
        V, Vdot, P_in = (float(o) for o in fn(x, u, road))
        assert P_in == pytest.approx(u[1] * x[3] / v.r + (u[0] - u[1]) * x[5], rel=1e-12, abs=1e-12)
        expected = P_in - v.c * delta_dot**2 + (F * road[1] * x[3] if law == "vertical" else 0.0)
        assert Vdot == pytest.approx(expected, rel=1e-9, abs=1e-9 * max(1.0, abs(P_in)))


def test_perturbation_energy_uses_the_upright_mass_matrix():
    p = paper()
    _, M_spec = spec_accelerations(p, np.zeros(6), np.zeros(2), 0.0)
    M0 = upright_mass_matrix(p)
    assert np.allclose(M0, M_spec, rtol=1e-14, atol=1e-14)
    dx = np.random.default_rng(6).standard_normal((6, 50))
    v = p.vehicle
    expected = 0.5 * np.einsum("it,ij,jt->t", dx[3:], M0, dx[3:]) + 0.5 * v.k * dx[1] ** 2 \
        + 0.5 * v.m * v.g * v.L * dx[2] ** 2
    assert np.allclose(perturbation_energy(p, dx), expected)
    assert np.all(perturbation_energy(p, dx) > 0)


def test_growth_rate_and_sign_changes():
    t = np.linspace(0, 10, 1001)
    assert growth_rate(t, 3.0 * np.exp(2 * -0.7 * t)) == pytest.approx(-0.7, rel=1e-12)
    assert growth_rate(t, np.exp(0.4 * t), t_start=8.0) == pytest.approx(0.2, rel=1e-12)
    assert np.allclose(sign_changes([0, 1, 2, 3, 4], [-1.0, -0.5, 0.5, 1.0, -1.0]), [1.5, 3.5])
    assert sign_changes([0, 1, 2], [1.0, 2.0, 3.0]).size == 0
    assert np.allclose(sign_changes([0, 1, 2], [-1.0, 0.0, 1.0]), [1.0])


def test_open_loop_indicator_is_the_unstable_pitch_pole_at_every_speed():
    # open loop from a tiny tilt: the perturbation grows with the pitch pole, whatever the speed (A does not
    # depend on v); sigma is that growth rate
    p = paper()
    lin = np.linalg.eigvals(closed_loop_jacobian(closed_loop_field(p, Road.flat(50.0), None, saturate=False),
                                                 np.zeros(7)))
    si = stability_indicator(p, Road.flat(100.0), [0.0, 10.0], deltas=[0.0], theta0_deg=1e-4, duration=1.5,
                             t_start=0.75, controller=lambda problem, v: None)
    assert si.controller == "open loop" and not si.fell.any()
    assert np.allclose(si.sigma, np.max(lin.real), rtol=2e-3)            # 7.96 1/s
    assert [c.size for c in si.crossings] == [0]


def test_closed_loop_indicator_is_negative_and_the_criterion_dVdt_fails():
    p = paper()
    road = Road.iso8608("H", 200.0, seed=1, problem=p)
    si = stability_indicator(p, road, [0.0, 5.0, 10.0], duration=4.0, controller=lambda problem, speed: pd_balance(problem))
    assert np.all(si.sigma < 0) and not si.fell.any()
    assert all(c.size == 0 for c in si.crossings)
    # lifting the tilted body back to upright puts energy in: dV/dt > 0 somewhere in every stable run
    assert np.all(si.vdot_max > 0) and np.all(si.energy_injected > 0)


def test_closed_loop_exponents_on_a_flat_road_are_the_eigenvalue_real_parts():
    # the plant's exponents in the closed loop equal the real parts of the linearised closed loop's
    # eigenvalues (upright is an equilibrium of the moving frame); the clock's exact 0 is removed
    p = paper().with_vehicle(c=0.5)
    K = np.zeros((2, 6))
    K[0, 2], K[0, 5], K[1, 0], K[1, 3] = 60.0, 15.0, 0.5, 2.0
    ctrl = linear_feedback(K)
    r = closed_loop_lyapunov(p, Road.flat(100.0), 3.0, controller=ctrl, theta0_deg=0.5, t_align=2.0,
                             t_total=8.0, jit=False)
    J = closed_loop_jacobian(closed_loop_field(p, Road.flat(100.0), ctrl), [0, 0, 0, 3.0, 0, 0, 0])
    lam = np.linalg.eigvals(J[:6, :6])
    expected = np.sort(lam.real)[::-1]
    assert np.all(expected < 0)
    assert np.allclose(r.linear_real_parts, expected, rtol=1e-9, atol=1e-12)
    # RK4 maps each mode by R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24, z = lambda dt: that is what it measures
    z = lam * r.spectrum.dt
    rk4 = np.sort(np.log(np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)) / r.spectrum.dt)[::-1]
    assert np.allclose(r.exponents, rk4, rtol=1e-6, atol=1e-6)
    assert np.allclose(r.exponents, expected, rtol=1e-2)                   # dt = 0.8 / max |lambda|
    assert np.count_nonzero(r.spectrum.exponents == 0.0) >= 1               # the clock


def test_speed_sweep_finds_no_sustained_pitch():
    # at theta = 0 the road cannot excite pitch: after the tilt decays no pitch peaks survive at any speed
    p = paper()
    r = speed_sweep_peaks(p, Road.sine(0.05, 10.0, 100.0), [1.0, 5.0, 20.0], duration=6.0, t_transient=4.0,
                          controller=lambda problem, speed: pd_balance(problem))
    assert r.speeds.tolist() == [1.0, 5.0, 20.0] and not r.fell.any()
    assert np.all(r.max_abs["theta"] < 1e-3 * np.radians(5.0))
    sx, sy = r.points("y")
    assert sx.shape == sy.shape and sx.size == sum(q.size for q in r.peaks["y"])
    with pytest.raises(ValueError, match="outputs must be state names"):
        speed_sweep_peaks(p, Road.flat(10.0), [1.0], outputs=("z",))


def test_tangent_steps_are_kept_in_one_bounded_cache():
    # compiled tangent steps cost a gcc run each: reused for the same field and step, at most 8 kept
    # seen and reset through the public calls (segway_ocp.caches, segway_ocp.clear_caches)
    name = "segway_ocp.analysis.lyapunov._STEPS"
    segway_ocp.clear_caches()
    assert segway_ocp.caches()[name] == {"size": 8, "len": 0, "where": "memory"}
    kw = dict(t_transient=0.0, t_total=0.2, renorm_every=5)
    for dt in (0.01, 0.01, 0.02):
        lyapunov_exponents(lorenz63(), [1.0, 1.0, 1.0], dt=dt, **kw)
    assert segway_ocp.caches()[name]["len"] == 2
    for i in range(10):
        lyapunov_exponents(lorenz63(), [1.0, 1.0, 1.0], dt=0.001 * (i + 1), **kw)
    assert segway_ocp.caches()[name]["len"] == 8
    segway_ocp.clear_caches()
    assert segway_ocp.caches()[name]["len"] == 0


def test_default_controller_is_the_lqr_of_each_speed():
    # no silent fallback: the sweeps' default controller is the LQR design's gain, moving at each speed
    p = paper()
    for v in (0.0, 5.0):
        c = default_controller_factory()(p, v)
        expected = design_lqr(p, v).controller()
        assert c.name == "LQR"
        x = np.array([0.3, 0.01, 0.05, v + 0.2, 0.0, -0.1])
        assert np.allclose(c(1.5, x), expected(1.5, x), rtol=1e-12, atol=1e-12)


def test_indicator_references_start_at_the_flat_road_equilibrium():
    # SPEC section 3a: x0 = [0, 0, theta0, v, 0, 0]; on a flat road from upright the closed loop stays there
    p = paper()
    si = stability_indicator(p, Road.flat(100.0), [0.0, 4.0], deltas=[1.0], theta0_deg=0.0, dtheta_deg=2.0,
                             duration=2.0, keep_results=True)
    for ref in si.results["reference"]:
        v = ref.config["speed_m_s"]
        assert np.max(np.abs(ref.x[[1, 2, 4, 5]])) < 1e-12                    # equilibrium: nothing moves
        assert np.allclose(ref.x[3], v, rtol=0, atol=1e-12)
        assert np.allclose(ref.x[:, 0], [0.0, 0.0, 0.0, v, 0.0, 0.0], rtol=0, atol=0)
