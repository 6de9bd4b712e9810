"""The report's 3D view (`monocap.export.view`, `monocap view`), loaded in headless Chromium (SwiftShader WebGL)
over the DevTools protocol: no console errors, a drawn canvas, the body in the camera's view over the person's
mask, scrubbing that moves the pose, and the Gaussian scene."""

import json
import shutil

import cv2
import numpy as np
import pytest
import torch

from monocap.evaluate.browser import Browser
from monocap.export.view import BEGIN, END, refresh_view, skeleton_parents, splat_bytes
from monocap.render.raster import silhouette
from monocap.types import Detections, Motion

BACKDROP = np.array([0x23, 0x27, 0x2E])


@pytest.fixture(scope="module")
def run_dir(smoke, tmp_path_factory):
    from monocap.pipeline import FitOptions, RunConfig, run_video

    out = tmp_path_factory.mktemp("view") / "run"
    config = RunConfig(fit=FitOptions(save_vertices=True), skip=frozenset({"overlay"}), camera="static")
    run_video(smoke[0] / "walk_static" / "frames.mp4", out, config)
    return out


@pytest.fixture(scope="module")
def browser():
    with Browser(1200, 900) as b:
        yield b


def _open(browser, page):
    browser.console.clear()
    browser.requests.clear()
    seconds = browser.open(page)
    browser.wait_for("document.querySelector('section.monocap-view').dataset.ready", timeout=120)
    return seconds


