"""The numba Gaussian rasterizer against the dense PyTorch reference; SH; PLY I/O."""

import math

import numpy as np
import pytest
import torch

from monocap.errors import FormatError, ShapeError, ValueRangeError
from monocap.splat import Gaussians, render_gaussians
from monocap.splat.reference import render_gaussians_reference

W, H = 48, 36
K = torch.tensor([[44.0, 0, 23.0], [0, 46.0, 19.5], [0, 0, 1]], dtype=torch.float64)


def camera(seed=0):
    """A world-to-camera pose looking at the scene from an angle."""
    import roma

    g = torch.Generator().manual_seed(seed)
    rot = roma.rotvec_to_rotmat(torch.randn(3, generator=g, dtype=torch.float64) * 0.15)
    view = torch.eye(4, dtype=torch.float64)
    view[:3, :3] = rot
    view[:3, 3] = torch.tensor([0.1, -0.05, 0.3], dtype=torch.float64)
    return view


def random_scene(n, seed=0, sh_degree=None, spread=(3.0, 2.4, 3.0), depth=2.0, scale=(0.02, 0.2)):
    g = torch.Generator().manual_seed(seed)
    d = torch.float64
    means = (torch.rand(n, 3, generator=g, dtype=d) - 0.5) * torch.tensor(spread, dtype=d)
    means[:, 2] += depth
    quats = torch.randn(n, 4, generator=g, dtype=d)
    scales = torch.rand(n, 3, generator=g, dtype=d) * (scale[1] - scale[0]) + scale[0]
    opac = torch.rand(n, generator=g, dtype=d) * 0.98 + 0.01
    if sh_degree is None:
        colors = torch.rand(n, 3, generator=g, dtype=d)
    else:
        colors = torch.randn(n, (sh_degree + 1) ** 2, 3, generator=g, dtype=d) * 0.3
    return [means, quats, scales, opac, colors]


def compare(params, view=None, background=(0.2, 0.3, 0.4), dtype=torch.float32, seed=0):
    """Forward max abs error and per-argument relative gradient error, fast (``dtype``) vs reference (f64)."""
    view = camera() if view is None else view
    bg = torch.tensor(background, dtype=torch.float64)
    fast = [p.clone().to(dtype).requires_grad_() for p in [*params, view]]
    ref = [p.clone().requires_grad_() for p in [*params, view]]
    f = render_gaussians(*fast[:5], fast[5], K.to(dtype), W, H, bg.to(dtype))
    r = render_gaussians_reference(*ref[:5], ref[5], K, W, H, bg)
    f.means2d.retain_grad()
    r.means2d.retain_grad()
    fwd = {k: (getattr(f, k).double() - getattr(r, k)).abs().max().item() for k in ("rgb", "alpha", "depth")}
    assert torch.equal(f.pixels_touched, r.pixels_touched)
    np.testing.assert_allclose(f.contribution.double().numpy(), r.contribution.numpy(), atol=1e-4)
    g = torch.Generator().manual_seed(seed + 1)
    weights = [torch.randn(*shape, generator=g, dtype=torch.float64) for shape in ((H, W, 3), (H, W), (H, W))]

    def loss(out):
        return (
            (out.rgb.double() * weights[0]).sum()
            + (out.alpha.double() * weights[1]).sum()
            + (out.depth.double() * weights[2]).sum()
        )

    loss(f).backward()
    loss(r).backward()
    bwd = {}
    for name, a, b in zip(["means", "quats", "scales", "opacities", "colors", "viewmat"], fast, ref, strict=True):
        bwd[name] = (
            (a.grad.double() - b.grad).norm() / b.grad.norm().clamp_min(1e-5)
        ).item()  # 0 by symmetry: absolute
    bwd["means2d"] = ((f.means2d.grad.double() - r.means2d.grad).norm() / r.means2d.grad.norm()).item()
    return fwd, bwd, f, r


def check(fwd, bwd):
    assert max(fwd.values()) <= 1e-4, fwd
    assert max(bwd.values()) <= 1e-3, bwd


@pytest.mark.parametrize("sh_degree", [None, 0, 1, 2, 3])
def test_random_scenes_match_the_reference(sh_degree):
    fwd, bwd, f, _ = compare(random_scene(150, seed=sh_degree or 7, sh_degree=sh_degree))
    check(fwd, bwd)
    assert 0.3 < f.alpha.mean().item() < 1.0  # a scene with both covered and empty pixels


