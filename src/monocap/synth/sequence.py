"""One synthetic sequence: a person (Anny), a motion, a room, a camera; rendered with complete ground truth.

Files written to the sequence folder (documented in the README):
``frames.mp4``, ``gt.npz``, ``masks.npz``, ``depth.npz``, ``background.npz``, ``detections_gt.npz/.json``,
``detections_noisy.npz/.json``, ``camera.npz/.json`` and ``sequence.json`` (the spec and a summary). The
folder is built under a temporary name and renamed when complete.
"""

import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from monocap.body.anny_body import AnnyBody
from monocap.geometry import project_points as project
from monocap.layout import COCO23_NAMES, LAYOUT_COCO23
from monocap.render.raster import vertex_normals
from monocap.synth.cameras import camera_trajectory, intrinsics_from_fov
from monocap.synth.noise import NoiseConfig, simulate_detections
from monocap.synth.person import sample_person
from monocap.synth.render import (
    Mesh,
    add_sensor_noise,
    concat_meshes,
    motion_blur,
    pack_textures,
    render,
    render_depth_label,
)
from monocap.synth.scene import make_room
from monocap.types import Camera, Detections, write_npz
from monocap.video import write_video

GRAVITY = np.array([0.0, -1.0, 0.0])  # unit direction of gravity in the world frame
GROUND_PLANE = np.array([0.0, 1.0, 0.0, 0.0])  # (n, d): n . x + d = 0, n pointing up


@dataclass(frozen=True)
class SequenceSpec:
    """What to render. motion: ``procedural:KIND`` or ``bvh:PATH[@START]`` (START: first frame at 30 fps).
    camera: ``static`` or a moving kind (shake, pan, orbit, walk). occluder: None, ``table`` or ``pillar``."""

    name: str
    motion: str
    camera: str
    frames: int
    width: int = 640
    height: int = 480
    fps: float = 30.0
    seed: int = 0
    occluder: str | None = None
    fov_deg: float | None = None  # None: drawn in [50, 70]
    supersample: int = 2
    sensor_noise: bool = True
    blur: bool = True
    crf: int = 23
    bvh_scale: float | None = None  # metres per BVH unit for the root path; None: from the leg length
    save_png: bool = False  # also write frames/000000.png ...
    distance_scale: float = 1.0  # camera distance multiplier (> 1: a distant, small person)
    #: A BVH motion's span put on the ground by itself (its lowest foot on the floor), not the whole clip: a
    #: span where the person sits on something that is not rendered.
    reground: bool = False


def _person_mesh(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, label: int = 1) -> Mesh:
    """A person's mesh for the renderer, its faces labelled ``label`` (1; person ``i`` of a crowd: ``i + 1``)."""
    return Mesh(
        vertices=vertices,
        faces=faces,
        colors=colors,
        normals=vertex_normals(vertices, faces),
        uv=np.zeros((len(vertices), 2)),
        face_texture=np.full(len(faces), -1, dtype=np.int64),
        face_label=np.full(len(faces), label, dtype=np.int8),
    )


def motion_for(spec: SequenceSpec, body: AnnyBody, shape: np.ndarray, rng: np.random.Generator):
    """(pose (T, 22, 3), translation (T, 3)) for the spec's motion, T = spec.frames, grounded."""
    from monocap.synth.motions import procedural_motion

    kind, _, arg = spec.motion.partition(":")
    if kind == "procedural":
        return procedural_motion(arg, body, shape, spec.frames, spec.fps, rng)
    if kind == "bvh":
        from monocap.mocap.bvh import read_bvh
        from monocap.mocap.retarget import retarget_bvh

        path, _, start = arg.partition("@")
        motion = retarget_bvh(read_bvh(path), body, shape, fps=spec.fps, scale=spec.bvh_scale, name=Path(path).stem)
        first = int(start or 0)
        if len(motion.pose) < first + spec.frames:
            raise ValueError(f"{path}: {len(motion.pose)} frames at {spec.fps} fps, need {first + spec.frames}")
        pose = motion.pose[first : first + spec.frames]
        translation = motion.translation[first : first + spec.frames].copy()
        translation[:, [0, 2]] -= translation[:, [0, 2]].mean(axis=0)
        if spec.reground:
            from monocap.mocap.retarget import ground

            translation = ground(body, shape, pose, translation)
        return pose, translation
    raise ValueError(f"unknown motion source {spec.motion!r}")


