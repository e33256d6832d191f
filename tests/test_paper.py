"""The paper job: every claim's verdict follows from its numbers; the physics behind the verdicts; the runs.

- Verdict logic: each check of ``paper.claims.CHECKS`` is fed facts that agree with the seed and facts that
  differ (merged into the facts of a real quick run) and must flip its verdict.
- Physics: the numbers the verdicts rest on against closed forms of the model (tyre mode from the
  linearisation, its decay in the indicator and the Lyapunov exponents, the pitch pole in the seed's Eq. 24).
- The quick run (default suite) and the full run (slow) write every figure, REPORT.md and paper.json; the report
  and ``python -m segway_ocp.lqr`` give the same y RMS on the same case.
"""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from segway_ocp import load_problem
from segway_ocp.problem import problem_dir
from segway_ocp.cli import paper as job
from segway_ocp.paper import CHECKS, DOI, SEED

FIGURES = ["fig03_roads.png", "fig04_time_response.png", "fig05_fft.png", "fig06_kde.png",
           "fig07_kde_waterfall.png", "fig08_stability.png", "fig09_lorenz84.png", "fig09b_lorenz63.png",
           "fig10_lorenz84_bifurcation.png", "fig10b_segway_speed.png"]

# claim -> (facts that agree with the seed, facts that differ); merged into a real run's facts of that claim
FLIPS = {
    "class A elevation": ({"max_abs_m": 5e-3}, {"max_abs_m": 0.05}),
    "class D elevation": ({"max_abs_m": 0.04}, {"max_abs_m": 0.004}),
    "class H elevation": ({"max_abs_m": 0.2}, {"max_abs_m": 0.5}),
    "road classes are ISO 8608 A, D and H": ({"iso": {"A": "A", "D": "D", "H": "H"}},
                                             {"iso": {"A": "A", "D": "C", "H": "E"}}),
    "initial transient of y": ({"dy_early_m": [2.9e-3, 3.0e-3, 3.1e-3, 3.2e-3]}, {"dy_early_m": [3e-4] * 4}),
    "the transient decays within about the first second": ({"time_constant_s": 0.5}, {"time_constant_s": 280.0}),
    "steady y oscillation": ({"y_rms_steady_m": [1e-4, 5e-4, 8e-4, 1e-3]},
                             {"y_rms_steady_m": [0.2, 0.07, 0.03, 0.02]}),
    "higher speeds give somewhat larger y amplitudes": ({"spearman": 1.0}, {"spearman": -0.8}),
    "the early pitch transient is nearly identical across speeds": ({"max_rel_diff": 1e-4}, {"max_rel_diff": 0.5}),
    "the pitch transient decays in about a second": ({"settling_s": [0.7] * 4}, {"settling_s": [0.7, 0.7, 3.0, 0.7]}),
    "higher speeds sustain larger angular amplitudes": ({"theta_max_steady_rad": [0.01, 0.02, 0.03, 0.04]},
                                                        {"theta_max_steady_rad": [2e-6] * 4}),
    "resonant peaks of y between about 2 and 25 Hz": ({"dominant_hz": [3.0, 5.0, 8.0, 12.0]},
                                                      {"dominant_hz": [3.0, 5.0, 8.0, 0.07]}),
    "largest y peaks at 30-40 km/h approach 11e-3 m": ({"hann_m": [9e-3, 11e-3]}, {"hann_m": [6e-6, 5e-6]}),
    "more energy in 12-25 Hz at higher speeds": ({"rss_m": [1e-8, 2e-8, 3e-8, 4e-8]},
                                                 {"rss_m": [4e-8, 3e-8, 2e-8, 1e-8]}),
    "dominant pitch frequencies 2-5 Hz": ({"dominant_hz": [3.0] * 4}, {"dominant_hz": [0.05] * 4}),
    "pitch peaks 0.016 rad at low speed, almost 0.04 rad at 30-40 km/h": (
        {"lowest_bin_rad": [0.016, 0.025, 0.035, 0.04]}, {"lowest_bin_rad": [0.016, 0.016, 0.016, 0.016]}),
    "the density of y spreads out as speed rises (10 -> 40 km/h)": ({"spearman": 0.9}, {"spearman": -1.0}),
    "maximum density about 900 at 10 km/h": ({"waterfall_per_m": 900.0}, {"waterfall_per_m": 77.0}),
    "maxima under 900 at 20 km/h and about 820 at 30 km/h": ({"at_20_per_m": 850.0, "at_30_per_m": 820.0},
                                                             {"at_20_per_m": 950.0, "at_30_per_m": 820.0}),
    "the indicator falls from 0 to about 18.5 m/s and rises after": (
        {"sigma": [-0.01, -0.02, -0.05, -0.02], "v_min": 18.0}, {"sigma": [-0.0036] * 4, "v_min": 0.0}),
    "saddle-node bifurcation at about 18.5 m/s (curves converge, stable -> unstable)": ({"saddle_node": 18.4},
                                                                                        {"saddle_node": None}),
    "V = T + U stays below a threshold (dV/dt <= 0) below 19.165 m/s": ({"vdot_max_W": [-0.1, -1.0]},
                                                                        {"vdot_max_W": [-0.1, 2800.0]}),
    "critical velocity 19.165 m/s": ({"critical": 19.1}, {"critical": None}),
    "19.165 m/s aligns precisely with the 18.5 m/s saddle-node": ({"saddle_node": 19.1, "critical": 19.15},
                                                                  {"saddle_node": 18.5, "critical": 19.165}),
    "y of the Lorenz-like system ranges from about -20 to 30": ({"l84_y": [-24.0, 24.0]}, {"l84_y": [-1.9, 1.7]}),
    "theta ranges from about 8 to 50": ({"l84_z": [5.5, 45.0]}, {"l84_z": [-1.4, 2.1]}),
    "two-lobed attractor: deterministic chaos of the Segway": ({"largest": 0.9}, {"largest": -0.0036}),
    "a, b, F, G from the vehicle's parameters lie in the swept ranges": (
        {"literal": {"a": 20.0, "b": 1.0}}, {"literal": {"a": 22.7, "b": 18.9}, "dimensionless": {"a": 222, "b": 185}}),
    "a in 8-40: regions of stability and instability, sudden transitions, several bifurcations": (
        {"period_changes": 5, "jumps": 3}, {"period_changes": 5, "jumps": 0}),
    "b in 0.5-3: max peak decreases gradually; dense banding (chaos, coexisting attractors)": (
        {"spearman_max": -0.9, "chaotic_fraction": 0.3}, {"spearman_max": 0.5, "chaotic_fraction": 0.3}),
    "F in 1-1.5: mostly monotonic rise of Zpeak; scatter shrinks at higher F": ({"spearman_mean": 0.9},
                                                                                {"spearman_mean": -0.2}),
    "G in -2.8-2.8: the amplitude declines steadily (a smooth trend) through a near-zero plateau at G = 0 to "
    "negative values": ({"spearman_mean": -0.9, "mean_at_zero": 0.0, "mean_abs_max": 1.5, "chaotic_fraction": 0.0},
                        {"spearman_mean": -0.9, "mean_at_zero": 1.3, "mean_abs_max": 1.5, "chaotic_fraction": 0.0}),
    "rougher terrain increases the response": ({"y_rms_m": {"A": 1e-3, "D": 4e-3, "H": 1.6e-2}},
                                               {"y_rms_m": {"A": 2e-2, "D": 4e-3, "H": 1.6e-2}}),
    "critical velocities and parameter regions of transition to chaotic motion": (
        {"largest": 0.2}, {"largest": -0.0036, "theta_max_rad": 3e-9}),
}


