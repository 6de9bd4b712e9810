import json

import numpy as np
import pytest

from monocap.errors import MonocapError
from monocap.fit.ground import (
    depth_scale_on_ground,
    fit_ground_plane,
    fit_shared_ground,
    world_from_ground,
)
from monocap.fit.pipeline import intrinsics_for
from monocap.types import Camera, Detections, Motion


def test_intrinsics_options():
    K = intrinsics_for((640, 480))
    assert K[0, 0] == pytest.approx(800.0) and K[0, 2] == pytest.approx(319.5)
    assert intrinsics_for((640, 480), fov_deg=90)[0, 0] == pytest.approx(320.0)
    assert intrinsics_for((640, 480), intrinsics=(500, 510, 300, 200))[1, 1] == 510
    with pytest.raises(MonocapError, match="fov"):
        intrinsics_for((640, 480), fov_deg=200)


@pytest.mark.parametrize(
    ("fov", "intrinsics", "message"),
    [
        (float("nan"), None, "fov"),
        (float("inf"), None, "fov"),
        (None, (float("nan"), 500, 320, 240), "finite"),
        (None, (500, float("inf"), 320, 240), "finite"),
        (None, (500, 500, float("nan"), 240), "finite"),
        (None, (0, 500, 320, 240), "positive"),
        (None, (500, 500, 640, 240), "principal point"),
        (None, (500, 500, 320, -1), "principal point"),
    ],
)
def test_intrinsics_reject_bad_values(fov, intrinsics, message):
    from monocap.errors import ValueRangeError

    with pytest.raises(ValueRangeError, match=message):
        intrinsics_for((640, 480), fov_deg=fov, intrinsics=intrinsics)


def test_ground_plane_and_world_frame():
    rng = np.random.default_rng(0)
    tilt = np.deg2rad(20)
    up = np.array([0, -np.cos(tilt), -np.sin(tilt)])  # camera pitched down by 20 degrees
    u = np.cross(up, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(up, u)
    centre = np.array([0.2, 1.4, 5.0])
    pts = centre + rng.uniform(-2, 2, (200, 1)) * u + rng.uniform(-2, 2, (200, 1)) * v
    pts[:20] += up * 0.3  # a few lifted feet (outliers)
    n, d = fit_ground_plane(pts)
    assert np.degrees(np.arccos(n @ up)) < 0.5
    m = world_from_ground(n, d, centre + up)
    world = (pts[20:] - m[:3, 3]) @ m[:3, :3]
    assert np.abs(world[:, 1]).max() < 2e-3  # the ground is y = 0 (the outliers pull it by well under 2 mm)
    assert np.allclose(m[:3, :3] @ [0, 1.0, 0], n)  # world +Y is the plane's up
    assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0)
    # Collinear contacts: walking in depth, a level camera's pitch is still found; walking across, the up hint
    # (the bodies' mean spine direction) decides the unobservable tilt.
    depth_line = centre + rng.uniform(-2, 2, (100, 1)) * u + rng.normal(0, 0.002, (100, 3))
    assert np.degrees(np.arccos(fit_ground_plane(depth_line)[0] @ up)) < 2
    across = centre + rng.uniform(-2, 2, (100, 1)) * v + rng.normal(0, 0.002, (100, 3))
    hint = up + rng.normal(0, 0.03, 3)
    assert np.degrees(np.arccos(fit_ground_plane(across, hint / np.linalg.norm(hint))[0] @ up)) < 4
    # One or two frames: the plane is normal to the hint, through the lowest contact.
    two = np.array([centre, centre + 0.1 * up])
    n, d = fit_ground_plane(two, -up)  # the hint's sign does not matter: the normal points up (negative y)
    np.testing.assert_allclose(n, up)
    assert two @ n + d == pytest.approx([0.0, 0.1])
    with pytest.raises(ValueError, match="up direction"):
        fit_ground_plane(two)