def test_float64_matches_the_reference_to_rounding():
    fwd, bwd, _, _ = compare(random_scene(80, seed=3, sh_degree=2), dtype=torch.float64)
    assert max(fwd.values()) < 1e-12 and max(bwd.values()) < 1e-10


def test_behind_the_camera_off_screen_and_degenerate():
    params = random_scene(120, seed=11, sh_degree=1, spread=(12.0, 10.0, 6.0), depth=1.0)  # many off screen
    params[0][:20, 2] = -torch.linspace(0.1, 2.0, 20, dtype=torch.float64)  # behind the camera
    params[0][20:25, 2] = 0.3  # near the camera, huge on screen
    params[2][25:35, 0] = 0.0  # flat
    params[2][35:40] = 0.0  # points: only the 0.3-pixel low-pass remains
    fwd, bwd, f, _ = compare(params, view=torch.eye(4, dtype=torch.float64))
    check(fwd, bwd)
    assert (f.pixels_touched[:20] == 0).all()  # behind the camera: never drawn


def test_very_many_gaussians_in_one_tile():
    params = random_scene(600, seed=5, spread=(0.3, 0.3, 2.0), depth=3.0, scale=(0.005, 0.03))
    params[3] = params[3] * 0.3  # translucent, so that blending runs deep before T drops under 1e-4
    fwd, bwd, f, _ = compare(params, view=torch.eye(4, dtype=torch.float64))
    check(fwd, bwd)
    assert (f.pixels_touched > 0).sum() > 300


def test_opaque_stacks_stop_at_the_transmittance_floor():
    n = 30
    means = torch.zeros(n, 3, dtype=torch.float64)
    means[:, 2] = torch.linspace(2.0, 3.0, n, dtype=torch.float64)
    params = [means, torch.tensor([[0.9, 0.1, 0.2, 0.3]] * n, dtype=torch.float64),
              torch.tensor([[0.5, 0.4, 0.3]] * n, dtype=torch.float64), torch.full((n,), 0.99, dtype=torch.float64),
              torch.rand(n, 3, dtype=torch.float64)]  # fmt: skip
    fwd, bwd, f, _ = compare(params, view=torch.eye(4, dtype=torch.float64))
    check(fwd, bwd)
    centre = f.alpha[int(K[1, 2]), int(K[0, 2])].item()
    assert centre > 0.99 and f.alpha.max().item() <= 1 - 1e-4 + 1e-7  # T never goes under the floor


def test_visibility_of_a_hidden_gaussian():
    means = torch.tensor([[0.0, 0, 2], [0.0, 0, 4]], dtype=torch.float64)
    params = [means, torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=torch.float64),
              torch.tensor([[0.5, 0.5, 0.5], [0.01, 0.01, 0.01]], dtype=torch.float64),
              torch.tensor([0.99, 0.9], dtype=torch.float64), torch.rand(2, 3, dtype=torch.float64)]  # fmt: skip
    out = render_gaussians(*params, torch.eye(4, dtype=torch.float64), K, W, H)
    assert out.pixels_touched[0] > 100 and out.contribution[0] > 50
    assert out.contribution[1] < 0.05 * out.contribution[0] / out.pixels_touched[0] * out.pixels_touched[1] + 0.01


def test_expected_depth_of_a_single_gaussian():
    params = [torch.tensor([[0.0, 0, 2.5]]), torch.tensor([[1.0, 0, 0, 0]]), torch.tensor([[0.3, 0.3, 0.3]]),
              torch.tensor([0.8]), torch.tensor([[1.0, 0.5, 0.0]])]  # fmt: skip
    out = render_gaussians(*params, torch.eye(4), K.float(), W, H)
    covered = out.alpha > 0.01
    torch.testing.assert_close(out.expected_depth()[covered], torch.full_like(out.depth[covered], 2.5))
    var_y = (0.3 * 46 / 2.5) ** 2 + 0.3  # the 2D variance with the low-pass; the nearest pixel is 0.5 px off in y
    assert out.alpha.max().item() == pytest.approx(0.8 * math.exp(-0.5 * 0.25 / var_y), abs=1e-6)


def test_bad_inputs_are_named():
    params = random_scene(10)
    view = torch.eye(4, dtype=torch.float64)
    with pytest.raises(ShapeError, match="quats"):
        render_gaussians(params[0], params[1][:, :3], *params[2:], view, K, W, H)
    bad = [p.clone() for p in params]
    bad[0][0, 0] = float("nan")
    with pytest.raises(ValueRangeError, match="means"):
        render_gaussians(*bad, view, K, W, H)
    with pytest.raises(ValueRangeError, match="opacities"):
        render_gaussians(*params[:3], params[3] + 2, params[4], view, K, W, H)
    with pytest.raises(ShapeError, match="spherical harmonics"):
        render_gaussians(*params[:4], torch.zeros(10, 5, 3, dtype=torch.float64), view, K, W, H)
    with pytest.raises(ShapeError, match="viewmat"):
        render_gaussians(*params, view[:3], K, W, H)