def _run_folder(out):
    """The one folder a paper run wrote into ``out`` (named by what was run)."""
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    assert folder.name.startswith("paper_seed0_mode-") and "_id-" in folder.name
    return folder


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    rc = job.main(["--quick", "--out", str(out), "--json"])
    out = _run_folder(out)
    summary = json.loads((out / "paper.json").read_text(encoding="utf-8"))
    return rc, out, summary


def _facts(summary, claim):
    return next(r["facts"] for r in summary["claims"] if r["claim"] == claim)


def _merge(base, patch):
    out = dict(base)
    for k, v in patch.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


# ---------------------------------------------------------------- verdict logic

def test_every_check_has_a_flip_case():
    assert sorted(c.claim for c in CHECKS) == sorted(FLIPS)


@pytest.mark.parametrize("check", CHECKS, ids=lambda c: f"{c.where}: {c.claim[:40]}")
def test_verdict_follows_from_the_numbers(quick_run, check):
    _, _, summary = quick_run
    agree, differ = FLIPS[check.claim]
    base = _facts(summary, check.claim)
    for patch, expected in ((agree, "reproduced"), (differ, "differs")):
        facts = _merge(base, patch)
        assert check.verdict(facts) == expected, (check.claim, patch)
        assert check.ours(facts) and check.why(facts)        # the row's text is written from the same facts


