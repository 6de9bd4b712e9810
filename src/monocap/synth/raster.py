"""A z-buffer triangle rasterizer (numba) for ground-truth rendering, independent of the method's splatting.

Convention: OpenCV camera; a pixel (x, y) is sampled at its centre, the integer coordinates (x, y), so a
camera point projects to ``u = fx X / Z + cx``. Triangles with a vertex closer than ``near`` are dropped
(scene geometry is subdivided finely enough that such triangles are behind or beside the camera).
Barycentrics are perspective-correct; depth is the camera-frame Z (metres), ``inf`` where nothing is drawn.

``rasterize`` is the fast kernel; ``rasterize_reference`` is a slow, obvious per-pixel loop over triangles
used by the tests to check it.
"""

import numba
import numpy as np


@numba.njit(cache=True)
def _project(verts, fx, fy, cx, cy, near, u, v, inv_z):
    for i in range(verts.shape[0]):
        z = verts[i, 2]
        if z > near:
            inv_z[i] = 1.0 / z
            u[i] = fx * verts[i, 0] * inv_z[i] + cx
            v[i] = fy * verts[i, 1] * inv_z[i] + cy
        else:
            inv_z[i] = -1.0


@numba.njit(cache=True, parallel=True)
def _rasterize(faces, u, v, inv_z, height, width, n_bands, depth, face_id, bary):
    """Each band of rows is drawn by one thread, over all triangles, so no two threads share a pixel."""
    band_height = (height + n_bands - 1) // n_bands
    for band in numba.prange(n_bands):
        row0 = band * band_height
        row1 = min(height, row0 + band_height) - 1
        for f in range(faces.shape[0]):
            a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
            if inv_z[a] < 0 or inv_z[b] < 0 or inv_z[c] < 0:
                continue
            y0 = max(int(np.ceil(min(v[a], v[b], v[c]))), row0)
            y1 = min(int(np.floor(max(v[a], v[b], v[c]))), row1)
            if y0 > y1:
                continue
            x0 = max(int(np.ceil(min(u[a], u[b], u[c]))), 0)
            x1 = min(int(np.floor(max(u[a], u[b], u[c]))), width - 1)
            if x0 > x1:
                continue
            area = (u[b] - u[a]) * (v[c] - v[a]) - (v[b] - v[a]) * (u[c] - u[a])
            if abs(area) < 1e-12:
                continue
            inv_area = 1.0 / area
            for y in range(y0, y1 + 1):
                for x in range(x0, x1 + 1):
                    w0 = ((u[b] - x) * (v[c] - y) - (v[b] - y) * (u[c] - x)) * inv_area
                    w1 = ((u[c] - x) * (v[a] - y) - (v[c] - y) * (u[a] - x)) * inv_area
                    w2 = 1.0 - w0 - w1
                    if w0 < 0 or w1 < 0 or w2 < 0:
                        continue
                    p0 = w0 * inv_z[a]
                    p1 = w1 * inv_z[b]
                    p2 = w2 * inv_z[c]
                    s = p0 + p1 + p2
                    z = 1.0 / s
                    if z < depth[y, x]:
                        depth[y, x] = z
                        face_id[y, x] = f
                        bary[y, x, 0] = p0 / s
                        bary[y, x, 1] = p1 / s
                        bary[y, x, 2] = p2 / s


def rasterize(
    verts_cam: np.ndarray, faces: np.ndarray, K: np.ndarray, height: int, width: int, near: float = 0.05
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rasterize triangles given in the camera frame.

    verts_cam: (N, 3) camera-frame vertices, metres. faces: (F, 3) vertex indices. K: (3, 3) intrinsics.
    Returns depth (H, W) float64 (``inf`` = empty), face_id (H, W) int64 (-1 = empty) and perspective-correct
    barycentrics (H, W, 3) float64 of the visible triangle's vertices.
    """
    depth = np.full((height, width), np.inf)
    face_id = np.full((height, width), -1, dtype=np.int64)
    bary = np.zeros((height, width, 3))
    verts = np.ascontiguousarray(verts_cam, dtype=np.float64)
    n = len(verts)
    u, v, inv_z = np.empty(n), np.empty(n), np.empty(n)
    _project(verts, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), near, u, v, inv_z)
    n_bands = max(1, min(height, 4 * numba.get_num_threads()))
    _rasterize(np.ascontiguousarray(faces, dtype=np.int64), u, v, inv_z, height, width, n_bands, depth, face_id, bary)
    return depth, face_id, bary


def rasterize_reference(verts_cam, faces, K, height, width, near=0.05):
    """Slow reference: for every pixel, every triangle, solve for barycentrics with numpy; same outputs."""
    depth = np.full((height, width), np.inf)
    face_id = np.full((height, width), -1, dtype=np.int64)
    bary = np.zeros((height, width, 3))
    for f, tri in enumerate(faces):
        p = verts_cam[tri]
        if np.any(p[:, 2] <= near):
            continue
        uv = (K[:2, :2] @ (p[:, :2] / p[:, 2:]).T).T + K[:2, 2]
        m = np.array([[uv[0, 0] - uv[2, 0], uv[1, 0] - uv[2, 0]], [uv[0, 1] - uv[2, 1], uv[1, 1] - uv[2, 1]]])
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        for y in range(height):
            for x in range(width):
                l01 = np.linalg.solve(m, np.array([x - uv[2, 0], y - uv[2, 1]]))
                w = np.array([l01[0], l01[1], 1 - l01.sum()])
                if np.any(w < 0):
                    continue
                persp = w / p[:, 2]
                z = 1.0 / persp.sum()
                if z < depth[y, x]:
                    depth[y, x], face_id[y, x], bary[y, x] = z, f, persp * z
    return depth, face_id, bary
