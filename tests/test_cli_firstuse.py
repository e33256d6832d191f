"""First use without a surprise (issue 24): one test per cause, each tried on several cases of its kind.

The work of a job (a simulation, a design, a sweep) is replaced by a stub raising ``Reached`` where a test only
asks whether the checks before it refuse or pass a command line; refusals must come as one line, exit status 2,
before any work.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from segway_ocp.cli import common as cli_common
from segway_ocp.cli import linear as cli_linear
from segway_ocp.cli import lqr as cli_lqr
from segway_ocp.cli import nmpc as cli_nmpc
from segway_ocp.cli import paper as cli_paper
from segway_ocp.cli import simulate as cli_simulate
from segway_ocp.cli import stability as cli_stability

ROOT = Path(__file__).resolve().parents[1]
MAIN = {"simulate": cli_simulate.main, "lqr": cli_lqr.main, "linear": cli_linear.main, "nmpc": cli_nmpc.main,
        "paper": cli_paper.main, "stability": cli_stability.main}
PARSERS = {"simulate": cli_simulate._parser, "lqr": cli_lqr._parser, "linear": cli_linear._parser,
           "nmpc": cli_nmpc._parser, "paper": cli_paper.build_parser, "stability": cli_stability._parser}
HEAVY = ("casadi", "scipy", "xarray", "dask", "control")


class Reached(Exception):
    """The job got past its checks and started the work."""


def _reached(*args, **kwargs):
    raise Reached


@pytest.fixture
def no_work(monkeypatch):
    """Every job's work replaced by ``Reached`` (the checks before it run for real)."""
    for module, name in ((cli_simulate, "simulate"), (cli_lqr, "design_lqr"), (cli_lqr, "design_dlqr"),
                         (cli_linear, "linearize"), (cli_nmpc, "_run"), (cli_paper, "run"), (cli_stability, "_run"),
                         (cli_stability, "_compare_main"), (cli_stability, "_obstacle_main"),
                         (cli_stability, "_vary_main")):
        monkeypatch.setattr(module, name, _reached)


def _refused(job, argv, capsys, *needles):
    """``job`` refuses ``argv`` before the work: exit 2, one line on stderr holding every needle."""
    try:
        code = MAIN[job](argv)
    except Reached:
        pytest.fail(f"{job} {' '.join(argv)}: the work started")
    err = capsys.readouterr().err
    assert code == 2, (code, err)
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


def _problem_file(tmp_path, base: str, name: str, edit) -> str:
    text = (ROOT / "problems" / f"{base}.toml").read_text(encoding="utf-8")
    path = tmp_path / f"{name}.toml"
    path.write_text(edit(text), encoding="utf-8")
    return str(path)


# ----------------------------------------------------------------------------------------------------------------
# flags


@pytest.mark.parametrize("job", sorted(PARSERS))
def test_every_numeric_flag_has_limits(job):
    """Cause: numbers were checked one flag at a time, some never. Every numeric flag now declares its limits
    (the parser refuses one without), and a value outside them is refused by the parser itself."""
    parser = PARSERS[job]()
    numeric = [a for a in parser._actions if getattr(a.type, "__name__", None) in ("int", "float")]
    assert numeric
    for a in numeric:
        assert getattr(a, "limits", None) is not None, a.option_strings
    with pytest.raises(TypeError, match="limits"):
        cli_common.ArgParser().add_argument("--x", type=float)