def test_the_rows_are_the_checks_on_the_runs_numbers(quick_run):
    _, out, summary = quick_run
    rows = summary["claims"]
    assert [r["claim"] for r in rows] == [c.claim for c in CHECKS]
    for row, check in zip(rows, CHECKS):
        assert row["verdict"] == check.verdict(row["facts"])
    counts = summary["counts"]
    assert counts == {"reproduced": sum(r["verdict"] == "reproduced" for r in rows),
                      "differs": sum(r["verdict"] == "differs" for r in rows)}
    report = (out / "REPORT.md").read_text(encoding="utf-8")
    assert f"**Verdicts: {counts['reproduced']} reproduced, {counts['differs']} differ**" in report
    table = [line for line in report.splitlines()
             if line.startswith("| ") and ("| **reproduced** |" in line or "| **differs** |" in line)]
    assert [f"**{r['verdict']}**" in line for line, r in zip(table, rows)] == [True] * len(rows)


# ---------------------------------------------------------------- the physics behind the verdicts

def test_tyre_mode_from_the_linearisation_is_the_closed_form(quick_run):
    # the y rows of Figs. 4-5 rest on the tyre mode: sqrt(k/(m + mw))/(2 pi) = 0.0724 Hz, zeta = c/(2 sqrt(k M)),
    # amplitude decay time 2 M / c = 280 s, read from the linearisation's modes and eigenvalues
    _, _, summary = quick_run
    n = summary["numbers"]
    v = load_problem("paper").vehicle
    M = v.m + v.mw
    assert n["y_mode_hz"] == pytest.approx(math.sqrt(v.k / M) / (2 * math.pi), rel=1e-9)
    assert n["y_mode_hz"] == pytest.approx(0.0724, abs=5e-5)
    assert n["y_mode_zeta"] == pytest.approx(v.c / (2 * math.sqrt(v.k * M)), rel=1e-6)
    assert n["y_mode_time_constant_s"] == pytest.approx(2 * M / v.c, rel=1e-6)
    verdict = _facts(summary, "the transient decays within about the first second")
    assert verdict["time_constant_s"] == n["y_mode_time_constant_s"]


def test_pitch_pole_and_eq24_speeds_are_the_closed_forms(quick_run):
    # det(K - w^2 M) = 0 on (x, theta) at upright gives w^2 = -Mt g / (L (Mt - m)), Mt = m + mw + Iw / r^2;
    # the seed's Eq. 24 turns |w| into v = |w| / (2 pi n0): 12.68 m/s (pitch) and 0.724 m/s (tyre), not 19.165
    _, _, summary = quick_run
    lin = summary["numbers"]["linear"]
    p = load_problem("paper")
    v, n0 = p.vehicle, p.road.n0
    Mt = v.m + v.mw + v.Iw / v.r**2
    w_theta = math.sqrt(Mt * v.g / (v.L * (Mt - v.m)))
    assert lin["theta_unstable_rate"] == pytest.approx(w_theta, rel=1e-9)
    assert lin["v_cri_theta_m_s"] == pytest.approx(w_theta / (2 * math.pi * n0), rel=1e-9)
    assert lin["v_cri_y_m_s"] == pytest.approx(math.sqrt(v.k / (v.m + v.mw)) / (2 * math.pi * n0), rel=1e-9)
    assert lin["sqrt_k_Iw_2pi_hz"] == pytest.approx(SEED["critical_m_s"], abs=5e-4)   # SPEC section 7
    assert lin["A_diff_0_40"] == 0.0 and lin["B_diff_0_40"] == 0.0                     # speed-independent
    assert _facts(summary, "critical velocity 19.165 m/s")["critical"] is None


def _tyre_rate():
    v = load_problem("paper").vehicle
    return -v.c / (2 * (v.m + v.mw))


def _check_exponents(n):
    # no critical speed: the closed-loop Lyapunov exponents are the linearised closed loop's real parts (upright
    # is an orbit the road cannot leave at theta = 0, and y is linear in contact), the largest the tyre mode's
    # decay -c / (2 (m + mw))
    for row in n["lyapunov"]["rows"]:
        assert row["exponents"][0] == pytest.approx(_tyre_rate(), rel=1e-3)
        assert np.allclose(row["exponents"], row["linear_real_parts"], rtol=2e-2)
    assert all(len(c) == 0 for c in n["indicator"]["crossings"])
    assert n["lorenz84_exponents"][0] > 0.1                        # the textbook Lorenz-84 is chaotic


def test_exponents_are_the_linear_closed_loops(quick_run):
    _check_exponents(quick_run[2]["numbers"])


