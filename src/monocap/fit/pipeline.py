"""Detections in, a Motion and a Camera out: intrinsics, the fit, and the gravity-aligned world frame."""

import dataclasses

import numpy as np
import torch

from monocap.body.base import BodyModel
from monocap.errors import MonocapError, ValueRangeError
from monocap.fit.ground import fit_ground_plane, fit_shared_ground, world_from_ground
from monocap.fit.temporal import FitConfig, fit_sequence, observed_frames
from monocap.layout import COCO23_NAMES
from monocap.priors.gmm import GMMPrior
from monocap.types import Camera, Detections, Motion


def intrinsics_for(
    image_size: tuple[int, int],
    fov_deg: float | None = None,
    intrinsics: tuple[float, float, float, float] | None = None,
) -> np.ndarray:
    """K from ``--intrinsics FX FY CX CY``, else from a horizontal ``--fov`` in degrees, else the default
    f = sqrt(W^2 + H^2) (about 47 degrees horizontally at 16:9, 53 at 4:3) with the principal point centred.
    Raises :class:`ValueRangeError` for non-finite values, non-positive focal lengths, or a principal point
    outside the image (pixel centres at integer coordinates: 0 <= cx <= W - 1, 0 <= cy <= H - 1)."""
    width, height = image_size
    if intrinsics is not None:
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        if not np.isfinite([fx, fy, cx, cy]).all():
            raise ValueRangeError(f"--intrinsics: values must be finite, got {fx}, {fy}, {cx}, {cy}")
        if fx <= 0 or fy <= 0:
            raise ValueRangeError(f"--intrinsics: focal lengths must be positive, got {fx}, {fy}")
        if not (0 <= cx <= width - 1 and 0 <= cy <= height - 1):
            raise ValueRangeError(
                f"--intrinsics: principal point ({cx}, {cy}) lies outside the {width}x{height} image "
                f"(0..{width - 1}, 0..{height - 1})"
            )
    else:
        if fov_deg is not None:
            if not 1 < fov_deg < 179:  # NaN fails this too
                raise ValueRangeError(f"--fov must be between 1 and 179 degrees, got {fov_deg}")
            fx = fy = (width / 2) / np.tan(np.deg2rad(fov_deg) / 2)
        else:
            fx = fy = float(np.hypot(width, height))
        cx, cy = (width - 1) / 2, (height - 1) / 2
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def _posed(model, result, with_vertices: bool):
    """The fitted body, chunk by chunk of frames (its intermediates are about 140 KB a frame, 13 GB for an hour at
    once): keypoints (T, 23, 3) and joints (T, J, 3) float64, vertices (T, V, 3) float32 or None."""
    from monocap.fit.temporal import CHUNK

    keypoints, joints, vertices = [], [], []
    with torch.no_grad():
        for a in range(0, len(result.pose), CHUNK):
            out = model(
                torch.as_tensor(result.pose[a : a + CHUNK], dtype=model.dtype),
                torch.as_tensor(result.shape[a : a + CHUNK], dtype=model.dtype),
                torch.as_tensor(result.translation[a : a + CHUNK], dtype=model.dtype),
                with_vertices=with_vertices,
            )
            keypoints.append(out.keypoints.double().numpy())
            joints.append(out.joints.double().numpy())
            if with_vertices:
                vertices.append(out.vertices.float().numpy())
    return np.concatenate(keypoints), np.concatenate(joints), np.concatenate(vertices) if with_vertices else None


#: The foot keypoints of ``coco23`` (ankles, toes, heels): where the ground's contacts are looked for.
FEET = slice(15, 23)


def lowest_feet(feet: np.ndarray) -> np.ndarray:
    """(T, P, 3) foot points (a still camera's frame) -> (T, 3) each frame's lowest, the one farthest
    image-down (a camera is seldom far from upright): the ground-contact candidates."""
    return feet[np.arange(len(feet)), feet[..., 1].argmax(axis=1)]


def mean_up(spine: np.ndarray) -> np.ndarray:
    """(T, 3) pelvis-to-neck vectors -> (3,) their mean direction, normalized: a rough up for the ground."""
    mean = (spine / np.linalg.norm(spine, axis=1, keepdims=True)).mean(axis=0)
    return mean / np.linalg.norm(mean)