def _in_view_fraction(kp_cam: np.ndarray, K: np.ndarray, size: tuple[int, int], margin: float = 0.0) -> float:
    uv = project(kp_cam, K)
    w, h = size
    ok = (
        (uv[..., 0] >= -margin)
        & (uv[..., 0] <= w - 1 + margin)
        & (uv[..., 1] >= -margin)
        & (uv[..., 1] <= h - 1 + margin)
    )
    ok &= kp_cam[..., 2] > 0.1
    return float(ok.all(axis=1).mean())


#: Changes whenever the simulated detections change; a suite rendered under another version has its
#: ``detections_noisy`` simulated again (``monocap.synth.suites.ensure_suite``), the rest kept.
NOISE_VERSION = 2


def noisy_detections(exact: Detections, seed: int) -> Detections:
    """The simulated detector's output (:mod:`monocap.synth.noise`) for a sequence's exact detections
    (``detections_gt``: x, y and 1 where visible), from its own stream of the sequence's ``seed``."""
    rng = np.random.default_rng([seed, 7])
    noisy = simulate_detections(exact.keypoints.astype(np.float64), exact.image_size, rng, NoiseConfig())
    return Detections(noisy, LAYOUT_COCO23, exact.image_size, exact.fps, exact.frame_indices)


def render_sequence(spec: SequenceSpec, body: AnnyBody, out_dir: Path, progress=None) -> dict:
    """Render ``spec`` into ``out_dir/spec.name``; returns the summary written to ``sequence.json``."""
    rng = np.random.default_rng(spec.seed)
    size = (spec.width, spec.height)
    person = sample_person(body, rng)
    pose, translation = motion_for(spec, body, person.shape, rng)
    t = spec.frames
    with torch.no_grad():
        out = body(
            torch.as_tensor(pose, dtype=body.dtype),
            torch.as_tensor(person.shape[None], dtype=body.dtype),
            torch.as_tensor(translation, dtype=body.dtype),
            with_vertices=True,
        )
    vertices = out.vertices.double().numpy()
    keypoints_world = out.keypoints.double().numpy()
    joints_world = out.joints.double().numpy()
    faces = body.faces

    fov = spec.fov_deg if spec.fov_deg is not None else float(rng.uniform(50, 70))
    K = intrinsics_from_fov(fov, size)
    for _attempt in range(20):  # place the camera so that the person stays in view
        w2c, eye = camera_trajectory(spec.camera, rng, translation, spec.fps, spec.distance_scale)
        kp_cam = np.einsum("tij,tkj->tki", w2c[:, :3, :3], keypoints_world) + w2c[:, None, :3, 3]
        if _in_view_fraction(kp_cam, K, size, margin=-0.03 * spec.height) >= 0.98:
            break
    else:
        raise RuntimeError(f"{spec.name}: could not place a camera that keeps the person in view")
    cam_path = np.einsum("tji,tj->ti", w2c[:, :3, :3], -w2c[:, :3, 3])  # camera centres: -R^T t
    scene = make_room(rng, _region(translation), eye, spec.occluder, translation, cam_path)
    textures = pack_textures(scene.textures)

    tmp = out_dir / f".{spec.name}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    h, w = spec.height, spec.width
    depth_mm = np.zeros((t, h, w), dtype=np.uint16)
    visible = np.zeros((t, h, w), dtype=bool)
    amodal = np.zeros((t, h, w), dtype=bool)
    static = spec.camera == "static"
    n_bg = 1 if static else t
    bg_image = np.zeros((n_bg, h, w, 3), dtype=np.uint8)
    bg_depth = np.zeros((n_bg, h, w), dtype=np.uint16)
    scene_depth_frames = []
    keypoints2d = np.zeros((t, len(COCO23_NAMES), 3))
    self_occluded = np.zeros((t, len(COCO23_NAMES)), dtype=bool)
    start = time.perf_counter()

    def frames():
        for i in range(t):
            pm = _person_mesh(vertices[i], faces, person.colors)
            frame = render(
                concat_meshes([scene.mesh, pm]), textures, K, w2c[i], size, scene.light, supersample=spec.supersample
            )
            p_depth, _ = render_depth_label(pm, K, w2c[i], size)
            if i == 0 or not static:
                b = 0 if static else i
                bg = render(scene.mesh, textures, K, w2c[i], size, scene.light, supersample=1)
                bg_image[b] = _to_uint8(bg.rgb)
                bg_depth[b] = _to_mm(bg.depth)
                scene_depth_frames.append(bg.depth)
            s_depth = scene_depth_frames[0 if static else i]
            depth_mm[i] = _to_mm(frame.depth)
            visible[i] = frame.label == 1
            amodal[i] = np.isfinite(p_depth)
            kc = kp_cam[i]
            uv = project(kc, K)
            ix = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
            iy = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
            inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1) & (kc[:, 2] > 0.05)
            unoccluded = s_depth[iy, ix] > kc[:, 2] - 0.02
            keypoints2d[i, :, :2] = uv
            keypoints2d[i, :, 2] = inside & unoccluded
            self_occluded[i] = inside & (p_depth[iy, ix] < kc[:, 2] - 0.15)
            rgb = frame.rgb
            if spec.blur and i > 0:
                shift = (
                    project(kp_cam[i, :1], K)[0]
                    - project((w2c[i - 1, :3, :3] @ keypoints_world[i, 0] + w2c[i - 1, :3, 3])[None], K)[0]
                )
                rgb = motion_blur(rgb, (0.5 * shift[0], 0.5 * shift[1]))
            if spec.sensor_noise:
                rgb = add_sensor_noise(rgb, rng)
            if progress is not None:
                progress.update(1)
            image = _to_uint8(rgb)
            if spec.save_png:
                import cv2

                (tmp / "frames").mkdir(exist_ok=True)
                cv2.imwrite(str(tmp / "frames" / f"{i:06d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            yield image

    write_video(tmp / "frames.mp4", frames(), spec.fps, crf=spec.crf)
    seconds = time.perf_counter() - start

    joint_names = np.array(list(COCO23_NAMES) + [f"{n}_joint" for n in body.joint_names])
    j_world = np.concatenate([keypoints_world, joints_world], axis=1)
    j_cam = np.einsum("tij,tkj->tki", w2c[:, :3, :3], j_world) + w2c[:, None, :3, 3]
    gt = dict(
        K=K,
        world_to_cam=w2c,
        gravity=GRAVITY,
        ground_plane=GROUND_PLANE,
        image_size=np.array(size),
        fps=np.array(spec.fps),
        body_model=np.array(body.name),
        pose=pose,
        shape=person.shape,
        translation=translation,
        joints_world=j_world,
        joints_cam=j_cam,
        joint_names=joint_names,
        keypoints2d=keypoints2d,
        keypoint_names=np.array(COCO23_NAMES),
        self_occluded=self_occluded,
    )
    write_npz(tmp / "gt.npz", gt)
    write_npz(tmp / "masks.npz", {"visible": visible, "amodal": amodal, "occlusion": amodal & ~visible}, 1)
    write_npz(tmp / "depth.npz", {"depth_mm": depth_mm}, 1)
    if static:
        write_npz(tmp / "background.npz", {"image": bg_image, "depth_mm": bg_depth}, 1)
    else:
        write_video(tmp / "background.mp4", iter(bg_image), spec.fps, crf=18)
        write_npz(tmp / "background.npz", {"depth_mm": bg_depth}, 1)
    Camera(K, w2c[:, :3, :3], w2c[:, :3, 3], size, static).save(tmp / "camera")
    frame_indices = np.arange(t)
    exact = Detections(keypoints2d.astype(np.float32), LAYOUT_COCO23, size, spec.fps, frame_indices, masks=visible)
    exact.save(tmp / "detections_gt")
    noisy_detections(exact, spec.seed).save(tmp / "detections_noisy")
    summary = {
        "spec": asdict(spec),
        "fov_deg": fov,
        "phenotype": dict(zip(body.shape_names, person.shape.round(4).tolist(), strict=True)),
        "long_sleeves": person.long_sleeves,
        "shorts": person.shorts,
        "occluders": list(scene.occluders),
        "render_seconds": round(seconds, 2),
        "render_fps": round(t / seconds, 2),
        "visible_keypoint_fraction": round(float(keypoints2d[..., 2].mean()), 3),
        "occluded_person_pixel_fraction": round(float((amodal & ~visible).sum() / max(amodal.sum(), 1)), 3),
    }
    (tmp / "sequence.json").write_text(json.dumps(summary, indent=2) + "\n")
    final = out_dir / spec.name
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    return summary


def _region(translation: np.ndarray) -> tuple[float, float, float, float]:
    return (
        float(translation[:, 0].min() - 0.5),
        float(translation[:, 0].max() + 0.5),
        float(translation[:, 2].min() - 0.5),
        float(translation[:, 2].max() + 0.5),
    )


def _to_uint8(rgb: np.ndarray) -> np.ndarray:
    return np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8)


def _to_mm(depth: np.ndarray) -> np.ndarray:
    """Metres -> uint16 millimetres; 0 where there is no surface (or beyond 65.5 m)."""
    mm = np.where(np.isfinite(depth), np.round(depth * 1000), 0)
    return np.where(mm < 65535, mm, 0).astype(np.uint16)
