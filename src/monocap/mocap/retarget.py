"""Retargeting BVH motion capture to a body model's fitting skeleton (Anny's 22 joints or SMPL's).

Joint map: each fitting joint has an ordered list of BVH joint names (CMU's two namings, MotionBuilder/Mixamo
and common humanoid names; matched case-insensitively, ignoring ``_``, ``-``, spaces and any ``prefix:``),
resolved in ``RESOLUTION_ORDER`` so that an ambiguous name (CMU's ``LeftShoulder`` is the clavicle when
``LeftArm`` exists, the shoulder otherwise) goes to the first joint that needs it. Unknown BVH joints are
ignored (their rotation still moves their children through the chain). At least the pelvis, hips, knees,
ankles, shoulders, elbows, spine and head must be found.

Reference pose: the BVH's rest skeleton (all rotations zero) when it is a standing pose (CMU's, MotionBuilder's:
legs down, below the hips); otherwise (Character Creator's rig, whose zero pose follows the bones' own axes,
its calves pointing up) the clip's own frame nearest to standing straight (``standing_frame``: the least knee
and elbow bend and trunk lean). Every rotation below is relative to the reference pose; in it the body
model's rest limbs are turned onto the BVH's with the least rotation, so a straight standing leg carries no
twist.

Axes: the reference pose tells its up (hips to head), left (right hip to left hip) and forward directions,
giving the rotation into the canonical frame (+Y up, +Z facing, +X left); from a standing frame, whose trunk
leans, up is the file axis nearest the clip's median spine direction (``vertical_axis``) instead.

Rest-pose alignment: for a fitting joint ``j`` driven by BVH joint ``k``, ``G_j = W_k Q_j``, where ``W_k`` is
``k``'s world rotation relative to the BVH rest pose (canonical axes) and ``Q_j`` rotates the body model's rest
bone direction of ``j`` onto the BVH's (the minimal rotation for chain joints; a two-direction fit for the
pelvis and the chest). So every posed bone points where the BVH bone points, with the BVH joint's twist.
Local rotations are ``R_j = G_parent(j)^T G_j``; the global orientation is ``G_pelvis``.

Translation: the BVH root's path, scaled by the ratio of leg lengths (body model / BVH), unless a scale is
given; the clip is then put on the ground (y = 0) by the body model's feet.
"""

import logging
import re
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

from monocap.body.base import BodyModel
from monocap.errors import InputFileError
from monocap.geometry import min_rotation_matrix
from monocap.mocap.bvh import BvhClip, bvh_forward_kinematics

log = logging.getLogger(__name__)

#: Fitting joint -> BVH joint names, most specific first.
JOINT_MAP: dict[str, tuple[str, ...]] = {
    "pelvis": ("Hips", "Pelvis", "Hip", "Root", "Bip01Pelvis"),
    "left_hip": ("LeftUpLeg", "LeftHip", "LeftThigh", "lThigh", "LHip", "LeftUpperLeg", "LThigh"),
    "right_hip": ("RightUpLeg", "RightHip", "RightThigh", "rThigh", "RHip", "RightUpperLeg", "RThigh"),
    "left_knee": ("LeftLeg", "LeftKnee", "LeftShin", "lShin", "LKnee", "LeftLowerLeg", "LeftCalf"),
    "right_knee": ("RightLeg", "RightKnee", "RightShin", "rShin", "RKnee", "RightLowerLeg", "RightCalf"),
    "left_ankle": ("LeftFoot", "LeftAnkle", "lFoot", "LAnkle", "LFoot"),
    "right_ankle": ("RightFoot", "RightAnkle", "rFoot", "RAnkle", "RFoot"),
    "left_foot": ("LeftToeBase", "LeftToe", "LeftToes", "lToe", "LToe", "LeftBall"),
    "right_foot": ("RightToeBase", "RightToe", "RightToes", "rToe", "RToe", "RightBall"),
    "spine1": ("LowerBack", "Spine", "Abdomen", "abdomen", "Spine0", "Waist"),
    "spine2": ("Spine", "Chest", "Spine1", "Spine01"),
    "spine3": ("Spine1", "Chest2", "Spine2", "UpperChest", "Chest", "Spine02", "Thorax"),
    "neck": ("LowerNeck", "Neck", "Neck1", "NeckTwist01"),
    "head": ("Head",),
    "left_collar": ("LeftCollar", "LeftClavicle", "lCollar", "LClavicle", "LeftShoulder"),
    "right_collar": ("RightCollar", "RightClavicle", "rCollar", "RClavicle", "RightShoulder"),
    "left_shoulder": ("LeftArm", "LeftUpArm", "LeftUpperArm", "lShldr", "LShoulder", "LeftShoulder"),
    "right_shoulder": ("RightArm", "RightUpArm", "RightUpperArm", "rShldr", "RShoulder", "RightShoulder"),
    "left_elbow": ("LeftForeArm", "LeftElbow", "LeftLowerArm", "lForeArm", "LElbow"),
    "right_elbow": ("RightForeArm", "RightElbow", "RightLowerArm", "rForeArm", "RElbow"),
    "left_wrist": ("LeftHand", "LeftWrist", "lHand", "LWrist"),
    "right_wrist": ("RightHand", "RightWrist", "rHand", "RWrist"),
}
RESOLUTION_ORDER = (
    "pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_foot", "right_foot", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_collar", "right_collar", "neck", "head", "spine1", "spine3", "spine2",
)  # fmt: skip
REQUIRED = (
    "pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "head",
)  # fmt: skip


