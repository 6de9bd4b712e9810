"""The metric scale of a tracked camera's path, from the person's feet (SLAHMR's and TRAM's idea, solved in
closed form here).

A tracked camera's translations are known up to one factor ``s`` (metres per tracker unit). A body point seen
in frame t at ``x_t`` (camera frame, metres: the body's size fixes them) is in the world at
``R_t^T (x_t - s tr_t) = a_t - s b_t``; a planted foot keeps still there, so ``s`` is the factor that makes the
planted points' frame-to-frame motion ``da - s db`` smallest. With a robust (Geman-McClure) cost this needs no
contact labels: most feet are planted most of the time, and a swinging foot (metres per second) is an outlier
to a still one. The cost is searched over a log-spaced grid (0.01 to 1000) and the best value refined by
iteratively reweighted least squares (each step closed form).
"""

import numpy as np


def scale_from_still_points(
    a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None, sigma: float = 0.02, iterations: int = 10
) -> float | None:
    """The scale ``s`` (module docstring) from (T, P, 3) points ``a`` (``R_t^T x_t``) and (T, 3) ``b``
    (``R_t^T tr_t``); ``weights`` (T - 1, P) per step (0: not a candidate, e.g. not seen or not planted);
    ``sigma``: the robust scale of a still point's step (metres per frame). None when the camera's path
    hardly moves (its steps, weighted, are under 1e-9: the scale is not observable, and does not matter)."""
    da = a[1:] - a[:-1]  # (T-1, P, 3)
    db = (b[1:] - b[:-1])[:, None, :]  # (T-1, 1, 3)
    w = np.ones(da.shape[:2]) if weights is None else np.asarray(weights, dtype=np.float64)
    w = np.where(np.isfinite(da).all(-1), w, 0.0)
    da = np.nan_to_num(da)
    motion = float((w * (db**2).sum(-1)).sum())
    if motion < 1e-9 or w.sum() == 0:
        return None

    def cost(s: float) -> float:
        r2 = ((da - s * db) ** 2).sum(-1)
        return float((w * r2 / (r2 + sigma**2)).sum())

    grid = np.logspace(-2, 3, 241)
    s = float(grid[np.argmin([cost(g) for g in grid])])
    for _ in range(iterations):
        r2 = ((da - s * db) ** 2).sum(-1)
        wr = w * sigma**2 / (r2 + sigma**2) ** 2  # Geman-McClure's IRLS weight
        den = float((wr * (db**2).sum(-1)).sum())
        if den < 1e-12:
            break
        s = max(float((wr * (da * db).sum(-1)).sum()) / den, 1e-3)
    return s
