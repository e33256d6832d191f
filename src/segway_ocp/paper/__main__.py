"""``python -m segway_ocp.paper``: runs ``segway_ocp.cli.paper.main``."""

import sys

from ..cli.paper import main

if __name__ == "__main__":
    sys.exit(main())
