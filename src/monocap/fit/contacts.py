"""Foot contacts from 2D keypoints seen by a static camera (or a tracked moving one).

A planted foot does not move in the image. Per frame and foot (left, right), the foot's keypoints (ankle,
big toe, small toe, heel) are displaced over ``window`` frames before and after; a foot is in contact when
the median displacement of its confident keypoints, in both halves, stays under ``threshold`` times the
person's height in pixels. Taking both halves (not the displacement across the whole window) keeps the top
of a jump, where the foot turns around in mid-air, from looking planted. The person's height is the median
over the clip of the keypoints' vertical extent, so that crouching does not shrink the threshold.

A foot hidden for a while (behind someone passing in front, under a table) gives no evidence, and a fit left
free there lets the body drift along the camera's rays (a squat behind a passer-by drifted 1.4 m in depth). When
the foot is planted when last seen and again when next seen, at the same place in the image (within the same
``threshold``; for a moving camera, the place a still point there would move to), it is taken as planted all
the while it was hidden (``bridge_unseen`` frames at most): a foot does not leave and come back to the very
same spot unseen.

These labels drive the fit's contact terms (``monocap.fit.energy.contact_sliding``, ``stance_spread`` and
``ground_distance``): planted feet keep still in 3D, each at one point over its stance, and lie on a common
ground plane, which ties the depth of the legs from frame to frame.
"""

from itertools import pairwise

import numpy as np
from scipy.ndimage import uniform_filter1d

from monocap.errors import ShapeError
from monocap.layout import COCO23_NAMES, SOLE_NAMES

#: coco23 keypoints of each foot, left then right: the ankle and the sole.
FOOT_KEYPOINTS = tuple((f"{side}_ankle", *sole) for side, sole in zip(("left", "right"), SOLE_NAMES, strict=True))


def foot_contacts_2d(
    keypoints: np.ndarray,
    window: int = 4,
    threshold: float = 0.035,
    min_confidence: float = 0.3,
    smooth: int = 2,
    close_gaps: int = 3,
    camera: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    bridge_unseen: int = 90,
) -> np.ndarray:
    """(T, 23, 3) ``coco23`` keypoints (pixels + confidence) -> (T, 2) bool contacts of the left and right foot.

    A foot with fewer than two confident keypoints in a frame is not in contact there (no evidence).
    ``window``: frames on each side; ``threshold``: displacement over ``window`` frames, as a fraction of
    the person's height in pixels; ``smooth``: the keypoints are first averaged over +-``smooth`` frames
    (confident ones only), against detector jitter; ``close_gaps``: non-contact runs of at most this many
    frames between two contacts are filled; ``bridge_unseen``: a run of at most this many frames where the foot
    is not seen, between two contacts at the same place in the image, is taken as planted (0: never).

    ``camera``: for a moving camera, (K (3, 3), R (T, 3, 3), t (T, 3), depth (T,)): its world-to-camera poses
    and the person's depth in each frame (metres, the pelvis's is close enough); a keypoint of frame a is then
    carried into frame b as the static point at that depth would move, so that only the foot's own motion in
    the world counts."""
    if keypoints.ndim != 3 or keypoints.shape[1:] != (len(COCO23_NAMES), 3):
        raise ShapeError(f"keypoints must be (T, {len(COCO23_NAMES)}, 3), got {keypoints.shape}")
    t = len(keypoints)
    conf = keypoints[..., 2] >= min_confidence
    seen = conf.any(axis=1)
    ys = np.where(conf, keypoints[..., 1], np.nan)[seen]
    extent = np.nanmax(ys, axis=1) - np.nanmin(ys, axis=1) if len(ys) else np.zeros(0)
    extent = extent[extent > 0]
    height = float(np.median(extent)) if len(extent) else 1.0
    limit = threshold * max(height, 1.0)
    out = np.zeros((t, 2), dtype=bool)
    if t <= window:
        return out
    for side, names in enumerate(FOOT_KEYPOINTS):
        idx = [COCO23_NAMES.index(n) for n in names]
        xy, ok = _smoothed(keypoints[:, idx, :2], conf[:, idx], smooth), conf[:, idx]
        for i in range(t):
            halves = []
            for a, b in ((max(0, i - window), i), (i, min(t - 1, i + window))):
                if a == b:
                    continue
                both = ok[a] & ok[b]
                if both.sum() < 2:
                    halves.append(np.inf)
                else:
                    start = xy[a, both] if camera is None else _carry(xy[a, both], a, b, camera)
                    halves.append(float(np.median(np.linalg.norm(xy[b, both] - start, axis=-1))))
            out[i, side] = ok[i].sum() >= 2 and max(halves) < limit
        out[:, side] = _close(out[:, side], close_gaps)
        if bridge_unseen > 0:
            out[:, side] = _bridge_unseen(out[:, side], xy, ok, limit, bridge_unseen, window + close_gaps + 1, camera)
    return out


