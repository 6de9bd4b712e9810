from dataclasses import replace

import numpy as np
import pytest
import torch

from monocap.evaluate.metrics3d import hip_indices, joint_metrics, procrustes_align
from monocap.fit.energy import (
    acceleration,
    body_size,
    bone_depth,
    depth_cue_weights,
    geman_mcclure,
    joint_limits,
    project,
    reprojection,
    velocity_friction,
)
from monocap.fit.limbs import Hinge, hinges
from monocap.layout import COCO23_NAMES
from monocap.priors.gmm import GMMPrior, choose_ridge, default_prior_path, fit_gmm, mirror_body_pose


def test_geman_mcclure_hand_values():
    r2 = torch.tensor([0.0, 100.0**2, 1e12])
    out = geman_mcclure(r2, 100.0)
    assert out[0] == 0 and out[1] == pytest.approx(100.0**2 / 2) and out[2] == pytest.approx(1e4, rel=1e-6)


def test_projection_and_reprojection_hand_values():
    K = torch.tensor([[100.0, 0, 50], [0, 200.0, 20], [0, 0, 1]])
    pts = torch.tensor([[[1.0, 2.0, 4.0], [0.0, 0.0, 2.0]]])
    np.testing.assert_allclose(project(pts, K).numpy(), [[[75.0, 120.0], [50.0, 20.0]]])
    obs = torch.tensor([[[78.0, 124.0, 0.5], [50.0, 20.0, 1.0]]])  # first point 5 px off, confidence 0.5
    expected = 0.5 * (100.0**2 * 25 / (100.0**2 + 25))
    assert reprojection(pts, obs, K, sigma=100.0).item() == pytest.approx(expected, rel=1e-6)


def test_temporal_terms_hand_values():
    x = torch.tensor([[[0.0, 0, 0]], [[1.0, 0, 0]], [[3.0, 0, 0]], [[6.0, 0, 0]]])  # velocity 1, 2, 3
    np.testing.assert_allclose(acceleration(x).numpy(), [1.0, 1.0])
    w = torch.tensor([[1.0], [2.0], [0.0], [1.0]])
    np.testing.assert_allclose(velocity_friction(x, w).numpy(), [2.0 * 1, 0.0 * 4, 1.0 * 9])
    assert acceleration(x[:2]).numel() == 0


def test_bone_depth_hand_values_and_scale_free_cue():
    points = torch.tensor([[[0.0, 0, 4], [0, 0.6, 4.8], [0, 0.6, 4.8]]])  # bone 0 -> 1: depth share 0.8
    cue = torch.tensor([[[1.0, 1, 1], [1, 1.3, 0.6], [1, 1.3, 0.6]]])  # the cue's bone: share -0.8
    bones = torch.tensor([[0, 1], [1, 2]])
    weights = torch.tensor([[0.5, 1.0]])
    r2 = 1.6**2
    # the second bone has no length in either: share 0 against 0, no cost
    assert bone_depth(points, cue, bones, weights).item() == pytest.approx(0.5 * 0.09 * r2 / (0.09 + r2), rel=1e-6)
    # the cue's origin and size do not matter; agreeing with it costs nothing
    moved = cue * 7.0 + torch.tensor([3.0, -2, 5])
    assert bone_depth(points, moved, bones, weights).item() == pytest.approx(
        bone_depth(points, cue, bones, weights).item()
    )
    assert bone_depth(points, points * 0.5 - 1, bones, weights).item() == pytest.approx(0.0, abs=1e-12)
    # a missing cue point (NaN) takes its bones' weights to 0; the others keep the lesser 2D confidence
    holed = cue.clone()
    holed[0, 2] = float("nan")
    w = depth_cue_weights(torch.tensor([[0.9, 0.5, 1.0]]), holed, bones)
    np.testing.assert_allclose(w.numpy(), [[0.5, 0.0]])
    assert bone_depth(points, holed, bones, w).item() == pytest.approx(0.5 * 0.09 * r2 / (0.09 + r2), rel=1e-6)


