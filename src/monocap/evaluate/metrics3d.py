"""3D joint metrics (metres in, millimetres out unless the name says otherwise), as WHAM, GVHMR and TRAM compute
them on 3DPW / EMDB (the README's metric table names each peer's function).

The root is the hips' midpoint (the peers' "pelvis" of the 14 H36M joints), given as the two hip joints'
indices; the joint set is the caller's (monocap scores the fitting skeleton's joints, SMPL's first 22).

- MPJPE: mean Euclidean joint error after subtracting each skeleton's root;
- PA-MPJPE: after a per-frame similarity Procrustes alignment (rotation, translation, scale);
- PCK@150 mm and AUC over thresholds 0-150 mm (MPI-INF-3DHP's protocol: root-aligned, 31 thresholds);
- acceleration error: mean norm of the difference of the root-aligned joints' second differences x fps^2,
  m/s^2 (WHAM's ``compute_error_accel`` x 30^2);
- PVE (MVE): mean vertex error after subtracting each mesh's root (``vertex_error``), mm.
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


def hip_indices(names) -> tuple[int, int]:
    """The indices of the left and right hip joints in ``names`` (``left_hip`` or ``left_hip_joint``)."""
    for left, right in (("left_hip", "right_hip"), ("left_hip_joint", "right_hip_joint")):
        if left in names and right in names:
            return list(names).index(left), list(names).index(right)
    raise ValueError(f"no left and right hip joints among {list(names)}")


def hip_midpoint(x: np.ndarray, hips: tuple[int, int]) -> np.ndarray:
    """(T, J, 3) -> (T, 3) the midpoint of joints ``hips`` = (left, right)."""
    return (x[:, hips[0]] + x[:, hips[1]]) / 2


def joint_metrics(pred: np.ndarray, gt: np.ndarray, hips: tuple[int, int], fps: float) -> dict[str, float]:
    """pred, gt: (T, J, 3) metres; ``hips``: the indices of the left and right hip joints (the root is their
    midpoint). Returns mpjpe_mm, pa_mpjpe_mm, pck150, auc, accel_error_ms2."""
    pr = pred - hip_midpoint(pred, hips)[:, None]
    gr = gt - hip_midpoint(gt, hips)[:, None]
    err = np.linalg.norm(pr - gr, axis=-1) * 1000
    pa = np.linalg.norm(procrustes_align(pred, gt) - gt, axis=-1) * 1000
    thresholds = np.linspace(0, 150, 31)
    pck_curve = [(err <= th).mean() for th in thresholds]
    accel = np.linalg.norm((pr[2:] - 2 * pr[1:-1] + pr[:-2]) - (gr[2:] - 2 * gr[1:-1] + gr[:-2]), axis=-1)
    return {
        "mpjpe_mm": float(err.mean()),
        "pa_mpjpe_mm": float(pa.mean()),
        "pck150": float((err <= 150).mean()),
        "auc": float(np.mean(pck_curve)),
        "accel_error_ms2": float(accel.mean() * fps**2) if accel.size else float("nan"),
    }


def vertex_error(
    pred_vertices: np.ndarray, gt_vertices: np.ndarray, pred_root: np.ndarray, gt_root: np.ndarray
) -> float:
    """PVE in mm: (T, V, 3) vertices, each set shifted by its (T, 3) root, mean Euclidean distance."""
    p = pred_vertices - pred_root[:, None]
    g = gt_vertices - gt_root[:, None]
    return float(np.linalg.norm(p - g, axis=-1).mean() * 1000)
