"""``python -m segway_ocp.lqr``: runs ``segway_ocp.cli.lqr.main``."""

import sys

from ..cli.lqr import main

if __name__ == "__main__":
    sys.exit(main())