@pytest.mark.parametrize("job,argv,flag", [
    ("stability", ["--first-seed", str(2**63)], "--first-seed"),
    ("stability", ["--first-seed", str(2**31 - 1)], "--first-seed"),  # its 20 seeds would pass a C long
    ("stability", ["--timeout", "1e308"], "--timeout"),
    ("stability", ["--road", "curb", "--resolution", "nan"], "--resolution"),
    ("stability", ["--road", "curb", "--resolution", "0"], "--resolution"),
    ("stability", ["--workers", "100000"], "--workers"),
    ("simulate", ["--seed", str(2**63)], "--seed"),
    ("paper", ["--seed", "-1"], "--seed"),
    ("simulate", ["--speed", "-inf"], "--speed"),
    ("lqr", ["--speed", "-1e3"], "--speed"),
    ("nmpc", ["--horizon", "100000000000000000000"], "--horizon"),
    ("linear", ["--speed", "\u0663\u0660"], "--speed"),  # Arabic-Indic 30: float() reads it
    ("simulate", ["--duration", "inf"], "--duration"),
])
def test_out_of_limits_names_the_flag(job, argv, flag, no_work, capsys, tmp_path):
    _refused(job, argv + ["--out", str(tmp_path)], capsys, flag, "not allowed")


@pytest.mark.parametrize("job,argv,flag", [
    ("stability", ["--controller", "lqr,"], "--controller"),
    ("stability", ["--controller", "lqr,,pd"], "--controller"),
    ("stability", ["--controller", ",lqr"], "--controller"),
    ("stability", ["--speeds", ""], "--speeds"),
    ("stability", ["--classes="], "--classes"),
    ("lqr", ["--export-c", ""], "--export-c"),
    ("nmpc", ["--export-c="], "--export-c"),
    ("simulate", ["--out", ""], "--out"),
    ("simulate", ["--road", "curb:\u0660.\u0660\u0664"], "--road"),  # non-ASCII digits are no curb height
    ("stability", ["--speeds", "\u0661\u0660"], "--speeds"),
    ("stability", ["--road", "bump:\u0660.\u0665"], "--road"),
])
def test_lists_and_values_are_strict(job, argv, flag, no_work, capsys, tmp_path):
    """Cause: an empty item or value was dropped or taken for the default. No flag has an empty value, no list an
    empty item, no number another script's digits."""
    if "--out" not in argv:
        argv = argv + ["--out", str(tmp_path)]
    _refused(job, argv, capsys, flag)


def test_each_map_refuses_the_flags_it_does_not_use(no_work, capsys, tmp_path):
    """Cause: the obstacle map ignored the ISO map's flags (and the other way round) silently."""
    for flag, value in (("--seeds", "5"), ("--classes", "A"), ("--scheduler", "local"), ("--first-seed", "3"),
                        ("--duration", "5")):
        _refused("stability", ["--road", "curb", flag, value, "--out", str(tmp_path)], capsys, flag, "--road")
    for flag, value in (("--resolution", "0.01"), ("--h-max", "0.2"), ("--after", "3")):
        _refused("stability", [flag, value, "--out", str(tmp_path)], capsys, flag)
    with pytest.raises(Reached):  # the flags each map uses still pass
        cli_stability.main(["--road", "curb", "--resolution", "0.01", "--speeds", "5", "--out", str(tmp_path)])


# ----------------------------------------------------------------------------------------------------------------
# problem files that pass the loader and break a job


def _no_lqr(text: str) -> str:
    # each number inside its bounds; the pair (A, B) is not stabilisable
    return (text.replace("m = 85.0 ", "m = 1e5 ").replace("mw = 20.0 ", "mw = 1e-6 ")
            .replace("L = 0.8 ", "L = 1e-4 ").replace("g = 9.81 ", "g = 100.0 "))


@pytest.mark.parametrize("job", ["linear", "lqr", "simulate", "nmpc", "stability", "paper"])
def test_a_vehicle_without_lqr_is_one_line(job, no_work, capsys, tmp_path):
    """Cause: the loader checks each number, the jobs need an LQR; it was designed after the checks."""
    path = _problem_file(tmp_path, "transporter", "nolqr", _no_lqr)
    _refused(job, ["--problem", path, "--out", str(tmp_path / "o")], capsys, "--problem", "LQR")


@pytest.mark.parametrize("job,argv", [("simulate", ["--road", "A"]), ("lqr", ["--road", "curb:0.02"]),
                                      ("nmpc", ["--road", "H"]), ("stability", ["--classes", "A"])])
