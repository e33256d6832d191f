"""``python -m segway_ocp.paper``: the seed paper's figures and REPORT.md (``segway_ocp.cli.paper.main``)."""

import sys

from ..cli.paper import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
