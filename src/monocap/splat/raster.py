"""The fast Gaussian rasterizer: numba tile binning, front-to-back blending and its exact backward.

Per pixel (x, y) and Gaussian i, front to back by camera depth (ties by index):
``power = -0.5 (a dx^2 + c dy^2) - b dx dy`` with d = mean2d - (x, y) and (a, b, c) the conic; the Gaussian
counts only inside its 3-sigma ellipse (power >= -4.5); ``alpha = min(0.99, opacity exp(power))``, skipped
when under 1/255; blending stops before a Gaussian that would bring the transmittance T under 1e-4 (3DGS's
rule). Outputs: features sum_i f_i alpha_i T_i (RGB and depth), alpha = 1 - T_final; the background is
added as T_final * background. Unlike 3DGS, whose support is the set of 16x16 tiles its bounding circle
touches, the support here is the exact 3-sigma ellipse, so the image does not depend on the tiling.

Work split: pixels in 16x16 tiles; each tile's Gaussians listed in depth order (one sort, one counting pass);
tiles interleaved over ``numba.get_num_threads()`` workers; within a tile a Gaussian visits, row by row, only
the pixels of its ellipse of possible contribution (3 sigma, or less where its opacity cannot reach 1/255),
where the exact per-pixel tests above then decide. The backward walks each tile's list back to front,
rebuilding T by division (alpha <= 0.99 keeps it stable), each worker accumulating into its own gradient
buffer (no races, fixed order).
"""

from dataclasses import dataclass

import numba
import numpy as np
import torch

from monocap.errors import ShapeError
from monocap.splat.gaussians import check_gaussians
from monocap.splat.project import Projected, project_gaussians
from monocap.splat.sh import sh_to_rgb

TILE = 16
ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4
POWER_MIN = -4.5  # the 3-sigma ellipse
#: LLVM fast-math flags of the blending kernels: fused multiply-add, approximate exp, reciprocals; no flag that
#: assumes away NaN or infinity.
FASTMATH = {"contract", "afn", "arcp", "nsz", "reassoc"}
#: Channels the kernels blend: RGB and camera depth. A compile-time count lets LLVM unroll the channel loops.
N_CHANNELS = 4


