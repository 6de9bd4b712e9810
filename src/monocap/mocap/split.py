"""The written train/score split of the motion-capture clips (``monocap/data/mocap/split.json``).

The split file and the ``score`` clips are shipped with the package (``monocap/data/mocap/score/``): the
built-in synthetic suites draw their motions from them. The ``train`` clips are development data, never in the
installed package: whatever trains a prior is given the folders that hold them (default :data:`TRAIN_DIRS`,
relative to a clone's root: its ``data/mocap/train/`` and the CMU clips on Character Creator's rig beside the
clone, ``../shared/data/mocap/cmu_cc/``). A clip ``NAME`` is the file ``NAME.bvh`` or ``NAME.bvh.xz`` in the first
folder that has one; names are unique across the folders.
"""

import json
from dataclasses import dataclass, field
from pathlib import Path

from monocap.errors import FormatError, MissingDataError
from monocap.paths import packaged

#: Where the train clips are, relative to a clone's root (the default of ``monocap train-prior --clips``).
TRAIN_DIRS = (Path("data/mocap/train"), Path("../shared/data/mocap/cmu_cc"))


def split_file() -> Path:
    """The shipped split file."""
    return packaged("mocap", "split.json")


def score_dir() -> Path:
    """The shipped folder of score clips."""
    return packaged("mocap", "score")


@dataclass(frozen=True)
class MocapSplit:
    """Clip names (BVH file stems): ``train`` may train priors, ``score`` only evaluates, ``excluded`` neither
    (clip -> why: another conversion of a train clip, say); ``notes``: what a reader of a clip's figures should
    know (a score clip close to a train clip, say), by clip name."""

    train: tuple[str, ...]
    score: tuple[str, ...]
    notes: dict[str, str] = field(default_factory=dict)
    excluded: dict[str, str] = field(default_factory=dict)

    def score_paths(self) -> list[Path]:
        """The score clips, shipped with the package."""
        return clip_paths(self.score, (score_dir(),), "score clips (reinstall monocap)")

    def train_paths(self, folders: Path | tuple[Path, ...] = TRAIN_DIRS) -> list[Path]:
        """The train clips, found in ``folders`` (one folder or several); raises :class:`MissingDataError`
        naming the folders searched and the clips not there."""
        folders = (folders,) if isinstance(folders, (str, Path)) else tuple(folders)
        return clip_paths(
            self.train,
            tuple(Path(f) for f in folders),
            "train clips: development data, not part of the installed package; run from a clone's root or give "
            "the folders that hold them",
        )


def clip_name(path: str | Path) -> str:
    """A clip file's name in the split: ``NAME`` of ``NAME.bvh`` or ``NAME.bvh.xz``."""
    return Path(path).name.removesuffix(".xz").removesuffix(".bvh")


def clip_paths(names: tuple[str, ...], folders: tuple[Path, ...], what: str) -> list[Path]:
    """Each name's ``NAME.bvh`` or ``NAME.bvh.xz`` in the first of ``folders`` that has one."""
    paths, missing = [], []
    for name in names:
        candidates = [f / f"{name}{ext}" for f in folders for ext in (".bvh", ".bvh.xz")]
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            missing.append(name)
        else:
            paths.append(found)
    if missing:
        searched = ", ".join(str(f) for f in folders)
        raise MissingDataError(f"{', '.join(missing)} not found in {searched} ({what})")
    return paths


def load_split(path: Path | None = None) -> MocapSplit:
    """Read the split (default: the shipped one); raises :class:`FormatError` if it is missing, malformed or the
    sets overlap."""
    path = split_file() if path is None else Path(path)
    try:
        data = json.loads(path.read_text())
        split = MocapSplit(
            train=tuple(data["train"]),
            score=tuple(data["score"]),
            notes=dict(data.get("notes", {})),
            excluded=dict(data.get("excluded", {})),
        )
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise FormatError(f"{path}: cannot read the mocap split: {err}") from err
    for a, b in (("train", "score"), ("train", "excluded"), ("score", "excluded")):
        overlap = set(getattr(split, a)) & set(getattr(split, b))
        if overlap:
            raise FormatError(f"{path}: clips in both {a} and {b}: {sorted(overlap)}")
    trials = {}
    for name in split.train:
        trials.setdefault(cmu_trial(name), name)
    same = [(n, trials[cmu_trial(n)]) for n in split.score if cmu_trial(n) in trials]
    if same:
        raise FormatError(f"{path}: score clips of the same CMU trial as a train clip: {same}")
    return split


def cmu_trial(name: str) -> tuple[int, int] | str:
    """A clip name ``SUBJECT_TRIAL`` (``01_01``, ``001_01``: the same CMU trial in two conversions) -> (subject,
    trial); any other name is its own key."""
    subject, _, trial = name.partition("_")
    return (int(subject), int(trial)) if subject.isdigit() and trial.isdigit() else name
