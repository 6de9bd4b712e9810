"""``monocap batch``: many inputs, each run as ``monocap run`` would into its own folder, on an engine
(:mod:`monocap.batch.engine`), resumable, one failure never stopping the rest.

Before anything runs, an input whose folder holds a finished run of it with the same options, every output
whole (:func:`monocap.ledger.finished_run`), is skipped (unless ``force``); the others go to the engine, where
each resumes what an earlier, interrupted attempt finished. ``DIR/batch.json`` and ``DIR/batch.html`` say
what became of every input (rewritten as inputs end, at most every :data:`RECORD_EVERY_S` seconds, and at
the end).
"""

import html
import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from monocap.batch.engine import ATTEMPT_FILE, ENGINES, JobResult, require_ray, run_local, run_ray
from monocap.batch.inputs import Job, plan_jobs
from monocap.errors import MonocapError

FORMAT = "monocap.batch"
#: ``batch.json`` and ``batch.html`` are rewritten at most this often while a batch runs, and at its end.
RECORD_EVERY_S = 2.0


@dataclass(frozen=True)
class BatchOptions:
    """engine: ``local`` or ``ray``; workers: jobs at a time (a local cluster's size, for Ray); retries: more
    attempts for a job whose worker dies; threads: CPU threads per job (default: the machine's CPUs over the
    workers); address: a running Ray cluster (``auto``, ``HOST:PORT``, ``ray://...``), none starts a local
    one; memory_gb: a Ray task's memory request; force: redo finished inputs too; progress: the progress bar."""

    engine: str = "local"
    workers: int = 1
    retries: int = 1
    threads: int | None = None
    address: str | None = None
    memory_gb: float = 2.0
    force: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise MonocapError(f"engine must be one of {', '.join(ENGINES)}, got {self.engine!r}")
        if self.workers < 1 or self.retries < 0 or (self.threads is not None and self.threads < 1):
            raise MonocapError(f"workers and threads must be >= 1 and retries >= 0 ({self})")
        if self.address and self.engine != "ray":
            raise MonocapError("--address names a Ray cluster: give --engine ray too")
        if self.memory_gb <= 0:
            raise MonocapError(f"memory_gb must be positive, got {self.memory_gb}")


@dataclass(frozen=True)
class BatchResult:
    """Every input's :class:`JobResult` in the inputs' order, the wall time, and where the records are."""

    results: tuple[JobResult, ...]
    seconds: float
    record: Path
    page: Path

    @property
    def failed(self) -> list[JobResult]:
        return [r for r in self.results if r.status == "failed"]


def _skipped(job: Job, state: dict) -> JobResult:
    try:
        timings = json.loads((job.out / "timings.json").read_text())
    except (OSError, json.JSONDecodeError):
        timings = {}
    stages = {s["name"]: s["seconds"] for s in state.get("stages", [])}
    return JobResult(job.name, str(job.source), str(job.out), "skipped", frames=int(timings.get("frames", 0)),
                     stages_s=stages, reused=tuple(stages))  # fmt: skip


def summary(results: list[JobResult], seconds: float) -> dict:
    """Counts, and the throughput of the inputs run now (frames per second of input video, videos per hour)."""
    ran = [r for r in results if r.status == "done"]
    frames = sum(r.frames for r in ran)
    return {
        "inputs": len(results),
        "done": len(ran),
        "skipped": sum(r.status == "skipped" for r in results),
        "failed": sum(r.status == "failed" for r in results),
        "frames_run": frames,
        "seconds": round(seconds, 2),
        "frames_per_s": round(frames / seconds, 2) if seconds > 0 and ran else None,
        "videos_per_hour": round(3600 * len(ran) / seconds, 1) if seconds > 0 and ran else None,
        "peak_rss_mb_per_worker": max((r.peak_rss_mb for r in results if r.peak_rss_mb), default=None),
    }


def write_records(out: Path, options: BatchOptions, results: list[JobResult | None], jobs, seconds) -> Path:
    """``batch.json`` and ``batch.html`` (atomically); a job not finished yet is listed as ``pending``."""
    from monocap.types import atomic_write

    rows = [r if r is not None else JobResult(j.name, str(j.source), str(j.out), "pending")
            for j, r in zip(jobs, results, strict=True)]  # fmt: skip
    record = {
        "format": FORMAT,
        "version": 1,
        "engine": options.engine,
        "workers": options.workers,
        "summary": summary([r for r in rows if r.status != "pending"], seconds),
        "inputs": [{**asdict(r), "report": _report(out, r)} for r in rows],
    }
    path = out / "batch.json"
    atomic_write(path, lambda tmp: tmp.write_text(json.dumps(record, indent=2) + "\n"))
    atomic_write(out / "batch.html", lambda tmp: tmp.write_text(_page(record)))
    return path


def _report(out: Path, result: JobResult) -> str | None:
    report = Path(result.out) / "report.html"
    if result.status in ("done", "skipped") and report.is_file():
        return os.path.relpath(report, out)
    return None


