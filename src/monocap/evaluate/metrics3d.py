"""3D joint metrics (metres in, millimetres out), as the field computes them.

- MPJPE: mean Euclidean joint error after aligning the root (pelvis) joints;
- PA-MPJPE: after a per-frame similarity Procrustes alignment (rotation, translation, scale);
- PCK@150 mm and AUC over thresholds 0-150 mm (MPI-INF-3DHP's protocol: root-aligned, 31 thresholds);
- acceleration error: mean norm of the difference of second differences (root-aligned), mm per frame^2;
- PVE (MVE): mean vertex error after aligning the root joints (``vertex_error``), mm.
"""

import numpy as np


def procrustes_align(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(T, J, 3) -> pred aligned to gt per frame by the best similarity transform (Umeyama)."""
    from monocap.evaluate.world import umeyama

    out = np.empty_like(pred)
    for t in range(len(pred)):
        s, r, tr = umeyama(pred[t], gt[t])
        out[t] = s * pred[t] @ r.T + tr
    return out


def joint_metrics(pred: np.ndarray, gt: np.ndarray, root: int = 0) -> dict[str, float]:
    """pred, gt: (T, J, 3) metres. Returns mpjpe, pa_mpjpe, pck150, auc, accel_error (mm / % / mm)."""
    pr = pred - pred[:, root : root + 1]
    gr = gt - gt[:, root : root + 1]
    err = np.linalg.norm(pr - gr, axis=-1) * 1000
    pa = np.linalg.norm(procrustes_align(pred, gt) - gt, axis=-1) * 1000
    thresholds = np.linspace(0, 150, 31)
    pck_curve = [(err <= th).mean() for th in thresholds]
    accel = np.linalg.norm((pr[2:] - 2 * pr[1:-1] + pr[:-2]) - (gr[2:] - 2 * gr[1:-1] + gr[:-2]), axis=-1) * 1000
    return {
        "mpjpe_mm": float(err.mean()),
        "pa_mpjpe_mm": float(pa.mean()),
        "pck150": float((err <= 150).mean()),
        "auc": float(np.mean(pck_curve)),
        "accel_error_mm": float(accel.mean()) if accel.size else float("nan"),
    }


def vertex_error(
    pred_vertices: np.ndarray, gt_vertices: np.ndarray, pred_root: np.ndarray, gt_root: np.ndarray
) -> float:
    """PVE in mm: (T, V, 3) vertices, each set shifted by its (T, 3) root joint, mean Euclidean distance."""
    p = pred_vertices - pred_root[:, None]
    g = gt_vertices - gt_root[:, None]
    return float(np.linalg.norm(p - g, axis=-1).mean() * 1000)
