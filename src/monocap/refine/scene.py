"""The scene radiance of 002: Gaussians seeded from the background's pixels at their depth and optimised on
the background image with :mod:`monocap.splat`.

One Gaussian per ``stride`` x ``stride`` block of pixels (at the working size), centred on the block's
back-projected centre at the (calibrated) depth, isotropic with a standard deviation of 0.7 block widths at
that depth, opaque (0.95), coloured by the background. Then ``steps`` Adam steps on the squared error of the
rendering against the background image move colours, scales, opacities and (along x, y, z freely) the
centres.
"""

from dataclasses import dataclass

import numpy as np
import torch

from monocap.refine.depth import backproject
from monocap.splat import Gaussians, render_gaussians


@dataclass(frozen=True)
class SceneConfig:
    stride: int = 2
    steps: int = 30
    lr: float = 0.01


def _logit(p: float) -> float:
    return float(np.log(p / (1 - p)))


def seed_scene(image: np.ndarray, depth: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray, stride: int):
    """(means, scales, colours) numpy arrays of the seeded Gaussians (see the module docstring); ``image``
    (H, W, 3) float in [0, 1], ``depth`` (H, W) metres (NaN or inf where unknown: no Gaussian)."""
    h, w = depth.shape
    ys = np.arange(stride // 2, h, stride)
    xs = np.arange(stride // 2, w, stride)
    d = depth[np.ix_(ys, xs)]
    ok = np.isfinite(d) & (d > 0)
    full = np.full((h, w), np.nan)
    full[np.ix_(ys, xs)] = np.where(ok, d, np.nan)
    points = backproject(full, K, world_to_cam)[np.ix_(ys, xs)][ok]
    colors = image[np.ix_(ys, xs)][ok]
    sigma = 0.7 * stride * d[ok] / K[0, 0]
    return points, np.repeat(sigma[:, None], 3, axis=1), colors


def fit_scene(
    image: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    world_to_cam: np.ndarray,
    config: SceneConfig | None = None,
    progress=None,
) -> tuple[Gaussians, list[float]]:
    """The scene Gaussians fitted to ``image`` (H, W, 3) float [0, 1] seen by the static camera (``K``,
    ``world_to_cam`` (4, 4)); returns them and the loss per step."""
    config = config or SceneConfig()
    h, w = depth.shape
    pts, sig, col = seed_scene(image, depth, K, world_to_cam, config.stride)
    means = torch.tensor(pts, dtype=torch.float32, requires_grad=True)
    log_s = torch.tensor(np.log(sig), dtype=torch.float32, requires_grad=True)
    color = torch.tensor(col, dtype=torch.float32, requires_grad=True)
    opac = torch.full((len(pts),), _logit(0.95), requires_grad=True)
    quats = torch.zeros(len(pts), 4)
    quats[:, 0] = 1
    target = torch.tensor(image, dtype=torch.float32)
    view = torch.tensor(world_to_cam, dtype=torch.float32)
    Kt = torch.tensor(K, dtype=torch.float32)
    depth_scale = float(np.nanmedian(depth[np.isfinite(depth)]))
    opt = torch.optim.Adam(
        [
            {"params": [color, opac], "lr": config.lr * 5},
            {"params": [log_s], "lr": config.lr},
            {"params": [means], "lr": config.lr * 0.01 * depth_scale},
        ]
    )
    losses = []
    for _ in range(config.steps):
        opt.zero_grad()
        out = render_gaussians(means, quats, log_s.exp(), torch.sigmoid(opac), color.clamp(0, 1), view, Kt, w, h)
        loss = (out.rgb - target).pow(2).mean()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if progress is not None:
            progress()
    with torch.no_grad():
        scene = Gaussians(means.detach().clone(), quats, log_s.exp().detach(), torch.sigmoid(opac).detach(),
                          color.clamp(0, 1).detach())  # fmt: skip
    return scene, losses
