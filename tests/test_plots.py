"""Every figure the jobs write is readable: axis labels with a unit in brackets, a title naming problem, road,
speed [km/h] and controller, and fonts of at least ``MIN_FONT_PT`` (checked on the Figure before it is saved)."""

from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
import pytest

from segway_ocp.plots import common
from segway_ocp.plots import linear as plin
from segway_ocp.plots import nmpc as pnmpc
from segway_ocp.plots import paper as ppaper
from segway_ocp.results import SimResult
from segway_ocp.road import Road

from .problems import transporter

UNIT = re.compile(r"\[[^\]]+\]")
CONFIG = {"problem": "testbike", "road": "curb:0.04", "speed_kmh": 12.5, "controller": "nmpc-rti",
          "speed_m_s": 12.5 / 3.6, "sample_s": 0.02, "tau_max": 5.0, "tau_w_max": 8.0, "theta0_deg": 5.0}


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt
    plt.close("all")


def _result(n=120, *, fell=False, flight=True, config=CONFIG):
    t = np.linspace(0.0, 2.4, n)
    x = np.vstack([3.47 * t, 1e-3 * np.sin(9 * t), 0.05 * np.exp(-t), 3.47 + 0 * t, 9e-3 * np.cos(9 * t),
                   -0.05 * np.exp(-t)])
    road = np.vstack([np.where(x[0] > 4.0, 0.04, 0.0), 0 * t])
    contact = np.ones(n, bool)
    if flight:
        contact[50:55] = False
    return SimResult(t=t, x=x, u=np.vstack([np.sin(t), np.cos(t)]), road=road, contact=contact,
                     F_c=np.where(contact, 900.0, 0.0), saturated=np.zeros((2, n), bool), fell=fell,
                     t_end=float(t[-1]), success=not fell, message="synthetic", config=dict(config),
                     extra={"solve_ms": np.abs(np.sin(np.arange(n))) + 0.1,
                            "fallback": (np.arange(n - 1) % 40 == 7).astype(float)})


def _fonts_ok(fig):
    small = [(t.get_text(), t.get_fontsize()) for t in fig.findobj(lambda a: hasattr(a, "get_fontsize"))
             if getattr(t, "get_text", lambda: "")() and t.get_visible() and t.get_fontsize() < common.MIN_FONT_PT]
    assert not small, f"texts below {common.MIN_FONT_PT} pt: {small[:5]}"


def _shown_x_ticklabels(ax) -> bool:
    return any(lab.get_visible() for lab in ax.get_xticklabels()) and ax.xaxis.get_visible()


def check_axes(fig):
    """Every visible Axes: a y label (or the colorbar's label) with a unit; an x label with a unit wherever
    the x tick labels show, and otherwise an x axis shared with an Axes that has one."""
    axes = [a for a in fig.get_axes() if a.get_visible() and a.axison]
    assert axes
    for a in axes:
        cbar = getattr(a, "_colorbar", None)
        if cbar is not None:
            lab = a.get_ylabel() or a.get_xlabel()
            assert UNIT.search(lab), f"colorbar label {lab!r} has no [unit]"
            continue
        assert UNIT.search(a.get_ylabel()), f"y label {a.get_ylabel()!r} has no [unit] ({a.get_title()!r})"
        twin_partners = [b for b in a.get_shared_x_axes().get_siblings(a) if b is not a]
        if UNIT.search(a.get_xlabel()):
            continue
        assert twin_partners and any(UNIT.search(b.get_xlabel()) for b in twin_partners), (
            f"x label {a.get_xlabel()!r} has no [unit] and no shared x axis carries one ({a.get_title()!r})")
        if _shown_x_ticklabels(a):
            # tick labels shown without a label: only a twin (same position) may rely on its partner
            assert any(np.allclose(b.get_position().bounds, a.get_position().bounds) for b in twin_partners), (
                f"panel {a.get_title()!r} shows x tick labels but no x label")


