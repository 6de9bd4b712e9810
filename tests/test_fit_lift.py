import numpy as np
import torch
from scipy.spatial.transform import Rotation

from monocap.fit.lift import align_two, lift_limbs, limb_candidates, solve_limb, sphere_on_ray
from monocap.fit.limbs import LIMB_JOINTS, limb_index, rest_hinge
from monocap.geometry import min_rotation_matrix, project_points
from monocap.priors.gmm import GMMPrior, default_prior_path

K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])


def test_sphere_on_ray_hand_values():
    """A bone of length 1 from (0, 0, 5), child seen straight ahead: the near end at depth 4, the far at 6;
    the point between (the bone at least change of depth) is perpendicular to the ray. A ray that misses
    the sphere gives, three times, the sphere's point nearest it."""
    ray = np.array([0.0, 0.0, 1.0])
    p = sphere_on_ray(np.array([0.0, 0.0, 5.0]), ray, np.array(1.0))
    np.testing.assert_allclose(p[0], [0, 0, 4])
    np.testing.assert_allclose(p[1], [0, 0, 6])
    parent = np.array([0.5, 0.0, 5.0])  # the ray passes 0.5 from it: points at 5 -/+ sqrt(0.75)
    p = sphere_on_ray(parent, ray, np.array(1.0))
    np.testing.assert_allclose(p[:2, 2], [5 - np.sqrt(0.75), 5 + np.sqrt(0.75)])
    np.testing.assert_allclose(p[2], [-0.5, 0, 5])  # between: across the ray at the parent's depth
    np.testing.assert_allclose(np.linalg.norm(p - parent, axis=-1), 1.0)
    miss = sphere_on_ray(np.array([2.0, 0.0, 5.0]), ray, np.array(1.0))
    np.testing.assert_allclose(miss, [[1.0, 0, 5]] * 3)