def test_a_ground_shared_by_people_fitted_at_wrong_depths():
    """Two people on one floor, each fitted at a wrong depth (their points scaled about the camera): the
    shared ground takes its direction from both and gives each their own offset, whose ratio is how much
    their depths are off; a streak of contacts along one person's line of sight (a squatter's depth noise)
    does not tilt it, though it would tilt a plane that counted it."""
    rng = np.random.default_rng(1)
    tilt = np.deg2rad(12)
    up = np.array([0, -np.cos(tilt), -np.sin(tilt)])
    height = 1.6
    across, ahead = np.cross(up, [0, 0, 1.0]), np.cross(up, [1.0, 0, 0])
    across, ahead = across / np.linalg.norm(across), ahead / np.linalg.norm(ahead)
    floor = -height * up  # the point of the floor below the camera
    walker = floor + 5 * ahead + rng.uniform(-2, 2, (120, 1)) * across + rng.normal(0, 0.1, (120, 1)) * ahead
    spot = floor + 4 * ahead + 0.5 * across
    streak = spot * (1 + rng.normal(0, 0.08, (120, 1)))  # along the ray to the spot
    n, (d_walker, d_squatter) = fit_shared_ground([0.8 * walker, 1.1 * streak], up)
    assert np.degrees(np.arccos(n @ up)) < 1.0
    assert d_walker / d_squatter == pytest.approx(0.8 / 1.1, rel=0.02)
    assert d_squatter == pytest.approx(1.1 * height, rel=0.02)
    kept, offsets = fit_shared_ground([0.8 * walker, 1.1 * streak], normal=n)  # the direction given: offsets only
    np.testing.assert_array_equal(kept, n)
    assert offsets == pytest.approx([d_walker, d_squatter], rel=1e-6)
    counted, _ = fit_shared_ground([0.8 * walker, 1.1 * streak], up, along_sight=True)
    assert np.degrees(np.arccos(counted @ up)) > 5
    with pytest.raises(ValueError, match="3 foot contacts"):
        fit_shared_ground([walker[:2], streak[:2]])
    # the factor that puts feet fitted 25% too near onto the floor, and none for feet that never meet it
    feet = 0.75 * walker[:40].reshape(20, 2, 3)
    weights = np.ones((20, 2))
    assert depth_scale_on_ground(feet, weights, up, height) == pytest.approx(1 / 0.75)
    assert depth_scale_on_ground(feet, np.zeros((20, 2)), up, height) is None
    assert depth_scale_on_ground(-feet, weights, up, height) is None  # behind the camera
    # the world frame built on a plane carries it: world +Y is its normal, the world origin lies on it
    m = world_from_ground(up, height, spot + up)
    normal, offset = m[:3, 1], -float(m[:3, 1] @ m[:3, 3])
    np.testing.assert_allclose(normal, up, atol=1e-12)
    assert offset == pytest.approx(height)


def test_a_known_ground_must_be_a_unit_normal_and_a_finite_offset(anny_body):
    from monocap.errors import ValueRangeError
    from monocap.fit.temporal import fit_sequence

    keypoints = np.zeros((4, 23, 3))
    K = intrinsics_for((640, 480))
    for ground in ((np.array([0.0, -2.0, 0.0]), 1.5), (np.array([0.0, -1.0, 0.0]), float("nan"))):
        with pytest.raises(ValueRangeError, match="ground"):
            fit_sequence(keypoints, K, anny_body, None, ground=ground)