def test_sh_basis_is_orthonormal_on_the_sphere():
    from monocap.splat.sh import sh_basis

    # Gauss-Legendre in cos(theta) x uniform in phi integrates degree <= 6 products exactly
    x, w = np.polynomial.legendre.leggauss(8)
    phi = np.arange(16) * 2 * math.pi / 16
    ct, ph = np.meshgrid(x, phi, indexing="ij")
    st = np.sqrt(1 - ct**2)
    dirs = torch.as_tensor(np.stack([st * np.cos(ph), st * np.sin(ph), ct], -1).reshape(-1, 3))
    weights = torch.as_tensor(np.repeat(w, 16) * 2 * math.pi / 16)
    basis = sh_basis(dirs, 3)
    gram = basis.T @ (basis * weights[:, None])
    torch.testing.assert_close(gram, torch.eye(16, dtype=torch.float64), atol=1e-10, rtol=0)


def test_sh_dc_gives_back_rgb():
    from monocap.splat.sh import rgb_to_sh_dc, sh_to_rgb

    rgb = torch.rand(5, 3, dtype=torch.float64)
    dirs = torch.nn.functional.normalize(torch.randn(5, 3, dtype=torch.float64), dim=-1)
    torch.testing.assert_close(sh_to_rgb(rgb_to_sh_dc(rgb), dirs), rgb)


def test_ply_round_trip_and_independent_reader(tmp_path):
    import plyfile

    from monocap.splat.ply import load_ply, save_ply

    p = random_scene(50, sh_degree=3)
    g = Gaussians(*[x.float() for x in p])
    save_ply(g, tmp_path / "scene.ply")
    back = load_ply(tmp_path / "scene.ply")
    for name in ("means", "quats", "scales", "opacities", "colors"):
        torch.testing.assert_close(getattr(back, name), getattr(g, name), atol=1e-5, rtol=1e-5)
    v = plyfile.PlyData.read(str(tmp_path / "scene.ply"))["vertex"]
    assert len(v) == 50 and len(v.properties) == 62  # 3 + 3 + 3 + 45 + 1 + 3 + 4
    np.testing.assert_allclose(v["x"], g.means[:, 0].numpy(), atol=1e-6)
    np.testing.assert_allclose(1 / (1 + np.exp(-v["opacity"])), g.opacities.numpy(), atol=1e-5)
    np.testing.assert_allclose(v["f_rest_15"], g.colors[:, 1, 1].numpy(), atol=1e-6)  # green's first higher basis
    np.testing.assert_allclose(np.exp(v["scale_2"]), g.scales[:, 2].numpy(), rtol=1e-5)
    rgb = Gaussians(*[x.float() for x in random_scene(4)])
    save_ply(rgb, tmp_path / "rgb.ply")
    assert load_ply(tmp_path / "rgb.ply").sh_degree == 0


def test_ply_bad_files(tmp_path):
    from monocap.errors import InputFileError
    from monocap.splat.ply import load_ply, save_ply

    with pytest.raises(InputFileError):
        load_ply(tmp_path / "missing.ply")
    (tmp_path / "text.ply").write_text("hello")
    with pytest.raises(FormatError, match="not a PLY"):
        load_ply(tmp_path / "text.ply")
    save_ply(Gaussians(*[x.float() for x in random_scene(10)]), tmp_path / "ok.ply")
    data = (tmp_path / "ok.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[:-40])
    with pytest.raises(FormatError, match="truncated"):
        load_ply(tmp_path / "cut.ply")
    mesh = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n" + b"\0" * 4
    (tmp_path / "mesh.ply").write_bytes(mesh)
    with pytest.raises(FormatError, match="missing properties"):
        load_ply(tmp_path / "mesh.ply")


def test_raster_benchmark_reports_its_figures():
    from monocap.splat.bench import benchmark_raster

    report = benchmark_raster(sizes=((300, 64, 48),), repeats=1)
    run = report["runs"][0]
    assert run["gaussians"] == 300 and run["forward_ms"] > 0 and run["forward_backward_ms"] > run["forward_ms"] / 10
    assert run["mean_pixels_per_gaussian"] > 0 and "SH degree 3" in report["scene"]
