"""``python -m segway_ocp.stability``: runs ``segway_ocp.cli.stability.main``."""

import sys

from ..cli.stability import main

if __name__ == "__main__":
    sys.exit(main())
