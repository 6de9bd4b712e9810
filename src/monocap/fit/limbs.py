"""The four limbs (arms and legs) and their middle joints' hinges, derived from the body model's rest pose.

A limb is a root, a middle and an end keypoint (``LIMBS``) turned by two fitting joints (``LIMB_JOINTS``).
Its middle joint (elbow, knee) is a hinge: it folds the lower bone one way, elbows forward and knees back
(``BENDS``). The hinge's axis at rest (``rest_hinge``) comes from the rest pose, so that it holds for any body
model whose joint rotations are about the canonical axes (``monocap.body.base``): Anny's arms hang bent at
rest and its legs are straight, SMPL's arms are straight out (T-pose). :func:`hinges` turns them into the
joint limits' form (``monocap.fit.energy.joint_limits``): the canonical axis nearest each rest hinge and the
sign that flexes it; knees also have their other two axes limited, elbows not (the forearm twists there in
these models).
"""

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from monocap.layout import COCO23_NAMES

if TYPE_CHECKING:
    from monocap.body.base import BodyModel

#: The limbs: (root, middle, end) keypoints of the coco23 layout.
LIMBS: tuple[tuple[str, str, str], ...] = (
    ("left_shoulder", "left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow", "right_wrist"),
    ("left_hip", "left_knee", "left_ankle"),
    ("right_hip", "right_knee", "right_ankle"),
)
#: The fitting joints that turn each limb's upper and lower bone.
LIMB_JOINTS: tuple[tuple[str, str], ...] = (
    ("left_shoulder", "left_elbow"),
    ("right_shoulder", "right_elbow"),
    ("left_hip", "left_knee"),
    ("right_hip", "right_knee"),
)
#: Which way (canonical frame: +Z the body's front) each limb's middle joint folds its lower bone, by the
#: limb's upper joint: elbows forward, knees back.
BENDS = {"shoulder": np.array([0.0, 0.0, 1.0]), "hip": np.array([0.0, 0.0, -1.0])}


def limb_index(names: tuple[str, ...] = COCO23_NAMES) -> np.ndarray:
    """(L, 3) the keypoint indices of ``LIMBS``."""
    return np.array([[names.index(n) for n in limb] for limb in LIMBS])


def limb_bones(names: tuple[str, ...] = COCO23_NAMES) -> np.ndarray:
    """(2 L, 2) keypoint index pairs (parent, child) of the limbs' bones: each limb's upper, then lower bone."""
    return np.array([pair for a, b, c in limb_index(names) for pair in ((a, b), (b, c))])


def unit(v: np.ndarray) -> np.ndarray:
    """(..., 3) vectors -> the same, of length 1 (zero stays zero)."""
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def rest_hinge(upper0: np.ndarray, lower0: np.ndarray, bend: np.ndarray) -> np.ndarray:
    """(3,) the bending axis of a limb's middle joint at rest, from its bones' rest directions (3,): the normal
    of their plane where the rest limb is bent (Anny's elbows), else (a straight rest limb: Anny's legs,
    SMPL's arms) the axis that folds the lower bone towards ``bend``. A positive turn about it flexes."""
    normal = np.cross(upper0, lower0)
    if np.linalg.norm(normal) > 0.2 * np.linalg.norm(upper0) * np.linalg.norm(lower0):
        return unit(normal)
    return unit(np.cross(upper0, bend))


@dataclass(frozen=True)
class Hinge:
    """A joint that bends one way: ``sign * pose[joint, axis]`` (its rotation about the canonical ``axis``)
    must stay >= 0; ``locked``: its rotation about the other two axes is limited too."""

    joint: str
    axis: int
    sign: float
    locked: bool


def hinges(model: "BodyModel") -> tuple[Hinge, ...]:
    """The middle joints of ``LIMBS`` as hinges of ``model``, from its rest pose (neutral shape): the
    canonical axis nearest each one's ``rest_hinge`` and the sign that flexes it; knees locked."""
    import torch

    with torch.no_grad():
        rest = model(model.zero_pose(1), model.neutral_shape(1)).keypoints[0].double().numpy()
    out = []
    for (a, b, c), (upper, middle) in zip(limb_index(), LIMB_JOINTS, strict=True):
        kind = upper.split("_")[1]
        axis_vector = rest_hinge(rest[b] - rest[a], rest[c] - rest[b], BENDS[kind])
        axis = int(np.argmax(np.abs(axis_vector)))
        out.append(Hinge(middle, axis, float(np.sign(axis_vector[axis])), locked=kind == "hip"))
    return tuple(out)
