"""``monocap bench camera``: camera tracking on a synthetic suite, monocap's tracker beside COLMAP's.

Per sequence, from the frames and the suite's detections (the person masked out with them; ``noisy``: the
simulated detector's, ``gt``: exact, or ``mediapipe``), with the focal length a user's run starts from
(``guessed``, refined by the tracker: the main figure) or the true one (``true``, held):

- monocap: :func:`monocap.camera.track.track_camera`, then the temporal fit in its world
  (:func:`monocap.fit.pipeline.fit_detections`), which gives the camera path its metric scale from the person;
  the ATE (RMSE and mean) after a similarity alignment (``ate_sim``) and after a rigid one, with the recovered
  scale (``ate_metric``), in metres and as a share of the true path's length; the relative pose error
  (delta 1 frame, :func:`monocap.evaluate.world.rpe`); the focal length's error; frames registered; seconds
  (tracking, fit).
- COLMAP (pycolmap, default settings, :mod:`monocap.camera.colmap`; ``colmap=False`` skips it) on every
  ``colmap_stride``-th frame (default 3, the tracker's own keyframe spacing: on all 150 frames of a clip its
  incremental mapping ran for over 15 minutes here): the same similarity-aligned figures over the frames it
  registered, its focal length's error, frames registered (of those given) and seconds. It has no metric
  scale.

The path length is the sum of the true camera's frame-to-frame displacements (a shaking hand's jitter counts).
"""

import json
import time
from pathlib import Path

import numpy as np

from monocap.evaluate.world import ate_m, camera_centres, rpe


def camera_errors(
    rotation: np.ndarray, translation: np.ndarray, gt_rotation: np.ndarray, gt_translation: np.ndarray, metric: bool
) -> dict[str, float]:
    """ATE and RPE of world-to-camera poses (T, 3, 3), (T, 3) against the truth's: similarity-aligned, and (when
    ``metric``) rigidly aligned with the prediction's own scale."""
    pc, gc = camera_centres(rotation, translation), camera_centres(gt_rotation, gt_translation)
    length = float(np.linalg.norm(np.diff(gc, axis=0), axis=1).sum())
    out = {"path_m": length}
    kinds = [("sim", True), *([("metric", False)] if metric else [])]
    for name, with_scale in kinds:
        ate = ate_m(pc, gc, with_scale)
        out[f"ate_{name}_rmse_m"] = ate["rmse"]
        out[f"ate_{name}_mean_m"] = ate["mean"]
        out[f"ate_{name}_percent"] = 100 * ate["rmse"] / length if length > 0.01 else float("nan")  # a still path: no %
        r = rpe(rotation, translation, gt_rotation, gt_translation, with_scale)
        out[f"rpe_{name}_trans_m"] = r["trans_m"]
        out[f"rpe_{name}_rot_deg"] = r["rot_deg"]
    return out