class RetargetError(InputFileError):
    """A BVH clip cannot be mapped onto the fitting skeleton; the message says why."""


def _norm(name: str) -> str:
    """A joint name compared without case, separators or a ``prefix:``; Character Creator's ``CC_Base_L_X`` /
    ``CC_Base_R_X`` read as ``LeftX`` / ``RightX`` and ``CC_Base_X`` as ``X``."""
    name = name.split(":")[-1]
    cc = re.fullmatch(r"CC_Base_(?:(L|R)_)?(.+)", name)
    if cc:
        name = {"L": "Left", "R": "Right", None: ""}[cc.group(1)] + cc.group(2)
    return re.sub(r"[\s_\-]", "", name).lower()


def resolve_joint_map(names: tuple[str, ...]) -> dict[str, int]:
    """Fitting joint -> index of the BVH joint driving it, for the joints found. Raises
    :class:`RetargetError` when a required joint is missing."""
    index = {}
    for i, n in enumerate(names):
        index.setdefault(_norm(n), i)
    used: set[int] = set()
    found: dict[str, int] = {}
    for joint in RESOLUTION_ORDER:
        for candidate in JOINT_MAP[joint]:
            i = index.get(_norm(candidate))
            if i is not None and i not in used:
                found[joint] = i
                used.add(i)
                break
    missing = [j for j in REQUIRED if j not in found]
    if missing:
        raise RetargetError(f"no BVH joint found for {', '.join(missing)} (joints: {', '.join(names[:40])})")
    unknown = [n for i, n in enumerate(names) if i not in used]
    if unknown:
        log.info("BVH joints not mapped (ignored): %s", ", ".join(unknown))
    return found


@dataclass(frozen=True)
class RetargetedMotion:
    """A motion on the fitting skeleton. pose: (T, J, 3) rotation vectors; translation: (T, 3) pelvis
    position in metres (world +Y up, on the ground); fps: frames per second; name: where it came from."""

    pose: np.ndarray
    translation: np.ndarray
    fps: float
    name: str


def _fit_rotation(src: list[np.ndarray], dst: list[np.ndarray]) -> np.ndarray:
    """(3, 3) rotation best taking the directions ``src`` onto ``dst`` (Kabsch on unit vectors); pairs with
    a zero-length vector are skipped."""
    pairs = [(s, d) for s, d in zip(src, dst, strict=True) if np.linalg.norm(s) > 1e-9 and np.linalg.norm(d) > 1e-9]
    if not pairs:
        return np.eye(3)
    if len(pairs) == 1:
        return min_rotation_matrix(*pairs[0])
    a = np.stack([s / np.linalg.norm(s) for s, _ in pairs])
    b = np.stack([d / np.linalg.norm(d) for _, d in pairs])
    u, _, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1, 1, d]) @ vt


