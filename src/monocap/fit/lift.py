"""Limb lifting for the initialization: each limb's pose from its 2D keypoints and its bone lengths.

Why: fitted from a standing or squatting rest posture, a limb descends into whichever depth the 2D pulls it
through first, and stays there: started from the true shoulder, elbow, hip and knee rotations the same
energy and schedule end at under half the error (seed-0 static suite, noisy 2D: PA-MPJPE 24.6 against
54.0 mm). Lifting starts each limb in a depth that fits its 2D.

How: a bone of known length L hanging from a keypoint P (camera frame) ends on the camera ray r through its
child's 2D keypoint where |lambda r - P| = L: two points, nearer and farther than P (the depth ambiguity of
one view), one where the ray grazes the sphere, none where the bone looks longer than it is (then the
sphere's point nearest the ray). Each bone takes the near, the far, or the sphere's point between them (the
least change of depth, a little off the ray), so a limb of two bones (shoulder -> elbow -> wrist,
hip -> knee -> ankle) has nine candidates. Each is turned into joint rotations in closed form
(``solve_limb``: the upper joint swings the upper bone onto its target and turns the rest pose's bending
plane onto the two targets' plane with the least twist, the middle joint then bends) and scored, per
frame, as the fit scores a pose: pose prior, joint limits and the reprojection of the two keypoints
(``choose_candidates``). In the temporal mode the chosen bone directions are then smoothed over time (a
Gaussian of ``SMOOTH_FRAMES``) before they are solved again, so that the start is as smooth as the motion.
Two passes over the four limbs let each limb be scored with the others already lifted.
"""

from typing import TYPE_CHECKING

import numpy as np

from monocap.fit.limbs import BENDS, LIMB_JOINTS, Hinge, hinges, limb_index, rest_hinge
from monocap.fit.limbs import unit as _unit
from monocap.geometry import min_rotation_matrix

if TYPE_CHECKING:
    from monocap.body.base import BodyModel
    from monocap.priors.gmm import GMMPrior


def rays(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(..., 2) pixels -> (..., 3) unit camera rays (OpenCV camera)."""
    x = (uv - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
    d = np.concatenate([x, np.ones_like(x[..., :1])], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def sphere_on_ray(parent: np.ndarray, ray: np.ndarray, length: np.ndarray) -> np.ndarray:
    """parent (..., 3), unit ray (..., 3) from the camera centre, length (...) -> (..., 3, 3): the points at
    ``length`` from ``parent`` on the ray, nearer then farther, and the sphere's point between them (the bone
    at the depth of least change, off the ray unless the two meet); where the ray misses that sphere, all
    three are the sphere's point nearest the ray (the bone pointing as far towards the ray as it can)."""
    b = (ray * parent).sum(-1)
    disc = b**2 - (parent**2).sum(-1) + length**2
    root = np.sqrt(np.maximum(disc, 0.0))
    lam = np.stack([b - root, b + root, b], axis=-1)  # (..., 3)
    points = lam[..., None] * ray[..., None, :]
    off = points - parent[..., None, :]
    off[..., 2, :] = np.where(  # a bone along the ray has no point between: the near one stands for it
        np.linalg.norm(off[..., 2, :], axis=-1, keepdims=True) < 1e-9 * np.maximum(length[..., None], 1e-9),
        off[..., 0, :],
        off[..., 2, :],
    )
    norm = np.maximum(np.linalg.norm(off, axis=-1, keepdims=True), 1e-12)
    return parent[..., None, :] + length[..., None, None] * off / norm


#: Candidates per bone (``sphere_on_ray``): near, far, between.
PER_BONE = 3