@numba.njit(cache=True, nogil=True)
def _bin(order, rect, tile, ntx, nty):
    """Tile lists: ``ids[offsets[t]:offsets[t + 1]]`` are tile t's Gaussians in depth order. Two passes over
    the depth-sorted Gaussians: count per tile, then fill (each list stays in depth order)."""
    n_tiles = ntx * nty
    counts = np.zeros(n_tiles + 1, dtype=np.int64)
    fill = counts[:-1]
    ids = np.empty(0, dtype=np.int64)
    for counting in (True, False):
        if not counting:
            offsets = np.cumsum(counts)
            fill = offsets[:-1].copy()
            ids = np.empty(offsets[-1], dtype=np.int64)
        for g in order:
            x0, x1, y0, y1 = rect[g, 0], rect[g, 1], rect[g, 2], rect[g, 3]
            if x0 > x1 or y0 > y1:
                continue
            for ty in range(y0 // tile, y1 // tile + 1):
                for tx in range(x0 // tile, x1 // tile + 1):
                    t = ty * ntx + tx
                    if counting:
                        counts[t + 1] += 1
                    else:
                        ids[fill[t]] = g
                        fill[t] += 1
    return np.cumsum(counts), ids


@numba.njit(cache=True, inline="always", error_model="numpy")
def _support_r2(o, alpha_min, power_min):
    """Squared Mahalanobis radius outside which a Gaussian of opacity ``o`` cannot reach ``alpha_min`` (nor
    lies inside the 3-sigma ellipse), widened a little so that rounding never drops a pixel the exact tests
    keep; negative when it can never contribute."""
    if o < alpha_min:
        return -1.0
    return min(-2.0 * power_min, 2.0 * np.log(o / alpha_min)) * 1.001 + 1e-3


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _prepare(conics, opac, alpha_min, power_min, out):
    """Per Gaussian, once per call: ``out[g] = (squared support radius, conic determinant)``."""
    for g in numba.prange(len(opac)):
        a, b, c = conics[g, 0], conics[g, 1], conics[g, 2]
        out[g, 0] = _support_r2(opac[g], alpha_min, power_min)
        out[g, 1] = a * c - b * b


@numba.njit(cache=True, inline="always", error_model="numpy")
def _load(g, means2d, conics, opac, support):
    """Gaussian g's mean, conic, opacity, squared support radius and conic determinant."""
    return (means2d[g, 0], means2d[g, 1], conics[g, 0], conics[g, 1], conics[g, 2], opac[g],
            support[g, 0], support[g, 1])  # fmt: skip


@numba.njit(cache=True, inline="always", error_model="numpy")
def _tile_box(t, ntx, tile, width, height):
    """Tile t's inclusive pixel box (x0, y0, x1, y1) and its height and width."""
    px0, py0 = (t % ntx) * tile, (t // ntx) * tile
    px1, py1 = min(px0 + tile, width) - 1, min(py0 + tile, height) - 1
    return px0, py0, px1, py1, py1 - py0 + 1, px1 - px0 + 1


@numba.njit(cache=True, inline="always", error_model="numpy")
def _power(a, b, c, dx, dy, half):
    return -half * (a * dx * dx + c * dy * dy) - b * dx * dy


@numba.njit(cache=True, inline="always", error_model="numpy")
def _row_span(mx, a, b, c, det, r2, dy, x_lo, x_hi):
    """Pixel columns [x0, x1] of row offset dy = my - y inside the ellipse a dx^2 + 2b dx dy + c dy^2 <= r2."""
    disc = a * r2 - det * dy * dy
    if disc < 0:
        return 1, 0
    root = np.sqrt(disc)
    x0 = max(x_lo, int(np.ceil(mx + (b * dy - root) / a)))
    x1 = min(x_hi, int(np.floor(mx + (b * dy + root) / a)))
    return x0, x1


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy", fastmath=FASTMATH)
def _forward(means2d, conics, opac, support, feats, rect, offsets, ids, width, height, tile, ntx, n_workers, consts,
             out_feat, out_t, n_contrib, vis_count, vis_weight):  # fmt: skip
    n_tiles = len(offsets) - 1
    n_ch = N_CHANNELS
    half, power_min, alpha_max, alpha_min, t_min, one = consts[0], consts[1], consts[2], consts[3], consts[4], consts[5]
    coords = np.arange(max(width, height)).astype(feats.dtype)
    for w in numba.prange(n_workers):
        for t in range(w, n_tiles, n_workers):
            px0, py0, px1, py1, th, tw = _tile_box(t, ntx, tile, width, height)
            trans = np.ones((th, tw), dtype=feats.dtype)
            acc = np.zeros((th, tw, n_ch), dtype=feats.dtype)
            last = np.zeros((th, tw), dtype=np.int32)
            done = np.zeros((th, tw), dtype=np.bool_)
            n_done = 0
            start = offsets[t]
            for k in range(start, offsets[t + 1]):
                if n_done == th * tw:
                    break
                g = ids[k]
                mx, my, a, b, c, o, r2, det = _load(g, means2d, conics, opac, support)
                if r2 < 0:
                    continue
                f0, f1, f2, f3 = feats[g, 0], feats[g, 1], feats[g, 2], feats[g, 3]
                count, total = 0, one - one
                for y in range(max(rect[g, 2], py0), min(rect[g, 3], py1) + 1):
                    dy = my - coords[y]
                    x0, x1 = _row_span(mx, a, b, c, det, r2, dy, max(rect[g, 0], px0), min(rect[g, 1], px1))
                    for x in range(x0, x1 + 1):
                        ly, lx = y - py0, x - px0
                        if done[ly, lx]:
                            continue
                        dx = mx - coords[x]
                        power = _power(a, b, c, dx, dy, half)
                        if power < power_min:
                            continue
                        alpha = min(alpha_max, o * np.exp(power))
                        if alpha < alpha_min:
                            continue
                        test_t = trans[ly, lx] * (one - alpha)
                        if test_t < t_min:
                            done[ly, lx] = True
                            n_done += 1
                            continue
                        weight = alpha * trans[ly, lx]
                        acc[ly, lx, 0] += f0 * weight
                        acc[ly, lx, 1] += f1 * weight
                        acc[ly, lx, 2] += f2 * weight
                        acc[ly, lx, 3] += f3 * weight
                        trans[ly, lx] = test_t
                        last[ly, lx] = k - start + 1
                        count += 1
                        total += weight
                vis_count[w, g] += count
                vis_weight[w, g] += total
            out_feat[py0 : py1 + 1, px0 : px1 + 1] = acc
            out_t[py0 : py1 + 1, px0 : px1 + 1] = trans
            n_contrib[py0 : py1 + 1, px0 : px1 + 1] = last


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy", fastmath=FASTMATH)
def _backward(means2d, conics, opac, support, feats, rect, offsets, ids, width, height, tile, ntx, n_workers, consts,
              out_t, n_contrib, d_feat, d_t, g_mean, g_conic, g_opac, g_feat):  # fmt: skip
    n_tiles = len(offsets) - 1
    n_ch = N_CHANNELS
    half, power_min, alpha_max, alpha_min, one = consts[0], consts[1], consts[2], consts[3], consts[5]
    coords = np.arange(max(width, height)).astype(feats.dtype)
    for w in numba.prange(n_workers):
        for t in range(w, n_tiles, n_workers):
            px0, py0, px1, py1, th, tw = _tile_box(t, ntx, tile, width, height)
            t_final = out_t[py0 : py1 + 1, px0 : px1 + 1]
            trans = t_final.copy()
            acc = np.zeros((th, tw, n_ch), dtype=feats.dtype)
            contrib = n_contrib[py0 : py1 + 1, px0 : px1 + 1]
            start = offsets[t]
            for k in range(start + contrib.max() - 1, start - 1, -1):
                g = ids[k]
                mx, my, a, b, c, o, r2, det = _load(g, means2d, conics, opac, support)
                if r2 < 0:
                    continue
                gmx = gmy = ga = gb = gc = go = 0.0
                s0 = s1 = s2 = s3 = 0.0
                f0, f1, f2, f3 = feats[g, 0], feats[g, 1], feats[g, 2], feats[g, 3]
                for y in range(max(rect[g, 2], py0), min(rect[g, 3], py1) + 1):
                    dy = my - coords[y]
                    x0, x1 = _row_span(mx, a, b, c, det, r2, dy, max(rect[g, 0], px0), min(rect[g, 1], px1))
                    for x in range(x0, x1 + 1):
                        ly, lx = y - py0, x - px0
                        if k - start >= contrib[ly, lx]:
                            continue
                        dx = mx - coords[x]
                        power = _power(a, b, c, dx, dy, half)
                        if power < power_min:
                            continue
                        gauss = np.exp(power)
                        alpha = min(alpha_max, o * gauss)
                        if alpha < alpha_min:
                            continue
                        inv = one / (one - alpha)
                        t_i = trans[ly, lx] * inv
                        weight = alpha * t_i
                        d0, d1, d2, d3 = d_feat[y, x, 0], d_feat[y, x, 1], d_feat[y, x, 2], d_feat[y, x, 3]
                        s0 += weight * d0
                        s1 += weight * d1
                        s2 += weight * d2
                        s3 += weight * d3
                        e0 = f0 - acc[ly, lx, 0]  # this Gaussian's colour minus what lies behind it
                        e1 = f1 - acc[ly, lx, 1]
                        e2 = f2 - acc[ly, lx, 2]
                        e3 = f3 - acc[ly, lx, 3]
                        d_alpha = e0 * d0 + e1 * d1 + e2 * d2 + e3 * d3
                        acc[ly, lx, 0] += alpha * e0
                        acc[ly, lx, 1] += alpha * e1
                        acc[ly, lx, 2] += alpha * e2
                        acc[ly, lx, 3] += alpha * e3
                        d_alpha = d_alpha * t_i - t_final[ly, lx] * inv * d_t[y, x]
                        trans[ly, lx] = t_i
                        if o * gauss < alpha_max:  # no gradient through the clamp
                            go += gauss * d_alpha
                            d_power = o * gauss * d_alpha
                            gmx -= d_power * (a * dx + b * dy)
                            gmy -= d_power * (b * dx + c * dy)
                            ga -= half * d_power * dx * dx
                            gb -= d_power * dx * dy
                            gc -= half * d_power * dy * dy
                g_mean[w, g, 0] += gmx
                g_mean[w, g, 1] += gmy
                g_conic[w, g, 0] += ga
                g_conic[w, g, 1] += gb
                g_conic[w, g, 2] += gc
                g_opac[w, g] += go
                g_feat[w, g, 0] += s0
                g_feat[w, g, 1] += s1
                g_feat[w, g, 2] += s2
                g_feat[w, g, 3] += s3


def _pixel_rects(means2d: np.ndarray, extents: np.ndarray, valid: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N, 4) int64 inclusive pixel boxes (x0, x1, y0, y1) of the 3-sigma ellipses, clipped to the image;
    empty (x0 > x1) for invalid or off-screen Gaussians."""
    lo = np.ceil(means2d - extents)
    hi = np.floor(means2d + extents)
    rect = np.stack([lo[:, 0], hi[:, 0], lo[:, 1], hi[:, 1]], axis=1)
    rect = np.clip(rect, -1, [width, width - 1, height, height - 1]).astype(np.int64)
    rect[:, 0] = np.maximum(rect[:, 0], 0)
    rect[:, 2] = np.maximum(rect[:, 2], 0)
    rect[~valid] = [1, 0, 1, 0]
    return rect


class _Rasterize(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, opacities, features, rect, order, width, height):
        dev = means2d.device
        if features.shape[1] != N_CHANNELS:
            raise ShapeError(f"the kernels blend {N_CHANNELS} channels (RGB, depth), got {features.shape[1]}")
        arrays = [x.detach().cpu().contiguous().numpy() for x in (means2d, conics, opacities, features)]
        m2, cn, op, ft = arrays
        rect_np, order_np = rect.numpy(), order.numpy()
        ntx, nty = -(-width // TILE), -(-height // TILE)
        offsets, ids = _bin(order_np, rect_np, TILE, ntx, nty)
        n_workers = numba.get_num_threads()
        n = len(m2)
        out_feat = np.zeros((height, width, ft.shape[1]), dtype=ft.dtype)
        out_t = np.ones((height, width), dtype=ft.dtype)
        n_contrib = np.zeros((height, width), dtype=np.int32)
        vis_count = np.zeros((n_workers, n), dtype=np.int64)
        vis_weight = np.zeros((n_workers, n), dtype=np.float64)
        consts = np.array([0.5, POWER_MIN, ALPHA_MAX, ALPHA_MIN, T_MIN, 1.0], dtype=ft.dtype)
        support = np.empty((n, 2), dtype=ft.dtype)
        _prepare(cn, op, consts[3], consts[1], support)
        _forward(m2, cn, op, support, ft, rect_np, offsets, ids, width, height, TILE, ntx, n_workers, consts,
                 out_feat, out_t, n_contrib, vis_count, vis_weight)  # fmt: skip
        ctx.saved = (m2, cn, op, support, ft, rect_np, offsets, ids, width, height, ntx, n_workers, out_t, n_contrib)
        ctx.device = dev
        count = torch.from_numpy(vis_count.sum(0))
        weight = torch.from_numpy(vis_weight.sum(0)).to(features.dtype)
        ctx.mark_non_differentiable(count, weight)
        return torch.from_numpy(out_feat).to(dev), torch.from_numpy(out_t).to(dev), count, weight

    @staticmethod
    def backward(ctx, d_feat, d_t, _d_count, _d_weight):
        m2, cn, op, support, ft, rect_np, offsets, ids, width, height, ntx, n_workers, out_t, n_contrib = ctx.saved
        n, n_ch = ft.shape
        dt = ft.dtype
        g_mean = np.zeros((n_workers, n, 2), dtype=dt)
        g_conic = np.zeros((n_workers, n, 3), dtype=dt)
        g_opac = np.zeros((n_workers, n), dtype=dt)
        g_feat = np.zeros((n_workers, n, n_ch), dtype=dt)
        d_feat = np.ascontiguousarray(d_feat.detach().cpu().numpy(), dtype=dt)
        d_t = np.ascontiguousarray(d_t.detach().cpu().numpy(), dtype=dt)
        consts = np.array([0.5, POWER_MIN, ALPHA_MAX, ALPHA_MIN, T_MIN, 1.0], dtype=dt)
        _backward(m2, cn, op, support, ft, rect_np, offsets, ids, width, height, TILE, ntx, n_workers, consts,
                  out_t, n_contrib, d_feat, d_t, g_mean, g_conic, g_opac, g_feat)  # fmt: skip
        grads = [torch.from_numpy(x.sum(0)).to(ctx.device) for x in (g_mean, g_conic, g_opac, g_feat)]
        return (*grads, None, None, None, None)


@dataclass
class SplatRender:
    """One rendered view.

    rgb: (H, W, 3) colour with the background composited. alpha: (H, W) accumulated opacity 1 - T_final.
    depth: (H, W) alpha-weighted camera depth sum_i z_i alpha_i T_i (``expected_depth`` divides by alpha).
    means2d: (N, 2) projected centres, pixels: call ``means2d.retain_grad()`` before ``backward`` to get
        the screen-space gradient 3DGS densification uses.
    pixels_touched: (N,) int64 pixels each Gaussian contributed to. contribution: (N,) its summed blending
        weight alpha_i T_i over the image (visibility, e.g. for covisibility-based keyframe selection).
    """

    rgb: torch.Tensor
    alpha: torch.Tensor
    depth: torch.Tensor
    means2d: torch.Tensor
    pixels_touched: torch.Tensor
    contribution: torch.Tensor

    def expected_depth(self, eps: float = 1e-6) -> torch.Tensor:
        """(H, W) depth / alpha: the mean depth of what covers each pixel (0 where nothing does)."""
        return self.depth / self.alpha.clamp_min(eps)


def gaussian_colors(colors: torch.Tensor, means: torch.Tensor, viewmat: torch.Tensor) -> torch.Tensor:
    """(N, 3) RGB as given, or (N, K, 3) SH evaluated in the direction from the camera centre to each mean."""
    if colors.dim() == 2:
        return colors
    rot, trans = viewmat[:3, :3], viewmat[:3, 3]
    campos = -rot.T @ trans
    dirs = means - campos
    return sh_to_rgb(colors, dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12))


def check_camera(viewmat: torch.Tensor, K: torch.Tensor, width: int, height: int) -> None:
    if tuple(viewmat.shape) != (4, 4) or tuple(K.shape) != (3, 3):
        raise ShapeError(f"viewmat must be (4, 4) and K (3, 3), got {tuple(viewmat.shape)} and {tuple(K.shape)}")
    if width <= 0 or height <= 0:
        raise ShapeError(f"image size must be positive, got {width} x {height}")


def render_gaussians(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    viewmat: torch.Tensor,
    K: torch.Tensor,
    width: int,
    height: int,
    background: torch.Tensor | None = None,
    near: float = 0.01,
) -> SplatRender:
    """Render N Gaussians (see :class:`~monocap.splat.gaussians.Gaussians` for the arguments' shapes) seen by
    a pinhole camera: viewmat (4, 4) world-to-camera, K (3, 3), ``width`` x ``height`` pixels, ``background``
    (3,) RGB (black when None). Differentiable with respect to every tensor argument, ``viewmat`` included.
    float32 and float64 inputs are both supported; the kernels run in the input's precision."""
    check_gaussians(means, quats, scales, opacities, colors)
    check_camera(viewmat, K, width, height)
    proj = project_gaussians(means, quats, scales, viewmat, K, width, height, near)
    return composite(proj, opacities, gaussian_colors(colors, means, viewmat), width, height, background)


def composite(
    proj: Projected, opacities: torch.Tensor, rgb: torch.Tensor, width: int, height: int, background=None
) -> SplatRender:
    """Blend projected Gaussians with per-Gaussian colours ``rgb`` (N, 3); the kernels' entry point."""
    with torch.no_grad():
        depth_key = torch.where(proj.valid, proj.depths, torch.full_like(proj.depths, torch.inf))
        order = torch.argsort(depth_key, stable=True)[: int(proj.valid.sum())]
        m2, ext = (x.detach().cpu().double().numpy() for x in (proj.means2d, proj.extents))
        rect = torch.from_numpy(_pixel_rects(m2, ext, proj.valid.cpu().numpy(), width, height))
    features = torch.cat([rgb, proj.depths[:, None]], dim=-1)
    feat, trans, count, weight = _Rasterize.apply(
        proj.means2d, proj.conics, opacities.to(rgb.dtype), features, rect, order.cpu(), width, height
    )
    bg = torch.zeros(3, dtype=rgb.dtype) if background is None else background.to(rgb.dtype)
    image = feat[..., :3] + trans[..., None] * bg
    return SplatRender(image, 1 - trans, feat[..., 3], proj.means2d, count, weight)