def test_a_road_table_the_vehicle_cannot_use_is_one_line(job, argv, no_work, capsys, tmp_path):
    """Cause: the road was built after the checks; a wheel radius within bounds but above half the road's period
    failed there with a traceback."""
    path = _problem_file(tmp_path, "transporter", "bigwheel", lambda t: t.replace("r = 0.24 ", "r = 50.0 "))
    _refused(job, argv + ["--problem", path, "--duration", "5", "--out", str(tmp_path / "o")], capsys,
             "--problem", "vehicle.r = 50")


def test_paper_needs_its_road_class(no_work, capsys, tmp_path):
    """Cause: paper's cross-check road (class H) was built after a minute of work."""
    path = _problem_file(tmp_path, "paper", "noh", lambda t: t.replace("H = 4096e-6", ""))
    _refused("paper", ["--problem", path, "--quick", "--out", str(tmp_path / "o")], capsys, "--problem", "H")


# ----------------------------------------------------------------------------------------------------------------
# names


class Named(Exception):
    """The output stem a job chose (raised as soon as it is known)."""


def _stem_of(job, argv, monkeypatch, tmp_path) -> str:
    real = cli_common.output_stem

    def record(*args, **kwargs):
        raise Named(real(*args, **kwargs).name)

    monkeypatch.setattr(cli_common, "output_stem", record)
    with pytest.raises(Named) as exc:
        MAIN[job](argv + ["--out", str(tmp_path / "o")])
    return str(exc.value)


def test_two_different_runs_never_share_a_name(no_work, monkeypatch, tmp_path):
    """Cause: names were built from a hand-picked list of settings at 6 significant digits. Every setting that
    changes the result is in the digest at full precision, with the problem file's own text."""
    copy = _problem_file(tmp_path, "transporter", "copy", lambda t: t.replace("k = 150000.0", "k = 150001.0"))
    variants = {
        "simulate": [[], ["--seed", "1000000"], ["--seed", "1000001"], ["--speed", "30.000001"],
                     ["--speed", "30.000002"], ["--theta0", "2"], ["--problem", "transporter"],
                     ["--problem", copy], ["--dt", "0.0010000001"]],
        "lqr": [[], ["--design", "discrete"], ["--duration", "1.0000001"], ["--theta0", "-5"]],
        "nmpc": [[], ["--theta0", "2"], ["--theta0", "5.000001"], ["--horizon", "20"], ["--mode", "converged"],
                 ["--no-jit"]],
        "linear": [[], ["--speed", "10"], ["--speed", "10.0000001"], ["--no-lqr"], ["--problem", "transporter"],
                   ["--problem", copy]],
    }
    for job, cases in variants.items():
        names = [_stem_of(job, argv, monkeypatch, tmp_path) for argv in cases]
        assert len(set(names)) == len(names), (job, names)
        again = _stem_of(job, cases[1], monkeypatch, tmp_path)
        assert again == names[1]  # the same run, the same name


def test_paper_runs_never_share_a_folder(monkeypatch, capsys, tmp_path):
    """Cause: paper wrote its figures, REPORT.md and paper.json straight into --out, so a quick run overwrote a full
    one, and a run of a copied problem the bundled one's. Each run now has a folder named by what was run."""
    copy = _problem_file(tmp_path, "paper", "copy", lambda t: t.replace("c = 0.01 ", "c = 0.02 "))

    def fake_run(problem, out, *, settings, seed, progress):
        (out / "fig03_roads.png").write_text(f"{problem.source is not None} {settings.name} {seed}")
        return {"counts": {"reproduced": 0, "differs": 0}, "files": ["fig03_roads.png"],
                "numbers": {"problem": {"road_force": "vertical"},
                            "cross_check": {"y_rms_m": 0.0, "road": "H", "speed_kmh": 30.0, "duration_s": 20.0}}}

    monkeypatch.setattr(cli_paper, "run", fake_run)
    folders = {}
    for argv in ([], ["--quick"], ["--seed", "1"], ["--problem", copy], ["--quick", "--problem", copy]):
        assert cli_paper.main(argv + ["--out", str(tmp_path / "o"), "--json"]) == 0
        rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        folders[tuple(argv)] = Path(rec["folder"])
        assert rec["files"] == [str(Path(rec["folder"]) / "fig03_roads.png")]
    assert len(set(folders.values())) == len(folders), folders
    assert all(f.parent == tmp_path / "o" for f in folders.values())
    assert (folders[()] / "fig03_roads.png").read_text().endswith("full 0")  # not overwritten by the others
    assert (folders[("--quick",)] / "fig03_roads.png").read_text().endswith("quick 0")
    assert cli_paper.main(["--out", str(tmp_path / "o"), "--json"]) == 0  # the same run, the same folder
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["folder"] == str(folders[()])
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == sorted(f.name for f in folders.values())


