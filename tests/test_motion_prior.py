"""The learned motion prior (monocap.priors.motion), its data and its use in the fit."""

import logging

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from conftest import CMU_CC, TRAIN_CLIPS
from monocap.mocap.bvh import bvh_forward_kinematics, prune_bvh, read_bvh
from monocap.mocap.retarget import eye_joints, resolve_joint_map, retarget_bvh
from monocap.mocap.split import clip_name, cmu_trial, load_split, score_dir
from monocap.priors.motion import (
    MotionPrior,
    _root_orientation,
    _root_path,
    denoise,
    denoise_pose,
    feature_mask,
    load_motion_prior,
    matrix_to_sixd,
    motion_features,
    pelvis_frame_positions,
    sixd_to_matrix,
    skeleton_of,
)


@pytest.fixture(scope="module")
def motion_prior():
    return load_motion_prior()


@pytest.fixture(scope="module")
def bend(anny_body):
    """The shipped score clip of deep crouches (Character Creator's rig), retargeted at 30 frames/s."""
    return retarget_bvh(read_bvh(score_dir() / "002_06.bvh.xz"), anny_body, np.full(6, 0.5), fps=30.0)


# -- data -------------------------------------------------------------------------------------------------


def test_split_keeps_score_trials_out_of_training():
    """No score clip is a train clip, by name or by CMU trial (another conversion of the same take), and the
    clip left out for being a second conversion of a train clip is in neither list."""
    split = load_split()
    assert not set(split.train) & set(split.score)
    assert {cmu_trial(n) for n in split.train}.isdisjoint({cmu_trial(n) for n in split.score})
    assert cmu_trial("001_01") == cmu_trial("01_01") == (1, 1)
    assert "001_01" in split.excluded and "001_01" not in split.train + split.score
    notes = " ".join(split.notes[n] for n in split.score)
    assert all(word in notes for word in ("dance", "sit", "run", "crouch"))