def test_run_on_one_image(tmp_path, capsys):
    """One image is a one-frame video: ``monocap run`` fits it (the ground under the lowest foot, normal to
    the body's up) and writes its motion."""
    import av
    import cv2

    from monocap.cli import main
    from monocap.paths import sample_video

    with av.open(str(sample_video())) as container:
        for i, frame in enumerate(container.decode(video=0)):
            if i == 117:  # a wide stance, arms out
                image = frame.to_ndarray(format="bgr24")
                break
    cv2.imwrite(str(tmp_path / "one.jpg"), image)
    args = ["run", str(tmp_path / "one.jpg"), "--out", str(tmp_path / "out"), "--skip", "overlay", "glb", "bvh"]
    assert main(args) == 0
    motion = Motion.load(tmp_path / "out" / "motion")
    assert motion.num_frames == 1 and motion.observed.all()
    feet = [motion.joint_names.index(n) for n in ("left_heel", "right_heel", "left_big_toe", "right_big_toe")]
    assert abs(motion.joints_world[0, feet, 1].min()) < 0.05  # the lowest foot on the ground
    head = motion.joints_world[0, motion.joint_names.index("head_joint")]
    assert 1.2 < head[1] < 2.0  # standing, head up


def test_run_writes_a_motion_in_a_gravity_aligned_world(smoke, tmp_path, capsys):
    from monocap.cli import main
    from monocap.evaluate.motion_eval import evaluate_motion

    seq = smoke[0] / "walk_static"
    gt = np.load(seq / "gt.npz")
    K = gt["K"]
    args = ["run", str(seq / "frames.mp4"), "--out", str(tmp_path), "--save-vertices", "--skip", "overlay", "glb",
            "--intrinsics", *[str(x) for x in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])]]  # fmt: skip
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "  fit " in out and "  overlay " not in out and not (tmp_path / "motion.glb").exists()
    motion = Motion.load(tmp_path / "motion")
    camera = Camera.load(tmp_path / "camera")
    Detections.load(tmp_path / "detections")
    assert motion.num_frames == 30 and motion.vertices_cam.shape == (30, 13718, 3) and camera.static
    assert motion.observed.dtype == bool and motion.observed.all()  # the person is in every frame
    feet = [motion.joint_names.index(n) for n in ("left_heel", "right_heel", "left_big_toe", "right_big_toe")]
    lowest = motion.joints_world[:, feet, 1].min(axis=1)
    assert np.median(np.abs(lowest)) < 0.05  # feet on the estimated ground
    up_true = gt["world_to_cam"][0, :3, :3] @ [0, 1.0, 0]
    up_error = np.degrees(np.arccos(camera.rotation[0] @ [0, 1.0, 0] @ up_true))
    m = evaluate_motion(motion, seq)
    # measured: up 3.1 degrees off, MPJPE 100 mm, PA-MPJPE 59 mm, PCK@150 0.85 (MediaPipe on the 320x240 walk)
    assert up_error < 8
    assert m["mpjpe_mm"] < 125 and m["pa_mpjpe_mm"] < 75 and m["pck150"] > 0.75, m


