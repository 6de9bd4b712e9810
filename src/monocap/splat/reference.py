"""The slow, obviously-correct Gaussian renderer the fast one is tested against: dense PyTorch, autograd.

Independent of ``project.py`` and ``raster.py`` where it can be: rotations from roma, the projection's
Jacobian by automatic differentiation of the pinhole function (at the clamped point, as 3DGS), the 2D
covariance by matrix products and ``torch.linalg.inv``, and every pixel blended against every Gaussian
(P x N tensors: small images and scenes only). The blending rules are the ones ``raster.py`` documents.
"""

import roma
import torch

from monocap.splat.project import LOW_PASS, clamp_bounds
from monocap.splat.raster import ALPHA_MAX, ALPHA_MIN, POWER_MIN, T_MIN, SplatRender, gaussian_colors


def render_gaussians_reference(
    means, quats, scales, opacities, colors, viewmat, K, width, height, background=None, near=0.01
) -> SplatRender:
    """Same arguments and result as :func:`monocap.splat.raster.render_gaussians`."""
    rot, trans = viewmat[:3, :3], viewmat[:3, 3]
    cam = means @ rot.T + trans
    valid = cam[:, 2] > near
    cam = torch.where(valid[:, None], cam, torch.ones_like(cam))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]

    def pinhole(p):
        return torch.stack([fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy])

    means2d = torch.vmap(pinhole)(cam)
    lox, hix, loy, hiy = clamp_bounds(K, width, height)
    z = cam[:, 2]
    clamped = torch.stack([torch.clamp(cam[:, 0] / z, lox, hix) * z, torch.clamp(cam[:, 1] / z, loy, hiy) * z, z], -1)
    jac = torch.vmap(torch.func.jacrev(pinhole))(clamped)  # (N, 2, 3)
    r = roma.unitquat_to_rotmat(roma.quat_wxyz_to_xyzw(quats / quats.norm(dim=-1, keepdim=True)))
    cov3d = r @ torch.diag_embed(scales**2) @ r.transpose(1, 2)
    cov2d = jac @ rot @ cov3d @ rot.T @ jac.transpose(1, 2) + LOW_PASS * torch.eye(2, dtype=means.dtype)
    inv = torch.linalg.inv(cov2d)

    ys, xs = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    pix = torch.stack([xs, ys], -1).reshape(-1, 2).to(means.dtype)  # (P, 2)
    order = torch.argsort(torch.where(valid, cam[:, 2], torch.full_like(z, torch.inf)), stable=True)
    d = means2d[order][None] - pix[:, None]  # (P, N, 2)
    power = -0.5 * torch.einsum("pni,nij,pnj->pn", d, inv[order], d)
    alpha = torch.clamp(opacities[order] * torch.exp(power), max=ALPHA_MAX)
    used = (power >= POWER_MIN) & (alpha >= ALPHA_MIN) & valid[order]
    alpha = torch.where(used, alpha, torch.zeros_like(alpha))
    with torch.no_grad():  # front-to-back stop: a Gaussian counts while T after it stays >= T_MIN
        keep = torch.cumprod(1 - alpha, dim=1) >= T_MIN
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    t_before = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1 - alpha[:, :-1]], dim=1), dim=1)
    weight = alpha * t_before  # (P, N)
    t_final = t_before[:, -1] * (1 - alpha[:, -1]) if alpha.shape[1] else torch.ones(len(pix), dtype=means.dtype)
    rgb = gaussian_colors(colors, means, viewmat)[order]
    bg = torch.zeros(3, dtype=means.dtype) if background is None else background.to(means.dtype)
    image = (weight @ rgb + t_final[:, None] * bg).reshape(height, width, 3)
    depth = (weight @ z[order]).reshape(height, width)
    inverse = torch.argsort(order)
    touched = (weight > 0).sum(0)[inverse]
    contribution = weight.sum(0)[inverse].detach()
    return SplatRender(image, (1 - t_final).reshape(height, width), depth, means2d, touched, contribution)
