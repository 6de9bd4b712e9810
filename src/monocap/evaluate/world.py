"""World-frame motion and camera metrics (metres in; the unit of each result is in its name), each following a
named peer's protocol (the README's metric table gives the peer's function).

Conventions: world frame +Y up, ground plane y = 0 unless given; positions (T, J, 3); fps frames per second.

- ``jitter_10ms3``: mean norm of the third difference x fps^3, in units of 10 m/s^3 (WHAM / GVHMR);
- ``accel_ms2``: mean norm of the joints' second difference x fps^2, m/s^2 (002's ``Acc``, a motion-quality
  figure needing no ground truth);
- ``skating_ratio``: 002's ``Skat`` as RoHM's evaluation computes it: a foot skates in a frame when its ankle and
  its toe both move faster than 0.1 m/s horizontally with the ankle under 15 cm and the toe under 10 cm; a frame
  counts when both feet skate;
- ``foot_sliding_mm``: WHAM's / GVHMR's: over four foot points (heel and toe of each foot), contact where the
  ground-truth point moves less than 1 cm in a frame (no height test); the mean 3D displacement of the
  predicted point over those frames, mm;
- ``toe_penetration_mm``: 002's ``Dist`` (RoHM's): the toe joints' depth below the ground, max(0, -y), averaged
  over every frame and toe, mm;
- ``w_mpjpe`` (W-MPJPE100 / WA-MPJPE100): 100-frame chunks; the prediction is aligned to the ground truth by the
  similarity fitted on the chunk's first two frames (W) or on the whole chunk (WA) (WHAM / GVHMR);
- ``rte_percent``: WHAM's / GVHMR's / TRAM's RTE: the root path rigidly aligned (rotation and translation, no
  scale) to the ground truth's, the mean per-frame error over the ground-truth path length, in %;
- ``ate_m``: camera positions after Umeyama alignment, with or without scale: RMSE (as ODHSR reports) and mean
  (evo's ``mean``, as TRAM reports).
- ``rpe``: evo's relative pose error over ``delta`` frames (``evo_rpe --delta 1 --delta_unit f``): per pair the
  error ``(Q_i^-1 Q_i+d)^-1 (P_i^-1 P_i+d)`` of camera-to-world poses, the prediction's positions first put in
  the ground truth's frame (and scale) by the Umeyama alignment; the RMSE of its translation (m) and of its
  rotation angle (degrees).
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


def accel_ms2(x: np.ndarray, fps: float) -> float:
    """(T, J, 3) positions -> mean |second difference| * fps^2 over frames and joints, m/s^2 (002's Acc)."""
    if len(x) < 3:
        return float("nan")
    return float(np.linalg.norm(x[2:] - 2 * x[1:-1] + x[:-2], axis=-1).mean() * fps**2)


def skating_ratio(
    ankles: np.ndarray,
    toes: np.ndarray,
    fps: float,
    speed: float = 0.1,
    ankle_height: float = 0.15,
    toe_height: float = 0.10,
) -> float:
    """002's skating ratio (RoHM's rule). ankles, toes: (T, 2, 3) world positions of the left and right foot's
    ankle and toe joints (ground y = 0). A foot skates in frame t (1 <= t < T) when its ankle and toe both moved
    faster than ``speed`` m/s horizontally from frame t-1, the ankle is under ``ankle_height`` m and the toe under
    ``toe_height`` m at frame t; returns the fraction of those T-1 frames in which both feet skate."""
    if len(ankles) < 2:
        return float("nan")

    def horizontal_speed(x):
        return np.linalg.norm(np.diff(x[..., [0, 2]], axis=0), axis=-1) * fps  # (T-1, 2)

    skate = (
        (horizontal_speed(ankles) > speed)
        & (horizontal_speed(toes) > speed)
        & (ankles[1:, :, 1] < ankle_height)
        & (toes[1:, :, 1] < toe_height)
    )
    return float(skate.all(axis=1).mean())


def foot_sliding_mm(pred_points: np.ndarray, gt_points: np.ndarray, threshold: float = 0.01) -> float:
    """WHAM's / GVHMR's foot sliding. (T, P, 3) foot points (their four: heel and toe of each foot): contact where
    the ground-truth point moved less than ``threshold`` m since the previous frame; the mean 3D displacement of
    the predicted point over those point-frames, mm (NaN without contact)."""
    if len(gt_points) < 2:
        return float("nan")
    contact = np.linalg.norm(np.diff(gt_points, axis=0), axis=-1) < threshold
    disp = np.linalg.norm(np.diff(pred_points, axis=0), axis=-1)
    return float(disp[contact].mean() * 1000) if contact.any() else float("nan")


def toe_penetration_mm(toes: np.ndarray) -> float:
    """002's Dist (RoHM's): (T, F, 3) toe joints (world, ground y = 0) -> mean of max(0, -y) over every frame and
    toe, mm."""
    return float(np.maximum(0.0, -toes[..., 1]).mean() * 1000)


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
    """(T, 3) root paths -> WHAM's RTE: mean error after a rigid alignment (no scale) of the whole path, in % of
    the ground-truth path length (NaN when the ground truth does not move)."""
    s, r, t = umeyama(pred_root, gt_root, with_scale=False)
    err = np.linalg.norm(_apply(s, r, t, pred_root) - gt_root, axis=-1).mean()
    length = np.linalg.norm(np.diff(gt_root, axis=0), axis=-1).sum()
    return float(100 * err / length) if length > 0 else float("nan")


def ate_m(pred_positions: np.ndarray, gt_positions: np.ndarray, with_scale: bool) -> dict[str, float]:
    """(T, 3) camera centres -> {"rmse": ..., "mean": ...} of the position errors (m) after Umeyama alignment,
    with or without scale (evo's ``rmse`` and ``mean`` of APE on translations)."""
    s, r, t = umeyama(pred_positions, gt_positions, with_scale)
    err = np.linalg.norm(_apply(s, r, t, pred_positions) - gt_positions, axis=-1)
    return {"rmse": float(np.sqrt((err**2).mean())), "mean": float(err.mean())}


def camera_centres(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(T, 3, 3) world-to-camera rotations, (T, 3) translations -> (T, 3) camera centres ``-R^T t``."""
    return np.einsum("tji,tj->ti", rotation, -translation)


def rpe(
    pred_rotation: np.ndarray,
    pred_translation: np.ndarray,
    gt_rotation: np.ndarray,
    gt_translation: np.ndarray,
    with_scale: bool,
    delta: int = 1,
) -> dict[str, float]:
    """evo's relative pose error (module docstring) of world-to-camera poses (T, 3, 3) and (T, 3): {"trans_m",
    "rot_deg"}, RMSE over the frame pairs ``delta`` apart."""
    from scipy.spatial.transform import Rotation

    pc, gc = camera_centres(pred_rotation, pred_translation), camera_centres(gt_rotation, gt_translation)
    s, r, _ = umeyama(pc, gc, with_scale)
    p_rot = np.einsum("ij,tkj->tik", r, pred_rotation)  # camera-to-world rotations in the gt's frame: r R^T
    g_rot = np.transpose(gt_rotation, (0, 2, 1))
    pc = s * pc @ r.T
    n = len(pc) - delta
    if n <= 0:
        return {"trans_m": float("nan"), "rot_deg": float("nan")}
    # relative motions: rotation A_i^T A_i+d, translation A_i^T (c_i+d - c_i)
    p_rel_r = np.einsum("tji,tjk->tik", p_rot[:-delta], p_rot[delta:])
    g_rel_r = np.einsum("tji,tjk->tik", g_rot[:-delta], g_rot[delta:])
    p_rel_t = np.einsum("tji,tj->ti", p_rot[:-delta], pc[delta:] - pc[:-delta])
    g_rel_t = np.einsum("tji,tj->ti", g_rot[:-delta], gc[delta:] - gc[:-delta])
    err_t = np.einsum("tji,tj->ti", g_rel_r, p_rel_t - g_rel_t)  # the translation of (G^-1 P)
    err_r = Rotation.from_matrix(np.einsum("tji,tjk->tik", g_rel_r, p_rel_r)).magnitude()
    return {
        "trans_m": float(np.sqrt((np.linalg.norm(err_t, axis=1) ** 2).mean())),
        "rot_deg": float(np.degrees(np.sqrt((err_r**2).mean()))),
    }
