"""Figures: the only modules that import matplotlib (headless Agg backend, never shown)."""

from .common import STYLE, plot_run, plt, run_title, save_figure

__all__ = ["STYLE", "plot_run", "run_title", "save_figure"]
