"""``monocap bench refine``: 002's refinement against the temporal fit it starts from, on a synthetic suite.

Per sequence with a static camera (the suites' shaking cameras are listed as not applicable: 002 needs a still
one): MediaPipe's detections (2D keypoints and person masks, what a user's run has), the temporal fit with the
motion prior (guessed intrinsics unless ``intrinsics="true"``), then the refinement in each variant, each
scored with :func:`monocap.evaluate.motion_eval.evaluate_motion` against the ground truth the method never
sees: 002's IoU and OMR of the rendered body against the visible person mask with the occluded pixels
excluded, MPJPE and PA-MPJPE (camera frame, about the hips), GMPJPE (camera-frame joints with no alignment:
for a still camera its frame is a world frame), Skat, Acc and Dist (002's / RoHM's rules, in the fit's
world frame).

Variants (002's Table 4, plus ours): ``full``; ``no_scene`` (the human alone scored inside the person mask,
002's "estimated mask instead of scene radiance"); ``no_prior``; ``no_merge`` (gradients summed);
``no_perturb`` (plain mode background); and, since the default depth is built from geometry and needs no
calibration, two variants fed a depth map the way a monocular depth network's would be wrong: the true
per-frame depth distorted to ``DISTORT_SCALE * d ** DISTORT_POWER`` (mis-scaled and non-linear), with the
polyline calibration (``depth_calibrated``) and without (``depth_uncalibrated``). The depth used is scored
(AbsRel, RMSE) against the true scene depth, and the background (plain and perturbed mode) by PSNR against the
true scene image.
"""

import json
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from monocap.evaluate.fit_bench import camera_intrinsics, suite_detections
from monocap.evaluate.image import psnr_db
from monocap.evaluate.motion_eval import evaluate_motion

VARIANTS = ("full", "no_scene", "no_prior", "no_merge", "no_perturb", "depth_calibrated", "depth_uncalibrated")
DISTORT_SCALE = 0.6
DISTORT_POWER = 1.3
METRICS = ("mask_iou", "out_of_mask_rate", "mpjpe_mm", "pa_mpjpe_mm", "gmpjpe_mm", "skating_ratio", "accel_ms2",
           "toe_penetration_mm")  # fmt: skip


def variant_config(name: str, base):
    """The :class:`~monocap.refine.optimize.RefineConfig` of variant ``name`` from ``base``."""
    if name in ("full", "depth_calibrated"):
        return base
    if name == "depth_uncalibrated":
        return replace(base, calibrate=False)
    if name == "no_perturb":
        return replace(base, mode=replace(base.mode, perturb=False))
    flag = {"no_scene": "scene", "no_prior": "prior", "no_merge": "merge"}[name]
    return replace(base, **{flag: False})


def _truncated_gt(seq: Path, frames: int, folder: Path) -> Path:
    gt = np.load(seq / "gt.npz")
    per_frame = ("world_to_cam", "pose", "translation", "joints_world", "joints_cam", "keypoints2d", "self_occluded")
    np.savez(folder / "gt.npz", **{k: gt[k][:frames] if k in per_frame else gt[k] for k in gt.files})
    masks = np.load(seq / "masks.npz")
    np.savez(folder / "masks.npz", **{k: masks[k][:frames] for k in masks.files})
    return folder


def gmpjpe_mm(motion, gt_folder: Path) -> float:
    """Mean distance of the fitting joints in the camera frame, no alignment, mm."""
    gt = np.load(gt_folder / "gt.npz")
    names = [str(n) for n in gt["joint_names"]]
    joints = [n for n in motion.joint_names if n.endswith("_joint") and n in names]
    pred = motion.joints_cam[:, [motion.joint_names.index(n) for n in joints]]
    ref = gt["joints_cam"][:, [names.index(n) for n in joints]]
    return float(np.linalg.norm(pred - ref, axis=-1).mean() * 1000)


