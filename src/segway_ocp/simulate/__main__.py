"""``python -m segway_ocp.simulate``: runs ``segway_ocp.cli.simulate.main``."""

import sys

from ..cli.simulate import main

if __name__ == "__main__":
    sys.exit(main())
