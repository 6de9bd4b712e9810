"""The terms of the fitting energy, each a plain function of tensors (shapes in the docstrings).

Units: pixels for reprojection, radians for rotations, metres for joints. Frames are the batch dimension T.
"""

import numpy as np
import torch

from monocap.fit.contacts import true_runs
from monocap.fit.limbs import Hinge


def geman_mcclure(residual_sq: torch.Tensor, sigma: float) -> torch.Tensor:
    """SMPLify's robust penalty of a squared residual r^2: sigma^2 r^2 / (sigma^2 + r^2)."""
    s2 = sigma * sigma
    return s2 * residual_sq / (s2 + residual_sq)


def project(points_cam: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """(..., 3) camera-frame points -> (..., 2) pixels with intrinsics K (3, 3); z is clamped at 1 cm."""
    z = points_cam[..., 2:3].clamp(min=0.01)
    return points_cam[..., :2] / z * torch.stack([K[0, 0], K[1, 1]]) + torch.stack([K[0, 2], K[1, 2]])


def reprojection(keypoints_cam: torch.Tensor, observed: torch.Tensor, K: torch.Tensor, sigma: float = 100.0):
    """Confidence-weighted robust reprojection error, summed per frame.

    keypoints_cam: (T, N, 3) model keypoints in the camera frame; observed: (T, N, 3) pixels + confidence.
    Returns (T,)."""
    r2 = (project(keypoints_cam, K) - observed[..., :2]).square().sum(-1)
    return (observed[..., 2] * geman_mcclure(r2, sigma)).sum(-1)


def joint_limits(
    pose: torch.Tensor, joint_names: tuple[str, ...], hinges: tuple[Hinge, ...], margin: float = 0.2
) -> torch.Tensor:
    """Anatomical limits, (T, J, 3) pose -> (T,): the squared hyper-extension of each hinge
    (``monocap.fit.limbs.hinges``: knees and elbows), and the squared rotation of locked hinges (knees) about
    their other two axes beyond ``margin`` radians."""
    index = {n: i for i, n in enumerate(joint_names)}
    total = pose.new_zeros(pose.shape[0])
    for h in hinges:
        if h.joint not in index:
            continue
        rot = pose[:, index[h.joint]]
        total = total + torch.relu(-h.sign * rot[:, h.axis]).square()
        if h.locked:
            for a in range(3):
                if a != h.axis:
                    total = total + torch.relu(rot[:, a].abs() - margin).square()
    return total


def acceleration(x: torch.Tensor) -> torch.Tensor:
    """(T, ...) positions -> (T - 2,) summed squared second differences x_t - 2 x_{t-1} + x_{t-2}."""
    if x.shape[0] < 3:
        return x.new_zeros(0)
    a = x[2:] - 2 * x[1:-1] + x[:-2]
    return a.square().reshape(a.shape[0], -1).sum(-1)


def body_size(joints: torch.Tensor, parents: tuple[int, ...]) -> torch.Tensor:
    """(T, J, 3) joints of one body (``parents[0]`` the root's, -1) -> () its mean bone length in metres, from
    the first frame (bone lengths do not change with the pose). The temporal fit measures its metric terms in
    units of it, so that they do not favour a small body near the camera."""
    child = torch.arange(1, joints.shape[1])
    return (joints[0, child] - joints[0, list(parents[1:])]).norm(dim=-1).mean()


def velocity_friction(x: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """(T, J, 3) positions and (T, J) per-joint weights -> (T - 1,) weighted squared first differences."""
    if x.shape[0] < 2:
        return x.new_zeros(0)
    v = (x[1:] - x[:-1]).square().sum(-1)
    return (weights[1:] * v).sum(-1)


def contact_sliding(x: torch.Tensor, contact: torch.Tensor) -> torch.Tensor:
    """(T, P, 3) foot points (static camera or world frame) and (T, P) contact weights -> (T - 1,) squared
    displacement of the points planted in both frames: sum_p c_t c_(t-1) |x_t - x_(t-1)|^2."""
    if x.shape[0] < 2:
        return x.new_zeros(0)
    v = (x[1:] - x[:-1]).square().sum(-1)
    return (contact[1:] * contact[:-1] * v).sum(-1)


def stance_ids(planted: np.ndarray, least: int = 2) -> np.ndarray:
    """(T, P) bool planted flags -> (T, P) int64: each point's stances (runs of consecutive planted frames, at
    least ``least`` long) numbered 0, 1, ... over all points, -1 elsewhere."""
    out = np.full(planted.shape, -1, dtype=np.int64)
    count = 0
    for q in range(planted.shape[1]):
        for i, j in true_runs(planted[:, q]):
            if j - i >= least:
                out[i:j, q] = count
                count += 1
    return out


def stance_spread(x: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
    """(T, P, 3) foot points (static camera or world frame) and (T, P) stance ids (:func:`stance_ids`, -1 where
    not planted) -> () the summed squared distance of every planted point from its stance's mean position: a
    planted foot stays at one point for the whole stance. Unlike :func:`contact_sliding` (frame to frame), a slow
    drift over many frames costs as much as a jump (a foot drifting steadily by D over a stance of L frames costs
    about L D^2 / 12 here, D^2 / L there)."""
    flat = ids.reshape(-1)
    use = flat >= 0
    if not bool(use.any()):
        return x.new_zeros(())
    pts = x.reshape(-1, 3)[use]
    idx = flat[use]
    n = int(idx.max()) + 1
    sums = x.new_zeros(n, 3).index_add(0, idx, pts)
    counts = x.new_zeros(n).index_add(0, idx, torch.ones_like(pts[:, 0]))
    return (pts - (sums / counts[:, None])[idx]).square().sum()


def ground_distance(
    x: torch.Tensor, contact: torch.Tensor, normal: torch.Tensor, offset: torch.Tensor, sigma: float | None = None
):
    """(T, P, 3) points, (T, P) contact weights and the plane n . x + d = 0 (``normal`` (3,), normalized
    here; ``offset`` scalar) -> (T,) contact-weighted squared distances of the points to the plane; with
    ``sigma`` (metres) their Geman-McClure penalty instead, so that contacts on another level (a step, a box)
    cost a bounded amount rather than tilting the plane."""
    n = normal / normal.norm()
    d2 = (x @ n + offset).square()
    return (contact * (d2 if sigma is None else geman_mcclure(d2, sigma))).sum(-1)


def balance(
    pelvis: torch.Tensor, feet: torch.Tensor, contact: torch.Tensor, normal: torch.Tensor, margin: float = 0.25
) -> torch.Tensor:
    """Static balance: the pelvis stays over its planted feet. pelvis (T, 3), feet (T, P, 3) points with (T, P)
    contact weights, ``normal`` (3,) the ground's up -> (T,) squared excess over ``margin`` metres of the
    horizontal (along the ground) distance from the pelvis to the planted points' weighted centroid;
    0 in frames with no planted point."""
    n = normal / normal.norm()
    w = contact.sum(-1)
    centre = (contact[..., None] * feet).sum(1) / w.clamp_min(1e-9)[:, None]
    d = pelvis - centre
    horizontal = d - (d @ n)[:, None] * n
    dist = horizontal.square().sum(-1).add(1e-12).sqrt()
    return torch.where(w > 0, torch.relu(dist - margin).square(), torch.zeros_like(dist))


def bone_depth(
    points: torch.Tensor, cue: torch.Tensor, bones: torch.Tensor, weights: torch.Tensor, sigma: float = 0.3
) -> torch.Tensor:
    """A detector's 3D keypoints as a depth cue. points (T, K, 3) the model's keypoints (camera frame); cue
    (T, K, 3) the detector's (any origin and scale, axes of the camera); bones (B, 2) long keypoint index
    pairs (parent, child); weights (T, B) -> (T,) sum over bones of weight x Geman-McClure (scale ``sigma``) of
    the difference between the two bones' depth shares d_z / |d| (d = child - parent): scale-free, so
    neither the cue's size nor its distance matters, only which way, and how steeply, each bone points
    along the camera's axis. NaN cue points are allowed where their bones' weights are 0
    (``depth_cue_weights``)."""
    cue = torch.nan_to_num(cue)
    d = points[:, bones[:, 1]] - points[:, bones[:, 0]]
    c = cue[:, bones[:, 1]] - cue[:, bones[:, 0]]
    share = d[..., 2] / d.norm(dim=-1).clamp_min(1e-9)
    target = c[..., 2] / c.norm(dim=-1).clamp_min(1e-9)
    return (weights * geman_mcclure((share - target).square(), sigma)).sum(-1)


def depth_cue_weights(confidence: torch.Tensor, cue: torch.Tensor, bones: torch.Tensor) -> torch.Tensor:
    """(T, K) 2D confidences, (T, K, 3) cue points (NaN where missing), (B, 2) bones -> (T, B) ``bone_depth``'s
    weights: the lesser confidence of each bone's two keypoints, 0 where either has no cue point."""
    conf = confidence * ~torch.isnan(cue).any(-1)
    return torch.minimum(conf[:, bones[:, 0]], conf[:, bones[:, 1]])
