"""Scene-human separation by semantic-perturbed mode estimation (002, eq. 1).

The static scene at a pixel is the mode of its colour over time, ``S(x, y) = mode_t I_t(x, y)``, taken in
discrete bins: each channel quantized to ``bins`` levels, a colour's bin the triple of levels (``bins**3``
joint bins). The mode's colour is the mean of the frames' colours in the winning bin (not the bin's centre,
so the background is not posterized).

A person who stands still for most of the clip would be the mode where they stand. 002's remedy, built here:
before the histogram, the pixels inside the (dilated) person masks are replaced by uniform random colours, so
the person's votes spread over all ``bins**3`` bins while the scene, seen in the remaining frames, keeps its
own; the scene wins wherever it is seen in more frames than the noise puts into any single bin (a few
frames). The winning bin's colour is the mean of its unperturbed samples (a uniformly random colour lands in
a uniformly random bin, so the noise is drawn as bins directly). Where the winning bin holds no unperturbed
sample (the person covers the pixel in every frame, or nearly), nothing shows the scene; those pixels are
reported (``never_seen``) and filled from the nearest seen ones (OpenCV's Telea inpainting).
"""

from dataclasses import dataclass

import numba
import numpy as np

from monocap.errors import ShapeError, ValueRangeError


@dataclass(frozen=True)
class ModeConfig:
    """bins: quantization levels per channel. max_frames: frames used (evenly spaced) on long clips.
    perturb: 002's semantic perturbation (False: the plain mode, the ablation). dilate_frac: the masks are
    dilated by this fraction of the image's longer side before perturbing. seed: the noise's seed."""

    bins: int = 8
    max_frames: int = 150
    perturb: bool = True
    dilate_frac: float = 0.01
    seed: int = 0


@numba.njit(cache=True, parallel=True)
def _mode(frames, keys, clean, out, votes, found):
    """Per pixel: the most frequent key over time (ties: the smallest key), and the mean colour of the frames
    in it that are not perturbed (``clean``); ``found`` False where the winning bin holds no such frame."""
    t_len, h, w = keys.shape
    for y in numba.prange(h):
        buf = np.empty(t_len, dtype=keys.dtype)
        for x in range(w):
            for t in range(t_len):
                buf[t] = keys[t, y, x]
            srt = np.sort(buf)
            best, best_n, run = srt[0], 1, 1
            for t in range(1, t_len):
                run = run + 1 if srt[t] == srt[t - 1] else 1
                if run > best_n:
                    best_n, best = run, srt[t]
            acc0, acc1, acc2, n_clean = 0.0, 0.0, 0.0, 0
            for t in range(t_len):
                if keys[t, y, x] == best and clean[t, y, x]:
                    n_clean += 1
                    acc0 += frames[t, y, x, 0]
                    acc1 += frames[t, y, x, 1]
                    acc2 += frames[t, y, x, 2]
            found[y, x] = n_clean > 0
            n_used = max(n_clean, 1)
            out[y, x, 0] = acc0 / n_used
            out[y, x, 1] = acc1 / n_used
            out[y, x, 2] = acc2 / n_used
            votes[y, x] = best_n


def frame_subset(num_frames: int, max_frames: int) -> np.ndarray:
    """Indices of at most ``max_frames`` evenly spaced frames of ``num_frames``."""
    if num_frames <= max_frames:
        return np.arange(num_frames)
    return np.unique(np.linspace(0, num_frames - 1, max_frames).round().astype(np.int64))


def dilate_masks(masks: np.ndarray, radius: int) -> np.ndarray:
    """(T, H, W) bool masks dilated by a disc of ``radius`` pixels."""
    import cv2

    if radius <= 0:
        return masks.astype(bool)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return np.stack([cv2.dilate(m.astype(np.uint8), kernel) > 0 for m in masks])


@dataclass(frozen=True)
class Background:
    """image: (H, W, 3) uint8 the static scene. votes: (H, W) int frames in the winning bin. never_seen:
    (H, W) bool pixels covered by the (dilated) person in every frame used, filled by inpainting."""

    image: np.ndarray
    votes: np.ndarray
    never_seen: np.ndarray


def scene_mode(frames: np.ndarray, masks: np.ndarray | None, config: ModeConfig | None = None) -> Background:
    """The static scene of ``frames`` (T, H, W, 3) uint8 RGB, the person's pixels ``masks`` (T, H, W) bool
    perturbed first (``config.perturb``; masks may be None only without perturbation)."""
    config = config or ModeConfig()
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ShapeError(f"frames: expected (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    if len(frames) == 0:
        raise ShapeError("frames: no frames")
    if not 2 <= config.bins <= 256:
        raise ValueRangeError(f"bins must be in 2..256, got {config.bins}")
    if masks is not None and masks.shape != frames.shape[:3]:
        raise ShapeError(f"masks: expected {frames.shape[:3]}, got {masks.shape}")
    keep = frame_subset(len(frames), config.max_frames)
    if len(keep) < len(frames):
        frames = frames[keep]
        masks = None if masks is None else masks[keep]
    t_len, h, w = frames.shape[:3]
    clean = np.ones((t_len, h, w), dtype=np.bool_)
    if config.perturb:
        if masks is None:
            raise ValueRangeError("semantic perturbation needs the person masks (detections with masks)")
        clean = ~dilate_masks(masks, round(config.dilate_frac * max(h, w)))
    rng = np.random.default_rng(config.seed)
    n_bins = config.bins**3
    keys = np.empty((t_len, h, w), dtype=np.uint16 if n_bins <= 65536 else np.uint32)
    for t in range(t_len):  # one frame at a time: no clip-sized integer copies
        q = (frames[t].astype(np.int32) * config.bins) >> 8
        key = (q[..., 0] * config.bins + q[..., 1]) * config.bins + q[..., 2]
        noisy = ~clean[t]
        # a uniformly random colour falls in a uniformly random bin: the perturbation's votes, drawn directly
        key[noisy] = rng.integers(0, n_bins, size=int(noisy.sum()))
        keys[t] = key
    out = np.empty((h, w, 3), dtype=np.float64)
    votes = np.empty((h, w), dtype=np.int64)
    found = np.empty((h, w), dtype=np.bool_)
    _mode(frames, keys, clean, out, votes, found)
    never = ~found
    image = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    if never.any() and not never.all():
        import cv2

        image = cv2.inpaint(image, never.astype(np.uint8), 5, cv2.INPAINT_TELEA)
    return Background(image, votes, never)
