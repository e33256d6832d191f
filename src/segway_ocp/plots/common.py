"""Figures (the only modules that import matplotlib; headless Agg backend, never shown).

Conventions of every figure: ``STYLE`` (fonts legible at a README's 700-900 px display width: a 7.5 in figure
at 110 dpi is 825 px), axis labels with their unit in brackets (``[-]`` for dimensionless), and a title
(``fig.suptitle``) built by ``run_title`` from the result's configuration: problem, road, speed [km/h] and
controller. Each figure is built by a ``build_*`` function returning the ``Figure`` (so tests can inspect it)
and saved by the public function.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..results import SimResult, write_atomic  # noqa: E402

__all__ = ["plot_run", "build_run_figure", "save_figure", "run_title", "STYLE", "MIN_FONT_PT"]

MIN_FONT_PT = 9.0  #: smallest font [pt] any figure uses (tick labels, legends)

STYLE = {"figure.dpi": 110, "savefig.dpi": 110, "axes.grid": True, "grid.alpha": 0.3,
         "font.size": 10.5, "axes.labelsize": 10.5, "axes.titlesize": 11, "figure.titlesize": 12,
         "xtick.labelsize": 9.5, "ytick.labelsize": 9.5, "legend.fontsize": 9, "legend.title_fontsize": 9,
         "lines.linewidth": 1.2, "legend.framealpha": 0.8}


def _fmt_speed(kmh) -> str:
    return f"{float(kmh):.4g} km/h"


def run_title(config: dict, what: str = "") -> str:
    """The one figure title: ``"<what>: problem P, road R, S km/h, controller C"`` from a run's configuration.

    Parameters
    ----------
    config : dict
        A result's ``config``: ``problem``, ``road`` (the class or obstacle spec; else ``road_label``),
        ``speed_kmh`` [km/h] (else ``speed_m_s`` [m/s]), ``controller`` and, when present, ``theta0_deg`` [deg].
        A missing field shows as ``?`` (visible, not guessed).
    what : str
        What the figure shows (``"states"``, ``"torques"``), put first.

    Returns
    -------
    str
    """
    road = config.get("road", config.get("road_label"))
    if "speed_kmh" in config and config["speed_kmh"] is not None:
        speed = _fmt_speed(config["speed_kmh"])
    elif config.get("speed_m_s") is not None:
        speed = _fmt_speed(3.6 * float(config["speed_m_s"]))
    else:
        speed = "? km/h"
    parts = [f"problem {config.get('problem', '?')}", f"road {'?' if road is None else road}", speed,
             f"controller {config.get('controller', '?')}"]
    if config.get("theta0_deg") is not None:
        parts.append(f"θ0 = {float(config['theta0_deg']):g} deg")
    text = ", ".join(parts)
    return f"{what}: {text}" if what else text


def save_figure(fig, path) -> Path:
    """Save ``fig`` atomically (``results.write_atomic``: a unique temporary name, then a rename) and close it.

    The format follows the suffix of ``path`` (``.png``, ``.pdf``, ``.svg``).
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    try:
        write_atomic(path, lambda fh: fig.savefig(fh, format=fmt, bbox_inches="tight"))
    finally:
        plt.close(fig)
    return path


def fell_note(res: SimResult) -> str:
    """``"  (FELL at t s)"`` for a run that fell, else ``""``."""
    return f"  (FELL at {res.t_end:.2f} s)" if res.fell else ""


def build_run_figure(res: SimResult) -> "plt.Figure":
    """The ``plot_run`` figure (not saved): five panels against time [s]."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(5, 1, figsize=(7.5, 9.0), sharex=True)
        t = res.t
        ax[0].plot(t, 1e3 * res.road[0], color="0.3")
        ax[0].set_ylabel("road yr [mm]")
        ax[1].plot(t, 1e3 * res.x[1], color="C0")
        ax[1].set_ylabel("wheel y [mm]")
        ax[2].plot(t, np.degrees(res.x[2]), color="C1")
        ax[2].set_ylabel("pitch θ [deg]")
        ax[3].step(t, res.u[0], where="post", label="τ (body)")
        ax[3].step(t, res.u[1], where="post", label="τw (wheel)")
        ax[3].set_ylabel("torque [N m]")
        ax[3].legend(loc="upper right")
        ax[4].plot(t, res.F_c, color="C2", label="tyre force")
        flight = ~res.contact
        if flight.any():
            ax[4].fill_between(t, 0, res.F_c.max() if res.F_c.size else 1, where=flight, color="C3", alpha=0.25,
                               step="post", label="flight")
        ax[4].set_ylabel("tyre Fc [N]")
        ax[4].set_xlabel("time t [s]")
        ax[4].legend(loc="upper right")
        fig.suptitle(run_title(res.config, "closed loop") + fell_note(res))
        fig.align_ylabels(ax)
        fig.tight_layout()
    return fig


def plot_run(res: SimResult, path) -> Path:
    """Road [mm], vertical displacement [mm], pitch [deg], torques [N m] and tyre force [N] against time [s].

    Parameters
    ----------
    res : SimResult
    path : path-like
        PNG to write (atomically).

    The title comes from ``res.config`` (``run_title``).

    Returns
    -------
    Path
    """
    return save_figure(build_run_figure(res), path)
