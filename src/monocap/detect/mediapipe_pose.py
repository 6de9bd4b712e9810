"""MediaPipe Pose (legacy solution, ``model_complexity=1``, the only one bundled offline) on a video.

One ``Pose`` instance per stream, in video (tracking) mode with segmentation on. When the tracked person is
small in the frame (box height under ``small_fraction`` of the image height), a second stream runs on a
fixed-size square crop around the person's box from the previous frame and its landmarks and mask are mapped
back; the crop result is kept when its mean confidence is at least the full frame's.

Each frame also keeps MediaPipe's world landmarks as 3D keypoints (``Detections.keypoints3d``), from the
same stream as its 2D keypoints.

One person: the first person tracked is followed (``monocap.detect.identity``). When the tracker's detection
is someone else (it jumped away from the person's box and the clothes differ), a crop around the person's last
box is tried; when that fails too, the frame has no detection (confidence 0) rather than another person's.
"""

import contextlib
import logging
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from monocap.deps import MEDIAPIPE, require
from monocap.detect.blazepose import blazepose_to_coco23, blazepose_world_to_coco23
from monocap.detect.identity import IdentityGate, drop_blips, person_box
from monocap.errors import MonocapError
from monocap.layout import LAYOUT_COCO23
from monocap.types import Detections, Video

log = logging.getLogger(__name__)


class DetectionError(MonocapError):
    """Detection found no person at all (a missing MediaPipe is a :class:`~monocap.errors.DependencyError`)."""


#: Changes whenever the detections this module gives change (benchmarks keep detections under it).
DETECTOR_VERSION = "3"


@dataclass(frozen=True)
class DetectConfig:
    """Options of :func:`detect_video`.

    min_detection_confidence / min_tracking_confidence: MediaPipe's thresholds.
    crop_small: re-run on a crop when the person is small; small_fraction: what "small" means (box height /
    image height); crop_size: side of the square crop fed to the second stream, pixels; crop_margin: crop
    side / box size.
    search_every / search_tile: while nobody is tracked, every ``search_every`` frames look for a (small)
    person in overlapping square tiles of ``search_tile`` x the image height (the full-frame detector misses
    people under about a fifth of the image height).
    masks: keep the person mask of every frame; mask_threshold: on MediaPipe's soft mask.
    one_person: follow the first person tracked and drop detections of anyone else; recover_frames: for this
    many frames after losing the person, look for them in a crop around their last box.
    smooth_landmarks: MediaPipe's own causal landmark filter. Off, the synthetic static suites' keypoints
    are a little nearer the truth (the filter lags) and the fits 1-2 mm better, but on the sports2d video
    the tracker loses the jumping man in 18 more frames of 230, so it stays on.
    """

    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    crop_small: bool = True
    small_fraction: float = 0.4
    crop_size: int = 384
    crop_margin: float = 1.6
    masks: bool = True
    mask_threshold: float = 0.5
    search_every: int = 10
    search_tile: float = 0.55
    one_person: bool = True
    recover_frames: int = 30
    smooth_landmarks: bool = True


def require_mediapipe():
    """The ``mediapipe`` module; raises :class:`~monocap.errors.DependencyError` with the install command when
    it is missing (see :mod:`monocap.deps`)."""
    os.environ.setdefault("GLOG_minloglevel", "2")
    return require(MEDIAPIPE)


def _new_pose(config: DetectConfig, static: bool = False):
    mp = require_mediapipe()
    return mp.solutions.pose.Pose(
        static_image_mode=static,
        model_complexity=1,
        smooth_landmarks=config.smooth_landmarks,
        enable_segmentation=config.masks,
        smooth_segmentation=True,
        min_detection_confidence=config.min_detection_confidence,
        min_tracking_confidence=config.min_tracking_confidence,
    )


def _landmarks(result, width: int, height: int) -> np.ndarray | None:
    """(33, 3) pixels + visibility, or None when no person. MediaPipe's coordinates are normalized by the
    image's extent (0 and 1 at its edges); ours are OpenCV's, a pixel's centre at its integer coordinates,
    hence the half pixel."""
    if result.pose_landmarks is None:
        return None
    lm = result.pose_landmarks.landmark
    return np.array([[p.x * width - 0.5, p.y * height - 0.5, p.visibility] for p in lm], dtype=np.float64)


