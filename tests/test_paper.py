"""The paper job: ``--quick`` writes every figure, REPORT.md and paper.json; bad arguments fail in one line."""

import json

import numpy as np
import pytest

from segway_ocp import paper

FIGURES = ["fig03_roads.png", "fig04_time_response.png", "fig05_fft.png", "fig06_kde.png",
           "fig07_kde_waterfall.png", "fig08_stability.png", "fig09_lorenz84.png", "fig09b_lorenz63.png",
           "fig10_lorenz84_bifurcation.png", "fig10b_segway_speed.png"]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    rc = paper.main(["--quick", "--out", str(out), "--json"])
    return rc, out


def test_quick_run_writes_every_figure_and_the_report(quick_run, capsys):
    rc, out = quick_run
    assert rc == 0
    for name in FIGURES:
        png = out / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert png.stat().st_size > 20_000, name
    assert not list(out.glob(".*tmp*"))                                     # atomic writes left no temporaries
    report = (out / "REPORT.md").read_text(encoding="utf-8")
    summary = json.loads((out / "paper.json").read_text(encoding="utf-8"))
    counts = summary["counts"]
    rows = summary["claims"]
    assert counts["reproduced"] + counts["differs"] == len(rows) >= 30
    assert f"**Verdicts: {counts['reproduced']} reproduced, {counts['differs']} differ**" in report
    # every claim is a row of the table, with its verdict
    table = [line for line in report.splitlines()
             if line.startswith("| ") and ("| **reproduced** |" in line or "| **differs** |" in line)]
    assert len(table) == len(rows)
    for line, row in zip(table, rows):
        assert f"**{row['verdict']}**" in line
    assert set(summary["files"]) >= set(FIGURES) | {"REPORT.md", "paper.json"}


def test_quick_report_covers_the_seeds_claims(quick_run):
    _, out = quick_run
    report = (out / "REPORT.md").read_text(encoding="utf-8")
    for needle in ("class A elevation", "class D elevation", "class H elevation", "about 1 s", "2-25 Hz",
                   "11e-3 m", "2-5 Hz", "about 900", "about 820", "18.5 m/s", "19.165 m/s", "-20 to 30",
                   "8 to 50", "Fig. 10a", "Fig. 10b", "Fig. 10c", "Fig. 10d"):
        assert needle in report, needle


def test_quick_numbers_are_the_models_identities(quick_run):
    _, out = quick_run
    nums = json.loads((out / "paper.json").read_text(encoding="utf-8"))["numbers"]
    v = {"m": 1.2, "mw": 0.2, "Iw": 0.02e-3, "k": 0.29, "c": 0.01}
    # the vertical mode of the seed's numbers and sqrt(k / Iw) / (2 pi) = 19.165 (SPEC section 7)
    assert nums["y_mode_hz"] == pytest.approx(np.sqrt(v["k"] / (v["m"] + v["mw"])) / (2 * np.pi), rel=1e-12)
    assert nums["linear"]["sqrt_k_Iw_2pi_hz"] == pytest.approx(19.165, abs=5e-4)
    # the closed loop is stable at every speed: no sign change of the indicator, no positive exponent
    assert all(len(c) == 0 for c in nums["indicator"]["crossings"])
    assert max(r["exponents"][0] for r in nums["lyapunov"]["rows"]) < 0
    assert nums["lorenz84_exponents"][0] > 0.1


def test_help_exits_zero(capsys):
    with pytest.raises(SystemExit) as e:
        paper.main(["--help"])
    assert e.value.code == 0
    assert "--quick" in capsys.readouterr().out


@pytest.mark.parametrize("argv,needle", [
    (["--problem", "nope"], "problem 'nope' not found"),
    (["--seed", "-1"], "--seed -1 is not allowed"),
    (["--seed", "x"], "argument --seed: invalid int value: 'x'"),
    (["--frobnicate"], "unrecognized arguments: --frobnicate"),
])
def test_bad_arguments_exit_2_with_one_line(capsys, tmp_path, argv, needle):
    assert paper.main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())
