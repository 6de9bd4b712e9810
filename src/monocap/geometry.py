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
