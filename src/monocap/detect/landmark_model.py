"""BlazePose's landmark model run directly, one stream per person, on a region of interest we choose.

MediaPipe's legacy ``solutions.pose`` graph follows one person and runs its own person detector whenever it has
lost them (38 ms a frame here on a 384-pixel crop, most of it the graph). With several people, monocap finds
everyone with MoveNet and needs only the landmark model itself, on each person's region: the same
``pose_landmark_full.tflite`` the legacy graph runs (``model_complexity=1``, shipped in the MediaPipe wheel),
invoked through LiteRT (10 ms a person on 2 cores). The steps follow MediaPipe's graph
(``pose_landmark_by_roi``, ``tensors_to_pose_landmarks_and_segmentation``, ``pose_landmark_filtering``,
``pose_landmarks_to_roi``):

- **Region**: a square around a centre with an "up" direction, turned so that up points up in the 256 x 256
  input, RGB scaled to [0, 1]. The first region comes from MoveNet's keypoints (the centre between the hips, up
  towards the shoulders, the side 2.5 x the farthest keypoint's distance from the centre); then, as MediaPipe
  does, from the model's two auxiliary landmarks of the previous frame (centre and scale point, side 2 x their
  distance x ``roi_scale``).
- **Outputs**: 39 landmarks (x, y, z in input pixels, visibility and presence logits; the 33 of BlazePose then
  the 2 auxiliary ones), refined by the 64 x 64 heatmap (weighted mean of the sigmoid over a 7 x 7 window where
  it reaches 0.5); the person flag (the sigmoid over ``min_presence``, else nobody); world landmarks (metres,
  turned back by the region's rotation); the segmentation logits (256 x 256, sigmoid).
- **Smoothing**: one-euro filters on the landmarks (min cutoff 0.1, beta 40) and, heavier, on the auxiliary
  ones (0.01, 1), values scaled by the person's size, and a low-pass filter (0.1) on the visibilities, as
  MediaPipe's. The mask is not smoothed.
"""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

INPUT = 256
HEATMAP = 64
#: BlazePose's landmark indices of the hips and shoulders (left, right).
_HIPS, _SHOULDERS = (23, 24), (11, 12)


def landmark_model_path() -> Path:
    """The landmark model of the installed MediaPipe (``mediapipe/modules/pose_landmark/pose_landmark_full.tflite``),
    found without importing MediaPipe; raises :class:`~monocap.errors.DependencyError` when it is missing."""
    from monocap.deps import MEDIAPIPE, package_file

    return package_file(MEDIAPIPE, "modules", "pose_landmark", "pose_landmark_full.tflite")


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.clip(x, -60, 60)))


@dataclass(frozen=True)
class Region:
    """A square region: centre (2,) frame pixels, side in pixels, up (2,) unit vector in the frame (the
    direction that becomes "up" in the model's input)."""

    centre: np.ndarray
    side: float
    up: np.ndarray

    def affine(self, size: int = INPUT) -> np.ndarray:
        """2x3 affine taking frame pixels to input pixels (pixel centres at integers)."""
        ux, uy = self.up
        rot = np.array([[-uy, ux], [-ux, -uy]]) * (size / self.side)  # takes ``up`` to (0, -1)
        return np.c_[rot, (size - 1) / 2 - rot @ self.centre]

    def turned(self, degrees: float) -> "Region":
        a = np.deg2rad(degrees)
        c, s = np.cos(a), np.sin(a)
        return Region(
            self.centre, self.side, np.array([c * self.up[0] - s * self.up[1], s * self.up[0] + c * self.up[1]])
        )