def test_body_size_hand_value_and_scale_free_smoothness():
    # a chain root -> (1, 0, 0) -> (1, 2, 0): bones of 1 and 2 metres
    joints = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [1, 2, 0]]])
    assert body_size(joints, (-1, 0, 1)).item() == pytest.approx(1.5)
    # the same motion by a body twice as large costs the same once measured in body sizes
    gen = torch.Generator().manual_seed(0)
    motion = torch.randn(5, 3, 3, generator=gen, dtype=torch.float64)
    parents = (-1, 0, 0)
    costs = [acceleration(k * motion / body_size(k * motion, parents)).sum().item() for k in (1.0, 2.0)]
    assert costs[0] == pytest.approx(costs[1], rel=1e-12)
    assert acceleration(2 * motion).sum().item() == pytest.approx(4 * acceleration(motion).sum().item())


def test_joint_limits_penalize_only_the_wrong_way():
    names = ("pelvis", "left_knee", "left_elbow")
    pose = torch.zeros(3, 3, 3)
    pose[0, 1, 0] = 1.0  # knee flexed: allowed
    pose[1, 1, 0] = -0.5  # knee hyper-extended
    pose[2, 2, 0] = 0.3  # elbow hyper-extended (flexion is negative about X)
    pose[2, 1, 1] = 0.5  # knee twisted past the 0.2 margin
    pose[0, 2, 1] = 0.5  # an elbow is not locked: its twist costs nothing
    limits = (Hinge("left_knee", 0, 1.0, locked=True), Hinge("left_elbow", 0, -1.0, locked=False))
    np.testing.assert_allclose(joint_limits(pose, names, limits).numpy(), [0.0, 0.25, 0.09 + 0.09], atol=1e-6)
    # a hinge about another axis, flexing the other way (SMPL's right elbow: +Y)
    pose = torch.zeros(2, 3, 3)
    pose[0, 2, 1], pose[1, 2, 1] = 0.7, -0.4
    limits = (Hinge("left_elbow", 1, 1.0, locked=False),)
    np.testing.assert_allclose(joint_limits(pose, names, limits).numpy(), [0.0, 0.16], atol=1e-6)


def test_hinges_from_the_rest_pose(anny_body, fake_smpl_dir):
    """Anny's arms hang bent and its legs are straight; SMPL's arms are straight out (T-pose). Elbows fold
    forward and knees back, which gives Anny's elbows and knees their flexion about X (negative and
    positive), and SMPL's elbows theirs about Y, negative on the left (+X) and positive on the right, as in
    SMPLify's angle prior."""
    from monocap.body import load_body_model

    table = {h.joint: (h.axis, h.sign, h.locked) for h in hinges(anny_body)}
    assert table == {
        "left_elbow": (0, -1.0, False),
        "right_elbow": (0, -1.0, False),
        "left_knee": (0, 1.0, True),
        "right_knee": (0, 1.0, True),
    }
    table = {h.joint: (h.axis, h.sign, h.locked) for h in hinges(load_body_model("smpl", fake_smpl_dir))}
    assert table == {
        "left_elbow": (1, -1.0, False),
        "right_elbow": (1, 1.0, False),
        "left_knee": (0, 1.0, True),
        "right_knee": (0, 1.0, True),
    }


def test_energy_gradients_float64():
    K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]], dtype=torch.float64)
    pts = (
        torch.randn(2, 5, 3, dtype=torch.float64) * 0.3 + torch.tensor([0, 0, 4.0], dtype=torch.float64)
    ).requires_grad_(True)
    obs = torch.cat([torch.rand(2, 5, 2, dtype=torch.float64) * 600, torch.rand(2, 5, 1, dtype=torch.float64)], -1)
    assert torch.autograd.gradcheck(lambda p: reprojection(p, obs, K), (pts,))
    x = torch.randn(5, 4, 3, dtype=torch.float64, requires_grad=True)
    w = torch.rand(5, 4, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda y: (acceleration(y), velocity_friction(y, w)), (x,))
    cue = torch.randn(5, 4, 3, dtype=torch.float64)
    bones = torch.tensor([[0, 1], [1, 2], [0, 3]])
    bw = torch.rand(5, 3, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda y: bone_depth(y, cue, bones, bw), (x,))