def test_the_run_is_a_library_call(smoke, tmp_path):
    """`monocap.pipeline.run_video` is what `monocap run` composes: records and exports in the output folder,
    every stage timed, in order; bad options are refused before any work."""
    from monocap.pipeline import FitOptions, RunConfig, run_video
    from monocap.types import Tracks

    seq = smoke[0] / "walk_static"
    K = np.load(seq / "gt.npz")["K"]
    config = RunConfig(fit=FitOptions(intrinsics=(K[0, 0], K[1, 1], K[0, 2], K[1, 2])), skip=frozenset({"overlay"}))
    result = run_video(seq / "frames.mp4", tmp_path, config)
    assert list(result.stages) == ["detect", "camera", "fit", "bvh", "glb", "trajectory", "report"]
    assert result.notes[0] == "people: 1 found; fitted: person 0 (the main subject)"
    assert len(result.notes) == 2 and result.notes[1].startswith("camera: static (background motion 0.00 px")
    assert Tracks.load(tmp_path / "tracks").num_frames == 30
    assert json.loads((tmp_path / "camera_check.json").read_text())["static"] is True
    assert all(r.path.is_file() and r.seconds > 0 for r in result.stages.values())
    assert Motion.load(tmp_path / "motion").num_frames == 30 and Camera.load(tmp_path / "camera").static
    assert not (tmp_path / "overlay.mp4").exists()
    # resumed: every stage whole is taken as done, with its notes; the camera check, redone after a reused
    # detection, reads the frames itself and decides the same
    (tmp_path / "camera_check.json").unlink()
    again = run_video(seq / "frames.mp4", tmp_path, config, resume=True)
    assert [n for n, r in again.stages.items() if r.reused] == ["detect"]
    assert (
        again.notes[0] == "resume: 1 of 7 stages done before; redone from camera (camera: camera_check.json is missing)"
    )
    assert again.notes[1:] == result.notes
    assert json.loads((tmp_path / "timings.json").read_text())["reused"] == ["detect"]
    assert run_video(seq / "frames.mp4", tmp_path, config, resume=True).notes[0] == "resume: 7 of 7 stages done before"
    with pytest.raises(MonocapError, match="unknown outputs to skip"):
        RunConfig(skip=frozenset({"overlays"}))
    with pytest.raises(MonocapError, match="camera must be"):
        RunConfig(camera="walking")
    with pytest.raises(MonocapError, match="file not found|does not exist|no such"):
        run_video(tmp_path / "missing.mp4", tmp_path / "never")
    assert not (tmp_path / "never").exists()


def test_camera_motion_check_tells_a_still_camera_from_a_shaking_one(smoke):
    """The background, the person masked out: the smoke suite's static walk is still, its shaken clip moves
    (measured on the 6 + 6 sequences of the static and moving suites: every camera that moves is found moving,
    every still one still; see the README)."""
    from monocap.camera.motion import detect_camera_motion
    from monocap.video import open_video

    verdicts = {}
    for name in ("walk_static", "mocap_shake_pillar"):
        seq = smoke[0] / name
        result = detect_camera_motion(open_video(seq / "frames.mp4"), Detections.load(seq / "detections_gt"))
        verdicts[name] = result
        assert result.measured == 5 and result.motion_px.shape == (5,)  # 30 frames, a pair every 5
        if name == "walk_static":  # fed frame by frame, as the run's detector does: the same check
            from monocap.camera.motion import CameraMotionCheck
            from monocap.video import iter_frames

            det = Detections.load(seq / "detections_gt")
            check = CameraMotionCheck(det.image_size, det.num_frames)
            for t, frame in enumerate(iter_frames(open_video(seq / "frames.mp4"))):
                if check.wants(t):
                    check.add(frame, det.masks[t], det.keypoints[t][None])
            np.testing.assert_array_equal(check.result().motion_px, result.motion_px)
    assert verdicts["walk_static"].static and np.nanmedian(verdicts["walk_static"].motion_px) < 0.2
    assert not verdicts["mocap_shake_pillar"].static and np.nanmedian(verdicts["mocap_shake_pillar"].motion_px) > 1
    assert verdicts["mocap_shake_pillar"].as_dict()["decision"].startswith("moving (")


def test_resized_intrinsics_map_pixel_edges_to_pixel_edges():
    from monocap.geometry import project_points, resized_intrinsics

    K = np.array([[800.0, 0, 639.5], [0, 790.0, 359.5], [0, 0, 1]])
    small = resized_intrinsics(K, (1280, 720), (320, 240))
    point = np.array([[0.3, -0.2, 2.5]])
    u, v = project_points(point, K)[0]
    us, vs = project_points(point, small)[0]
    # pixel i covers [i - 0.5, i + 0.5): edges scale, so u + 0.5 scales by each axis's own factor
    assert us + 0.5 == pytest.approx((u + 0.5) * 320 / 1280)
    assert vs + 0.5 == pytest.approx((v + 0.5) * 240 / 720)
    assert small[0, 2] == pytest.approx(159.5) and small[1, 2] == pytest.approx(119.5)
