"""A detection-noise simulator: ground-truth 2D keypoints in, detector-like keypoints out.

What a real 2D detector does, and what this reproduces (all rates are parameters, all draws seeded):
- jitter: Gaussian pixel noise with standard deviation ``sigma`` x the person's size (the diagonal of the
  keypoints' bounding box), part white (per frame) and part slowly varying (AR(1), ``bias_share``);
- outliers: now and then a keypoint lands far off (``outlier_prob``, ``outlier_scale`` x size);
- dropouts: a keypoint is not reported (confidence 0) with probability ``dropout_visible`` when visible and
  ``dropout_occluded`` when hidden by the scene; keypoints outside the image are never reported;
- occluded keypoints that are reported are guessed: larger noise (``occluded_sigma``) and low confidence;
- left/right swaps: with probability ``swap_prob`` per frame a swap starts and lasts a few frames, exchanging
  the left and right keypoints of the legs or of the whole body (a classic detector failure);
- confidences know only what a detector could: not the error of a point (a jittered, far-off or swapped
  keypoint is reported as confidently as any other), and whether it is hidden only as a detector sees it,
  imperfectly: a keypoint that looks visible draws from 0.55-0.98, one that looks hidden from 0.05-0.45, and
  ``looks_hidden`` of the visible ones and ``looks_visible`` of the hidden ones look the other way. (Until
  noise version 2 the confidence fell with the point's true error, 0.6-0.98 minus twice the error over the
  person's size: ground truth that no detector has.)
"""

from dataclasses import dataclass

import numpy as np

from monocap.layout import COCO23_NAMES, flip_indices


@dataclass(frozen=True)
class NoiseConfig:
    sigma: float = 0.012
    bias_share: float = 0.4
    outlier_prob: float = 0.01
    outlier_scale: float = 0.15
    dropout_visible: float = 0.02
    dropout_occluded: float = 0.5
    occluded_sigma: float = 0.05
    swap_prob: float = 0.01
    swap_frames: tuple[int, int] = (1, 6)
    looks_hidden: float = 0.03
    looks_visible: float = 0.15


LEG_NAMES = {"hip", "knee", "ankle", "big_toe", "small_toe", "heel"}


def simulate_detections(
    keypoints2d: np.ndarray,
    image_size: tuple[int, int],
    rng: np.random.Generator,
    config: NoiseConfig | None = None,
    names: tuple[str, ...] = COCO23_NAMES,
) -> np.ndarray:
    """keypoints2d: (T, K, 3) ground truth ``x, y, visible`` (visible: 1 seen, 0 hidden by the scene or outside
    the image). Returns (T, K, 3) ``x, y, confidence`` like a detector's output."""
    config = config or NoiseConfig()
    t, k, _ = keypoints2d.shape
    width, height = image_size
    xy = keypoints2d[..., :2].copy()
    visible = keypoints2d[..., 2] > 0.5
    inside = (xy[..., 0] >= 0) & (xy[..., 0] <= width - 1) & (xy[..., 1] >= 0) & (xy[..., 1] <= height - 1)
    lo, hi = xy.min(axis=1), xy.max(axis=1)
    size = np.maximum(np.linalg.norm(hi - lo, axis=1), 10.0)[:, None, None]  # (T, 1, 1) pixels

    white = rng.standard_normal((t, k, 2)) * np.sqrt(1 - config.bias_share**2)
    bias = np.zeros((t, k, 2))
    state = rng.standard_normal((k, 2))
    for i in range(t):
        state = 0.9 * state + np.sqrt(1 - 0.81) * rng.standard_normal((k, 2))
        bias[i] = state
    noise = (white + config.bias_share * bias) * config.sigma * size
    noise = np.where(visible[..., None], noise, rng.standard_normal((t, k, 2)) * config.occluded_sigma * size)
    outliers = rng.uniform(size=(t, k)) < config.outlier_prob
    person_size = np.broadcast_to(size[..., 0], (t, k))
    noise[outliers] += (
        rng.standard_normal((int(outliers.sum()), 2)) * (config.outlier_scale * person_size[outliers])[:, None]
    )
    out_xy = xy + noise

    flip = np.array(flip_indices(names))
    legs = np.array([any(n.endswith(p) for p in LEG_NAMES) for n in names])
    i = 0
    while i < t:
        if rng.uniform() < config.swap_prob:
            length = int(rng.integers(config.swap_frames[0], config.swap_frames[1] + 1))
            which = legs if rng.uniform() < 0.6 else np.ones(k, bool)
            perm = np.where(which, flip, np.arange(k))
            out_xy[i : i + length] = out_xy[i : i + length][:, perm]
            i += length
        else:
            i += 1

    flipped = rng.uniform(size=(t, k)) < np.where(visible, config.looks_hidden, config.looks_visible)
    looks_visible = visible ^ flipped
    conf = np.where(looks_visible, rng.uniform(0.55, 0.98, (t, k)), rng.uniform(0.05, 0.45, (t, k)))
    dropped = rng.uniform(size=(t, k)) < np.where(visible, config.dropout_visible, config.dropout_occluded)
    conf[dropped | ~inside] = 0.0
    out_xy[conf == 0] = 0.0
    return np.concatenate([out_xy, conf[..., None]], axis=-1).astype(np.float32)