@pytest.mark.skipif(not CMU_CC.is_dir(), reason="the CMU clips on Character Creator's rig are not beside the repo")
def test_no_score_frame_is_in_the_training_data():
    """Frame for frame: no motion row of a score clip occurs in any train clip (the raw channels, so a copy
    under another name would be caught), and the shipped prior trained and validated on train clips only."""
    split = load_split()
    score_rows = {}
    for path in split.score_paths():
        motion = read_bvh(path).motion
        score_rows[clip_name(path)] = {tuple(np.round(r[:9], 2)) for r in motion[:: max(1, len(motion) // 40)]}
    for path in split.train_paths((TRAIN_CLIPS, CMU_CC)):
        rows = {tuple(np.round(r[:9], 2)) for r in read_bvh(path).motion}
        for name, sample in score_rows.items():
            assert not sample & rows, (name, clip_name(path))
    info = load_motion_prior().info
    used = set(info["train_clips"]) | set(info["validation_clips"])
    assert used <= set(split.train) and not used & set(split.score)
    assert not set(info["train_clips"]) & set(info["validation_clips"])


def test_pruned_clip_retargets_like_the_full_one(anny_body):
    """The shipped Character Creator clips keep only the joints the retargeting reads (and the eyes): pruning
    the full CMU skeleton of 131_02 (fingers, thumbs and toes dropped) changes no retargeted rotation."""
    clip = read_bvh(score_dir() / "131_02.bvh")
    jmap = resolve_joint_map(clip.names)
    small = prune_bvh(clip, list(jmap.values()) + eye_joints(clip, jmap["head"]))
    assert len(small.names) < len(clip.names) and set(small.names) <= set(clip.names)
    a = retarget_bvh(clip, anny_body, np.full(6, 0.5), fps=30.0)
    b = retarget_bvh(small, anny_body, np.full(6, 0.5), fps=30.0)
    np.testing.assert_allclose(a.pose, b.pose, atol=1e-9)
    np.testing.assert_allclose(a.translation, b.translation, atol=1e-9)
    # the kept joints move exactly as before
    _, pos_a, _ = bvh_forward_kinematics(clip)
    _, pos_b, _ = bvh_forward_kinematics(small)
    idx = [clip.names.index(n) for n in small.names]
    np.testing.assert_allclose(pos_a[:, idx], pos_b, atol=1e-9)


def test_character_creator_clip_against_hand_checked_positions(anny_body, bend):
    """002_06 (bend over, scoop up), read by a plain forward kinematics of its file (centimetres, floor at 0):
    standing at frame 0, pelvis 110.7, left knee 60.8, left ankle 13.3, head 172.0; crouched and bent over at
    frame 240 (60 Hz, 4 s), pelvis 62.7, head 78.2. The retargeted Anny (1.63 m, other proportions) must be
    at the same shares of its standing heights, bend its knees past 90 degrees in the crouch, and have its head
    towards its eyes where the clip's is (Character Creator's head has a zero-length first child: the eyes,
    not it, give the direction)."""
    clip = read_bvh(score_dir() / "002_06.bvh.xz")
    jmap = resolve_joint_map(clip.names)
    _, pos, _ = bvh_forward_kinematics(clip)
    heights = {f: {j: pos[f, jmap[j], 1] for j in ("pelvis", "left_knee", "left_ankle", "head")} for f in (0, 240)}
    np.testing.assert_allclose(list(heights[0].values()), [110.7, 60.8, 13.3, 172.0], atol=0.1)
    np.testing.assert_allclose([heights[240]["pelvis"], heights[240]["head"]], [62.7, 78.2], atol=0.1)
    names = anny_body.joint_names
    with torch.no_grad():
        out = anny_body(torch.as_tensor(bend.pose, dtype=torch.float32), torch.full((1, 6), 0.5),
                        torch.as_tensor(bend.translation, dtype=torch.float32))  # fmt: skip
    joints = out.joints.double().numpy()
    stand, crouch = 0, round(240 * 30 / clip.fps)
    for joint in ("pelvis", "left_knee", "head"):
        ours = joints[:, names.index(joint), 1]
        share = ours[crouch] / joints[stand, names.index(joint), 1]
        theirs = pos[240, jmap[joint], 1] / heights[0][joint]
        assert abs(share - theirs) < 0.07, (joint, share, theirs)
    assert np.degrees(np.linalg.norm(bend.pose[crouch, names.index("left_knee")])) > 90
    # the head's direction (head joint -> between the eyes) against the clip's, about the body's own frame
    kp = out.keypoints.double().numpy()
    for f, g in ((stand, 0), (crouch, 240)):
        ours = (kp[f, 1] + kp[f, 2]) / 2 - joints[f, names.index("head")]
        theirs = pos[g, eye_joints(clip, jmap["head"])].mean(axis=0) - pos[g, jmap["head"]]
        neck_ours = joints[f, names.index("head")] - joints[f, names.index("neck")]
        neck_theirs = pos[g, jmap["head"]] - pos[g, jmap["neck"]]

        def angle(a, b):
            return np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))

        # the head's bone makes the same angle with the neck in both (the files' axes differ)
        assert abs(angle(ours, neck_ours) - angle(theirs, neck_theirs)) < 15


# -- the representation ----------------------------------------------------------------------------------


def test_sixd_round_trip_and_forward_kinematics_match_the_body_model(anny_body):
    """6D -> matrix -> 6D is exact on rotations; the prior's skeleton FK gives Anny's own joints (relative to
    the pelvis, in its frame) for random poses: the slow reference is the body model itself."""
    rng = np.random.default_rng(0)
    rot = torch.as_tensor(Rotation.random(50, random_state=1).as_matrix())
    np.testing.assert_allclose(sixd_to_matrix(matrix_to_sixd(rot)).numpy(), rot.numpy(), atol=1e-12)
    skeleton = skeleton_of(anny_body)
    pose = rng.normal(0, 0.3, (4, 22, 3))
    pose[:, 0] = 0
    with torch.no_grad():
        ref = anny_body(torch.as_tensor(pose, dtype=torch.float32)).joints.double().numpy()
    local = torch.as_tensor(Rotation.from_rotvec(pose.reshape(-1, 3)).as_matrix().reshape(4, 22, 3, 3))
    ours = pelvis_frame_positions(local, skeleton).numpy()
    np.testing.assert_allclose(ours, ref - ref[:, :1], atol=2e-3)


def test_features_do_not_depend_on_the_world_frame(anny_body):
    """The same motion seen from another world frame (rotated, moved) has the same features: the prior reads
    a motion in a camera's frame like one in a Y-up world."""
    skeleton = skeleton_of(anny_body)
    rng = np.random.default_rng(1)
    pose = rng.normal(0, 0.3, (10, 22, 3))
    path = np.cumsum(rng.normal(0, 0.02, (10, 3)), axis=0)
    turn = Rotation.from_rotvec([0.3, -1.2, 2.0])
    pose2 = pose.copy()
    pose2[:, 0] = (turn * Rotation.from_rotvec(pose[:, 0])).as_rotvec()
    path2 = turn.apply(path) + [1.0, -2.0, 3.0]
    a = motion_features(torch.as_tensor(pose), torch.as_tensor(path), skeleton, 30.0)
    b = motion_features(torch.as_tensor(pose2), torch.as_tensor(path2), skeleton, 30.0)
    np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-9)


