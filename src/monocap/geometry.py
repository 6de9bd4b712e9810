"""Rotation and rigid-transform helpers. The representation is always in the name.

Shapes use ``...`` for any leading batch dimensions. Rotation vectors (axis-angle) are in radians. Quaternions
are (x, y, z, w) where the name says ``xyzw``.

The torch conversions are written here rather than taken from roma: importing roma imports
``torch._dynamo`` (about 0.7 s on this machine), which a fit does not need. ``tests/test_geometry.py`` checks
them against roma (values and gradients) and by float64 gradcheck.
"""

import numpy as np
import torch

SMALL_ANGLE = 1e-6  # radians: below it, rotvec_to_matrix uses the first-order expansion


def rotvec_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vectors -> (..., 3, 3) rotation matrices (smooth at zero; float64-gradcheck safe).

    Rodrigues' formula ``R = I + sin(a) [k]x + (1 - cos(a)) [k]x^2`` with the unit axis k = r / a; below
    ``SMALL_ANGLE`` the first-order ``I + [r]x`` (exact to O(a^2), and with the exact derivative at 0)."""
    theta = torch.norm(rotvec, dim=-1)
    small = (theta < SMALL_ANGLE)[..., None, None]
    # the axis from a clamped angle: torch.where alone would let the other branch's NaN gradient through
    k = rotvec / theta.clamp_min(SMALL_ANGLE)[..., None]
    kx, ky, kz = k.unbind(-1)
    s, c1 = torch.sin(theta), 1 - torch.cos(theta)
    xs, ys, zs = kx * s, ky * s, kz * s
    xyc, xzc, yzc = kx * ky * c1, kx * kz * c1, ky * kz * c1
    xxc, yyc, zzc = kx**2 * c1, ky**2 * c1, kz**2 * c1
    rodrigues = torch.stack(
        [
            1 - yyc - zzc, xyc - zs, xzc + ys,
            xyc + zs, 1 - xxc - zzc, yzc - xs,
            xzc - ys, xs + yzc, 1 - xxc - yyc,
        ],
        dim=-1,
    ).unflatten(-1, (3, 3))  # fmt: skip
    x, y, z = rotvec.unbind(-1)
    one = torch.ones_like(x)
    first_order = torch.stack([one, -z, y, z, one, -x, -y, x, one], dim=-1).unflatten(-1, (3, 3))
    return torch.where(small, first_order, rodrigues)


def matrix_to_quaternion_xyzw(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (x, y, z, w), sign as it falls.

    Shepperd's method in Markley's form (J. Guidance 31(2), 2008): the four vectors ``4 q_i q`` are each linear
    in the matrix's entries; the one of the largest ``q_i^2`` (the largest diagonal entry) is normalised, which
    is well conditioned everywhere and gives a unit quaternion for a slightly non-orthonormal matrix too."""
    m = matrix
    r00, r01, r02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    r10, r11, r12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    r20, r21, r22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # rows: 4 q_x q, 4 q_y q, 4 q_z q, 4 q_w q, each as (x, y, z, w)
    candidates = torch.stack(
        [
            torch.stack([1 + r00 - r11 - r22, r01 + r10, r02 + r20, r21 - r12], -1),
            torch.stack([r01 + r10, 1 + r11 - r22 - r00, r12 + r21, r02 - r20], -1),
            torch.stack([r02 + r20, r12 + r21, 1 + r22 - r00 - r11, r10 - r01], -1),
            torch.stack([r21 - r12, r02 - r20, r10 - r01, 1 + r00 + r11 + r22], -1),
        ],
        dim=-2,
    )
    best = candidates.diagonal(dim1=-2, dim2=-1).argmax(dim=-1)
    q = torch.gather(candidates, -2, best[..., None, None].expand(*best.shape, 1, 4))[..., 0, :]
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)


def quaternion_xyzw_to_rotvec(quat: torch.Tensor) -> torch.Tensor:
    """(..., 4) unit quaternions (x, y, z, w) -> (..., 3) rotation vectors with angle in [0, pi] (q and -q give
    the same one; w = 0 takes -q). ``angle / sin(angle / 2)`` is expanded near 0 to stay finite with its
    gradient."""
    sign = torch.where(quat[..., 3:] > 0, 1.0, -1.0).to(quat.dtype)
    q = quat * sign
    v, w = q[..., :3], q[..., 3]
    half = torch.atan2(torch.linalg.vector_norm(v, dim=-1), w)
    # 2 half / sin(half); near 0 its Taylor series 2 (1 + half^2 / 6 + 7 half^4 / 360). The switch where the
    # two derivatives' errors cross: the series' (its missing x^5 term) against the closed form's cancellation
    # (about eps / x^2): about 2 eps^(1/6), 0.14 in float32, 5e-3 in float64
    small = half.abs() < 2.0 * torch.finfo(half.dtype).eps ** (1 / 6)
    safe = torch.where(small, torch.ones_like(half), half)
    scale = 2 * torch.where(small, 1 + half**2 / 6 + 7 * half**4 / 360, half / torch.sin(safe))
    return v * scale[..., None]


def matrix_to_rotvec(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 3) rotation vectors with angle in [0, pi]."""
    return quaternion_xyzw_to_rotvec(matrix_to_quaternion_xyzw(matrix))


class _SpecialProcrustes(torch.autograd.Function):
    """R = U diag(1, 1, d) V^T for M = U S V^T, d = det(U V^T): the rotation nearest to M (Frobenius).

    Backward, with U' = U diag(1, 1, d) and s' = (s1, s2, d s3) (so M = U' diag(s') V^T and R = U' V^T): a
    change dM gives dR = U' Om V^T with Om_ij = (X_ij - X_ji) / (s'_i + s'_j), X = U'^T dM V, the differential
    of the orthogonal polar factor. Its adjoint: for G = dL/dR, A = U'^T G V, B_ij = (A_ij - A_ji) /
    (s'_i + s'_j), dL/dM = U' B V^T. Near a rotation every s'_i + s'_j is about 2, where the SVD's own
    backward divides by s_i - s_j, about 0."""

    @staticmethod
    def forward(ctx, m):
        dtype = m.dtype
        u, s, vh = torch.linalg.svd(m.double())  # in float64, then rounded once: as exact as the input allows
        d = torch.sign(torch.linalg.det(u @ vh))
        d = torch.where(d == 0, torch.ones_like(d), d)
        u = torch.cat([u[..., :2], u[..., 2:] * d[..., None, None]], dim=-1)
        s = torch.cat([s[..., :2], s[..., 2:] * d[..., None]], dim=-1)
        r = u @ vh
        ctx.save_for_backward(u, s, vh)
        return r.to(dtype)

    @staticmethod
    def backward(ctx, grad):
        u, s, vh = ctx.saved_tensors
        v = vh.transpose(-1, -2)
        a = u.transpose(-1, -2) @ grad.double() @ v
        denom = s[..., :, None] + s[..., None, :]
        denom = torch.where(denom.abs() < 1e-12, torch.full_like(denom, 1e-12), denom)
        b = (a - a.transpose(-1, -2)) / denom
        return (u @ b @ vh).to(grad.dtype)


def special_procrustes(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) matrices -> (..., 3, 3) the nearest rotation matrix to each (det +1), with a backward that
    stays finite where the singular values are equal (a matrix close to a rotation)."""
    return _SpecialProcrustes.apply(matrix)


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