def true_motion(model, gt, frames: int):
    """(Motion, Camera) of a sequence's ground truth (``gt.npz`` arrays), its first ``frames`` frames."""
    import torch

    from monocap.layout import COCO23_NAMES
    from monocap.types import Camera, Motion

    pose, trans = gt["pose"][:frames], gt["translation"][:frames]
    shape = np.tile(np.atleast_2d(gt["shape"])[:1], (frames, 1))
    with torch.no_grad():
        out = model(torch.as_tensor(pose, dtype=model.dtype), torch.as_tensor(shape[:1], dtype=model.dtype),
                    torch.as_tensor(trans, dtype=model.dtype))  # fmt: skip
    names = tuple(COCO23_NAMES) + tuple(f"{n}_joint" for n in model.joint_names)
    world = np.concatenate([out.keypoints.double().numpy(), out.joints.double().numpy()], axis=1)
    w2c = gt["world_to_cam"][:frames]
    camera = Camera(gt["K"], w2c[:, :3, :3], w2c[:, :3, 3], tuple(int(v) for v in gt["image_size"]), True)
    joints_cam = world @ w2c[0, :3, :3].T + w2c[0, :3, 3]
    motion = Motion(model.name, float(gt["fps"]), np.arange(frames), pose, shape, trans, names, world, joints_cam,
                    gt["K"])  # fmt: skip
    return motion, camera


def _score(motion, gt_folder: Path) -> dict:
    m = evaluate_motion(motion, gt_folder)
    m["gmpjpe_mm"] = gmpjpe_mm(motion, gt_folder)
    return {k: round(float(m[k]), 4) for k in METRICS if k in m}


