"""``monocap bench --suite``: run the pipeline on a synthetic suite and score every stage that ran.

Stages: ``detect`` (MediaPipe on ``frames.mp4``; without it the fit uses the suite's ``detections_noisy``
or, with ``--source gt``, ``detections_gt``) and ``fit`` (temporal fitting, the mesh kept for PVE and the mask
metrics), with the intrinsics a user's run would take (``guessed``: the default focal length, the main figure)
or the suite's true ones (``true``).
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
    "wa_mpjpe100_mm",
    "rte_percent",
    "skating_ratio",
    "foot_sliding_mm",
    "pve_mm",
    "mask_iou",
    "out_of_mask_rate",
)


def benchmark_pipeline(
    suite: str, seed: int, synth_dir: Path, stages: tuple[str, ...], source: str, out: Path, intrinsics: str = "guessed"
) -> dict:
    """``intrinsics``: ``guessed`` (monocap's default focal length, what a user gets) or ``true``."""
    from monocap.body import load_body_model
    from monocap.detect.mediapipe_pose import DetectionError, detect_video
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
                det = detect_video(open_video(seq / "frames.mp4"), progress=False)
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
            t0 = time.perf_counter()
            motion, _ = fit_detections(det, camera_intrinsics(gt, intrinsics), model, prior, save_vertices=True)
            row["fit_seconds"] = time.perf_counter() - t0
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
        "focal_error_percent": focal_errors(folder, info, intrinsics),
        "failed": failed,
        "score_clip_notes": score_clip_notes(info),
        "mean": mean,
        "sequences": rows,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    shown = [k for k in (*KEYS, "detect_seconds", "fit_seconds", "eval_seconds") if k in keys]
    lines = [f"# monocap bench: suite {suite} (seed {seed}), stages {', '.join(stages)}, input {report['input']}, "
             f"{intrinsics} intrinsics", "",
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
