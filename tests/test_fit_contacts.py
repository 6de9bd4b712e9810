"""Foot contacts from 2D, the contact / ground / balance terms, the orientation hypotheses of the
initialization, and the grounded procedural motions that produce planted feet in the first place."""

import numpy as np
import pytest
import torch

from monocap.errors import ShapeError
from monocap.fit.contacts import FOOT_KEYPOINTS, foot_contacts_2d, true_runs
from monocap.fit.energy import balance, contact_sliding, ground_distance, stance_ids, stance_spread
from monocap.fit.ground import planted_depth_factors
from monocap.fit.temporal import FitError
from monocap.layout import COCO23_NAMES


def _person(t: int) -> np.ndarray:
    """(T, 23, 3) keypoints of a still person 300 px tall, confidence 1."""
    kp = np.zeros((t, len(COCO23_NAMES), 3))
    kp[..., 0] = 320 + np.linspace(-30, 30, len(COCO23_NAMES))
    kp[..., 1] = np.linspace(100, 400, len(COCO23_NAMES))
    kp[..., 2] = 1.0
    return kp


def test_contacts_from_2d_stationarity():
    t = 60
    kp = _person(t)
    left = [COCO23_NAMES.index(n) for n in FOOT_KEYPOINTS[0]]
    right = [COCO23_NAMES.index(n) for n in FOOT_KEYPOINTS[1]]
    # The right foot swings (60 px per frame) in frames 20-39, up then down: a jump-like apex at frame 30.
    swing = np.zeros(t)
    swing[20:40] = np.minimum(np.arange(20), np.arange(20)[::-1]) * 6.0
    kp[:, right, 1] -= swing[:, None]
    c = foot_contacts_2d(kp, smooth=0)
    assert c.shape == (t, 2) and c.dtype == bool
    assert c[:, 0].all()  # the left foot never moves
    assert c[:10, 1].all() and c[-10:, 1].all()
    assert not c[24:37, 1].any()  # in the air, the apex (frame 30) included
    # Jitter of 1% of the height does not break a planted foot once smoothed.
    rng = np.random.default_rng(0)
    noisy = kp.copy()
    noisy[..., :2] += rng.normal(0, 3.0, noisy[..., :2].shape)
    assert foot_contacts_2d(noisy)[:, 0].mean() > 0.9
    # No evidence, no contact; bad shapes are refused.
    kp[:, left, 2] = 0.0
    assert not foot_contacts_2d(kp)[:, 0].any()
    with pytest.raises(ShapeError):
        foot_contacts_2d(np.zeros((5, 17, 3)))


def test_a_foot_hidden_between_two_stances_at_one_place_stays_planted():
    """A still person whose feet are hidden in frames 25-40 (someone walks past in front): planted before and
    after at the same pixels, so planted while hidden; moved 40 px while hidden (a step), or hidden too long,
    not; the frames next to the gap, whose windows reach into it, are bridged too."""
    t = 70
    kp = _person(t)
    feet = [COCO23_NAMES.index(n) for side in FOOT_KEYPOINTS for n in side]
    kp[25:41, feet, 2] = 0.0
    c = foot_contacts_2d(kp, smooth=0, bridge_unseen=0)
    assert not c[25:41].any() and not c[22:25].all()  # without the bridge: nothing there
    c = foot_contacts_2d(kp, smooth=0)
    assert c.all()
    assert not foot_contacts_2d(kp, smooth=0, bridge_unseen=10)[25:41].any()  # 16 frames hidden: too long
    moved = kp.copy()
    right = [COCO23_NAMES.index(n) for n in FOOT_KEYPOINTS[1]]
    moved[41:, right, 0] += 40.0  # the right foot stepped while hidden (40 px of a 300 px person)
    c = foot_contacts_2d(moved, smooth=0)
    assert c[25:41, 0].all() and not c[25:41, 1].any()


