"""Where monocap keeps its caches. Nothing here is hard-coded to a machine."""

import os
from pathlib import Path

CACHE_ENV = "MONOCAP_CACHE_DIR"


def cache_dir() -> Path:
    """The project cache folder: ``$MONOCAP_CACHE_DIR``, else ``$XDG_CACHE_HOME/monocap``, else
    ``~/.cache/monocap``. Read at call time, so the variable can move it at any moment."""
    explicit = os.environ.get(CACHE_ENV)
    if explicit:
        return Path(explicit).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "monocap"


def dir_size_bytes(path: Path) -> int:
    """Total size of the regular files under ``path`` (0 when it does not exist)."""
    if not path.exists():
        return 0
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