def test_gmm_em_recovers_a_known_mixture():
    rng = np.random.default_rng(0)
    a = rng.normal([0, 0], 0.3, (400, 2))
    b = rng.normal([4, 1], 0.5, (600, 2))
    weights, means, cov = fit_gmm(np.concatenate([a, b]), k=2, seed=1)
    order = np.argsort(means[:, 0])
    np.testing.assert_allclose(weights[order], [0.4, 0.6], atol=0.03)
    np.testing.assert_allclose(means[order], [[0, 0], [4, 1]], atol=0.1)
    np.testing.assert_allclose(np.sqrt(cov[order][:, 0, 0]), [0.3, 0.5], atol=0.05)


def test_trained_pose_prior_prefers_real_poses():
    prior = GMMPrior.load(default_prior_path("anny"))
    assert prior.dim == 63 and len(prior.weights) == 8 and "train" in prior.source
    best = int(np.argmin(prior.log_normalizers))
    assert prior.energy(torch.as_tensor(prior.means[best][None])).item() == pytest.approx(0.0, abs=1e-6)
    rng = np.random.default_rng(0)
    wild = torch.as_tensor(rng.normal(0, 1.0, (20, 63)))
    mild = torch.as_tensor(prior.means[best] + rng.normal(0, 0.05, (20, 63)))
    assert (prior.energy(wild) > prior.energy(mild)).all()


def test_trained_pose_prior_knows_the_held_out_clip(train_clips):
    """Poses the prior never saw cost tens, not hundreds: with a ridge of 1e-3 (no mirror images) the score
    clip's median energy was 152 and the rest pose's 805; trained on three clips (ridge 0.03) 35 and 71; on the
    59 train clips (ridge 0.03) 36 and 35 (the hard-pose score clips 33-60, from 113-228)."""
    from monocap.body import load_body_model
    from monocap.mocap.bvh import read_bvh
    from monocap.mocap.retarget import retarget_bvh
    from monocap.mocap.split import load_split

    body = load_body_model("anny")
    prior = GMMPrior.load(default_prior_path("anny"))
    split = load_split()

    def median_energy(which):
        path = train_clips / "01_01.bvh" if which == "train" else split.score_paths()[0]
        motion = retarget_bvh(read_bvh(path), body, np.full(6, 0.5), fps=30.0, name=path.stem)
        x = torch.as_tensor(motion.pose[::3, 1:].reshape(len(motion.pose[::3]), -1))
        return float(prior.energy(x).median())

    train, score = median_energy("train"), median_energy("score")
    assert train < score < 60, (train, score)
    assert float(prior.energy(torch.zeros(1, 63))[0]) < 100
    assert "mirror" in prior.source and "ridge" in prior.source


def test_mirror_body_pose_mirrors_the_skeleton(anny_body):
    """Posing the mirrored pose gives the mirror image (x -> -x, left <-> right) of the posed joints."""
    names = anny_body.joint_names
    rng = np.random.default_rng(0)
    pose = np.zeros((2, len(names), 3))
    pose[:, 1:] = rng.normal(0, 0.3, (2, len(names) - 1, 3))
    mirrored = pose.copy()
    mirrored[:, 1:] = mirror_body_pose(pose[:, 1:], names[1:])
    np.testing.assert_allclose(mirror_body_pose(mirrored[:, 1:], names[1:]), pose[:, 1:])
    with torch.no_grad():
        a = anny_body(torch.as_tensor(pose, dtype=torch.float32)).joints.double().numpy()
        b = anny_body(torch.as_tensor(mirrored, dtype=torch.float32)).joints.double().numpy()
    swap = [names.index(n.replace("left", "@").replace("right", "left").replace("@", "right")) for n in names]
    expected = a[:, swap] * np.array([-1.0, 1.0, 1.0])
    assert np.abs(b - expected).max() < 0.01  # 1 cm: the rest skeleton is symmetric to within that


