"""``monocap refine RUN_DIR``: the refinement stage on the folder a ``monocap run`` wrote, with every output.

Reads ``video``, ``detections`` (with masks), ``motion`` and ``camera`` from the run folder (``motion_fit``
instead of ``motion`` when the folder was refined before, so refining twice starts from the fit again) and
writes into the output folder (default: the run folder):

- ``motion.npz/.json``: the refined motion (same contract), the fitted one kept as ``motion_fit.npz/.json``;
  both with ``vertices_cam`` and ``faces`` when the run saved vertices or ``save_vertices`` is asked;
- ``background.png`` (the recovered static scene) and ``scene_depth.npz`` (``depth_m``, (H, W) float32, metres,
  the depth used);
- ``scene.ply`` (the scene Gaussians, world frame) and ``human.ply`` (the human Gaussians on the body's rest
  pose, the motion's shape, in the body's canonical frame), 3DGS ``.ply`` layout;
- ``refine.json``: the settings, seconds per step, the loss per pass, the depth's source, and the overlap
  (IoU) of the fitted and of the refined body with the person mask, per frame and mean;
- ``overlay.mp4`` (the refined mesh), ``refine_sheet.png`` (fit beside refinement on six frames), and
  ``report.html`` with the before/after section.
"""

import json
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from monocap.errors import FormatError, RefineError
from monocap.refine.optimize import RefineConfig, VideoFrames, refine_motion

#: The settings ``refine.json`` records.
SETTINGS = ("scale", "epochs", "chunk", "lr", "halve_every", "lr_appearance", "ref_weight", "cagrad_c", "prior",
            "merge", "scene", "calibrate", "window")  # fmt: skip


@dataclass(frozen=True)
class RefineOptions:
    """config: the method's settings. depth: ``--depth DIR`` (see :func:`monocap.refine.depth.load_depth`).
    save_vertices: store the meshes in both motion records. overlay, report: write them."""

    config: RefineConfig = field(default_factory=RefineConfig)
    depth: Path | None = None
    save_vertices: bool = False
    overlay: bool = True
    report: bool = True


def motion_with(motion, model, pose: np.ndarray, translation: np.ndarray, camera, save_vertices: bool):
    """``motion`` (a fitted :class:`~monocap.types.Motion`) with a new pose and translation: joints in the world
    and in the static camera recomputed, and the mesh when ``save_vertices``."""
    shape = torch.as_tensor(motion.shape[:1], dtype=model.dtype)
    kps, joints, verts = [], [], []
    with torch.no_grad():
        for s in range(0, len(pose), 64):
            p = torch.as_tensor(pose[s : s + 64], dtype=model.dtype)
            tr = torch.as_tensor(translation[s : s + 64], dtype=model.dtype)
            out = model(p, shape, tr, with_vertices=save_vertices)
            kps.append(out.keypoints.double().numpy())
            joints.append(out.joints.double().numpy())
            if save_vertices:
                verts.append(out.vertices.double().numpy())
    world = np.concatenate([np.concatenate(kps), np.concatenate(joints)], axis=1)
    rot, t = camera.rotation[0], camera.translation[0]
    vertices = None
    if save_vertices:
        vertices = (np.concatenate(verts) @ rot.T + t).astype(np.float32)
    return replace(
        motion, pose=np.asarray(pose, dtype=np.float64), translation=np.asarray(translation, dtype=np.float64),
        joints_world=world, joints_cam=world @ rot.T + t, vertices_cam=vertices,
        faces=np.asarray(model.faces) if save_vertices else None,
    )  # fmt: skip


def mask_overlap(motion, model, camera, masks: np.ndarray) -> np.ndarray:
    """(T,) IoU of the body's silhouette (rendered with the camera) with the person mask, NaN where the mask is
    empty."""
    from monocap.body.base import posed_vertices
    from monocap.render.raster import silhouette

    rot, t = camera.rotation[0], camera.translation[0]
    h, w = masks.shape[1:]
    out = np.full(len(masks), np.nan)
    for i, v in enumerate(posed_vertices(model, motion.pose, motion.shape[0], motion.translation)):
        if not masks[i].any():
            continue
        sil = silhouette(v @ rot.T + t, model.faces, camera.K, h, w)
        out[i] = (sil & masks[i]).sum() / (sil | masks[i]).sum()
    return out


