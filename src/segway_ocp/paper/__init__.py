"""The seed paper's Figs. 3-10 recomputed from segway_ocp's model, and its claims judged against them.

- ``seed``: the paper's citation and its published numbers (one table, :data:`SEED`).
- ``compute``: the runs and numbers, on any problem (``paper`` by default: the seed's vehicle and road table).
- ``claims``: the claims as a table of small checks, each deciding its verdict from its own numbers.
- ``report``: REPORT.md and the JSON record.

Figures are drawn by ``segway_ocp.plots.paper``; the job (``python -m segway_ocp.paper``, flags ``--problem --out
--quick --seed --json``) is ``segway_ocp.cli.paper.main``, which writes everything into ``--out``.
"""

from .._lazy import lazy_getattr

__all__ = ["SEED", "CITATION", "DOI", "Settings", "FULL", "QUICK", "collect_numbers", "Check", "CHECKS",
           "evaluate", "markdown"]

# the names load from their modules on first use: ``python -m segway_ocp.paper --help`` imports no CasADi
_LAZY = {"CHECKS": "claims", "Check": "claims", "evaluate": "claims", "FULL": "compute", "QUICK": "compute",
         "Settings": "compute", "collect_numbers": "compute", "markdown": "report", "CITATION": "seed",
         "DOI": "seed", "SEED": "seed"}


__getattr__ = lazy_getattr(__name__, _LAZY, globals())
