"""A gravity-aligned world frame for a static camera, from foot contacts.

The lowest foot keypoint of each frame (ankles, toes, heels, camera frame) is a ground-contact candidate;
a plane is fitted to them robustly (iteratively reweighted least squares with a Cauchy weight, 3 cm scale)
and its normal, oriented against the camera's image-down direction, is "up". When the contacts are nearly
collinear (a person walking along a line), the plane's tilt about that line is not observable: the normal
is then taken from ``up_hint`` (the fitted bodies' mean pelvis-to-neck direction) made perpendicular to the
line, or without a hint from a level camera's assumption (no roll) when the line runs in depth.

The world frame: origin on the plane below the first frame's pelvis, +Y up, +Z the camera's viewing
direction projected on the plane, so that world = camera frame up to a rotation and a shift.

Several people of one still camera share a floor (:func:`fit_shared_ground`, the direction from everyone's
contacts; :func:`depth_scale_on_ground`, how far along the camera's rays a body stands from it).

A planted foot keeps one depth over its stance (:func:`planted_depth_factors`: each frame's body moved along its
pelvis's ray to it).
"""

import numpy as np

from monocap.fit.contacts import true_runs


def fit_ground_plane(
    points: np.ndarray, up_hint: np.ndarray | None = None, iterations: int = 20, scale: float = 0.03
) -> tuple[np.ndarray, float]:
    """(N, 3) points -> unit normal n and offset d of the plane n . x + d = 0 (n has a negative y component:
    it points up in an OpenCV camera frame). ``up_hint``: (3,) rough up direction for degenerate contacts.
    With fewer than 3 points (a clip of one or two frames) the plane is normal to ``up_hint``, through the
    lowest point. One group of :func:`fit_shared_ground`."""
    if len(points) < 3:
        if up_hint is None or len(points) == 0:
            raise ValueError("need at least 3 foot contacts, or an up direction, to fit a ground plane")
        n = up_hint / np.linalg.norm(up_hint)
        n = -n if n[1] > 0 else n
        return n, -float((points @ n).min())
    n, offsets = fit_shared_ground([points], up_hint, iterations, scale, along_sight=True)
    return n, offsets[0]


def fit_shared_ground(
    groups: list[np.ndarray],
    up_hint: np.ndarray | None = None,
    iterations: int = 20,
    scale: float = 0.03,
    along_sight: bool = False,
    normal: np.ndarray | None = None,
) -> tuple[np.ndarray, list[float]]:
    """The ground's direction from several people's foot contacts, each person's known only up to a scale
    about the camera (monocular depth: their size is guessed). groups: (N_i, 3) contact points of each person,
    camera frame -> the unit normal n (negative y: up) shared by every group and each group's offset d_i of
    the plane n . x + d_i = 0.

    Scaling a person's points about the camera (x -> s x) moves their plane (d -> s d) but keeps its normal,
    so the normal is the direction of least spread of the pooled within-group scatter (each group about its
    own centroid; a person whose contacts hardly move adds nothing to it), with Cauchy weights of each point's
    distance to its group's plane (``scale`` metres), and ``d_i / d_j`` is how much farther person i's feet
    are than person j's plane puts them. Unless ``along_sight``, each group's spread along its line of sight
    (the camera's ray to its centroid) is left out of the scatter: that is where a monocular fit's depth
    errors put a person's feet (someone squatting in place leaves a streak of contacts along the ray, which
    would tilt the plane to contain it), while the floor's direction shows in the spread across it.
    Contacts spread along one line only: as the module docstring describes. Groups with fewer than 3 points
    count in the offsets, not in the direction; at least one group needs 3. A given ``normal`` (unit, up) is kept:
    only the offsets are fitted, robustly as above."""
    groups = [np.asarray(g, dtype=np.float64).reshape(-1, 3) for g in groups]
    if not groups or max(len(g) for g in groups) < 3:
        raise ValueError("need at least 3 foot contacts of one person to fit a ground plane")
    weights = [np.ones(len(g)) for g in groups]
    n = np.array([0.0, -1.0, 0.0])
    offsets = [0.0] * len(groups)
    for _ in range(iterations):
        cov = np.zeros((3, 3))
        centres = []
        for g, w in zip(groups, weights, strict=True):
            c = (w[:, None] * g).sum(0) / max(w.sum(), 1e-12) if len(g) else np.zeros(3)
            centres.append(c)
            if len(g) >= 3:
                scatter = (w[:, None] * (g - c)).T @ (g - c)
                if not along_sight:
                    across = np.eye(3) - np.outer(c, c) / max(float(c @ c), 1e-12)
                    scatter = across @ scatter @ across
                cov += scatter
        values, vectors = np.linalg.eigh(cov)
        if normal is not None:
            n = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
        elif values[1] < 0.02 * values[2]:  # contacts along a line
            line = vectors[:, 2]
            if up_hint is not None:
                n = up_hint - (up_hint @ line) * line
            else:
                n = np.r_[0.0, np.linalg.eigh(cov[1:, 1:])[1][:, 0]]  # level camera: pitch only
            n = n / np.linalg.norm(n)
        else:
            n = vectors[:, 0]
        if n[1] > 0:
            n = -n
        offsets = [-float(n @ c) for c in centres]
        weights = [1.0 / (1.0 + ((g @ n + d) / scale) ** 2) for g, d in zip(groups, offsets, strict=True)]
    return n, offsets