def check_title(fig, cfg):
    """The suptitle names problem, road, speed in km/h and controller."""
    st = fig._suptitle.get_text() if fig._suptitle is not None else ""
    for key in ("problem", "road", "controller"):
        assert f"{key} {cfg[key]}" in st, f"title {st!r} lacks {key} {cfg[key]!r}"
    assert f"{cfg['speed_kmh']:g} km/h" in st, f"title {st!r} lacks the speed {cfg['speed_kmh']:g} km/h"


def check_figure(fig, cfg):
    check_axes(fig)
    check_title(fig, cfg)
    _fonts_ok(fig)


def test_the_checks_can_fail():
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots()
    ax.set_xlabel("time")
    ax.set_ylabel("pitch [deg]")
    with pytest.raises(AssertionError, match="no \\[unit\\]"):
        check_axes(fig)
    fig.suptitle("problem testbike, road curb:0.04, 12.5 km/h")
    with pytest.raises(AssertionError, match="controller"):
        check_title(fig, CONFIG)
    ax.set_xlabel("time [s]", fontsize=7)
    with pytest.raises(AssertionError, match="below"):
        _fonts_ok(fig)
    plt.close(fig)


@pytest.mark.parametrize("fell", [False, True])
def test_run_figure(fell):
    fig = common.build_run_figure(_result(fell=fell))
    check_figure(fig, CONFIG)
    assert ("FELL" in fig._suptitle.get_text()) == fell


def test_run_title_from_m_s_and_missing_fields():
    assert "36 km/h" in common.run_title({"speed_m_s": 10.0})
    assert "road ?" in common.run_title({}) and "controller ?" in common.run_title({})


@pytest.mark.parametrize("with_nmpc", [False, True])
def test_nmpc_figures(with_nmpc):
    res = _result()
    road = Road.from_samples(np.linspace(0, 20, 401), np.where(np.linspace(0, 20, 401) > 4, 0.04, 0.0))
    nm = SimpleNamespace(horizon=10, dt=0.02, preview_times=lambda: np.linspace(0, 0.2, 41)) if with_nmpc else None
    figs = pnmpc.build_nmpc_figures(res, road, nmpc=nm)
    assert set(figs) == {"states", "torques", "preview", "times"}
    for fig in figs.values():
        check_figure(fig, CONFIG)


def test_pole_figure():
    from segway_ocp.linear import linearize
    from segway_ocp.lqr import design_lqr
    p = transporter()
    lin = linearize(p, 5.0)
    for design, ctrl in ((None, "open loop"), (design_lqr(p, 5.0), "LQR")):
        fig = plin.build_poles_figure(lin, design=design)
        check_figure(fig, {"problem": p.name, "road": "level", "speed_kmh": 18.0, "controller": ctrl})


# ---- paper figures (fake stage results; the figure functions' save is intercepted) ----------------------------

@pytest.fixture
def captured(monkeypatch):
    figs = []
    monkeypatch.setattr(ppaper, "save_figure", lambda fig, path: figs.append(fig) or path)
    return figs


def _paper_runs():
    cfg = dict(CONFIG, problem="paper", road="H", controller="pd")
    tilt = [_result(config=dict(cfg, speed_kmh=3.6 * v)) for v in (5.0, 10.0, 15.0, 20.0)]
    return {"speeds": np.array([5.0, 10.0, 15.0, 20.0]), "tilt": tilt, "upright": tilt, "controller": "pd",
            "road": "H"}


PAPER_CFG = {"problem": "paper", "road": "H", "controller": "pd", "speeds_kmh": (18, 36, 54, 72)}


def _check_paper(fig, *, vehicle=True):
    check_axes(fig)
    _fonts_ok(fig)
    st = fig._suptitle.get_text() if fig._suptitle is not None else ""
    assert st, "no title"
    if vehicle:
        for word in ("problem paper", "road H", "km/h", "controller pd"):
            assert word in st, f"title {st!r} lacks {word!r}"


