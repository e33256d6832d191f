"""The stability-map job, ``python -m segway_ocp.stability`` (SPEC section 5); this package holds only its entry.

The library is ``segway_ocp.analysis.stability`` (sweeps), ``segway_ocp.analysis.stability_compare`` (maps of
several controllers), ``segway_ocp.analysis.obstacles`` (obstacle limits by bisection),
``segway_ocp.analysis.stability_stats`` (statistics), ``segway_ocp.analysis.checkpoints`` (cell files); the
command line is ``segway_ocp.cli.stability`` and the figure ``segway_ocp.plots.stability``.
"""
