"""`monocap bench batch`: the throughput of `monocap batch` on the same clips with 1 and 2 local workers and
with a local Ray cluster of 2 workers.

Each setup runs the whole batch afresh (``force``) into its own folder, in this process as `monocap batch`
would; figures: the wall time, frames of input video per second, videos per hour, the mean time per input in
its worker, the peak memory of a worker, and Ray's overhead against the local pool of as many workers.
The clips default to the first ``count`` sequences of the synthetic static suite (rendered when missing).
Ray starts servers: run the command in a network namespace with loopback only (see the README).
"""

import json
import shutil
import time
from pathlib import Path

from monocap.errors import MonocapError

SETUPS = (("local", 1), ("local", 2), ("ray", 2))


def bench_clips(synth_dir: Path, count: int, seed: int = 0) -> list[Path]:
    """The first ``count`` sequences' videos of the static suite under ``synth_dir`` (rendered if missing)."""
    from monocap.synth.suites import render_suite

    suite = Path(synth_dir) / "static"
    if not (suite / "suite.json").is_file():
        render_suite("static", seed, Path(synth_dir), progress=True)
    clips = sorted(suite.glob("*/frames.mp4"))[:count]
    if len(clips) < count:
        raise MonocapError(f"{suite}: {len(clips)} sequences, {count} wanted")
    return clips


def benchmark_batch(clips: list[Path], out: Path, config=None, setups=SETUPS) -> dict:
    """Run the batch of ``clips`` once per (engine, workers) of ``setups``; returns the figures (JSON-ready)."""
    from monocap.batch import BatchOptions, run_batch

    out = Path(out)
    inputs = out / "clips"  # one folder of links, so every setup names its inputs alike
    shutil.rmtree(inputs, ignore_errors=True)
    inputs.mkdir(parents=True)
    for clip in clips:
        (inputs / f"{clip.parent.name}.mp4").symlink_to(clip.resolve())
    rows = []
    for engine, workers in setups:
        folder = out / f"{engine}{workers}"
        t0 = time.perf_counter()
        result = run_batch([inputs], folder, config, BatchOptions(engine, workers, force=True, progress=False))
        wall = time.perf_counter() - t0
        if result.failed:
            raise MonocapError(f"{engine} x{workers}: {len(result.failed)} inputs failed: {result.failed[0].error}")
        frames = sum(r.frames for r in result.results)
        rows.append({
            "engine": engine,
            "workers": workers,
            "wall_s": round(wall, 1),
            "frames": frames,
            "frames_per_s": round(frames / wall, 2),
            "videos_per_hour": round(3600 * len(clips) / wall, 1),
            "mean_input_s": round(sum(r.seconds for r in result.results) / len(clips), 1),
            "peak_worker_mib": max(r.peak_rss_mb or 0 for r in result.results),
        })  # fmt: skip
    report = {"clips": [str(c) for c in clips], "setups": rows}
    by = {(r["engine"], r["workers"]): r for r in rows}
    for (engine, workers), row in by.items():
        local = by.get(("local", workers))
        if engine == "ray" and local is not None:
            report[f"ray_overhead_{workers}_workers"] = round(row["wall_s"] / local["wall_s"] - 1, 3)
    if ("local", 1) in by and ("local", 2) in by:
        report["speedup_2_workers"] = round(by[("local", 1)]["wall_s"] / by[("local", 2)]["wall_s"], 2)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    return report
