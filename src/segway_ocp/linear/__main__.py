"""``python -m segway_ocp.linear``: runs ``segway_ocp.cli.linear.main``."""

import sys

from ..cli.linear import main

if __name__ == "__main__":
    sys.exit(main())