def test_choose_ridge_prefers_the_ridge_that_generalizes():
    """Clips from different regions of the space: a tiny ridge overfits each clip's thin spread and the
    left-out clip costs it dearly, so a larger ridge wins."""
    rng = np.random.default_rng(0)
    clips = [
        rng.normal(c, [0.5, 0.01], (200, 2)) @ np.array([[1.0, 0.0], [0.0, 1.0]]) for c in ((0, 0), (0, 0.3), (0, -0.3))
    ]
    ridge, scores = choose_ridge(clips, k=1, ridges=(1e-6, 1e-2))
    assert ridge == 1e-2 and scores[1e-2] > scores[1e-6]
    with pytest.raises(ValueError, match="two groups of training clips"):
        choose_ridge(clips[:1], k=1)
    # held out by group: the two clips of group "a" leave together, so only "b" scores the held-out a's
    ridge, grouped = choose_ridge(clips, k=1, ridges=(1e-6, 1e-2), groups=["a", "a", "b"])
    assert ridge == 1e-2 and set(grouped) == {1e-6, 1e-2}
    with pytest.raises(ValueError, match="two groups"):
        choose_ridge(clips, k=1, groups=["a", "a", "a"])


def test_joint_metrics_known_values_and_invariances():
    """Hand-computed cases of the peers' protocol: the root is the hips' midpoint (joints 1 and 2 here), every
    joint counts (no extra root joint with zero error), acceleration error in m/s^2."""
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(5, 10, 3))
    hips = (1, 2)
    shifted = gt + np.array([0.0, 0.0, 0.1])  # a rigid shift: root-aligned metrics unchanged
    m = joint_metrics(shifted, gt, hips, 30.0)
    assert m["mpjpe_mm"] == pytest.approx(0.0, abs=1e-9) and m["pck150"] == 1.0
    assert m["accel_error_ms2"] == pytest.approx(0.0, abs=1e-9)
    pred = gt.copy()
    pred[:, 3:] += np.array([0.05, 0.0, 0.0])  # 7 of 10 joints 50 mm off, the hips (the root) and joint 0 not
    assert joint_metrics(pred, gt, hips, 30.0)["mpjpe_mm"] == pytest.approx(50 * 7 / 10)
    hip_mid = gt.copy()
    hip_mid[:, [1, 2]] += 0.04  # the hips move: every other joint is 40*sqrt(3) mm off about the new root
    assert joint_metrics(hip_mid, gt, hips, 30.0)["mpjpe_mm"] == pytest.approx(40 * np.sqrt(3) * 8 / 10)
    bump = gt.copy()
    bump[2, 5] += [0.0, 0.01, 0.0]  # one joint 1 cm off in frame 2: second differences 0.01, -0.02, 0.01 m
    assert joint_metrics(bump, gt, hips, 30.0)["accel_error_ms2"] == pytest.approx(0.04 / (3 * 10) * 30**2)
    theta = 0.7
    rot = np.array([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0], [0, 0, 1]])
    similar = 1.7 * gt @ rot.T + 3.0
    assert joint_metrics(similar, gt, hips, 30.0)["pa_mpjpe_mm"] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(procrustes_align(similar, gt), gt, atol=1e-9)


