"""Image-space metrics: mask alignment (002's IoU and out-of-mask rate) and rendering quality (PSNR, SSIM).

Masks are (T, H, W) bool. Pixels where the person is hidden by the scene (``occluded``, the ground truth's
occlusion mask) are excluded from both the prediction and the ground truth before counting, as 002 does:
a rendered body covering an occluded region is neither rewarded nor punished.

- ``mask_iou``: mean over frames (with a non-empty ground truth) of |P & G| / |P | G|;
- ``out_of_mask_rate``: 002's OMR: per frame, the predicted person pixels outside the ground-truth mask
  relative to the size of the ground-truth mask, |P \\ G| / |G|, averaged over the frames with a non-empty
  ground truth (so it can exceed 1);
- ``psnr_db``: 10 log10(peak^2 / MSE); ``ssim``: Wang et al.'s structural similarity (Gaussian window,
  sigma 1.5, as scikit-image with ``gaussian_weights=True``), averaged over channels.
"""

import numpy as np


def _exclude(pred, gt, occluded):
    if occluded is None:
        return pred, gt
    keep = ~occluded
    return pred & keep, gt & keep


def mask_iou(pred: np.ndarray, gt: np.ndarray, occluded: np.ndarray | None = None) -> float:
    pred, gt = _exclude(pred.astype(bool), gt.astype(bool), occluded)
    ious = [(p & g).sum() / (p | g).sum() for p, g in zip(pred, gt, strict=True) if g.any()]
    return float(np.mean(ious)) if ious else float("nan")


def out_of_mask_rate(pred: np.ndarray, gt: np.ndarray, occluded: np.ndarray | None = None) -> float:
    pred, gt = _exclude(pred.astype(bool), gt.astype(bool), occluded)
    rates = [(p & ~g).sum() / g.sum() for p, g in zip(pred, gt, strict=True) if g.any()]
    return float(np.mean(rates)) if rates else float("nan")


def psnr_db(pred: np.ndarray, gt: np.ndarray, peak: float = 1.0) -> float:
    mse = np.mean((pred.astype(np.float64) - gt.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(peak**2 / mse))


def ssim(pred: np.ndarray, gt: np.ndarray, peak: float = 1.0, sigma: float = 1.5) -> float:
    """(H, W) or (H, W, C) images in [0, peak]."""
    from scipy.ndimage import gaussian_filter

    x = pred.astype(np.float64)
    y = gt.astype(np.float64)
    if x.ndim == 2:
        x, y = x[..., None], y[..., None]
    c1, c2 = (0.01 * peak) ** 2, (0.03 * peak) ** 2
    truncate = 3.5
    values = []
    for ch in range(x.shape[-1]):
        a, b = x[..., ch], y[..., ch]

        def blur(img):
            return gaussian_filter(img, sigma, truncate=truncate)

        mu_a, mu_b = blur(a), blur(b)
        n = (2 * int(truncate * sigma + 0.5) + 1) ** 2
        corr = n / (n - 1)  # sample covariance, as scikit-image uses
        va = (blur(a * a) - mu_a**2) * corr
        vb = (blur(b * b) - mu_b**2) * corr
        cov = (blur(a * b) - mu_a * mu_b) * corr
        s = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a**2 + mu_b**2 + c1) * (va + vb + c2))
        pad = (int(truncate * sigma + 0.5) * 2 + 1 - 1) // 2
        values.append(s[pad:-pad, pad:-pad].mean())
    return float(np.mean(values))