def shared_ground(motions: list[Motion], normal: np.ndarray | None = None, least: int = 10) -> tuple[np.ndarray, float]:
    """The floor under several people of one still camera (their motions' ``joints_cam``, the frames they were
    seen). Returns ``(normal (3,), offset)``, the plane n . x + d = 0 in the camera frame.

    Its direction (unless ``normal`` is given) comes from every person's foot contacts together
    (:func:`monocap.fit.ground.fit_shared_ground`): a person's size, and so their depth, is only guessed, which
    moves the plane their feet give (d -> s d for feet at s times their true distance) but not its direction.
    Its height is the geometric mean of each person's own offset along it: each person's guessed size is an
    independent error on their distance, and the mean of them is nearer the truth than any one (people seen in
    fewer than ``least`` frames count only when nobody is seen longer)."""
    groups, spines = [], []
    for m in motions:
        seen = np.ones(m.num_frames, bool) if m.observed is None else m.observed
        joints = m.joints_cam[seen]
        groups.append(lowest_feet(joints[:, FEET]))
        spines.append(joints[:, m.joint_names.index("neck_joint")] - joints[:, len(COCO23_NAMES)])
    normal, offsets = fit_shared_ground(groups, mean_up(np.concatenate(spines)), normal=normal)
    heights = [d for d, g in zip(offsets, groups, strict=True) if d > 0 and len(g) >= least]
    heights = heights or [d for d in offsets if d > 0]
    if not heights:
        raise ValueError("every person's feet are above the camera: no floor below it")
    return normal, float(np.exp(np.mean(np.log(heights))))


def camera_on_ground(camera: Camera, motion: Motion, ground: tuple[np.ndarray, float]) -> Camera:
    """A still ``camera`` posed in the world frame that :func:`fit_detections` builds on ``ground`` (normal,
    offset; camera frame) for ``motion``: origin on the plane below its first frame's pelvis."""
    root = motion.joints_cam[0, len(COCO23_NAMES)]
    fit_from_world = world_from_ground(np.asarray(ground[0], dtype=np.float64), float(ground[1]), root)
    t = camera.num_frames
    rotation = np.repeat(fit_from_world[None, :3, :3], t, axis=0)
    translation = np.repeat(fit_from_world[None, :3, 3], t, axis=0)
    return Camera(camera.K, rotation, translation, camera.image_size, True)