def test_fitter_lands_on_a_synthetic_person(smoke, anny_body):
    """An accuracy floor for the fitter: exact 2D keypoints of the smoke walk, both modes, 10 iterations a stage."""
    from monocap.fit.temporal import FitConfig, fit_sequence
    from monocap.types import Detections

    seq = smoke[0] / "walk_static"
    gt = np.load(seq / "gt.npz")
    names = list(gt["joint_names"])
    gt_joints = gt["joints_cam"][:, [names.index(f"{n}_joint") for n in anny_body.joint_names]]
    keypoints = Detections.load(seq / "detections_gt").keypoints
    prior = GMMPrior.load(default_prior_path("anny"))
    for temporal in (False, True):
        r = fit_sequence(keypoints, gt["K"], anny_body, prior, FitConfig(temporal=temporal, stage_iterations=10))
        with torch.no_grad():
            out = anny_body(torch.as_tensor(r.pose, dtype=torch.float32), torch.as_tensor(r.shape, dtype=torch.float32),
                            torch.as_tensor(r.translation, dtype=torch.float32))  # fmt: skip
        m = joint_metrics(out.joints.double().numpy(), gt_joints, hip_indices(anny_body.joint_names), 30.0)
        # measured: MPJPE 74 / 79 mm, PA-MPJPE 47 / 46 mm, PCK@150 0.94 / 0.94 (per-frame / temporal)
        assert m["mpjpe_mm"] < 95 and m["pa_mpjpe_mm"] < 60 and m["pck150"] > 0.88, m
        px = project(out.keypoints, torch.as_tensor(gt["K"], dtype=torch.float32)).numpy() - keypoints[..., :2]
        assert np.median(np.linalg.norm(px, axis=-1)[keypoints[..., 2] > 0]) < 5.0


def test_fitting_without_a_person_fails_clearly(anny_body):
    from monocap.fit.temporal import FitError, fit_sequence

    empty = np.zeros((5, 23, 3), dtype=np.float32)
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    with pytest.raises(FitError, match="no frame has the four torso keypoints"):
        fit_sequence(empty, K, anny_body, GMMPrior.load(default_prior_path("anny")))


def _walk_seen_exactly(anny_body, frames=40, kind="walk"):
    """A procedural walk (or another ``kind``) of the average body seen by a known static camera: (keypoints
    (T, 23, 3) exact pixels, K, uv (T, 23, 2), joints_cam (T, J, 3), keypoints_cam (T, 23, 3))."""
    from monocap.synth.motions import procedural_motion

    shape = np.full(6, 0.5)
    pose, tr = procedural_motion(kind, anny_body, shape, frames, 30.0, np.random.default_rng(1))
    with torch.no_grad():
        out = anny_body(torch.as_tensor(pose, dtype=torch.float32), torch.as_tensor(shape[None], dtype=torch.float32),
                        torch.as_tensor(tr, dtype=torch.float32))  # fmt: skip
    eye = tr.mean(0) + [0, 0.3, -4.0]
    rot = np.diag([-1.0, -1.0, 1.0])  # the camera looks along world +Z, upright
    kp_cam = (out.keypoints.double().numpy() - eye) @ rot.T
    joints_cam = (out.joints.double().numpy() - eye) @ rot.T
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    uv = kp_cam[..., :2] / kp_cam[..., 2:] * 600 + [320, 240]
    keypoints = np.concatenate([uv, np.ones(uv.shape[:2] + (1,))], -1)
    return keypoints, K, uv, joints_cam, kp_cam


def test_fit_recovers_a_known_motion_from_exact_2d(anny_body):
    """A procedural walk of the average body (the shape prior's centre), seen by a known static camera,
    exact 2D keypoints: both modes recover it to about 25-30 mm MPJPE (measured 27 / 26 mm, per-frame /
    temporal). Not zero: from one view the depth of each limb is decided by the pose prior, which does not
    know this walk; the forearms, swinging in depth, are lifted the wrong way in some frames (PCK 0.96)."""
    from monocap.fit.temporal import FitConfig, fit_sequence

    keypoints, K, uv, joints_cam, _ = _walk_seen_exactly(anny_body)
    prior = GMMPrior.load(default_prior_path("anny"))
    for temporal in (False, True):
        r = fit_sequence(keypoints, K, anny_body, prior, FitConfig(temporal=temporal, progress=False))
        with torch.no_grad():
            fit = anny_body(torch.as_tensor(r.pose, dtype=torch.float32), torch.as_tensor(r.shape, dtype=torch.float32),
                            torch.as_tensor(r.translation, dtype=torch.float32))  # fmt: skip
        m = joint_metrics(fit.joints.double().numpy(), joints_cam, hip_indices(anny_body.joint_names), 30.0)
        assert m["mpjpe_mm"] < 45 and m["pa_mpjpe_mm"] < 40 and m["pck150"] > 0.93, (temporal, m)
        px = project(fit.keypoints, torch.as_tensor(K, dtype=torch.float32)).numpy() - uv
        assert np.linalg.norm(px, axis=-1).mean() < 2.5
        depth = np.abs(fit.joints[:, 0, 2].double().numpy() - joints_cam[:, 0, 2])
        assert depth.mean() < 0.06  # the pelvis depth to about 1.5% at 4 m


