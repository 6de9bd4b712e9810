"""``monocap reconstruct``: the online reconstruction (001) of a ``monocap run`` folder with a moving camera.

``reconstruct_run(run_dir, out, options)`` reads what the run wrote (video, detections with masks, the
tracked camera, the fitted motion in its world frame), works at ``size`` (default 320x240: the intrinsics are
the video's, scaled), and writes into ``out``:

- ``camera.npz/.json`` (the tracked path; the video's intrinsics) and ``camera_tum.txt``;
- ``motion.npz/.json`` (the tracked pose, world frame, the same contract as ``monocap run``'s);
- ``scene.ply`` (3DGS layout) and ``avatar.ply`` (the canonical avatar Gaussians in the 3DGS layout, plus
  ``lbs_0`` ... ``lbs_{N-1}``: each Gaussian's skinning weights over the rig's N nodes, names in
  ``reconstruct.json``'s ``rig_nodes``);
- ``avatar_net.pt`` (the deformation network; :func:`monocap.online.avatar.load_avatar_net`);
- ``render.mp4`` (every frame rendered from its tracked camera at the working size), ``keyframes.json``,
  ``render_sheet.png`` (four frames that were not keyframes: the input beside the rendering) and
  ``report.html`` (with the reconstruction's section: PSNR / SSIM per frame and the sheet);
- ``reconstruct.json``: settings, seconds per part, throughput, the keyframes whose images were kept for the
  final refinement (``keyframes_kept``), the process's peak memory (``peak_rss_mb``; with mapping in a
  second process, that one's in ``peak_rss_mb_mapping_process``: the largest child's), and per frame PSNR /
  SSIM of the rendering against the input, whole and human-only (inside the person mask, the rest of both
  images black), with their means over the frames that were not keyframes.
"""

import json
import resource
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from monocap.errors import FormatError
from monocap.geometry import resized_intrinsics
from monocap.online.system import Inputs, OnlineReconstruction, ReconstructConfig, ReconstructError

#: The smallest clip the reconstruction takes (frames).
MIN_FRAMES = 5


@dataclass(frozen=True)
class ReconstructOptions:
    """size: (width, height) of the working images (None: the video's). render: write ``render.mp4``.
    save_vertices: store the tracked mesh (``vertices_cam``, ``faces``) in ``motion.npz``. report: write
    ``report.html`` (the run's summary, the camera's and the person's paths, and the reconstruction's section)."""

    config: ReconstructConfig = field(default_factory=ReconstructConfig)
    size: tuple[int, int] | None = (320, 240)
    render: bool = True
    save_vertices: bool = False
    report: bool = True


def working_size(video_size: tuple[int, int], size: tuple[int, int] | None) -> tuple[int, int]:
    if size is None:
        return video_size
    w, h = size
    if w < 32 or h < 32:
        raise ReconstructError(f"--size {w}x{h}: too small (at least 32x32)")
    return int(w), int(h)


class _Resized:
    """Frames (or masks) of a run decoded on demand and resized to the working size."""

    def __init__(self, source, size: tuple[int, int], nearest: bool, get) -> None:
        self.source, self.size, self.nearest, self._get = source, size, nearest, get
        self._cache: dict[int, np.ndarray] = {}

    def __getitem__(self, t: int) -> np.ndarray:
        import cv2

        if t not in self._cache:
            img = self._get(t)
            interp = cv2.INTER_NEAREST if self.nearest else cv2.INTER_AREA
            out = cv2.resize(img.astype(np.uint8), self.size, interpolation=interp)
            self._cache = {k: v for k, v in self._cache.items() if k >= t - 1}  # the previous frame stays
            self._cache[t] = out.astype(bool) if self.nearest else out
        return self._cache[t]


def ssim_psnr(pred: np.ndarray, target: np.ndarray, mask: np.ndarray | None = None) -> tuple[float, float]:
    """PSNR (dB) and SSIM of two (H, W, 3) uint8 images; with ``mask`` (H, W) both are black outside it and
    PSNR averages over the mask's pixels only (NaN when it is empty)."""
    from monocap.evaluate.image import psnr_db, ssim

    p, g = pred.astype(np.float64) / 255.0, target.astype(np.float64) / 255.0
    if mask is None:
        return psnr_db(p, g), ssim(p, g)
    if not mask.any():
        return float("nan"), float("nan")
    p, g = p * mask[..., None], g * mask[..., None]
    mse = float(((p - g) ** 2)[mask].mean())
    return (10 * np.log10(1.0 / max(mse, 1e-12))), ssim(p, g)