def _page(record: dict) -> str:
    s = record["summary"]
    head = (
        f"{s['inputs']} inputs: {s['done']} done, {s['skipped']} skipped (finished before), {s['failed']} failed; "
        f"{s['frames_run']} frames run in {s['seconds']} s"
        + (f" ({s['frames_per_s']} frames/s, {s['videos_per_hour']} videos/hour)" if s["frames_per_s"] else "")
        + f"; engine {record['engine']}, {record['workers']} workers"
    )
    rows = []
    for r in record["inputs"]:
        name = html.escape(r["name"])
        link = f'<a href="{html.escape(r["report"])}">{name}</a>' if r["report"] else name
        stages = ", ".join(f"{k} {v:.1f}" for k, v in r["stages_s"].items())
        error = html.escape(r["error"] or "")
        rows.append(
            f'<tr class="{r["status"]}"><td>{link}</td><td>{r["status"]}</td><td>{r["attempt"]}</td>'
            f"<td>{r['frames']}</td><td>{r['seconds']:.1f}</td><td>{html.escape(stages)}</td>"
            f"<td>{html.escape(r['source'])}</td><td>{error}</td></tr>"
        )
    return (
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>monocap batch</title><style>"
        "body{font-family:sans-serif;margin:1.5em}table{border-collapse:collapse}td,th{border:1px solid #ccc;"
        "padding:3px 8px;text-align:left;vertical-align:top}.failed{background:#fdd}.skipped{color:#666}"
        ".pending{color:#999}</style></head><body><h1>monocap batch</h1>"
        f"<p id='summary'>{html.escape(head)}</p><table id='inputs'><tr><th>input</th><th>status</th>"
        "<th>attempts</th><th>frames</th><th>seconds</th><th>seconds per stage</th><th>source</th><th>error</th>"
        f"</tr>{''.join(rows)}</table></body></html>\n"
    )


class _Progress:
    """The progress bar on stderr: inputs done, frames per second of the runs, time left."""

    def __init__(self, total: int, enabled: bool) -> None:
        from tqdm import tqdm

        form = "{l_bar}{bar}| {n_fmt}/{total_fmt} inputs [{elapsed}<{remaining}{postfix}]"
        self.bar = tqdm(total=total, file=sys.stderr, disable=None if enabled and total else True, bar_format=form)
        self.started, self.frames = time.perf_counter(), 0

    def update(self, result: JobResult) -> None:
        self.frames += result.frames if result.status == "done" else 0
        self.bar.set_postfix_str(f"{self.frames / max(time.perf_counter() - self.started, 1e-9):.1f} frames/s")
        self.bar.update(1)

    def write(self, line: str) -> None:
        self.bar.write(line, file=sys.stderr)

    def close(self) -> None:
        self.bar.close()


def run_batch(inputs, out: Path, config=None, options: BatchOptions | None = None) -> BatchResult:
    """Run every input of ``inputs`` (:func:`monocap.batch.inputs.plan_jobs`) with ``config`` (a RunConfig)
    into ``out/NAME/``; see the module docstring. Returns every input's result; raises for bad arguments
    (no inputs, an unknown engine, Ray missing) before anything runs, never for one input's failure."""
    from monocap.detect.people import require_detector
    from monocap.ledger import STATE_FILE, finished_run, run_key
    from monocap.pipeline import RunConfig

    options = options or BatchOptions()
    config = config or RunConfig()
    require_detector()
    if options.engine == "ray":
        require_ray()
    out = Path(out).resolve()
    jobs = [Job(j.source.absolute(), j.name, j.out) for j in plan_jobs(inputs, out)]
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    results: list[JobResult | None] = [None] * len(jobs)
    index = {job.name: i for i, job in enumerate(jobs)}
    todo = []
    for i, job in enumerate(jobs):
        state = None if options.force else finished_run(job.out, run_key(job.source, config))
        if state is not None:
            results[i] = _skipped(job, state)
        else:
            (job.out / ATTEMPT_FILE).unlink(missing_ok=True)
            if options.force:  # nothing of an earlier run is taken; a retry still resumes its own attempt
                (job.out / STATE_FILE).unlink(missing_ok=True)
            todo.append(job)
    threads = options.threads or max(1, (os.cpu_count() or 1) // options.workers)
    progress = _Progress(len(todo), options.progress)
    if len(todo) < len(jobs):
        progress.write(f"skipping {len(jobs) - len(todo)} of {len(jobs)} inputs finished before (--force redoes them)")
    write_records(out, options, results, jobs, 0.0)
    last_write = time.perf_counter()

    def report(job: Job, result: JobResult) -> None:
        nonlocal last_write
        results[index[job.name]] = result
        if result.status == "failed":
            progress.write(f"{job.name}: error: {result.error}")
        else:
            progress.write(f"{job.name}: done, {result.frames} frames in {result.seconds:.1f} s")
        progress.update(result)
        now = time.perf_counter()
        if now - last_write >= RECORD_EVERY_S:  # a large batch does not rewrite its record per input
            write_records(out, options, results, jobs, now - started)
            last_write = now

    try:
        if todo and options.engine == "ray":
            run_ray(todo, config, options.workers, options.retries, threads, report, options.address,
                    options.memory_gb)  # fmt: skip
        elif todo:
            run_local(todo, config, options.workers, options.retries, threads, report)
    finally:
        progress.close()
    seconds = time.perf_counter() - started
    record = write_records(out, options, results, jobs, seconds)
    return BatchResult(tuple(results), seconds, record, out / "batch.html")
