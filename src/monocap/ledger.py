"""What a run has finished, so that a run started again (``monocap run --resume``, ``monocap batch``) redoes
only what is not done: ``run_state.json`` in the run's folder.

The ledger names the run by a *key*: monocap's version, the input's identity (its resolved path, and its size
and modification time, or those of every image of an image folder) and the run's options. A stage is
recorded once it returns, with the files it wrote or rewrote (path relative to the folder, size, modification
time), the seconds it took, the notes it gave the user and a small ``memo`` (what the stages after it need of
it that no file holds). A file that a later stage rewrites passes to that stage.

On a new start with the same key, each stage in order is taken as done when every file it recorded is still
there with the same size and time, and every record among them (``.npz`` with its ``.json`` sidecar) holds
the arrays its sidecar lists (:func:`monocap.types.verify_record`); the first stage that is not done and every
stage after it are redone. Another key (another input, other options, another monocap) redoes everything.
``complete`` is set when the run's last output is written; the file itself is written atomically after every
stage.
"""

import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from monocap.types import verify_record

STATE_FILE = "run_state.json"
FORMAT = "monocap.run_state"
#: Files of the folder that are about the run, not a stage's output.
_OWN = (STATE_FILE, "timings.json")


@dataclass(frozen=True)
class StageRecord:
    """A finished stage: files {relative path: [size, mtime_ns]}, seconds, notes, memo (JSON values)."""

    name: str
    files: dict[str, list[int]]
    seconds: float
    notes: tuple[str, ...] = ()
    memo: dict[str, Any] = field(default_factory=dict)


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (frozenset, set)):
        return sorted(_jsonable(v) for v in value)
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value.resolve())
    return value


def input_identity(path: str | Path) -> dict[str, Any]:
    """What names an input's content without reading it: the resolved path and its size and modification
    time (an image folder: a digest of every entry's name, size and time)."""
    p = Path(path).resolve()
    if p.is_dir():
        digest = hashlib.sha1()
        for entry in sorted(p.iterdir()):
            if entry.is_file():
                st = entry.stat()
                digest.update(f"{entry.name}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
        return {"path": str(p), "entries": digest.hexdigest()}
    st = p.stat()
    return {"path": str(p), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def run_key(video: str | Path, config: Any) -> str:
    """The ledger's key of a run of ``video`` with ``config`` (a dataclass, e.g. ``RunConfig``)."""
    from monocap import __version__

    text = json.dumps(
        {"monocap": __version__, "input": input_identity(video), "config": _jsonable(config)}, sort_keys=True
    )
    return hashlib.sha1(text.encode()).hexdigest()


def snapshot(folder: Path) -> dict[str, list[int]]:
    """{relative path: [size, mtime_ns]} of every file under ``folder`` but the ledger's own and hidden or
    temporary files."""
    found = {}
    if not folder.is_dir():
        return found
    for root, dirs, files in os.walk(folder):
        dirs[:] = [d for d in dirs if not d.startswith(".")]
        for name in files:
            if name.startswith(".") or name.endswith(".tmp"):
                continue
            path = Path(root) / name
            rel = path.relative_to(folder).as_posix()
            if rel in _OWN:
                continue
            st = path.stat()
            found[rel] = [st.st_size, st.st_mtime_ns]
    return found


def stage_problem(folder: Path, record: StageRecord) -> str | None:
    """Why the stage's outputs are not whole (a file missing, changed or a record short of its arrays), or
    None when they are."""
    for rel, (size, mtime_ns) in record.files.items():
        path = folder / rel
        try:
            st = path.stat()
        except OSError:
            return f"{rel} is missing"
        if st.st_size != size or st.st_mtime_ns != mtime_ns:
            return f"{rel} changed since the stage wrote it"
        if rel.endswith(".npz") and (folder / rel).with_suffix(".json").is_file():
            problem = verify_record(path)
            if problem is not None:
                return problem
    return None


class Ledger:
    """The run's ``run_state.json``: read on a start with ``resume``, written after every stage.

    ``done(name)`` is the previous run's record of the stage when it and every stage before it are whole
    (else None, and so for every stage after); ``record(...)`` adds a stage that ran now."""

    def __init__(self, folder: Path, key: str, resume: bool) -> None:
        self.folder, self.key = Path(folder), key
        self.stages: list[StageRecord] = []
        self._previous: dict[str, StageRecord] = {}
        self._reusing = resume
        self.redo_reason: str | None = None
        if resume:
            state = read_state(self.folder)
            if state is None:
                self._reusing = False
            elif state.get("key") != key:
                self._reusing = False
                self.redo_reason = "the input or the options changed"
            else:
                self._previous = {s.name: s for s in state_stages(state)}

    def done(self, name: str) -> StageRecord | None:
        if not self._reusing:
            return None
        record = self._previous.get(name)
        problem = "not finished" if record is None else stage_problem(self.folder, record)
        if problem is not None:
            self._reusing = False
            if record is not None:
                self.redo_reason = f"{name}: {problem}"
            return None
        self.stages.append(record)
        return record

    def record(self, name: str, before: dict[str, list[int]], seconds: float, notes=(), memo=None) -> None:
        after = snapshot(self.folder)
        files = {rel: stat for rel, stat in after.items() if before.get(rel) != stat}
        self._reusing = False  # every stage after one that ran is redone
        self.stages = [
            dataclasses.replace(s, files={rel: st for rel, st in s.files.items() if rel not in files})
            for s in self.stages
        ]
        self.stages.append(StageRecord(name, files, round(seconds, 3), tuple(notes), dict(memo or {})))
        self._write(complete=False)

    def finish(self) -> None:
        self._write(complete=True)

    def _write(self, complete: bool) -> None:
        from monocap.types import atomic_write

        state = {
            "format": FORMAT,
            "version": 1,
            "key": self.key,
            "complete": complete,
            "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "stages": [dataclasses.asdict(s) for s in self.stages],
        }
        atomic_write(self.folder / STATE_FILE, lambda tmp: tmp.write_text(json.dumps(state, indent=1) + "\n"))


def read_state(folder: Path) -> dict | None:
    """The folder's ``run_state.json`` as a dict, or None when absent or unreadable (then nothing is reused)."""
    try:
        state = json.loads((Path(folder) / STATE_FILE).read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return state if isinstance(state, dict) and state.get("format") == FORMAT else None


def state_stages(state: dict) -> list[StageRecord]:
    return [
        StageRecord(s["name"], dict(s["files"]), s["seconds"], tuple(s.get("notes", ())), s.get("memo", {}))
        for s in state.get("stages", [])
    ]


def finished_run(folder: Path, key: str) -> dict | None:
    """The state of a run in ``folder`` that finished with ``key`` and whose every stage's outputs are still
    whole, or None (not run, another key, not finished, or an output missing, changed or truncated)."""
    state = read_state(folder)
    if state is None or state.get("key") != key or not state.get("complete"):
        return None
    if any(stage_problem(Path(folder), s) is not None for s in state_stages(state)):
        return None
    return state
