"""``python -m coordinator`` is ``formup``."""

import sys

from coordinator.cli import main

sys.exit(main())
