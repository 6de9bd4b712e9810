"""World-frame motion and camera metrics (metres in; the unit of each result is in its name).

Conventions: world frame +Y up, ground plane y = 0 unless given; positions (T, J, 3); fps frames per second.

- ``jitter_10ms3``: mean norm of the third difference x fps^3, in units of 10 m/s^3 (as WHAM / GVHMR report);
- ``foot_skating_ratio``: fraction of frames where a foot is within 10 cm of the ground while moving faster
  than 10 cm/s horizontally (002's definition), over the given foot joints;
- ``foot_sliding_mm``: mean horizontal displacement per frame of a foot during its ground-truth contacts
  (contact: ground-truth foot height under 5 cm and speed under 20 cm/s), GVHMR-style, in millimetres;
- ``ground_penetration_mm``: mean depth below the ground of the lowest foot point, over frames where it is
  below, in millimetres (0 when never below);
- ``w_mpjpe100_mm`` / ``wa_mpjpe100_mm``: 100-frame chunks; the prediction is aligned to the ground truth by
  the similarity transform fitted on the chunk's first two frames (W) or on the whole chunk (WA);
- ``rte_percent``: root (pelvis) trajectory error after a rigid + scale alignment of the whole trajectory,
  as a percentage of the ground-truth path length;
- ``ate_rmse_m``: camera positions' RMSE after Umeyama alignment, with or without scale.
"""

import numpy as np


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """(N, 3) -> scale s, rotation R, translation t minimizing |dst - (s R src + t)|^2 (Umeyama 1991)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    cov = b.T @ a / len(src)
    u, d, vt = np.linalg.svd(cov)
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[-1] = -1
    rot = u @ np.diag(sign) @ vt
    var = (a**2).sum() / len(src)
    scale = float((d * sign).sum() / var) if with_scale and var > 0 else 1.0
    return scale, rot, mu_d - scale * rot @ mu_s


def _apply(s, r, t, x):
    return s * x @ r.T + t


def jitter_10ms3(x: np.ndarray, fps: float) -> float:
    """(T, J, 3) positions -> mean |third difference| * fps^3 / 10 (units of 10 m/s^3)."""
    if len(x) < 4:
        return float("nan")
    j = x[3:] - 3 * x[2:-1] + 3 * x[1:-2] - x[:-3]
    return float(np.linalg.norm(j, axis=-1).mean() * fps**3 / 10)


def foot_skating_ratio(feet: np.ndarray, fps: float, height: float = 0.10, speed: float = 0.10) -> float:
    """(T, F, 3) foot positions (world, y up, ground y = 0) -> fraction of (frame, foot) pairs that are near
    the ground and sliding: y < ``height`` m and horizontal speed > ``speed`` m/s."""
    if len(feet) < 2:
        return float("nan")
    v = np.linalg.norm(np.diff(feet[..., [0, 2]], axis=0), axis=-1) * fps
    near = feet[1:, :, 1] < height
    return float((near & (v > speed)).mean())


def foot_sliding_mm(
    pred_feet: np.ndarray, gt_feet: np.ndarray, fps: float, height: float = 0.05, speed: float = 0.2
) -> float:
    """Mean horizontal displacement (mm / frame) of predicted feet over ground-truth contact frames."""
    if len(gt_feet) < 2:
        return float("nan")
    gt_v = np.linalg.norm(np.diff(gt_feet, axis=0), axis=-1) * fps
    contact = (gt_feet[1:, :, 1] < height) & (gt_v < speed)
    disp = np.linalg.norm(np.diff(pred_feet[..., [0, 2]], axis=0), axis=-1)
    return float(disp[contact].mean() * 1000) if contact.any() else float("nan")


def ground_penetration_mm(points: np.ndarray) -> float:
    """(T, P, 3) foot points (world, ground y = 0) -> mean depth below ground of each frame's lowest point,
    over the frames where it is below; 0 when never below."""
    lowest = points[..., 1].min(axis=1)
    below = lowest < 0
    return float(-lowest[below].mean() * 1000) if below.any() else 0.0


def w_mpjpe(pred: np.ndarray, gt: np.ndarray, chunk: int = 100, whole_chunk: bool = False) -> float:
    """World MPJPE (mm) over ``chunk``-frame chunks, each aligned by a similarity fitted on its first two
    frames (W-MPJPE) or on the whole chunk (WA-MPJPE)."""
    errors = []
    for start in range(0, len(gt), chunk):
        p, g = pred[start : start + chunk], gt[start : start + chunk]
        fit = slice(None) if whole_chunk else slice(0, 2)
        s, r, t = umeyama(p[fit].reshape(-1, 3), g[fit].reshape(-1, 3))
        errors.append(np.linalg.norm(_apply(s, r, t, p) - g, axis=-1).reshape(-1))
    return float(np.concatenate(errors).mean() * 1000)


def rte_percent(pred_root: np.ndarray, gt_root: np.ndarray) -> float:
    """(T, 3) root paths -> mean error after rigid + scale alignment, in % of the ground-truth path length."""
    s, r, t = umeyama(pred_root, gt_root)
    err = np.linalg.norm(_apply(s, r, t, pred_root) - gt_root, axis=-1).mean()
    length = np.linalg.norm(np.diff(gt_root, axis=0), axis=-1).sum()
    return float(100 * err / length) if length > 0 else float("nan")


def ate_rmse_m(pred_positions: np.ndarray, gt_positions: np.ndarray, with_scale: bool) -> float:
    """(T, 3) camera centres -> RMSE (m) after Umeyama alignment, with or without scale."""
    s, r, t = umeyama(pred_positions, gt_positions, with_scale)
    return float(np.sqrt((np.linalg.norm(_apply(s, r, t, pred_positions) - gt_positions, axis=-1) ** 2).mean()))