def region_from_keypoints(keypoints: np.ndarray, min_conf: float = 0.2) -> Region | None:
    """A region from (17+, 3) ``coco17``-ordered keypoints (MoveNet's): centred between the hips (or the
    shoulders, or on the confident keypoints' mean), up towards the shoulders, side 2.5 x the farthest
    confident keypoint's distance; None with fewer than 4 confident keypoints."""
    ok = keypoints[:17, 2] > min_conf
    if ok.sum() < 4:
        return None
    pts = keypoints[:17, :2].astype(np.float64)
    hips, shoulders = [11, 12], [5, 6]
    hip = pts[hips].mean(0) if ok[hips].all() else None
    sho = pts[shoulders].mean(0) if ok[shoulders].all() else None
    centre = hip if hip is not None else (sho if sho is not None else pts[ok].mean(0))
    up = np.array([0.0, -1.0])
    if hip is not None and sho is not None and np.linalg.norm(sho - hip) > 1e-3:
        up = (sho - hip) / np.linalg.norm(sho - hip)
    radius = max(float(np.linalg.norm(pts[ok] - centre, axis=1).max()), 8.0)
    return Region(centre, 2.5 * radius, up)


@dataclass
class OneEuro:
    """MediaPipe's one-euro filter over arrays (``LandmarksSmoothingCalculator``): rate in Hz."""

    min_cutoff: float
    beta: float
    derivative_cutoff: float = 1.0
    _x: np.ndarray | None = None
    _raw: np.ndarray | None = None
    _dx: np.ndarray | None = None

    def reset(self) -> None:
        self._x = self._raw = self._dx = None

    @staticmethod
    def _alpha(cutoff, rate: float):
        tau = 1.0 / (2 * np.pi * cutoff)
        return 1.0 / (1.0 + tau * rate)

    def __call__(self, value: np.ndarray, rate: float, value_scale: float) -> np.ndarray:
        if self._x is None:
            self._x, self._raw, self._dx = value.copy(), value.copy(), np.zeros_like(value)
            return value
        d = (value - self._raw) * value_scale * rate
        a_d = self._alpha(self.derivative_cutoff, rate)
        self._dx = a_d * d + (1 - a_d) * self._dx
        a = self._alpha(self.min_cutoff + self.beta * np.abs(self._dx), rate)
        self._x = a * value + (1 - a) * self._x
        self._raw = value.copy()
        return self._x


@dataclass(frozen=True)
class Landmarks:
    """One person's landmarks in a frame. image: (33, 3) x, y pixels and visibility; world: (33, 3) metres
    (MediaPipe's world landmarks, camera-like axes about the hips); mask: (h, w) float32 in [0, 1], the
    person's segmentation over the frame's pixels ``mask_box`` = x0 y0 x1 y1 (end exclusive: the region the
    model saw, clipped to the frame; zero outside it), or None; presence: the person flag's score."""

    image: np.ndarray
    world: np.ndarray
    mask: np.ndarray | None
    presence: float
    mask_box: tuple[int, int, int, int] = (0, 0, 0, 0)

    def full_mask(self, size: tuple[int, int]) -> np.ndarray | None:
        """The mask over the whole (width, height) frame, (H, W) float32."""
        if self.mask is None:
            return None
        out = np.zeros((size[1], size[0]), np.float32)
        x0, y0, x1, y1 = self.mask_box
        out[y0:y1, x0:x1] = self.mask
        return out


class LandmarkModel:
    """The landmark model through LiteRT, shared by every stream of a video."""

    def __init__(self) -> None:
        from monocap.deps import NativeNotices
        from monocap.detect.movenet import litert_interpreter

        self._it = litert_interpreter(model_path=str(landmark_model_path()))
        with NativeNotices():  # LiteRT's delegate line comes here
            self._it.allocate_tensors()
        self._input = self._it.get_input_details()[0]["index"]
        self._outputs = [o["index"] for o in self._it.get_output_details()]

    def __call__(self, patch: np.ndarray) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]:
        """(256, 256, 3) uint8 RGB -> landmarks (39, 5) raw, presence score, segmentation logits (256, 256),
        heatmap (64, 64, 39) logits, world (39, 3)."""
        self._it.set_tensor(self._input, (patch.astype(np.float32) / 255.0)[None])
        self._it.invoke()
        lm, flag, seg, heat, world = (self._it.get_tensor(i)[0] for i in self._outputs)
        return lm.reshape(39, 5), float(_sigmoid(flag.reshape(-1)[0])), seg[..., 0], heat, world.reshape(39, 3)


