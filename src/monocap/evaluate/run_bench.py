"""`monocap bench run`: the wall clock of the whole `monocap run` command, stage by stage, as users live it.

Each run is a fresh process (``python -m monocap run VIDEO --out DIR``: the interpreter's start, the imports,
the body model's load, every stage, every output), timed from outside; its peak memory is the child's
``ru_maxrss`` (``os.wait4``), its stage times its own ``timings.json``. One decoding pass of the video (the
frames only, as the stages decode them) is timed in this process, to say what decoding alone costs.
``compare``: the folder of another monocap checkout, whose ``src`` runs in the same interpreter, alternated
with this one run by run, since this machine's speed drifts by tens of percent from minute to minute; a
checkout older than ``timings.json`` gives its wall time and memory only.
"""

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from monocap.errors import MonocapError


@dataclass(frozen=True)
class RunSample:
    """One timed `monocap run`: which code (``this`` or the compared folder), wall seconds, peak resident
    memory (MiB) and the run's own ``timings.json`` (None for code that does not write it)."""

    code: str
    wall_s: float
    peak_mib: float
    timings: dict | None

    def as_dict(self) -> dict:
        return {"code": self.code, "wall_s": round(self.wall_s, 2), "peak_mib": round(self.peak_mib, 1),
                "timings": self.timings}  # fmt: skip


def time_run(video: Path, out: Path, args: tuple[str, ...] = (), source: Path | None = None) -> RunSample:
    """Run ``monocap run VIDEO --out OUT ARGS`` as a child process (``source``: a checkout whose ``src`` is
    imported instead of this monocap); raises :class:`MonocapError` with its stderr's end when it fails."""
    env = dict(os.environ)
    if source is not None:
        env["PYTHONPATH"] = str(Path(source).resolve() / "src") + os.pathsep + env.get("PYTHONPATH", "")
    command = [sys.executable, "-m", "monocap", "run", str(video), "--out", str(out), *args]
    with tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        child = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - start
        child.returncode = os.waitstatus_to_exitcode(status)
        if child.returncode != 0:
            err.seek(0)
            tail = err.read().decode("utf-8", "replace")[-2000:]
            raise MonocapError(f"`{' '.join(command)}` failed (exit {child.returncode}):\n{tail}")
    timings_file = out / "timings.json"
    timings = json.loads(timings_file.read_text()) if timings_file.is_file() else None
    return RunSample("this" if source is None else str(source), wall, usage.ru_maxrss / 1024, timings)


def decode_seconds(video: Path) -> tuple[float, int]:
    """(seconds, frames) of one pass decoding ``video``'s frames to RGB arrays, as every stage reads them."""
    from monocap.video import iter_frames, open_video

    v = open_video(video)
    start = time.perf_counter()
    count = sum(1 for _ in iter_frames(v))
    return time.perf_counter() - start, count


def _summary(samples: list[RunSample], frames: int) -> dict:
    walls = [s.wall_s for s in samples]
    wall = statistics.median(walls)
    summary = {
        "runs": len(samples),
        "wall_s_median": round(wall, 2),
        "wall_s": [round(w, 2) for w in walls],
        "frames_per_s": round(frames / wall, 2),
        "peak_mib_max": round(max(s.peak_mib for s in samples), 1),
    }
    timed = [s.timings for s in samples if s.timings]
    if timed:
        stages = {name for t in timed for name in t["stages_s"]}
        summary["stages_s_median"] = {
            name: round(statistics.median(t["stages_s"].get(name, 0.0) for t in timed), 2)
            for name in timed[0]["stages_s"]
            if name in stages
        }
        ups = [t["start_up_s"] for t in timed if t.get("start_up_s") is not None]
        summary["start_up_s_median"] = round(statistics.median(ups), 2) if ups else None
        summary["load_s_median"] = round(statistics.median(t["load_s"] for t in timed), 2)
    return summary


def benchmark_run(video: Path, out: Path, repeat: int = 1, args: tuple[str, ...] = (),
                  compare: Path | None = None) -> dict:  # fmt: skip
    """Time ``repeat`` runs of this monocap on ``video`` (each with ``args``), alternated with as many of the
    checkout ``compare`` when given; the runs' outputs go to ``out/this/`` (and ``out/compare/``). Returns the
    report: every sample, the medians per code, the decode pass, and the ratio of the medians."""
    video = Path(video)
    if not video.exists():
        raise MonocapError(f"{video}: no such video")
    if repeat < 1:
        raise MonocapError(f"repeat must be at least 1, got {repeat}")
    if compare is not None and not (Path(compare) / "src" / "monocap").is_dir():
        raise MonocapError(f"{compare}: not a monocap checkout (no src/monocap in it)")
    decode, frames = decode_seconds(video)
    samples: dict[str, list[RunSample]] = {"this": [], "compare": []}
    for _ in range(repeat):
        samples["this"].append(time_run(video, out / "this", args))
        if compare is not None:
            samples["compare"].append(time_run(video, out / "compare", args, Path(compare)))
    report = {
        "video": str(video),
        "frames": frames,
        "args": list(args),
        "cpus": os.cpu_count(),
        "decode_s": round(decode, 2),
        "decode_frames_per_s": round(frames / decode, 1) if decode > 0 else None,
        "this": _summary(samples["this"], frames),
        "samples": [s.as_dict() for s in samples["this"] + samples["compare"]],
    }
    if compare is not None:
        report["compare"] = {"code": str(compare), **_summary(samples["compare"], frames)}
        report["speed_up"] = round(report["compare"]["wall_s_median"] / report["this"]["wall_s_median"], 2)
    return report
