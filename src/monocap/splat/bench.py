"""``monocap bench raster``: forward and forward+backward times of ``render_gaussians``.

The scene (documented in the output): N Gaussians uniform in the camera's frustum (60 deg horizontal field
of view, widened by 20%) between 2 and 6 m, log-normal scales (median 2 cm, sigma 0.5 in log), random
rotations, opacities uniform in [0.05, 0.95], degree-3 SH colours; a camera at the origin. At 640x480 a
Gaussian then covers about 200 pixels. Forward+backward differentiates a loss of the RGB, alpha and depth
images with respect to means, rotations, scales, opacities, SH coefficients and the camera pose.
"""

import math
import time

import numpy as np
import torch

from monocap.splat.raster import render_gaussians

SCENE = (
    "N Gaussians uniform in a 60 deg (x1.2) frustum at 2-6 m, log-normal scales (median 2 cm, log-sigma 0.5), "
    "random rotations, opacity U(0.05, 0.95), SH degree 3, float32"
)


def bench_scene(
    n: int, width: int, height: int, seed: int = 0
) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
    """([means, quats, scales, opacities, sh], viewmat, K) of the benchmark scene."""
    g = torch.Generator().manual_seed(seed)
    f = 0.5 * width / math.tan(math.radians(30))
    K = torch.tensor([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]])
    z = torch.rand(n, generator=g) * 4 + 2
    x = (torch.rand(n, generator=g) - 0.5) * 1.2 * width / f * z
    y = (torch.rand(n, generator=g) - 0.5) * 1.2 * height / f * z
    params = [
        torch.stack([x, y, z], -1),
        torch.randn(n, 4, generator=g),
        torch.exp(torch.randn(n, 3, generator=g) * 0.5 + math.log(0.02)),
        torch.rand(n, generator=g) * 0.9 + 0.05,
        torch.randn(n, 16, 3, generator=g) * 0.2,
    ]
    return params, torch.eye(4), K


def time_raster(n: int, width: int, height: int, repeats: int = 7) -> dict:
    """Median milliseconds over ``repeats`` runs after two warm-ups."""
    params, viewmat, K = bench_scene(n, width, height)
    fwd, both = [], []
    touched = 0.0
    for i in range(repeats + 2):
        start = time.perf_counter()
        with torch.no_grad():
            out = render_gaussians(*params, viewmat, K, width, height)
        mid = time.perf_counter()
        leaves = [p.clone().requires_grad_() for p in params] + [viewmat.clone().requires_grad_()]
        out = render_gaussians(*leaves[:5], leaves[5], K, width, height)
        (out.rgb.sum() + out.alpha.sum() + out.depth.sum()).backward()
        end = time.perf_counter()
        if i >= 2:
            fwd.append(mid - start)
            both.append(end - mid)
            touched = float(out.pixels_touched.double().mean())
    return {
        "gaussians": n,
        "width": width,
        "height": height,
        "forward_ms": round(1000 * float(np.median(fwd)), 1),
        "forward_backward_ms": round(1000 * float(np.median(both)), 1),
        "mean_pixels_per_gaussian": round(touched, 1),
    }


def benchmark_raster(sizes=((20_000, 320, 240), (20_000, 640, 480), (100_000, 320, 240), (100_000, 640, 480)),
                     repeats: int = 7) -> dict:  # fmt: skip
    import numba

    return {
        "scene": SCENE,
        "threads": numba.get_num_threads(),
        "runs": [time_raster(n, w, h, repeats) for n, w, h in sizes],
    }
