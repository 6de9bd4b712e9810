"""monocap.geometry's rotation conversions against roma (the reference) and by float64 gradcheck."""

import roma
import torch

from monocap.geometry import (
    matrix_to_quaternion_xyzw,
    matrix_to_rotvec,
    quaternion_xyzw_to_rotvec,
    rotvec_to_matrix,
    special_procrustes,
)


def _rotvecs(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    r = torch.randn(n, 3, generator=g, dtype=torch.float64)
    r = r / r.norm(dim=-1, keepdim=True) * torch.rand(n, 1, generator=g, dtype=torch.float64) * 3.1
    r[0] = 0.0  # the identity
    r[1] = torch.tensor([1e-8, -2e-8, 0.0])  # below the small-angle threshold
    r[2] = torch.tensor([0.0, 0.0, 3.14159])  # near pi
    return r


def test_rotvec_to_matrix_matches_roma_and_is_orthonormal():
    r = _rotvecs(200)
    m = rotvec_to_matrix(r)
    assert torch.allclose(m, roma.rotvec_to_rotmat(r), atol=1e-12)
    eye = torch.eye(3, dtype=torch.float64).expand_as(m)
    assert torch.allclose(m @ m.transpose(-1, -2), eye, atol=1e-12)
    assert rotvec_to_matrix(r.reshape(2, 100, 3)).shape == (2, 100, 3, 3)


def test_matrix_to_rotvec_inverts_and_matches_roma():
    r = _rotvecs(200)
    m = rotvec_to_matrix(r)
    back = matrix_to_rotvec(m)
    assert torch.allclose(rotvec_to_matrix(back), m, atol=1e-10)
    assert torch.allclose(back, roma.rotmat_to_rotvec(m), atol=1e-9)
    assert (back.norm(dim=-1) <= torch.pi + 1e-9).all()
    q = matrix_to_quaternion_xyzw(m)
    ref = roma.rotmat_to_unitquat(m)
    same = torch.minimum((q - ref).abs().amax(-1), (q + ref).abs().amax(-1))  # q and -q are one rotation
    assert same.max() < 1e-12


def test_rotations_gradcheck_float64():
    r = _rotvecs(6, seed=1).requires_grad_(True)
    assert torch.autograd.gradcheck(rotvec_to_matrix, (r,))
    zero = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(rotvec_to_matrix, (zero,))  # the first-order branch: exact at 0
    m = rotvec_to_matrix(_rotvecs(6, seed=2)[3:]).detach().requires_grad_(True)
    assert torch.autograd.gradcheck(matrix_to_rotvec, (m,))
    q = torch.tensor([[1e-7, 0.0, 0.0, 1.0], [0.3, -0.2, 0.1, 0.9]], dtype=torch.float64)
    q = (q / q.norm(dim=-1, keepdim=True)).requires_grad_(True)
    assert torch.autograd.gradcheck(quaternion_xyzw_to_rotvec, (q,))


def test_special_procrustes_matches_roma_with_a_finite_gradient_at_rotations():
    g = torch.Generator().manual_seed(3)
    base = rotvec_to_matrix(_rotvecs(8, seed=4))
    m = base + 0.05 * torch.randn(8, 3, 3, generator=g, dtype=torch.float64)
    m[0] = -m[0]  # a reflection's nearest rotation: det(U V^T) = -1
    assert torch.allclose(special_procrustes(m), roma.special_procrustes(m), atol=1e-10)
    assert torch.allclose(torch.linalg.det(special_procrustes(m)), torch.ones(8, dtype=torch.float64))
    assert torch.autograd.gradcheck(special_procrustes, (m.clone().requires_grad_(True),))
    # exactly a rotation: equal singular values, where the SVD's own backward is infinite
    r = base.clone().requires_grad_(True)
    special_procrustes(r).mul(torch.randn(8, 3, 3, generator=g, dtype=torch.float64)).sum().backward()
    ref = base.clone().requires_grad_(True)
    w = torch.randn(8, 3, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    roma.special_procrustes(ref).mul(w).sum().backward()
    assert torch.isfinite(r.grad).all()
    r2 = base.clone().requires_grad_(True)
    special_procrustes(r2).mul(w).sum().backward()
    assert torch.allclose(r2.grad, ref.grad, atol=1e-9)
