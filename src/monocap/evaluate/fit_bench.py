"""The fitting benchmark behind ``monocap bench fit``: per-frame baseline against temporal fitting on a
synthetic suite's ground-truth (``gt``) and simulated-noisy (``noisy``) detections, or MediaPipe's on the
rendered frames (``mediapipe``, detected once and kept as ``detections_mediapipe`` in the sequence's folder),
scored on the 22 fitting joints.

Two diagnostic sources split MediaPipe's error (they read the ground truth, so they are for finding where the
error comes from, never for scoring the method):

- ``gt_cue``: the exact 2D keypoints with MediaPipe's 3D keypoints as the depth cue: what the fit does with
  perfect 2D evidence and the cue it really has;
- ``mediapipe_slow``: MediaPipe's keypoints with their error against the exact ones averaged over 9 frames
  (``monocap.evaluate.keypoints2d.slow_error``): an ideal temporal filter of MediaPipe's 2D, which leaves only
  its error that is constant over 9 frames (its 3D keypoints as they are).

One ablation of the simulated detector: ``noisy_flat``, the ``noisy`` keypoints with every reported keypoint's
confidence replaced by their mean, so the fit learns nothing from the confidences (what the simulated detector
says about occlusion, which a real one knows only from the image).
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from monocap.evaluate.keypoints2d import fast_error_share, slow_error
from monocap.evaluate.metrics3d import hip_indices, joint_metrics
from monocap.layout import COCO23_NAMES
from monocap.types import Detections

#: Sources whose 2D keypoints are the exact ones: no 2D error to split (``fast_error_share``).
EXACT_2D_SOURCES = ("gt", "gt_cue")
#: Frames over which ``mediapipe_slow`` averages MediaPipe's error (0.3 s at 30 frames/s).
SLOW_WINDOW = 9


def suite_detections(seq: Path, source: str) -> Detections:
    """The sequence's ``gt`` / ``noisy`` detections, MediaPipe's (detected on first use, then kept with the
    detector's version beside them, and detected again when that version changes), or one of the diagnostic
    sources (module docstring)."""
    if source == "gt_cue":
        return replace(
            Detections.load(seq / "detections_gt"), keypoints3d=suite_detections(seq, "mediapipe").keypoints3d
        )
    if source == "mediapipe_slow":
        detected, exact = suite_detections(seq, "mediapipe"), Detections.load(seq / "detections_gt").keypoints
        slow, ok = slow_error(detected.keypoints, exact, SLOW_WINDOW)
        keypoints = detected.keypoints.copy()
        keypoints[..., :2] = np.where(ok[..., None], exact[..., :2] + slow, keypoints[..., :2])
        return replace(detected, keypoints=keypoints)
    if source == "noisy_flat":
        noisy = Detections.load(seq / "detections_noisy")
        keypoints = noisy.keypoints.copy()
        reported = keypoints[..., 2] > 0
        keypoints[..., 2][reported] = keypoints[..., 2][reported].mean()
        return replace(noisy, keypoints=keypoints)
    if source != "mediapipe":
        return Detections.load(seq / f"detections_{source}")
    from monocap.detect.people import DETECTOR_VERSION, detect_subject
    from monocap.video import open_video

    stamp = seq / "detections_mediapipe.version"
    if (seq / "detections_mediapipe.json").is_file() and stamp.is_file() and stamp.read_text() == DETECTOR_VERSION:
        return Detections.load(seq / "detections_mediapipe")
    det = detect_subject(open_video(seq / "frames.mp4"), progress=False)[1]
    det.save(seq / "detections_mediapipe")
    stamp.write_text(DETECTOR_VERSION)
    return det


def camera_intrinsics(gt, intrinsics: str) -> np.ndarray:
    """K of a synthetic sequence (its ``gt.npz``) as a method under test gets it: ``true`` (the suite's
    camera) or ``guessed`` (the default a user's `monocap run` takes when no intrinsics are given)."""
    from monocap.fit.pipeline import intrinsics_for

    if intrinsics == "true":
        return gt["K"]
    if intrinsics == "guessed":
        return intrinsics_for(tuple(int(v) for v in gt["image_size"]))
    raise ValueError(f"intrinsics must be 'true' or 'guessed', got {intrinsics!r}")


def focal_errors(folder: Path, info: dict, intrinsics: str) -> dict[str, float]:
    """Per sequence: the focal length used against the true one, in % (0 with the true intrinsics)."""
    out = {}
    for name in info["sequences"]:
        gt = np.load(folder / name / "gt.npz")
        out[name] = round(100 * (camera_intrinsics(gt, intrinsics)[0, 0] / gt["K"][0, 0] - 1), 1)
    return out


#: The limb keypoints on which the fit and MediaPipe's own 3D output (its world landmarks) are scored side by
#: side (``mediapipe3d``): the only ones both have with one meaning.
LIMB_KEYPOINTS = (
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)  # fmt: skip


def limb_pa_mpjpe(pred: np.ndarray, gt: np.ndarray, frames: np.ndarray | None = None) -> float:
    """PA-MPJPE (mm) of (T, 23, 3) coco23 keypoints against the ground truth's, over ``LIMB_KEYPOINTS`` and the
    frames given (default: all)."""
    from monocap.evaluate.metrics3d import procrustes_align

    idx = [COCO23_NAMES.index(n) for n in LIMB_KEYPOINTS]
    sel = np.arange(len(pred)) if frames is None else np.nonzero(frames)[0]
    if len(sel) == 0:
        return float("nan")
    p, g = pred[sel][:, idx].astype(np.float64), gt[sel][:, idx].astype(np.float64)
    return float(np.linalg.norm(procrustes_align(p, g) - g, axis=-1).mean() * 1000)


def _mean_rows(rows: dict[str, dict], suffix: str, names: list[str] | None = None) -> dict | None:
    sel = [v for k, v in rows.items() if k.endswith(suffix) and (names is None or k.split("/")[0] in names)]
    if not sel:
        return None
    return {k: round(float(np.nanmean([s[k] for s in sel])), 3) for k in sel[0]}


def benchmark_fitting(
    suite: str,
    seed: int,
    synth_dir: Path,
    sources: tuple[str, ...],
    stage_iterations: int | None = None,
    lift: bool = True,
    depth_cue: bool = True,
    intrinsics: str = "guessed",
    pose_prior: Path | None = None,
    motion_prior: bool = True,
    stride: int = 1,
) -> dict:
    """Per-frame against temporal fits of every sequence and source, scored on the fitting joints.
    ``intrinsics``: ``guessed`` (what a user gets without ``--intrinsics``: monocap's default focal length,
    :func:`~monocap.fit.pipeline.intrinsics_for`) or ``true`` (the suite's camera). ``pose_prior``: a GMM
    prior file (default: the shipped one); ``motion_prior``: the temporal fit uses the shipped motion prior.
    Sources with 3D keypoints (MediaPipe's) also score those keypoints themselves (``SOURCE/3d``) and the fits
    on the same limb keypoints (``limb_pa_mpjpe_mm``), and the means are given over all sequences and, for
    the static and occlusion suites, over the original six and the hard-pose ones apart (``groups``).
    ``stride``: fit and score every ``stride``-th frame only, the clip at its rate over ``stride`` (30 frames/s
    becomes 15 with 2: the motion prior then sees it resampled)."""
    from monocap.body import load_body_model
    from monocap.detect.mediapipe_pose import DetectionError
    from monocap.fit.temporal import FitConfig, fit_sequence
    from monocap.priors.gmm import GMMPrior, default_prior_path
    from monocap.priors.motion import load_motion_prior
    from monocap.synth.suites import ensure_suite, score_clip_notes, suite_groups

    folder = synth_dir / suite
    info = ensure_suite(suite, seed, synth_dir)
    body = load_body_model("anny")
    prior = GMMPrior.load(pose_prior or default_prior_path("anny"))
    mprior = load_motion_prior() if motion_prior else None
    iterations = stage_iterations or FitConfig.stage_iterations
    hips = hip_indices(body.joint_names)
    rows: dict[str, dict] = {}
    shares: dict[str, list[float]] = {}
    failed: dict[str, list[str]] = {}
    for name in info["sequences"]:
        seq = folder / name
        gt = np.load(seq / "gt.npz")
        names = list(gt["joint_names"])
        gt_joints = gt["joints_cam"][::stride, [names.index(f"{n}_joint") for n in body.joint_names]]
        gt_keypoints = gt["joints_cam"][::stride, : len(names) - body.num_joints]
        exact = Detections.load(seq / "detections_gt").keypoints[::stride]
        fps = float(gt["fps"]) / stride
        K = camera_intrinsics(gt, intrinsics)
        for source in sources:
            try:
                det = suite_detections(seq, source)
            except DetectionError as err:  # counted, as `monocap bench --suite` does, and left out of the means
                failed.setdefault(source, []).append(f"{name}: {err}")
                continue
            keypoints = det.keypoints[::stride]
            keypoints3d = None if det.keypoints3d is None else det.keypoints3d[::stride]
            cue = keypoints3d if depth_cue else None
            frames3d = None
            if keypoints3d is not None:  # the frames with every limb keypoint in 3D (the toes may have none)
                limbs = [COCO23_NAMES.index(n) for n in LIMB_KEYPOINTS]
                frames3d = np.isfinite(keypoints3d[:, limbs]).all(axis=(1, 2))
            has3d = frames3d is not None and frames3d.any()
            if has3d:
                rows[f"{name}/{source}/3d"] = {"limb_pa_mpjpe_mm": limb_pa_mpjpe(keypoints3d, gt_keypoints, frames3d)}
            if source not in EXACT_2D_SOURCES:
                shares.setdefault(source, []).append(fast_error_share(keypoints, exact, SLOW_WINDOW))
            for temporal in (False, True):
                config = FitConfig(temporal=temporal, stage_iterations=iterations, lift_limbs=lift, progress=False)
                r = fit_sequence(keypoints, K, body, prior, config, cue, motion_prior=mprior if temporal else None,
                                 fps=fps)  # fmt: skip
                with torch.no_grad():
                    out = body(
                        torch.as_tensor(r.pose, dtype=body.dtype),
                        torch.as_tensor(r.shape, dtype=body.dtype),
                        torch.as_tensor(r.translation, dtype=body.dtype),
                    )
                m = joint_metrics(out.joints.double().numpy(), gt_joints, hips, fps)
                if has3d:
                    m["limb_pa_mpjpe_mm"] = limb_pa_mpjpe(out.keypoints.double().numpy(), gt_keypoints, frames3d)
                m["frames_per_second"] = len(keypoints) / r.seconds
                rows[f"{name}/{source}/{'temporal' if temporal else 'per_frame'}"] = m
    groups = suite_groups(info)
    means, by_group = {}, {}
    for source in sources:
        for mode in ("per_frame", "temporal", "3d"):
            mean = _mean_rows(rows, f"/{source}/{mode}")
            if mean is None:
                continue
            means[f"{source}/{mode}"] = mean
            if len(groups) > 1:
                for group, members in groups.items():
                    g = _mean_rows(rows, f"/{source}/{mode}", members)
                    if g is not None:
                        by_group.setdefault(group, {})[f"{source}/{mode}"] = g
    return {
        "suite": suite,
        "seed": seed,
        "stage_iterations": iterations,
        "lift_limbs": lift,
        "depth_cue": depth_cue,
        "intrinsics": intrinsics,
        "pose_prior": prior.source,
        "motion_prior": None if mprior is None else "shipped",
        "stride": stride,
        "focal_error_percent": focal_errors(folder, info, intrinsics),
        "score_clip_notes": score_clip_notes(info),
        # sequences where a detector found nobody: left out of that source's means (which are over the rest)
        "failed": failed,
        "mean": means,
        "groups": {g: {"sequences": groups[g], **v} for g, v in by_group.items()},
        # per source, over the sequences: the share of its 2D error's energy that a 9-frame temporal filter
        # removes (``fast_error_share``; ~0.9 for noise independent between frames, 0 for a constant error)
        "fast_error_share": {k: round(float(np.nanmean(v)), 3) for k, v in shares.items()},
        "sequences": rows,
    }


def benchmark_fit_speed(frames: int, synth_dir: Path, seed: int = 0) -> dict:
    """Time the temporal fit of ``frames`` frames (a static-suite sequence's MediaPipe detections, with their
    3D keypoints, played back and forth to that length; detection not timed) and report frames/s and the
    process's peak resident memory."""
    import resource

    from monocap.body import load_body_model
    from monocap.fit.temporal import FitConfig, fit_sequence
    from monocap.priors.gmm import GMMPrior, default_prior_path
    from monocap.synth.suites import render_suite, suite_specs

    spec = suite_specs("static", seed)[0]
    seq = synth_dir / "static" / spec.name
    if not (seq / "gt.npz").is_file():
        render_suite("static", seed, synth_dir, specs=[spec])
    det = suite_detections(seq, "mediapipe")
    gt = np.load(seq / "gt.npz")
    reps = int(np.ceil(frames / det.num_frames))

    def played(x: np.ndarray) -> np.ndarray:
        return np.concatenate([x if i % 2 == 0 else x[::-1] for i in range(reps)])[:frames]

    body = load_body_model("anny")
    prior = GMMPrior.load(default_prior_path("anny"))
    r = fit_sequence(played(det.keypoints), gt["K"], body, prior, FitConfig(), played(det.keypoints3d))
    return {
        "frames": frames,
        "seconds": round(r.seconds, 2),
        "frames_per_second": round(frames / r.seconds, 1),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024,
    }
