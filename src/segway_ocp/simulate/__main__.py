"""``python -m segway_ocp.simulate``: the command line (``segway_ocp.cli.simulate``)."""

import sys

from ..cli.simulate import main

sys.exit(main())
