"""Many inputs at once (``monocap batch``): :mod:`.inputs` finds them and names their folders,
:mod:`.engine` runs them (local processes or Ray tasks), :mod:`.run` composes the two, skips what finished
and writes ``batch.json`` / ``batch.html``."""

from monocap.batch.run import BatchOptions, BatchResult, run_batch

__all__ = ["BatchOptions", "BatchResult", "run_batch"]