def test_export_c_keeps_the_users_files(no_work, capsys, tmp_path):
    """Cause: --export-c wrote into any folder. A folder with files of the user's own is refused, before the work;
    an earlier export (its README says so) and an empty folder are used."""
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "Makefile").write_text("all:\n\techo mine\n")
    _refused("lqr", ["--export-c", str(mine), "--out", str(tmp_path)], capsys, "--export-c", "Makefile")
    assert (mine / "Makefile").read_text() == "all:\n\techo mine\n"
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    (earlier / "README.txt").write_text("Standalone C of a segway_ocp controller (generated by segway_ocp.export)")
    (earlier / "Makefile").write_text("x")
    for d in (earlier, tmp_path / "new", tmp_path / "empty"):
        with pytest.raises(Reached):
            cli_lqr.main(["--export-c", str(d), "--out", str(tmp_path)])


# ----------------------------------------------------------------------------------------------------------------
# failures after the work started


def test_flags_that_fail_at_the_end_are_checked_first(no_work, capsys, tmp_path, monkeypatch):
    """Cause: --animate and --export-c were looked at after the run. Now before the work."""
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    cases = [("simulate", ["--animate", "x.txt"], "--animate"),
             ("nmpc", ["--animate", str(tmp_path) + "/"], "--animate"),
             ("lqr", ["--animate", str(a_file / "x.gif")], "--animate"),
             ("lqr", ["--export-c", str(a_file)], "--export-c"),
             ("nmpc", ["--export-c", str(a_file / "sub")], "--export-c")]
    for job, argv, flag in cases:
        _refused(job, argv + ["--out", str(tmp_path / "o")], capsys, flag)
    monkeypatch.setattr("shutil.which", lambda name, *a, **k: None)
    _refused("simulate", ["--animate", str(tmp_path / "o" / "x.mp4"), "--out", str(tmp_path / "o")], capsys,
             "--animate", "ffmpeg")


def test_an_interrupted_run_leaves_nothing_of_its_own(capsys, tmp_path, monkeypatch):
    """Cause: Ctrl-C removed the temporary being written, not the files finished before it (paper's figures).
    An obstacle map, which keeps no cells, does not speak of cells."""
    (tmp_path / "old.txt").write_text("the user's")

    def half_done(problem, settings, seed, factory, out, st):
        (out / "fig03_roads.png").write_bytes(b"png")
        raise KeyboardInterrupt

    monkeypatch.setattr(cli_paper, "_stages", half_done)
    assert cli_paper.main(["--quick", "--out", str(tmp_path)]) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "interrupted" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.txt"]
    monkeypatch.setattr("segway_ocp.analysis.obstacles.obstacle_limits", lambda *a, **k: _interrupt())
    assert cli_stability.main(["--road", "curb", "--speeds", "5", "--out", str(tmp_path)]) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "interrupted" in err and "cell" not in err, err


def _interrupt():
    raise KeyboardInterrupt


def test_out_beyond_the_path_limit_is_refused_first(no_work, capsys, tmp_path):
    deep = tmp_path / "/".join(["d" * 200] * 25)
    _refused("simulate", ["--out", str(deep)], capsys, "--out", "longer")
    _refused("linear", ["--out", str(tmp_path / ("x" * 300))], capsys, "--out", "longer")
    assert not (tmp_path / ("d" * 200)).exists()


