"""Scoring a :class:`~monocap.types.Motion` against a synthetic sequence's ground truth (``gt.npz``).

Joints are matched by name (the prediction's ``joint_names`` against the ground truth's: the ``coco23``
keypoints under COCO's names and the fitting joints as ``NAME_joint``). Camera-frame metrics use
``joints_cam`` (root: ``pelvis_joint``, else the hips' midpoint); world metrics use ``joints_world`` after
the prediction's world frame is aligned to the ground truth's (W/WA-MPJPE align per chunk; RTE aligns the
whole root path); foot metrics use the ankles, toes and heels in the prediction's own world frame
(ground y = 0).
"""

from pathlib import Path

import numpy as np

from monocap.errors import FormatError
from monocap.evaluate.metrics3d import joint_metrics
from monocap.evaluate.world import foot_skating_ratio, ground_penetration_mm, jitter_10ms3, rte_percent, w_mpjpe
from monocap.types import Motion

FEET = ("left_ankle", "right_ankle", "left_big_toe", "right_big_toe", "left_heel", "right_heel")


def evaluate_motion(motion: Motion, gt_path: Path) -> dict[str, float]:
    """Metrics of ``motion`` against ``gt_path`` (a sequence folder or its ``gt.npz``)."""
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
    return out


def _add_hip_root(pred, ref, names):
    li, ri = names.index("left_hip"), names.index("right_hip")
    return (
        np.concatenate([pred, (pred[:, [li]] + pred[:, [ri]]) / 2], axis=1),
        np.concatenate([ref, (ref[:, [li]] + ref[:, [ri]]) / 2], axis=1),
    )
