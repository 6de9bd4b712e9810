"""Scoring a :class:`~monocap.types.Motion` against a synthetic sequence's ground truth (``gt.npz``).

Joints are matched by name (the prediction's ``joint_names`` against the ground truth's: the ``coco23``
keypoints under COCO's names and the fitting joints as ``NAME_joint``). The joint metrics score the fitting
skeleton's joints (SMPL's first 22, as the peers score SMPL's joints), the root being the hips' midpoint:
camera-frame metrics use ``joints_cam``; world metrics use ``joints_world`` after the prediction's world frame
is aligned to the ground truth's (W/WA-MPJPE align per chunk; RTE aligns the whole root path rigidly). Foot
metrics use the prediction's own world frame (ground y = 0): skating ratio and toe penetration (002) the ankle
and toe (``foot``) joints, foot sliding (WHAM / GVHMR) the heel and big-toe keypoints, with the ground truth's
contacts.

With ``vertices_cam`` (``--save-vertices``) the prediction's mesh is also rendered as a silhouette with its
own intrinsics (``K``, else the ground truth's) and compared with the visible person mask, the pixels hidden
by the scene excluded (002's IoU and out-of-mask rate); and, given the body model the ground truth was made
with, PVE (root-aligned at the hips' midpoint) and PA-PVE (per-frame similarity Procrustes) are computed
against its vertices.
"""

from pathlib import Path

import numpy as np

from monocap.errors import FormatError
from monocap.evaluate.image import mask_iou, out_of_mask_rate
from monocap.evaluate.metrics3d import hip_midpoint, joint_metrics, procrustes_align, vertex_error
from monocap.evaluate.world import (
    accel_ms2,
    foot_sliding_mm,
    jitter_10ms3,
    rte_percent,
    skating_ratio,
    toe_penetration_mm,
    w_mpjpe,
)
from monocap.types import Motion

#: WHAM's / GVHMR's four foot points (heel and toe of each foot), as keypoints.
FOOT_POINTS = ("left_heel", "left_big_toe", "right_heel", "right_big_toe")
#: 002's (RoHM's) ankle and toe joints, left then right.
ANKLES = ("left_ankle_joint", "right_ankle_joint")
TOES = ("left_foot_joint", "right_foot_joint")
HIPS = ("left_hip_joint", "right_hip_joint")