def test_seed_road_values_are_iso_classes_a_c_e(quick_run):
    _, _, summary = quick_run
    assert {k: d["iso_class"] for k, d in summary["numbers"]["roads"].items()} == {"A": "A", "D": "C", "H": "E"}
    for label, d in summary["numbers"]["roads"].items():
        assert d["Gd_n0_m3"] == SEED["road_gd0_m3"][label]


# ---------------------------------------------------------------- the runs

def _check_outputs(out, summary):
    for name in FIGURES:
        png = out / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert not list(out.glob(".*tmp*"))                                     # atomic writes left no temporaries
    assert set(summary["files"]) >= set(FIGURES) | {"REPORT.md", "paper.json"}
    report = (out / "REPORT.md").read_text(encoding="utf-8")
    assert f"https://doi.org/{DOI}" in report and "shared/seed" not in report
    assert f'road_force = "{summary["numbers"]["problem"]["road_force"]}"' in report
    assert summary["counts"]["reproduced"] + summary["counts"]["differs"] == len(CHECKS)


def test_quick_run_writes_every_figure_and_the_report(quick_run, capsys):
    rc, out, summary = quick_run
    assert rc == 0
    _check_outputs(out, summary)


def test_report_and_the_lqr_job_give_the_same_y_rms(quick_run, tmp_path):
    # issue 9: the same case (paper problem, class H, 30 km/h, seed 0, LQR, 20 s) in both must be one experiment
    from segway_ocp.cli import lqr
    from segway_ocp.results import load_result

    _, out, summary = quick_run
    x = summary["numbers"]["cross_check"]
    assert f"**y RMS {x['y_rms_m']:.6g} m**" in (out / "REPORT.md").read_text(encoding="utf-8")
    assert lqr.main(["--problem", "paper", "--out", str(tmp_path), "--json"]) == 0
    stems = sorted(tmp_path.glob("*.npz"))
    assert len(stems) == 1
    res = load_result(stems[0].with_suffix(""))
    assert float(np.sqrt(np.mean(res.x[1] ** 2))) == pytest.approx(x["y_rms_m"], rel=1e-9)


def _gradient_problem_file(tmp_path):
    text = (problem_dir() / "paper.toml").read_text(encoding="utf-8")
    assert 'road_force = "vertical"' in text
    path = tmp_path / "paper_gradient.toml"
    path.write_text(text.replace('road_force = "vertical"', 'road_force = "gradient"'), encoding="utf-8")
    return path


def test_either_road_force_law_runs_and_is_named(tmp_path):
    # an edited problem file switches the law; the report's numbers name it, and the cross-check case changes
    # (with "gradient" the tyre force also pushes the wheel back by -F_c yr', SPEC section 2a)
    from segway_ocp.cli.common import make_road
    from segway_ocp.paper import compute

    grad = load_problem(_gradient_problem_file(tmp_path))
    vert = load_problem("paper")
    assert compute.problem_numbers(grad)["road_force"] == "gradient"
    assert compute.problem_numbers(vert)["road_force"] == "vertical"
    c = compute.CROSS_CHECK
    args = SimpleNamespace(speed=c["speed_kmh"], duration=c["duration_s"], seed=0)
    a, b = (compute.cross_check(p, make_road(p, "H", args), 0) for p in (vert, grad))
    assert not a["fell"] and not b["fell"]
    assert abs(a["y_rms_m"] - b["y_rms_m"]) > 1e-6 * a["y_rms_m"]


@pytest.mark.slow
def test_quick_run_with_the_gradient_law(tmp_path):
    out = tmp_path / "out"
    assert job.main(["--quick", "--problem", str(_gradient_problem_file(tmp_path)), "--out", str(out), "--json"]) == 0
    (out,) = [p for p in out.iterdir() if p.is_dir()]
    summary = json.loads((out / "paper.json").read_text(encoding="utf-8"))
    assert summary["numbers"]["problem"]["road_force"] == "gradient"
    assert 'road_force = "gradient"' in (out / "REPORT.md").read_text(encoding="utf-8")


@pytest.mark.slow
def test_full_run(tmp_path):
    assert job.main(["--out", str(tmp_path), "--json"]) == 0
    out = _run_folder(tmp_path)
    summary = json.loads((out / "paper.json").read_text(encoding="utf-8"))
    _check_outputs(out, summary)
    assert summary["settings"]["name"] == "full"
    n = summary["numbers"]
    _check_exponents(n)
    # with 30 s runs the indicator reaches the slowest decay the tilt excites: the tyre mode's, at every speed
    si = n["indicator"]
    assert np.allclose(si["sigma"][si["deltas"].index(0.0)], _tyre_rate(), rtol=0.1)
