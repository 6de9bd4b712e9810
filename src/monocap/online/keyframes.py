"""001's keyframe management (B): when a frame becomes a keyframe, and the local window of keyframes.

A frame may become a keyframe only when at least ``interval`` seconds (tau_t) have passed since the last one;
then it does when any of: the camera centre moved more than ``camera`` metres (tau_c) from the last
keyframe's, the person's joints moved on average more than ``joints`` metres (tau_j), or the covisibility of
the Gaussians (the IoU of the sets that contribute to each view's rendering, human and scene together) with
the last keyframe fell under ``covisibility`` (tau_v). The first frame is always one.

The window holds at most ``window`` keyframes (tau_s). When a keyframe is added to a full window, one
earlier keyframe leaves: the oldest whose covisibility with the newest is under ``overlap`` (tau_r), else
the one whose camera is farthest from the others' (its mean distance to them).
"""

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class KeyframeConfig:
    """001's thresholds (D.3)."""

    interval: float = 0.1
    camera: float = 0.05
    joints: float = 0.1
    covisibility: float = 0.9
    window: int = 10
    overlap: float = 0.3


@dataclass
class Keyframe:
    """frame index, time (s), camera centre (3,), joints (J, 3) world, visible_ids: the ids of the map's
    Gaussians that contributed to its rendering when it was added."""

    frame: int
    time: float
    centre: np.ndarray
    joints: np.ndarray
    visible_ids: np.ndarray


@dataclass
class KeyframeWindow:
    """The keyframe rules and the local window (see the module docstring)."""

    config: KeyframeConfig = field(default_factory=KeyframeConfig)
    all: list[int] = field(default_factory=list)
    window: list[Keyframe] = field(default_factory=list)
    reasons: dict[int, str] = field(default_factory=dict)

    @property
    def last(self) -> Keyframe | None:
        return self.window[-1] if self.window else None

    def decide(self, time: float, centre: np.ndarray, joints: np.ndarray, visible_ids: np.ndarray) -> str | None:
        """Why this frame should be a keyframe (``first``, ``camera``, ``joints``, ``covisibility``), or None."""
        last = self.last
        if last is None:
            return "first"
        if time - last.time < self.config.interval - 1e-9:
            return None
        if np.linalg.norm(centre - last.centre) > self.config.camera:
            return "camera"
        if np.linalg.norm(joints - last.joints, axis=-1).mean() > self.config.joints:
            return "joints"
        if covisibility(visible_ids, last.visible_ids) < self.config.covisibility:
            return "covisibility"
        return None

    def add(self, keyframe: Keyframe, reason: str) -> Keyframe | None:
        """Add ``keyframe``; returns the keyframe that left the window, if one did."""
        self.all.append(keyframe.frame)
        self.reasons[keyframe.frame] = reason
        self.window.append(keyframe)
        if len(self.window) <= self.config.window:
            return None
        newest = self.window[-1]
        for i, k in enumerate(self.window[:-1]):
            if covisibility(k.visible_ids, newest.visible_ids) < self.config.overlap:
                return self.window.pop(i)
        centres = np.stack([k.centre for k in self.window])
        dist = np.linalg.norm(centres[:, None] - centres[None], axis=-1).sum(1) / (len(centres) - 1)
        dist[-1] = -1.0  # the newest stays
        return self.window.pop(int(np.argmax(dist)))


def covisibility(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two sets of Gaussian ids (unique int arrays; 1 when both are empty)."""
    if len(a) == 0 and len(b) == 0:
        return 1.0
    inter = len(np.intersect1d(a, b, assume_unique=True))
    return inter / (len(a) + len(b) - inter)
