"""Ground-truth rendering: triangle meshes with per-vertex colours, optional image textures, Lambertian +
ambient shading, supersampling anti-aliasing, and post effects (sensor noise, mild motion blur).

Colour is supersampled by a factor ``s`` (default 2): the ``s x s`` high-resolution samples of a pixel are
averaged. Labels and depth come from a second, native-resolution pass sampled exactly at pixel centres, so
the ground truth is not blurred.
"""

from dataclasses import dataclass

import numba
import numpy as np

from monocap.render.raster import rasterize


@dataclass(frozen=True)
class Mesh:
    """Triangles in the world frame.

    vertices: (N, 3) metres. faces: (F, 3) int64. colors: (N, 3) albedo in [0, 1] (multiplies the texture).
    normals: (N, 3) unit vertex normals. uv: (N, 2) texture coordinates in [0, 1] (repeat outside), or zeros.
    face_texture: (F,) index into the texture list, -1 for none. face_label: (F,) int8: 0 scene, 1 person.
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    face_texture: np.ndarray
    face_label: np.ndarray


def concat_meshes(meshes: list[Mesh]) -> Mesh:
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return Mesh(
        vertices=np.concatenate([m.vertices for m in meshes]),
        faces=np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)]),
        colors=np.concatenate([m.colors for m in meshes]),
        normals=np.concatenate([m.normals for m in meshes]),
        uv=np.concatenate([m.uv for m in meshes]),
        face_texture=np.concatenate([m.face_texture for m in meshes]),
        face_label=np.concatenate([m.face_label for m in meshes]),
    )


@numba.njit(cache=True, parallel=True)
def _shade(face_id, bary, faces, colors, normals, uv, face_texture, textures, tex_shapes, light, ambient, out):
    h, w = face_id.shape
    for y in numba.prange(h):
        for x in range(w):
            f = face_id[y, x]
            if f < 0:
                continue
            a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
            b0, b1, b2 = bary[y, x, 0], bary[y, x, 1], bary[y, x, 2]
            nx = b0 * normals[a, 0] + b1 * normals[b, 0] + b2 * normals[c, 0]
            ny = b0 * normals[a, 1] + b1 * normals[b, 1] + b2 * normals[c, 1]
            nz = b0 * normals[a, 2] + b1 * normals[b, 2] + b2 * normals[c, 2]
            norm = np.sqrt(nx * nx + ny * ny + nz * nz) + 1e-12
            # Camera-frame normals: the camera looks along +Z, so a visible surface has n_z < 0.
            if nz > 0:
                nx, ny, nz = -nx, -ny, -nz
            lam = (nx * light[0] + ny * light[1] + nz * light[2]) / norm
            shade = ambient + (1.0 - ambient) * max(lam, 0.0)
            t = face_texture[f]
            if t >= 0:
                th, tw = tex_shapes[t, 0], tex_shapes[t, 1]
                tu = b0 * uv[a, 0] + b1 * uv[b, 0] + b2 * uv[c, 0]
                tv = b0 * uv[a, 1] + b1 * uv[b, 1] + b2 * uv[c, 1]
                px = (tu - np.floor(tu)) * (tw - 1)
                py = (tv - np.floor(tv)) * (th - 1)
                ix, iy = int(px), int(py)
                fx, fy = px - ix, py - iy
                ix1, iy1 = min(ix + 1, tw - 1), min(iy + 1, th - 1)
                w00, w01, w10, w11 = (1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy
            for ch in range(3):
                albedo = b0 * colors[a, ch] + b1 * colors[b, ch] + b2 * colors[c, ch]
                if t >= 0:
                    albedo *= (
                        w00 * textures[t, iy, ix, ch]
                        + w01 * textures[t, iy, ix1, ch]
                        + w10 * textures[t, iy1, ix, ch]
                        + w11 * textures[t, iy1, ix1, ch]
                    )
                out[y, x, ch] = albedo * shade


@dataclass(frozen=True)
class Frame:
    """One rendered frame. rgb: (H, W, 3) float32 in [0, 1]; depth: (H, W) camera Z in metres (inf = empty);
    label: (H, W) int8, -1 empty, else the face label (0 scene, 1 person) at the pixel centre."""

    rgb: np.ndarray
    depth: np.ndarray
    label: np.ndarray


def pack_textures(textures: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Stack (h, w, 3) float textures into one padded (T, H, W, 3) array plus their (T, 2) sizes."""
    if not textures:
        return np.ones((1, 1, 1, 3), dtype=np.float32), np.ones((1, 2), dtype=np.int64)
    hmax, wmax = max(t.shape[0] for t in textures), max(t.shape[1] for t in textures)
    packed = np.ones((len(textures), hmax, wmax, 3), dtype=np.float32)
    for i, t in enumerate(textures):
        packed[i, : t.shape[0], : t.shape[1]] = t
    return packed, np.array([t.shape[:2] for t in textures], dtype=np.int64)