def _rest_model_joints(model: BodyModel, shape: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with torch.no_grad():
        out = model(model.zero_pose(1), torch.as_tensor(shape[None], dtype=model.dtype))
    return out.joints[0].double().numpy(), out.keypoints[0].double().numpy()


def retarget_bvh(
    clip: BvhClip,
    model: BodyModel,
    shape: np.ndarray,
    *,
    fps: float = 30.0,
    scale: float | None = None,
    name: str = "",
) -> RetargetedMotion:
    """Retarget ``clip`` to ``model`` with the given ``shape`` (see the module docstring).

    scale: metres per BVH unit for the root path; default: the body model's leg length over the BVH's.
    fps: output frame rate (the clip is resampled: slerp for rotations, linear for the translation).
    """
    jmap = resolve_joint_map(clip.names)
    g_rot, g_pos, g_ends = bvh_forward_kinematics(clip)
    rest_clip = BvhClip(
        clip.names, clip.parents, clip.offsets, clip.channels, clip.end_sites, clip.end_parents, clip.frame_time,
        np.zeros((1, clip.motion.shape[1])),
    )  # fmt: skip
    ref_rot, r_pos, r_ends = bvh_forward_kinematics(rest_clip)  # the rest pose: every channel zero
    ref_rot, rest_pos, rest_ends = ref_rot[0], r_pos[0], r_ends[0]
    from_frame = not _is_standing(rest_pos, jmap)
    if from_frame:
        f = standing_frame(g_pos, jmap)
        ref_rot, rest_pos, rest_ends = g_rot[f], g_pos[f], g_ends[f]
        log.info("%s: the BVH rest pose is not standing; frame %d is the reference pose", name or "clip", f)
    p = {j: rest_pos[i] for j, i in jmap.items()}
    names = model.joint_names
    parents = model.joint_parents
    rest_j, rest_kp = _rest_model_joints(model, shape)
    jidx = {n: i for i, n in enumerate(names)}
    up = p["head"] - p["pelvis"]
    left = p["left_hip"] - p["right_hip"]
    if np.linalg.norm(up) < 1e-9 or np.linalg.norm(left) < 1e-9:
        raise RetargetError("degenerate rest skeleton (zero-length hips or spine)")
    model_left = rest_j[jidx["left_hip"]] - rest_j[jidx["right_hip"]]
    model_up = rest_j[jidx["head"]] - rest_j[0]
    if from_frame:
        # A standing frame leans a little: the clip's up is the file's axis nearest the body's up over the clip
        # (the floor's normal), and left the hips' direction made horizontal, so a lean does not tilt the path.
        up = vertical_axis(g_pos, jmap)
        left = left - (left @ up) * up
        model_up = np.array([0.0, 1.0, 0.0])  # onto the canonical up (+Y), not the rest spine's slight lean
        model_left = model_left - model_left[1] * model_up
    # BVH axes -> canonical: the rotation that best takes the BVH reference pose's left and up directions onto
    # the body model's (so a BVH of the model's own skeleton maps with the identity).
    c = _fit_rotation([left, up], [model_left, model_up])

    leg_length = sum(np.linalg.norm(p[b] - p[a]) for a, b in (("left_hip", "left_knee"), ("left_knee", "left_ankle")))

    def child_direction_bvh(joint: str) -> np.ndarray | None:
        """Rest direction (canonical axes) of the bone starting at the BVH joint of ``joint``."""
        k = jmap[joint]
        kids = [i for i, par in enumerate(clip.parents) if par == k]
        mapped_kids = [jmap[n] for n in names if n in jmap and jmap[n] in kids and n != joint]
        eyes = eye_joints(clip, k) if joint == "head" else []
        if mapped_kids:
            v = rest_pos[mapped_kids[0]] - rest_pos[k]
        elif eyes:  # toward the eyes, as the body model's head (Character Creator's first child is at the head)
            v = rest_pos[eyes].mean(axis=0) - rest_pos[k]
        else:
            tips = [rest_pos[i] for i in kids] + [rest_ends[e] for e in np.nonzero(clip.end_parents == k)[0]]
            if not tips:
                return None
            v = max((t - rest_pos[k] for t in tips), key=np.linalg.norm)  # the longest bone: a zero-length
            # child (a helper bone at the joint) has no direction
        return c @ v if np.linalg.norm(v) > 1e-6 * leg_length else None

    def child_direction_model(joint: str) -> np.ndarray | None:
        j = jidx[joint]
        kids = [i for i, par in enumerate(parents) if par == j]
        if kids:
            return rest_j[kids[0]] - rest_j[j]
        if joint == "head":
            return (rest_kp[1] + rest_kp[2]) / 2 - rest_j[j]  # toward the eyes
        return None  # wrists and feet: no child joint; they take the BVH joint's rotation as it is

    q = {}
    for joint in names:
        if joint not in jmap:
            continue
        if joint == "pelvis":
            src = [rest_j[jidx["left_hip"]] - rest_j[jidx["right_hip"]], rest_j[jidx["head"]] - rest_j[0]]
            dst = [c @ (p["left_hip"] - p["right_hip"]), c @ (p["head"] - p["pelvis"])]
            q[joint] = _fit_rotation(src, dst)
            continue
        if joint == "spine3" and "left_collar" in jmap and "neck" in jmap:
            src = [
                rest_j[jidx["neck"]] - rest_j[jidx["spine3"]],
                rest_j[jidx["left_shoulder"]] - rest_j[jidx["right_shoulder"]],
            ]
            dst = [c @ (p["neck"] - p["spine3"]), c @ (p["left_shoulder"] - p["right_shoulder"])]
            q[joint] = _fit_rotation(src, dst)
            continue
        a, b = child_direction_model(joint), child_direction_bvh(joint)
        q[joint] = min_rotation_matrix(a, b) if a is not None and b is not None else np.eye(3)

    n_frames = clip.num_frames
    world = np.zeros((n_frames, len(names), 3, 3))
    for j, joint in enumerate(names):
        if joint in jmap:
            k = jmap[joint]
            w = c @ g_rot[:, k] @ ref_rot[k].T @ c.T  # the rotation from the reference pose, canonical axes
            world[:, j] = w @ q[joint]
        else:
            world[:, j] = world[:, parents[j]]  # an unmapped joint follows its parent
    local = np.empty_like(world)
    local[:, 0] = world[:, 0]
    for j in range(1, len(names)):
        local[:, j] = np.swapaxes(world[:, parents[j]], -1, -2) @ world[:, j]

    if scale is None:
        bvh_leg = leg_length
        model_leg = sum(
            np.linalg.norm(rest_j[jidx[b]] - rest_j[jidx[a]])
            for a, b in (("left_hip", "left_knee"), ("left_knee", "left_ankle"))
        )
        scale = model_leg / bvh_leg
    root = (g_pos[:, jmap["pelvis"]] - rest_pos[jmap["pelvis"]]) @ c.T * scale
    root += np.array([0, float(-rest_j[:, 1].min()), 0])  # rough height; grounded below

    rotvecs = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_rotvec().reshape(n_frames, len(names), 3)
    pose, translation = resample(rotvecs, root, clip.fps, fps)
    translation = ground(model, shape, pose, translation)
    return RetargetedMotion(pose=pose, translation=translation, fps=fps, name=name)


def eye_joints(clip: BvhClip, head: int) -> list[int]:
    """The joints below ``head`` named as an eye (``LeftEye``, ``CC_Base_R_Eye``, ...; not an eyelid or brow)."""
    below, found = {head}, []
    for i, par in enumerate(clip.parents):  # parents come before children
        if par in below:
            below.add(i)
            if re.fullmatch(r"(left|right|l|r)?eye", _norm(clip.names[i])):
                found.append(i)
    return found


def _bend_degrees(pos: np.ndarray, jmap: dict[str, int], a: str, b: str, c: str) -> np.ndarray:
    """(..., J, 3) positions -> (...,) the angle between the bones a->b and b->c (0: straight), degrees."""
    u, v = pos[..., jmap[b], :] - pos[..., jmap[a], :], pos[..., jmap[c], :] - pos[..., jmap[b], :]
    cos = (u * v).sum(-1) / np.maximum(np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1), 1e-12)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


