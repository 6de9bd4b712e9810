"""The 2D detection benchmark behind ``monocap bench detect``."""

import dataclasses
import time
from pathlib import Path

import numpy as np

from monocap.evaluate.keypoints2d import compare_keypoints
from monocap.types import Detections


def _pool(reports: list, weights: list[int]) -> dict:
    w = np.asarray(weights, dtype=float)
    out = {}
    for key in ("mean_error_px", "pck", "pck_coco17", "detected", "swap_rate", "mask_iou"):
        vals = [getattr(r, key) for r in reports]
        ok = [v is not None and np.isfinite(v) for v in vals]
        if any(ok):
            out[key] = round(float(np.average([v for v, o in zip(vals, ok, strict=True) if o], weights=w[ok])), 4)
    return out


def _per_keypoint(reports: list) -> dict:
    names = {n for r in reports for n in r.per_keypoint}
    table = {}
    for n in sorted(names):
        rows = [r.per_keypoint[n] for r in reports if n in r.per_keypoint]
        errors = [x[0] for x in rows if np.isfinite(x[0])]
        table[n] = {
            "mean_error_px": round(float(np.mean(errors)), 2) if errors else None,
            "pck": round(float(np.mean([x[1] for x in rows])), 3),
            "detected": round(float(np.mean([x[2] for x in rows])), 3),
        }
    return table


def benchmark_detection(
    suite: str, seed: int, synth_dir: Path, crop_ablation: bool, speed_video: Path | None, speed_frames: int
) -> dict:
    from monocap.detect.mediapipe_pose import DetectConfig, DetectionError, detect_video
    from monocap.detect.people import detect_subject
    from monocap.synth.suites import ensure_suite
    from monocap.video import open_video

    folder = synth_dir / suite
    info = ensure_suite(suite, seed, synth_dir)
    configs = {"monocap": None, "mediapipe": DetectConfig()}
    if crop_ablation:
        configs["mediapipe_no_crop"] = DetectConfig(crop_small=False)
    results: dict[str, dict] = {}
    for label, config in configs.items():
        reports, weights, per_seq = [], [], {}
        for name in info["sequences"]:
            seq = folder / name
            gt = np.load(seq / "gt.npz")
            masks = np.load(seq / "masks.npz")
            video = open_video(seq / "frames.mp4")
            try:
                if config is None:
                    det = detect_subject(video, progress=False)[1]
                else:
                    det = detect_video(video, config, progress=False)
                pred, pred_masks = det.keypoints, det.masks
            except DetectionError:  # nobody found: every keypoint missing, empty masks
                pred, pred_masks = np.zeros_like(gt["keypoints2d"]), np.zeros_like(masks["visible"])
            r = compare_keypoints(pred, gt["keypoints2d"], pred_masks, masks["visible"])
            reports.append(r)
            weights.append(r.frames)
            per_seq[name] = {k: v for k, v in dataclasses.asdict(r).items() if k != "per_keypoint"}
        results[label] = {"mean": _pool(reports, weights), "per_keypoint": _per_keypoint(reports), "sequences": per_seq}
    reports, weights = [], []
    for name in info["sequences"]:
        seq = folder / name
        gt = np.load(seq / "gt.npz")
        noisy = Detections.load(seq / "detections_noisy")
        r = compare_keypoints(noisy.keypoints, gt["keypoints2d"])
        reports.append(r)
        weights.append(r.frames)
    results["simulated_noise"] = {"mean": _pool(reports, weights), "per_keypoint": _per_keypoint(reports)}

    speed = None
    if speed_frames > 0:
        if speed_video is None:
            from monocap.paths import sample_video

            speed_video = sample_video()
        v = open_video(speed_video, stop=speed_frames)
        speed = {"video": str(speed_video), "size": list(v.image_size), "frames": v.num_frames}
        for label, run in (("monocap", lambda: detect_subject(v, progress=False)),
                           ("mediapipe", lambda: detect_video(v, DetectConfig(), progress=False))):  # fmt: skip
            start = time.perf_counter()
            run()
            speed[f"{label}_frames_per_second"] = round(v.num_frames / (time.perf_counter() - start), 2)
    return {"suite": suite, "seed": seed, "results": results, "speed_including_decode": speed}