def test_limb_candidates_keep_bone_lengths_and_the_image():
    """Each of the nine candidates keeps both bone lengths; the near and far middles lie on the middle
    keypoint's ray, and from the true middle the near and far ends on the end's ray: they reproject
    exactly. The truth is one of the candidates."""
    rng = np.random.default_rng(0)
    root = np.array([[0.1, -0.2, 4.0]] * 5)
    truth_mid = root + _unit(rng.normal(size=(5, 3))) * 0.3
    truth_end = truth_mid + _unit(rng.normal(size=(5, 3))) * 0.25
    uv = np.stack([_project(truth_mid), _project(truth_end)], axis=1)
    cand = limb_candidates(root, uv, K, np.array([0.3, 0.25]))
    assert cand.shape == (5, 9, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(cand[:, :, 0] - root[:, None], axis=-1), 0.3, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(cand[:, :, 1] - cand[:, :, 0], axis=-1), 0.25, atol=1e-9)
    np.testing.assert_allclose(_project(cand[:, [0, 3], 0]), uv[:, None, 0].repeat(2, 1), atol=1e-6)
    best = np.linalg.norm(cand - np.stack([truth_mid, truth_end], 1)[:, None], axis=-1).sum(-1).argmin(1)
    np.testing.assert_allclose(cand[np.arange(5), best], np.stack([truth_mid, truth_end], 1), atol=1e-9)
    from_truth = (best // 3)[:, None] * 3 + [0, 1]  # the near and far ends from the true middle
    ends = cand[np.arange(5)[:, None], from_truth, 1]
    np.testing.assert_allclose(_project(ends), uv[:, None, 1].repeat(2, 1), atol=1e-6)


def test_min_rotation_and_two_vector_alignment():
    rng = np.random.default_rng(1)
    a, b = _unit(rng.normal(size=(4, 3))), _unit(rng.normal(size=(4, 3)))
    r = min_rotation_matrix(a, b)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", r, a), b, atol=1e-9)
    axis = np.cross(a, b)  # the smallest rotation turns about a x b
    np.testing.assert_allclose(np.einsum("nij,nj->ni", r, axis), axis, atol=1e-9)
    np.testing.assert_allclose(np.einsum("ij,j->i", min_rotation_matrix(a[0], -a[0]), a[0]), -a[0], atol=1e-9)
    truth = Rotation.random(4, random_state=2).as_matrix()
    c = _unit(rng.normal(size=(4, 3)))
    ta, tc = np.einsum("nij,nj->ni", truth, a), np.einsum("nij,nj->ni", truth, c)
    np.testing.assert_allclose(align_two(a, c, ta, tc), truth, atol=1e-9)


def test_solve_limb_recovers_a_bent_limb():
    """A limb posed by a known upper rotation (any swing, a twist under a quarter turn) and a bend about
    its rest hinge that keeps its side: the two-bone solution gives back both rotations, under any parent
    rotation. Bent the other way, it comes out hyperextended (the bend about the hinge reversed), with the
    upper bone and the lower bone still on their targets."""
    rng = np.random.default_rng(3)
    upper0, lower0 = np.array([0.17, -0.19, 0.0]), np.array([0.12, -0.12, 0.15])
    hinge0 = _unit(np.cross(upper0, lower0))
    parent = Rotation.random(6, random_state=4).as_matrix()
    swing = min_rotation_matrix(np.broadcast_to(upper0, (6, 3)), rng.normal(size=(6, 3)))
    twist = Rotation.from_rotvec(_unit(upper0)[None] * rng.uniform(-1.2, 1.2, size=(6, 1))).as_matrix()
    r_upper = swing @ twist
    bend = Rotation.from_rotvec(hinge0[None] * rng.uniform(-0.3, 1.0, size=(6, 1))).as_matrix()
    upper = np.einsum("nij,njk,k->ni", parent, r_upper, upper0)
    lower = np.einsum("nij,njk,nkl,l->ni", parent, r_upper, bend, lower0)
    got_upper, got_lower = solve_limb(parent, upper0, lower0, hinge0, upper, lower)
    np.testing.assert_allclose(got_upper, r_upper, atol=1e-7)
    np.testing.assert_allclose(got_lower, bend, atol=1e-7)
    back = Rotation.from_rotvec(-hinge0[None] * rng.uniform(1.2, 1.5, size=(6, 1))).as_matrix()  # past straight
    lower = np.einsum("nij,njk,nkl,l->ni", parent, r_upper, back, lower0)
    got_upper, got_lower = solve_limb(parent, upper0, lower0, hinge0, upper, lower)
    np.testing.assert_allclose(np.einsum("nij,njk,k->ni", parent, got_upper, upper0), upper, atol=1e-7)
    np.testing.assert_allclose(_unit(np.einsum("nij,njk,nkl,l->ni", parent, got_upper, got_lower, lower0)),
                               _unit(lower), atol=1e-7)  # fmt: skip
    about_hinge = (Rotation.from_matrix(got_lower).as_rotvec() * hinge0).sum(-1)
    assert (about_hinge < 0).all(), about_hinge


def test_lift_limbs_puts_the_limbs_on_their_2d(anny_body):
    """A body with bent arms and legs seen exactly; started from the rest pose, the lifted limbs reproject
    onto their keypoints (to a few pixels: keypoints are not rigidly fixed to their bones) and the limb
    whose keypoints are not detected keeps its rest pose."""
    names = anny_body.joint_names
    t = 3
    pose = np.zeros((t, len(names), 3))
    pose[:, 0] = [np.pi, 0, 0]  # upright, facing the camera
    for name, rotvec in (("left_shoulder", (0.3, 0.2, 0.9)), ("left_elbow", (-1.0, 0, 0)),
                         ("right_shoulder", (-0.6, 0, -0.5)), ("right_elbow", (-0.7, 0, 0)),
                         ("left_hip", (-0.9, 0, 0.2)), ("left_knee", (1.2, 0, 0))):  # fmt: skip
        pose[:, names.index(name)] = rotvec
    pose[1:, names.index("left_shoulder"), 2] += [0.1, 0.2]
    transl = np.array([[0.0, 0.1, 4.0]] * t)
    kp_cam = _keypoints_cam(anny_body, pose, transl)
    keypoints = np.concatenate([_project(kp_cam), np.ones((t, 23, 1))], axis=-1)
    right_leg = limb_index()[3]
    keypoints[:, right_leg[1], 2] = 0.0  # right knee not detected
    prior = GMMPrior.load(default_prior_path("anny"))
    rest_body = np.zeros((t, len(names) - 1, 3))
    rest = _keypoints_cam(anny_body, np.concatenate([pose[:, :1], rest_body], 1), transl)
    rest_px = np.linalg.norm(_project(rest) - keypoints[..., :2], axis=-1)
    assert rest_px[:, limb_index()[:3, 1:].reshape(-1)].min() > 15  # the rest pose is far off
    for temporal in (False, True):
        body = lift_limbs(keypoints, K, anny_body, prior, pose[:, 0], transl, rest_body, temporal=temporal)
        got = _keypoints_cam(anny_body, np.concatenate([pose[:, :1], body], 1), transl)
        px = np.linalg.norm(_project(got) - keypoints[..., :2], axis=-1)
        lifted = limb_index()[:3, 1:].reshape(-1)
        assert px[:, lifted].max() < 12, (temporal, px[:, lifted].round(1))
        for joint in LIMB_JOINTS[3]:
            np.testing.assert_array_equal(body[:, names.index(joint) - 1], 0.0)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _project(points):
    return project_points(points, K)


def _keypoints_cam(anny_body, pose, transl):
    """(T, J, 3) pose and (T, 3) translation of the neutral body -> its (T, 23, 3) keypoints, camera frame."""
    t = len(pose)
    with torch.no_grad():
        out = anny_body(torch.as_tensor(pose, dtype=torch.float32), anny_body.neutral_shape(t),
                        torch.as_tensor(transl, dtype=torch.float32))  # fmt: skip
    return out.keypoints.double().numpy()


def test_a_bone_along_its_ray_has_no_degenerate_candidate():
    p = sphere_on_ray(np.array([0.0, 0.0, 5.0]), np.array([0.0, 0.0, 1.0]), np.array(1.0))
    np.testing.assert_allclose(p[2], [0, 0, 4])


def test_rest_hinge_of_bent_and_straight_limbs():
    """A bent rest limb bends about its plane's normal; a straight one (a leg, a T-pose arm) about the axis
    that folds its lower bone the given way: a knee's shin back, a T-pose elbow's forearm forward."""
    np.testing.assert_allclose(
        rest_hinge(np.array([1.0, 0, 0]), np.array([0, -1.0, 0]), np.array([0, 0, 1.0])), [0, 0, -1]
    )
    leg = rest_hinge(np.array([0, -0.4, 0]), np.array([0, -0.4, 0.001]), np.array([0, 0, -1.0]))
    np.testing.assert_allclose(leg, [1, 0, 0], atol=1e-12)  # +x: a positive knee rotation folds the shin back
    arm = rest_hinge(np.array([0.3, 0, 0]), np.array([0.25, 0, 0]), np.array([0, 0, 1.0]))
    forearm = Rotation.from_rotvec(arm * 0.5).apply([1.0, 0, 0])
    assert forearm[2] > 0.4  # folding forward


def test_a_depth_cue_chooses_which_way_the_arm_points(anny_body):
    """An arm reaching towards the camera and its mirror image reaching away look the same; the detector's
    3D keypoints (any origin and size) tell the lift which it is, either way round."""
    names = anny_body.joint_names
    t = 2
    pose = np.zeros((t, len(names), 3))
    pose[:, 0] = [np.pi, 0, 0]  # facing the camera
    pose[:, names.index("left_shoulder")] = (-0.8, 0, 0.3)
    pose[:, names.index("left_elbow")] = (-0.6, 0, 0)
    transl = np.array([[0.0, 0.1, 4.0]] * t)
    kp_cam = _keypoints_cam(anny_body, pose, transl)
    keypoints = np.concatenate([_project(kp_cam), np.ones((t, 23, 1))], axis=-1)
    a, b, c = limb_index()[0]
    prior = GMMPrior.load(default_prior_path("anny"))
    rest_body = np.zeros((t, len(names) - 1, 3))
    truth = np.sign(kp_cam[:, [b, c], 2] - kp_cam[:, [a, b], 2])  # (T, 2): each bone's way along z
    for way in (1.0, -1.0):
        cue = (kp_cam - kp_cam[:, :1]) * [0.5, 0.5, 0.5 * way] + 3.0  # mirrored in depth for way -1
        body = lift_limbs(keypoints, K, anny_body, prior, pose[:, 0], transl, rest_body, cue=cue, cue_weight=3e4)
        g = _keypoints_cam(anny_body, np.concatenate([pose[:, :1], body], 1), transl)
        np.testing.assert_array_equal(np.sign(g[:, [b, c], 2] - g[:, [a, b], 2]), truth * way)
        px = np.linalg.norm(_project(g[:, [b, c]]) - keypoints[:, [b, c], :2], axis=-1)
        assert px.max() < 12, px
