"""BVH export of a fitted motion: the fitting skeleton, offsets from the fitted shape, per-frame rotations.

Units and axes: centimetres (``units`` = 100 per metre), the motion's world frame (+Y up, gravity-aligned,
ground at y = 0), right-handed. Hierarchy: the body model's fitting joints (SMPL's names and parents), the
root ``pelvis`` with ``Xposition Yposition Zposition Zrotation Yrotation Xrotation`` and every other joint with
``Zrotation Yrotation Xrotation`` (R = Rz Ry Rx, degrees). Rest orientations are world-aligned (the T-like
rest pose of the body model with the fitted shape), so a joint's channels are exactly its rotation relative
to its parent in the motion's ``pose`` and the file's forward kinematics reproduces ``joints_world``. End
sites: the top of the head (between the eyes), 8 cm past each wrist along the forearm, and the toes.
"""

from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from monocap.body.base import BodyModel
from monocap.errors import MonocapError
from monocap.mocap.bvh import BvhClip, write_bvh
from monocap.types import Motion

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
JOINT_CHANNELS = ("Zrotation", "Yrotation", "Xrotation")


def rest_skeleton(model: BodyModel, shape: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rest joints (J, 3) and ``coco23`` keypoints (23, 3) of ``model`` with ``shape`` (S,), metres."""
    with torch.no_grad():
        out = model(model.zero_pose(1), torch.as_tensor(shape[None], dtype=model.dtype))
    return out.joints[0].double().numpy(), out.keypoints[0].double().numpy()


def check_motion_model(motion: Motion, model: BodyModel) -> None:
    if motion.body_model != model.name or motion.pose.shape[1] != model.num_joints:
        raise MonocapError(
            f"the motion is for {motion.body_model} with {motion.pose.shape[1]} joints, the body model given is "
            f"{model.name} with {model.num_joints}"
        )


def motion_to_bvh(motion: Motion, model: BodyModel, units: float = 100.0, names=None) -> BvhClip:
    """The motion as a :class:`~monocap.mocap.bvh.BvhClip` (``names`` renames the joints)."""
    check_motion_model(motion, model)
    rest, kp = rest_skeleton(model, motion.shape[0])
    parents = np.array(model.joint_parents)
    offsets = np.where(parents[:, None] >= 0, rest - rest[np.maximum(parents, 0)], 0.0)
    t, j = motion.pose.shape[:2]
    euler = Rotation.from_rotvec(motion.pose.reshape(-1, 3)).as_euler("ZYX", degrees=True).reshape(t, j * 3)
    leaves = [k for k in range(j) if k not in parents]
    jn = model.joint_names
    tips = {}
    for k in leaves:
        name = jn[k]
        if name == "head":
            tips[k] = (kp[1] + kp[2]) / 2 - rest[k]
        elif name.endswith("wrist"):
            forearm = rest[k] - rest[parents[k]]
            tips[k] = 0.08 * forearm / np.linalg.norm(forearm)
        else:  # the balls of the feet: the toes lie further along the foot
            foot = rest[k] - rest[parents[k]]
            tips[k] = 0.5 * foot
    return BvhClip(
        names=tuple(names or jn),
        parents=parents,
        offsets=offsets * units,
        channels=(ROOT_CHANNELS, *([JOINT_CHANNELS] * (j - 1))),
        end_sites=np.array([tips[k] for k in leaves]) * units,
        end_parents=np.array(leaves),
        frame_time=1.0 / motion.fps,
        motion=np.concatenate([motion.translation * units, euler], axis=1),
    )


def export_bvh(motion: Motion, model: BodyModel, path: Path, units: float = 100.0) -> Path:
    """Write ``motion`` as BVH to ``path`` (atomically); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = write_bvh(path.with_name(path.name + ".tmp"), motion_to_bvh(motion, model, units))
    tmp.replace(path)
    return path
