"""Linear blend skinning from per-vertex bone lists, without autograd: the mesh wherever no gradient is asked
for (the overlay, the 3D view, the GLB's checks).

A vertex of Anny has at most 9 bones (2.5 on average). :func:`monocap.body.anny_body.linear_blend_skinning`,
the differentiable path and this kernel's reference, blends every bone's transform for every vertex in one
dense (V, N) @ (B, N, 12) product: 13,718 x 104 x 12 multiply-adds a frame, and a (B, V, 3, 4) array written and
read again. Here each vertex sums its own bones' transforms and applies them at once: 0.3 against 3.3 ms a
frame on one core.
"""

import numba
import numpy as np
import torch

from monocap.errors import ShapeError


@numba.njit(cache=True, nogil=True)
def _skin(rest, index, weight, transforms, out):
    """rest (1 or B, V, 3), index and weight (V, k), transforms (B, N, 3, 4) -> out (B, V, 3)."""
    m = np.empty(12)
    shared = rest.shape[0] == 1
    for b in range(out.shape[0]):
        rb = 0 if shared else b
        for v in range(out.shape[1]):
            for i in range(12):
                m[i] = 0.0
            for j in range(index.shape[1]):
                w = weight[v, j]
                if w != 0.0:
                    bone = index[v, j]
                    for r in range(3):
                        for c in range(4):
                            m[4 * r + c] += w * transforms[b, bone, r, c]
            x, y, z = rest[rb, v, 0], rest[rb, v, 1], rest[rb, v, 2]
            for r in range(3):
                out[b, v, r] = m[4 * r] * x + m[4 * r + 1] * y + m[4 * r + 2] * z + m[4 * r + 3]


def skin_from_lists(
    vertices: torch.Tensor, bone_index: torch.Tensor, bone_weight: torch.Tensor, transforms: torch.Tensor
) -> torch.Tensor:
    """Rest vertices (B or 1, V, 3), each vertex's bones (V, k) int and weights (V, k) (0 where unused), bone
    transforms (B, N, 4, 4) -> (B, V, 3) the skinned vertices ``sum_b w_vb T_b [r_v; 1]``, in the transforms'
    dtype. No autograd: the result is detached (use the dense product where a gradient is needed)."""
    if vertices.ndim != 3 or vertices.shape[-1] != 3 or transforms.ndim != 4 or transforms.shape[-2:] != (4, 4):
        raise ShapeError(f"expected vertices (B, V, 3) and transforms (B, N, 4, 4), got {tuple(vertices.shape)} "
                         f"and {tuple(transforms.shape)}")  # fmt: skip
    if bone_index.shape != bone_weight.shape or bone_index.shape[0] != vertices.shape[1]:
        raise ShapeError(f"expected bone lists ({vertices.shape[1]}, k), got {tuple(bone_index.shape)} and "
                         f"{tuple(bone_weight.shape)}")  # fmt: skip
    if vertices.shape[0] not in (1, transforms.shape[0]):
        raise ShapeError(f"{vertices.shape[0]} rest meshes for {transforms.shape[0]} frames")
    rest = np.ascontiguousarray(vertices.detach().numpy())
    steps = np.ascontiguousarray(transforms.detach()[..., :3, :].numpy())
    out = np.empty((transforms.shape[0], vertices.shape[1], 3), steps.dtype)
    _skin(rest, np.ascontiguousarray(bone_index.numpy(), np.int64), np.ascontiguousarray(bone_weight.numpy()),
          steps, out)  # fmt: skip
    return torch.from_numpy(out)