def render(
    mesh: Mesh,
    packed_textures: tuple[np.ndarray, np.ndarray],
    K: np.ndarray,
    world_to_cam: np.ndarray,
    size: tuple[int, int],
    light_world: np.ndarray,
    ambient: float = 0.4,
    supersample: int = 2,
    background: tuple[float, float, float] = (0.5, 0.5, 0.5),
) -> Frame:
    """Render ``mesh`` seen by a camera (K, 4x4 world_to_cam) at ``size`` = (width, height).
    ``light_world``: (3,) direction toward a directional light, world frame."""
    import cv2

    if supersample < 1:
        raise ValueError("supersample must be a positive integer")
    width, height = size
    s = supersample
    r, t = world_to_cam[:3, :3], world_to_cam[:3, 3]
    verts_cam = mesh.vertices @ r.T + t
    normals_cam = mesh.normals @ r.T
    # High-resolution pixel i covers low-resolution coordinate (i - (s - 1) / 2) / s.
    k_hi = K.astype(np.float64).copy()
    k_hi[:2] *= s
    k_hi[0, 2] += (s - 1) / 2
    k_hi[1, 2] += (s - 1) / 2
    depth_hi, face_hi, bary_hi = rasterize(verts_cam, mesh.faces, k_hi, height * s, width * s)
    rgb_hi = np.empty((height * s, width * s, 3), dtype=np.float32)
    rgb_hi[:] = background
    textures, shapes = packed_textures
    light_cam = r @ (light_world / np.linalg.norm(light_world))
    _shade(
        face_hi, bary_hi, mesh.faces, mesh.colors, normals_cam, mesh.uv, mesh.face_texture, textures, shapes,
        light_cam, ambient, rgb_hi,
    )  # fmt: skip
    if s > 1:
        rgb = cv2.resize(rgb_hi, (width, height), interpolation=cv2.INTER_AREA)
        depth, face, _ = rasterize(verts_cam, mesh.faces, K, height, width)
    else:
        rgb, depth, face = rgb_hi, depth_hi, face_hi
    label = np.where(face >= 0, mesh.face_label[np.maximum(face, 0)], -1).astype(np.int8)
    return Frame(rgb=np.clip(rgb, 0, 1), depth=depth, label=label)


def render_depth_label(
    mesh: Mesh, K: np.ndarray, world_to_cam: np.ndarray, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) and label (H, W) at native resolution, without shading (for masks and scene depth)."""
    width, height = size
    verts_cam = mesh.vertices @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    depth, face, _ = rasterize(verts_cam, mesh.faces, K, height, width)
    label = np.where(face >= 0, mesh.face_label[np.maximum(face, 0)], -1).astype(np.int8)
    return depth, label


def add_sensor_noise(rgb: np.ndarray, rng: np.random.Generator, read: float = 0.01, shot: float = 0.02) -> np.ndarray:
    """Gaussian read noise plus signal-dependent shot noise, on a [0, 1] image."""
    rgb = rgb.astype(np.float32)
    sigma = np.sqrt(np.float32(read**2) + np.float32(shot**2) * rgb)
    return np.clip(rgb + sigma * rng.standard_normal(rgb.shape, dtype=np.float32), 0, 1)


def motion_blur(rgb: np.ndarray, shift: tuple[float, float]) -> np.ndarray:
    """Mild linear blur along the image motion ``shift`` (pixels over the exposure), at most 6 px long."""
    import cv2

    dx, dy = shift
    length = min(float(np.hypot(dx, dy)), 6.0)
    if length < 1.0:
        return rgb
    n = int(np.ceil(length)) * 2 + 1
    kernel = np.zeros((n, n), np.float32)
    c = n // 2
    direction = np.array([dx, dy]) / max(np.hypot(dx, dy), 1e-9)
    for a in np.linspace(-length / 2, length / 2, 4 * n):
        kernel[round(c + a * direction[1]), round(c + a * direction[0])] += 1
    kernel /= kernel.sum()
    return cv2.filter2D(rgb.astype(np.float32), -1, kernel, borderType=cv2.BORDER_REFLECT)
