"""Where a batch's jobs run: a pool of local processes, or Ray tasks on a cluster. Both run :func:`run_job`.

``local``: one single-process ``ProcessPoolExecutor`` (spawned, not forked) per worker, each reused from job to
job so that the body model loads once per worker. A worker that dies (killed, out of memory) breaks only its
own pool: the job it held is given again, up to ``retries`` times, to a fresh worker; the others go on.

``ray``: each job a Ray task with a CPU and a memory request (``num_cpus``, ``memory``) and ``max_retries``
(Ray gives the task again when its worker dies); ``address`` connects to a running cluster, none starts a
local one with ``workers * cpus`` CPUs. A task's failure inside the run is not an exception to Ray: it comes
back as a failed :class:`JobResult`, so one bad input is neither retried nor fatal.

Every path a job reads or writes is absolute, so a worker on another node finds them where the batch does:
inputs and outputs must lie on storage every node mounts at the same path.
"""

import functools
import json
import os
import socket
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from monocap.batch.inputs import Job
from monocap.errors import MonocapError

ENGINES = ("local", "ray")
#: Hidden in the job's folder (the run's ledger leaves hidden files alone): the attempt a worker is on, its pid.
ATTEMPT_FILE = ".batch_attempt.json"
#: The error of a failed job, with its traceback where it was not one of monocap's own errors.
ERROR_FILE = "error.txt"


@dataclass(frozen=True)
class JobResult:
    """What became of a job: status ``done``, ``skipped`` (finished before) or ``failed``; attempt: the worker
    attempts it took (0 when skipped); seconds: the run's time in the worker; frames; stages_s {stage:
    seconds}; reused: stages a resumed run took as done; error: the message ``monocap run`` prints; pid, host,
    peak_rss_mb: the worker and its peak memory so far."""

    name: str
    source: str
    out: str
    status: str
    attempt: int = 0
    seconds: float = 0.0
    frames: int = 0
    stages_s: dict[str, float] = field(default_factory=dict)
    reused: tuple[str, ...] = ()
    error: str | None = None
    pid: int | None = None
    host: str | None = None
    peak_rss_mb: float | None = None


def _peak_rss_mb() -> float:
    import resource

    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)  # Linux: KiB


@functools.lru_cache(maxsize=1)
def _body(choice):
    """The worker's (body model, prior) for ``choice`` (a BodyChoice), loaded once per worker process."""
    return choice.load()


def _next_attempt(out: Path) -> int:
    path = out / ATTEMPT_FILE
    try:
        attempt = int(json.loads(path.read_text())["attempt"]) + 1
    except (OSError, ValueError, KeyError, TypeError):
        attempt = 1
    out.mkdir(parents=True, exist_ok=True)
    record = {"attempt": attempt, "pid": os.getpid(), "host": socket.gethostname(), "started": time.time()}
    path.write_text(json.dumps(record) + "\n")
    return attempt


def run_job(job: Job, config, threads: int | None = None) -> JobResult:
    """Run one job in this process (a worker): ``monocap run`` of ``job.source`` into ``job.out`` with
    ``config`` (a RunConfig), resuming what an earlier attempt finished. Never raises for the run's own
    failures: they come back as a failed result, the message also in ``job.out/error.txt``."""
    from monocap.pipeline import run_video

    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    attempt = _next_attempt(job.out)
    base = {"name": job.name, "source": str(job.source), "out": str(job.out), "attempt": attempt,
            "pid": os.getpid(), "host": socket.gethostname()}  # fmt: skip
    (job.out / ERROR_FILE).unlink(missing_ok=True)
    t0 = time.perf_counter()
    try:
        result = run_video(job.source, job.out, config, resume=True, loaded=_body(config.body))
    except MonocapError as err:
        (job.out / ERROR_FILE).write_text(f"{err}\n")
        return JobResult(**base, status="failed", seconds=round(time.perf_counter() - t0, 3), error=str(err),
                         peak_rss_mb=_peak_rss_mb())  # fmt: skip
    except Exception as err:  # isolate the batch from any one input's unforeseen failure
        message = f"{type(err).__name__}: {err}"
        (job.out / ERROR_FILE).write_text(f"{message}\n\n{traceback.format_exc()}")
        return JobResult(**base, status="failed", seconds=round(time.perf_counter() - t0, 3), error=message,
                         peak_rss_mb=_peak_rss_mb())  # fmt: skip
    timings = json.loads((job.out / "timings.json").read_text())
    return JobResult(
        **base,
        status="done",
        seconds=round(time.perf_counter() - t0, 3),
        frames=int(timings["frames"]),
        stages_s={name: r.seconds for name, r in result.stages.items()},
        reused=tuple(name for name, r in result.stages.items() if r.reused),
        peak_rss_mb=_peak_rss_mb(),
    )


