"""The written train/score split of the bundled motion-capture clips (``data/mocap/split.json``)."""

import json
from dataclasses import dataclass
from pathlib import Path

from monocap.errors import FormatError

#: The repository's data folder (bundled sample video, motion capture).
DATA_DIR = Path(__file__).resolve().parents[3] / "data"
MOCAP_DIR = DATA_DIR / "mocap" / "cmu"
SPLIT_FILE = DATA_DIR / "mocap" / "split.json"


@dataclass(frozen=True)
class MocapSplit:
    """Clip names (file stems in ``MOCAP_DIR``): ``train`` may train priors, ``score`` only evaluates."""

    train: tuple[str, ...]
    score: tuple[str, ...]

    def paths(self, which: str) -> list[Path]:
        return [MOCAP_DIR / f"{name}.bvh" for name in getattr(self, which)]


def load_split(path: Path = SPLIT_FILE) -> MocapSplit:
    """Read the split; raises :class:`FormatError` if it is missing, malformed or the sets overlap."""
    try:
        data = json.loads(path.read_text())
        split = MocapSplit(train=tuple(data["train"]), score=tuple(data["score"]))
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as err:
        raise FormatError(f"{path}: cannot read the mocap split: {err}") from err
    overlap = set(split.train) & set(split.score)
    if overlap:
        raise FormatError(f"{path}: clips in both train and score: {sorted(overlap)}")
    return split