def test_feature_mask_follows_the_joints():
    observed = torch.ones(4, 22, dtype=torch.bool)
    observed[1, 5] = False
    observed[2, 0] = False
    m = feature_mask(observed)
    assert m.shape == (4, 9 * 21 + 6)
    assert m[1, 6 * 4 : 6 * 5].eq(0).all() and m[1, 126 + 3 * 4 : 126 + 3 * 5].eq(0).all() and m[1].sum() == 195 - 9 - 6
    assert m[1, -6:].eq(0).all() and m[2, -6:].eq(0).all() and m[0, -6:].eq(1).all()  # root pairs 1-2, 2-3


def test_features_and_energy_gradcheck(anny_body, motion_prior):
    """float64 gradcheck of the features (rotations, FK, velocities) and of the prior's energy with its target
    held fixed, on a short random motion."""
    skeleton = skeleton_of(anny_body)
    rng = np.random.default_rng(2)
    pose = torch.tensor(rng.normal(0, 0.3, (3, 22, 3)), requires_grad=True)
    path = torch.tensor(rng.normal(0, 0.1, (3, 3)), requires_grad=True)
    assert torch.autograd.gradcheck(lambda p, t: motion_features(p, t, skeleton, 30.0), (pose, path))
    target = motion_prior.reference(pose, path)
    assert torch.autograd.gradcheck(lambda p, t: motion_prior.energy(p, t, target=target), (pose, path))


# -- denoising --------------------------------------------------------------------------------------------


def _joints(prior, pose, path):
    from monocap.evaluate.prior_bench import world_joints

    return world_joints(prior, pose, path)


def test_a_clean_motion_returns_nearly_unchanged(motion_prior, bend):
    """A motion the prior never saw (the score clip of deep crouches), clean and fully observed: the denoised
    joints stay within a few centimetres (measured 3.3 cm mean; spike test: 1.2 rad -> 0.18-0.20 rad)."""
    pose, path = bend.pose[:192], bend.translation[:192]
    out_pose, out_path = denoise_pose(motion_prior, pose, path)
    err = np.linalg.norm(_joints(motion_prior, out_pose, out_path) - _joints(motion_prior, pose, path), axis=-1)
    assert err.mean() < 0.04, err.mean()


def test_a_spike_is_removed(motion_prior, bend):
    """A knee turned 1.2 rad off for two frames (a detector's swap, say) comes back near its true pose."""
    pose, path = bend.pose[:128].copy(), bend.translation[:128]
    knee = 4  # left_knee in Anny's fitting skeleton
    assert motion_prior.skeleton.joint_names[knee] == "left_knee"
    spiked = pose.copy()
    spiked[60:62, knee] = (Rotation.from_rotvec(pose[60:62, knee]) * Rotation.from_rotvec([0, 0, 1.2])).as_rotvec()
    out, _ = denoise_pose(motion_prior, spiked, path)
    before = (Rotation.from_rotvec(spiked[60:62, knee]).inv() * Rotation.from_rotvec(pose[60:62, knee])).magnitude()
    after = (Rotation.from_rotvec(out[60:62, knee]).inv() * Rotation.from_rotvec(pose[60:62, knee])).magnitude()
    assert after.max() < 0.4 * before.min(), (before, after)


def test_an_occluded_span_is_filled_in(motion_prior, bend):
    """The legs hidden for 1 s: the filled-in legs are closer to the truth than holding the last seen pose."""
    pose, path = bend.pose[:128], bend.translation[:128]
    observed = np.ones((128, 22), bool)
    legs = [motion_prior.skeleton.joint_names.index(n) for n in ("left_knee", "right_knee", "left_ankle", "right_ankle",
                                                                  "left_foot", "right_foot")]  # fmt: skip
    observed[40:70, legs] = False
    hidden = pose.copy()
    hidden[40:70, legs] = pose[39, legs]  # what a fit without evidence does: the last pose held
    out, out_path = denoise_pose(motion_prior, hidden, path, observed)
    truth = _joints(motion_prior, pose, path)[40:70]
    held = np.linalg.norm(_joints(motion_prior, hidden, path)[40:70] - truth, axis=-1).mean()
    filled = np.linalg.norm(_joints(motion_prior, out, out_path)[40:70] - truth, axis=-1).mean()
    assert filled < held, (filled, held)