def refine_from_heatmap(landmarks: np.ndarray, heatmap: np.ndarray, kernel: int = 7, min_confidence: float = 0.5):
    """(L, 2) landmarks in normalised input coordinates and the (h, w, L) heatmap logits -> refined (L, 2)
    (MediaPipe's ``RefineLandmarksFromHeatmapCalculator``: the sigmoid-weighted mean of the cells' indices over
    a ``kernel`` window, divided by the heatmap's size, where the window's peak reaches ``min_confidence``;
    cells beyond the heatmap's edge weigh 0). See :func:`refine_from_heatmap_reference` for the loop."""
    h, w, n = heatmap.shape
    off = (kernel - 1) // 2
    col = (landmarks[:, 0] * w).astype(int)  # C++'s int(): truncation towards zero
    row = (landmarks[:, 1] * h).astype(int)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    steps = np.arange(-off, off + 1)
    rows = row[:, None, None] + steps[None, :, None]  # (L, k, 1)
    cols = col[:, None, None] + steps[None, None, :]  # (L, 1, k)
    valid = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w) & inside[:, None, None]
    logits = heatmap[np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1), np.arange(n)[:, None, None]]
    conf = np.where(valid, _sigmoid(logits), 0.0)
    total = conf.sum(axis=(1, 2))
    refine = inside & (conf.max(axis=(1, 2)) >= min_confidence) & (total > 0)
    safe = np.where(total > 0, total, 1.0)
    out = landmarks.copy()
    out[refine, 0] = ((conf * cols).sum(axis=(1, 2)) / w / safe)[refine]
    out[refine, 1] = ((conf * rows).sum(axis=(1, 2)) / h / safe)[refine]
    return out


def refine_from_heatmap_reference(landmarks: np.ndarray, heatmap: np.ndarray, kernel: int = 7,
                                  min_confidence: float = 0.5):  # fmt: skip
    """The obviously-correct loop that :func:`refine_from_heatmap` vectorises (for the tests)."""
    h, w, _ = heatmap.shape
    out = landmarks.copy()
    off = (kernel - 1) // 2
    for k in range(len(landmarks)):
        col, row = int(landmarks[k, 0] * w), int(landmarks[k, 1] * h)
        if not (0 <= col < w and 0 <= row < h):
            continue
        r0, r1, c0, c1 = max(0, row - off), min(h, row + off + 1), max(0, col - off), min(w, col + off + 1)
        conf = _sigmoid(heatmap[r0:r1, c0:c1, k])
        total = conf.sum()
        if conf.max() >= min_confidence and total > 0:
            rows, cols = np.mgrid[r0:r1, c0:c1]
            out[k] = [(cols * conf).sum() / w / total, (rows * conf).sum() / h / total]
    return out