def fit_detections(
    detections: Detections,
    K: np.ndarray,
    model: BodyModel,
    prior: GMMPrior,
    config: FitConfig | None = None,
    save_vertices: bool = False,
    track=None,
    motion_prior=None,
    ground: tuple[np.ndarray, float] | None = None,
) -> tuple[Motion, Camera]:
    """Fit and express the result in the camera frame and in a world frame whose ground plane is fitted to
    the feet (see ``monocap.fit.ground``). Without ``track`` the camera is static at the returned pose.

    ``track``: a moving camera's :class:`monocap.camera.track.CameraTrack` (its intrinsics replace ``K``): the
    fit is in its world frame, the scale of its path fitted with the motion (metres from the body's size),
    and the returned camera has a pose per frame (``static`` False) in the same gravity-aligned world frame
    as the motion.

    ``motion_prior``: a :class:`~monocap.priors.motion.MotionPrior` for the temporal fit (its skeleton must be
    the model's fitting skeleton).

    ``ground``: a still camera's known ground plane ``(normal (3,), offset)``, metres in the camera frame (the
    floor several people of the video share, :func:`shared_ground`): the temporal fit holds this person's
    planted feet on it (:func:`monocap.fit.temporal.fit_sequence`), and the world
    frame is built on it rather than on a plane fitted to this person's feet. Ignored with ``track``."""
    if detections.layout != "coco23":
        raise MonocapError(f"fitting needs coco23 detections, got {detections.layout}")
    if track is not None:
        if track.num_frames != detections.num_frames:
            raise MonocapError(
                f"the camera track has {track.num_frames} frames, the detections {detections.num_frames}"
            )
        K = track.K
    cameras = None if track is None else (track.rotation, track.translation)
    if motion_prior is not None and motion_prior.skeleton.joint_names != tuple(model.joint_names):
        raise MonocapError(f"the motion prior is for another skeleton than body model {model.name}'s")
    if track is not None:
        ground = None
    result = fit_sequence(
        detections.keypoints, K, model, prior, config, detections.keypoints3d, cameras, motion_prior, detections.fps,
        ground,
    )  # fmt: skip
    kp_fit, joints, vertices = _posed(model, result, save_vertices)
    # the fit's frame: the camera's (static) or the tracked cameras' world (moving; camera 0's axes)
    joints_fit = np.concatenate([kp_fit, joints], axis=1)
    t_frames = detections.num_frames
    if track is None:
        cam_rot, cam_t = np.repeat(np.eye(3)[None], t_frames, 0), np.zeros((t_frames, 3))
    else:
        cam_rot, cam_t = track.rotation, result.camera_scale * track.translation
    moved = track is not None  # a still camera's frame is the fit's: nothing to transform

    def to_cameras(x: np.ndarray) -> np.ndarray:
        """(T, N, 3) points in the fit's frame -> each frame's camera."""
        return np.einsum("tij,tnj->tni", cam_rot, x) + cam_t[:, None] if moved else x

    joints_cam = to_cameras(joints_fit)
    names = tuple(COCO23_NAMES) + tuple(f"{n}_joint" for n in model.joint_names)
    lowest = lowest_feet(kp_fit[:, FEET])
    up_hint = mean_up(joints[:, model.joint_names.index("neck")] - joints[:, 0])
    if ground is None:
        normal, offset = fit_ground_plane(lowest, up_hint)
    else:
        normal, offset = np.asarray(ground[0], dtype=np.float64), float(ground[1])
    fit_from_world = world_from_ground(normal, offset, result.translation[0])
    rot, t = fit_from_world[:3, :3], fit_from_world[:3, 3]
    joints_world = (joints_fit - t) @ rot  # x_w = R^T (x_fit - t)
    from scipy.spatial.transform import Rotation

    pose_world = result.pose.copy()
    pose_world[:, 0] = (Rotation.from_matrix(rot.T) * Rotation.from_rotvec(result.pose[:, 0])).as_rotvec()
    vertices_cam = None
    if save_vertices:
        vertices_cam = to_cameras(vertices.astype(np.float64) if moved else vertices).astype(np.float32)
    motion = Motion(
        body_model=model.name,
        fps=detections.fps,
        frame_indices=detections.frame_indices,
        pose=pose_world,
        shape=result.shape,
        translation=(result.translation - t) @ rot,
        joint_names=names,
        joints_world=joints_world,
        joints_cam=joints_cam,
        K=K,
        vertices_cam=vertices_cam,
        faces=model.faces if save_vertices else None,
        observed=observed_frames(detections.keypoints),
    )
    # world -> fit frame -> each camera: R_c (R x + t) + t_c
    camera = Camera(K, cam_rot @ rot, np.einsum("tij,j->ti", cam_rot, t) + cam_t, detections.image_size, track is None)
    return motion, camera


def reexpress_motion(motion: Motion, camera: Camera, target: Camera) -> Motion:
    """``motion`` (in the world of ``camera``, its fit's camera) expressed in the world of ``target`` (another
    fit's camera of the same frames and intrinsics): each frame's points go to the camera frame and back out
    through ``target``, ``x' = R_t(f)^T (R_c(f) x + t_c(f) - t_t(f))``; the root rotation turns likewise. The
    camera-frame joints and mesh do not change. Several people of one video so share one world (the main
    subject's): its ground plane and, for a still camera, its camera pose."""
    if camera.num_frames != motion.num_frames or target.num_frames != motion.num_frames:
        raise MonocapError(
            f"cameras of {camera.num_frames} and {target.num_frames} frames for a motion of {motion.num_frames}"
        )
    from scipy.spatial.transform import Rotation

    turn = np.einsum("fji,fjk->fik", target.rotation, camera.rotation)  # R_t^T R_c, per frame
    shift = np.einsum("fji,fj->fi", target.rotation, camera.translation - target.translation)

    def move(x: np.ndarray) -> np.ndarray:  # (T, N, 3)
        return np.einsum("fij,fnj->fni", turn, x) + shift[:, None]

    pose = motion.pose.copy()
    pose[:, 0] = (Rotation.from_matrix(turn) * Rotation.from_rotvec(motion.pose[:, 0])).as_rotvec()
    return dataclasses.replace(
        motion,
        pose=pose,
        translation=move(motion.translation[:, None])[:, 0],
        joints_world=move(motion.joints_world),
    )
