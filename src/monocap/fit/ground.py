"""A gravity-aligned world frame for a static camera, from foot contacts.

The lowest foot keypoint of each frame (ankles, toes, heels, camera frame) is a ground-contact candidate;
a plane is fitted to them robustly (iteratively reweighted least squares with a Cauchy weight, 3 cm scale)
and its normal, oriented against the camera's image-down direction, is "up". When the contacts are nearly
collinear (a person walking along a line), the plane's tilt about that line is not observable: the normal
is then taken from ``up_hint`` (the fitted bodies' mean pelvis-to-neck direction) made perpendicular to the
line, or without a hint from a level camera's assumption (no roll) when the line runs in depth.

The world frame: origin on the plane below the first frame's pelvis, +Y up, +Z the camera's viewing
direction projected on the plane, so that world = camera frame up to a rotation and a shift.
"""

import numpy as np


def fit_ground_plane(
    points: np.ndarray, up_hint: np.ndarray | None = None, iterations: int = 20, scale: float = 0.03
) -> tuple[np.ndarray, float]:
    """(N, 3) points -> unit normal n and offset d of the plane n . x + d = 0 (n has a negative y component:
    it points up in an OpenCV camera frame). ``up_hint``: (3,) rough up direction for degenerate contacts.
    With fewer than 3 points (a clip of one or two frames) the plane is normal to ``up_hint``, through the
    lowest point."""
    if len(points) < 3:
        if up_hint is None or len(points) == 0:
            raise ValueError("need at least 3 foot contacts, or an up direction, to fit a ground plane")
        n = up_hint / np.linalg.norm(up_hint)
        n = -n if n[1] > 0 else n
        return n, -float((points @ n).min())
    w = np.ones(len(points))
    n = np.array([0.0, -1.0, 0.0])
    d = 0.0
    for _ in range(iterations):
        c = (w[:, None] * points).sum(0) / w.sum()
        cov = (w[:, None] * (points - c)).T @ (points - c)
        values, vectors = np.linalg.eigh(cov)
        if values[1] < 0.02 * values[2]:  # contacts along a line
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
        d = -float(n @ c)
        r = points @ n + d
        w = 1.0 / (1.0 + (r / scale) ** 2)
    return n, d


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
