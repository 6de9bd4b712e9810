"""The triangle rasterizer (monocap.render.raster) against its per-pixel reference, whole and windowed."""

import numpy as np
import pytest

from monocap.render.raster import projected_window, rasterize, rasterize_reference, silhouette, vertex_normals


def _scene():
    rng = np.random.default_rng(0)
    verts = np.c_[rng.uniform(-1.5, 1.5, (40, 2)), rng.uniform(-0.5, 3, 40)]  # some behind the camera
    faces = rng.integers(0, 40, (40, 3))
    faces[0] = [1, 1, 2]  # degenerate
    faces[1] = [3, 4, 5]
    verts[[3, 4, 5]] = [[10, 10, 2], [11, 10, 2], [10, 11, 2]]  # off screen
    K = np.array([[20.0, 0, 16], [0, 20, 12], [0, 0, 1]])
    return verts, faces, K


def test_rasterizer_matches_reference_including_hard_cases():
    verts, faces, K = _scene()
    fast = rasterize(verts, faces, K, 24, 32)
    slow = rasterize_reference(verts, faces, K, 24, 32)
    np.testing.assert_array_equal(fast[1], slow[1])
    np.testing.assert_allclose(np.where(np.isfinite(fast[0]), fast[0], -1), np.where(np.isfinite(slow[0]), slow[0], -1))
    np.testing.assert_allclose(fast[2], slow[2], atol=1e-12)
    assert (fast[1] >= 0).any()


@pytest.mark.parametrize("window", [(0, 0, 32, 24), (5, 3, 20, 17), (-4, -2, 9, 40), (31, 23, 32, 24)])
def test_a_window_holds_exactly_the_whole_images_pixels(window):
    verts, faces, K = _scene()
    depth, face, bary = rasterize(verts, faces, K, 24, 32)
    wd, wf, wb = rasterize(verts, faces, K, 24, 32, window=window)
    x0, y0 = max(0, window[0]), max(0, window[1])
    x1, y1 = min(32, window[2]), min(24, window[3])
    assert wd.shape == (y1 - y0, x1 - x0)
    np.testing.assert_array_equal(wf, face[y0:y1, x0:x1])
    np.testing.assert_array_equal(wd, depth[y0:y1, x0:x1])
    np.testing.assert_array_equal(wb, bary[y0:y1, x0:x1])
    nd, nf, nb = rasterize(verts, faces, K, 24, 32, window=window, barycentrics=False)
    assert nb is None
    np.testing.assert_array_equal(nf, wf)
    np.testing.assert_array_equal(nd, wd)


def test_projected_window_holds_everything_drawn():
    verts, faces, K = _scene()
    _, face, _ = rasterize(verts, faces, K, 24, 32)
    x0, y0, x1, y1 = projected_window(verts, K, 24, 32)
    ys, xs = np.nonzero(face >= 0)
    assert x0 <= xs.min() and xs.max() < x1 and y0 <= ys.min() and ys.max() < y1
    assert projected_window(verts - [0, 0, 10], K, 24, 32) is None  # all behind the camera
    assert projected_window(verts + [100, 0, 0], K, 24, 32) is None  # all beside the image


def test_vertex_normals_of_a_square_face_the_camera():
    verts = np.array([[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    np.testing.assert_allclose(vertex_normals(verts, faces), np.tile([0, 0, 1.0], (4, 1)))


def test_silhouette_is_the_whole_images_coverage():
    verts, faces, K = _scene()
    _, face, _ = rasterize(verts, faces, K, 24, 32)
    np.testing.assert_array_equal(silhouette(verts, faces, K, 24, 32), face >= 0)
    assert not silhouette(verts - [0, 0, 10], faces, K, 24, 32).any()


@pytest.mark.parametrize("per_face", [False, True])
def test_blend_shaded_matches_its_reference(per_face):
    from monocap.render.shade import blend_shaded, blend_shaded_reference

    verts, faces, K = _scene()
    _, face, _ = rasterize(verts, faces, K, 24, 32)
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    color = rng.uniform(0, 255, (len(faces), 3)) if per_face else (170, 200, 255)
    fast, slow = image.copy(), image.copy()
    blend_shaded(fast, face, verts, faces, color, 0.6)
    blend_shaded_reference(slow, face, verts, faces, color, 0.6)
    assert np.abs(fast.astype(int) - slow).max() <= 1  # the last bit of the shade may truncate either way
    assert (fast == slow).mean() > 0.99
    np.testing.assert_array_equal(fast[face < 0], image[face < 0])  # only drawn pixels change
    assert (fast[face >= 0] != image[face >= 0]).any()
    with pytest.raises(ValueError, match="one per face"):
        blend_shaded(fast, face, verts, faces, np.ones((2, 3)))
