"""Synthetic scenes with several people (``monocap synth --suite crowd``), with ground truth per person.

The subject (person 0) performs a motion near the middle of the room, facing a static camera; the others walk
straight across the view at other depths: in front of the subject (hiding them as they pass), behind them, and
crossing each other. Each person is its own sampled body and clothes.

Files (beside the single-person sequences' ``frames.mp4``, ``camera.npz/.json`` and ``sequence.json``):

- ``gt.npz``: ``K``, ``world_to_cam``, ``gravity``, ``ground_plane``, ``image_size``, ``fps``, ``body_model``,
  ``subject`` (the index of the intended main subject, 0) and per person, stacked on a first axis of N people:
  ``pose`` (N, T, J, 3), ``shape`` (N, S), ``translation`` (N, T, 3), ``joints_world``/``joints_cam``
  (N, T, K + J, 3), ``joint_names``, ``keypoints2d`` (N, T, 23, 3) (x, y, 1 where the keypoint is in the image
  and hidden neither by the scene nor by another person), ``keypoint_names``.
- ``masks.npz``: ``labels`` (T, H, W) uint8, 0 nobody, ``i + 1`` person ``i`` visible at the pixel.
- ``detections_gt.npz/.json`` and ``detections_noisy.npz/.json``: the subject's, as in the single-person suites,
  so that the single-person tools run on these sequences too.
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
from monocap.synth.cameras import camera_trajectory, intrinsics_from_fov
from monocap.synth.motions import GENERATORS, place_on_ground
from monocap.synth.person import sample_person
from monocap.synth.render import add_sensor_noise, concat_meshes, pack_textures, render
from monocap.synth.scene import make_room
from monocap.synth.sequence import GRAVITY, GROUND_PLANE, _person_mesh, _to_uint8, motion_for, noisy_detections
from monocap.types import Camera, Detections, write_npz
from monocap.video import write_video

#: The walkers' depths, as multiples of the camera's distance to the subject, and their roles.
WALKER_LANES = ((0.6, "walks across in front of the subject"), (1.45, "walks across behind the subject"),
                (1.25, "walks across behind the subject, crossing the other walker"))  # fmt: skip


@dataclass(frozen=True)
class CrowdSpec:
    """A crowd sequence: ``people`` (2-4) people, the subject's ``motion`` (as :class:`SequenceSpec`'s)."""

    name: str
    people: int
    motion: str
    frames: int = 120
    width: int = 640
    height: int = 480
    fps: float = 30.0
    seed: int = 0
    crf: int = 23
    bvh_scale: float | None = None
    reground: bool = False
    camera: str = "static"

    def __post_init__(self) -> None:
        if not 2 <= self.people <= 1 + len(WALKER_LANES):
            raise ValueError(f"a crowd sequence has 2 to {1 + len(WALKER_LANES)} people, got {self.people}")


def crowd_specs(seed: int) -> list[CrowdSpec]:
    """The ``crowd`` suite: 2, 3, 4 and 4 people, 120 frames each at 640x480."""
    from monocap.synth.suites import _seed

    rows = [(2, "procedural:wave"), (3, "procedural:jumping_jacks"), (4, "procedural:squat"), (4, "procedural:turn")]
    return [
        CrowdSpec(f"{i:02d}_{n}people_{m.split(':')[1]}", n, m, seed=_seed(seed, 500 + i))
        for i, (n, m) in enumerate(rows)
    ]


def _walker(body: AnnyBody, shape: np.ndarray, frames: int, fps: float, rng, direction: np.ndarray) -> tuple:
    """A straight walk along the horizontal unit ``direction``: (pose (T, J, 3), translation (T, 3)), grounded,
    its path through the origin at frame 0 (the caller shifts it)."""
    raw = GENERATORS["walk"](body.joint_names, frames, fps, rng)
    yaw = np.arctan2(direction[0], direction[2])
    raw.pose[:, 0] = [0.0, yaw, 0.0]
    speed = float(np.linalg.norm(np.diff(raw.path, axis=0), axis=1).mean() * fps)
    raw.path[:] = np.arange(frames)[:, None] / fps * speed * direction
    translation = place_on_ground(body, shape, raw)
    translation[:, [0, 2]] -= translation[0, [0, 2]]
    return raw.pose, translation


def render_crowd(spec: CrowdSpec, body: AnnyBody, out_dir: Path, progress=None) -> dict:
    """Render ``spec`` into ``out_dir/spec.name`` (built under a temporary name and renamed when complete);
    returns the summary written to ``sequence.json``."""
    rng = np.random.default_rng(spec.seed)
    size = (spec.width, spec.height)
    t, h, w = spec.frames, spec.height, spec.width
    people = [sample_person(body, rng) for _ in range(spec.people)]
    pose0, trans0 = motion_for(spec, body, people[0].shape, rng)
    fov = float(rng.uniform(50, 70))
    K = intrinsics_from_fov(fov, size)
    w2c, eye = camera_trajectory("static", rng, trans0, spec.fps)
    centre = trans0.mean(axis=0)
    forward = centre - eye
    forward[1] = 0
    distance = float(np.linalg.norm(forward))
    forward /= distance
    right = np.cross([0.0, -1.0, 0.0], forward)  # OpenCV-like: x right when y is down; here y is up
    poses, translations, roles = [pose0], [trans0], ["subject: " + spec.motion]
    duration = t / spec.fps
    for k in range(1, spec.people):
        depth, role = WALKER_LANES[k - 1]
        sign = rng.choice([-1.0, 1.0]) if k != 3 else -np.sign(np.dot(translations[2][-1] - translations[2][0], right))
        pose, trans = _walker(body, people[k].shape, t, spec.fps, rng, sign * right)
        crossing = rng.uniform(0.3, 0.7) * duration  # when the walker passes the camera's line of sight
        frame = min(int(crossing * spec.fps), t - 1)
        target = eye + depth * distance * forward
        trans[:, [0, 2]] += target[[0, 2]] - trans[frame, [0, 2]]
        poses.append(pose)
        translations.append(trans)
        roles.append(role)

    meshes_v, keypoints_world, joints_world = [], [], []
    with torch.no_grad():
        for person, pose, trans in zip(people, poses, translations, strict=True):
            out = body(
                torch.as_tensor(pose, dtype=body.dtype),
                torch.as_tensor(person.shape[None], dtype=body.dtype),
                torch.as_tensor(trans, dtype=body.dtype),
                with_vertices=True,
            )
            meshes_v.append(out.vertices.double().numpy())
            keypoints_world.append(out.keypoints.double().numpy())
            joints_world.append(out.joints.double().numpy())
    all_paths = np.concatenate(translations)
    region = (all_paths[:, 0].min() - 0.5, all_paths[:, 0].max() + 0.5, all_paths[:, 2].min() - 0.5,
              all_paths[:, 2].max() + 0.5)  # fmt: skip
    scene = make_room(rng, region, eye, None, trans0, eye[None])
    textures = pack_textures(scene.textures)
    n = spec.people
    kp_cam = [np.einsum("ij,tkj->tki", w2c[0, :3, :3], kw) + w2c[0, :3, 3] for kw in keypoints_world]

    tmp = out_dir / f".{spec.name}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    labels = np.zeros((t, h, w), np.uint8)
    keypoints2d = np.zeros((n, t, len(COCO23_NAMES), 3))
    scene_depth = render(scene.mesh, textures, K, w2c[0], size, scene.light, supersample=1).depth
    start = time.perf_counter()

    def frames():
        for i in range(t):
            meshes = [scene.mesh] + [
                _person_mesh(meshes_v[k][i], body.faces, people[k].colors, k + 1) for k in range(n)
            ]
            frame = render(concat_meshes(meshes), textures, K, w2c[i], size, scene.light, supersample=2)
            labels[i] = np.maximum(frame.label, 0)
            for k in range(n):
                kc = kp_cam[k][i]
                uv = project(kc, K)
                ix = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
                iy = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
                inside = (
                    (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1) & (kc[:, 2] > 0.05)
                )
                by_scene = scene_depth[iy, ix] <= kc[:, 2] - 0.02
                label = frame.label[iy, ix]
                by_other = (label >= 1) & (label != k + 1) & (frame.depth[iy, ix] < kc[:, 2] - 0.1)
                keypoints2d[k, i, :, :2] = uv
                keypoints2d[k, i, :, 2] = inside & ~by_scene & ~by_other
            if progress is not None:
                progress.update(1)
            yield _to_uint8(add_sensor_noise(frame.rgb, rng))

    write_video(tmp / "frames.mp4", frames(), spec.fps, crf=spec.crf)
    seconds = time.perf_counter() - start
    joint_names = np.array(list(COCO23_NAMES) + [f"{j}_joint" for j in body.joint_names])
    j_world = np.stack([np.concatenate([a, b], axis=1) for a, b in zip(keypoints_world, joints_world, strict=True)])
    j_cam = np.einsum("ij,ntkj->ntki", w2c[0, :3, :3], j_world) + w2c[0, :3, 3]
    gt = dict(
        K=K, world_to_cam=w2c, gravity=GRAVITY, ground_plane=GROUND_PLANE, image_size=np.array(size),
        fps=np.array(spec.fps), body_model=np.array(body.name), subject=np.array(0), pose=np.stack(poses),
        shape=np.stack([p.shape for p in people]), translation=np.stack(translations), joints_world=j_world,
        joints_cam=j_cam, joint_names=joint_names, keypoints2d=keypoints2d, keypoint_names=np.array(COCO23_NAMES),
    )  # fmt: skip
    write_npz(tmp / "gt.npz", gt)
    write_npz(tmp / "masks.npz", {"labels": labels}, 1)
    Camera(K, w2c[:, :3, :3], w2c[:, :3, 3], size, True).save(tmp / "camera")
    exact = Detections(
        keypoints2d[0].astype(np.float32), LAYOUT_COCO23, size, spec.fps, np.arange(t), masks=labels == 1
    )
    exact.save(tmp / "detections_gt")
    noisy_detections(exact, spec.seed).save(tmp / "detections_noisy")
    seen = keypoints2d[..., 2].any(axis=2)  # (N, T) any keypoint visible
    summary = {
        "spec": asdict(spec),
        "fov_deg": fov,
        "people": [
            {"role": role, "frames_in_view": int(s.sum()), "long_sleeves": p.long_sleeves, "shorts": p.shorts}
            for role, s, p in zip(roles, seen, people, strict=True)
        ],
        "render_seconds": round(seconds, 2),
        "render_fps": round(t / seconds, 2),
    }
    (tmp / "sequence.json").write_text(json.dumps(summary, indent=2) + "\n")
    final = out_dir / spec.name
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    return summary
