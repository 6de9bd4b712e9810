"""Procedural motions on the fitting skeleton (SMPL joint names; Anny's 22 joints), at any frame rate.

Joint-angle conventions (canonical axes: +X the person's left, +Y up, +Z facing): hip flexion is a negative
rotation about X, knee flexion positive about X, forward trunk lean positive about X, arm abduction positive
about Z for the left arm and negative for the right, leg abduction likewise.

Every generator returns local rotations (T, J, 3) with ``pose[:, 0]`` the heading (a rotation about +Y), the
pelvis's horizontal path (T, 3) with y = 0, and an "air" offset (T,) for jumps; :func:`place_on_ground` then
sets the pelvis height so the lowest foot point touches the ground in every frame (plus the air offset), and
moves the pelvis horizontally so that the stance foot does not slide.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from scipy.ndimage import uniform_filter1d

from monocap.body.base import BodyModel
from monocap.layout import COCO23_NAMES, SOLE_NAMES

PROCEDURAL = ("walk", "turn", "wave", "squat", "jumping_jacks", "crouch")


@dataclass(frozen=True)
class Procedural:
    """Raw procedural motion before grounding: pose (T, J, 3), path (T, 3) with y = 0, air (T,)."""

    pose: np.ndarray
    path: np.ndarray
    air: np.ndarray


class _Pose:
    """A (T, J, 3) rotation-vector buffer addressed by joint name."""

    def __init__(self, names: tuple[str, ...], t: int) -> None:
        self.index = {n: i for i, n in enumerate(names)}
        self.data = np.zeros((t, len(names), 3))

    def add(self, joint: str, axis: int, angle: np.ndarray | float) -> None:
        self.data[:, self.index[joint], axis] += angle


def _relaxed_arms(p: _Pose) -> None:
    """Bring Anny's A-pose arms down to the sides, elbows slightly bent."""
    p.add("left_shoulder", 2, -0.55)
    p.add("right_shoulder", 2, 0.55)
    p.add("left_elbow", 0, -0.25)
    p.add("right_elbow", 0, -0.25)


def _heading(yaw: np.ndarray) -> np.ndarray:
    return np.stack([np.zeros_like(yaw), yaw, np.zeros_like(yaw)], -1)


def _in_place(p: _Pose, rng: np.random.Generator, spread: float, air: np.ndarray | None = None) -> Procedural:
    """Finish an on-the-spot motion: a constant heading within ``spread`` radians of facing -Z (towards
    where the cameras stand), no horizontal path, and the given air offset."""
    t = p.data.shape[0]
    p.data[:, 0] = _heading(np.full(t, np.pi + rng.uniform(-spread, spread)))
    return Procedural(p.data, np.zeros((t, 3)), np.zeros(t) if air is None else air)


def walk(names, t, fps, rng) -> Procedural:
    """Walking along a smooth random path (speed 0.9-1.4 m/s, gentle turns)."""
    p = _Pose(names, t)
    _relaxed_arms(p)
    speed = rng.uniform(0.9, 1.4)
    cadence = speed / rng.uniform(1.3, 1.6)  # strides per second
    time = np.arange(t) / fps
    phase = 2 * np.pi * cadence * time
    amp = rng.uniform(0.35, 0.5)
    for side, sign in (("left", 1), ("right", -1)):
        ph = phase + (0 if sign > 0 else np.pi)
        p.add(f"{side}_hip", 0, -amp * np.sin(ph) - 0.05)
        p.add(f"{side}_knee", 0, 0.1 + 0.55 * np.clip(np.sin(ph - 1.2), 0, None) + 0.15 * np.clip(-np.sin(ph), 0, None))
        p.add(f"{side}_ankle", 0, 0.15 * np.sin(ph - 0.6))
        p.add(f"{side}_shoulder", 0, 0.35 * amp * np.sin(ph))
        p.add(f"{side}_elbow", 0, -0.2 - 0.1 * np.sin(ph))
    p.add("spine1", 1, 0.06 * np.sin(phase))
    p.add("spine2", 0, 0.05)
    turn_rate = np.cumsum(rng.normal(0, 0.02, t))  # rad per frame random walk, smoothed
    turn_rate = uniform_filter1d(turn_rate, 15, mode="nearest")
    yaw = rng.uniform(-np.pi, np.pi) + np.cumsum(np.clip(turn_rate, -0.03, 0.03))
    step = speed / fps * np.stack([np.sin(yaw), np.zeros(t), np.cos(yaw)], -1)
    path = np.cumsum(step, axis=0)
    path -= path.mean(axis=0)
    p.data[:, 0] = _heading(yaw)
    return Procedural(p.data, path, np.zeros(t))


