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


def fit_people_errors(
    tracks, gt, report, model, prior, true_intrinsics: bool = False, floor: bool = True
) -> dict[str, dict[str, float]]:
    """Each ground-truth person's fit from the track they matched most (``report.matched_track``), everyone
    fitted as ``monocap run --person all`` fits them (:func:`monocap.pipeline.fit_people_with`: guessed
    intrinsics unless ``true_intrinsics``, the shipped priors, one floor for everyone unless not ``floor``):
    MPJPE, PA-MPJPE (mm) and the acceleration error over the frames where the person is present (4 visible
    keypoints) and the track saw them, camera frame, about the hips, on the fitting joints; and where they
    stand, against the main subject: ``depth_ratio_error``, the median of |(z / z_main) / (z* / z*_main) - 1|
    over the frames both are seen (z the pelvis's depth, * the truth: free of the guessed focal length's
    scale), and ``foot_height_mm``, the median height of their lowest foot point over the floor of the
    shared world (the truth's feet lie on one floor)."""
    from monocap.evaluate.metrics3d import hip_indices, hip_midpoint, joint_metrics
    from monocap.fit.pipeline import FEET
    from monocap.pipeline import FitOptions, fit_detections_with, fit_people_with

    names = [str(n) for n in gt["joint_names"]]
    joints = [n for n in names if n.endswith("_joint")]
    main_id = tracks.main
    K = gt["K"]
    options = FitOptions(intrinsics=(K[0, 0], K[1, 1], K[0, 2], K[1, 2])) if true_intrinsics else FitOptions()
    main_fit = fit_detections_with(tracks.person(main_id), options, model, prior)
    _, _, fitted, _ = fit_people_with(tracks, main_id, main_fit, options, model, prior, floor=floor)
    hips = hip_indices(joints)
    truth_of = {row: person for person, row in enumerate(report.matched_track) if row >= 0}

    def present(person: int) -> np.ndarray:
        return (gt["keypoints2d"][person, ..., 2] > 0).sum(axis=1) >= 4

    def depth(x: np.ndarray) -> np.ndarray:  # (T, J, 3) -> (T,) the pelvis's depth
        return hip_midpoint(x, hips)[:, 2]

    main_row = tracks.index(main_id)
    main_motion = fitted[main_id][1]
    pred_index = [main_motion.joint_names.index(n) for n in joints]
    truth_index = [names.index(n) for n in joints]
    out = {}
    for person, row in enumerate(report.matched_track):
        tid = int(tracks.track_ids[row]) if row >= 0 else None
        if tid not in fitted:
            continue
        motion = fitted[tid][1]
        frames = present(person) & motion.observed
        if frames.sum() < 3:
            continue
        pred = motion.joints_cam[:, pred_index]
        truth = gt["joints_cam"][person][:, truth_index]
        m = joint_metrics(pred[frames], truth[frames], hips, motion.fps)
        out[str(person)] = {k: round(m[k], 2) for k in ("mpjpe_mm", "pa_mpjpe_mm", "accel_error_ms2")}
        out[str(person)]["frames"] = int(frames.sum())
        lowest = motion.joints_world[frames][:, FEET, 1].min(axis=1)
        out[str(person)]["foot_height_mm"] = round(float(np.median(lowest)) * 1000, 1)
        if row != main_row and main_row in truth_of:
            main_person = truth_of[main_row]
            both = frames & present(main_person) & main_motion.observed
            if both.any():
                main_pred = depth(main_motion.joints_cam[:, pred_index])
                main_truth = depth(gt["joints_cam"][main_person][:, truth_index])
                ratio = (depth(pred) / main_pred) / (depth(truth) / main_truth)
                out[str(person)]["depth_ratio_error"] = round(float(np.median(np.abs(ratio[both] - 1))), 4)
    return out