def _motion_and_camera(recon: OnlineReconstruction, motion, camera, model, save_vertices: bool):
    """The tracked motion (world frame; with the mesh in each frame's camera when ``save_vertices``) and camera
    (the video's intrinsics) as records."""
    from monocap.types import Camera

    rot = recon.cameras[:, :3, :3]
    u, _, vt = np.linalg.svd(rot)
    rot = u @ vt
    cam = Camera(camera.K, rot, recon.cameras[:, :3, 3], camera.image_size, False)
    shape = torch.as_tensor(motion.shape[:1], dtype=model.dtype)
    kps, joints = [], []
    with torch.no_grad():
        for s in range(0, len(recon.poses), 64):
            out = model(torch.as_tensor(recon.poses[s : s + 64], dtype=model.dtype), shape,
                        torch.as_tensor(recon.translations[s : s + 64], dtype=model.dtype))  # fmt: skip
            kps.append(out.keypoints.double().numpy())
            joints.append(out.joints.double().numpy())
    world = np.concatenate([np.concatenate(kps), np.concatenate(joints)], axis=1)
    cam_joints = np.einsum("tij,tnj->tni", rot, world) + recon.cameras[:, None, :3, 3]
    vertices = None
    if save_vertices:
        from monocap.body.base import posed_vertices

        verts = posed_vertices(model, recon.poses, motion.shape[0], recon.translations)
        vertices = np.stack([v @ r.T + t for v, r, t in zip(verts, rot, recon.cameras[:, :3, 3], strict=True)])
        vertices = vertices.astype(np.float32)
    faces = np.asarray(model.faces) if save_vertices else None
    new = replace(motion, pose=recon.poses.copy(), translation=recon.translations.copy(), joints_world=world,
                  joints_cam=cam_joints, vertices_cam=vertices, faces=faces)  # fmt: skip
    return new, cam


def save_avatar_ply(avatar, path: Path) -> None:
    """The canonical avatar Gaussians in the 3DGS ``.ply`` layout with ``lbs_i`` properties (module doc)."""
    from monocap.splat import Gaussians
    from monocap.splat.ply import save_ply

    with torch.no_grad():
        q = torch.nn.functional.normalize(avatar.quats, dim=-1)
        g = Gaussians(avatar.means.detach().clone(), q, avatar.log_scales.exp(),
                      torch.sigmoid(avatar.opacity_logits), avatar.colors.clamp(0, 1))  # fmt: skip
        save_ply(g, path)
        weights = avatar.lbs_weights().numpy().astype(np.float32)
    _append_ply_properties(path, {f"lbs_{i}": weights[:, i] for i in range(weights.shape[1])})


