"""``python -m vehiclesim``: see :mod:`vehiclesim.cli`."""

import sys

from vehiclesim.cli import main

sys.exit(main())