def limb_candidates(root: np.ndarray, uv: np.ndarray, K: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """root (T, 3) the limb's root keypoint (camera frame); uv (T, 2, 2) its middle and end keypoints in
    pixels; lengths (2,) its two bones -> (T, 9, 2, 3) the middle and end keypoints of its candidates, each
    bone near, far or between (``sphere_on_ray``), the middle's choice slowest."""
    r = rays(uv, K)  # (T, 2, 3)
    t, n = len(root), PER_BONE
    middle = sphere_on_ray(root, r[:, 0], np.full(t, lengths[0]))  # (T, 3, 3)
    end = sphere_on_ray(middle, np.repeat(r[:, None, 1], n, axis=1), np.full((t, n), lengths[1]))  # (T, 3, 3, 3)
    return np.stack([middle[:, :, None].repeat(n, axis=2), end], axis=3).reshape(t, n * n, 2, 3)


def _frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3) directions a, b -> (..., 3, 3) the orthonormal frame whose columns are a, b made orthogonal to
    a, and their cross product."""
    a = _unit(a)
    b = _unit(b - (a * b).sum(-1, keepdims=True) * a)
    return np.stack([a, b, np.cross(a, b)], axis=-1)


def align_two(a1: np.ndarray, a2: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """The rotation (..., 3, 3) taking direction a1 exactly to b1, and a2 as near b2 as that allows (TRIAD)."""
    return _frame(b1, b2) @ np.swapaxes(_frame(a1, a2), -1, -2)


def global_rotations(pose: np.ndarray, parents: tuple[int, ...]) -> np.ndarray:
    """(T, J, 3) pose (rotation vectors, ``pose[:, 0]`` global) -> (T, J, 3, 3) each joint's accumulated
    rotation ``G_j = G_parent(j) R_j`` (parents listed before children)."""
    from scipy.spatial.transform import Rotation

    local = Rotation.from_rotvec(pose.reshape(-1, 3)).as_matrix().reshape(*pose.shape, 3)
    out = np.empty_like(local)
    for j, p in enumerate(parents):
        out[:, j] = local[:, j] if p < 0 else out[:, p] @ local[:, j]
    return out


def solve_limb(
    parent: np.ndarray, upper0: np.ndarray, lower0: np.ndarray, hinge0: np.ndarray, upper: np.ndarray, lower: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Two-bone inverse kinematics. parent (..., 3, 3) the parent joint's accumulated rotation; upper0, lower0
    (3,) the bones' rest directions and hinge0 (3,) the middle joint's bending axis at rest (canonical
    frame); upper, lower (..., 3) the bones' target directions (camera frame). Returns the local rotations
    (..., 3, 3) of the upper and the middle joint: the upper joint turns the upper bone onto its target and
    the rest hinge onto the normal of the two targets' plane, on the side where the smallest swing of the
    upper bone leaves it (so a limb bent against its rest bend comes out hyperextended, which the joint
    limits weigh, rather than twisted half a turn), the middle joint then turns the lower bone onto its
    target. A nearly straight limb keeps the twist of the smallest swing."""
    pt = np.swapaxes(parent, -1, -2)
    u = _unit(np.einsum("...ij,...j->...i", pt, upper))
    f = _unit(np.einsum("...ij,...j->...i", pt, lower))
    swing = min_rotation_matrix(np.broadcast_to(upper0, u.shape), u)
    hinge_swung = np.einsum("...ij,j->...i", swing, hinge0)
    bent = np.cross(u, f)
    # the plane's normal on the side of the swung hinge: the least twist. A limb bent against its rest bend
    # comes out hyperextended (which the joint limits then weigh), not twisted half a turn.
    bent = bent * np.where((bent * hinge_swung).sum(-1, keepdims=True) < 0, -1.0, 1.0)
    straightness = np.linalg.norm(bent, axis=-1, keepdims=True)  # sin of the bend
    hinge = _unit(bent + 0.15 * _unit(hinge_swung) * np.maximum(0.0, 1 - straightness / 0.3))
    r_upper = align_two(np.broadcast_to(upper0, u.shape), np.broadcast_to(hinge0, u.shape), u, hinge)
    f_local = np.einsum("...ji,...j->...i", r_upper, f)
    r_lower = min_rotation_matrix(np.broadcast_to(lower0, f.shape), f_local)
    return r_upper, r_lower