def test_stances_and_their_spread_hand_values():
    assert true_runs(np.array([1, 1, 0, 1, 0, 0, 1], bool)) == [(0, 2), (3, 4), (6, 7)]
    assert true_runs(np.zeros(3, bool)) == [] and true_runs(np.ones(2, bool)) == [(0, 2)]
    planted = np.array([[1, 0], [1, 1], [0, 1], [1, 1], [1, 0]], dtype=bool)
    ids = stance_ids(planted)
    # point 0: frames 0-1 (stance 0), frames 3-4 (stance 1); point 1: frames 1-3 (stance 2)
    np.testing.assert_array_equal(ids, [[0, -1], [0, 2], [-1, 2], [1, 2], [1, -1]])
    np.testing.assert_array_equal(stance_ids(planted, least=3), [[-1, -1], [-1, 0], [-1, 0], [-1, 0], [-1, -1]])
    x = torch.zeros(5, 2, 3, dtype=torch.float64)
    x[0, 0, 2], x[1, 0, 2] = 0.0, 0.2  # stance 0: mean 0.1 -> 2 x 0.01
    x[3, 0, 0], x[4, 0, 0] = 1.0, 1.0  # stance 1: still -> 0
    x[1, 1, 1], x[2, 1, 1], x[3, 1, 1] = 0.0, 0.3, 0.6  # stance 2: mean 0.3 -> 0.09 + 0 + 0.09
    x[2, 0, 0] = 5.0  # not planted: not counted
    got = stance_spread(x, torch.as_tensor(ids))
    assert got.item() == pytest.approx(0.02 + 0.18)
    assert stance_spread(x, torch.full((5, 2), -1)).item() == 0.0
    # A slow drift costs more than frame to frame: 0.1 m a frame over 10 frames.
    drift = torch.zeros(10, 1, 3, dtype=torch.float64)
    drift[:, 0, 2] = torch.arange(10) * 0.1
    ones = torch.ones(10, 1, dtype=torch.float64)
    spread = stance_spread(drift, torch.as_tensor(stance_ids(np.ones((10, 1), bool)))).item()
    assert spread == pytest.approx(((np.arange(10) * 0.1 - 0.45) ** 2).sum())
    assert spread > 8 * contact_sliding(drift, ones).sum().item()


def test_planted_feet_give_each_frame_the_depth_of_its_stance():
    """Two feet planted over frames 0-9 at 4 m, the initialization putting frames 5-7 (a bow) 20% too far: those
    frames are brought back so that the feet keep their stance's depth (the pelvis 1 m above them moves along its
    ray); a frame with no planted foot keeps its factor 1; factors are held within 1 +- clip."""
    t = 10
    pelvis = np.tile([0.0, -0.5, 4.0], (t, 1))
    pelvis[5:8] *= 1.2
    feet = pelvis[:, None] + np.array([[-0.1, 1.0, 0.0], [0.1, 1.0, 0.0]])  # (T, 2, 3)
    planted = np.ones((t, 2), bool)
    planted[9] = False
    s = planted_depth_factors(feet, planted, pelvis)
    np.testing.assert_allclose(s[:5], 1.0)
    np.testing.assert_allclose(s[5:8], 1 + (4.0 - 4.8) / 4.8)  # back to 4 m
    assert s[9] == 1.0
    moved = pelvis * s[:, None]
    np.testing.assert_allclose((feet + (moved - pelvis)[:, None])[:9, :, 2], 4.0)
    assert planted_depth_factors(feet, planted, pelvis, clip=0.1)[6] == pytest.approx(0.9)


