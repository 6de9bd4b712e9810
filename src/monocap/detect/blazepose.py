"""BlazePose (MediaPipe Pose) landmarks and their mapping to the project's ``coco23`` layout.

BlazePose gives 33 landmarks: 0 nose, 1-3 left eye (inner, centre, outer), 4-6 right eye, 7/8 left/right ear,
9/10 mouth, 11/12 shoulders, 13/14 elbows, 15/16 wrists, 17-22 hand points, 23/24 hips, 25/26 knees,
27/28 ankles, 29/30 heels, 31/32 foot index (the tip of the foot, at the toes).

Mapping to ``coco23`` (index in BlazePose -> name): 0 nose, 2 left_eye, 5 right_eye, 7 left_ear, 8 right_ear,
11/12 shoulders, 13/14 elbows, 15/16 wrists, 23/24 hips, 25/26 knees, 27/28 ankles, 31/32 big toes,
29/30 heels. BlazePose has no small-toe point: ``left_small_toe`` / ``right_small_toe`` are reported missing
(confidence 0) rather than copied from the foot tip.

3D: BlazePose's world landmarks (metres, origin between the hips, axes of the camera: x right, y down, z
away from it), mapped the same way (``blazepose_world_to_coco23``).

Confidence: BlazePose's per-landmark ``visibility``, the model's estimate (0-1) that the landmark is visible
in the image (not occluded, inside the frame). Landmarks outside the image get confidence 0.
"""

import numpy as np

from monocap.layout import COCO23_NAMES

#: coco23 name -> BlazePose landmark index (small toes are absent).
BLAZEPOSE_TO_COCO23: dict[str, int] = {
    "nose": 0,
    "left_eye": 2,
    "right_eye": 5,
    "left_ear": 7,
    "right_ear": 8,
    "left_shoulder": 11,
    "right_shoulder": 12,
    "left_elbow": 13,
    "right_elbow": 14,
    "left_wrist": 15,
    "right_wrist": 16,
    "left_hip": 23,
    "right_hip": 24,
    "left_knee": 25,
    "right_knee": 26,
    "left_ankle": 27,
    "right_ankle": 28,
    "left_big_toe": 31,
    "right_big_toe": 32,
    "left_heel": 29,
    "right_heel": 30,
}


def blazepose_to_coco23(landmarks: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(33, 3) BlazePose landmarks ``x, y`` in pixels and visibility -> (23, 3) ``coco23`` keypoints
    ``x, y, confidence``; points outside the image and the absent small toes have confidence 0."""
    if landmarks.shape != (33, 3):
        raise ValueError(f"expected (33, 3) BlazePose landmarks, got {landmarks.shape}")
    width, height = image_size
    out = np.zeros((len(COCO23_NAMES), 3), dtype=np.float32)
    for k, name in enumerate(COCO23_NAMES):
        src = BLAZEPOSE_TO_COCO23.get(name)
        if src is None:
            continue
        x, y, vis = landmarks[src]
        inside = 0 <= x <= width - 1 and 0 <= y <= height - 1
        out[k] = (x, y, np.clip(vis, 0, 1) if inside else 0.0)
    out[out[:, 2] == 0, :2] = 0
    return out


def blazepose_world_to_coco23(world: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
    """(33, 3) BlazePose world landmarks and the frame's (23, 3) ``coco23`` keypoints -> (23, 3) ``coco23``
    3D keypoints, NaN where the 2D keypoint is missing (confidence 0)."""
    if world.shape != (33, 3):
        raise ValueError(f"expected (33, 3) BlazePose world landmarks, got {world.shape}")
    out = np.full((len(COCO23_NAMES), 3), np.nan, dtype=np.float32)
    for k, name in enumerate(COCO23_NAMES):
        src = BLAZEPOSE_TO_COCO23.get(name)
        if src is not None and keypoints[k, 2] > 0:
            out[k] = world[src]
    return out