def human_gaussians_canonical(human, model, shape: np.ndarray):
    """The human Gaussians on the rest-pose mesh (canonical frame) as :class:`~monocap.splat.Gaussians`."""
    from monocap.splat import Gaussians

    faces = torch.as_tensor(np.asarray(model.faces, dtype=np.int64))
    with torch.no_grad():
        rest = model(model.zero_pose(1), torch.as_tensor(shape[None], dtype=model.dtype), with_vertices=True).vertices
        means, quats = human.posed(rest, faces)
        return Gaussians(means[0].float(), quats[0].float(), human.log_scales.exp().float(),
                         torch.full((len(faces),), human.opacity), human.colors.clamp(0, 1).float())  # fmt: skip


def refine_sheet(video, before, after, model, camera, out: Path, frames: int = 6) -> Path:
    """``refine_sheet.png``: ``frames`` evenly spaced frames, the fitted mesh (top) over the refined (bottom),
    cropped around the person."""
    import cv2

    from monocap.body.base import posed_vertices
    from monocap.export.overlay import draw_mesh

    picks = np.linspace(0, video.num_frames - 1, frames).round().astype(int)
    images = VideoFrames(video).get(picks)
    rot, t = camera.rotation[0], camera.translation[0]
    rows = []
    for motion, color in ((before, (255, 190, 120)), (after, (120, 220, 255))):
        tiles = []
        meshes = posed_vertices(model, motion.pose[picks], motion.shape[0], motion.translation[picks])
        for img, v in zip(images, meshes, strict=True):
            tiles.append(draw_mesh(img, v @ rot.T + t, model.faces, camera.K, color=color))
        rows.append(tiles)
    crops = []
    for k in range(len(picks)):
        diff = np.abs(rows[0][k].astype(int) - images[k]).sum(-1) + np.abs(rows[1][k].astype(int) - images[k]).sum(-1)
        ys, xs = np.nonzero(diff > 30)
        h, w = images[k].shape[:2]
        if len(ys) == 0:
            y0, y1, x0, x1 = 0, h, 0, w
        else:
            pad = 20
            y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad, h)
            x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad, w)
        col = np.concatenate([rows[0][k][y0:y1, x0:x1], rows[1][k][y0:y1, x0:x1]], axis=0)
        scale = 400 / col.shape[0]
        crops.append(cv2.resize(col, (max(1, round(col.shape[1] * scale)), 400)))
    sheet = np.concatenate(crops, axis=1)
    cv2.imwrite(str(out), sheet[..., ::-1])
    return out