def test_root_gaps_are_filled_from_the_predicted_velocities():
    """Known answer: a body walking straight at 1 m/s and turning at 0.5 rad/s, its root missing for 10 frames,
    is put back on the same path and heading from the (here exact) velocities."""
    t, fps = 40, 30.0
    yaw = 0.5 * np.arange(t) / fps
    root = Rotation.from_rotvec(np.stack([np.zeros(t), yaw, np.zeros(t)], -1)).as_matrix()
    path = np.stack([np.zeros(t), np.zeros(t), np.arange(t) / fps], -1)
    step = np.concatenate([np.diff(path, axis=0), np.diff(path, axis=0)[-1:]]) * fps
    vel = np.einsum("tji,tj->ti", root, step)  # in the pelvis's frame
    rel = np.einsum("tji,tjk->tik", root[:-1], root[1:])  # R_t^T R_{t+1}
    ang = (
        0.5
        * fps
        * np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], -1)
    )
    ang = np.concatenate([ang, ang[-1:]])
    observed = np.ones(t, bool)
    observed[15:25] = False
    lost = root.copy()
    lost[15:25] = np.eye(3)
    np.testing.assert_allclose(_root_orientation(lost, ang, observed, fps), root, atol=1e-6)
    gap = path.copy()
    gap[15:25] = 0
    np.testing.assert_allclose(_root_path(gap, root, vel, observed, fps), path, atol=1e-6)


def test_denoise_keeps_the_motion_type_and_checks_its_input(motion_prior, bend, anny_body):
    from monocap import priors

    assert priors.denoise is denoise  # the package's API
    out = denoise(bend, prior=motion_prior)
    assert type(out) is type(bend) and out.pose.shape == bend.pose.shape
    # a saved Motion: its world joints are recomputed from the denoised pose, the stale camera-frame ones dropped
    from monocap.layout import COCO23_NAMES
    from monocap.types import Motion

    t = 70
    names = tuple(COCO23_NAMES) + tuple(f"{n}_joint" for n in anny_body.joint_names)
    motion = Motion("anny", 30.0, np.arange(t), bend.pose[:t], np.full((t, 6), 0.5), bend.translation[:t], names,
                    np.zeros((t, len(names), 3)), joints_cam=np.zeros((t, len(names), 3)))  # fmt: skip
    with pytest.raises(ValueError, match="body model"):
        denoise(motion, prior=motion_prior)
    clean = denoise(motion, prior=motion_prior, body=anny_body)
    assert clean.joints_cam is None and clean.joints_world.shape == (t, len(names), 3)
    pose, path = (torch.as_tensor(x[:1], dtype=torch.float32) for x in (clean.pose, clean.translation))
    with torch.no_grad():
        pelvis = anny_body(pose, torch.full((1, 6), 0.5), path).joints[0, 0].numpy()
    np.testing.assert_allclose(clean.joints_world[0, len(COCO23_NAMES)], pelvis, atol=1e-5)
    from monocap.errors import ShapeError, ValueRangeError

    with pytest.raises(ShapeError, match="observed_mask"):
        denoise_pose(motion_prior, bend.pose, bend.translation, np.ones((3, 22), bool))
    bad = bend.pose.copy()
    bad[3, 2, 0] = np.nan
    with pytest.raises(ValueRangeError, match="pose"):
        denoise_pose(motion_prior, bad, bend.translation)
    from dataclasses import replace

    with pytest.raises(ValueError, match="10-240 frames/s"):
        denoise(replace(bend, fps=5.0), prior=motion_prior)


