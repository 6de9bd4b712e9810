"""`monocap batch` and the run's resumption: inputs and names, the ledger, and whole batches on the local
engine and on a local Ray cluster (in a private network namespace with loopback only)."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from monocap.batch.inputs import InputError, find_inputs, plan_jobs
from monocap.ledger import Ledger, finished_run, run_key, snapshot
from monocap.types import Motion, save_record, verify_record

RUN_ARGS = ["--camera", "static", "--skip", "overlay", "trajectory"]


def _touch(path: Path, data: bytes = b"x") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def test_inputs_are_found_and_named_stably(tmp_path):
    root = tmp_path / "takes"
    _touch(root / "day1" / "take.mp4")
    _touch(root / "day1" / "take.MOV")
    _touch(root / "day2" / "take.mp4")
    _touch(root / "day2" / "frames" / "0001.png")
    _touch(root / "day2" / "frames" / "0002.png")
    _touch(root / "notes.md")
    _touch(root / "out" / "old" / "overlay.mp4")  # the batch's own outputs are not inputs
    listed = _touch(tmp_path / "list.txt", b"# clips\n\ntakes/day1/take.mp4\n" + str(root / "day2").encode() + b"\n")
    jobs = plan_jobs([root], root / "out")
    names = {j.source.relative_to(root).as_posix(): j.name for j in jobs}
    assert names == {
        "day1/take.MOV": "day1__take_mov",
        "day1/take.mp4": "day1__take_mp4",
        "day2/take.mp4": "day2__take",
        "day2/frames": "day2__frames",
    }
    assert all(j.out == root / "out" / j.name for j in jobs)
    assert [j.name for j in plan_jobs([root], root / "out")] == [j.name for j in jobs]  # stable
    # a list file: paths relative to it; a folder listed is searched; two inputs named alike get a hash each
    from_list = plan_jobs([listed], tmp_path / "o")
    assert [j.source for j in from_list] == [root / "day1" / "take.mp4", root / "day2"]
    both = plan_jobs([root / "day1" / "take.mp4", root / "day2" / "take.mp4"], tmp_path / "o")
    assert len({j.name for j in both}) == 2 and all(j.name.startswith("take_mp4-") for j in both)
    assert [s for s, _ in find_inputs([root / "day2" / "frames"])] == [root / "day2" / "frames"]  # image folder
    with pytest.raises(InputError, match="missing.mp4: no such file"):
        plan_jobs([root / "missing.mp4"], tmp_path / "o")
    with pytest.raises(InputError, match="not a video"):
        plan_jobs([root / "notes.md"], tmp_path / "o")
    with pytest.raises(InputError, match="no videos or image folders"):
        plan_jobs([root / "out"], root / "out")


def test_verify_record_reads_the_arrays_headers_only(tmp_path):
    path = save_record(tmp_path / "r", "thing", {"a": np.zeros((3, 4)), "b": np.ones(5)}, {"n": 1})
    assert verify_record(path) is None
    sidecar = json.loads((tmp_path / "r.json").read_text())
    sidecar["arrays"]["a"]["shape"] = [3, 5]
    (tmp_path / "r.json").write_text(json.dumps(sidecar))
    assert "shape [3, 4], the sidecar says [3, 5]" in verify_record(path)
    save_record(tmp_path / "r", "thing", {"a": np.zeros((3, 4)), "b": np.ones(5)}, {"n": 1})
    os.truncate(path, path.stat().st_size - 10)
    assert "unreadable" in verify_record(path)


def test_the_ledger_reuses_whole_stages_and_redoes_from_the_first_broken_one(tmp_path):
    video = _touch(tmp_path / "in.mp4")
    key = run_key(video, {"option": 1})
    assert run_key(video, {"option": 2}) != key
    ledger = Ledger(tmp_path / "run", key, resume=False)
    for name in ("a", "b", "c"):
        before = snapshot(ledger.folder)
        save_record(ledger.folder / name, "thing", {"x": np.arange(3)}, {})
        ledger.record(name, before, 1.0, notes=[f"note {name}"], memo={"path": f"{name}.npz"})
    # stage c rewrites a's file: it becomes c's
    before = snapshot(ledger.folder)
    time.sleep(0.01)
    save_record(ledger.folder / "a", "thing", {"x": np.arange(4)}, {})
    ledger.record("d", before, 1.0, memo={"path": "a.npz"})
    assert finished_run(ledger.folder, key) is None  # not finished
    ledger.finish()
    assert finished_run(ledger.folder, key) is not None
    assert finished_run(ledger.folder, run_key(video, {"option": 2})) is None

    again = Ledger(ledger.folder, key, resume=True)
    assert [again.done(n).notes for n in "abcd"] == [("note a",), ("note b",), ("note c",), ()]
    os.truncate(ledger.folder / "b.npz", 20)  # b broken: a is reused, b and every stage after are redone
    again = Ledger(ledger.folder, key, resume=True)
    assert again.done("a") is not None and again.done("b") is None and again.done("c") is None
    assert "b: b.npz changed" in again.redo_reason
    assert finished_run(ledger.folder, key) is None
    assert Ledger(ledger.folder, run_key(video, {"option": 2}), resume=True).done("a") is None


def _clips(smoke, folder: Path) -> Path:
    """Two good tiny clips (30 frames, 320x240) and a corrupt one."""
    folder.mkdir()
    shutil.copy(smoke[0] / "walk_static" / "frames.mp4", folder / "walk.mp4")
    (folder / "more").mkdir()
    shutil.copy(smoke[0] / "mocap_shake_pillar" / "frames.mp4", folder / "more" / "shake.mp4")
    (folder / "corrupt.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42 not a video at all")
    return folder


def _batch(args, out: Path, engine: str, wrap=None, background: bool = False):
    cmd = [sys.executable, "-m", "monocap", "batch", *map(str, args), "--out", str(out), "--engine", engine,
           *RUN_ARGS]  # fmt: skip
    if wrap is not None:
        cmd = wrap(cmd)
    if background:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


def _inputs(out: Path) -> dict:
    return {r["name"]: r for r in json.loads((out / "batch.json").read_text())["inputs"]}


def _kill_mid_task(proc, folder: Path, since: float) -> int:
    """Wait until a worker runs the job of ``folder`` (its attempt recorded, its video record written, both
    after ``since``), kill that worker, and return its pid."""
    attempt, video = folder / ".batch_attempt.json", folder / "video.json"

    def started() -> bool:
        try:
            return json.loads(attempt.read_text())["started"] > since and video.stat().st_mtime > since
        except (OSError, ValueError, KeyError):
            return False

    deadline = time.time() + 120
    while not started():
        assert proc.poll() is None and time.time() < deadline, proc.stdout.read() if proc.poll() is not None else ""
        time.sleep(0.05)
    pid = json.loads(attempt.read_text())["pid"]
    os.kill(pid, signal.SIGKILL)
    return pid


def _check_batch(smoke, tmp_path, engine: str, wrap=None):
    clips = _clips(smoke, tmp_path / "clips")
    out = tmp_path / "out"
    proc = _batch([clips], out, engine, wrap)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "1 of 3 inputs failed (corrupt)" in proc.stderr
    inputs = _inputs(out)
    assert {n: r["status"] for n, r in inputs.items()} == {"corrupt": "failed", "walk": "done", "more__shake": "done"}
    assert "corrupt.mp4: cannot decode video" in inputs["corrupt"]["error"]
    assert "cannot decode video" in (out / "corrupt" / "error.txt").read_text()
    for name in ("walk", "more__shake"):
        motion = Motion.load(out / name / "motion")
        assert motion.num_frames == 30 and np.isfinite(motion.joints_world).all()
        assert inputs[name]["frames"] == 30 and inputs[name]["report"] == f"{name}/report.html"
        assert set(inputs[name]["stages_s"]) >= {"detect", "fit", "bvh", "glb", "report"}
    page = (out / "batch.html").read_text()
    assert 'href="walk/report.html"' in page and "cannot decode video" in page

    # again: the finished ones are skipped; one whose motion was truncated is redone from its fit
    os.truncate(out / "walk" / "motion.npz", 100)
    proc = _batch([clips], out, engine, wrap)
    assert proc.returncode == 1
    inputs = _inputs(out)
    assert inputs["more__shake"]["status"] == "skipped" and inputs["walk"]["status"] == "done"
    assert inputs["walk"]["reused"] == ["detect"]
    assert Motion.load(out / "walk" / "motion").num_frames == 30
    assert inputs["corrupt"]["status"] == "failed"

    # a worker killed mid-task: the retry finishes the input
    since = time.time()
    proc = _batch([clips / "walk.mp4", "--force", "--retries", "1"], out, engine, wrap, background=True)
    killed = _kill_mid_task(proc, out / "walk", since)
    log = proc.communicate(timeout=600)[0]
    assert proc.returncode == 0, log
    walk = _inputs(out)["walk"]
    assert walk["status"] == "done" and walk["attempt"] == 2 and walk["pid"] != killed
    assert Motion.load(out / "walk" / "motion").num_frames == 30
    return out


def test_batch_on_the_local_engine(smoke, tmp_path):
    _check_batch(smoke, tmp_path, "local")


def _loopback_only(cmd: list[str]) -> list[str]:
    """``cmd`` in a private network namespace holding only loopback (no traffic to any other address)."""
    script = "ip link set lo up && exec " + " ".join(f"'{c}'" for c in cmd)
    return ["unshare", "--net", "bash", "-c", script]


def _namespaces_work() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    probe = subprocess.run(_loopback_only(["true"]), capture_output=True)
    return probe.returncode == 0


@pytest.mark.skipif(not _namespaces_work(), reason="needs unshare --net (root) for a loopback-only Ray cluster")
def test_batch_on_a_local_ray_cluster(smoke, tmp_path):
    pytest.importorskip("ray")
    _check_batch(smoke, tmp_path, "ray", _loopback_only)


def test_ray_engine_says_how_to_install_ray(monkeypatch, tmp_path):
    import importlib.util

    from monocap.batch import BatchOptions, run_batch
    from monocap.errors import MonocapError

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    _touch(tmp_path / "a.mp4")
    with pytest.raises(MonocapError, match=r"pip install 'monocap\[ray\]'"):
        run_batch([tmp_path / "a.mp4"], tmp_path / "out", options=BatchOptions(engine="ray"))
    assert not (tmp_path / "out").exists()