def test_a_true_depth_cue_turns_the_limbs_the_right_way(anny_body):
    """The same walk with the detector's 3D keypoints as a cue (here the true ones, about the hips and at
    another size, as MediaPipe gives them): the limbs that exact 2D leaves open in depth are turned the right
    way, and both modes recover the motion far better than without (measured 11 / 9 mm MPJPE, 8 / 6 mm
    PA-MPJPE, per-frame / temporal, against 27 / 26 mm MPJPE). A cue of the wrong shape is refused."""
    from monocap.errors import ShapeError
    from monocap.fit.temporal import FitConfig, fit_sequence

    keypoints, K, _, joints_cam, kp_cam = _walk_seen_exactly(anny_body)
    hips = kp_cam[:, [COCO23_NAMES.index("left_hip"), COCO23_NAMES.index("right_hip")]].mean(1, keepdims=True)
    cue = (kp_cam - hips) * 0.9
    cue[:, COCO23_NAMES.index("left_small_toe")] = np.nan  # missing points are NaN
    prior = GMMPrior.load(default_prior_path("anny"))
    for temporal in (False, True):
        r = fit_sequence(keypoints, K, anny_body, prior, FitConfig(temporal=temporal, progress=False), cue)
        with torch.no_grad():
            fit = anny_body(torch.as_tensor(r.pose, dtype=torch.float32), torch.as_tensor(r.shape, dtype=torch.float32),
                            torch.as_tensor(r.translation, dtype=torch.float32))  # fmt: skip
        m = joint_metrics(fit.joints.double().numpy(), joints_cam, hip_indices(anny_body.joint_names), 30.0)
        assert "depth_cue" in r.terms and m["mpjpe_mm"] < 15 and m["pa_mpjpe_mm"] < 11, (temporal, m)
    with pytest.raises(ShapeError, match="keypoints3d"):
        fit_sequence(keypoints, K, anny_body, prior, FitConfig(progress=False), cue[:-1])


def test_a_person_no_longer_seen_is_held_still(anny_body):
    """The last 15 of 45 frames have no detection (the person left or is hidden): the temporal fit holds the
    body near its last seen place (measured: 1 cm) instead of carrying it on (12 cm without root_friction)."""
    from monocap.fit.temporal import FitConfig, fit_sequence, observed_frames

    keypoints, K, _, _, _ = _walk_seen_exactly(anny_body, frames=45)
    keypoints[30:] = 0
    assert observed_frames(keypoints).tolist() == [True] * 30 + [False] * 15
    r = fit_sequence(keypoints, K, anny_body, GMMPrior.load(default_prior_path("anny")), FitConfig(progress=False))
    walked = np.linalg.norm(r.translation[29] - r.translation[14])  # over the last 15 seen frames
    drift = np.linalg.norm(r.translation[30:] - r.translation[29], axis=1).max()
    assert walked > 0.2 and drift < 0.1 * walked, (walked, drift)  # 0.36 walked without root_friction


