"""``python -m monocap``: the same command line as ``monocap``."""

from monocap.cli import entry

entry()
