"""``python -m plant.cli``: the ``vsplant`` command (what the tests and subprocesses run)."""

import sys

from plant.cli import main

sys.exit(main())