def test_a_failed_write_is_one_line_and_leaves_nothing(capsys, tmp_path):
    """Cause: an OSError while writing results was a traceback and left the files written before it. Every job
    runs in one frame that turns it into one line (path and reason, exit 2) and removes this run's files."""
    argv = ["--duration", "0.1", "--controller", "pd", "--speed", "10", "--out", str(tmp_path), "--json"]
    assert cli_simulate.main(argv) == 0
    files = [Path(f) for f in json.loads(capsys.readouterr().out.strip().splitlines()[-1])["files"]]
    assert len(files) == 3 and all(f.is_file() for f in files)
    for f in files:
        f.unlink()
    files[-1].mkdir()  # a folder where the PNG goes
    assert cli_simulate.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert files[-1].name in err and "directory" in err.lower()
    assert sorted(p.name for p in tmp_path.iterdir()) == [files[-1].name]  # the npz and json were removed


# ----------------------------------------------------------------------------------------------------------------
# start-up


def _python(code: str, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=timeout)


def test_help_and_bad_flags_do_not_import_the_numerics():
    """Cause: the command lines imported the whole package (casadi, scipy, xarray, dask) before reading a flag."""
    code = ("import sys\n"
            "import segway_ocp.simulate, segway_ocp.lqr, segway_ocp.linear, segway_ocp.nmpc, segway_ocp.paper\n"
            "import segway_ocp.stability  # what python -m segway_ocp.<job> imports before cli.<job>.main\n"
            "from segway_ocp.cli import simulate, lqr, linear, nmpc, paper, stability\n"
            "for m in (simulate, lqr, linear, nmpc, paper, stability):\n"
            "    try:\n"
            "        m.main(['--help'])\n"
            "    except SystemExit:\n"
            "        pass\n"
            "    assert m.main(['--frobnicate']) == 2\n"
            "assert stability.main(['--controller', 'lqr,']) == 2\n"
            f"print([m for m in {HEAVY!r} if m in sys.modules])\n")
    r = _python(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout


def test_ctrl_c_while_starting_is_one_line_and_130(tmp_path):
    """Cause: the imports ran before the Ctrl-C handler; a Ctrl-C in them was a traceback. Here Ctrl-C comes
    while casadi is being imported."""
    code = ("import sys\n"
            "class Interrupt:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'casadi':\n"
            "            raise KeyboardInterrupt\n"
            "sys.meta_path.insert(0, Interrupt())\n"
            "from segway_ocp.cli import simulate, stability\n"
            f"print(simulate.main(['--duration', '0.1', '--out', {str(tmp_path)!r}]))\n"
            f"print(stability.main(['--classes', 'A', '--out', {str(tmp_path)!r}]))\n")
    r = _python(code)
    assert r.returncode == 0, r.stderr
    assert [x for x in r.stdout.splitlines() if not x.startswith(("simulate: ", "stability: "))] == ["130", "130"], \
        (r.stdout, r.stderr)
    assert r.stderr.count("\n") == 2 and "Traceback" not in r.stderr and "interrupted" in r.stderr, r.stderr


def test_a_job_says_what_it_runs_before_the_numerics_load(tmp_path):
    """Cause: a job printed nothing until casadi, scipy and python-control had loaded and its checks (an LQR
    design) had run: seconds of silence. Its first line now comes from the flags alone. Here casadi cannot be
    imported at all (a Ctrl-C when it is asked for): every job has said what it runs before that."""
    code = ("import sys\n"
            "class Interrupt:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'casadi':\n"
            "            raise KeyboardInterrupt\n"
            "sys.meta_path.insert(0, Interrupt())\n"
            "from segway_ocp.cli import simulate, lqr, linear, nmpc, paper, stability\n"
            f"out = ['--out', {str(tmp_path)!r}]\n"
            "for m, argv in ((simulate, []), (lqr, ['--speed', '12']), (linear, []), (nmpc, ['--mode', 'converged']),\n"
            "                (paper, ['--quick']), (stability, ['--classes', 'A']), (stability, ['--road', 'curb'])):\n"
            "    print('exit', m.main(argv + out), flush=True)\n")
    r = _python(code)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    jobs = ("simulate", "lqr", "linear", "nmpc", "paper", "stability", "stability")
    assert len(lines) == 2 * len(jobs), r.stdout
    for job, first, last in zip(jobs, lines[::2], lines[1::2]):
        assert first.startswith(f"{job}: problem ") and last == "exit 130", (first, last)
    assert "lqr: problem paper, road H, 12 km/h" in lines[2] and "mode converged" in lines[6], lines
    assert "obstacle curb" in lines[12], lines


def test_lazy_copies_of_library_constants_agree():
    """The command lines keep a few names without importing the library (--help); they must stay its names."""
    from segway_ocp import model, nmpc, simulate
    from segway_ocp.analysis import stability

    assert cli_simulate.INTEGRATORS == simulate.INTEGRATORS
    assert cli_linear.CONTACT_MODES == model.CONTACT_MODES
    assert cli_nmpc.MODES == nmpc.MODES and cli_nmpc.N_SUB == nmpc.NMPCOptions().n_sub
    assert cli_stability.CONTROLLERS == stability.CONTROLLERS


# ----------------------------------------------------------------------------------------------------------------
# what the user sees


def test_the_summary_says_what_happened(capsys, tmp_path):
    """Cause: the record listed the npz, json and png only, without the y RMS the README quotes, and progress
    to a pipe was a pile of '\\r'. Now every file written is listed, y RMS is recorded, progress is lines."""
    import numpy as np

    from segway_ocp.results import load_result

    argv = ["--duration", "0.3", "--controller", "pd", "--speed", "10", "--animate", "--out", str(tmp_path), "--json"]
    assert cli_simulate.main(argv) == 0
    out, err = capsys.readouterr()
    rec = json.loads(out.strip().splitlines()[-1])
    assert rec["animation"] in rec["files"] and all(Path(f).is_file() for f in rec["files"])
    assert len(rec["files"]) == 4
    res = load_result(Path(rec["files"][0]).with_suffix(""))
    assert rec["y_rms_m"] == pytest.approx(float(np.sqrt(np.mean(res.x[1] ** 2))), rel=1e-12)
    assert cli_simulate.main(argv[:-1]) == 0  # the summary table, progress on stderr (here not a terminal)
    out, err = capsys.readouterr()
    assert "y rms [m]" in out and rec["animation"] in out
    lines = [x for x in err.splitlines() if x.startswith("animation: frame")]
    assert lines and "\r" not in err and len(lines) <= 11, err


def test_progress_is_lines_to_a_pipe_and_interrupted_starts_its_own_line(monkeypatch, capsys):
    """Cause: progress was a tqdm bar or nothing: to a file or a pipe the sweeps and runs said nothing for minutes
    (and tqdm, where it wrote there, piled up '\\r'); on a terminal "interrupted" followed the bar on its line.
    Now a line per tenth (per stage for paper) to a pipe; on a terminal the message starts a line of its own."""
    import io

    from segway_ocp.cli import outputs

    with cli_common.Progress(20.0) as bar:
        for k in range(201):
            bar.update(0.1 * k)
    stages = cli_paper._Stages(True)
    for name in cli_paper.STAGES:
        stages.start(name)
    stages.close()
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert "\r" not in err and len(lines) == 10 + len(cli_paper.STAGES), err
    assert lines[0] == "progress: 2 of 20 simulated s (10 %)" and lines[9].endswith("(100 %)"), lines
    with cli_common.Progress(24.0) as bar:  # a jump across a tenth reports the share reached, not the tenth
        bar.update(4.0)
    assert capsys.readouterr().err.strip() == "progress: 4 of 24 simulated s (17 %)"
    assert lines[10] == "paper: stage 1 of 8: roads" and lines[-1] == "paper: stage 8 of 8: report", lines

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    def interrupted_on_a_terminal(work):
        term = Terminal()
        monkeypatch.setattr("sys.stderr", term)
        failed = []
        with outputs.guarded_run("job", failed):
            work()
        assert failed == [130]
        return term.getvalue()

    def run():
        with cli_common.Progress(20.0) as bar:
            bar.update(3.0)
            raise KeyboardInterrupt

    def paper_stage():
        cli_paper._Stages(True).start("roads")
        raise KeyboardInterrupt

    for work in (run, paper_stage):
        text = interrupted_on_a_terminal(work)
        assert "\r" in text and text.endswith("\njob: interrupted\n"), repr(text)


def test_nmpc_verdict_in_words():
    base = {"fell": False, "closed_loop_cost": 2.0, "max_abs_theta_deg": 3.0}
    assert cli_nmpc.verdict(base, dict(base, closed_loop_cost=4.0, max_abs_theta_deg=6.0)) == \
        "neither fell; closed-loop cost 0.5 x the DLQR's; max pitch 3 deg against 6 deg"
    assert cli_nmpc.verdict(base, dict(base, fell=True)).startswith("the NMPC kept the vehicle upright and the DLQR")
    assert cli_nmpc.verdict(dict(base, fell=True), base).startswith("the NMPC fell and the DLQR did not")


def test_the_dlqr_wall_time_leaves_out_its_compile(monkeypatch):
    """Cause: the DLQR beside the NMPC was timed with the build of its compiled loop (a gcc run the first time).
    The build is made to take 1000 s of a fake clock: the run's wall time leaves it out, the set-up row has it."""
    import time
    from types import SimpleNamespace

    import segway_ocp.simulate.runs as sim  # the module simulate() reads build_loop from
    from segway_ocp import Road, load_problem
    from segway_ocp.controllers import start_state
    from segway_ocp.lqr import design_dlqr

    real_clock, real_build, offset = time.perf_counter, sim.build_loop, [0.0]

    def slow_build(*args, **kwargs):
        offset[0] += 1000.0
        return real_build(*args, **kwargs)

    monkeypatch.setattr(time, "perf_counter", lambda: real_clock() + offset[0])
    monkeypatch.setattr(sim, "build_loop", slow_build)
    p, v = load_problem("paper"), 10 / 3.6
    nm = SimpleNamespace(K=design_dlqr(p, 0.02, v).K, dt=0.02)
    args = SimpleNamespace(duration=0.2, compute_delay=0, road="A", seed=0, speed=10.0)
    rec = cli_nmpc._compare(p, Road.flat(30.0), nm, v, start_state(v, 0.05), args)
    assert rec["setup_s"] >= 1000.0 > rec["wall_s"] >= 0.0


@pytest.mark.skipif(__import__("shutil").which("gcc") is None or __import__("shutil").which("make") is None,
                    reason="gcc and make build the export")
def test_make_run_says_how_well_the_c_loop_agrees(tmp_path, capsys):
    """Cause: ``make run`` wrote y.bin and said nothing; the user had to compare it with the run by hand. Now it
    prints max |u_C - u_Python| against a stated tolerance, and fails beyond it (here: a recorded input moved)."""
    import numpy as np

    out = tmp_path / "c"
    assert cli_lqr.main(["--problem", "transporter", "--road", "D", "--speed", "15", "--duration", "0.3",
                         "--compute-delay", "1", "--export-c", str(out), "--out", str(tmp_path / "run"),
                         "--json"]) == 0
    capsys.readouterr()
    run = subprocess.run(["make", "-s", "-C", str(out), "run"], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "max |u_C - u_Python| = " in run.stdout and "over 300 samples" in run.stdout, run.stdout
    assert "tolerance" in run.stdout and run.stdout.rstrip().endswith("pass"), run.stdout
    ref = np.fromfile(out / "u_python.bin").reshape(-1, 2)
    ref[100, 1] += 1.0
    ref.tofile(out / "u_python.bin")
    run = subprocess.run(["make", "-s", "-C", str(out), "run"], capture_output=True, text=True)
    assert run.returncode != 0 and "FAIL" in run.stdout and "at sample 100" in run.stdout, run.stdout
    slip = tmp_path / "slip"  # 7 states: the input follows the wheel's spin rate in y
    assert cli_lqr.main(["--problem", "transporter_slip", "--road", "D", "--speed", "15", "--duration", "0.3",
                         "--export-c", str(slip), "--out", str(tmp_path / "run"), "--json"]) == 0
    run = subprocess.run(["make", "-s", "-C", str(slip), "run"], capture_output=True, text=True)
    assert run.returncode == 0 and run.stdout.rstrip().endswith("pass"), run.stdout + run.stderr


def test_a_folder_made_by_a_check_goes_when_a_later_check_fails(tmp_path, capsys, no_work, monkeypatch):
    """--out is created by its check; a flag refused after it (an --animate path under a file, an --export-c
    naming a file) leaves no new folder behind, and an existing --out stays."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "f").write_text("")
    _refused("simulate", ["--animate", "f/x.gif", "--out", "new/s"], capsys, "--animate")
    _refused("lqr", ["--export-c", "f", "--out", "new/l"], capsys, "--export-c")
    assert not (tmp_path / "new").exists()
    (tmp_path / "keep").mkdir()
    _refused("lqr", ["--export-c", "f", "--out", "keep"], capsys, "--export-c")
    assert (tmp_path / "keep").is_dir()


def test_paper_refuses_a_vehicle_outside_the_seed_model(tmp_path, capsys, no_work):
    """The seed's analyses are defined on its rolling wheel without a motor envelope: a slip or motor problem is
    one line before the work (it crashed a minute in)."""
    _refused("paper", ["--problem", "transporter_slip", "--quick", "--out", str(tmp_path)], capsys, "slip")
    text = (ROOT / "problems" / "transporter.toml").read_text()
    path = tmp_path / "m.toml"
    path.write_text(text + "\n[motor]\nstall_torque = 200.0\nno_load_speed = 32.0\n")
    _refused("paper", ["--problem", str(path), "--quick", "--out", str(tmp_path)], capsys, "[motor]")


def test_stability_default_settle_fits_a_short_duration(capsys, no_work):
    """--duration 2 is allowed (1-3600 s): the default settle time is at most duration - 1; one given is checked."""
    with pytest.raises(Reached):
        MAIN["stability"](["--duration", "2", "--classes", "A", "--speeds", "5", "--seeds", "1"])
    _refused("stability", ["--duration", "2", "--settle", "3"], capsys, "--settle")


def test_linear_report_of_a_slip_vehicle_names_its_seven_states(tmp_path, capsys):
    """The report of a 7-state (slip) vehicle says so: its operating point, 'of 7', and that A depends on v."""
    assert MAIN["linear"](["--problem", "transporter_slip", "--speed", "15", "--out", str(tmp_path)]) == 0
    md = next(tmp_path.glob("*.md")).read_text()
    assert "[0, 0, 0, v, 0, 0, v / r]" in md and " of 7;" in md and "A depends on v" in md


@pytest.mark.parametrize("field, key", [("traction", "contact.traction"), ("motor", "motor.no_load_speed")])
def test_a_bad_slip_or_motor_field_is_one_line_before_the_work(tmp_path, capsys, no_work, field, key):
    """The grip and motor fields of a problem file (issue 19) are refused by every job in one line."""
    text = (ROOT / "problems" / "transporter.toml").read_text()
    if field == "traction":
        text = text.replace('road_force = "gradient"', 'road_force = "gradient"\ntraction = "grip"')
    else:
        text += "\n[motor]\nstall_torque = 200.0\n"
    path = tmp_path / "p.toml"
    path.write_text(text)
    for job in ("simulate", "lqr", "linear"):
        _refused(job, ["--problem", str(path), "--out", str(tmp_path / "o")], capsys, key)
