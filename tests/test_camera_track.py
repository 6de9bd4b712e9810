"""Moving cameras (issue 20): the tracker's projection and its derivatives, the metric scale from still feet,
camera recovery on a small synthetic moving clip, the fit in the tracked world, TUM and glTF outputs, bad input."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from monocap.camera.track import TrackingError, project_anchored, track_camera
from monocap.evaluate.world import ate_m, camera_centres, rpe
from monocap.fit.pipeline import intrinsics_for
from monocap.fit.scale import scale_from_still_points
from monocap.types import Camera, Detections, Video

ROOT = Path(__file__).resolve().parents[1]
VALIDATOR = ROOT / ".tools" / "node_modules" / "gltf-validator"


def test_projection_jacobian_matches_central_differences():
    rng = np.random.default_rng(0)
    n = 40
    args = [0.3 * rng.standard_normal((n, 3)) for _ in range(4)] + [rng.uniform(0.1, 1, n), np.full(n, 500.0)]
    anchor_uv, centre = rng.uniform(0, 640, (n, 2)), np.array([320.0, 240.0])
    uv, jac = project_anchored(*args, anchor_uv, centre, jacobian=True)
    np.testing.assert_allclose(uv, project_anchored(*args, anchor_uv, centre))
    numeric = np.zeros_like(jac)
    col, eps = 0, 1e-6
    for part, dims in ((0, 3), (1, 3), (2, 3), (3, 3), (4, 1), (5, 1)):
        for d in range(dims):
            plus, minus = [a.copy() for a in args], [a.copy() for a in args]
            if part == 5:  # the log focal length
                plus[5], minus[5] = args[5] * np.exp(eps), args[5] * np.exp(-eps)
            elif dims == 1:
                plus[part], minus[part] = args[part] + eps, args[part] - eps
            else:
                plus[part][:, d] += eps
                minus[part][:, d] -= eps
            diff = project_anchored(*plus, anchor_uv, centre) - project_anchored(*minus, anchor_uv, centre)
            numeric[:, :, col] = diff / (2 * eps)
            col += 1
    # only points in front of both cameras (behind, the depth is clamped and the derivative is not defined)
    from monocap.camera.track import _rotations

    b = np.c_[(anchor_uv - centre) / 500.0, np.ones(n)]
    q = np.einsum("mji,mj->mi", _rotations(args[0]), b - args[4][:, None] * args[1])
    depth = np.einsum("mij,mj->mi", _rotations(args[2]), q)[:, 2] + args[4] * args[3][:, 2]
    front = depth > 0.3
    assert front.sum() > 20
    np.testing.assert_allclose(jac[front], numeric[front], rtol=1e-5, atol=1e-4)


def test_scale_from_still_points_known_answer():
    rng = np.random.default_rng(1)
    t = 60
    b = np.cumsum(rng.normal(0, 0.01, (t, 3)), axis=0)  # the tracked path, unit-less
    true_s = 3.7
    planted = np.tile(rng.normal(0, 1, (1, 2, 3)), (t, 1, 1))  # two still points in the world
    swing = planted[:, :1] + np.linspace(0, 6, t)[:, None, None] * np.array([1.0, 0, 0])  # one that swings at 3 m/s
    world = np.concatenate([planted, swing], axis=1)
    a = world + true_s * b[:, None]  # a = world + s b
    found = scale_from_still_points(a, b)
    assert found == pytest.approx(true_s, rel=1e-4)
    assert scale_from_still_points(a, np.zeros_like(b)) is None  # a path that does not move: no scale


@pytest.fixture(scope="module")
def orbit_clip(tmp_path_factory, anny_body):
    """A 40-frame 320x240 synthetic clip with an orbiting camera (rendered once per module)."""
    from monocap.synth.sequence import SequenceSpec, render_sequence

    out = tmp_path_factory.mktemp("orbit")
    spec = SequenceSpec("orbit", "procedural:walk", "orbit", 40, 320, 240, seed=3)
    render_sequence(spec, anny_body, out)
    return out / "orbit"


def test_tracker_recovers_a_moving_camera(orbit_clip):
    from monocap.video import open_video

    video = open_video(orbit_clip / "frames.mp4")
    det = Detections.load(orbit_clip / "detections_noisy")
    true = Camera.load(orbit_clip / "camera")
    guess = intrinsics_for(video.image_size)
    track = track_camera(video, det, guess)
    assert track.registered.all() and not track.rotation_only
    pc, gc = camera_centres(track.rotation, track.translation), camera_centres(true.rotation, true.translation)
    length = np.linalg.norm(np.diff(gc, axis=0), axis=1).sum()
    ate = ate_m(pc, gc, with_scale=True)["rmse"]
    rel = rpe(track.rotation, track.translation, true.rotation, true.translation, with_scale=True)
    focal_error = track.K[0, 0] / true.K[0, 0] - 1
    guess_error = guess[0, 0] / true.K[0, 0] - 1
    print(f"orbit clip: path {length:.2f} m, ATE {ate * 100:.2f} cm ({100 * ate / length:.2f}%), RPE "
          f"{rel['rot_deg']:.3f} deg, focal {100 * focal_error:+.1f}% (guess {100 * guess_error:+.1f}%)")  # fmt: skip
    assert ate / length < 0.02
    assert rel["rot_deg"] < 0.2
    # +1.2% against +21% for the guess (-4.6% before the final adjustment went on while the focal length
    # moved; before the encoder was made bit-exact, renders of it differed and gave -12.6% to +1.4%)
    assert abs(focal_error) < 0.15 < abs(guess_error)
    assert track.focal_constrained and 0 < track.focal_sigma < 0.02  # the orbit turns: the motion fixes it
    held = track_camera(video, det, true.K, refine_focal=False, tracks=None)
    assert held.K[0, 0] == true.K[0, 0] and np.isnan(held.focal_sigma) and held.focal_constrained


def test_fit_in_the_tracked_world_beats_the_static_assumption(orbit_clip, anny_body):
    from monocap.evaluate.motion_eval import evaluate_motion
    from monocap.fit.pipeline import fit_detections
    from monocap.fit.temporal import FitConfig
    from monocap.priors.gmm import GMMPrior, default_prior_path
    from monocap.video import open_video

    video = open_video(orbit_clip / "frames.mp4")
    det = Detections.load(orbit_clip / "detections_gt")
    true = Camera.load(orbit_clip / "camera")
    prior = GMMPrior.load(default_prior_path("anny"))
    track = track_camera(video, det, true.K, refine_focal=False)
    config = FitConfig(progress=False)
    moving, camera = fit_detections(det, true.K, anny_body, prior, config, track=track)
    still, _ = fit_detections(det, true.K, anny_body, prior, config)
    assert not camera.static and camera.num_frames == 40
    ours, theirs = evaluate_motion(moving, orbit_clip), evaluate_motion(still, orbit_clip)
    metric = ate_m(camera_centres(camera.rotation, camera.translation),
                   camera_centres(true.rotation, true.translation), with_scale=False)["rmse"]  # fmt: skip
    print(f"W-MPJPE100 {ours['w_mpjpe100_mm']:.0f} mm (static assumption {theirs['w_mpjpe100_mm']:.0f}), "
          f"WA {ours['wa_mpjpe100_mm']:.0f} ({theirs['wa_mpjpe100_mm']:.0f}), camera ATE with the person's "
          f"scale {metric * 100:.1f} cm")  # fmt: skip
    # measured: WA 76-78 mm against 111, RTE 2.6% against 4.9% (on 40 frames W-MPJPE100, aligned on the first
    # two frames only, is worse: 392-402 against 270; on the 150-frame moving suite it is better on every clip)
    assert ours["wa_mpjpe100_mm"] < 0.8 * theirs["wa_mpjpe100_mm"]
    assert ours["rte_percent"] < 0.7 * theirs["rte_percent"]
    assert metric < 0.15
    # the camera-frame joints are the world joints seen through each frame's camera
    seen = np.einsum("tij,tnj->tni", camera.rotation, moving.joints_world) + camera.translation[:, None]
    np.testing.assert_allclose(seen, moving.joints_cam, atol=1e-6)


def test_tum_file_read_back_by_evo(tmp_path):
    from evo.tools import file_interface

    from monocap.export.tum import read_tum, write_tum
    from monocap.synth.cameras import look_at

    eyes = np.c_[np.linspace(0, 2, 10), np.full(10, 1.5), np.linspace(-4, -3, 10)]
    w2c = np.stack([look_at(e, np.array([0.0, 1.0, 0.0])) for e in eyes])
    cam = Camera(np.diag([500.0, 500.0, 1.0]) + np.array([[0, 0, 160], [0, 0, 120], [0, 0, 0]]),
                 w2c[:, :3, :3], w2c[:, :3, 3], (320, 240), False)  # fmt: skip
    stamps = np.arange(10) / 30
    path = write_tum(cam, stamps, tmp_path / "camera_tum.txt")
    traj = file_interface.read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(traj.timestamps, stamps, atol=1e-9)
    np.testing.assert_allclose(traj.positions_xyz, eyes, atol=1e-7)  # camera-to-world: the centres
    # evo's quaternions are w x y z, of camera-to-world
    from scipy.spatial.transform import Rotation

    wxyz = traj.orientations_quat_wxyz
    c2w = Rotation.from_quat(np.c_[wxyz[:, 1:], wxyz[:, :1]]).as_matrix()
    np.testing.assert_allclose(c2w, np.transpose(w2c[:, :3, :3], (0, 2, 1)), atol=1e-7)
    stamps_read, rot, tr = read_tum(path)
    np.testing.assert_allclose(stamps_read, stamps, atol=1e-9)
    np.testing.assert_allclose(rot, w2c[:, :3, :3], atol=1e-7)
    np.testing.assert_allclose(tr, w2c[:, :3, 3], atol=1e-7)


def test_glb_camera_node_passes_the_validator_and_sees_the_camera(anny_body, tmp_path):
    import pygltflib
    import torch

    from monocap.export.gltf import export_glb
    from monocap.synth.cameras import look_at
    from monocap.types import Motion

    t = 5
    pose = np.zeros((t, 22, 3))
    shape = np.full((t, 6), 0.5)
    tr = np.c_[np.zeros(t), np.full(t, 0.9), np.zeros(t)]
    with torch.no_grad():
        out = anny_body(torch.as_tensor(pose, dtype=torch.float32), torch.as_tensor(shape[:1], dtype=torch.float32),
                        torch.as_tensor(tr, dtype=torch.float32))  # fmt: skip
    names = tuple(f"{n}_joint" for n in anny_body.joint_names)
    motion = Motion("anny", 30.0, np.arange(t), pose, shape, tr, names, out.joints.double().numpy())
    eyes = np.c_[np.linspace(-1, 1, t), np.full(t, 1.6), np.full(t, -4.0)]
    w2c = np.stack([look_at(e, np.array([0.0, 1.0, 0.0])) for e in eyes])
    K = np.array([[400.0, 0, 160], [0, 400.0, 120], [0, 0, 1]])
    camera = Camera(K, w2c[:, :3, :3], w2c[:, :3, 3], (320, 240), False)
    path = export_glb(motion, anny_body, tmp_path / "motion.glb", camera)
    gltf = pygltflib.GLTF2().load(str(path))
    node = next(i for i, n in enumerate(gltf.nodes) if n.name == "camera")
    assert gltf.cameras[0].perspective.yfov == pytest.approx(2 * np.arctan(120 / 400))
    blob = gltf.binary_blob()

    def accessor(i):
        acc = gltf.accessors[i]
        view = gltf.bufferViews[acc.bufferView]
        width = {"VEC3": 3, "VEC4": 4, "SCALAR": 1}[acc.type]
        start = view.byteOffset + (acc.byteOffset or 0)
        return np.frombuffer(blob[start : start + 4 * width * acc.count], np.float32).reshape(acc.count, width)

    channels = {c.target.path: c for c in gltf.animations[0].channels if c.target.node == node}
    positions = accessor(gltf.animations[0].samplers[channels["translation"].sampler].output)
    quats = accessor(gltf.animations[0].samplers[channels["rotation"].sampler].output)
    np.testing.assert_allclose(positions, eyes, atol=1e-5)
    from scipy.spatial.transform import Rotation

    looking = Rotation.from_quat(quats).apply([0.0, 0.0, -1.0])  # a glTF camera looks down its -Z
    target = np.array([0.0, 1.0, 0.0]) - eyes
    np.testing.assert_allclose(looking, target / np.linalg.norm(target, axis=1, keepdims=True), atol=1e-5)
    node_js = shutil.which("node")
    assert node_js and VALIDATOR.is_dir(), "run `make tools` (npm install of gltf-validator into .tools/)"
    script = (
        "const v = require(process.argv[1]); const fs = require('fs');"
        "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])))"
        ".then(r => console.log(JSON.stringify(r.issues))).catch(e => { console.error(e); process.exit(2); });"
    )
    res = subprocess.run(
        [node_js, "-e", script, str(VALIDATOR), str(path)], capture_output=True, text=True, timeout=120
    )
    issues = json.loads(res.stdout)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]


def _blank_video(tmp_path: Path, frames: int) -> Video:
    from monocap.video import open_video

    folder = tmp_path / "blank"
    folder.mkdir()
    import cv2

    for i in range(frames):
        cv2.imwrite(str(folder / f"{i:03d}.png"), np.full((120, 160, 3), 128, np.uint8))
    return open_video(folder)


def test_untrackable_videos_give_clear_errors(tmp_path):
    video = _blank_video(tmp_path, 6)
    K = intrinsics_for(video.image_size)
    with pytest.raises(TrackingError, match="too few background corners.*frame 0"):
        track_camera(video, None, K)
    from monocap.video import open_video

    one = open_video(sorted((tmp_path / "blank").glob("*.png"))[0])
    with pytest.raises(TrackingError, match="at least 2 frames"):
        track_camera(one, None, K)


def test_track_camera_command_writes_its_outputs(orbit_clip, tmp_path):
    from monocap.cli import main

    out = tmp_path / "track"
    det = orbit_clip / "detections_noisy.npz"
    assert main(["track-camera", str(orbit_clip / "frames.mp4"), "--out", str(out), "--detections", str(det)]) == 0
    cam = Camera.load(out / "camera")
    assert not cam.static and cam.num_frames == 40
    record = json.loads((out / "camera_track.json").read_text())
    assert record["registered"] == 40 and record["focal_estimated"]
    assert len((out / "camera_tum.txt").read_text().splitlines()) == 41  # a header and a pose per frame
    blank = _blank_video(tmp_path, 4)
    assert main(["track-camera", str(blank.source), "--out", str(tmp_path / "b"), "--detections", str(det)]) == 1


def test_run_with_a_moving_camera_writes_the_camera_everywhere(orbit_clip, tmp_path):
    import pygltflib

    from monocap.cli import main

    out = tmp_path / "run"
    args = ["run", str(orbit_clip / "frames.mp4"), "--out", str(out), "--camera", "moving", "--skip", "overlay"]
    assert main([*args, "--gt", str(orbit_clip)]) == 0
    camera = Camera.load(out / "camera")
    assert not camera.static
    record = json.loads((out / "camera_track.json").read_text())
    assert record["registered"] == 40 and record["path_length_m"] > 0.5
    assert len((out / "camera_tum.txt").read_text().splitlines()) == 41
    gltf = pygltflib.GLTF2().load(str(out / "motion.glb"))
    assert gltf.cameras and any(n.name == "camera" for n in gltf.nodes)
    html = (out / "report.html").read_text()
    assert "Camera tracking: tracked 40 of 40 frames" in html and "the person and the camera" in html
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["wa_mpjpe100_mm"] < 250


def test_a_clip_tracked_in_segments_matches_one_tracked_whole(orbit_clip):
    """Long clips are tracked in overlapping segments chained at a shared frame (memory bounded by a segment):
    on the 40-frame clip cut into two segments of 24 frames sharing 9, the path is the same."""
    from monocap.camera.track import TrackConfig
    from monocap.video import open_video

    video = open_video(orbit_clip / "frames.mp4")
    det = Detections.load(orbit_clip / "detections_noisy")
    true = Camera.load(orbit_clip / "camera")
    whole = track_camera(video, det, true.K, refine_focal=False)
    cut = track_camera(video, det, true.K, TrackConfig(segment=24, overlap=9), refine_focal=False)
    assert cut.registered.all() and len(cut.keyframes) > len(whole.keyframes) - 2
    gc = camera_centres(true.rotation, true.translation)
    length = np.linalg.norm(np.diff(gc, axis=0), axis=1).sum()
    errors = [
        ate_m(camera_centres(t.rotation, t.translation), gc, with_scale=True)["rmse"] / length for t in (whole, cut)
    ]
    rot = [rpe(t.rotation, t.translation, true.rotation, true.translation, True)["rot_deg"] for t in (whole, cut)]
    print(f"ATE whole {100 * errors[0]:.2f}%, in segments {100 * errors[1]:.2f}%; RPE {rot[0]:.3f} / {rot[1]:.3f} deg")
    assert errors[1] < 0.03 and rot[1] < 0.3
    with pytest.raises(Exception, match="overlap"):
        track_camera(video, det, true.K, TrackConfig(segment=16, overlap=2))


def test_tracking_goes_on_through_a_break(orbit_clip, tmp_path):
    """Frames 15-22 of the orbit clip blurred (a defocus, or a whip-pan): the points of frame 14 are found
    again after it, so both sides are one world in one scale and the gap's frames are interpolated and said to
    be untracked. Before, the tracks restarted after the blur on new corners joined to nothing, and the path
    came out silently wrong (on the moving suite's orbit, 11% ATE against 0.07% without the break)."""
    from monocap.synth.breaks import break_video
    from monocap.video import open_video

    clean = open_video(orbit_clip / "frames.mp4")
    det = Detections.load(orbit_clip / "detections_noisy")
    true = Camera.load(orbit_clip / "camera")
    gc = camera_centres(true.rotation, true.translation)
    length = np.linalg.norm(np.diff(gc, axis=0), axis=1).sum()
    for kind in ("blur", "blank"):
        video = open_video(break_video(clean, tmp_path / f"{kind}.mp4", 15, 8, kind))
        track = track_camera(video, det, true.K, refine_focal=False)
        assert track.untracked_spans == [(15, 22)], kind
        assert "frames 15-22 (interpolated)" in track.describe()
        ate = ate_m(camera_centres(track.rotation, track.translation), gc, with_scale=True)["rmse"] / length
        rel = rpe(track.rotation[23:], track.translation[23:], true.rotation[23:], true.translation[23:], True)
        print(f"{kind}: ATE {100 * ate:.2f}% over all 40 frames, RPE after the break {rel['rot_deg']:.3f} deg")
        # measured: 2.5% (blur) and 2.1% (blank) against 0.23% without the break, and the code before this
        # gave 16.8% on the blurred clip (every frame "registered") and failed on the blank one
        assert ate < 0.04 and rel["rot_deg"] < 0.3
        assert json.loads(json.dumps(track.as_dict()))["untracked_frames"] == [[15, 22]]


def test_run_says_which_frames_were_not_tracked(orbit_clip, tmp_path, capsys):
    from monocap.cli import main
    from monocap.synth.breaks import break_video
    from monocap.video import open_video

    broken = break_video(open_video(orbit_clip / "frames.mp4"), tmp_path / "broken.mp4", 15, 8, "blank")
    out = tmp_path / "run"
    args = ["run", str(broken), "--out", str(out), "--camera", "moving", "--skip", "overlay", "glb", "bvh"]
    assert main(args) == 0
    record = json.loads((out / "camera_track.json").read_text())
    assert record["registered"] == 32 and record["untracked_frames"] == [[15, 22]]
    assert "could not be tracked on 8 frames (frames 15-22 (interpolated))" in capsys.readouterr().out
    assert "not tracked: frames 15-22 (interpolated)" in (out / "report.html").read_text()


def test_frames_a_break_cuts_off_are_held_and_said(orbit_clip, tmp_path):
    """A clip whose last 12 frames cannot be tracked (blank) keeps its tracked part; the rest is held at the
    last tracked pose and named; a clip with nothing trackable in any stretch of 10 frames is an error."""
    from monocap.camera.track import TrackConfig
    from monocap.synth.breaks import break_video
    from monocap.video import open_video

    clean = open_video(orbit_clip / "frames.mp4")
    det = Detections.load(orbit_clip / "detections_noisy")
    true = Camera.load(orbit_clip / "camera")
    video = open_video(break_video(clean, tmp_path / "tail.mp4", 28, 12, "blank"))
    track = track_camera(video, det, true.K, refine_focal=False)
    assert track.untracked_spans == [(28, 39)] and track.keyframes[-1] == 27
    assert "frames 28-39 (held at the nearest tracked pose)" in track.describe()
    np.testing.assert_allclose(track.rotation[28:], np.broadcast_to(track.rotation[27], (12, 3, 3)))
    np.testing.assert_allclose(track.translation[28:], np.broadcast_to(track.translation[27], (12, 3)))
    r = track.registered
    gc = camera_centres(true.rotation[r], true.translation[r])
    ate = ate_m(camera_centres(track.rotation[r], track.translation[r]), gc, with_scale=True)["rmse"]
    assert ate / np.linalg.norm(np.diff(gc, axis=0), axis=1).sum() < 0.03
    with pytest.raises(TrackingError, match="longest stretch tracked as one spans"):
        track_camera(video, det, true.K, TrackConfig(min_tracked_frames=30), refine_focal=False)
    with pytest.raises(Exception, match="does not fit"):
        break_video(clean, tmp_path / "x.mp4", 35, 10, "blank")


def test_a_break_at_the_seam_of_two_segments_is_chained_past(orbit_clip, tmp_path):
    """A long clip's segments are chained at a frame both track; a break (frames 14-18, blank) over the first
    frames of the second segment's overlap (15-23) moves the seam to a later frame of the overlap instead of
    failing (measured: 0.20% ATE, against 0.33% tracked whole and 0.24% for the clean clip in segments)."""
    from monocap.camera.track import TrackConfig
    from monocap.synth.breaks import break_video
    from monocap.video import open_video

    det = Detections.load(orbit_clip / "detections_noisy")
    true = Camera.load(orbit_clip / "camera")
    video = open_video(break_video(open_video(orbit_clip / "frames.mp4"), tmp_path / "seam.mp4", 14, 5, "blank"))
    cut = track_camera(video, det, true.K, TrackConfig(segment=24, overlap=9), refine_focal=False)
    assert cut.untracked_spans == [(14, 18)]
    gc = camera_centres(true.rotation, true.translation)
    ate = ate_m(camera_centres(cut.rotation, cut.translation), gc, with_scale=True)["rmse"]
    assert ate / np.linalg.norm(np.diff(gc, axis=0), axis=1).sum() < 0.02
    assert rpe(cut.rotation, cut.translation, true.rotation, true.translation, True)["rot_deg"] < 0.2