def crashed(job: Job, attempts: int, detail: str) -> JobResult:
    """The result of a job whose worker died on every attempt."""
    message = f"its worker died on each of {attempts} attempts ({detail}); see --retries"
    return JobResult(job.name, str(job.source), str(job.out), "failed", attempt=attempts, error=message)


def _init_worker(threads: int) -> None:
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[name] = str(threads)


def run_local(jobs: list[Job], config, workers: int, retries: int, threads: int, report: Callable) -> None:
    """Run ``jobs`` in ``workers`` local worker processes, calling ``report(job, JobResult)`` as each ends."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    context = multiprocessing.get_context("spawn")

    def pool() -> ProcessPoolExecutor:
        return ProcessPoolExecutor(1, mp_context=context, initializer=_init_worker, initargs=(threads,))

    pending, deaths = deque(jobs), {job.name: 0 for job in jobs}
    slots = [pool() for _ in range(max(1, min(workers, len(jobs))))]
    running: dict = {}  # future -> (slot, job)
    try:
        while pending or running:
            busy = {slot for slot, _ in running.values()}
            for slot in range(len(slots)):
                if pending and slot not in busy:
                    job = pending.popleft()
                    running[slots[slot].submit(run_job, job, config, threads)] = (slot, job)
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                slot, job = running.pop(future)
                try:
                    result = future.result()
                except BrokenProcessPool:
                    slots[slot].shutdown(wait=False, cancel_futures=True)
                    slots[slot] = pool()
                    deaths[job.name] += 1
                    if deaths[job.name] <= retries:
                        pending.appendleft(job)
                        continue
                    result = crashed(job, deaths[job.name], "the process ended abruptly")
                report(job, result)
    finally:
        for executor in slots:
            executor.shutdown(wait=True, cancel_futures=True)


def require_ray() -> None:
    """Raise :class:`MonocapError` saying how to install Ray when it is not installed."""
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        raise MonocapError(
            "--engine ray needs Ray, an optional extra: pip install 'monocap[ray]' (or pip install 'ray>=2.61')"
        )


def run_ray(
    jobs: list[Job],
    config,
    workers: int,
    retries: int,
    threads: int,
    report: Callable,
    address: str | None = None,
    memory_gb: float = 2.0,
) -> None:
    """Run ``jobs`` as Ray tasks (``threads`` CPUs and ``memory_gb`` each) on the cluster at ``address``, or on
    a local one of ``workers * threads`` CPUs; ``report(job, JobResult)`` as each ends."""
    require_ray()
    import ray

    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(num_cpus=workers * threads, include_dashboard=False, log_to_driver=False)
    try:
        task = ray.remote(run_job).options(
            num_cpus=threads, memory=int(memory_gb * 2**30), max_retries=retries, retry_exceptions=False
        )
        refs = {task.remote(job, config, threads): job for job in jobs}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            job = refs.pop(ready[0])
            try:
                result = ray.get(ready[0])
            except ray.exceptions.RayError as err:  # the worker died past the retries, or the task was lost
                result = crashed(job, retries + 1, f"{type(err).__name__}: {str(err).splitlines()[0]}")
            report(job, result)
    finally:
        ray.shutdown()