def _append_ply_properties(path: Path, columns: dict[str, np.ndarray]) -> None:
    """Add float properties to a binary little-endian vertex-only ``.ply`` (rewritten in place)."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    props = [line for line in header if line.startswith("property float ")]
    n = int(next(line for line in header if line.startswith("element vertex")).split()[-1])
    body = np.frombuffer(data[end:], dtype="<f4").reshape(n, len(props))
    extra = np.stack(list(columns.values()), axis=1).astype("<f4")
    lines = [line for line in header if line != "end_header"] + [f"property float {k}" for k in columns]
    out = ("\n".join(lines) + "\nend_header\n").encode("ascii") + np.hstack([body, extra]).astype("<f4").tobytes()
    path.write_bytes(out)


def reconstruct_run(run_dir: Path, out: Path | None = None, options: ReconstructOptions | None = None,
                    progress: bool = True) -> dict:  # fmt: skip
    """Reconstruct the run in ``run_dir`` into ``out`` (default: ``run_dir/reconstruct``); returns the
    record written to ``reconstruct.json``."""
    from tqdm import tqdm

    from monocap.body import load_body_model
    from monocap.export.tum import write_tum
    from monocap.online.avatar import save_avatar_net
    from monocap.priors.gmm import load_prior
    from monocap.refine.optimize import VideoFrames
    from monocap.splat import Gaussians
    from monocap.splat.ply import save_ply
    from monocap.types import Camera, Detections, Motion, Video

    options = options or ReconstructOptions()
    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir / "reconstruct"
    if not run_dir.is_dir():
        raise FormatError(f"{run_dir}: not a folder (give the output folder of a monocap run)")
    t0 = time.perf_counter()
    video = Video.load(run_dir / "video")
    det = Detections.load(run_dir / "detections")
    motion = Motion.load(run_dir / "motion")
    camera = Camera.load(run_dir / "camera")
    if camera.static:
        raise ReconstructError(
            f"{run_dir}: the camera of this run stands still (camera.json is static); the online reconstruction "
            "(001) is for moving cameras: use `monocap refine` (002) for a still one"
        )
    if det.masks is None:
        raise ReconstructError(f"{run_dir}: the detections hold no person masks; the reconstruction needs them")
    if not (det.num_frames == motion.num_frames == video.num_frames == camera.num_frames):
        raise ReconstructError(f"{run_dir}: video, detections, motion and camera have different frame counts")
    if video.num_frames < MIN_FRAMES:
        raise ReconstructError(f"{run_dir}: {video.num_frames} frames; the reconstruction needs at least {MIN_FRAMES}")
    if motion.observed is not None and not motion.observed.any():
        raise ReconstructError(f"{run_dir}: no person was seen in any frame")
    if not Path(video.source).exists():
        raise FormatError(f"{run_dir}: the run's video {video.source} is not there any more")
    model = load_body_model(motion.body_model)
    if not model.has_skin_rig:
        raise ReconstructError(f"{model.name}: the avatar needs a body model with a skinning rig (anny)")
    size = working_size(camera.image_size, options.size)
    sx, sy = size[0] / camera.image_size[0], size[1] / camera.image_size[1]
    frames_src = VideoFrames(video)
    frames = _Resized(frames_src, size, False, lambda t: frames_src.get(np.array([t]))[0])
    masks = _Resized(det.masks, size, True, lambda t: np.asarray(det.masks[t]).astype(np.uint8))
    kp = det.keypoints.astype(np.float64).copy()
    kp[..., 0] = (kp[..., 0] + 0.5) * sx - 0.5
    kp[..., 1] = (kp[..., 1] + 0.5) * sy - 0.5
    from monocap.camera.track import CameraTrack
    from monocap.online.system import tracked_points_world

    tracker = CameraTrack.load(run_dir / "camera_tracker") if (run_dir / "camera_tracker.npz").is_file() else None
    points = tracked_points_world(tracker, camera)
    inputs = Inputs(frames, masks, kp, resized_intrinsics(camera.K, camera.image_size, size), camera.world_to_cam,
                    motion.pose, motion.translation, motion.shape[0], motion.fps, points)  # fmt: skip
    bars: dict[str, tqdm] = {}

    def tick(name, done, total, loss):
        if not progress:
            return
        if name not in bars:
            bars[name] = tqdm(total=total, desc=name, unit="frame" if name == "track" else "step", leave=False)
        bar = bars[name]
        bar.total = total
        bar.n = done + 1
        bar.set_postfix(loss=f"{loss:.4f}", refresh=False)
        bar.refresh()

    recon = OnlineReconstruction(inputs, model, options.config, load_prior(model), tick)
    recon.run()
    recon.final_refine()
    for bar in bars.values():
        bar.close()
    seconds = dict(recon.seconds)
    seconds["online"] = seconds.pop("online_wall")  # wall clock of tracking and mapping (concurrent or not)
    tmp = out.parent / f".{out.name}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    save_vertices = options.save_vertices or motion.vertices_cam is not None
    new_motion, new_camera = _motion_and_camera(recon, motion, camera, model, save_vertices)
    new_camera.save(tmp / "camera")
    write_tum(new_camera, np.asarray(video.timestamps), tmp / "camera_tum.txt")
    s = recon.scene
    with torch.no_grad():
        quats = torch.nn.functional.normalize(s.quats, dim=-1)
        opacities, colors = torch.sigmoid(s.logits), s.colors.clamp(0, 1)
        scene = Gaussians(s.means.detach().clone(), quats, s.log_scales.exp(), opacities, colors)
        save_ply(scene, tmp / "scene.ply")
    save_avatar_ply(recon.avatar, tmp / "avatar.ply")
    save_avatar_net(recon.avatar.net, tmp / "avatar_net.pt")
    keyframes = sorted(recon.keyframes.all)
    reasons = {str(k): recon.keyframes.reasons[k] for k in keyframes}
    (tmp / "keyframes.json").write_text(json.dumps({"keyframes": keyframes, "reasons": reasons}, indent=1) + "\n")
    rows = []
    render_start = time.perf_counter()
    held_frames = [t for t in range(recon.num_frames) if t not in recon.keyframes.reasons] or list(
        range(recon.num_frames)
    )
    picks = {held_frames[i] for i in np.linspace(0, len(held_frames) - 1, min(4, len(held_frames))).astype(int)}
    tiles = []

    def rendered():
        for t in range(recon.num_frames):
            img, _ = recon.render_frame(t)
            target, m = frames[t], masks[t]
            if t in picks:
                tiles.append(np.hstack([target, img]))
            p_all, s_all = ssim_psnr(img, target)
            p_h, s_h = ssim_psnr(img, target, m)
            rows.append({"frame": t, "keyframe": t in recon.keyframes.reasons, "psnr": p_all, "ssim": s_all,
                         "psnr_human": p_h, "ssim_human": s_h})  # fmt: skip
            yield img

    if options.render:
        from monocap.video import write_video

        write_video(tmp / "render.mp4", rendered(), motion.fps)
    else:
        for _ in rendered():
            pass
    seconds["render"] = time.perf_counter() - render_start
    held = [r for r in rows if not r["keyframe"]] or rows

    def mean(key):
        vals = [r[key] for r in held if np.isfinite(r[key])]
        return round(float(np.mean(vals)), 3) if vals else None

    cfg = options.config
    child_rss = None
    if cfg.concurrency == "processes":
        child_rss = round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, 1)
    seconds = {k: round(v, 2) for k, v in seconds.items()}
    seconds["total"] = round(time.perf_counter() - t0, 2)
    record = {
        "run": str(run_dir),
        "frames": recon.num_frames,
        "size": list(size),
        "settings": {k: v for k, v in asdict(cfg).items() if k not in ("keyframes", "avatar")},
        "keyframe_rules": asdict(cfg.keyframes),
        "avatar": asdict(cfg.avatar),
        "avatar_gaussians": len(recon.avatar),
        "scene_gaussians": len(recon.scene),
        "rig_nodes": list(model.skin_rig(motion.shape[0]).names),
        "keyframes": keyframes,
        "depth_sources": {str(k): v for k, v in sorted(recon.depth_sources.items())},
        "tracked_points": 0 if points is None else len(points),
        "held_out_frames": len([r for r in rows if not r["keyframe"]]),
        "psnr": mean("psnr"), "ssim": mean("ssim"), "psnr_human": mean("psnr_human"), "ssim_human": mean("ssim_human"),
        "online_frames_per_second": round(recon.num_frames / max(seconds["online"], 1e-9), 4),
        "seconds": seconds,
        "keyframes_kept": len(recon.kf_data),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "peak_rss_mb_mapping_process": child_rss,
        "per_frame": [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()} for r in rows],
    }  # fmt: skip
    import cv2

    cv2.imwrite(str(tmp / "render_sheet.png"), np.vstack(tiles)[..., ::-1])
    if options.report:
        from monocap.export.report import write_report

        summary = {
            "video": f"{video.source} ({video.width}x{video.height}, {video.num_frames} frames at {video.fps:.3f} fps)",
            "reconstruction": f"001: online tracking and mapping of scene and avatar, at {size[0]}x{size[1]}",
            "held-out frames (not keyframes)": f"{record['held_out_frames']} of {recon.num_frames}",
            "held-out PSNR / SSIM": f"{record['psnr']} dB / {record['ssim']}",
            "held-out human-only PSNR / SSIM": f"{record['psnr_human']} dB / {record['ssim_human']}",
        }
        timings = {k: v for k, v in seconds.items() if k not in ("online", "total")}
        write_report(tmp / "report.html", new_motion, det, timings, summary, camera=new_camera,
                     reconstruct={**record, "sheet": tmp / "render_sheet.png"})  # fmt: skip
    new_motion.save(tmp / "motion")
    (tmp / "reconstruct.json").write_text(json.dumps(record, indent=1, allow_nan=True) + "\n")
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return record
