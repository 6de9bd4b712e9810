import numpy as np
import pytest

from conftest import TRAIN_CLIPS as CMU
from monocap.mocap.bvh import BvhClip, BvhError, bvh_forward_kinematics, read_bvh, write_bvh


def _chain(motion):
    """Root (6 channels) -> upper (ZYX) -> lower (ZYX) -> end site, offsets along +X."""
    return BvhClip(
        names=("root", "upper", "lower"),
        parents=np.array([-1, 0, 1]),
        offsets=np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]]),
        channels=(
            ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"),
            ("Zrotation", "Yrotation", "Xrotation"),
            ("Zrotation", "Yrotation", "Xrotation"),
        ),
        end_sites=np.array([[0.5, 0, 0]]),
        end_parents=np.array([2]),
        frame_time=1 / 30,
        motion=np.asarray(motion, dtype=np.float64),
    )


def test_forward_kinematics_known_poses():
    clip = _chain([[0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0], [1, 2, 3, 90, 0, 0, 0, 0, 0, -90, 0, 0]])
    _, pos, ends = bvh_forward_kinematics(clip)
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [1, 0, 0], [3, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(ends[0], [[3.5, 0, 0]], atol=1e-12)
    # Frame 1: root moved to (1,2,3) and turned 90 deg about Z (x -> y); the lower joint turns back -90.
    np.testing.assert_allclose(pos[1], [[1, 2, 3], [1, 3, 3], [1, 5, 3]], atol=1e-12)
    np.testing.assert_allclose(ends[1], [[1.5, 5, 3]], atol=1e-12)


def test_channel_order_is_respected():
    # Z then X (intrinsic): Rz(90) @ Rx(90) maps the child offset +X to +Y; the other order would differ.
    clip = _chain([[0, 0, 0, 90, 0, 90, 0, 0, 0, 0, 0, 0]])
    _, pos, _ = bvh_forward_kinematics(clip)
    np.testing.assert_allclose(pos[0, 1], [0, 1, 0], atol=1e-12)


def test_axis_rotations_follow_the_right_hand_rule():
    # Ry(+90) takes +X to -Z, Rx(+90) takes +Y to +Z, Rz(+90) takes +X to +Y (as scipy says too).
    from scipy.spatial.transform import Rotation

    for axis, angles in (("Y", [0, 0, 0, 0, 90, 0]), ("X", [0, 0, 0, 0, 0, 90]), ("Z", [0, 0, 0, 90, 0, 0])):
        clip = _chain([angles + [0] * 6])
        _, pos, _ = bvh_forward_kinematics(clip)
        expected = Rotation.from_euler(axis, 90, degrees=True).apply([1.0, 0, 0])
        np.testing.assert_allclose(pos[0, 1], expected, atol=1e-12)


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    clip = _chain(rng.uniform(-90, 90, size=(5, 12)))
    back = read_bvh(write_bvh(tmp_path / "c.bvh", clip))
    assert back.names == clip.names and back.channels == clip.channels
    np.testing.assert_array_equal(back.parents, clip.parents)
    np.testing.assert_allclose(back.motion, clip.motion, atol=1e-6)
    np.testing.assert_allclose(bvh_forward_kinematics(back)[1], bvh_forward_kinematics(clip)[1], atol=1e-5)
    assert back.fps == pytest.approx(30.0, rel=1e-5)


def test_reads_the_cmu_clips():
    clip = read_bvh(CMU / "01_01.bvh")
    assert clip.num_frames == 2752 and len(clip.names) == 31 and clip.fps == pytest.approx(120, rel=1e-3)
    _, pos, _ = bvh_forward_kinematics(clip)
    assert np.isfinite(pos).all()
    assert clip.names[0] == "Hips" and "LeftFoot" in clip.names


def test_bad_files_give_clear_errors(tmp_path):
    with pytest.raises(BvhError, match="no such BVH file"):
        read_bvh(tmp_path / "missing.bvh")
    good = write_bvh(tmp_path / "good.bvh", _chain(np.zeros((4, 12)))).read_text()
    cases = {
        "truncated": (good.rsplit("\n", 3)[0] + "\n", "truncated"),
        "nomotion": (good.split("MOTION")[0], "no MOTION"),
        "badnumber": (good.replace("OFFSET 1.000000", "OFFSET one", 1), "bad number"),
        "unclosed": (good.replace("}\nMOTION", "MOTION"), "not closed"),
        "shortrow": (good.rstrip("\n").rsplit(" ", 1)[0] + "\n", "does not have 12 values"),
        "notbvh": ("hello MOTION", "HIERARCHY"),
    }
    for name, (text, message) in cases.items():
        (tmp_path / f"{name}.bvh").write_text(text)
        with pytest.raises(BvhError, match=message):
            read_bvh(tmp_path / f"{name}.bvh")