def test_contact_terms_hand_values():
    x = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0]], [[0.0, 0.1, 0], [1.0, 0, 2]], [[0.0, 0.4, 0], [1.0, 0, 2]]])
    c = torch.tensor([[1.0, 1.0], [1.0, 0.0], [1.0, 1.0]])
    # Point 0 planted throughout: 0.1^2 then 0.3^2; point 1 leaves contact at frame 1: nothing counts.
    np.testing.assert_allclose(contact_sliding(x, c).numpy(), [0.01, 0.09], rtol=1e-6)
    # Plane y = 0.1 (normal given unnormalized): distances 0.1, 0.0, 0.3 for point 0; point 1's 0.1 where planted.
    d = ground_distance(x, c, torch.tensor([0.0, 2.0, 0.0]), torch.tensor(-0.1))
    np.testing.assert_allclose(d.numpy(), [0.01 + 0.01, 0.0, 0.09 + 0.01], rtol=1e-6, atol=1e-9)
    robust = ground_distance(x, c, torch.tensor([0.0, 2.0, 0.0]), torch.tensor(-0.1), sigma=0.1)
    gm = lambda r2: 0.01 * r2 / (0.01 + r2)  # noqa: E731 - Geman-McClure at sigma = 0.1 m
    np.testing.assert_allclose(robust.numpy(), [2 * gm(0.01), 0.0, gm(0.09) + gm(0.01)], rtol=1e-6, atol=1e-9)
    step = ground_distance(x + torch.tensor([0.0, 2.5, 0.0]), c, torch.tensor([0.0, 1.0, 0.0]), torch.tensor(0.0), 0.1)
    assert (step <= 2 * 0.01 + 1e-9).all()  # contacts on a level 2.5 m away cost at most sigma^2 each
    pelvis = torch.tensor([[0.5, 1.0, 0.0], [0.0, 1.0, 0.0], [0.5, 5.0, 1.0]])
    b = balance(pelvis, x, c, torch.tensor([0.0, 1.0, 0.0]), margin=0.25)
    # Frame 0: centroid (0.5, 0, 0), horizontal distance 0; frame 1: only point 0 -> 0; frame 2: centroid
    # (0.5, 0.2, 1) -> horizontal 0 (the vertical offset is not counted).
    np.testing.assert_allclose(b.numpy(), [0.0, 0.0, 0.0], atol=1e-9)
    far = balance(torch.tensor([[1.5, 1.0, 0.0]]), x[:1], c[:1], torch.tensor([0.0, 1.0, 0.0]), margin=0.25)
    assert far.item() == pytest.approx((1.0 - 0.25) ** 2)
    none = balance(pelvis[:1], x[:1], torch.zeros(1, 2), torch.tensor([0.0, 1.0, 0.0]))
    assert none.item() == 0.0


def test_contact_terms_gradients_float64():
    torch.manual_seed(0)
    x = torch.randn(6, 4, 3, dtype=torch.float64, requires_grad=True)
    c = (torch.rand(6, 4, dtype=torch.float64) > 0.3).double()
    n = torch.randn(3, dtype=torch.float64, requires_grad=True)
    d = torch.randn((), dtype=torch.float64, requires_grad=True)
    p = (torch.randn(6, 3, dtype=torch.float64) * 2).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda y: contact_sliding(y, c), (x,))
    ids = torch.as_tensor(stance_ids(c.numpy() > 0))
    assert torch.autograd.gradcheck(lambda y: stance_spread(y, ids), (x,))
    assert torch.autograd.gradcheck(lambda y, nn, dd: ground_distance(y, c, nn, dd), (x, n, d))
    assert torch.autograd.gradcheck(lambda y, nn, dd: ground_distance(y, c, nn, dd, sigma=0.5), (x, n, d))
    assert torch.autograd.gradcheck(lambda pp, y, nn: balance(pp, y, c, nn, margin=0.1), (p, x, n))


def test_initialization_finds_the_heading(anny_body):
    """Rest-pose keypoints seen at known headings: the closed-form hypotheses find each heading within the
    30-degree grid's half step, and the temporal (Viterbi) path does not flip on a frame with a bad guess."""
    from scipy.spatial.transform import Rotation

    from monocap.fit.temporal import torso_init

    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    yaws = np.deg2rad(np.array([-100.0, -40, 0, 25, 70, 150, 200]))
    with torch.no_grad():
        rest = anny_body(anny_body.zero_pose(1)).keypoints[0].double().numpy()
    facing = Rotation.from_rotvec([np.pi, 0, 0])
    frames = []
    for yaw in yaws:
        cam = (facing * Rotation.from_rotvec([0, yaw, 0])).apply(rest) + [0.2, 0.1, 4.0]
        uv = cam[:, :2] / cam[:, 2:] * 600 + 320 - [0, 80]
        frames.append(np.concatenate([uv, np.ones((len(uv), 1))], 1))
    kp = np.stack(frames)
    orient, transl, _ = torso_init(kp, K, anny_body)
    for yaw, rv in zip(yaws, orient, strict=True):
        got = (facing.inv() * Rotation.from_rotvec(rv)).apply([0, 0, 1.0])
        err = np.degrees(np.arccos(np.clip(got @ [np.sin(yaw), 0, np.cos(yaw)], -1, 1)))
        assert err < 16, (np.degrees(yaw), err)
    np.testing.assert_allclose(transl[:, 2], 4.0, rtol=0.08)
    # A still person, one frame's head keypoints mirrored: per frame it may flip, the temporal path does not.
    still = np.repeat(kp[3:4], 9, axis=0)
    head = [COCO23_NAMES.index(n) for n in ("nose", "left_eye", "right_eye", "left_ear", "right_ear")]
    centre = still[4, [5, 6], 0].mean()
    still[4, head, 0] = 2 * centre - still[4, head, 0]
    o_f, _, _ = torso_init(still, K, anny_body)
    o_t, _, _ = torso_init(still, K, anny_body, temporal=True)
    assert not np.allclose(o_f[4], o_f[3], atol=1e-3)  # the per-frame choice follows the mirrored head
    assert np.allclose(o_t, o_t[0], atol=1e-9)