def _canvas(browser) -> np.ndarray:
    """The canvas as drawn, RGB, at its CSS size."""
    browser.evaluate("monocapView.canvas.scrollIntoView()")
    x, y, w, h = browser.evaluate(
        "(() => { const c = monocapView.canvas, r = c.getBoundingClientRect(); return [r.x + scrollX + "
        "c.clientLeft, r.y + scrollY + c.clientTop, c.clientWidth, c.clientHeight]; })()"  # inside its border
    )
    png = browser.screenshot(clip=(round(x), round(y), round(w), round(h)))
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def _body_in_camera_view(browser, frame: int, size) -> np.ndarray:
    """The pixels the body covers in the video camera's view of ``frame`` (nothing else drawn), at the video's
    ``size`` (W, H)."""
    browser.evaluate("monocapView.setCameraView(true)")
    for layer in ("frame", "ground", "camera", "skeleton"):
        browser.evaluate(f"monocapView.setVisible('{layer}', false)")
    browser.evaluate(f"monocapView.setFrame({frame})")
    shot = _canvas(browser)
    body = np.abs(shot.astype(int) - BACKDROP).sum(axis=2) > 40
    return cv2.resize(body.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_the_view_loads_draws_and_lies_over_the_person(run_dir, browser):
    page = run_dir / "report.html"
    text = page.read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1 and "http" not in text.split(BEGIN)[0]
    _open(browser, page)
    shot = _canvas(browser)  # the orbiting view: ground, body, camera
    assert shot.shape[0] > 100 and shot.reshape(-1, 3).std(axis=0).max() > 10
    det = Detections.load(run_dir / "detections")
    motion = Motion.load(run_dir / "motion")
    (w, h), overlaps = det.image_size, []
    for t in (0, 20):
        body = _body_in_camera_view(browser, t, (w, h))
        assert body.sum() > 500, f"frame {t}: the body is not drawn in the camera view"
        # where monocap's own rasterizer puts the fitted mesh (the GLB's 4-influence skinning, the canvas
        # resampled to the video's size: edges differ by a pixel)
        ours = silhouette(motion.vertices_cam[t], motion.faces, motion.K, h, w)
        assert _iou(body, ours) > 0.85, (t, _iou(body, ours))  # measured 0.91-0.94
        # and over the person's mask in the input frame, as well as the fit itself lies there
        mask = np.asarray(det.masks[t]) > 0
        inside = (body & mask).sum() / body.sum()
        assert inside > 0.75 and _iou(body, mask) > 0.6, (t, inside, _iou(body, mask))  # measured 0.87-0.90, 0.71-0.79
        assert abs(_iou(body, mask) - _iou(ours, mask)) < 0.05
        overlaps.append(body)
    assert (overlaps[0] ^ overlaps[1]).sum() > 0.2 * overlaps[0].sum()  # scrubbing moves the pose
    assert browser.evaluate("monocapView.frame") == 20
    assert browser.evaluate("document.querySelector('input.v3-scrub').value") == "20"
    assert browser.evaluate("document.querySelector('img.v3-frame').src").startswith("data:image/jpeg;base64,")
    errors = [m for m in browser.console if m.startswith(("console.error", "uncaught", "log.error"))]
    assert not errors, errors
    # offline: the page asked for nothing but itself and its inlined data
    assert browser.requests and all(u.startswith(("file:", "data:", "blob:")) for u in browser.requests), {
        u[:60] for u in browser.requests
    }


def test_the_scene_splats_are_drawn_and_monocap_view_refreshes_the_page(run_dir, browser, tmp_path):
    from monocap.cli import main
    from monocap.splat import Gaussians
    from monocap.splat.ply import save_ply
    from monocap.types import Camera

    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    # a wall of coloured Gaussians 4 m in front of the camera, behind the person
    camera = Camera.load(run / "camera")
    R, t = camera.rotation[0], camera.translation[0]
    u, v = np.meshgrid(np.linspace(-2.5, 2.5, 60), np.linspace(-2, 2, 50))
    cam_points = np.stack([u.ravel(), v.ravel(), np.full(u.size, 4.0)], axis=1)
    world = (cam_points - t) @ R  # x_world = R^T (x_cam - t)
    n = len(world)
    colors = np.stack([np.linspace(0, 1, n), np.full(n, 0.8), np.linspace(1, 0, n)], axis=1)
    f32 = torch.float32
    scene = Gaussians(torch.tensor(world, dtype=f32), torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
                      torch.full((n, 3), 0.05), torch.full((n,), 0.95), torch.tensor(colors, dtype=f32))  # fmt: skip
    save_ply(scene, run / "scene.ply")
    assert main(["view", str(run)]) == 0
    page = run / "report.html"
    assert page.read_text().count(BEGIN) == 1  # the view replaced, not added
    _open(browser, page)
    browser.evaluate("monocapView.setCameraView(true)")
    for layer in ("frame", "ground", "camera", "body"):
        browser.evaluate(f"monocapView.setVisible('{layer}', false)")
    browser.evaluate("new Promise(r => setTimeout(r, 1500))")  # the splats' sort, then a frame
    with_scene = _canvas(browser)
    browser.evaluate("monocapView.setVisible('scene', false)")
    browser.evaluate("new Promise(r => setTimeout(r, 300))")
    without = _canvas(browser)
    drawn = np.abs(with_scene.astype(int) - without.astype(int)).sum(axis=2) > 40
    assert drawn.mean() > 0.3, drawn.mean()  # the wall fills most of the view
    errors = [m for m in browser.console if m.startswith(("console.error", "uncaught", "log.error"))]
    assert not errors, errors

    # without a report: view.html; not a run folder: a clear error
    (run / "report.html").unlink()
    assert refresh_view(run) == run / "view.html" and BEGIN in (run / "view.html").read_text()
    assert main(["view", str(tmp_path)]) == 1


def test_splat_bytes_and_the_skeleton_parents():
    from monocap.splat import Gaussians

    n = 10
    g = Gaussians(torch.arange(n * 3, dtype=torch.float32).reshape(n, 3), torch.tensor([[0.0, 1, 0, 0]]).repeat(n, 1),
                  torch.full((n, 3), 0.1), torch.linspace(0, 1, n), torch.zeros(n, 1, 3))  # fmt: skip
    raw, total = splat_bytes(g, limit=4)
    assert total == n and len(raw) == 4 * 32
    rec = np.frombuffer(raw, dtype=[("p", "<f4", 3), ("s", "<f4", 3), ("c", "u1", 4), ("q", "u1", 4)])
    assert np.isin(rec["p"][:, 0], g.means[:, 0].numpy()).all() and np.allclose(rec["s"], 0.1)
    assert (rec["c"][:, :3] == 128).all()  # SH band 0 of zero: grey 0.5
    assert (rec["q"] == [128, 255, 128, 128]).all()
    assert skeleton_parents(["pelvis", "left_hip", "left_knee", "nose"]) == [-1, 0, 1, -1]


def test_the_view_data_says_what_it_keeps(run_dir, anny_body, monkeypatch):
    import base64

    from monocap.export import view

    data, notes = view.view_data(run_dir)
    assert data["frames"] == 30 and len(data["images"]["jpeg"]) == 30 and data["glb"] and data["scene"] is None
    assert len(data["people"]) == 1 and len(data["people"][0]["joints"]) == 30 * len(data["parents"]) * 3
    assert len(data["camera"]["positions"]) == 1 and notes == []  # a still camera: one pose
    assert base64.b64decode(data["glb"]) == (run_dir / "motion.glb").read_bytes()
    # the run's report took its images from the frames its detector decoded: the same as decoding them again
    embedded = view.read_view_data((run_dir / "report.html").read_text())
    assert embedded["images"] == data["images"]
    json.dumps(data)
    # a long clip: every k-th frame, its GLB exported again from the subsampled motion, the images evenly spaced
    monkeypatch.setattr(view, "MAX_FRAMES", 10)
    monkeypatch.setattr(view, "MAX_IMAGES", 4)
    data, notes = view.view_data(run_dir, anny_body)
    assert data["frames"] == 10 and data["fps"] == 10 and data["images"]["frames"] == [0, 3, 6, 9]
    assert len(data["people"][0]["joints"]) == 10 * len(data["parents"]) * 3
    glb = base64.b64decode(data["glb"])
    assert glb[:4] == b"glTF" and glb != (run_dir / "motion.glb").read_bytes()
    gltf = json.loads(glb[20 : 20 + int.from_bytes(glb[12:16], "little")])
    times = gltf["accessors"][gltf["animations"][0]["samplers"][0]["input"]]
    assert times["count"] == 10 and times["max"] == [pytest.approx(0.9)]  # 10 frames at 10 frames/s
    assert notes == [
        "one frame in 3 of the 30 in the 3D view",
        "4 of the 10 frames' images kept (the nearest is shown)",
    ]
    # the images handed over (as the run's detector makes them) are used as they are
    given = {f: f"img{f}" for f in range(0, 30, 3)}
    data, _ = view.view_data(run_dir, anny_body, given)
    assert data["images"]["jpeg"] == ["img0", "img9", "img18", "img27"]
    data, notes = view.view_data(run_dir)  # no body model: the skeleton only, and it says so
    assert data["glb"] is None and "the skeleton only" in notes[0]


def test_the_committed_bundles_are_what_the_pinned_build_gives(tmp_path):
    """src/monocap/data/viewer/*.js are built from viewer/ with the npm versions of its package-lock.json."""
    import subprocess
    from pathlib import Path

    from monocap.paths import packaged

    viewer = Path(__file__).resolve().parents[1] / "viewer"
    assert (viewer / "node_modules" / ".package-lock.json").is_file(), "run `make tools` (npm ci in viewer/)"
    build = subprocess.run(["node", "build.mjs", str(tmp_path)], cwd=viewer, capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    for name in ("view.js", "splats.js"):
        assert (tmp_path / name).read_bytes() == (packaged("viewer") / name).read_bytes(), f"{name}: `make viewer`"