def _scaled_frames(path: Path, size: tuple[int, int]) -> list[np.ndarray]:
    """Every frame of a video, resized to ``size`` (for timing at another resolution)."""
    import cv2

    from monocap.video import iter_frames, open_video

    return [cv2.resize(f, size, interpolation=cv2.INTER_LINEAR) for f in iter_frames(open_video(path))]


def benchmark_people(seed: int, synth_dir: Path, speed_size: tuple[int, int] = (1280, 720)) -> dict:
    """``monocap bench detect --people``: the multi-person detector on the ``crowd`` suite, against each
    person's ground truth (:mod:`monocap.evaluate.tracking`), the main-subject choice, and the speed at
    ``speed_size`` (each sequence's frames scaled to it, the scaling not timed)."""
    from monocap.detect.people import PeopleConfig, detect_people, track_frames
    from monocap.evaluate.tracking import tracking_report
    from monocap.synth.suites import ensure_suite
    from monocap.video import open_video

    info = ensure_suite("crowd", seed, synth_dir)
    folder = synth_dir / "crowd"
    sequences, totals = (
        {},
        dict.fromkeys(
            ("person_frames", "track_frames", "matches", "misses", "false_positives", "id_switches", "fragmentations"),
            0,
        ),
    )
    main_right = 0
    kp_recall = []
    for name in info["sequences"]:
        seq = folder / name
        gt = np.load(seq / "gt.npz")
        video = open_video(seq / "frames.mp4")
        start = time.perf_counter()
        tracks = detect_people(video, progress=False)
        seconds = time.perf_counter() - start
        report = tracking_report(gt["keypoints2d"], tracks.keypoints)
        subject = int(gt["subject"])
        right = report.matched_track[subject] == tracks.index(tracks.main)
        main_right += int(right)
        for key in totals:
            totals[key] += getattr(report, key)
        kp_recall.append((report.keypoint_recall, report.person_frames))
        sequences[name] = {
            "people": len(gt["shape"]),
            "tracks": len(tracks.track_ids),
            **{k: (round(v, 4) if isinstance(v, float) else v) for k, v in dataclasses.asdict(report).items()},
            "main_subject_right": bool(right),
            "frames_per_second": round(video.num_frames / seconds, 2),
        }
    pf = max(totals["person_frames"], 1)
    pooled = {
        **totals,
        "mota": round(1 - (totals["misses"] + totals["false_positives"] + totals["id_switches"]) / pf, 4),
        "person_recall": round(totals["matches"] / pf, 4),
        "keypoint_recall": round(float(np.average([r for r, _ in kp_recall], weights=[w for _, w in kp_recall])), 4),
        "id_switches_per_1000_person_frames": round(1000 * totals["id_switches"] / pf, 3),
        "main_subject_right": f"{main_right} of {len(sequences)}",
    }
    speed = {}
    for name in info["sequences"]:
        frames = _scaled_frames(folder / name / "frames.mp4", speed_size)
        start = time.perf_counter()
        track_frames(iter(frames), speed_size, 30.0, len(frames), PeopleConfig())
        seconds = time.perf_counter() - start
        speed[name] = {"people": sequences[name]["people"], "frames_per_second": round(len(frames) / seconds, 2)}
    people = np.array([s["people"] for s in speed.values()], float)
    ms = np.array([1000 / s["frames_per_second"] for s in speed.values()])
    slope = float(np.polyfit(people, ms, 1)[0]) if len(set(people)) > 1 else None
    return {
        "suite": "crowd",
        "seed": seed,
        "pooled": pooled,
        "sequences": sequences,
        "speed": {
            "size": list(speed_size),
            "sequences": speed,
            "ms_per_extra_person": None if slope is None else round(slope, 1),
        },
    }
