import json

import numpy as np
import pytest

from monocap.synth.cameras import intrinsics_from_fov, look_at
from monocap.synth.render import render
from monocap.synth.scene import box, make_room, quad
from monocap.synth.suites import SUITES, render_suite, suite_specs
from monocap.types import Camera, Detections
from monocap.video import open_video


def _load(folder):
    gt = np.load(folder / "gt.npz")
    masks = np.load(folder / "masks.npz")
    return gt, masks


def test_render_of_a_known_plane():
    """A fronto-parallel textured-free quad at 2 m fills the expected pixels at the expected depth."""
    size = (64, 48)
    K = intrinsics_from_fov(60, size)
    wall = quad([-0.5, 0.5, 2.0], [1.0, 0, 0], [0, -1.0, 0], (0.8, 0.2, 0.2))  # x in [-0.5, 0.5], y in [-0.5, 0.5]
    from monocap.synth.render import pack_textures

    frame = render(wall, pack_textures([]), K, np.eye(4), size, np.array([0, 0, -1.0]), supersample=2)
    inside = frame.label == 0
    fx = K[0, 0]
    expected_w = fx * 1.0 / 2.0
    cols = inside.any(axis=0).sum()
    assert abs(cols - expected_w) <= 2
    assert np.allclose(frame.depth[inside], 2.0)
    centre = frame.rgb[24, 32]
    assert centre[0] > 0.5 and centre[1] < 0.3  # Lambertian, light head-on: the albedo itself


def test_smoke_suite_files_and_timing(smoke):
    folder, report = smoke
    assert set(report["sequences"]) == {s.name for s in suite_specs("smoke")}
    assert (folder / "contact_sheet.png").is_file() and (folder / "suite.json").is_file()
    for name in report["sequences"]:
        seq = folder / name
        for f in ("frames.mp4", "gt.npz", "masks.npz", "depth.npz", "background.npz", "sequence.json"):
            assert (seq / f).is_file(), f
        video = open_video(seq / "frames.mp4")
        assert (video.num_frames, video.width, video.height) == (30, 320, 240)
        Detections.load(seq / "detections_gt")
        noisy = Detections.load(seq / "detections_noisy")
        assert noisy.keypoints.shape == (30, 23, 3)
        assert Camera.load(seq / "camera").num_frames == 30
    assert not list(folder.glob(".*partial"))


def test_joints_project_to_keypoints(smoke):
    folder, report = smoke
    for name in report["sequences"]:
        gt, _ = _load(folder / name)
        names = list(gt["joint_names"])
        kp_world = gt["joints_world"][:, : len(gt["keypoint_names"])]
        w2c = gt["world_to_cam"]
        cam = np.einsum("tij,tkj->tki", w2c[:, :3, :3], kp_world) + w2c[:, None, :3, 3]
        np.testing.assert_allclose(cam, gt["joints_cam"][:, : len(gt["keypoint_names"])], atol=1e-9)
        uv = cam[..., :2] / cam[..., 2:] * np.diag(gt["K"])[:2] + gt["K"][:2, 2]
        assert np.abs(uv - gt["keypoints2d"][..., :2]).max() < 0.5
        assert names[:17] == list(gt["keypoint_names"][:17]) and "left_shoulder" in names


def test_visible_torso_keypoints_fall_on_the_rendered_person(smoke):
    """Rendering and projection agree: visible shoulders and hips lie inside the visible person mask."""
    folder, report = smoke
    for name in report["sequences"]:
        gt, masks = _load(folder / name)
        kp = gt["keypoints2d"]
        hits, total = 0, 0
        for k in (5, 6, 11, 12):
            vis = kp[:, k, 2] > 0
            x = np.round(kp[vis, k, 0]).astype(int)
            y = np.round(kp[vis, k, 1]).astype(int)
            hits += masks["amodal"][np.nonzero(vis)[0], y, x].sum()
            total += vis.sum()
        assert total > 0 and hits / total > 0.95