LIMBS = (
    ("left_hip", "left_knee", "left_ankle"), ("right_hip", "right_knee", "right_ankle"),
    ("left_shoulder", "left_elbow", "left_wrist"), ("right_shoulder", "right_elbow", "right_wrist"),
)  # fmt: skip


def _is_standing(pos: np.ndarray, jmap: dict[str, int]) -> bool:
    """Whether (J, 3) positions stand: both legs nearly straight (under 20 degrees of knee bend) and their
    ankles below the hips (against the pelvis-to-head direction)."""
    up = pos[jmap["head"]] - pos[jmap["pelvis"]]
    for side in ("left", "right"):
        if _bend_degrees(pos, jmap, f"{side}_hip", f"{side}_knee", f"{side}_ankle") > 20:
            return False
        if (pos[jmap[f"{side}_ankle"]] - pos[jmap[f"{side}_hip"]]) @ up >= 0:
            return False
    return True


def vertical_axis(positions: np.ndarray, jmap: dict[str, int]) -> np.ndarray:
    """(F, J, 3) BVH joint positions -> (3,) the file's up: the signed coordinate axis nearest the clip's median
    pelvis-to-head direction (a person is upright most of the time; the floor's normal is a file axis)."""
    spine = positions[:, jmap["head"]] - positions[:, jmap["pelvis"]]
    median = np.median(spine / np.linalg.norm(spine, axis=-1, keepdims=True), axis=0)
    axis = int(np.argmax(np.abs(median)))
    return np.eye(3)[axis] * np.sign(median[axis])


