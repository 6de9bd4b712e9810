"""``python -m monocap``: the same command line as ``monocap``."""

import sys

from monocap.cli import main

sys.exit(main())
