"""A z-buffer triangle rasterizer (numba), independent of the method's splatting.

Convention: OpenCV camera; a pixel (x, y) is sampled at its centre, the integer coordinates (x, y), so a
camera point projects to ``u = fx X / Z + cx``. Triangles with a vertex closer than ``near`` are dropped
(scene geometry is subdivided finely enough that such triangles are behind or beside the camera).
Barycentrics are perspective-correct; depth is the camera-frame Z (metres), ``inf`` where nothing is drawn.

A ``window`` (x0, y0, x1, y1) rasterizes only those pixels, into buffers of the window's size, with the same
values as the whole image has there: a body that covers a tenth of a 720p frame costs a tenth of the memory
and none of the clearing. :func:`projected_window` is the window a mesh's projection covers.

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


@numba.njit(cache=True, parallel=True, nogil=True)
def _rasterize(faces, u, v, inv_z, x_start, y_start, n_bands, with_bary, depth, face_id, bary):
    """Pixels x_start + i, y_start + j of the image into buffers [j, i]. Each band of rows is drawn by one
    thread, over all triangles, so no two threads share a pixel."""
    height, width = depth.shape
    band_height = (height + n_bands - 1) // n_bands
    for band in numba.prange(n_bands):
        row0 = y_start + band * band_height
        row1 = y_start + min(height, band * band_height + band_height) - 1
        for f in range(faces.shape[0]):
            a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
            if inv_z[a] < 0 or inv_z[b] < 0 or inv_z[c] < 0:
                continue
            y0 = max(int(np.ceil(min(v[a], v[b], v[c]))), row0)
            y1 = min(int(np.floor(max(v[a], v[b], v[c]))), row1)
            if y0 > y1:
                continue
            x0 = max(int(np.ceil(min(u[a], u[b], u[c]))), x_start)
            x1 = min(int(np.floor(max(u[a], u[b], u[c]))), x_start + width - 1)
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
                    j, i = y - y_start, x - x_start
                    if z < depth[j, i]:
                        depth[j, i] = z
                        face_id[j, i] = f
                        if with_bary:
                            bary[j, i, 0] = p0 / s
                            bary[j, i, 1] = p1 / s
                            bary[j, i, 2] = p2 / s


def rasterize(
    verts_cam: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    height: int,
    width: int,
    near: float = 0.05,
    window: tuple[int, int, int, int] | None = None,
    barycentrics: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Rasterize triangles given in the camera frame.

    verts_cam: (N, 3) camera-frame vertices, metres. faces: (F, 3) vertex indices. K: (3, 3) intrinsics.
    window: pixels x0 <= x < x1, y0 <= y < y1 of the (height, width) image only (clipped to it); default all.
    Returns depth (h, w) float64 (``inf`` = empty), face_id (h, w) int64 (-1 = empty) and perspective-correct
    barycentrics (h, w, 3) float64 of the visible triangle's vertices (None when ``barycentrics`` is False),
    (h, w) the window's size.
    """
    x0, y0, x1, y1 = (0, 0, width, height) if window is None else window
    x0, y0 = max(0, int(x0)), max(0, int(y0))
    x1, y1 = max(x0, min(width, int(x1))), max(y0, min(height, int(y1)))
    h, w = y1 - y0, x1 - x0
    depth = np.full((h, w), np.inf)
    face_id = np.full((h, w), -1, dtype=np.int64)
    bary = np.zeros((h, w, 3)) if barycentrics else np.zeros((1, 1, 3))
    if h == 0 or w == 0:
        return depth, face_id, bary if barycentrics else None
    verts = np.ascontiguousarray(verts_cam, dtype=np.float64)
    n = len(verts)
    u, v, inv_z = np.empty(n), np.empty(n), np.empty(n)
    _project(verts, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), near, u, v, inv_z)
    n_bands = max(1, min(h, 4 * numba.get_num_threads()))
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    _rasterize(faces, u, v, inv_z, x0, y0, n_bands, barycentrics, depth, face_id, bary)
    return depth, face_id, bary if barycentrics else None


def projected_window(
    verts_cam: np.ndarray, K: np.ndarray, height: int, width: int, near: float = 0.05
) -> tuple[int, int, int, int] | None:
    """The pixel window (x0, y0, x1, y1), clipped to the image, that holds the projection of every vertex in
    front of ``near`` (so every triangle :func:`rasterize` draws); None when none is in front or it misses
    the image. verts_cam: (N, 3) metres."""
    verts = np.asarray(verts_cam, dtype=np.float64)
    front = verts[:, 2] > near
    if not front.any():
        return None
    p = verts[front]
    u = K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]
    v = K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]
    if not (np.isfinite(u).all() and np.isfinite(v).all()):
        return None
    x0, x1 = max(0, int(np.floor(u.min()))), min(width, int(np.ceil(u.max())) + 1)
    y0, y1 = max(0, int(np.floor(v.min()))), min(height, int(np.ceil(v.max())) + 1)
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, y0, x1, y1


def silhouette(verts_cam: np.ndarray, faces: np.ndarray, K: np.ndarray, height: int, width: int) -> np.ndarray:
    """(height, width) bool: the pixels the mesh covers (rasterized in its :func:`projected_window` only)."""
    mask = np.zeros((height, width), bool)
    window = projected_window(verts_cam, K, height, width)
    if window is not None:
        x0, y0, x1, y1 = window
        mask[y0:y1, x0:x1] = rasterize(verts_cam, faces, K, height, width, window=window, barycentrics=False)[1] >= 0
    return mask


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


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 3) area-weighted unit vertex normals of a triangle mesh (vertices (N, 3), faces (F, 3))."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = np.zeros_like(vertices)
    for k in range(3):
        for d in range(3):
            n[:, d] += np.bincount(faces[:, k], weights=fn[:, d], minlength=len(vertices))
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
