"""2D detection metrics against ground truth (pixels).

- per-keypoint mean pixel error over ground-truth *visible* keypoints that the detector reported
  (confidence > 0), plus the fraction it reported (``detected``);
- PCK@0.1 torso: a visible keypoint is correct when reported within 0.1 x the torso size of the frame (the
  mean of the two shoulder-to-opposite-hip distances of the ground truth); unreported keypoints count as
  wrong; ``pck`` is over all 23 keypoints, ``pck_coco17`` over COCO's 17 (detectors without foot points);
- left/right swaps: for each left/right pair with both sides visible and reported, the pair is swapped when
  the crossed assignment is closer than half the straight one; the rate is over such pair-frames;
- mask IoU: per frame with a non-empty ground-truth mask, intersection over union with the predicted mask.
"""

from dataclasses import dataclass

import numpy as np

from monocap.errors import ValueRangeError
from monocap.evaluate.image import mask_iou
from monocap.layout import COCO23_NAMES
from monocap.validate import check_shape


@dataclass(frozen=True)
class Keypoint2DReport:
    """Figures of one comparison. ``per_keypoint``: name -> (mean error px, PCK, detected fraction)."""

    mean_error_px: float
    pck: float
    pck_coco17: float
    detected: float
    swap_rate: float
    mask_iou: float | None
    per_keypoint: dict[str, tuple[float, float, float]]
    frames: int


def torso_size(gt: np.ndarray, names: tuple[str, ...] = COCO23_NAMES) -> np.ndarray:
    """(T,) mean of |left_shoulder - right_hip| and |right_shoulder - left_hip| in pixels."""
    i = {n: k for k, n in enumerate(names)}
    a = np.linalg.norm(gt[:, i["left_shoulder"], :2] - gt[:, i["right_hip"], :2], axis=-1)
    b = np.linalg.norm(gt[:, i["right_shoulder"], :2] - gt[:, i["left_hip"], :2], axis=-1)
    return (a + b) / 2


def compare_keypoints(
    pred: np.ndarray,
    gt: np.ndarray,
    pred_masks: np.ndarray | None = None,
    gt_masks: np.ndarray | None = None,
    names: tuple[str, ...] = COCO23_NAMES,
    alpha: float = 0.1,
) -> Keypoint2DReport:
    """pred: (T, K, 3) x, y, confidence; gt: (T, K, 3) x, y, visible."""
    visible = gt[..., 2] > 0.5
    reported = pred[..., 2] > 0
    err = np.linalg.norm(pred[..., :2] - gt[..., :2], axis=-1)
    thresh = alpha * torso_size(gt, names)[:, None]
    correct = visible & reported & (err <= thresh)
    per = {}
    for k, name in enumerate(names):
        v = visible[:, k]
        if not v.any():
            continue
        r = v & reported[:, k]
        per[name] = (
            float(err[r, k].mean()) if r.any() else float("nan"),
            float(correct[v, k].mean()),
            float(r.sum() / v.sum()),
        )
    both = visible & reported
    swaps, pairs = 0, 0
    index = {n: k for k, n in enumerate(names)}
    for n in names:
        if not n.startswith("left_"):
            continue
        lk, rk = index[n], index["right_" + n[5:]]
        ok = both[:, lk] & both[:, rk]
        straight = err[ok, lk] + err[ok, rk]
        crossed = np.linalg.norm(pred[ok, lk, :2] - gt[ok, rk, :2], axis=-1) + np.linalg.norm(
            pred[ok, rk, :2] - gt[ok, lk, :2], axis=-1
        )
        swaps += int((crossed < 0.5 * straight).sum())
        pairs += int(ok.sum())
    iou = None
    if pred_masks is not None and gt_masks is not None:
        value = mask_iou(np.asarray(pred_masks), gt_masks)
        iou = None if np.isnan(value) else value
    return Keypoint2DReport(
        mean_error_px=float(err[both].mean()) if both.any() else float("nan"),
        pck=float(correct[visible].mean()) if visible.any() else float("nan"),
        pck_coco17=float(correct[:, :17][visible[:, :17]].mean()) if visible[:, :17].any() else float("nan"),
        detected=float(both.sum() / max(visible.sum(), 1)),
        swap_rate=swaps / pairs if pairs else 0.0,
        mask_iou=iou,
        per_keypoint=per,
        frames=len(gt),
    )


def _reported_error(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, K, 3) detected and exact keypoints -> the error pred - gt (T, K, 2) pixels, 0 where either does not
    report the keypoint, and (T, K) bool where both do (confidence > 0)."""
    check_shape("pred", pred, (None, None, 3))
    check_shape("gt", gt, pred.shape)
    ok = (pred[..., 2] > 0) & (gt[..., 2] > 0)
    return np.where(ok[..., None], pred[..., :2] - gt[..., :2], 0.0).astype(np.float64), ok


def _window_mean(err: np.ndarray, ok: np.ndarray, window: int) -> np.ndarray:
    """(T, K, 2) errors and (T, K) where they count -> their mean over a centred window of ``window`` frames
    (over the frames that count; 0 where ``ok`` is False)."""
    from scipy.ndimage import uniform_filter1d

    if window < 1:
        raise ValueRangeError(f"window must be at least 1 frame, got {window}")
    total = uniform_filter1d(err, window, axis=0, mode="nearest")
    count = uniform_filter1d(ok.astype(np.float64), window, axis=0, mode="nearest")[..., None]
    return np.where(ok[..., None], total / np.maximum(count, 1e-12), 0.0)


def slow_error(pred: np.ndarray, gt: np.ndarray, window: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """The part of a detector's error that a temporal filter cannot remove.

    pred: (T, K, 3) detected keypoints (x, y, confidence); gt: (T, K, 3) exact ones (x, y, visible). Returns
    the error pred - gt (T, K, 2) pixels averaged over a centred window of ``window`` frames (over the frames
    of the window where both report the keypoint, confidence > 0), and (T, K) bool: where both report it (the
    error is 0 elsewhere). Added to the exact keypoints it gives what an ideal temporal filter of the
    detections would leave: the error that is constant over ``window`` frames."""
    err, ok = _reported_error(pred, gt)
    return _window_mean(err, ok, window), ok


def fast_error_share(pred: np.ndarray, gt: np.ndarray, window: int = 9, clip_px: float = 30.0) -> float:
    """The share of a detector's squared error (pixels) that a ``window``-frame temporal filter removes: the
    energy of the error about its ``window``-frame average over its whole energy, on the keypoints both report,
    each error first clipped to ``clip_px`` so that a few swaps do not decide. About 1 - 1/window for noise
    independent from frame to frame, 0 for an error constant in time; NaN when nothing is reported.
    pred, gt: (T, K, 3) as for ``slow_error``."""
    err, ok = _reported_error(pred, gt)
    norm = np.linalg.norm(err, axis=-1, keepdims=True)
    err = err * np.minimum(1.0, clip_px / np.maximum(norm, 1e-12))
    total = float((err**2).sum())
    return float(((err - _window_mean(err, ok, window)) ** 2).sum() / total) if total > 0 else float("nan")