def test_a_squat_keeps_its_planted_feet_at_one_depth(anny_body):
    """A procedural squat seen from the front, exact 2D: without the stance term and the planted depth the fitted
    feet slid 0.34 m in depth through each squat (the truth's 0.02 m); with them they keep one depth (measured
    0.07 m) and PA-MPJPE is lower (48.5 against 52.8 mm). What it costs here: the whole body sits farther
    (pelvis depth off by 0.25 against 0.05 m at 4 m), as the folded frames' fit prefers a farther, less folded
    body and the stance now ties the standing frames to them."""
    from monocap.fit.temporal import FitConfig, fit_sequence

    keypoints, K, _, joints_cam, kp_cam = _walk_seen_exactly(anny_body, frames=60, kind="squat")
    prior = GMMPrior.load(default_prior_path("anny"))
    ankles = [COCO23_NAMES.index("left_ankle"), COCO23_NAMES.index("right_ankle")]
    assert np.ptp(kp_cam[:, ankles, 2], axis=0).max() < 0.1  # the truth's feet stay put
    found = {}
    for name, config in (("new", FitConfig(progress=False)), ("old", FitConfig(progress=False, stance=0.0,
                                                                                planted_depth=False))):  # fmt: skip
        r = fit_sequence(keypoints, K, anny_body, prior, config)
        with torch.no_grad():
            fit = anny_body(torch.as_tensor(r.pose, dtype=torch.float32), torch.as_tensor(r.shape, dtype=torch.float32),
                            torch.as_tensor(r.translation, dtype=torch.float32))  # fmt: skip
        m = joint_metrics(fit.joints.double().numpy(), joints_cam, hip_indices(anny_body.joint_names), 30.0)
        slide = np.ptp(fit.keypoints[:, ankles, 2].double().numpy(), axis=0).max()
        depth = np.abs(fit.joints[:, 0, 2].double().numpy() - joints_cam[:, 0, 2]).mean()
        found[name] = (slide, m["pa_mpjpe_mm"], depth)
    (slide, pa, depth), (slide_old, pa_old, _) = found["new"], found["old"]
    assert slide < 0.15 and slide < slide_old / 2, found
    assert pa < pa_old + 2 and depth < 0.4, found


def test_torso_length_sets_the_robust_scale():
    """The reprojection's robust scale is a share of the clip's median torso length in the image: a body
    twice as large in the image tolerates residuals twice as large."""
    from monocap.fit.temporal import FitError, torso_length
    from monocap.layout import COCO23_NAMES

    kp = np.zeros((5, len(COCO23_NAMES), 3))
    for i, length in enumerate((50.0, 60.0, 60.0, 70.0, 500.0)):  # one outlying frame
        for name, x, y in (("left_shoulder", 120, 100), ("right_shoulder", 80, 100), ("left_hip", 115, 100 + length),
                           ("right_hip", 85, 100 + length)):  # fmt: skip
            kp[i, COCO23_NAMES.index(name)] = (x, y, 0.9)
    assert torso_length(kp) == pytest.approx(60.0)
    kp[:, COCO23_NAMES.index("left_hip"), 2] = 0
    with pytest.raises(FitError, match="no frame has the four torso keypoints"):
        torso_length(kp)


def test_train_prior_end_to_end_reproduces_the_shipped_prior(train_clips, tmp_path, capsys):
    """`monocap train-prior` on the split's train clips (the clone's and the Character Creator clips beside
    it: retarget, mirror, EM with the shipped prior's ridge, 0.03, the default) gives
    the prior the package ships, to rounding (relative to each array's scale: numpy and BLAS builds sum in
    different orders, and inverting the covariances amplifies that to a few 1e-6 of the precisions' entries,
    which reach 1e1-1e2); without the clips it names the missing files and writes nothing."""
    from conftest import CMU_CC
    from monocap.cli import main

    out = tmp_path / "prior.npz"
    assert main(["train-prior", "--clips", str(tmp_path), "--out", str(tmp_path / "none.npz")]) == 1
    assert "01_01" in capsys.readouterr().err and not (tmp_path / "none.npz").exists()
    if not CMU_CC.is_dir():
        pytest.skip("the CMU clips on Character Creator's rig are not beside the repo")
    assert main(["train-prior", "--clips", str(train_clips), str(CMU_CC), "--out", str(out)]) == 0
    trained, shipped = GMMPrior.load(out), GMMPrior.load(default_prior_path("anny"))
    assert trained.source == shipped.source and trained.joint_names == shipped.joint_names
    for field in ("weights", "means", "precisions", "log_normalizers"):
        want = getattr(shipped, field)
        np.testing.assert_allclose(getattr(trained, field), want, rtol=1e-5, atol=1e-6 * max(1.0, np.abs(want).max()))


