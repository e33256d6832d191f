"""Figures of the linear analysis: the pole map."""

from __future__ import annotations

from pathlib import Path

from ..linear import Linearization
from .common import STYLE, plt, run_title, save_figure

__all__ = ["plot_poles", "build_poles_figure"]


def build_poles_figure(lin: Linearization, *, design=None) -> "plt.Figure":
    """The ``plot_poles`` figure (not saved).

    The title names the problem, the road (the linearisation is about steady rolling on a level road), the
    speed [km/h] and the controller (``LQR`` when ``design`` is given, else ``open loop``).
    """
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(7.5, 4.8))
        ev = lin.eigenvalues
        ax.plot(ev.real, ev.imag, "x", ms=9, mew=2, color="C3", label="open loop")
        if design is not None:
            cl = design.continuous_eigenvalues
            ax.plot(cl.real, cl.imag, "o", ms=7, mfc="none", mew=1.5, color="C0", label="closed loop (LQR)")
        ax.axvline(0, color="0.3", lw=0.8)
        ax.axhline(0, color="0.3", lw=0.8)
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlabel("Re λ [1/s] (symmetric log, linear within ±1)")
        ax.set_ylabel("Im λ [1/s]")
        ax.legend(loc="best")
        cfg = {"problem": lin.problem_name, "road": "level (linearisation)", "speed_kmh": 3.6 * lin.speed,
               "controller": "LQR" if design is not None else "open loop"}
        fig.suptitle(run_title(cfg, "poles"))
        fig.tight_layout()
    return fig


def plot_poles(lin: Linearization, path, *, design=None) -> Path:
    """Pole map: open-loop eigenvalues (x) and closed-loop eigenvalues (o) [1/s]; symmetric-log real axis.

    Parameters
    ----------
    lin : Linearization
    path : path-like
        PNG to write (atomically).
    design : LQRDesign, optional
        Adds its closed-loop eigenvalues [1/s] (continuous designs; discrete ones show log(z) / dt).

    Returns
    -------
    Path
    """
    return save_figure(build_poles_figure(lin, design=design), path)