def test_masks_agree_with_depth(smoke):
    folder, report = smoke
    for name in report["sequences"]:
        seq = folder / name
        _, masks = _load(seq)
        depth = np.load(seq / "depth.npz")["depth_mm"].astype(float)
        bg = np.load(seq / "background.npz")["depth_mm"].astype(float)
        bg = np.broadcast_to(bg, depth.shape)
        vis, occ, amodal = masks["visible"], masks["occlusion"], masks["amodal"]
        assert vis.any() and not (vis & ~amodal).any()
        np.testing.assert_array_equal(occ, amodal & ~vis)
        # The person is in front of the scene where visible; the scene is what is seen where occluded.
        assert (depth[vis] <= bg[vis] + 1).mean() > 0.99
        if occ.any():
            assert (np.abs(depth[occ] - bg[occ]) <= 1).mean() > 0.99
        summary = json.loads((seq / "sequence.json").read_text())
        if "pillar" in summary["occluders"]:
            assert occ.any()


def test_person_stays_in_view(smoke):
    folder, report = smoke
    for name in report["sequences"]:
        gt, _ = _load(folder / name)
        w, h = gt["image_size"]
        uv = gt["keypoints2d"][..., :2]
        inside = (uv[..., 0] >= 0) & (uv[..., 0] < w) & (uv[..., 1] >= 0) & (uv[..., 1] < h)
        assert inside.all(axis=1).mean() >= 0.98


def test_same_seed_same_output(smoke, tmp_path):
    """The ground truth and the rendered frames (lossless PNGs) repeat exactly for a seed. (The H.264 bitstream
    is not compared: libx264 was seen to vary between runs on identical input on this machine.)"""
    import dataclasses

    import cv2

    folder, _ = smoke
    spec = suite_specs("smoke", 0)[0]
    again = render_suite("smoke", 0, tmp_path / "a", specs=[dataclasses.replace(spec, save_png=True)], progress=False)
    assert (
        again["sequences"][spec.name]["phenotype"]
        == json.loads((folder / spec.name / "sequence.json").read_text())["phenotype"]
    )
    a, b = np.load(folder / spec.name / "gt.npz"), np.load(tmp_path / "a" / "smoke" / spec.name / "gt.npz")
    for key in a.files:
        np.testing.assert_array_equal(a[key], b[key])
    short = dataclasses.replace(spec, save_png=True, frames=8)
    frames = []
    for run in ("b", "c"):
        render_suite("smoke", 0, tmp_path / run, specs=[short], progress=False)
        pngs = sorted((tmp_path / run / "smoke" / spec.name / "frames").glob("*.png"))
        frames.append([cv2.imread(str(p)) for p in pngs])
    assert len(frames[0]) == 8
    assert all(np.array_equal(x, y) for x, y in zip(*frames, strict=True))
    assert suite_specs("smoke", 1)[0].seed != spec.seed


def test_suites_are_complete():
    for name in SUITES[1:4]:
        specs = suite_specs(name, 0)
        assert len(specs) >= 6 and all((s.width, s.height) == (640, 480) for s in specs)
        assert all(s.frames >= 150 for s in specs if not s.name.endswith("_run"))  # the one run clip: 1.4 s
    assert {s.camera for s in suite_specs("moving")} >= {"shake", "pan", "orbit", "walk"}
    assert all(s.occluder for s in suite_specs("occlusion"))
    with pytest.raises(ValueError, match="unknown suite"):
        suite_specs("nope")


def test_room_geometry_helpers():
    b = box([0, 0, 0], [1.0, 2.0, 0.5], (1, 1, 1))
    assert np.isclose(b.vertices[:, 1].max(), 2.0) and np.isclose(b.vertices[:, 1].min(), 0.0)
    rng = np.random.default_rng(0)
    scene = make_room(rng, (-1, 1, -1, 1), np.array([0, 1.5, -4.0]), occluder="table")
    assert scene.occluders == ("table",) and len(scene.textures) >= 5
    m = look_at(np.array([0, 1.5, -4.0]), np.array([0, 1.0, 0.0]))
    assert np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3))
    assert (m[:3, :3] @ np.array([0, 1.0, 0]) + m[:3, 3])[2] > 0  # the target is in front