def lift_limbs(
    keypoints: np.ndarray,
    K: np.ndarray,
    model: "BodyModel",
    prior: "GMMPrior",
    orient: np.ndarray,
    transl: np.ndarray,
    body: np.ndarray,
    shape: np.ndarray | None = None,
    temporal: bool = False,
    min_conf: float = 0.2,
    cue: np.ndarray | None = None,
    cue_weight: float = 0.0,
    cue_sigma: float = 0.3,
) -> np.ndarray:
    """Lift the limbs of (T, 23, 3) keypoints (pixels + confidence) seen by K onto a pose (orient (T, 3),
    transl (T, 3), body (T, J - 1, 3); shape (S,), neutral if None) whose limb roots (shoulders, hips) stay
    where it puts them. Each limb whose middle and end keypoints are detected (confidence over ``min_conf``)
    takes its best candidate (module docstring); the others keep their pose. ``cue``: (T, 23, 3) the
    detector's 3D keypoints (``monocap.types.Detections.keypoints3d``; NaN where none), whose bones' depth
    shares also score the candidates, ``cue_weight`` x ``_cue_cost`` (robust scale ``cue_sigma``). Returns the
    new body pose (T, J - 1, 3)."""
    import torch
    from scipy.ndimage import gaussian_filter1d
    from scipy.spatial.transform import Rotation

    t = len(keypoints)
    names, parents = model.joint_names, model.joint_parents
    shp = model.neutral_shape(1) if shape is None else torch.as_tensor(shape[None], dtype=model.dtype)
    with torch.no_grad():
        pose = torch.as_tensor(np.concatenate([orient[:, None], body], axis=1), dtype=model.dtype)
        kp = model(pose, shp.expand(t, -1), torch.as_tensor(transl, dtype=model.dtype)).keypoints
        rest = model(model.zero_pose(1), shp).keypoints[0]
    kp, rest = kp.double().numpy(), rest.double().numpy()
    g = global_rotations(np.concatenate([orient[:, None], body], axis=1), parents)  # limbs move no limb root
    out = body.copy()
    frames = np.arange(t)
    limits = hinges(model)

    def rotvecs(m):
        return Rotation.from_matrix(m.reshape(-1, 3, 3)).as_rotvec().reshape(*m.shape[:-2], 3)

    for (a, b, c), (upper_name, lower_name) in list(zip(limb_index(), LIMB_JOINTS, strict=True)) * 2:
        ju, jl = names.index(upper_name), names.index(lower_name)
        seen = (keypoints[:, [b, c], 2] > min_conf).all(axis=1)
        if not seen.any():
            continue
        upper0, lower0 = rest[b] - rest[a], rest[c] - rest[b]
        hinge0 = rest_hinge(upper0, lower0, BENDS[upper_name.split("_")[1]])
        lengths = np.array([np.linalg.norm(upper0), np.linalg.norm(lower0)])
        cand = limb_candidates(kp[:, a], keypoints[:, [b, c], :2], K, lengths)  # (T, H, 2, 3)
        cand[~seen] = kp[~seen][:, None, [b, c]]  # undetected: the limb as it is
        upper = cand[:, :, 0] - kp[:, None, a]
        lower = cand[:, :, 1] - cand[:, :, 0]
        r_up, r_lo = solve_limb(g[:, None, parents[ju]], upper0, lower0, hinge0, upper, lower)  # (T, H, 3, 3)
        trial = np.repeat(out[:, None], cand.shape[1], axis=1)  # (T, H, J - 1, 3)
        trial[:, :, ju - 1], trial[:, :, jl - 1] = rotvecs(r_up), rotvecs(r_lo)
        miss = _reprojection(cand, keypoints[:, None, [b, c]], K)  # (T, H)
        extra = None
        if cue is not None and cue_weight > 0:
            extra = cue_weight * _cue_cost(upper, lower, cue[:, [a, b, c]], keypoints[:, [a, b, c], 2], cue_sigma)
        pick = choose_candidates(trial, miss, prior, names, limits, extra)
        if temporal and seen.sum() > 2:
            up = gaussian_filter1d(_unit(upper[frames, pick]), SMOOTH_FRAMES, axis=0)
            lo = gaussian_filter1d(_unit(lower[frames, pick]), SMOOTH_FRAMES, axis=0)
            r_up, r_lo = solve_limb(g[:, parents[ju]], upper0, lower0, hinge0, _unit(up), _unit(lo))
            out[seen, ju - 1], out[seen, jl - 1] = rotvecs(r_up[seen]), rotvecs(r_lo[seen])
        else:
            out[seen] = trial[seen, pick[seen]]
    return out