def refine_run(run_dir: Path, out: Path | None = None, options: RefineOptions | None = None, progress=True) -> dict:
    """Refine the run in ``run_dir`` into ``out`` (default: the same folder); returns ``refine.json``'s record."""
    from tqdm import tqdm

    from monocap.body import load_body_model
    from monocap.pipeline import shipped_motion_prior
    from monocap.refine.depth import load_depth
    from monocap.splat.ply import save_ply
    from monocap.types import Camera, Detections, Motion, Video

    options = options or RefineOptions()
    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir
    if not run_dir.is_dir():
        raise FormatError(f"{run_dir}: not a folder (give the output folder of a monocap run)")
    t0 = time.perf_counter()
    video = Video.load(run_dir / "video")
    det = Detections.load(run_dir / "detections")
    fitted_path = run_dir / ("motion_fit" if (run_dir / "motion_fit.npz").is_file() else "motion")
    motion = Motion.load(fitted_path)
    camera = Camera.load(run_dir / "camera")
    if not camera.static:
        raise RefineError(
            f"{run_dir}: the camera of this run moves (camera.json is not static); refinement (002) needs a static "
            "camera, whose background is one image"
        )
    if det.masks is None:
        raise RefineError(f"{run_dir}: the detections hold no person masks; refinement needs them")
    if not (det.num_frames == motion.num_frames == video.num_frames):
        raise RefineError(f"{run_dir}: video, detections and motion have different frame counts")
    if not Path(video.source).exists():
        raise FormatError(f"{run_dir}: the run's video {video.source} is not there any more")
    model = load_body_model(motion.body_model)
    prior = shipped_motion_prior(model) if options.config.prior else None
    notes = []
    if options.config.prior and prior is None:
        notes.append(f"no motion prior for {model.name}: refined without L_ref")
    problem = None if prior is None else prior.rate_problem(motion.fps, motion.num_frames)
    if problem is not None:
        notes.append(f"{problem}: without L_ref")
        prior = None
    elif prior is not None and abs(motion.fps / prior.fps - 1) > 0.01:
        notes.append(f"L_ref's reference denoised at the prior's {prior.fps:g} frames/s (the clip at {motion.fps:g})")
    depth = None if options.depth is None else load_depth(options.depth, video.num_frames, video.image_size)
    bar = tqdm(total=None, desc="refine", unit="step", disable=None if progress else True)

    def tick(_name, done, total):
        bar.total = total
        bar.n = done
        bar.refresh()

    result = refine_motion(VideoFrames(video), det.masks, motion, camera, model, options.config, depth, prior, tick)
    bar.close()
    save_vertices = options.save_vertices or motion.vertices_cam is not None
    before = motion_with(motion, model, motion.pose, motion.translation, camera, save_vertices)
    after = motion_with(motion, model, result.pose, result.translation, camera, save_vertices)
    out.mkdir(parents=True, exist_ok=True)
    before.save(out / "motion_fit")
    import cv2

    cv2.imwrite(str(out / "background.png"), result.background.image[..., ::-1])
    from monocap.types import write_npz

    write_npz(out / "scene_depth.npz", {"depth_m": result.depth})
    if result.scene is not None:
        save_ply(result.scene, out / "scene.ply")
    save_ply(human_gaussians_canonical(result.human, model, motion.shape[0]), out / "human.ply")
    iou_before = mask_overlap(before, model, camera, det.masks)
    iou_after = mask_overlap(after, model, camera, det.masks)
    cfg = options.config
    record = {
        "run": str(run_dir),
        "frames": int(motion.num_frames),
        "settings": {k: getattr(cfg, k) for k in SETTINGS},
        "perturb": cfg.mode.perturb,
        "motion_prior": prior is not None,
        "depth": result.depth_summary,
        "loss_rgb_per_pass": [round(x, 8) for x in result.loss_rgb],
        "visible_joint_share": round(float(result.visible.mean()), 4),
        "mask_iou_fit": round(float(np.nanmean(iou_before)), 4) if np.isfinite(iou_before).any() else None,
        "mask_iou_refined": round(float(np.nanmean(iou_after)), 4) if np.isfinite(iou_after).any() else None,
        "mask_iou_fit_per_frame": [None if not np.isfinite(x) else round(float(x), 4) for x in iou_before],
        "mask_iou_refined_per_frame": [None if not np.isfinite(x) else round(float(x), 4) for x in iou_after],
        "seconds": result.seconds,
        "notes": notes,
    }
    sheet = refine_sheet(video, before, after, model, camera, out / "refine_sheet.png")
    if options.overlay:
        from monocap.export.overlay import write_overlay

        write_overlay(video, after, camera, out / "overlay.mp4", model, "mesh", det, progress)
    record["seconds"]["total"] = round(time.perf_counter() - t0, 2)
    if options.report:
        from monocap.export.report import write_report

        summary = {
            "video": f"{video.source} ({video.width}x{video.height}, {video.num_frames} frames at {video.fps:.3f} fps)",
            "refinement": "002: joint rendering of scene and body Gaussians, motion prior, gradient merging",
            "depth": result.depth_summary.get("source", ""),
            "mask IoU (fit -> refined)": f"{record['mask_iou_fit']} -> {record['mask_iou_refined']}",
        }
        write_report(out / "report.html", after, det, record["seconds"], summary, camera=camera,
                     refine={"iou_fit": iou_before, "iou_refined": iou_after, "sheet": sheet})  # fmt: skip
    after.save(out / "motion")  # last: a folder with the refined motion has every other output
    (out / "refine.json").write_text(json.dumps(record, indent=2) + "\n")
    if out != run_dir:
        for name in ("video", "detections", "camera"):
            for suffix in (".npz", ".json"):
                src = run_dir / f"{name}{suffix}"
                if src.is_file():
                    shutil.copy2(src, out / src.name)
    if options.report:  # the 3D view, now with the scene's Gaussians and the refined body
        from monocap.export.view import refresh_view

        refresh_view(out, model)
    return record