@pytest.mark.slow
def test_a_long_clip_is_fitted_as_one(anny_body):
    """A 700-frame walk solved in three overlapping windows (300 frames, 30 shared) against the same clip solved
    in one window: one shape for the clip, joints close to the one-window fit, and no seam at the window
    borders (the acceleration there is like anywhere else)."""
    from monocap.fit.temporal import FitConfig, fit_sequence

    keypoints, K, _, joints_cam, _ = _walk_seen_exactly(anny_body, frames=700)
    prior = GMMPrior.load(default_prior_path("anny"))
    config = FitConfig(progress=False, window=300)

    def joints(r):
        with torch.no_grad():
            return anny_body(*(torch.as_tensor(x, dtype=torch.float32) for x in (r.pose, r.shape, r.translation)))

    windowed = fit_sequence(keypoints, K, anny_body, prior, config)
    whole = fit_sequence(keypoints, K, anny_body, prior, replace(config, window=700))
    assert np.ptp(windowed.shape, axis=0).max() == 0 and np.ptp(whole.shape, axis=0).max() == 0
    jw, jh = (joints(r).joints.double().numpy() for r in (windowed, whole))
    difference = np.linalg.norm(jw - jh, axis=-1).mean() * 1000
    shape_gap = np.abs(windowed.shape[0] - whole.shape[0]).max()
    hips = hip_indices(anny_body.joint_names)
    mw, mh = (joint_metrics(j, joints_cam, hips, 30.0) for j in (jw, jh))
    accel = np.linalg.norm(jw[2:] - 2 * jw[1:-1] + jw[:-2], axis=-1).mean(-1)  # (T - 2,), frame t + 1
    borders = np.zeros(len(accel), bool)
    for start in (270, 540):  # the overlaps [270, 300) and [540, 570), with the frames on either side
        borders[start - 6 : start + 36] = True
    assert difference < 30 and shape_gap < 0.05, (difference, shape_gap)
    assert mw["mpjpe_mm"] < mh["mpjpe_mm"] + 5 and mw["pa_mpjpe_mm"] < mh["pa_mpjpe_mm"] + 5
    assert accel[borders].max() < 1.5 * np.percentile(accel[~borders], 99)


def test_crossfade_of_two_window_solutions_known_values():
    """Across an overlap of N frames the solution moves from the previous window's to the next one's: frame i
    takes (i + 1) / (N + 1) of the next, by slerp (the shortest arc) and linearly in the translation."""
    from monocap.fit.temporal import crossfade
    from monocap.geometry import slerp_rotvecs

    n = 3
    pose_a, pose_b = np.zeros((n, 2, 3)), np.zeros((n, 2, 3))
    pose_b[:, 0, 2] = np.pi / 2  # joint 0 turns 90 degrees about z; joint 1 is the same in both
    transl_a, transl_b = np.zeros((n, 3)), np.tile([0.4, 0.0, 0.0], (n, 1))
    pose, transl = crossfade(pose_a, transl_a, pose_b, transl_b)
    np.testing.assert_allclose(pose[:, 0, 2], np.pi / 2 * np.array([1, 2, 3]) / 4, atol=1e-12)
    np.testing.assert_allclose(pose[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(transl[:, 0], 0.4 * np.array([1, 2, 3]) / 4, atol=1e-12)
    # slerp takes the shorter way: from +3 rad to -3 rad about z is 0.28 rad through pi, not 6 rad through 0
    half = slerp_rotvecs(np.array([0, 0, 3.0]), np.array([0, 0, -3.0]), 0.5)
    assert np.isclose(abs(half[2]), np.pi) and np.allclose(half[:2], 0)
    np.testing.assert_allclose(slerp_rotvecs(pose_a, pose_b, 1.0), pose_b, atol=1e-12)
