"""Figures of the linear analysis: the pole map."""

from __future__ import annotations

from pathlib import Path

from ..linear import Linearization
from .common import STYLE, plt, save_figure

__all__ = ["plot_poles"]


def plot_poles(lin: Linearization, path, *, design=None, title: str = "") -> Path:
    """Pole map: open-loop eigenvalues (x) and closed-loop eigenvalues (o) [1/s]; symmetric-log real axis.

    Parameters
    ----------
    lin : Linearization
    path : path-like
        PNG to write (atomically).
    design : LQRDesign, optional
        Adds its closed-loop eigenvalues [1/s] (continuous designs; discrete ones show log(z) / dt).
    title : str
        Figure title (default: problem and speed [km/h]).
    """
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(6.0, 4.5))
        ev = lin.eigenvalues
        ax.plot(ev.real, ev.imag, "x", ms=9, mew=2, color="C3", label="open loop")
        if design is not None:
            cl = design.continuous_eigenvalues
            ax.plot(cl.real, cl.imag, "o", ms=7, mfc="none", mew=1.5, color="C0", label="closed loop (LQR)")
        ax.axvline(0, color="0.3", lw=0.8)
        ax.axhline(0, color="0.3", lw=0.8)
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlabel("Re(lambda) [1/s] (symmetric log, linear within ±1)")
        ax.set_ylabel("Im(lambda) [1/s]")
        ax.set_title(title or f"poles: {lin.problem_name}, v = {3.6 * lin.speed:.4g} km/h")
        ax.legend(loc="best")
        return save_figure(fig, path)
