"""What a batch runs: the inputs found from the user's arguments, each with its own output folder.

An argument is a video file (:data:`VIDEO_SUFFIXES`), one image, an image folder (a folder whose own files
include images: one input, its frames in natural order), a text file (``.txt``/``.list``: one path per line,
relative to the file's folder; blank lines and lines starting with ``#`` skipped), or a folder of any of these,
searched recursively: every video file in it is an input, and so is every folder under it that holds images.

Output folders are named stably from the paths: the input's path relative to the folder it was found in (its
file name for a direct argument), its suffix dropped, ``/`` written as ``__``, characters other than letters,
digits, ``.``, ``-`` and ``_`` as ``_``. Names that two inputs share take the suffix back (``take.mp4`` ->
``take_mp4``), and where that is not enough, eight hex digits of the input's resolved path.
"""

import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

from monocap.errors import MonocapError
from monocap.video import IMAGE_SUFFIXES

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv", ".ts", ".mts")
LIST_SUFFIXES = (".txt", ".list")


class InputError(MonocapError):
    """A batch argument that is missing or names no input."""


@dataclass(frozen=True)
class Job:
    """One input of a batch: source (a video file, image folder or image), name (its output folder's name) and
    out (that folder)."""

    source: Path
    name: str
    out: Path


def _holds_images(folder: Path) -> bool:
    return any(p.suffix.lower() in IMAGE_SUFFIXES and p.is_file() for p in folder.iterdir())


def _search(folder: Path, exclude: Path | None) -> list[tuple[Path, Path]]:
    """(input, the folder it was found in) for every input under ``folder``, in sorted order, leaving out the
    folder ``exclude`` (the batch's own outputs) and hidden folders."""
    found = []
    for root, dirs, files in os.walk(folder):
        here = Path(root)
        if exclude is not None and here.resolve().is_relative_to(exclude):
            dirs[:] = []
            continue
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        if any(Path(f).suffix.lower() in IMAGE_SUFFIXES for f in files):
            found.append((here, folder))
        found += [(here / f, folder) for f in sorted(files) if Path(f).suffix.lower() in VIDEO_SUFFIXES]
    return found


def _read_list(path: Path) -> list[tuple[Path, Path]]:
    found = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        entry = Path(line).expanduser()
        entry = entry if entry.is_absolute() else path.parent / entry
        if not entry.exists():
            raise InputError(f"{path}, line {number}: {line}: no such file or folder")
        found.append((entry, entry.parent))  # named by its own name, like a direct argument
    return found


def find_inputs(arguments: list[Path] | tuple[Path, ...], exclude: Path | None = None) -> list[tuple[Path, Path]]:
    """(input, the folder it is named relative to) for every input the arguments name, each input once, in
    the arguments' order; folders are searched leaving out ``exclude`` (the batch's output folder). Raises
    :class:`InputError` for a missing path or when nothing is found."""
    exclude = None if exclude is None else Path(exclude).resolve()
    if not arguments:
        raise InputError("no inputs given: name video files, image folders, folders of them or a list file")
    found: list[tuple[Path, Path]] = []
    for arg in map(Path, arguments):
        if not arg.exists():
            raise InputError(f"{arg}: no such file or folder")
        if arg.is_dir():
            found += [(arg, arg.parent)] if _holds_images(arg) else _search(arg, exclude)
        elif arg.suffix.lower() in LIST_SUFFIXES:
            found += _read_list(arg)
        elif arg.suffix.lower() in VIDEO_SUFFIXES + IMAGE_SUFFIXES:
            found.append((arg, arg.parent))
        else:
            raise InputError(
                f"{arg}: not a video ({', '.join(VIDEO_SUFFIXES)}), an image, a folder or a list file "
                f"({', '.join(LIST_SUFFIXES)})"
            )
    seen, unique = set(), []
    for source, base in found:
        key = source.resolve()
        if key not in seen:
            seen.add(key)
            unique.append((source, base))
    if not unique:
        raise InputError(f"no videos or image folders found in {', '.join(map(str, arguments))}")
    return unique


def _clean(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", text).strip(".") or "input"


def plan_jobs(arguments: list[Path] | tuple[Path, ...], out: Path) -> list[Job]:
    """The batch's jobs: every input of ``arguments`` (:func:`find_inputs`) with its output folder under
    ``out``, named as the module docstring says."""
    inputs = find_inputs(arguments, exclude=out)

    def relative(source: Path, base: Path) -> Path:
        try:  # as written, not resolved: a linked input is named by where the link is
            return Path(os.path.abspath(source)).relative_to(os.path.abspath(base))
        except ValueError:
            return Path(source.name)

    rel = [relative(s, b) for s, b in inputs]
    names = [_clean("__".join(r.with_suffix("").parts if r.suffix else r.parts)) for r in rel]
    for attempt in ("suffix", "hash"):
        counts: dict[str, int] = {}
        for name in names:
            counts[name] = counts.get(name, 0) + 1
        clashing = [i for i, name in enumerate(names) if counts[name] > 1]
        if not clashing:
            break
        for i in clashing:
            if attempt == "suffix":
                suffix = rel[i].suffix.lower().lstrip(".")
                names[i] = f"{names[i]}_{suffix}" if suffix else f"{names[i]}_folder"
            else:
                names[i] = f"{names[i]}-{hashlib.sha1(str(inputs[i][0].resolve()).encode()).hexdigest()[:8]}"
    return [Job(source, name, Path(out) / name) for (source, _), name in zip(inputs, names, strict=True)]