def planted_depth_factors(
    feet: np.ndarray,
    planted: np.ndarray,
    pelvis: np.ndarray,
    upright: np.ndarray | None = None,
    least: int = 3,
    clip: float = 0.5,
    share: float = 0.9,
) -> np.ndarray:
    """Per frame, the factor s that moves a still camera's body along the ray of its pelvis (pelvis p -> s p,
    every point x -> x + (s - 1) p) so that its planted feet keep one depth while they stay planted.

    A foot planted in front of a still camera stays at one point, so at one depth; a fit's initialization
    sizes each frame's body from its torso in the image, and a squat or a bow (the trunk foreshortened) puts
    those frames too far. feet: (T, P, 3) foot points (camera frame, metres); planted: (T, P)
    bool, each point's contacts (its runs of consecutive planted frames are its stances); pelvis: (T, 3);
    upright: (T,) the torso's length in the image (NaN where not seen), which within a stance (the foot still,
    so the depth nearly so) shrinks only as the trunk leans towards or away from the camera. Each point's target
    depth in a stance (of at least ``least`` frames) is its median depth over the stance's frames whose torso is
    at least ``share`` of the stance's longest (95th percentile; every frame without ``upright``, or when fewer
    than ``least`` qualify); a frame's factor is the median over its planted points of 1 + (target - z) /
    z_pelvis, held within 1 +- ``clip``; 1 where no point is planted. Returns (T,)."""
    t, n_points = planted.shape
    wanted = [[] for _ in range(t)]
    for q in range(n_points):
        for i, j in true_runs(planted[:, q]):
            if j - i < least:
                continue
            z = feet[i:j, q, 2]
            use = np.ones(j - i, bool)
            if upright is not None:
                u = upright[i:j]
                if np.isfinite(u).sum() >= least:
                    tall = np.isfinite(u) & (u >= share * np.nanpercentile(u, 95))
                    if tall.sum() >= least:
                        use = tall
            target = float(np.median(z[use]))
            for k in range(i, j):
                wanted[k].append(1.0 + (target - z[k - i]) / max(float(pelvis[k, 2]), 1e-6))
    out = np.ones(t)
    for k, w in enumerate(wanted):
        if w:
            out[k] = float(np.clip(np.median(w), 1 - clip, 1 + clip))
    return out


def world_from_ground(normal: np.ndarray, offset: float, origin_hint: np.ndarray) -> np.ndarray:
    """(4, 4) world-to-camera transform of the world frame described in the module docstring."""
    up = normal / np.linalg.norm(normal)
    forward = np.array([0.0, 0.0, 1.0]) - up * up[2]
    forward /= np.linalg.norm(forward)
    right = np.cross(up, forward)  # +X the world's left when looking along +Z with +Y up
    cam_from_world_rot = np.stack([right, up, forward], axis=1)  # columns: world axes in camera coordinates
    origin = origin_hint - (origin_hint @ up + offset) * up  # the hint dropped onto the plane
    out = np.eye(4)
    out[:3, :3] = cam_from_world_rot
    out[:3, 3] = origin
    return out


def depth_scale_on_ground(
    feet: np.ndarray, weights: np.ndarray, normal: np.ndarray, offset: float, least: int = 5
) -> float | None:
    """The factor s that moves a body along the camera's rays (every point x -> s x, its image unchanged) so
    that its planted feet meet a known ground plane n . x + d = 0 (camera frame, metres).

    feet: (T, P, 3) foot points of the body now (camera frame); weights: (T, P) which of them are planted and
    seen (> 0). Each such point x meets the plane at s x with s = -d / (n . x); the factor is their median.
    None with fewer than ``least`` points whose rays meet the plane in front of the camera, or a factor
    outside 1/3-3 (the feet are then not on that plane)."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    along = feet.reshape(-1, 3) @ n
    use = (weights.reshape(-1) > 0) & (along * -offset > 0)  # the ray meets the plane at s > 0
    if use.sum() < least:
        return None
    found = float(np.median(-offset / along[use]))
    return found if 1 / 3 <= found <= 3 else None