def test_denoising_a_clip_at_another_rate_gives_the_same_motion(motion_prior, bend):
    """Every other frame of the score clip (15 frames/s), denoised (resampled to the prior's 30 and back), is
    the clip denoised at 30 on the frames both have; resampling there and back alone changes nearly nothing."""
    from dataclasses import replace

    from monocap.priors.motion import denoise_pose_at_rate, resample_motion, resampling_matrix

    def degrees(a, b):
        turn = Rotation.from_rotvec(a.reshape(-1, 3)).inv() * Rotation.from_rotvec(b.reshape(-1, 3))
        return np.degrees(np.linalg.norm(turn.as_rotvec(), axis=1)).mean()

    pose, path = bend.pose[:240], bend.translation[:240]
    at30 = denoise(replace(bend, pose=pose, translation=path), prior=motion_prior)
    at15 = denoise(replace(bend, pose=pose[::2], translation=path[::2], fps=15.0), prior=motion_prior)
    assert at15.pose.shape == pose[::2].shape and at15.fps == 15.0
    assert degrees(at15.pose, at30.pose[::2]) < 0.5
    assert np.linalg.norm(at15.translation - at30.translation[::2], axis=1).mean() < 0.003
    assert degrees(at15.pose, pose[::2]) > 2  # and it did denoise
    # 24 frames/s: there (192 -> 240 frames, the last one past the clip's end holding its last) and back
    back = resample_motion(*resample_motion(pose[:192], path[:192], resampling_matrix(192, 24, 30, count=240)),
                           resampling_matrix(240, 30, 24, count=192))  # fmt: skip
    assert degrees(back[0], pose[:192]) < 0.5 and np.abs(back[1] - path[:192]).max() < 0.005
    with pytest.raises(ValueError, match="10-240 frames/s"):
        denoise_pose_at_rate(motion_prior, pose, path, 300.0)


def test_prior_file_round_trips_and_bad_files_are_named(motion_prior, tmp_path):
    path = motion_prior.save(tmp_path / "p.pt")
    again = MotionPrior.load(path)
    x = torch.zeros(1, 64, 195)
    m = torch.ones(1, 64, 22)
    assert torch.equal(again.net(x, m), motion_prior.net(x, m)) and again.info == motion_prior.info
    (tmp_path / "bad.pt").write_bytes(b"not a prior")
    from monocap.errors import FormatError

    with pytest.raises(FormatError, match="bad.pt: not a monocap motion prior"):
        MotionPrior.load(tmp_path / "bad.pt")


def test_training_record_is_documented(motion_prior):
    """The shipped prior carries its training record: seed, data, augmentation, losses."""
    info = motion_prior.info
    assert info["config"]["seed"] == 0 and info["config"]["speeds"] == [0.8, 1.0, 1.25]
    assert info["history"][-1]["val_loss"] < info["history"][0]["val_loss"]
    assert info["training_frames"] > 30000 and info["parameters"] < 2_000_000


def test_training_without_the_clips_names_the_folder(tmp_path):
    from monocap.cli import main

    assert main(["train-prior", "--motion", "--clips", str(tmp_path), "--out", str(tmp_path / "p.pt")]) == 1
    assert not (tmp_path / "p.pt").exists()


# -- in the fit -------------------------------------------------------------------------------------------


def test_the_fit_uses_the_motion_prior_at_any_frame_rate_it_takes(anny_body, motion_prior, smoke, caplog):
    from monocap.fit.temporal import FitConfig, fit_sequence
    from monocap.priors.gmm import GMMPrior, default_prior_path
    from monocap.types import Detections

    folder, _ = smoke
    seq = folder / "walk_static"
    det = Detections.load(seq / "detections_gt")
    K = np.load(seq / "gt.npz")["K"]
    prior = GMMPrior.load(default_prior_path("anny"))
    config = FitConfig(stage_iterations=3, init_iterations=3, progress=False)
    for fps in (30.0, 15.0, 24.0, 60.0):  # every other frame of the clip would be 15 frames/s; 24 and 60 resampled
        r = fit_sequence(det.keypoints, K, anny_body, prior, config, motion_prior=motion_prior, fps=fps)
        assert r.terms["motion_prior"] > 0 and np.isfinite(r.pose).all(), fps
    with caplog.at_level(logging.WARNING):
        r = fit_sequence(det.keypoints, K, anny_body, prior, config, motion_prior=motion_prior, fps=5.0)
    assert "motion_prior" not in r.terms and "motion prior left out" in caplog.text


def test_resampling_matrix_known_answers():
    from monocap.priors.motion import resampling_matrix

    assert np.array_equal(resampling_matrix(5, 30, 30), np.eye(5))
    assert np.array_equal(resampling_matrix(5, 30, 15), np.eye(5)[::2])  # every other frame
    a = resampling_matrix(5, 24, 30)  # 4 frame gaps of 1/24 s = 1/6 s: 6 gaps at 30 frames/s
    assert a.shape == (6, 5) and np.allclose(a.sum(axis=1), 1)
    assert np.allclose(a[1], [0.2, 0.8, 0, 0, 0]) and np.allclose(a[5], [0, 0, 0, 0, 1])  # 1/30 s = 0.8 frames
    assert resampling_matrix(1, 24, 30).shape == (1, 1)


