"""Real spherical harmonics up to degree 3, with 3DGS's constants and sign convention.

``sh`` coefficients are (N, K, 3) with K = (degree + 1)^2 bases, ordered by degree then order
(m = -l..l); a colour is ``sum_k Y_k(dir) sh[:, k] + 0.5`` clamped at 0, as in 3DGS (so the DC
coefficient of an RGB colour c is (c - 0.5) / Y_0).
"""

import math

import torch

from monocap.errors import ShapeError

Y0 = 0.28209479177387814
_C1 = 0.4886025119029199
_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def sh_degree_of(num_bases: int) -> int:
    """K -> degree for K in {1, 4, 9, 16}."""
    degree = math.isqrt(num_bases) - 1
    if (degree + 1) ** 2 != num_bases or not 0 <= degree <= 3:
        raise ShapeError(f"spherical harmonics need 1, 4, 9 or 16 coefficients per channel, got {num_bases}")
    return degree


def sh_basis(dirs: torch.Tensor, degree: int) -> torch.Tensor:
    """(N, 3) unit directions -> (N, (degree+1)^2) basis values."""
    x, y, z = dirs.unbind(-1)
    out = [torch.full_like(x, Y0)]
    if degree >= 1:
        out += [-_C1 * y, _C1 * z, -_C1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [
            _C2[0] * x * y,
            _C2[1] * y * z,
            _C2[2] * (2 * zz - xx - yy),
            _C2[3] * x * z,
            _C2[4] * (xx - yy),
        ]
    if degree >= 3:
        out += [
            _C3[0] * y * (3 * xx - yy),
            _C3[1] * x * y * z,
            _C3[2] * y * (4 * zz - xx - yy),
            _C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            _C3[4] * x * (4 * zz - xx - yy),
            _C3[5] * z * (xx - yy),
            _C3[6] * x * (xx - 3 * yy),
        ]
    return torch.stack(out, dim=-1)


def sh_to_rgb(sh: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """(N, K, 3) coefficients and (N, 3) unit view directions (camera to Gaussian) -> (N, 3) colours >= 0."""
    basis = sh_basis(dirs, sh_degree_of(sh.shape[1]))
    return torch.clamp_min(torch.einsum("nk,nkc->nc", basis, sh) + 0.5, 0.0)


def rgb_to_sh_dc(rgb: torch.Tensor) -> torch.Tensor:
    """(N, 3) colours -> (N, 1, 3) degree-0 coefficients that give back those colours."""
    return ((rgb - 0.5) / Y0)[:, None]
