"""The main subject of a clip: the person a viewer would call the subject, chosen once per clip.

For each track, over the frames it is seen::

    score = coverage * size * centrality * activity * staying

- coverage: the fraction of the clip's frames the person is seen in (someone seen briefly is not the subject);
- size: the median box height over the image height (the subject is filmed close);
- centrality: the mean over frames of ``1 - 0.5 d``, ``d`` the box centre's distance from the image centre over
  half the image diagonal (1 centred, 0.5 in a corner: framing counts, but less than size);
- activity: ``0.5 + 0.5 min(1, m / 0.5)``, ``m`` the median speed of the keypoints relative to the person's
  own box centre, in box heights per second (the dancer moves, the bystander stands; a person walking across
  gets credit only for their limbs, not for the walk);
- staying: ``max(0.3, 1 - r)``, ``r`` the range of the box centre's x over the clip, in image widths (a
  passer-by crosses the frame; the subject stays in it, or the camera follows them).

The product means a person must do well on every cue; the highest score is the main subject for the whole clip.
"""

import numpy as np

from monocap.errors import ShapeError


def main_scores(keypoints: np.ndarray, boxes: np.ndarray, image_size: tuple[int, int], fps: float) -> np.ndarray:
    """(N, T, K, 3) keypoints and (N, T, 4) boxes (NaN where not seen) -> (N,) scores (see the module
    docstring); 0 for a person never seen."""
    if keypoints.ndim != 4 or keypoints.shape[-1] != 3 or boxes.shape != keypoints.shape[:2] + (4,):
        raise ShapeError(f"expected keypoints (N, T, K, 3) and boxes (N, T, 4), got {keypoints.shape}, {boxes.shape}")
    width, height = image_size
    half_diagonal = np.hypot(width, height) / 2
    n = keypoints.shape[0]
    scores = np.zeros(n)
    for i in range(n):
        seen = np.isfinite(boxes[i]).all(axis=1)
        if not seen.any():
            continue
        b = boxes[i, seen]
        h = np.maximum(b[:, 3] - b[:, 1], 1.0)
        centre = np.c_[(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2]
        d = np.linalg.norm(centre - [width / 2, height / 2], axis=1) / half_diagonal
        coverage = seen.mean()
        size = float(np.median(h)) / height
        centrality = float(np.mean(1 - 0.5 * np.clip(d, 0, 1)))
        activity = 0.5 + 0.5 * min(1.0, _limb_speed(keypoints[i], boxes[i], fps) / 0.5)
        staying = max(0.3, 1 - float(np.ptp(centre[:, 0])) / width)
        scores[i] = coverage * size * centrality * activity * staying
    return scores


def _limb_speed(keypoints: np.ndarray, boxes: np.ndarray, fps: float) -> float:
    """Median speed of (T, K, 3) keypoints about their box centre, in box heights per second, over pairs of
    consecutive frames where both are seen (0 with none)."""
    centre = np.c_[(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2]
    h = boxes[:, 3] - boxes[:, 1]
    rel = (keypoints[..., :2] - centre[:, None]) / np.maximum(h, 1.0)[:, None, None]
    ok = (keypoints[..., 2] > 0.3) & np.isfinite(h)[:, None]
    both = ok[1:] & ok[:-1]
    if not both.any():
        return 0.0
    speed = np.linalg.norm(rel[1:] - rel[:-1], axis=-1)[both] * fps
    return float(np.median(speed))