def standing_frame(positions: np.ndarray, jmap: dict[str, int]) -> int:
    """(F, J, 3) BVH joint positions -> the frame nearest to standing straight: the least summed knee and elbow
    bend plus trunk lean (from ``vertical_axis``), in degrees, among the frames whose ankles are below the hips
    (any frame when none is)."""
    up = positions[:, jmap["head"]] - positions[:, jmap["pelvis"]]
    vertical = vertical_axis(positions, jmap)
    lean = np.degrees(np.arccos(np.clip(up @ vertical / np.linalg.norm(up, axis=-1), -1, 1)))
    bend = sum(_bend_degrees(positions, jmap, *limb) for limb in LIMBS) + lean
    below = np.ones(len(positions), bool)
    for side in ("left", "right"):
        leg = positions[:, jmap[f"{side}_ankle"]] - positions[:, jmap[f"{side}_hip"]]
        below &= (leg * up).sum(-1) < 0
    return int(np.argmin(np.where(below, bend, bend + 1e6) if below.any() else bend))


def resample(pose: np.ndarray, translation: np.ndarray, fps_in: float, fps_out: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample (T, J, 3) rotation vectors (slerp per joint) and (T, 3) translations (linear) to ``fps_out``."""
    n = len(pose)
    if n < 2 or abs(fps_in / fps_out - 1) < 1e-3:
        return pose.copy(), translation.copy()
    t_in = np.arange(n) / fps_in
    t_out = np.arange(0, t_in[-1] + 1e-9, 1 / fps_out)
    out = np.empty((len(t_out), pose.shape[1], 3))
    for j in range(pose.shape[1]):
        out[:, j] = Slerp(t_in, Rotation.from_rotvec(pose[:, j]))(t_out).as_rotvec()
    trans = np.stack([np.interp(t_out, t_in, translation[:, d]) for d in range(3)], -1)
    return out, trans


def ground(model: BodyModel, shape: np.ndarray, pose: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Shift the whole clip vertically so its feet touch y = 0: the 2nd percentile over frames of the lowest
    foot keypoint (ankles, toes, heels) is put at 0 (robust to a few glitch frames; jumps stay jumps)."""
    lowest = foot_heights(model, shape, pose, translation)
    return translation - np.array([0, np.percentile(lowest, 2), 0])


def foot_heights(model: BodyModel, shape: np.ndarray, pose: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(T,) height of the lowest foot keypoint of each frame."""
    with torch.no_grad():
        out = model(
            torch.as_tensor(pose, dtype=model.dtype),
            torch.as_tensor(shape[None], dtype=model.dtype),
            torch.as_tensor(translation, dtype=model.dtype),
        )
    return out.keypoints[:, 15:, 1].min(dim=1).values.double().numpy()
