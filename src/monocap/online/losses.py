"""001's avatar regularisers (C, eq. 16-20) and the image terms of tracking and mapping.

Neighbours come from a k-d tree over the canonical rest mesh (scipy; 001 uses PyTorch3D's CUDA KNN):
``nearest_vertices(points, vertices, k)`` gives the k nearest vertices of each Gaussian's canonical centre.

- ``deform_loss`` (16): mean over Gaussians of ``|d_mu|_2 + |dR - (1, 0, 0, 0)|_1 + |dc - 1|_2`` (the rotation
  as a quaternion; ``|.|_2`` of a scalar is its absolute value).
- ``lbs_loss`` (17-19): mean over Gaussians of ``|W - W~|_2`` with ``W~ = sum_i w_i / w W_NN,i`` over the k = 3
  nearest vertices, ``w_i = exp(-1/2 dv_i^T Sigma^-1 dv_i)``, ``dv_i = mu + d_mu - v_NN,i`` and Sigma = R S S^T
  R^T the Gaussian's covariance; the ratios ``w_i / w`` are a softmax of the exponents (stable where every
  ``w_i`` underflows). ``W~`` is a label: no gradient flows into it.
- ``center_loss`` (20): mean of ``ReLU(|mu + d_mu - v_init|_2 - |mu + d_mu - v_NN|_2)``.
- ``disparity_loss`` (tracking's ``lambda_disp`` term): mean over the image of ``|1 / D - 1 / D*| * cover``, the
  rendered depth D against a depth estimate D* (both clamped to ``near``), where ``cover`` (no gradient) says
  which pixels count.
"""

import numpy as np
import torch

from monocap.splat.project import quat_to_matrix


def nearest_vertices(points: torch.Tensor, vertices: torch.Tensor, k: int) -> torch.Tensor:
    """(G, 3) points, (V, 3) vertices -> (G, k) int64 indices of the k nearest vertices (no gradient)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(vertices.detach().double().numpy())
    _, idx = tree.query(points.detach().double().numpy(), k=k)
    return torch.from_numpy(np.asarray(idx).reshape(len(points), k).astype(np.int64))


def deform_loss(d_mu: torch.Tensor, d_rot: torch.Tensor, ao: torch.Tensor) -> torch.Tensor:
    """Eq. 16 for d_mu (G, 3), d_rot (G, 4) unit quaternions (w, x, y, z), ao (G,)."""
    identity = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=d_rot.dtype)
    return (d_mu.norm(dim=-1) + (d_rot - identity).abs().sum(-1) + (ao - 1).abs()).mean()


def lbs_label(centres: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, vertices: torch.Tensor,
              vertex_weights: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:  # fmt: skip
    """Eq. 17-19's W~ (G, N): centres (G, 3) = mu + d_mu, quats (G, 4), scales (G, 3), vertices (V, 3),
    vertex_weights (V, N), neighbours (G, k) vertex indices."""
    with torch.no_grad():
        dv = centres[:, None, :] - vertices[neighbours]  # (G, k, 3)
        rot = quat_to_matrix(quats)
        local = torch.einsum("gji,gkj->gki", rot, dv) / scales[:, None, :].clamp_min(1e-6)  # R^T dv / s
        exponent = -0.5 * (local**2).sum(-1)  # (G, k)
        ratio = torch.softmax(exponent, dim=-1)
        return torch.einsum("gk,gkn->gn", ratio, vertex_weights[neighbours])


def lbs_loss(weights: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Eq. 17's ``|W - W~|``: mean over Gaussians of the L2 norm of their rows' difference."""
    return (weights - label).norm(dim=-1).mean()


def center_loss(centres: torch.Tensor, init_vertices: torch.Tensor, nearest: torch.Tensor) -> torch.Tensor:
    """Eq. 20 for centres (G, 3) = mu + d_mu, their initial vertices (G, 3) and nearest vertices (G, 3)."""
    return torch.relu((centres - init_vertices).norm(dim=-1) - (centres - nearest).norm(dim=-1)).mean()


def disparity_loss(depth: torch.Tensor, target: torch.Tensor, cover: torch.Tensor, near: float = 0.05) -> torch.Tensor:
    """Tracking's disparity term: depth (H, W) rendered, target (H, W) the depth estimate, cover (H, W) 0/1
    (or weights) of the pixels that count -> the mean over all H x W pixels of ``|1/depth - 1/target| * cover``
    (depths clamped to ``near`` metres)."""
    return ((1.0 / depth.clamp_min(near) - 1.0 / target.clamp_min(near)).abs() * cover.detach()).mean()