def _per_speed(n=4):
    f = np.linspace(0, 50, 200)
    spec = SimpleNamespace(freq=f, amplitude=1e-3 / (1 + f))
    g = np.linspace(-0.01, 0.01, 50)
    kde = SimpleNamespace(grid=g, density=np.exp(-(g / 0.004) ** 2), bandwidth=1e-3)
    wf = SimpleNamespace(t_centres=np.linspace(1, 9, 9), grid=g, density=np.ones((9, 50)))
    return {"per_speed": [{"_spec_y": spec, "_spec_th": spec, "_kde": kde, "_wf": wf, "kde_peak_density_per_m": 1.0,
                           "waterfall_max_density_per_m": 1.0} for _ in range(n)]}


def test_paper_vehicle_figures(captured, tmp_path):
    runs, nums = _paper_runs(), _per_speed()
    ppaper.fig4(runs, tmp_path)
    ppaper.fig5(runs, nums, tmp_path)
    ppaper.fig6(runs, nums, tmp_path)
    ppaper.fig7(runs, nums, tmp_path, SimpleNamespace(kde_window=2.0, kde_step=1.0))
    sweep = SimpleNamespace(points=lambda k: (np.array([1.0, 2.0]), np.array([1e-3, 2e-3])), t_transient=5.0,
                            speeds=np.array([1.0, 2.0]), max_abs={"theta": np.array([1e-3, 1e-2])},
                            controller="pd", road="sine", problem="paper")
    ppaper.fig10b(sweep, tmp_path)
    assert len(captured) == 5
    for fig in captured[:4]:
        _check_paper(fig)
    _check_paper(captured[4], vehicle=False)
    st = captured[4]._suptitle.get_text()
    assert "road sine" in st and "controller pd" in st and "km/h" in st


def test_paper_lorenz_and_road_figures(captured, tmp_path):
    t = np.linspace(0, 5, 200)
    X = np.vstack([np.sin(t), np.cos(t), t])
    r = SimpleNamespace(plot_points=lambda: (np.array([0.1, 0.2]), np.array([1.0, 2.0])))
    ppaper.fig9({"t": t, "l84": X, "l63": X}, tmp_path)
    ppaper.fig10({"sweeps": {"a": r, "b": r, "F": r, "G": r}}, tmp_path)
    s = np.linspace(0, 100, 500)
    cls = {k: {"s": s, "h": 1e-3 * np.sin(s), "Gd_n0_m3": 1e-6, "iso_class": k} for k in "ACE"}
    ppaper.fig3({"classes": cls, "seed": 0, "problem": "paper"}, tmp_path)
    assert len(captured) == 4
    for fig in captured:
        _check_paper(fig, vehicle=False)


def test_paper_stability_figure(captured, tmp_path):
    from .problems import paper
    runs = _paper_runs()
    runs["road"] = Road.from_samples(np.linspace(0, 20, 401), np.zeros(401), label="H")
    sp = np.array([5.0, 10.0, 15.0])
    si = SimpleNamespace(deltas=np.array([0.0, 1.0]), speeds=sp, sigma=np.array([-sp, sp - 10]),
                         theta0_deg=np.array([5.0, 5.0]), vdot_max=np.ones((2, 3)), energy_injected=np.ones((2, 3)),
                         controller="pd")
    lyap = {"results": [SimpleNamespace(speed=v, exponents=np.array([-1.0, -2.0]), linear_real_parts=np.array([-1.0]))
                        for v in sp]}
    ppaper.fig8(si, lyap, runs, paper(), tmp_path)
    (fig,) = captured
    check_axes(fig)
    _fonts_ok(fig)
    st = fig._suptitle.get_text()
    for word in ("problem paper", "road H", "km/h", "controller pd"):
        assert word in st, f"title {st!r} lacks {word!r}"
