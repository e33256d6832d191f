"""``python -m segway_ocp.nmpc``: runs ``segway_ocp.cli.nmpc.main``."""

import sys

from ..cli.nmpc import main

if __name__ == "__main__":
    sys.exit(main())
