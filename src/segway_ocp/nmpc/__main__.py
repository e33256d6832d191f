"""``python -m segway_ocp.nmpc``: runs ``segway_ocp.cli.nmpc.main``."""

import sys

from segway_ocp.cli.nmpc import main

sys.exit(main())
