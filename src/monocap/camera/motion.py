"""Does the camera move? A check on the background, the person masked out, before a static-camera fit.

Each pair of frames ``gap`` apart, one pair every ``gap`` frames (0 -> gap, gap -> 2 gap, ...: only those
frames are converted and measured; downscaled to at most ``width`` pixels wide, grey; a gap of a few frames
makes a slow pan stand out of the noise): corners are found on the earlier frame away from the person (their
mask from the detections, dilated by ``margin`` pixels, and the box of their keypoints), tracked into the
later frame (pyramidal Lucas-Kanade, checked forward and backward), and a similarity transform is fitted to
the tracks (RANSAC). The pair's camera motion is how far that transform moves the image's corners, in pixels
at the ``width`` scale (median of the four). The drift from the first frame is measured against a keyframe:
each checked frame is registered directly to the keyframe (the first frame at first), and only when it no
longer registers there, or has moved more than ``rekey_share`` of the width from it, does it become the next
keyframe, its pose chained from the one before. Chaining every pair instead let the pairs' small estimation
bias add up with the clip's length: a tripod's hour (the sample looped 210 times) drifted 14.4% of the width
that way, while each loop alone drifts 1.9%. The camera counts as static when the median pair's motion is
under ``still_px`` and the drift stays under ``drift_share`` of the width: a slow pan drifts, a shaking hand
moves every pair, while a tripod's few pixels of vibration or creep over a long clip (the sample video: 0.52 px
per 5 frames, 1.8% of the width in 17 s) do neither. Pairs with too few background corners are not counted.
(Measuring every overlapping pair t -> t + gap instead, as before, gave the same decisions and drifts on the
sample and the static, occlusion and moving suites at 3 to 5 times the cost.)
"""

from dataclasses import dataclass

import numpy as np

from monocap.errors import MonocapError
from monocap.types import Detections, Video


@dataclass(frozen=True)
class CameraMotionConfig:
    """width: frames are downscaled to this width (pixels) before tracking; gap: frames between the two frames
    of a pair (or fewer in a shorter clip); margin: person mask dilation
    (pixels at that width); corners / min_corners: corners sought per frame / needed to measure it;
    still_px: the median pair's motion (pixels at ``width``) under which the camera may be static; drift_share:
    the largest drift from the first frame, as a share of the width, under which it may be static; rekey_share:
    how far (a share of the width) a frame may move from the keyframe it is measured against before it
    becomes the next keyframe."""

    width: int = 640
    gap: int = 5
    margin: int = 12
    corners: int = 300
    min_corners: int = 25
    still_px: float = 1.0
    drift_share: float = 0.03
    rekey_share: float = 0.1


@dataclass(frozen=True)
class CameraMotion:
    """static: the decision; motion_px: (P,) each pair's camera motion (frame k gap against frame (k + 1) gap),
    pixels at the check's width (NaN where it could not be measured); drift_share: the largest drift from the
    first frame over the width; measured: how many pairs were measured; gap: the frames between a pair's two."""

    static: bool
    motion_px: np.ndarray
    drift_share: float
    measured: int
    gap: int = 1

    def as_dict(self) -> dict:
        """The check as JSON-ready values (``camera_check.json``): the decision, its figures, every pair's
        motion (null where not measured)."""
        return {
            "static": self.static,
            "decision": self.describe(),
            "gap": self.gap,
            "measured": self.measured,
            "drift_share": round(self.drift_share, 5),
            "motion_px": [round(float(m), 4) if np.isfinite(m) else None for m in self.motion_px],
        }

    def describe(self) -> str:
        """One line: the decision and the figures it rests on."""
        if self.measured == 0:
            return "static (assumed: no background to track)"
        median = float(np.nanmedian(self.motion_px))
        return (
            f"{'static' if self.static else 'moving'} (background motion {median:.2f} px per {self.gap} frames "
            f"median over {self.measured} frame pairs, drift up to {100 * self.drift_share:.1f}% of the width)"
        )