#: A frame's 3D keypoints when there are none (read-only: callers copy it into their arrays).
_NO_WORLD = np.full((23, 3), np.nan, dtype=np.float32)
_NO_WORLD.setflags(write=False)


def _world(result, keypoints: np.ndarray) -> np.ndarray:
    """(23, 3) ``coco23`` 3D keypoints of a result (``blazepose_world_to_coco23``), ``_NO_WORLD`` when it has
    none."""
    if result.pose_world_landmarks is None:
        return _NO_WORLD
    world = np.array([[p.x, p.y, p.z] for p in result.pose_world_landmarks.landmark], dtype=np.float64)
    return blazepose_world_to_coco23(world, keypoints)


class _Tracker:
    """Holds the MediaPipe streams of one video and the state that links frames."""

    def __init__(self, config: DetectConfig, width: int, height: int) -> None:
        self.config, self.width, self.height = config, width, height
        self.full = _new_pose(config)
        self.crop = None
        self.search = None
        self.box: tuple[float, float, float, float] | None = None
        self.frame = 0
        self.gate = IdentityGate() if config.one_person else None

    def close(self) -> None:
        for pose in (self.full, self.crop, self.search):
            if pose is not None:
                with contextlib.suppress(ValueError):
                    pose.close()

    def _crop_transform(self, box) -> np.ndarray:
        """2x3 affine taking frame pixels to crop pixels, for a box (x0, y0, x1, y1)."""
        x0, y0, x1, y1 = box
        side = max(x1 - x0, y1 - y0) * self.config.crop_margin
        side = max(side, 32.0)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        s = self.config.crop_size / side
        return np.array([[s, 0, self.config.crop_size / 2 - s * cx], [0, s, self.config.crop_size / 2 - s * cy]])

    def step(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """One frame -> keypoints (23, 3), mask (H, W) or None, 3D keypoints (23, 3) (NaN where none)."""
        size = (self.width, self.height)
        result = self.full.process(frame)
        lm = _landmarks(result, self.width, self.height)
        keypoints = blazepose_to_coco23(lm, size) if lm is not None else np.zeros((23, 3), np.float32)
        world = _world(result, keypoints)
        mask = None
        if self.config.masks and result.segmentation_mask is not None:
            mask = result.segmentation_mask > self.config.mask_threshold
        small = self.box is not None and (self.box[3] - self.box[1]) < self.config.small_fraction * self.height
        if self.config.crop_small and small:
            found = self._in_crop(frame, self.box)
            if found is not None and found[0][:, 2].mean() >= keypoints[:, 2].mean():
                keypoints, mask, world = found
        if self.config.crop_small and (keypoints[:, 2] > 0.3).sum() < 4 and self.frame % self.config.search_every == 0:
            found = self._search(frame)
            if found is not None:
                keypoints, world = found
        if self.gate is not None:
            keypoints, mask, world = self._main_person(frame, keypoints, mask, world)
            self.box = self.gate.box if self.gate.lost == 0 else None
        else:
            self.box = person_box(keypoints)
        self.frame += 1
        return keypoints, mask, world

    def _main_person(self, frame, keypoints, mask, world):
        """The detection if it is the main person; else theirs in a crop around their last box, if found
        there; else no detection."""
        gate = self.gate
        if gate.check(frame, keypoints):
            gate.commit()
            return keypoints, mask, world
        if gate.box is not None and gate.lost < self.config.recover_frames:
            found = self._in_crop(frame, gate.box)
            if found is not None and gate.check(frame, found[0]):
                gate.commit()
                return found
        gate.miss()
        return np.zeros_like(keypoints), None, _NO_WORLD

    def _in_crop(self, frame: np.ndarray, box) -> tuple[np.ndarray, np.ndarray | None, np.ndarray] | None:
        """The crop stream on a square crop around ``box``: (keypoints (23, 3), mask or None, 3D keypoints)
        in frame pixels, or None when it finds nobody."""
        import cv2

        if self.crop is None:
            self.crop = _new_pose(self.config)
        size = (self.width, self.height)
        affine = self._crop_transform(box)
        n = self.config.crop_size
        patch = cv2.warpAffine(frame, affine, (n, n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        r = self.crop.process(patch)
        lm_crop = _landmarks(r, n, n)
        if lm_crop is None:
            return None
        inv = cv2.invertAffineTransform(affine)
        xy = lm_crop[:, :2] @ inv[:, :2].T + inv[:, 2]
        keypoints = blazepose_to_coco23(np.c_[xy, lm_crop[:, 2]], size)
        mask = None
        if self.config.masks and r.segmentation_mask is not None:
            back = cv2.warpAffine(
                r.segmentation_mask, inv, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
            )
            mask = back > self.config.mask_threshold
        return keypoints, mask, _world(r, keypoints)

    def _search(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Look for a small person in overlapping tiles; the best tile's keypoints, in frame pixels, and 3D
        keypoints."""
        import cv2

        if self.search is None:
            self.search = _new_pose(self.config, static=True)
        side = int(self.config.search_tile * self.height)
        n = self.config.crop_size
        best, best_score = None, 0.5
        for y in np.linspace(0, self.height - side, 2).astype(int):
            for x in np.linspace(0, max(self.width - side, 0), max(2, int(np.ceil(self.width / side)) + 1)).astype(int):
                patch = cv2.resize(frame[y : y + side, x : x + side], (n, n), interpolation=cv2.INTER_LINEAR)
                r = self.search.process(patch)
                lm = _landmarks(r, n, n)
                if lm is None:
                    continue
                lm[:, :2] = (lm[:, :2] + 0.5) * (side / n) - 0.5 + [x, y]  # cv2.resize maps pixel centres
                kp = blazepose_to_coco23(lm, (self.width, self.height))
                score = kp[:, 2].mean()
                if score > best_score:
                    best, best_score = (kp, _world(r, kp)), score
        return best


def detect_frames(
    frames: Iterable[np.ndarray], size: tuple[int, int], config: DetectConfig | None = None
) -> Iterator[tuple[np.ndarray, np.ndarray | None, np.ndarray]]:
    """Per frame, ``(keypoints (23, 3), mask (H, W) bool or None, 3D keypoints (23, 3), NaN where none)``;
    frames are (H, W, 3) uint8 RGB."""
    config = config or DetectConfig()
    tracker = _Tracker(config, *size)
    try:
        for frame in frames:
            yield tracker.step(frame)
    finally:
        tracker.close()


def detect_video(video: Video, config: DetectConfig | None = None, progress: bool = True) -> Detections:
    """Run MediaPipe Pose on the selected frames of ``video``. Frames with no person are kept with confidence
    0; raises :class:`DetectionError` if no frame has a person."""
    from tqdm import tqdm

    from monocap.video import iter_frames

    config = config or DetectConfig()
    size = video.image_size
    keypoints = np.zeros((video.num_frames, 23, 3), dtype=np.float32)
    masks = np.zeros((video.num_frames, size[1], size[0]), dtype=bool) if config.masks else None
    keypoints3d = np.full((video.num_frames, 23, 3), np.nan, dtype=np.float32)
    frames = tqdm(
        iter_frames(video), total=video.num_frames, desc="detect", unit="frame", disable=None if progress else True
    )
    for i, (kp, mask, world) in enumerate(detect_frames(frames, size, config)):
        keypoints[i], keypoints3d[i] = kp, world
        if masks is not None and mask is not None:
            masks[i] = mask
    if config.one_person:  # what the online gate let through before it knew better
        seen = (keypoints[..., 2] > 0).any(axis=1)
        keypoints = drop_blips(keypoints)
        dropped = seen & ~(keypoints[..., 2] > 0).any(axis=1)
        if dropped.any():
            log.info("dropped %d brief detections off the person's track (frames %s)", dropped.sum(), _frames(dropped))
            keypoints3d[dropped] = np.nan
            if masks is not None:
                masks[dropped] = False
    found = (keypoints[..., 2] > 0).any(axis=1)
    if not found.any():
        raise DetectionError(f"{video.source}: no person detected in any of its {video.num_frames} frames")
    log.info("person found in %d of %d frames", found.sum(), len(found))
    return Detections(
        keypoints=keypoints,
        layout=LAYOUT_COCO23,
        image_size=size,
        fps=video.fps,
        frame_indices=video.frame_indices,
        masks=masks,
        keypoints3d=keypoints3d,
    )


def _frames(flags: np.ndarray, most: int = 10) -> str:
    """(T,) bool -> the indices of the set frames, the first ``most`` of them, as text."""
    idx = np.nonzero(flags)[0]
    return ", ".join(map(str, idx[:most])) + (", ..." if len(idx) > most else "")