def turn(names, t, fps, rng) -> Procedural:
    """Turning around on the spot (one or two half turns) with small stepping."""
    p = _Pose(names, t)
    _relaxed_arms(p)
    time = np.arange(t) / fps
    total = np.pi * rng.choice([1, 2]) * rng.choice([-1, 1])
    s = np.clip(time / time[-1], 0, 1)
    yaw = rng.uniform(-np.pi, np.pi) + total * (3 * s**2 - 2 * s**3)
    step = 2 * np.pi * 1.2 * time
    for side, off in (("left", 0.0), ("right", np.pi)):
        lift = np.clip(np.sin(step + off), 0, None) * 0.35
        p.add(f"{side}_hip", 0, -lift)
        p.add(f"{side}_knee", 0, 2 * lift)
    p.data[:, 0] = _heading(yaw)
    return Procedural(p.data, np.zeros((t, 3)), np.zeros(t))


def wave(names, t, fps, rng) -> Procedural:
    """Waving one or both arms overhead."""
    p = _Pose(names, t)
    _relaxed_arms(p)
    time = np.arange(t) / fps
    both = rng.uniform() < 0.4
    f = rng.uniform(1.0, 2.0)
    for side, sign in (("left", 1), ("right", -1)):
        if side == "right" or both:
            raise_ = np.clip(time / 0.8, 0, 1)
            p.add(f"{side}_shoulder", 2, sign * raise_ * (2.6 + 0.15 * np.sin(2 * np.pi * f * time)))
            p.add(f"{side}_elbow", 2, sign * raise_ * 0.5 * np.sin(2 * np.pi * f * time))
    return _in_place(p, rng, 0.7)


def squat(names, t, fps, rng) -> Procedural:
    """Repeated squats, arms forward for balance."""
    p = _Pose(names, t)
    time = np.arange(t) / fps
    depth = 0.5 - 0.5 * np.cos(2 * np.pi * time / rng.uniform(2.0, 3.0))
    for side, sign in (("left", 1), ("right", -1)):
        p.add(f"{side}_hip", 0, -1.5 * depth)
        p.add(f"{side}_hip", 2, sign * 0.15 * depth)
        p.add(f"{side}_knee", 0, 2.0 * depth)
        p.add(f"{side}_ankle", 0, -0.5 * depth)
        p.add(f"{side}_shoulder", 0, -1.3 * depth)
        p.add(f"{side}_shoulder", 2, -sign * 0.5)
    p.add("spine1", 0, 0.45 * depth)
    return _in_place(p, rng, 0.9)


def jumping_jacks(names, t, fps, rng) -> Procedural:
    """Jumping jacks: arms and legs open and close with small jumps."""
    p = _Pose(names, t)
    time = np.arange(t) / fps
    f = rng.uniform(0.8, 1.2)
    open_ = 0.5 - 0.5 * np.cos(2 * np.pi * f * time)
    for side, sign in (("left", 1), ("right", -1)):
        p.add(f"{side}_shoulder", 2, sign * (-0.55 + 2.9 * open_))
        p.add(f"{side}_hip", 2, sign * 0.35 * open_)
        p.add(f"{side}_knee", 0, 0.15)
    air = 0.08 * np.abs(np.sin(2 * np.pi * f * time))
    return _in_place(p, rng, 0.6, air)


