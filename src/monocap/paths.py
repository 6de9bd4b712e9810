"""Where monocap finds its files: the data shipped inside the package, and its caches. Nothing here is
hard-coded to a machine, and nothing reads the source tree: the packaged data is found with
:mod:`importlib.resources`, so an installed wheel and an editable clone find the same files.

What is packaged (``monocap/data/``, declared as package data in ``pyproject.toml``; the licences are in
``monocap/data/LICENSES.md``):

- ``priors/anny_gmm8.npz``: the trained pose prior for Anny (:func:`monocap.priors.gmm.default_prior_path`);
- ``sample/taiji.mp4``: the sample video ``monocap demo`` runs on (:func:`sample_video`);
- ``mocap/split.json`` and ``mocap/score/*.bvh``: the written train/score split and the score clips the
  built-in synthetic suites use (:mod:`monocap.mocap.split`).

The train clips are development data, out of the wheel: a clone's ``data/mocap/train/`` and the clips beside
the clone in ``../shared`` (:data:`monocap.mocap.split.TRAIN_DIRS`).
"""

import os
from importlib.resources import files
from pathlib import Path

from monocap.errors import MissingDataError

CACHE_ENV = "MONOCAP_CACHE_DIR"


def packaged(*parts: str) -> Path:
    """The path of a file or folder shipped in ``monocap/data/`` (``packaged("sample", "taiji.mp4")``).

    Raises :class:`MissingDataError` when it is not there, or when monocap is imported from an archive (a zip)
    rather than installed as files."""
    root = files("monocap") / "data"
    if not isinstance(root, Path):
        raise MissingDataError(f"monocap's data is not on the file system ({root!r}): install monocap as files")
    path = root.joinpath(*parts)
    if not path.exists():
        raise MissingDataError(f"{path}: missing from the monocap installation (reinstall monocap)")
    return path


def sample_video() -> Path:
    """The sample video shipped with the package (``monocap demo`` with no argument runs on it)."""
    return packaged("sample", "taiji.mp4")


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