def _allowed(mask: np.ndarray | None, keypoints: np.ndarray | None, shape: tuple[int, int], scale: float,
             margin: int) -> np.ndarray:  # fmt: skip
    """(h, w) uint8: 255 where corners may be sought (the background), 0 on the people: ``mask`` (H, W) bool
    (dilated by ``margin``) and the box of each person's ``keypoints`` (P, K, 3) (a mask can miss a limb)."""
    import cv2

    h, w = shape
    allowed = np.full((h, w), 255, np.uint8)
    if mask is not None:
        person = cv2.resize(np.asarray(mask).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
        kernel = np.ones((2 * margin + 1, 2 * margin + 1), np.uint8)
        allowed[cv2.dilate(person, kernel) > 0] = 0
    for kp in () if keypoints is None else keypoints:
        seen = kp[:, 2] > 0
        if seen.any():
            x0, y0 = np.floor(kp[seen, :2].min(0) * scale).astype(int) - 2 * margin
            x1, y1 = np.ceil(kp[seen, :2].max(0) * scale).astype(int) + 2 * margin
            allowed[max(y0, 0) : max(y1, 0), max(x0, 0) : max(x1, 0)] = 0
    return allowed


def _person(detections: Detections | None, t: int):
    """Frame ``t``'s person in ``detections``: (mask (H, W) or None, keypoints (1, K, 3)); (None, None) without."""
    if detections is None:
        return None, None
    return None if detections.masks is None else detections.masks[t], detections.keypoints[t][None]


def _person_mask(detections: Detections | None, t: int, shape: tuple[int, int], scale: float, margin: int):
    """(h, w) uint8: 255 where corners may be sought in frame ``t`` of ``detections``' video (the background), 0
    on the person (their mask, dilated, and their keypoints' box); all 255 without detections."""
    return _allowed(*_person(detections, t), shape, scale, margin)


class CameraMotionCheck:
    """The check fed one frame at a time: :func:`detect_camera_motion` over a video, or a run's detector,
    which decodes every frame anyway, feeding it the frames it wants (:meth:`wants`) with the people it found
    there (so the video is decoded once)."""

    def __init__(self, image_size: tuple[int, int], num_frames: int, config: CameraMotionConfig | None = None):
        self.config = config or CameraMotionConfig()
        width, height = image_size
        self.scale = min(1.0, self.config.width / width)
        self.size = (max(1, round(width * self.scale)), max(1, round(height * self.scale)))
        w, h = self.size
        self._corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], np.float32)
        self.gap = max(1, min(self.config.gap, num_frames - 1))
        self._motion: list[float] = []
        self._pose = np.eye(3)  # frame 0 -> the latest checked frame, as measured
        self._drift = 0.0
        self._earlier: tuple[np.ndarray, np.ndarray] | None = None  # the last frame measured, grey, and its mask
        self._key: tuple[np.ndarray, np.ndarray | None, np.ndarray] | None = None  # grey, its corners, its pose
        self._last: np.ndarray | None = None  # (3, 3) keyframe -> the last checked frame, None if not measured

    def wants(self, t: int) -> bool:
        """Whether frame ``t`` is one of the check's (every ``gap``-th)."""
        return t % self.gap == 0

    def add(self, frame: np.ndarray, mask: np.ndarray | None = None, keypoints: np.ndarray | None = None) -> None:
        """The next wanted frame (H, W, 3) uint8 RGB, with every person's ``mask`` (H, W) bool and keypoints
        (P, K, 3) there, or None."""
        import cv2

        c = self.config
        w, h = self.size
        grey = cv2.cvtColor(cv2.resize(frame, self.size, interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY)
        allowed = _allowed(mask, keypoints, (h, w), self.scale, c.margin)
        if self._earlier is None:
            self._new_key(grey, allowed)
            self._earlier = grey, allowed
            return
        key_grey, key_points, key_pose = self._key
        direct = _tracked_transform(key_grey, grey, key_points, c)
        direct = None if direct is None else np.vstack([direct, [0, 0, 1]])
        if direct is not None and self._last is not None:  # both frames measured against the keyframe
            pair = (direct @ np.linalg.inv(self._last))[:2]
        else:
            pair = _pair_transform(self._earlier[0], grey, self._earlier[1], c)
        self._motion.append(float("nan") if pair is None else _corner_motion(pair, self._corners))
        if direct is not None:  # measured against the keyframe: no error carried from pair to pair
            self._pose = direct @ key_pose
        elif pair is not None:
            self._pose = np.vstack([pair, [0, 0, 1]]) @ self._pose
        self._drift = max(self._drift, _corner_motion(self._pose[:2], self._corners))
        self._last = direct
        if direct is None or _corner_motion(direct[:2], self._corners) > c.rekey_share * w:
            self._new_key(grey, allowed)
        self._earlier = grey, allowed

    def _new_key(self, grey: np.ndarray, allowed: np.ndarray) -> None:
        """The frame just checked (grey, its background mask) becomes the keyframe, at its measured pose."""
        self._key, self._last = (grey, _corners_to_track(grey, allowed, self.config), self._pose), np.eye(3)

    def result(self) -> CameraMotion:
        """The decision on the frames added so far."""
        motion_px = np.array(self._motion, dtype=np.float64)
        measured = int(np.isfinite(motion_px).sum())
        median = float(np.nanmedian(motion_px)) if measured else 0.0
        w = self.size[0]
        static = median < self.config.still_px and self._drift < self.config.drift_share * w
        return CameraMotion(static, motion_px, self._drift / w, measured, self.gap)


def detect_camera_motion(
    video: Video, detections: Detections | None = None, config: CameraMotionConfig | None = None
) -> CameraMotion:
    """Measure the camera's motion over ``video``'s frames (see the module docstring). ``detections`` (the same
    frames) mask the person out; without them the whole frame is tracked."""
    from monocap.video import read_frames

    if detections is not None and detections.num_frames != video.num_frames:
        raise MonocapError(f"detections have {detections.num_frames} frames, the video {video.num_frames}")
    check = CameraMotionCheck(video.image_size, video.num_frames, config)
    for t, frame in read_frames(video, {t for t in range(video.num_frames) if check.wants(t)}):
        check.add(frame, *_person(detections, t))
    return check.result()


def _corner_motion(transform: np.ndarray, corners_px: np.ndarray) -> float:
    """How far a (2, 3) image transform moves the image's corners: the median of the four, pixels."""
    moved = corners_px @ transform[:, :2].T + transform[:, 2]
    return float(np.median(np.linalg.norm(moved - corners_px, axis=-1)))


def _corners_to_track(a: np.ndarray, allowed: np.ndarray, config) -> np.ndarray | None:
    """(N, 1, 2) float32 corners of grey frame ``a`` where ``allowed`` (the background), None when too few."""
    import cv2

    points = cv2.goodFeaturesToTrack(a, config.corners, 0.01, 8, mask=allowed)
    return None if points is None or len(points) < config.min_corners else points


def _pair_transform(a: np.ndarray, b: np.ndarray, allowed: np.ndarray, config) -> np.ndarray | None:
    """The (2, 3) similarity taking grey frame a's background onto b's, None when too few corners track."""
    return _tracked_transform(a, b, _corners_to_track(a, allowed, config), config)


def _tracked_transform(a: np.ndarray, b: np.ndarray, points: np.ndarray | None, config) -> np.ndarray | None:
    """The (2, 3) similarity taking ``points`` (N, 1, 2) of grey frame a onto b (tracked forward and back),
    None when there are none or too few track."""
    import cv2

    if points is None:
        return None
    lk = {"winSize": (21, 21), "maxLevel": 3}
    forward, ok, _ = cv2.calcOpticalFlowPyrLK(a, b, points, None, **lk)
    back, ok_back, _ = cv2.calcOpticalFlowPyrLK(b, a, forward, None, **lk)
    good = (ok[:, 0] == 1) & (ok_back[:, 0] == 1) & (np.linalg.norm(back - points, axis=-1)[:, 0] < 0.5)
    if good.sum() < config.min_corners:
        return None
    transform, _ = cv2.estimateAffinePartial2D(
        points[good], forward[good], method=cv2.RANSAC, ransacReprojThreshold=1.0
    )
    return transform