def evaluate_motion(motion: Motion, gt_path: Path, body=None) -> dict[str, float]:
    """Metrics of ``motion`` against ``gt_path`` (a sequence folder or its ``gt.npz``). ``body``: the
    ground truth's body model (a :class:`~monocap.body.base.BodyModel`), needed only for PVE."""
    gt_file = gt_path / "gt.npz" if gt_path.is_dir() else gt_path
    if not gt_file.is_file():
        raise FormatError(f"{gt_file}: no ground truth (gt.npz) here")
    gt = np.load(gt_file)
    gt_names = [str(n) for n in gt["joint_names"]]
    if motion.num_frames != len(gt["joints_cam"]):
        raise FormatError(f"prediction has {motion.num_frames} frames, ground truth {len(gt['joints_cam'])}")
    joints = [n for n in motion.joint_names if n.endswith("_joint") and n in gt_names]
    if not set(HIPS) <= set(joints) or len(joints) < 4:
        raise FormatError(
            f"prediction and {gt_file} share {len(joints)} fitting joints ({joints}); the metrics need the "
            "fitting skeleton's joints, both hips included"
        )

    def columns(names, which):
        pred = motion.joints_world if which == "world" else motion.joints_cam
        ref = gt["joints_world"] if which == "world" else gt["joints_cam"]
        return pred[:, [motion.joint_names.index(n) for n in names]], ref[:, [gt_names.index(n) for n in names]]

    hips = (joints.index(HIPS[0]), joints.index(HIPS[1]))
    out: dict[str, float] = {"frames": float(motion.num_frames), "joints": float(len(joints))}
    if motion.joints_cam is not None:
        out.update(joint_metrics(*columns(joints, "cam"), hips, motion.fps))
    pw, gw = columns(joints, "world")
    out["w_mpjpe100_mm"] = w_mpjpe(pw, gw)
    out["wa_mpjpe100_mm"] = w_mpjpe(pw, gw, whole_chunk=True)
    out["rte_percent"] = rte_percent(hip_midpoint(pw, hips), hip_midpoint(gw, hips))
    out["jitter_10ms3"] = jitter_10ms3(pw, motion.fps)
    out["jitter_gt_10ms3"] = jitter_10ms3(gw, float(gt["fps"]))
    out["accel_ms2"] = accel_ms2(pw, motion.fps)
    out["accel_gt_ms2"] = accel_ms2(gw, float(gt["fps"]))
    common = set(motion.joint_names) & set(gt_names)
    if set(ANKLES + TOES) <= common:
        ankles, toes = columns(ANKLES, "world")[0], columns(TOES, "world")[0]
        out["skating_ratio"] = skating_ratio(ankles, toes, motion.fps)
        gt_ankles, gt_toes = columns(ANKLES, "world")[1], columns(TOES, "world")[1]
        out["skating_ratio_gt"] = skating_ratio(gt_ankles, gt_toes, float(gt["fps"]))  # the rule on the truth
        out["toe_penetration_mm"] = toe_penetration_mm(toes)
    if set(FOOT_POINTS) <= common:
        out["foot_sliding_mm"] = foot_sliding_mm(*columns(FOOT_POINTS, "world"))
    if motion.vertices_cam is not None:
        out.update(silhouette_metrics(motion, gt, gt_file.parent / "masks.npz"))
        if body is not None and motion.joints_cam is not None:
            pred_hips, gt_hips = columns(HIPS, "cam")
            out.update(
                _vertex_metrics(motion, gt, body, hip_midpoint(pred_hips, (0, 1)), hip_midpoint(gt_hips, (0, 1)))
            )
    return out


def silhouette_metrics(motion: Motion, gt, masks_file: Path) -> dict[str, float]:
    """Render ``motion.vertices_cam`` as silhouettes; IoU and out-of-mask rate against ``masks_file``'s
    visible person, its ``occlusion`` pixels (person hidden by the scene) excluded."""
    from monocap.render.raster import silhouette

    if not masks_file.is_file():
        return {}
    masks = np.load(masks_file)
    width, height = (int(v) for v in gt["image_size"])
    K = motion.K if motion.K is not None else gt["K"]
    pred = np.stack([silhouette(v, motion.faces, K, height, width) for v in motion.vertices_cam])
    return {
        "mask_iou": mask_iou(pred, masks["visible"], masks["occlusion"]),
        "out_of_mask_rate": out_of_mask_rate(pred, masks["visible"], masks["occlusion"]),
    }


def _vertex_metrics(motion: Motion, gt, body, pred_root: np.ndarray, gt_root: np.ndarray) -> dict[str, float]:
    """PVE about the hips' midpoints ``pred_root``, ``gt_root`` (T, 3), and PA-PVE."""
    from monocap.body.base import posed_vertices

    if str(gt["body_model"]) != body.name or motion.vertices_cam.shape[1] != int(body.faces.max()) + 1:
        return {}
    world = np.stack(list(posed_vertices(body, gt["pose"], np.atleast_2d(gt["shape"])[0], gt["translation"])))
    w2c = gt["world_to_cam"]
    gt_v = np.einsum("tij,tvj->tvi", w2c[:, :3, :3], world) + w2c[:, None, :3, 3]
    pred_v = motion.vertices_cam.astype(np.float64)
    return {
        "pve_mm": vertex_error(pred_v, gt_v, pred_root, gt_root),
        "pa_pve_mm": float(np.linalg.norm(procrustes_align(pred_v, gt_v) - gt_v, axis=-1).mean() * 1000),
    }
