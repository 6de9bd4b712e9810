"""``monocap bench --suite``: run the pipeline on a synthetic suite and score every stage that ran.

Stages: ``detect`` (MediaPipe on ``frames.mp4``; without it the fit uses the suite's ``detections_noisy``
or, with ``--source gt``, ``detections_gt``) and ``fit`` (the camera check, a moving camera tracked, then
temporal fitting, the mesh kept for PVE and the mask metrics), with the intrinsics a user's run would take
(``guessed``: the default focal length, refined where the camera is tracked: the main figure) or the suite's
true ones (``true``).
Writes ``report.json`` and ``report.md`` with per-sequence figures, means and the time of every stage.

Failures count: a sequence in which the detector found nobody has no motion to score, so the means of the fit's
figures are over the sequences that were fitted, and the report says how many failed and which (``failed``,
also printed); a mask IoU of 0 is a 0, not a missing value.
"""

import json
import time
from pathlib import Path

import numpy as np

from monocap.evaluate.fit_bench import camera_intrinsics, focal_errors
from monocap.evaluate.keypoints2d import compare_keypoints
from monocap.evaluate.motion_eval import evaluate_motion
from monocap.types import Detections

KEYS = (
    "pck_coco17",
    "mean_error_px",
    "mpjpe_mm",
    "pa_mpjpe_mm",
    "pck150",
    "auc",
    "accel_error_ms2",
    "w_mpjpe100_mm",
    "wa_mpjpe100_mm",
    "rte_percent",
    "jitter_10ms3",
    "skating_ratio",
    "foot_sliding_mm",
    "pve_mm",
    "mask_iou",
    "out_of_mask_rate",
)


def benchmark_pipeline(
    suite: str,
    seed: int,
    synth_dir: Path,
    stages: tuple[str, ...],
    source: str,
    out: Path,
    intrinsics: str = "guessed",
    camera: str = "auto",
) -> dict:
    """``intrinsics``: ``guessed`` (monocap's default focal length, what a user gets: refined by the camera
    tracker when the camera moves) or ``true`` (held). ``camera``: as ``monocap run --camera``: ``auto`` checks
    each sequence (:mod:`monocap.camera.motion`) and tracks a moving camera (:mod:`monocap.camera.track`),
    ``static`` assumes a still camera (the baseline on the moving suite), ``moving`` tracks every one."""
    from monocap.body import load_body_model
    from monocap.camera.motion import detect_camera_motion
    from monocap.camera.track import TrackingError, track_camera
    from monocap.detect.mediapipe_pose import DetectionError
    from monocap.detect.people import detect_subject
    from monocap.fit.pipeline import fit_detections
    from monocap.priors.gmm import GMMPrior, default_prior_path
    from monocap.synth.suites import ensure_suite, score_clip_notes
    from monocap.video import open_video

    folder = synth_dir / suite
    info = ensure_suite(suite, seed, synth_dir)
    model = load_body_model("anny") if "fit" in stages else None
    prior = GMMPrior.load(default_prior_path("anny")) if "fit" in stages else None
    rows = {}
    failed: dict[str, str] = {}
    for name in info["sequences"]:
        seq = folder / name
        gt = np.load(seq / "gt.npz")
        row: dict[str, float] = {}
        if "detect" in stages:
            t0 = time.perf_counter()
            try:
                det = detect_subject(open_video(seq / "frames.mp4"), progress=False)[1]
            except DetectionError as err:
                det = None
                failed[name] = f"detection: {err}"
                row["pck_coco17"] = 0.0  # nobody found: no keypoint within the threshold (as bench detect counts)
            row["detect_seconds"] = time.perf_counter() - t0
            if det is not None:
                r = compare_keypoints(
                    det.keypoints, gt["keypoints2d"], det.masks, np.load(seq / "masks.npz")["visible"]
                )
                row.update(
                    pck_coco17=r.pck_coco17,
                    mean_error_px=r.mean_error_px,
                    detect_mask_iou=float("nan") if r.mask_iou is None else r.mask_iou,
                )
        else:
            det = Detections.load(seq / f"detections_{source}")
        if "fit" in stages and det is not None:
            K = camera_intrinsics(gt, intrinsics)
            track = None
            if camera != "static":
                video = open_video(seq / "frames.mp4")
                t0 = time.perf_counter()
                moving = camera == "moving" or not detect_camera_motion(video, det).static
                row["camera_moving"] = float(moving)
                if moving:
                    try:
                        track = track_camera(video, det, K, refine_focal=intrinsics == "guessed")
                    except TrackingError as err:
                        failed[name] = f"camera tracking (fitted as a still camera): {err}"
                row["camera_seconds"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            motion, _ = fit_detections(det, K, model, prior, save_vertices=True, track=track)
            row["fit_seconds"] = time.perf_counter() - t0
            row["focal_error_percent"] = 100 * (motion.K[0, 0] / gt["K"][0, 0] - 1)
            t0 = time.perf_counter()
            metrics = evaluate_motion(motion, seq, model)
            row["eval_seconds"] = time.perf_counter() - t0
            row.update({k: v for k, v in metrics.items() if k not in ("frames", "joints")})
        rows[name] = row
    keys = sorted({k for r in rows.values() for k in r})
    mean = {k: float(np.nanmean([r.get(k, np.nan) for r in rows.values()])) for k in keys}
    report = {
        "suite": suite,
        "seed": seed,
        "stages": list(stages),
        "input": "mediapipe" if "detect" in stages else source,
        "intrinsics": intrinsics,
        "camera": camera,
        "focal_error_percent": focal_errors(folder, info, intrinsics),
        "failed": failed,
        "score_clip_notes": score_clip_notes(info),
        "mean": mean,
        "sequences": rows,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    extra = ("focal_error_percent", "camera_moving", "detect_seconds", "camera_seconds", "fit_seconds", "eval_seconds")
    shown = [k for k in (*KEYS, *extra) if k in keys]
    lines = [f"# monocap bench: suite {suite} (seed {seed}), stages {', '.join(stages)}, input {report['input']}, "
             f"{intrinsics} intrinsics, camera {camera}", "",
             "| sequence | " + " | ".join(shown) + " |", "|---" * (len(shown) + 1) + "|"]  # fmt: skip
    done = len(rows) - len(failed)
    for name, r in [*rows.items(), (f"**mean** ({done} of {len(rows)} scored)", mean)]:
        lines.append(f"| {name} | " + " | ".join(f"{r.get(k, float('nan')):.3g}" for k in shown) + " |")
    lines += [
        "",
        f"Failed: {len(failed)} of {len(rows)} sequences" + "".join(f"\n- {n}: {why}" for n, why in failed.items()),
    ]
    lines += [f"Note on the score clip {clip}: {note}." for clip, note in report["score_clip_notes"].items()]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    return report
