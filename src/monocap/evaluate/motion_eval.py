"""Scoring a :class:`~monocap.types.Motion` against a synthetic sequence's ground truth (``gt.npz``).

Joints are matched by name (the prediction's ``joint_names`` against the ground truth's: the ``coco23``
keypoints under COCO's names and the fitting joints as ``NAME_joint``). Camera-frame metrics use
``joints_cam`` (root: ``pelvis_joint``, else the hips' midpoint); world metrics use ``joints_world`` after
the prediction's world frame is aligned to the ground truth's (W/WA-MPJPE align per chunk; RTE aligns the
whole root path); foot metrics use the ankles, toes and heels in the prediction's own world frame
(ground y = 0); foot sliding counts the ground truth's contact frames.

With ``vertices_cam`` (``--save-vertices``) the prediction's mesh is also rendered as a silhouette with its
own intrinsics (``K``, else the ground truth's) and compared with the visible person mask, the pixels hidden
by the scene excluded (002's IoU and out-of-mask rate); and, given the body model the ground truth was made
with, PVE (root-aligned) and PA-PVE (per-frame similarity Procrustes) are computed against its vertices.
"""

from pathlib import Path

import numpy as np

from monocap.errors import FormatError
from monocap.evaluate.image import mask_iou, out_of_mask_rate
from monocap.evaluate.metrics3d import joint_metrics, procrustes_align, vertex_error
from monocap.evaluate.world import (
    foot_skating_ratio,
    foot_sliding_mm,
    ground_penetration_mm,
    jitter_10ms3,
    rte_percent,
    w_mpjpe,
)
from monocap.types import Motion

FEET = ("left_ankle", "right_ankle", "left_big_toe", "right_big_toe", "left_heel", "right_heel")


def evaluate_motion(motion: Motion, gt_path: Path, body=None) -> dict[str, float]:
    """Metrics of ``motion`` against ``gt_path`` (a sequence folder or its ``gt.npz``). ``body``: the
    ground truth's body model (a :class:`~monocap.body.base.BodyModel`), needed only for PVE."""
    gt_file = gt_path / "gt.npz" if gt_path.is_dir() else gt_path
    if not gt_file.is_file():
        raise FormatError(f"{gt_file}: no ground truth (gt.npz) here")
    gt = np.load(gt_file)
    gt_names = [str(n) for n in gt["joint_names"]]
    common = [n for n in motion.joint_names if n in gt_names]
    if len(common) < 4:
        raise FormatError(f"prediction and {gt_file} share only {len(common)} joint names: {common}")
    gi = [gt_names.index(n) for n in common]
    pi = [motion.joint_names.index(n) for n in common]
    t = min(motion.num_frames, len(gt["joints_cam"]))
    if motion.num_frames != len(gt["joints_cam"]):
        raise FormatError(f"prediction has {motion.num_frames} frames, ground truth {len(gt['joints_cam'])}")
    root = common.index("pelvis_joint") if "pelvis_joint" in common else None
    out: dict[str, float] = {"frames": float(t), "joints": float(len(common))}
    if motion.joints_cam is not None:
        pred, ref = motion.joints_cam[:, pi], gt["joints_cam"][:, gi]
        if root is None:
            pred, ref = _add_hip_root(pred, ref, common)
            root = len(common)
        out.update(joint_metrics(pred, ref, root=root))
    pw, gw = motion.joints_world[:, pi], gt["joints_world"][:, gi]
    out["w_mpjpe100_mm"] = w_mpjpe(pw, gw)
    out["wa_mpjpe100_mm"] = w_mpjpe(pw, gw, whole_chunk=True)
    r = common.index("pelvis_joint") if "pelvis_joint" in common else 0
    out["rte_percent"] = rte_percent(pw[:, r], gw[:, r])
    out["jitter_10ms3"] = jitter_10ms3(pw, motion.fps)
    out["jitter_gt_10ms3"] = jitter_10ms3(gw, float(gt["fps"]))
    feet = [common.index(n) for n in FEET if n in common]
    if feet:
        out["foot_skating_ratio"] = foot_skating_ratio(pw[:, feet], motion.fps)
        out["ground_penetration_mm"] = ground_penetration_mm(pw[:, feet])
        out["foot_sliding_mm"] = foot_sliding_mm(pw[:, feet], gw[:, feet], motion.fps)
    if motion.vertices_cam is not None:
        out.update(silhouette_metrics(motion, gt, gt_file.parent / "masks.npz"))
        if body is not None:
            out.update(_vertex_metrics(motion, gt, body, common))
    return out


def silhouette_metrics(motion: Motion, gt, masks_file: Path) -> dict[str, float]:
    """Render ``motion.vertices_cam`` as silhouettes; IoU and out-of-mask rate against ``masks_file``'s
    visible person, its ``occlusion`` pixels (person hidden by the scene) excluded."""
    from monocap.synth.raster import rasterize

    if not masks_file.is_file():
        return {}
    masks = np.load(masks_file)
    width, height = (int(v) for v in gt["image_size"])
    K = motion.K if motion.K is not None else gt["K"]
    pred = np.stack([np.isfinite(rasterize(v, motion.faces, K, height, width)[0]) for v in motion.vertices_cam])
    return {
        "mask_iou": mask_iou(pred, masks["visible"], masks["occlusion"]),
        "out_of_mask_rate": out_of_mask_rate(pred, masks["visible"], masks["occlusion"]),
    }


def _vertex_metrics(motion: Motion, gt, body, common: list[str]) -> dict[str, float]:
    from monocap.body.base import posed_vertices

    if str(gt["body_model"]) != body.name or motion.vertices_cam.shape[1] != int(body.faces.max()) + 1:
        return {}
    world = np.stack(list(posed_vertices(body, gt["pose"], np.atleast_2d(gt["shape"])[0], gt["translation"])))
    w2c = gt["world_to_cam"]
    gt_v = np.einsum("tij,tvj->tvi", w2c[:, :3, :3], world) + w2c[:, None, :3, 3]
    pred_v = motion.vertices_cam.astype(np.float64)
    if "pelvis_joint" in common:
        pred_root = motion.joints_cam[:, motion.joint_names.index("pelvis_joint")]
        gt_root = gt["joints_cam"][:, [str(n) for n in gt["joint_names"]].index("pelvis_joint")]
    else:
        pred_root, gt_root = pred_v.mean(axis=1), gt_v.mean(axis=1)
    return {
        "pve_mm": vertex_error(pred_v, gt_v, pred_root, gt_root),
        "pa_pve_mm": float(np.linalg.norm(procrustes_align(pred_v, gt_v) - gt_v, axis=-1).mean() * 1000),
    }


def _add_hip_root(pred, ref, names):
    li, ri = names.index("left_hip"), names.index("right_hip")
    return (
        np.concatenate([pred, (pred[:, [li]] + pred[:, [ri]]) / 2], axis=1),
        np.concatenate([ref, (ref[:, [li]] + ref[:, [ri]]) / 2], axis=1),
    )
