"""The written train/score split of the motion-capture clips (``monocap/data/mocap/split.json``).

The split file and the ``score`` clips are shipped with the package (``monocap/data/mocap/score/NAME.bvh``):
the built-in synthetic suites draw their motions from them. The ``train`` clips are development data, kept in a
clone (``data/mocap/train/NAME.bvh``, :data:`TRAIN_DIR`) and never in the installed package; whatever trains a
prior is given their folder.
"""

import json
from dataclasses import dataclass, field
from pathlib import Path

from monocap.errors import FormatError, MissingDataError
from monocap.paths import packaged

#: Where the train clips are in a clone, relative to its root (the default of ``monocap train-prior --clips``).
TRAIN_DIR = Path("data/mocap/train")


def split_file() -> Path:
    """The shipped split file."""
    return packaged("mocap", "split.json")


def score_dir() -> Path:
    """The shipped folder of score clips."""
    return packaged("mocap", "score")


@dataclass(frozen=True)
class MocapSplit:
    """Clip names (BVH file stems): ``train`` may train priors, ``score`` only evaluates; ``notes``: what a
    reader of a clip's figures should know (a score clip close to a train clip, say), by clip name."""

    train: tuple[str, ...]
    score: tuple[str, ...]
    notes: dict[str, str] = field(default_factory=dict)

    def score_paths(self) -> list[Path]:
        """The score clips, shipped with the package."""
        return _clip_paths(self.score, score_dir(), "score clips (reinstall monocap)")

    def train_paths(self, folder: Path = TRAIN_DIR) -> list[Path]:
        """The train clips in ``folder``; raises :class:`MissingDataError` naming the ones not there."""
        return _clip_paths(
            self.train,
            Path(folder),
            "train clips: development data, not part of the installed package; run from a clone's root or give "
            "the folder that holds them",
        )


def _clip_paths(names: tuple[str, ...], folder: Path, what: str) -> list[Path]:
    paths = [folder / f"{name}.bvh" for name in names]
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        raise MissingDataError(f"{folder}: {', '.join(missing)} not found ({what})")
    return paths


def load_split(path: Path | None = None) -> MocapSplit:
    """Read the split (default: the shipped one); raises :class:`FormatError` if it is missing, malformed or the
    sets overlap."""
    path = split_file() if path is None else Path(path)
    try:
        data = json.loads(path.read_text())
        split = MocapSplit(train=tuple(data["train"]), score=tuple(data["score"]), notes=dict(data.get("notes", {})))
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as err:
        raise FormatError(f"{path}: cannot read the mocap split: {err}") from err
    overlap = set(split.train) & set(split.score)
    if overlap:
        raise FormatError(f"{path}: clips in both train and score: {sorted(overlap)}")
    return split
