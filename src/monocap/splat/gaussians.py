"""A set of 3D Gaussians: the scene (or avatar) representation that ``render_gaussians`` draws."""

from dataclasses import dataclass

import torch

from monocap.errors import ShapeError, ValueRangeError
from monocap.splat.sh import sh_degree_of


@dataclass
class Gaussians:
    """N 3D Gaussians in the world frame (metres), with *activated* values (not 3DGS's stored logits / logs).

    means: (N, 3) centres. quats: (N, 4) rotations as quaternions (w, x, y, z), normalised when used.
    scales: (N, 3) standard deviations along the rotated axes, >= 0. opacities: (N,) in [0, 1].
    colors: (N, 3) RGB, or (N, K, 3) spherical-harmonic coefficients (K = 1, 4, 9 or 16; ``monocap.splat.sh``).
    """

    means: torch.Tensor
    quats: torch.Tensor
    scales: torch.Tensor
    opacities: torch.Tensor
    colors: torch.Tensor

    def __post_init__(self) -> None:
        check_gaussians(self.means, self.quats, self.scales, self.opacities, self.colors)

    def __len__(self) -> int:
        return len(self.means)

    @property
    def sh_degree(self) -> int | None:
        """The SH degree, or None for plain RGB colours."""
        return None if self.colors.dim() == 2 else sh_degree_of(self.colors.shape[1])


def check_gaussians(means, quats, scales, opacities, colors) -> None:
    """Shape and value checks at the public boundary (no gradients involved)."""
    n = means.shape[0] if means.dim() == 2 else -1
    expected = {"means": (means, (n, 3)), "quats": (quats, (n, 4)), "scales": (scales, (n, 3)),
                "opacities": (opacities, (n,))}  # fmt: skip
    for name, (value, shape) in expected.items():
        if tuple(value.shape) != shape:
            raise ShapeError(f"{name} must have shape {shape} (N = number of means), got {tuple(value.shape)}")
    if not (colors.shape[0] == n and (colors.shape[1:] == (3,) or (colors.dim() == 3 and colors.shape[2] == 3))):
        raise ShapeError(f"colors must be (N, 3) RGB or (N, K, 3) SH coefficients, got {tuple(colors.shape)}")
    if colors.dim() == 3:
        sh_degree_of(colors.shape[1])
    with torch.no_grad():
        for name, value in (("means", means), ("quats", quats), ("scales", scales), ("opacities", opacities),
                            ("colors", colors)):  # fmt: skip
            if not torch.isfinite(value).all():
                raise ValueRangeError(f"{name} holds NaN or infinite values")
        if (scales < 0).any():
            raise ValueRangeError("scales must be >= 0")
        if ((opacities < 0) | (opacities > 1)).any():
            raise ValueRangeError("opacities must lie in [0, 1]")
        if (quats.norm(dim=-1) < 1e-12).any():
            raise ValueRangeError("quats must be non-zero")