def test_the_prior_at_another_rate_sees_the_same_motion(motion_prior, bend):
    """The score clip at 30 frames/s, and every other frame of it (15 frames/s) resampled back: the same
    features (but for the blend's error between frames), the same denoised reference, and float64 gradcheck
    of the resampled energy."""
    from monocap.priors.motion import MotionPriorAtRate

    pose = torch.as_tensor(bend.pose[:121], dtype=torch.float64)
    path = torch.as_tensor(bend.translation[:121], dtype=torch.float64)
    half = motion_prior.at_rate(15.0)
    assert isinstance(half, MotionPriorAtRate) and motion_prior.at_rate(30.0) is motion_prior
    full, resampled = motion_prior.features(pose, path), half.features(pose[::2], path[::2])
    assert resampled.shape == full.shape
    on_frames = (resampled - full)[::2].abs().mean()  # the frames both have: only velocities differ
    between = (resampled - full)[1::2].abs().mean()
    assert on_frames < 0.25 and between < 0.35, (on_frames, between)  # in standard deviations of each feature
    ref_full, ref_half = motion_prior.reference(pose, path), half.reference(pose[::2], path[::2])
    assert (ref_half - ref_full).abs().mean() < 0.25
    small_pose = pose[:5].clone().requires_grad_(True)
    small_path = path[:5].clone().requires_grad_(True)
    target = half.reference(small_pose, small_path)
    assert torch.autograd.gradcheck(lambda p, t: half.energy(p, t, target=target), (small_pose, small_path))
    seen = np.ones((5, motion_prior.num_joints), bool)
    seen[2, 3] = False  # frame 2 at 15 frames/s is frame 4 at 30; frames 3 and 5 blend it
    mask_target = half.reference(small_pose, small_path, torch.as_tensor(seen))
    assert mask_target.shape == target.shape
    with pytest.raises(ValueError, match="10-240 frames/s"):
        motion_prior.at_rate(5.0)


def test_the_prior_says_which_clips_it_cannot_take(motion_prior):
    """One check (``rate_problem``) decides for the fit, the denoiser and the refinement: a known rate of
    10-240 frames/s and at least one of the prior's frame steps."""
    assert motion_prior.rate_problem(30.0, 150) is None
    assert motion_prior.rate_problem(24.0) is None
    assert motion_prior.rate_problem(10.0, 2) is None  # 0.1 s: three of the prior's frame steps
    assert "unknown rate" in motion_prior.rate_problem(None, 150)
    assert "5 frames/s" in motion_prior.rate_problem(5.0, 150)
    assert motion_prior.rate_problem(float("nan")) is not None
    assert "lasting 2 of its frames" in motion_prior.rate_problem(240.0, 8)  # 7/240 s, under 1/30 s
    assert motion_prior.rate_problem(240.0, 9) is None


def test_rotation_log_and_exp_match_scipy():
    """The root filter's closed-form rotation log and exp against scipy's (the slow reference), near identity,
    anywhere, and near a half turn."""
    from monocap.priors.motion import _exp, _log

    rots = Rotation.concatenate([Rotation.random(100, random_state=0), Rotation.from_rotvec([[1e-12, 0, 0],
                                 [0, 3.14, 0], [0.0, 0.0, 0.0]])])  # fmt: skip
    for r in rots:
        np.testing.assert_allclose(_log(r.as_matrix()), r.as_rotvec(), atol=1e-9)
        np.testing.assert_allclose(_exp(r.as_rotvec()), r.as_matrix(), atol=1e-12)


def test_interpolate_frames_is_the_resampling_matrix_product():
    """The two-tap interpolation the fit uses against the dense resampling matrix (values and gradients)."""
    from monocap.priors.motion import interpolate_frames, resampling_matrix, resampling_taps

    for frames, fps, to_fps, count in ((50, 23.976, 30, None), (40, 30, 24, 60), (1, 24, 30, None)):
        x = torch.randn(frames, 4, 3, generator=torch.Generator().manual_seed(frames), dtype=torch.float64)
        a, b = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
        ours = interpolate_frames(a, resampling_taps(frames, fps, to_fps, count))
        dense = torch.einsum("st,tij->sij", torch.as_tensor(resampling_matrix(frames, fps, to_fps, count)), b)
        assert ours.shape == dense.shape
        torch.testing.assert_close(ours, dense, rtol=0, atol=1e-12)
        w = torch.randn(ours.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
        (ours * w).sum().backward()
        (dense * w).sum().backward()
        torch.testing.assert_close(a.grad, b.grad, rtol=0, atol=1e-12)