def crouch(names, t, fps, rng) -> Procedural:
    """Crouching down, holding, reaching forward, and standing back up."""
    p = _Pose(names, t)
    _relaxed_arms(p)
    time = np.arange(t) / fps
    s = np.clip(time / time[-1], 0, 1)
    depth = np.clip(np.minimum(s, 1 - s) * 4, 0, 1)
    depth = depth * depth * (3 - 2 * depth)
    for side, sign in (("left", 1), ("right", -1)):
        p.add(f"{side}_hip", 0, -2.0 * depth)
        p.add(f"{side}_hip", 2, sign * 0.25 * depth)
        p.add(f"{side}_knee", 0, 2.4 * depth)
        p.add(f"{side}_ankle", 0, -0.6 * depth)
    reach = depth * np.clip(np.sin(2 * np.pi * 0.5 * time), 0, None)
    p.add("right_shoulder", 0, -1.2 * reach)
    p.add("spine1", 0, 0.5 * depth)
    p.add("spine2", 0, 0.2 * depth)
    return _in_place(p, rng, 1.0)


GENERATORS: dict[str, Callable[..., Procedural]] = {
    "walk": walk,
    "turn": turn,
    "wave": wave,
    "squat": squat,
    "jumping_jacks": jumping_jacks,
    "crouch": crouch,
}


def place_on_ground(model: BodyModel, shape: np.ndarray, raw: Procedural, air_tolerance: float = 0.005) -> np.ndarray:
    """(T, 3) pelvis translation that grounds the motion without foot skating.

    Vertically: per frame, the height that puts the lowest foot keypoint (ankles, toes, heels) on y = 0,
    plus ``raw.air``. Horizontally: while the body is on the ground (air under ``air_tolerance``), the
    stance foot (the one with the lowest sole point) stays where it is, so the pelvis moves by minus the
    stance foot's displacement relative to it (walking advances by pushing off the planted foot, a squat
    sits back over fixed feet); in the air, the pelvis follows ``raw.path``'s velocity."""
    with torch.no_grad():
        out = model(torch.as_tensor(raw.pose, dtype=model.dtype), torch.as_tensor(shape[None], dtype=model.dtype))
    kp = out.keypoints.double().numpy()  # pelvis at the origin, world orientation
    lowest = kp[:, 15:, 1].min(axis=1)
    soles = tuple(kp[:, [COCO23_NAMES.index(n) for n in names]] for names in SOLE_NAMES)  # left, right
    sole_low = np.stack([s[..., 1].min(axis=1) for s in soles], axis=1)  # (T, 2)
    anchor = np.stack([s[..., [0, 2]].mean(axis=1) for s in soles], axis=1)  # (T, 2, 2) horizontal
    stance = sole_low.argmin(axis=1)
    grounded = raw.air < air_tolerance
    translation = raw.path.copy()
    translation[:, 1] = -lowest + raw.air
    for t in range(1, len(translation)):
        if grounded[t] and grounded[t - 1]:
            s = stance[t]
            translation[t, [0, 2]] = translation[t - 1, [0, 2]] + anchor[t - 1, s] - anchor[t, s]
        else:
            translation[t, [0, 2]] = translation[t - 1, [0, 2]] + raw.path[t, [0, 2]] - raw.path[t - 1, [0, 2]]
    translation[:, [0, 2]] -= translation[:, [0, 2]].mean(axis=0) - raw.path[:, [0, 2]].mean(axis=0)
    return translation


def procedural_motion(
    kind: str, model: BodyModel, shape: np.ndarray, frames: int, fps: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A grounded procedural motion: pose (T, J, 3) and pelvis translation (T, 3) in metres."""
    needed = {"left_hip", "left_knee", "left_ankle", "left_shoulder", "left_elbow", "spine1", "spine2"}
    if not needed <= set(model.joint_names):
        raise ValueError(
            f"procedural motions need SMPL-named joints; {model.name} lacks {needed - set(model.joint_names)}"
        )
    raw = GENERATORS[kind](model.joint_names, frames, fps, rng)
    return raw.pose, place_on_ground(model, shape, raw)