def benchmark_refine(
    suite: str = "occlusion",
    seed: int = 0,
    synth_dir: Path = Path("out/synth"),
    variants: tuple[str, ...] = ("full",),
    frames: int | None = None,
    intrinsics: str = "guessed",
    config=None,
    sequences: tuple[str, ...] | None = None,
    start: str = "fit",
) -> dict:
    """Run the benchmark (module docstring); ``frames``: only each sequence's first frames (None: all).
    ``start="truth"``: a diagnostic, the refinement started from the true motion in the true camera (the row
    named ``fit`` is then the truth itself): how far the method's own objective pulls a correct motion."""
    from monocap.body import load_body_model
    from monocap.errors import MonocapError
    from monocap.fit.pipeline import fit_detections
    from monocap.pipeline import shipped_motion_prior
    from monocap.priors.gmm import load_prior
    from monocap.refine.background import ModeConfig, scene_mode
    from monocap.refine.depth import depth_errors
    from monocap.refine.optimize import RefineConfig, refine_motion
    from monocap.refine.run import motion_with
    from monocap.synth.suites import ensure_suite
    from monocap.video import iter_frames, open_video

    unknown = set(variants) - set(VARIANTS)
    if unknown:
        raise MonocapError(f"unknown variants {sorted(unknown)}; choose from {', '.join(VARIANTS)}")
    base = config or RefineConfig()
    ensure_suite(suite, seed, synth_dir)
    root = synth_dir / suite
    model = load_body_model("anny")
    prior = load_prior(model, None)
    motion_prior = shipped_motion_prior(model)
    from monocap.refine.run import SETTINGS

    if start not in ("fit", "truth"):
        raise MonocapError(f"start must be fit or truth, got {start!r}")
    report: dict = {"suite": suite, "seed": seed, "frames": frames, "intrinsics": intrinsics, "start": start,
                    "variants": list(variants), "settings": {k: getattr(base, k) for k in SETTINGS},
                    "sequences": {}}  # fmt: skip
    for seq in sorted(p for p in root.iterdir() if (p / "sequence.json").is_file()):
        if sequences is not None and seq.name not in sequences:
            continue
        info = json.loads((seq / "sequence.json").read_text())
        row: dict = {}
        report["sequences"][seq.name] = row
        if info["spec"]["camera"] != "static":
            row["skipped"] = f"camera {info['spec']['camera']}: 002 needs a still camera"
            continue
        try:
            det = suite_detections(seq, "mediapipe")
        except MonocapError as err:  # a failure counts: the row says so and the means say how many were done
            row["failed"] = f"detect: {err}"
            continue
        n = det.num_frames if frames is None else min(frames, det.num_frames)
        det = replace(det, keypoints=det.keypoints[:n], frame_indices=det.frame_indices[:n], masks=det.masks[:n],
                      keypoints3d=None if det.keypoints3d is None else det.keypoints3d[:n])  # fmt: skip
        gt_arrays = np.load(seq / "gt.npz")
        K = camera_intrinsics(gt_arrays, intrinsics)
        with tempfile.TemporaryDirectory() as tmp:
            gt_folder = _truncated_gt(seq, n, Path(tmp))
            t0 = time.perf_counter()
            if start == "truth":
                motion, camera = true_motion(model, gt_arrays, n)
            else:
                try:
                    motion, camera = fit_detections(det, K, model, prior, None, True, None, motion_prior)
                except MonocapError as err:
                    row["failed"] = f"fit: {err}"
                    continue
            row["fit_seconds"] = round(time.perf_counter() - t0, 2)
            row["fit"] = _score(motion_with(motion, model, motion.pose, motion.translation, camera, True), gt_folder)
            video = open_video(seq / "frames.mp4")
            clip = np.stack([f for _, f in zip(range(n), iter_frames(video), strict=False)])
            true_bg = np.load(seq / "background.npz")
            if "image" in true_bg.files:
                truth = true_bg["image"][0] / 255.0
                row["background_psnr_db"] = {
                    label: round(psnr_db(scene_mode(clip, masks, ModeConfig(perturb=p)).image / 255.0, truth), 3)
                    for label, p, masks in (("plain", False, None), ("perturbed", True, det.masks))
                }
            true_scene_depth = true_bg["depth_mm"][0].astype(np.float64) / 1000.0
            true_scene_depth[true_scene_depth <= 0] = np.nan
            for name in variants:
                depth = None
                if name.startswith("depth_"):
                    d = np.load(seq / "depth.npz")["depth_mm"][:n].astype(np.float32) / 1000.0
                    d[d <= 0] = np.nan
                    depth = (DISTORT_SCALE * d**DISTORT_POWER).astype(np.float32)
                cfg = variant_config(name, base)
                t0 = time.perf_counter()
                res = refine_motion(clip, det.masks, motion, camera, model, cfg, depth, motion_prior)
                seconds = time.perf_counter() - t0
                refined = motion_with(motion, model, res.pose, res.translation, camera, True)
                entry = _score(refined, gt_folder)
                entry["seconds"] = round(seconds, 2)
                entry["seconds_per_frame"] = round(seconds / n, 3)
                entry["depth_error"] = {k: round(v, 4) for k, v in depth_errors(res.depth, true_scene_depth).items()}
                if depth is not None:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", RuntimeWarning)
                        scene_in = np.nanmedian(np.where(det.masks, np.nan, depth), axis=0)
                    entry["depth_error_input"] = {
                        k: round(v, 4) for k, v in depth_errors(scene_in, true_scene_depth).items()
                    }
                entry["depth_source"] = res.depth_summary.get("source")
                row[name] = entry
        print(json.dumps({seq.name: row}), flush=True)
    report["mean"] = _means(report["sequences"], ["fit", *variants])
    return report


def _means(rows: dict, names: list[str]) -> dict:
    out = {}
    done = [r for r in rows.values() if "fit" in r and all(n in r for n in names)]
    for name in names:
        out[name] = {k: round(float(np.mean([r[name][k] for r in done if k in r[name]])), 4) for k in METRICS
                     if any(k in r[name] for r in done)}  # fmt: skip
    out["sequences"] = len(done)
    out["failed"] = sum("failed" in r for r in rows.values())
    out["not_applicable"] = sum("skipped" in r for r in rows.values())
    return out


def write_refine_report(report: dict, out: Path) -> Path:
    """``report.json`` and ``report.md`` (the mean table) into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    cols = [k for k in METRICS]
    lines = [f"# bench refine: suite {report['suite']} (seed {report['seed']}), {report['mean']['sequences']} "
             f"sequences, frames {report['frames'] or 'all'}, intrinsics {report['intrinsics']}", "",
             "| variant | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]  # fmt: skip
    lines[0] += f"; failed {report['mean']['failed']}, not applicable (camera moves) {report['mean']['not_applicable']}"
    for name, row in report["mean"].items():
        if not isinstance(row, dict):
            continue
        lines.append(f"| {name} | " + " | ".join(str(row.get(k, "")) for k in cols) + " |")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