#: Weights of a candidate's cost, per frame: the pose prior as in the fit's first stage (``FitConfig``),
#: the joint limits as in the fit, and the reprojection lighter than in the fit, so that the candidate
#: between near and far (off the ray) wins where near and far are close (chosen on the seed-1 suite).
PRIOR_WEIGHT = 40.0
LIMIT_WEIGHT = 300.0
REPROJECTION_WEIGHT = 5.0
#: Temporal mode: the Gaussian (standard deviation, frames) that smooths the chosen bone directions.
SMOOTH_FRAMES = 4.0


def _reprojection(points: np.ndarray, observed: np.ndarray, K: np.ndarray, sigma: float = 100.0) -> np.ndarray:
    """(T, H, P, 3) camera-frame points and (T, 1, P, 3) pixels + confidence -> (T, H) the fit's robust
    reprojection (``monocap.fit.energy.reprojection``), summed over the points."""
    import torch

    from monocap.fit.energy import reprojection

    flat = torch.as_tensor(points.reshape(-1, points.shape[-2], 3))
    obs = torch.as_tensor(np.ascontiguousarray(np.broadcast_to(observed, points.shape[:-1] + (3,))).reshape(flat.shape))
    return reprojection(flat, obs, torch.as_tensor(K, dtype=flat.dtype), sigma).numpy().reshape(points.shape[:2])


def _cue_cost(
    upper: np.ndarray, lower: np.ndarray, cue: np.ndarray, conf: np.ndarray, sigma: float = 0.3
) -> np.ndarray:
    """upper, lower (T, H, 3) the candidates' bones; cue (T, 3, 3) the detector's root, middle and end 3D
    keypoints (NaN where none); conf (T, 3) their 2D confidences -> (T, H) each candidate's
    ``monocap.fit.energy.bone_depth`` over its two bones."""
    import torch

    from monocap.fit.energy import bone_depth, depth_cue_weights

    t, h = upper.shape[:2]
    points = np.stack([np.zeros_like(upper), upper, upper + lower], axis=2).reshape(t * h, 3, 3)
    bones = torch.tensor([[0, 1], [1, 2]])
    cue_t = torch.as_tensor(np.repeat(cue, h, axis=0))
    weights = depth_cue_weights(torch.as_tensor(np.repeat(conf, h, axis=0), dtype=cue_t.dtype), cue_t, bones)
    return bone_depth(torch.as_tensor(points), cue_t, bones, weights, sigma).numpy().reshape(t, h)


def choose_candidates(
    trial: np.ndarray,
    miss: np.ndarray,
    prior: "GMMPrior",
    names: tuple[str, ...],
    limits: tuple[Hinge, ...],
    extra: np.ndarray | None = None,
) -> np.ndarray:
    """trial (T, H, J - 1, 3) the body poses of a limb's H candidates, miss (T, H) their reprojection ->
    (T,) the candidate of least PRIOR_WEIGHT x pose prior + LIMIT_WEIGHT x joint limits (of the body model's
    ``limits``, ``monocap.fit.limbs.hinges``) + REPROJECTION_WEIGHT x reprojection (+ ``extra`` (T, H))."""
    import torch

    from monocap.fit.energy import joint_limits

    t, h = trial.shape[:2]
    x = torch.as_tensor(trial.reshape(t * h, -1))
    with torch.no_grad():
        full = torch.cat([torch.zeros(t * h, 1, 3, dtype=x.dtype), x.reshape(t * h, -1, 3)], dim=1)
        cost = PRIOR_WEIGHT * prior.energy(x) + LIMIT_WEIGHT * joint_limits(full, names, limits)
    cost = cost.numpy().reshape(t, h) + REPROJECTION_WEIGHT * miss
    return (cost if extra is None else cost + extra).argmin(axis=1)
