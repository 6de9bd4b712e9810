"""EWA projection of 3D Gaussians to the image (3DGS's ``preprocess``), vectorised PyTorch, differentiable.

Conventions: OpenCV camera (x right, y down, z forward); ``viewmat`` (4, 4) world-to-camera; a pixel (x, y) is
sampled at its centre, the integer coordinates, so a camera point projects to ``u = fx X / Z + cx``.

- covariance: Sigma = R S S^T R^T with R from the normalised quaternion (w, x, y, z) and S = diag(scales);
- the local affine approximation J of the projection is taken at the camera point with x/z and y/z clamped
  to 1.3x the image's half-extent (3DGS's guard for Gaussians far off screen; no gradient through a clamped
  coordinate), Sigma' = J W Sigma W^T J^T + 0.3 I (the 0.3-pixel low-pass);
- a Gaussian is kept when its depth z exceeds ``near``; its support is the 3-sigma ellipse of Sigma', whose
  axis-aligned half-extents are 3 sqrt(Sigma'_xx) and 3 sqrt(Sigma'_yy) pixels.
"""

from dataclasses import dataclass

import torch

LOW_PASS = 0.3
CLAMP = 1.3


@dataclass
class Projected:
    """Per-Gaussian screen-space quantities (N rows; rows with ``valid`` False are to be ignored).

    means2d: (N, 2) pixels. conics: (N, 3) the inverse 2D covariance's (xx, xy, yy). depths: (N,) camera z.
    extents: (N, 2) 3-sigma half-extents in pixels (no gradient). valid: (N,) bool, in front of ``near``.
    """

    means2d: torch.Tensor
    conics: torch.Tensor
    depths: torch.Tensor
    extents: torch.Tensor
    valid: torch.Tensor


def quat_to_matrix(quats: torch.Tensor) -> torch.Tensor:
    """(N, 4) quaternions (w, x, y, z), any norm > 0 -> (N, 3, 3) rotation matrices."""
    w, x, y, z = (quats / quats.norm(dim=-1, keepdim=True)).unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(-1, 3, 3)  # fmt: skip


def clamp_bounds(K: torch.Tensor, width: int, height: int) -> tuple[float, float, float, float]:
    """x/z and y/z limits: the image's extent widened by (CLAMP - 1) / 2 of its size on each side."""
    fx, fy, cx, cy = (float(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    mx, my = (CLAMP - 1) / 2 * width, (CLAMP - 1) / 2 * height
    return (-cx - mx) / fx, (width - cx + mx) / fx, (-cy - my) / fy, (height - cy + my) / fy


def project_gaussians(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    viewmat: torch.Tensor,
    K: torch.Tensor,
    width: int,
    height: int,
    near: float = 0.01,
    rotations: torch.Tensor | None = None,
) -> Projected:
    """means (N, 3), quats (N, 4), scales (N, 3) in the world; viewmat (4, 4); K (3, 3) -> :class:`Projected`.
    ``rotations`` (N, 3, 3): the Gaussians' rotation matrices, used instead of ``quats`` (which may then be
    None) by callers that have them (a skinned avatar)."""
    rot, trans = viewmat[:3, :3], viewmat[:3, 3]
    p = means @ rot.T + trans
    x, y, z = p.unbind(-1)
    valid = z > near
    zs = torch.where(valid, z, torch.ones_like(z))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    means2d = torch.stack([fx * x / zs + cx, fy * y / zs + cy], dim=-1)
    lox, hix, loy, hiy = clamp_bounds(K, width, height)
    xc = torch.clamp(x / zs, lox, hix) * zs
    yc = torch.clamp(y / zs, loy, hiy) * zs
    # J W as two rows (N, 3): row u = (fx/z) W_0 - (fx xc/z^2) W_2, row v likewise
    inv_z = 1.0 / zs
    ju = (fx * inv_z)[:, None] * rot[0] - (fx * xc * inv_z * inv_z)[:, None] * rot[2]
    jv = (fy * inv_z)[:, None] * rot[1] - (fy * yc * inv_z * inv_z)[:, None] * rot[2]
    m = (quat_to_matrix(quats) if rotations is None else rotations) * scales[:, None, :]  # R S
    # Sigma' = (J W R S)(J W R S)^T: two rows of JWRS, each (N, 3)
    au = torch.einsum("ni,nij->nj", ju, m)
    av = torch.einsum("ni,nij->nj", jv, m)
    sxx = (au * au).sum(-1) + LOW_PASS
    sxy = (au * av).sum(-1)
    syy = (av * av).sum(-1) + LOW_PASS
    det = sxx * syy - sxy * sxy
    conics = torch.stack([syy / det, -sxy / det, sxx / det], dim=-1)
    with torch.no_grad():
        extents = 3.0 * torch.stack([sxx, syy], dim=-1).sqrt()
    return Projected(means2d, conics, z, extents, valid)
