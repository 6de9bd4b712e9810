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
    from monocap.synth.suites import ensure_suite
    from monocap.video import open_video

    folder = synth_dir / suite
    info = ensure_suite(suite, seed, synth_dir)
    configs = {"mediapipe": DetectConfig()}
    if crop_ablation:
        configs["mediapipe_no_crop"] = DetectConfig(crop_small=False)
    results: dict[str, dict] = {}
    for label, config in configs.items():
        reports, weights, per_seq = [], [], {}
        for name in info["sequences"]:
            seq = folder / name
            gt = np.load(seq / "gt.npz")
            masks = np.load(seq / "masks.npz")
            try:
                det = detect_video(open_video(seq / "frames.mp4"), config, progress=False)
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
        start = time.perf_counter()
        detect_video(v, DetectConfig(), progress=False)
        seconds = time.perf_counter() - start
        speed = {
            "video": str(speed_video),
            "size": list(v.image_size),
            "frames": v.num_frames,
            "frames_per_second": round(v.num_frames / seconds, 2),
        }
    return {"suite": suite, "seed": seed, "results": results, "speed_including_decode": speed}