def test_initialization_gives_no_depth_to_a_torso_it_cannot_size(anny_body):
    """A person facing the camera, upside down in one frame (mid-flip): no hypothesis is upside down, each
    sees that torso mirrored and cannot size it. The frame takes its neighbours' depth (it used to get the
    scale's floor: 1000 m, then the fit's energy overflowed on a real video)."""
    from scipy.spatial.transform import Rotation

    from monocap.fit.temporal import torso_init

    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    with torch.no_grad():
        rest = anny_body(anny_body.zero_pose(1)).keypoints[0].double().numpy()
    cam = Rotation.from_rotvec([np.pi, 0, 0]).apply(rest) + [0.1, 0.2, 4.0]
    uv = cam[:, :2] / cam[:, 2:] * 600 + [320, 240]
    kp = np.repeat(np.concatenate([uv, np.ones((len(uv), 1))], 1)[None], 9, axis=0)
    pelvis = np.array([0.1, 0.2]) / 4.0 * 600 + [320, 240]
    kp[4, :, :2] = 2 * pelvis - kp[4, :, :2]  # turned 180 degrees in the image about the pelvis
    for temporal in (False, True):
        _, transl, _ = torso_init(kp, K, anny_body, temporal=temporal)
        np.testing.assert_allclose(transl[:, 2], 4.0, rtol=0.05)
    with pytest.raises(FitError, match="sized"):
        torso_init(kp[4:5], K, anny_body)


def _seen_at_4m(body, pose: np.ndarray) -> np.ndarray:
    """(T, J, 3) poses with the pelvis at (0.1, 0.2, 4.0) m -> (T, 23, 3) exact keypoints, f = 600, 640x480."""
    with torch.no_grad():
        cam = body(torch.as_tensor(pose, dtype=torch.float32), translation=torch.tensor([[0.1, 0.2, 4.0]] * len(pose)))
    kp_cam = cam.keypoints.double().numpy()
    uv = kp_cam[..., :2] / kp_cam[..., 2:] * 600 + [320, 240]
    return np.concatenate([uv, np.ones(uv.shape[:2] + (1,))], -1)


def _side_and_three_quarters_at_4m(body, body_pose: np.ndarray) -> np.ndarray:
    """(J - 1, 3) body pose -> (2, 23, 3) exact keypoints of it upright, seen from the side and at three quarters
    (:func:`_seen_at_4m`)."""
    from scipy.spatial.transform import Rotation

    pose = np.zeros((2, len(body.joint_names), 3))
    for i, yaw in enumerate((np.pi / 2, np.pi / 4)):
        pose[i, 0] = (Rotation.from_rotvec([np.pi, 0, 0]) * Rotation.from_rotvec([0, yaw, 0])).as_rotvec()
        pose[i, 1:] = body_pose
    return _seen_at_4m(body, pose)


def test_initialization_tells_squatting_from_standing(anny_body):
    """Keypoints of a squat and of a stand, facing the camera at 4 m: the hypotheses pick each posture (the
    knees bent or straight) and the depth within 5%; with the standing posture alone the squat's depth is
    more than twice as far off (the folded body looks small, so far away)."""
    from scipy.spatial.transform import Rotation

    from monocap.fit.temporal import POSTURES, posture_body, torso_init

    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    names = anny_body.joint_names
    squat = posture_body(POSTURES[1], names) * 1.1  # a little deeper than the hypothesis
    pose = np.zeros((2, len(names), 3))
    pose[:, 0] = Rotation.from_rotvec([np.pi, 0, 0]).as_rotvec()
    pose[0, 1:] = squat
    kp = _seen_at_4m(anny_body, pose)
    _, transl, body = torso_init(kp, K, anny_body)
    knee = names.index("left_knee") - 1
    assert body[0, knee, 0] > 1.0 and abs(body[1, knee, 0]) < 1e-9  # squatting, then standing
    np.testing.assert_allclose(transl[:, 2], 4.0, rtol=0.05)
    _, alone, _ = torso_init(kp, K, anny_body, postures=POSTURES[:1])
    assert abs(alone[0, 2] - 4.0) > 2 * abs(transl[0, 2] - 4.0)  # measured: 4.31 m alone, 4.00 m with the squat