def benchmark_people(
    seed: int,
    synth_dir: Path,
    speed_size: tuple[int, int] = (1280, 720),
    fit: bool = True,
    true_intrinsics: bool = False,
    floor: bool = True,
) -> dict:
    """``monocap bench detect --people``: the multi-person detector on the ``crowd`` suite, against each
    person's ground truth (:mod:`monocap.evaluate.tracking`), the main-subject choice, each person's fit
    (``fit``: :func:`fit_people_errors`, with ``true_intrinsics`` and ``floor``), and the speed at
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
    fitted: list[dict] = []
    if fit:
        from monocap.pipeline import BodyChoice

        model, prior = BodyChoice().load()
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
        if fit:
            errors = fit_people_errors(tracks, gt, report, model, prior, true_intrinsics, floor)
            sequences[name]["fit"] = errors
            fitted += [dict(e, subject=int(p) == subject) for p, e in errors.items()]
    pf = max(totals["person_frames"], 1)
    pooled = {
        **totals,
        "mota": round(1 - (totals["misses"] + totals["false_positives"] + totals["id_switches"]) / pf, 4),
        "person_recall": round(totals["matches"] / pf, 4),
        "keypoint_recall": round(float(np.average([r for r, _ in kp_recall], weights=[w for _, w in kp_recall])), 4),
        "id_switches_per_1000_person_frames": round(1000 * totals["id_switches"] / pf, 3),
        "main_subject_right": f"{main_right} of {len(sequences)}",
    }
    if fitted:
        for label, rows in (("fit_all_people", fitted), ("fit_subjects", [f for f in fitted if f["subject"]])):
            weights = [f["frames"] for f in rows]
            pooled[label] = {
                k: round(float(np.average([f[k] for f in rows], weights=weights)), 2)
                for k in ("mpjpe_mm", "pa_mpjpe_mm", "accel_error_ms2")
            } | {"people": len(rows), "frames": int(sum(weights))}
        others = [f for f in fitted if "depth_ratio_error" in f]
        if others:
            pooled["placement_of_others"] = {
                "people": len(others),
                "depth_ratio_error_median": round(float(np.median([f["depth_ratio_error"] for f in others])), 4),
                "abs_foot_height_mm_median": round(float(np.median([abs(f["foot_height_mm"]) for f in others])), 1),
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
        "rotation": benchmark_rotation(seed, synth_dir),
        "sequences": sequences,
        "speed": {
            "size": list(speed_size),
            "sequences": speed,
            "ms_per_extra_person": None if slope is None else round(slope, 1),
        },
    }


def _rotated_keypoints(kp: np.ndarray, size: tuple[int, int], quarter_turns: int) -> np.ndarray:
    """(..., K, 3) keypoints of a (width, height) frame -> where they are once the frame is turned by
    ``np.rot90(frame, quarter_turns)`` (counter-clockwise quarter turns)."""
    out = kp.copy()
    w, h = size
    for _ in range(quarter_turns % 4):
        x, y = out[..., 0].copy(), out[..., 1].copy()
        out[..., 0], out[..., 1] = y, w - 1 - x
        w, h = h, w
    return out


def benchmark_rotation(seed: int, synth_dir: Path, sequences: tuple[str, ...] = ("01_wave", "03_jumping_jacks"),
                       frames: int = 60) -> dict:  # fmt: skip
    """People the detector sees turned (a phone held sideways, a person upside down): the static suite's
    ``sequences`` (first ``frames`` frames) upright and turned by 90, 180 and 270 degrees, with and without the
    rotated retries: the fraction of frames where the person is found (8 keypoints within PCK@0.1 of the truth) and
    the PCK over COCO's 17 keypoints."""
    from monocap.detect.people import PeopleConfig, track_frames, tracks_record
    from monocap.evaluate.keypoints2d import compare_keypoints
    from monocap.synth.suites import ensure_suite
    from monocap.video import iter_frames, open_video

    ensure_suite("static", seed, synth_dir)
    results: dict[str, dict] = {}
    for turns in (0, 1, 2, 3):
        for rotate in (True, False) if turns else (True,):
            found, pck, weights = [], [], []
            for name in sequences:
                seq = synth_dir / "static" / name
                video = open_video(seq / "frames.mp4", stop=frames)
                gt = np.load(seq / "gt.npz")["keypoints2d"][: video.num_frames]
                turned = [np.ascontiguousarray(np.rot90(f, turns)) for f in iter_frames(video)]
                size = (turned[0].shape[1], turned[0].shape[0])
                config = PeopleConfig(rotate=rotate)
                acc = track_frames(iter(turned), size, video.fps, len(turned), config)
                truth = _rotated_keypoints(gt, video.image_size, turns)
                if acc is None:
                    found.append(0.0)
                    pck.append(0.0)
                else:
                    tracks = tracks_record(acc, size, video.fps, video.frame_indices, config)
                    det = tracks.person(tracks.main)
                    r = compare_keypoints(det.keypoints, truth)
                    torso = np.linalg.norm(truth[:, 5, :2] - truth[:, 12, :2], axis=-1)
                    close = np.linalg.norm(det.keypoints[..., :2] - truth[..., :2], axis=-1) <= 0.1 * torso[:, None]
                    ok = (close & (det.keypoints[..., 2] > 0.3) & (truth[..., 2] > 0)).sum(axis=1) >= 8
                    found.append(float(ok.mean()))
                    pck.append(r.pck_coco17)
                weights.append(video.num_frames)
            key = f"{90 * turns}deg_{'with' if rotate else 'without'}_retry"
            results[key] = {
                "found": round(float(np.average(found, weights=weights)), 4),
                "pck_coco17": round(float(np.average(pck, weights=weights)), 4),
            }
    return {"sequences": list(sequences), "frames": frames, "results": results}