@dataclass
class LandmarkStream:
    """One person's landmarks frame after frame: the region follows the person through the model's auxiliary
    landmarks, and the landmarks are smoothed (see the module docstring). ``rate``: frames per second."""

    model: LandmarkModel
    size: tuple[int, int]
    rate: float = 30.0
    masks: bool = True
    smooth: bool = True
    min_presence: float = 0.5
    roi_scale: float = 1.25
    region: Region | None = None
    _filters: dict = field(default_factory=dict)
    _visibility: np.ndarray | None = None

    def reset(self) -> None:
        self.region, self._visibility = None, None
        for f in self._filters.values():
            f.reset()

    def run(self, frame: np.ndarray, region: Region) -> Landmarks | None:
        """The model on ``region`` of an (H, W, 3) uint8 RGB frame; None when the person flag is under
        ``min_presence``. Does not change the stream's state."""
        import cv2

        affine = region.affine()
        patch = cv2.warpAffine(frame, affine, (INPUT, INPUT), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        raw, presence, seg, heat, world = self.model(patch)
        if presence < self.min_presence:
            return None
        norm = refine_from_heatmap(raw[:, :2] / INPUT, heat)
        inv = cv2.invertAffineTransform(affine)
        xy = (norm * INPUT - 0.5) @ inv[:, :2].T + inv[:, 2]
        rot = affine[:, :2] / np.linalg.norm(affine[0, :2])  # the region's rotation, frame -> input
        world_xy = world[:, :2] @ rot  # back to the frame's axes (rot is orthonormal: inverse = transpose)
        world_full = np.c_[world_xy, world[:, 2]]
        vis = _sigmoid(raw[:, 3])
        mask, box = None, (0, 0, 0, 0)
        if self.masks:
            # only over the frame's pixels the region covers: its corners' box, clipped
            corners = np.array([[0, 0, 1], [INPUT, 0, 1], [0, INPUT, 1], [INPUT, INPUT, 1]], float) @ inv.T
            width, height = self.size
            x0, y0 = (max(0, int(np.floor(c))) for c in corners.min(axis=0))
            x1, y1 = (
                min(width, int(np.ceil(corners[:, 0].max())) + 1),
                min(height, int(np.ceil(corners[:, 1].max())) + 1),
            )
            if x1 > x0 and y1 > y0:
                shifted = inv - np.array([[0, 0, x0], [0, 0, y0]], float)  # the frame's pixel (x0, y0) at 0, 0
                mask = cv2.warpAffine(_sigmoid(seg).astype(np.float32), shifted, (x1 - x0, y1 - y0),
                                      flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)  # fmt: skip
                box = (x0, y0, x1, y1)
        return Landmarks(np.c_[xy, vis], world_full, mask, presence, box)

    def step(self, frame: np.ndarray, region: Region | None = None) -> Landmarks | None:
        """The next frame: on ``region`` when given (a new or re-found person), else on the region the previous
        frame's landmarks give. Updates the smoothing and the next region; None (and a reset) when the person
        is not found."""
        region = region if region is not None else self.region
        if region is None:
            return None
        found = self.run(frame, region)
        if found is None:
            self.reset()
            return None
        image, world = found.image.copy(), found.world
        if self.smooth:
            image, world = self._smoothed(image, world)
        self.region = self._next_region(image[33:35, :2])
        return Landmarks(image[:33], world[:33], found.mask, found.presence, found.mask_box)

    def _filter(self, name: str, min_cutoff: float, beta: float) -> OneEuro:
        if name not in self._filters:
            self._filters[name] = OneEuro(min_cutoff, beta)
        return self._filters[name]

    def _smoothed(self, image: np.ndarray, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xy = image[:, :2]
        box = xy[:33].max(0) - xy[:33].min(0)
        scale = 1.0 / max(float(box.mean()), 1.0)
        main = self._filter("landmarks", 0.1, 40.0)(xy[:33], self.rate, scale)
        aux = self._filter("auxiliary", 0.01, 1.0)(xy[33:], self.rate, scale)
        vis = image[:, 2] if self._visibility is None else 0.1 * image[:, 2] + 0.9 * self._visibility
        self._visibility = vis
        return np.c_[np.r_[main, aux], vis], world

    def _next_region(self, aux: np.ndarray) -> Region:
        """MediaPipe's region from the auxiliary landmarks: centre the first, side 2 x the distance to the
        second x ``roi_scale``, up the direction from the first to the second."""
        centre, scale = aux[0], aux[1]
        d = scale - centre
        r = max(float(np.linalg.norm(d)), 4.0)
        return Region(
            centre.astype(np.float64),
            2 * r * self.roi_scale,
            d / r if np.linalg.norm(d) > 1e-6 else np.array([0.0, -1.0]),
        )