def test_initialization_tells_sitting_from_squatting(anny_body):
    """Keypoints of a seated body (thighs level, shins down, a little off the hypothesis), seen from the side
    and at three quarters at 4 m: the hypotheses pick the sitting posture and the depth within 5%; without it
    (standing and squatting only) the body is started standing and more than twice as far off."""
    from monocap.fit.temporal import POSTURES, posture_body, torso_init

    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    names = anny_body.joint_names
    kp = _side_and_three_quarters_at_4m(anny_body, posture_body(POSTURES[2], names) * 0.9)
    _, transl, body = torso_init(kp, K, anny_body)
    hip, knee = names.index("left_hip") - 1, names.index("left_knee") - 1
    np.testing.assert_allclose(body[:, hip, 0], -np.pi / 2)  # sitting, both views
    np.testing.assert_allclose(body[:, knee, 0], np.pi / 2)
    np.testing.assert_allclose(transl[:, 2], 4.0, rtol=0.05)
    _, without, started = torso_init(kp, K, anny_body, postures=POSTURES[:2])
    assert (started[:, hip, 0] == 0).all()  # started standing
    # measured: 3.98 / 3.91 m with the sitting posture, 4.57 / 4.34 m without
    assert (np.abs(without[:, 2] - 4.0) > 2 * np.abs(transl[:, 2] - 4.0)).all()


def test_initialization_tells_a_deep_squat_from_sitting(anny_body):
    """Keypoints of a deep squat (a little off the hypothesis), seen from the side and at three quarters at 4 m:
    the hypotheses pick the deep squat and the depth within 5%; without it (standing, squatting and sitting)
    the body is started seated (its depth as near: 4.02 / 4.03 m against 4.00 / 3.92 m; what the deep squat
    changes is where the fit starts the legs from)."""
    from monocap.fit.temporal import POSTURES, posture_body, torso_init

    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    names = anny_body.joint_names
    kp = _side_and_three_quarters_at_4m(anny_body, posture_body(POSTURES[3], names) * 0.95)
    _, transl, body = torso_init(kp, K, anny_body)
    knee = names.index("left_knee") - 1
    np.testing.assert_allclose(body[:, knee, 0], np.deg2rad(140))  # the deep squat, both views
    np.testing.assert_allclose(transl[:, 2], 4.0, rtol=0.05)
    _, _, started = torso_init(kp, K, anny_body, postures=POSTURES[:3])
    np.testing.assert_allclose(started[:, knee, 0], np.pi / 2)  # seated


def test_procedural_motions_keep_the_stance_foot_planted(anny_body):
    from monocap.synth.motions import procedural_motion

    shape = np.full(6, 0.5)
    for kind in ("walk", "squat"):
        pose, tr = procedural_motion(kind, anny_body, shape, 60, 30.0, np.random.default_rng(2))
        with torch.no_grad():
            kp = (
                anny_body(
                    torch.as_tensor(pose, dtype=anny_body.dtype),
                    torch.as_tensor(shape[None], dtype=anny_body.dtype),
                    torch.as_tensor(tr, dtype=anny_body.dtype),
                )
                .keypoints.double()
                .numpy()
            )
        soles = np.stack([kp[:, [17, 19, 21]], kp[:, [18, 20, 22]]], 1)  # (T, 2, 3, 3)
        stance = soles[..., 1].min(-1).argmin(1)
        centre = soles.mean(2)
        rows = np.arange(1, len(stance))
        slide = np.linalg.norm((centre[rows, stance[1:]] - centre[rows - 1, stance[1:]])[:, [0, 2]], axis=-1)
        assert np.abs(soles[..., 1].min(axis=(1, 2))).max() < 1e-3  # on the ground
        assert np.median(slide) < 1e-4 and slide.max() < 0.02, (kind, slide.max())
    assert np.ptp(tr[:, [0, 2]], axis=0).max() < 0.5  # a squat stays (about) on the spot
