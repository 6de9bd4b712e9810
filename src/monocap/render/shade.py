"""The overlay's look: a mesh flat-shaded by how squarely each triangle faces the camera, blended over an image.

A triangle's shade is ``0.35 + 0.65 |cos|``, the cosine between its normal and the ray from the camera to its
centre; the pixel becomes ``(1 - opacity) pixel + opacity shade colour`` (uint8, truncated). ``blend_shaded``
is the fast kernel (numba, only the triangles a pixel shows); ``blend_shaded_reference`` the numpy version
over every triangle that the tests compare it with.
"""

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _blend(patch, face_id, verts, faces, colors, opacity):
    shade = np.full(faces.shape[0], -1.0)
    h, w = face_id.shape
    for y in range(h):
        for x in range(w):
            f = face_id[y, x]
            if f < 0:
                continue
            if shade[f] < 0:
                a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
                e1 = verts[b] - verts[a]
                e2 = verts[c] - verts[a]
                nx = e1[1] * e2[2] - e1[2] * e2[1]
                ny = e1[2] * e2[0] - e1[0] * e2[2]
                nz = e1[0] * e2[1] - e1[1] * e2[0]
                cx = (verts[a, 0] + verts[b, 0] + verts[c, 0]) / 3.0
                cy = (verts[a, 1] + verts[b, 1] + verts[c, 1]) / 3.0
                cz = (verts[a, 2] + verts[b, 2] + verts[c, 2]) / 3.0
                norms = np.sqrt(nx * nx + ny * ny + nz * nz) * np.sqrt(cx * cx + cy * cy + cz * cz)
                shade[f] = 0.35 + 0.65 * abs(nx * cx + ny * cy + nz * cz) / max(norms, 1e-12)
            k = f if colors.shape[0] > 1 else 0
            for ch in range(3):
                value = (1.0 - opacity) * patch[y, x, ch] + opacity * shade[f] * colors[k, ch]
                patch[y, x, ch] = np.uint8(min(max(value, 0.0), 255.0))


def _inputs(patch, face_id, verts_cam, faces, color):
    if patch.dtype != np.uint8 or patch.ndim != 3 or patch.shape[:2] != face_id.shape or patch.shape[2] != 3:
        raise ValueError(f"patch must be (h, w, 3) uint8 matching face_id {face_id.shape}, got {patch.shape}")
    colors = np.asarray(color, dtype=np.float64).reshape(-1, 3)
    if len(colors) not in (1, len(faces)):
        raise ValueError(f"color must be one RGB colour or one per face ({len(faces)}), got {len(colors)}")
    return colors


def blend_shaded(patch: np.ndarray, face_id: np.ndarray, verts_cam: np.ndarray, faces: np.ndarray, color,
                 opacity: float = 0.6) -> None:  # fmt: skip
    """Blend the shaded mesh into ``patch`` (h, w, 3) uint8, in place, where ``face_id`` (h, w) (the
    rasterizer's, -1 empty) shows a triangle. verts_cam (V, 3) metres; faces (F, 3); color: one RGB colour
    (3,) or one per face (F, 3), 0-255."""
    colors = _inputs(patch, face_id, verts_cam, faces, color)
    verts = np.ascontiguousarray(verts_cam, dtype=np.float64)
    _blend(patch, np.ascontiguousarray(face_id), verts, np.ascontiguousarray(faces, np.int64), colors, float(opacity))


def blend_shaded_reference(patch, face_id, verts_cam, faces, color, opacity=0.6) -> None:
    """The numpy reference of :func:`blend_shaded` (every triangle's shade, then the blend)."""
    colors = _inputs(patch, face_id, verts_cam, faces, color)
    tri = np.asarray(verts_cam, dtype=np.float64)[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = tri.mean(axis=1)
    norms = np.linalg.norm(normal, axis=1) * np.linalg.norm(centre, axis=1)
    shade = 0.35 + 0.65 * np.abs((normal * centre).sum(1)) / np.maximum(norms, 1e-12)
    hit = face_id >= 0
    fid = face_id[hit]
    tint = colors[fid] if len(colors) > 1 else colors[0]
    value = (1 - opacity) * patch[hit].astype(np.float64) + opacity * shade[fid, None] * tint
    patch[hit] = value.clip(0, 255).astype(np.uint8)