def true_runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """The runs of consecutive True values of a (T,) bool array, as (start, end) index pairs (end exclusive), in
    order."""
    edges = np.diff(np.concatenate([[0], np.asarray(flags, dtype=np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True))


def _bridge_unseen(flags, xy, ok, limit: float, longest: int, reach: int, camera) -> np.ndarray:
    """(T,) contacts of one foot with each run of frames where it is not seen (fewer than 2 of its (T, P)
    ``ok`` keypoints) set planted, from the last contact before it to the first after it, when the run is at
    most ``longest`` frames, those contacts are within ``reach`` frames of it (the frames next to a hidden run
    are not contacts themselves: their windows reach into it) and the foot's (T, P, 2) keypoints there lie
    within ``limit`` pixels of each other (median over the keypoints seen in both; carried by a moving
    ``camera``)."""
    out = flags.copy()
    t = len(flags)
    for i, j in true_runs(ok.sum(axis=1) < 2):
        before = [a for a in range(i - 1, max(-1, i - 1 - reach), -1) if flags[a]]
        after = [b for b in range(j, min(t, j + reach)) if flags[b]]
        if before and after and j - i <= longest:
            a, b = before[0], after[0]
            both = ok[a] & ok[b]
            if both.sum() >= 2:
                start = xy[a, both] if camera is None else _carry(xy[a, both], a, b, camera)
                if float(np.median(np.linalg.norm(xy[b, both] - start, axis=-1))) < limit:
                    out[a:b] = True
    return out


def _carry(xy: np.ndarray, a: int, b: int, camera) -> np.ndarray:
    """(P, 2) pixels of frame a -> where a static point at the person's depth there is seen in frame b."""
    K, rot, transl, depth = camera
    ray = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ np.linalg.inv(K).T
    world = (ray * max(float(depth[a]), 1e-3) - transl[a]) @ rot[a]  # R_a^T (x_a - t_a)
    cam = world @ rot[b].T + transl[b]
    z = np.maximum(cam[:, 2:], 1e-6)
    return cam[:, :2] / z * K[[0, 1], [0, 1]] + K[:2, 2]


def _smoothed(xy: np.ndarray, ok: np.ndarray, radius: int) -> np.ndarray:
    """(T, P, 2) positions averaged over +-``radius`` frames where ``ok`` (T, P); unchanged where none is."""
    if radius <= 0:
        return xy
    w = ok.astype(float)
    size = 2 * radius + 1
    num = uniform_filter1d(xy * w[..., None], size, axis=0, mode="constant")
    den = uniform_filter1d(w, size, axis=0, mode="constant")[..., None]
    return np.where(den > 1e-9, num / np.maximum(den, 1e-12), xy)


def _close(flags: np.ndarray, gap: int) -> np.ndarray:
    """(T,) bool with runs of False of length <= ``gap`` between two True filled."""
    out = flags.copy()
    true = np.nonzero(flags)[0]
    for a, b in pairwise(true):
        if 1 < b - a <= gap + 1:
            out[a:b] = True
    return out
