"""The seed paper's Figs. 3-10 recomputed from segway_ocp's model, and its claims judged against them.

- ``seed``: the paper's citation and its published numbers (one table, :data:`SEED`).
- ``compute``: the runs and numbers, on any problem (``paper`` by default: the seed's vehicle and road table).
- ``claims``: the claims as a table of small checks, each deciding its verdict from its own numbers.
- ``report``: REPORT.md and the JSON record.

Figures are drawn by ``segway_ocp.plots.paper``; the job (``python -m segway_ocp.paper``, flags ``--problem --out
--quick --seed --json``) is ``segway_ocp.cli.paper.main``, which writes everything into ``--out``.
"""

from .claims import CHECKS, Check, evaluate
from .compute import FULL, QUICK, Settings, collect_numbers
from .report import markdown
from .seed import CITATION, DOI, SEED

__all__ = ["SEED", "CITATION", "DOI", "Settings", "FULL", "QUICK", "collect_numbers", "Check", "CHECKS",
           "evaluate", "markdown"]