def benchmark_camera(
    suite: str,
    seed: int,
    synth_dir: Path,
    source: str = "noisy",
    intrinsics: str = "guessed",
    colmap: bool = True,
    colmap_stride: int = 3,
    gap: tuple[int, int] | None = None,
    gap_kind: str = "blur",
    work: Path = Path("out/bench_camera"),
) -> dict:
    """The report (module docstring): per sequence and the means. ``gap``: (start, length) frames of every clip
    broken by ``gap_kind`` (:mod:`monocap.synth.breaks`; the broken copies written under ``work``) before it
    is tracked, to measure tracking through a break; the untracked frames are listed per sequence."""
    from monocap.body import load_body_model
    from monocap.camera.track import TrackingError, track_camera
    from monocap.evaluate.fit_bench import camera_intrinsics, suite_detections
    from monocap.fit.pipeline import fit_detections
    from monocap.fit.temporal import FitConfig
    from monocap.priors.gmm import GMMPrior, default_prior_path
    from monocap.synth.suites import ensure_suite
    from monocap.types import Camera
    from monocap.video import open_video

    info = ensure_suite(suite, seed, synth_dir)
    model = load_body_model("anny")
    prior = GMMPrior.load(default_prior_path("anny"))
    rows: dict[str, dict] = {}
    failed: dict[str, str] = {}
    for name in info["sequences"]:
        seq = synth_dir / suite / name
        gt = np.load(seq / "gt.npz")
        true = Camera.load(seq / "camera")
        video = open_video(seq / "frames.mp4")
        if gap is not None:
            from monocap.synth.breaks import break_video

            broken = work / "broken" / f"{name}_{gap_kind}_{gap[0]}_{gap[1]}.mp4"
            video = open_video(break_video(video, broken, gap[0], gap[1], gap_kind))
        det = suite_detections(seq, source)
        K = camera_intrinsics(gt, intrinsics)
        row: dict = {"camera": info["sequences"][name]["spec"]["camera"]}
        t0 = time.perf_counter()
        try:
            track = track_camera(video, det, K, refine_focal=intrinsics == "guessed")
        except TrackingError as err:
            failed[name] = str(err)
            rows[name] = row
            continue
        row["track_seconds"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        _, camera = fit_detections(det, K, model, prior, FitConfig(progress=False), track=track)
        row["fit_seconds"] = time.perf_counter() - t0
        ours = camera_errors(camera.rotation, camera.translation, true.rotation, true.translation, metric=True)
        row.update({f"monocap_{k}": v for k, v in ours.items() if k != "path_m"})
        row["path_m"] = ours["path_m"]
        row["monocap_focal_error_percent"] = 100 * (track.K[0, 0] / true.K[0, 0] - 1)
        row["monocap_focal_sigma_percent"] = 100 * track.focal_sigma
        row["monocap_registered"] = int(track.registered.sum())
        row["monocap_untracked"] = track.describe_untracked() or "none"
        row["monocap_rotation_only"] = track.rotation_only
        row["frames"] = track.num_frames
        if colmap:
            from monocap.camera.colmap import colmap_track

            ref = colmap_track(video, det, stride=colmap_stride)
            ok = ref.registered
            row["colmap_registered"] = int(ok.sum())
            row["colmap_seconds"] = ref.seconds
            if ok.sum() >= 3:
                errs = camera_errors(
                    ref.rotation[ok], ref.translation[ok], true.rotation[ok], true.translation[ok], False
                )
                row.update({f"colmap_{k}": v for k, v in errs.items() if k != "path_m"})
                row["colmap_focal_error_percent"] = 100 * (ref.focal / true.K[0, 0] - 1)
        rows[name] = row
    keys = sorted({k for r in rows.values() for k, v in r.items() if isinstance(v, (int, float)) and k != "camera"})
    mean = {k: float(np.nanmean([float(r.get(k, np.nan)) for r in rows.values()])) for k in keys}
    return {
        "suite": suite,
        "seed": seed,
        "source": source,
        "intrinsics": intrinsics,
        "gap": None if gap is None else {"start": gap[0], "length": gap[1], "kind": gap_kind},
        "colmap_stride": colmap_stride if colmap else None,
        "failed": failed,
        "mean": mean,
        "sequences": rows,
    }


def write_camera_report(report: dict, out: Path) -> Path:
    """``report.json`` and a ``report.md`` table into ``out``; returns the markdown's path."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    cols = [
        ("camera", "camera"),
        ("path (m)", "path_m"),
        ("ATE sim (%)", "monocap_ate_sim_percent"),
        ("ATE metric (%)", "monocap_ate_metric_percent"),
        ("ATE metric (m)", "monocap_ate_metric_rmse_m"),
        ("RPE (m)", "monocap_rpe_metric_trans_m"),
        ("RPE (deg)", "monocap_rpe_metric_rot_deg"),
        ("focal err (%)", "monocap_focal_error_percent"),
        ("focal sigma (%)", "monocap_focal_sigma_percent"),
        ("registered", "monocap_registered"),
        *([("untracked", "monocap_untracked")] if report.get("gap") else []),
        ("track (s)", "track_seconds"),
        ("COLMAP ATE sim (%)", "colmap_ate_sim_percent"),
        ("COLMAP focal err (%)", "colmap_focal_error_percent"),
        ("COLMAP registered", "colmap_registered"),
        ("COLMAP (s)", "colmap_seconds"),
    ]
    lines = [
        f"# monocap bench camera: suite {report['suite']} (seed {report['seed']}), {report['source']} detections, "
        f"{report['intrinsics']} intrinsics"
        + (
            f"; frames {report['gap']['start']}-{report['gap']['start'] + report['gap']['length'] - 1} of every clip "
            f"broken ({report['gap']['kind']})"
            if report.get("gap")
            else ""
        ),
        "",
        "| sequence | " + " | ".join(c for c, _ in cols) + " |",
        "|---" * (len(cols) + 1) + "|",
    ]

    def cell(v):
        if isinstance(v, str):
            return v
        return "" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.3g}"

    for name, r in [*report["sequences"].items(), ("**mean**", report["mean"])]:
        lines.append(f"| {name} | " + " | ".join(cell(r.get(k)) for _, k in cols) + " |")
    lines += ["", f"Failed: {len(report['failed'])}" + "".join(f"\n- {n}: {w}" for n, w in report["failed"].items())]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    return out / "report.md"