def test_people_look_dressed_and_differ(anny_body):
    from monocap.synth.person import sample_person

    labels = anny_body.vertex_bone_labels()
    thigh = np.array([lab.startswith("upperleg") for lab in labels])
    face = np.array([lab == "head" for lab in labels])
    foot = np.array([lab.startswith("foot") for lab in labels])
    people = [sample_person(anny_body, np.random.default_rng(s)) for s in range(6)]
    for p in people:
        assert 0 <= p.shape.min() and p.shape.max() <= 1 and 0.45 <= p.shape[1] <= 1.0  # teens to elders
        trousers = np.median(p.colors[thigh], axis=0)
        assert not np.allclose(trousers, np.median(p.colors[face], axis=0), atol=0.05)
        assert np.allclose(p.colors[foot], p.colors[foot][0])  # shoes are one colour
    shirts = np.array([np.median(p.colors[~thigh & ~face & ~foot], axis=0) for p in people])
    assert np.ptp(shirts, axis=0).max() > 0.2


def test_a_suite_of_an_older_noise_version_gets_its_noisy_detections_simulated_again(smoke, tmp_path):
    """ensure_suite keeps the rendering and simulates only the noisy detections again, from each sequence's own
    stream (the same as when rendered), when the simulated detector changed."""
    import json
    import shutil

    from monocap.synth.sequence import NOISE_VERSION
    from monocap.synth.suites import ensure_suite
    from monocap.types import Detections

    shutil.copytree(smoke[0], tmp_path / "smoke")
    summary = tmp_path / "smoke" / "suite.json"
    fresh = Detections.load(tmp_path / "smoke" / "walk_static" / "detections_noisy").keypoints
    report = json.loads(summary.read_text())
    assert report["noise_version"] == NOISE_VERSION
    report["noise_version"] = NOISE_VERSION - 1
    summary.write_text(json.dumps(report))
    stale = Detections.load(tmp_path / "smoke" / "walk_static" / "detections_noisy")
    Detections(np.zeros_like(fresh), stale.layout, stale.image_size, stale.fps, stale.frame_indices).save(
        tmp_path / "smoke" / "walk_static" / "detections_noisy"
    )
    frames = (tmp_path / "smoke" / "walk_static" / "frames.mp4").stat().st_mtime_ns
    assert ensure_suite("smoke", 0, tmp_path)["noise_version"] == NOISE_VERSION
    np.testing.assert_array_equal(
        Detections.load(tmp_path / "smoke" / "walk_static" / "detections_noisy").keypoints, fresh
    )
    assert (tmp_path / "smoke" / "walk_static" / "frames.mp4").stat().st_mtime_ns == frames  # not rendered again
    assert json.loads(summary.read_text())["noise_version"] == NOISE_VERSION


def test_hard_pose_sequences_come_from_the_score_clips_and_sit_on_the_floor(anny_body):
    """The suites' hard-pose sequences: the sitting span of 001_08 sits on a playground frame in the clip (feet
    in the air, 0.5-1.3 m up); re-grounded on its own, the lowest foot touches the floor."""
    from dataclasses import replace

    from monocap.mocap.retarget import foot_heights
    from monocap.synth.sequence import motion_for
    from monocap.synth.suites import HARD_POSE_GROUP, suite_groups

    specs = {s.name: s for s in suite_specs("static", 0)}
    sit = specs["06_sit"]
    assert sit.reground and "001_08" in sit.motion and specs["09_run"].frames == 43
    shape = np.full(6, 0.5)
    pose, path = motion_for(sit, anny_body, shape, np.random.default_rng(0))
    assert abs(np.percentile(foot_heights(anny_body, shape, pose, path), 2)) < 0.01
    pose, path = motion_for(replace(sit, reground=False), anny_body, shape, np.random.default_rng(0))
    assert np.median(foot_heights(anny_body, shape, pose, path)) > 0.3
    info = {"suite": "static", "sequences": {n: {} for n in specs}}
    groups = suite_groups(info)
    assert groups["original"] == list(specs)[:6] and groups[HARD_POSE_GROUP] == list(specs)[6:]
