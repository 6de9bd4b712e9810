"""Rotation and rigid-transform helpers. The representation is always in the name.

Shapes use ``...`` for any leading batch dimensions. Rotation vectors (axis-angle) are in radians.
"""

import numpy as np
import roma
import torch


def rotvec_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vectors -> (..., 3, 3) rotation matrices (smooth at zero; float64-gradcheck safe)."""
    return roma.rotvec_to_rotmat(rotvec)


def matrix_to_rotvec(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 3) rotation vectors with angle in [0, pi]."""
    return roma.rotmat_to_rotvec(matrix)


def rigid_to_homogeneous(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation and (..., 3) translation -> (..., 4, 4) homogeneous transform ``[R t; 0 1]``."""
    top = torch.cat([rotation, translation[..., None]], dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def project_points(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(..., 3) camera-frame points (numpy) -> (..., 2) pixels with intrinsics K (3, 3), pixel centres at integer
    coordinates; z is clamped at 1e-9 (points behind the camera land far off-screen)."""
    z = np.maximum(points_cam[..., 2:3], 1e-9)
    return points_cam[..., :2] / z * K[[0, 1], [0, 1]] + K[:2, 2]


def resized_intrinsics(K: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """(3, 3) intrinsics of an image of ``from_size`` = (width, height) resized to ``to_size``, each axis by
    its own factor, pixel centres at integer coordinates (pixel i covers [i - 0.5, i + 0.5))."""
    sx, sy = to_size[0] / from_size[0], to_size[1] / from_size[1]
    out = np.asarray(K, dtype=np.float64).copy()
    out[0] *= sx
    out[1] *= sy
    out[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    out[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return out


def min_rotation_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3) directions a, b (numpy, any length) -> (..., 3, 3) the smallest rotation taking a onto b (about
    a x b; about an axis perpendicular to a when they are opposite)."""
    from scipy.spatial.transform import Rotation

    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    sin = np.linalg.norm(axis, axis=-1, keepdims=True)
    cos = (a * b).sum(-1, keepdims=True)
    fallback = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0, 0], [0, 1.0, 0]))
    fallback = fallback / np.linalg.norm(fallback, axis=-1, keepdims=True)
    axis = np.where(sin > 1e-9, axis / np.maximum(sin, 1e-12), fallback)
    rotvec = (axis * np.arctan2(sin, cos)).reshape(-1, 3)
    return Rotation.from_rotvec(rotvec).as_matrix().reshape(*a.shape[:-1], 3, 3)


def slerp_rotvecs(a: np.ndarray, b: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors a, b (numpy) and weights broadcastable to (...) -> (..., 3) the rotation a
    fraction ``weight`` of the way from a to b along the shortest arc (0: a, 1: b)."""
    from scipy.spatial.transform import Rotation

    a, b = np.broadcast_arrays(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    w = np.broadcast_to(np.asarray(weight, dtype=np.float64), a.shape[:-1]).reshape(-1, 1)
    ra, rb = Rotation.from_rotvec(a.reshape(-1, 3)), Rotation.from_rotvec(b.reshape(-1, 3))
    step = (ra.inv() * rb).as_rotvec()  # the relative rotation, angle in [0, pi]: the shortest arc
    return (ra * Rotation.from_rotvec(w * step)).as_rotvec().reshape(a.shape)
