import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from conftest import CMU_CC, TRAIN_CLIPS
from monocap.mocap.bvh import BvhClip, BvhError, bvh_forward_kinematics, read_bvh, write_bvh
from monocap.mocap.retarget import RetargetError, resolve_joint_map, retarget_bvh
from monocap.mocap.split import MocapSplit, clip_name, load_split, score_dir
from monocap.synth.motions import PROCEDURAL, procedural_motion

# CMU-style names for the fitting joints, used to write test BVH files from the Anny skeleton.
CMU_NAMES = {
    "pelvis": "Hips", "left_hip": "LeftUpLeg", "right_hip": "RightUpLeg", "spine1": "LowerBack",
    "left_knee": "LeftLeg", "right_knee": "RightLeg", "spine2": "Spine", "left_ankle": "LeftFoot",
    "right_ankle": "RightFoot", "spine3": "Spine1", "left_foot": "LeftToeBase", "right_foot": "RightToeBase",
    "neck": "Neck", "left_collar": "LeftShoulder", "right_collar": "RightShoulder", "head": "Head",
    "left_shoulder": "LeftArm", "right_shoulder": "RightArm", "left_elbow": "LeftForeArm",
    "right_elbow": "RightForeArm", "left_wrist": "LeftHand", "right_wrist": "RightHand",
}  # fmt: skip


def _bvh_from_model(model, pose, translation, units=100.0):
    """A BVH whose skeleton is the model's rest skeleton (in centimetres) playing ``pose``."""
    shape = model.neutral_shape(1)
    rest = model(model.zero_pose(1), shape).joints[0].double().numpy()
    parents = np.array(model.joint_parents)
    offsets = np.where(parents[:, None] >= 0, rest - rest[np.maximum(parents, 0)], 0.0) * units
    channels = [("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")] + [
        ("Zrotation", "Yrotation", "Xrotation")
    ] * (len(parents) - 1)
    rows = []
    for t in range(len(pose)):
        row = list(translation[t] * units)
        for j in range(len(parents)):
            row += list(Rotation.from_rotvec(pose[t, j]).as_euler("ZYX", degrees=True))
        rows.append(row)
    leaves = [j for j in range(len(parents)) if j not in parents]
    kp = model(model.zero_pose(1), shape).keypoints[0].double().numpy()
    tips = {j: np.array([0.0, -0.05, 0.1]) for j in leaves}  # feet and wrists: any tip will do
    tips[model.joint_names.index("head")] = (kp[1] + kp[2]) / 2 - rest[model.joint_names.index("head")]
    return BvhClip(
        names=tuple(CMU_NAMES[n] for n in model.joint_names),
        parents=parents,
        offsets=offsets,
        channels=tuple(channels),
        end_sites=np.array([tips[j] for j in leaves]) * units,
        end_parents=np.array(leaves),
        frame_time=1 / 60,
        motion=np.array(rows),
    )


def test_bvh_of_known_poses_round_trips_to_joint_positions(anny_body, tmp_path):
    """Written with the model's own skeleton (in cm, so the scale is detected from the legs), the poses and
    the joint positions come back."""
    rng = np.random.default_rng(0)
    t = 12
    pose = 0.35 * rng.standard_normal((t, 22, 3))
    translation = np.c_[np.linspace(0, 1, t), np.full(t, 0.9), np.linspace(0, -0.5, t)]
    path = write_bvh(tmp_path / "known.bvh", _bvh_from_model(anny_body, pose, translation))
    motion = retarget_bvh(read_bvh(path), anny_body, np.full(6, 0.5), fps=60)
    assert motion.pose.shape == (t, 22, 3)
    with torch.no_grad():
        ours = anny_body(torch.as_tensor(motion.pose, dtype=torch.float32), None,
                         torch.as_tensor(motion.translation, dtype=torch.float32)).joints.double().numpy()  # fmt: skip
        truth = anny_body(torch.as_tensor(pose, dtype=torch.float32), None,
                          torch.as_tensor(translation, dtype=torch.float32)).joints.double().numpy()  # fmt: skip
    # Retargeting grounds the clip: compare after removing the vertical shift (a uniform offset).
    shift = (truth - ours)[..., 1].mean()
    ours[..., 1] += shift
    assert np.abs(truth - ours).max() < 0.01
    rel = Rotation.from_rotvec(motion.pose.reshape(-1, 3)).inv() * Rotation.from_rotvec(pose.reshape(-1, 3))
    assert np.degrees(rel.magnitude()).max() < 0.5


def test_cmu_bone_directions_are_reproduced(anny_body):
    clip = read_bvh(score_dir() / "131_02.bvh")
    motion = retarget_bvh(clip, anny_body, np.full(6, 0.5), fps=clip.fps)
    jmap = resolve_joint_map(clip.names)
    _, pos, _ = bvh_forward_kinematics(clip)
    with torch.no_grad():
        joints = anny_body(torch.as_tensor(motion.pose[::10], dtype=torch.float32)).joints.double().numpy()
    names = anny_body.joint_names
    pairs = (("left_knee", "left_hip"), ("right_elbow", "right_shoulder"), ("left_ankle", "left_knee"))
    a = np.concatenate([pos[::10][: len(joints), jmap[c]] - pos[::10][: len(joints), jmap[p]] for c, p in pairs])
    b = np.concatenate([joints[:, names.index(c)] - joints[:, names.index(p)] for c, p in pairs])
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    # Up to the one fixed rotation between the BVH's axes and the canonical frame, every bone points the same way.
    rot, _ = Rotation.align_vectors(b, a)
    cos = (rot.apply(a) * b).sum(-1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 1.0
    assert np.degrees(rot.magnitude()) < 10


def test_both_cmu_namings_map():
    for name in ("01_01", "131_01"):
        jmap = resolve_joint_map(read_bvh(TRAIN_CLIPS / f"{name}.bvh").names)
        assert len(jmap) == 22
    cmu01 = read_bvh(TRAIN_CLIPS / "01_01.bvh").names
    assert cmu01[resolve_joint_map(cmu01)["left_collar"]] == "LeftShoulder"
    cmu131 = read_bvh(TRAIN_CLIPS / "131_01.bvh").names
    assert cmu131[resolve_joint_map(cmu131)["left_shoulder"]] == "LeftShoulder"


def test_missing_train_clips_name_the_folder(tmp_path):
    from monocap.errors import MissingDataError

    with pytest.raises(MissingDataError, match=f"01_01.*not found in {tmp_path}.*development data"):
        load_split().train_paths(tmp_path)
    # several folders are searched in order, .bvh or .bvh.xz: a clip in the second folder is found there
    import lzma
    import shutil

    first, second = tmp_path / "a", tmp_path / "b"
    first.mkdir(), second.mkdir()
    split = MocapSplit(train=tuple(sorted(p.stem for p in TRAIN_CLIPS.glob("*.bvh"))), score=())
    for name in split.train[:-1]:
        shutil.copy(TRAIN_CLIPS / f"{name}.bvh", first / f"{name}.bvh")
    with lzma.open(second / f"{split.train[-1]}.bvh.xz", "wt") as f:
        f.write((TRAIN_CLIPS / f"{split.train[-1]}.bvh").read_text())
    paths = split.train_paths((first, second))
    assert paths[-1] == second / f"{split.train[-1]}.bvh.xz" and all(p.parent == first for p in paths[:-1])


def test_unmappable_skeleton_fails_clearly():
    with pytest.raises(RetargetError, match="no BVH joint found for .*left_knee"):
        resolve_joint_map(("Hips", "LeftUpLeg", "RightUpLeg", "Head"))


def test_resampling_to_30_fps(anny_body):
    clip = read_bvh(score_dir() / "131_02.bvh")
    motion = retarget_bvh(clip, anny_body, np.full(6, 0.5), fps=30)
    assert abs(len(motion.pose) - clip.num_frames / 4) <= 1
    assert np.isfinite(motion.pose).all() and np.isfinite(motion.translation).all()


def test_split_is_written_and_disjoint(train_clips):
    split = load_split()
    assert split.train and split.score
    assert not set(split.train) & set(split.score)
    folders = (train_clips, CMU_CC) if CMU_CC.is_dir() else (train_clips,)
    if CMU_CC.is_dir():
        assert all(p.is_file() for p in split.train_paths(folders))
    assert all(p.is_file() for p in split.score_paths())
    # Each folder holds exactly its side of the split: no train clip is ever shipped in the package.
    assert sorted(clip_name(p) for p in score_dir().glob("*.bvh*")) == sorted(split.score)
    assert set(split.train) >= {clip_name(p) for p in train_clips.glob("*.bvh*")}
    from monocap.synth.suites import SUITES, suite_specs

    for suite in SUITES:
        for spec in suite_specs(suite):
            if spec.motion.startswith("bvh:"):
                stem = clip_name(spec.motion[4:].rsplit("@", 1)[0])
                assert stem in split.score and stem not in split.train


@pytest.mark.parametrize("kind", PROCEDURAL)
def test_procedural_motions_are_grounded(anny_body, kind):
    shape = np.full(6, 0.5)
    pose, translation = procedural_motion(kind, anny_body, shape, 60, 30.0, np.random.default_rng(0))
    assert pose.shape == (60, 22, 3) and np.isfinite(pose).all()
    with torch.no_grad():
        kp = anny_body(torch.as_tensor(pose, dtype=torch.float32), None,
                       torch.as_tensor(translation, dtype=torch.float32)).keypoints.numpy()  # fmt: skip
    lowest = kp[:, 15:, 1].min(axis=1)
    if kind == "jumping_jacks":
        assert lowest.min() > -1e-3 and lowest.max() > 0.03
    else:
        assert np.abs(lowest).max() < 1e-3
    if kind == "walk":
        speed = np.linalg.norm(np.diff(translation[:, [0, 2]], axis=0), axis=1) * 30
        assert 0.8 < speed.mean() < 1.5


def test_synth_from_a_folder_of_bvh_clips(anny_body, tmp_path, capsys):
    from monocap.cli import main
    from monocap.synth.suites import specs_from_motions

    folder = tmp_path / "clips"
    folder.mkdir()
    rng = np.random.default_rng(1)
    t = 24  # at 60 fps: 12 frames at 30 fps
    pose = 0.2 * rng.standard_normal((t, 22, 3))
    translation = np.c_[np.linspace(0, 0.5, t), np.full(t, 0.9), np.zeros(t)]
    good = write_bvh(folder / "good.bvh", _bvh_from_model(anny_body, pose, translation))
    text = good.read_text()
    (folder / "truncated.bvh").write_text(text[: len(text) // 2])
    (folder / "few_joints.bvh").write_text(
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n JOINT Head\n {\n"
        "  OFFSET 0 50 0\n  CHANNELS 3 Zrotation Yrotation Xrotation\n  End Site\n  {\n   OFFSET 0 10 0\n  }\n }\n}\n"
        "MOTION\nFrames: 2\nFrame Time: 0.0333333\n0 90 0 0 0 0\n0 90 0 0 0 0\n"
    )
    messages = []
    specs = specs_from_motions(folder, "moving", report=messages.append)
    assert [s.name for s in specs] == ["00_good"] and specs[0].frames == 12 and specs[0].camera == "shake"
    assert len(messages) == 2
    assert any("truncated.bvh" in m and "truncated" in m.split(":", 1)[1] for m in messages)
    assert any("few_joints.bvh" in m and "no BVH joint found" in m for m in messages)

    out = tmp_path / "out"
    args = ["synth", "--suite", "static", "--motions", str(folder), "--frames", "4", "--jobs", "1", "--png"]
    assert main([*args, "--out", str(out)]) == 0
    seq = out / "static_clips" / "00_good"
    assert np.load(seq / "gt.npz")["pose"].shape == (4, 22, 3)
    assert len(list((seq / "frames").glob("*.png"))) == 4
    assert "skipping" in capsys.readouterr().err

    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "bad.bvh").write_text("nonsense")
    assert main(["synth", "--suite", "static", "--motions", str(empty), "--out", str(out)]) == 1


def test_character_creator_names_map():
    names = ("RL_BoneRoot", "CC_Base_Hip", "CC_Base_Pelvis", "CC_Base_L_Thigh", "CC_Base_L_Calf", "CC_Base_L_Foot",
             "CC_Base_L_ToeBase", "CC_Base_R_Thigh", "CC_Base_R_Calf", "CC_Base_R_Foot", "CC_Base_R_ToeBase",
             "CC_Base_Waist", "CC_Base_Spine01", "CC_Base_Spine02", "CC_Base_NeckTwist01", "CC_Base_NeckTwist02",
             "CC_Base_Head", "CC_Base_L_Clavicle", "CC_Base_L_Upperarm", "CC_Base_L_Forearm", "CC_Base_L_Hand",
             "CC_Base_R_Clavicle", "CC_Base_R_Upperarm", "CC_Base_R_Forearm", "CC_Base_R_Hand",
             "CC_Base_L_ThighTwist01", "CC_Base_L_KneeShareBone")  # fmt: skip
    jmap = {k: names[v] for k, v in resolve_joint_map(names).items()}
    assert jmap["pelvis"] == "CC_Base_Pelvis" and jmap["left_knee"] == "CC_Base_L_Calf"
    assert jmap["neck"] == "CC_Base_NeckTwist01" and jmap["spine1"] == "CC_Base_Waist"
    assert jmap["spine2"] == "CC_Base_Spine01" and jmap["spine3"] == "CC_Base_Spine02"
    assert jmap["left_collar"] == "CC_Base_L_Clavicle" and jmap["right_wrist"] == "CC_Base_R_Hand"
    assert "CC_Base_L_ThighTwist01" not in jmap.values() and "CC_Base_L_KneeShareBone" not in jmap.values()


def test_xz_compressed_bvh_reads_like_the_plain_file(tmp_path):
    import lzma

    plain = score_dir() / "131_02.bvh"
    packed = tmp_path / "131_02.bvh.xz"
    with lzma.open(packed, "wt") as f:
        f.write(plain.read_text())
    a, b = read_bvh(plain), read_bvh(packed)
    assert a.names == b.names and np.array_equal(a.motion, b.motion)
    (tmp_path / "broken.bvh.xz").write_bytes(b"\xfd7zXZ\x00 not really")
    with pytest.raises(BvhError, match="broken.bvh.xz: cannot read"):
        read_bvh(tmp_path / "broken.bvh.xz")


@pytest.mark.skipif(not CMU_CC.is_dir(), reason="the CMU clips on Character Creator's rig are not beside the repo")
def test_a_rig_whose_zero_pose_is_not_standing_retargets_from_a_standing_frame(anny_body):
    """Character Creator's zero pose follows its bones' own axes (the calves point up), so it cannot be the
    reference pose: a standing frame of the clip is. Checked on a walk: every posed bone points where the BVH's
    does (after the one rotation between the two frames' axes), and the knees bend about their hinge with no
    twist (measured: bones exact, knee |y| 0.07 rad; from the zero pose it was 2.4 rad, the shins turned), and the
    feet stay on a level ground."""
    clip = read_bvh(CMU_CC / "002_01.bvh.xz")
    jmap = resolve_joint_map(clip.names)
    _, positions, _ = bvh_forward_kinematics(clip)
    motion = retarget_bvh(clip, anny_body, np.full(6, 0.5), fps=clip.fps)  # no resampling: frame for frame
    with torch.no_grad():
        out = anny_body(torch.as_tensor(motion.pose, dtype=torch.float32), torch.full((1, 6), 0.5),
                        torch.as_tensor(motion.translation, dtype=torch.float32))  # fmt: skip
    joints = out.joints.double().numpy()
    names = anny_body.joint_names
    bones = [("left_hip", "left_knee"), ("left_knee", "left_ankle"), ("right_knee", "right_ankle"),
             ("left_shoulder", "left_elbow"), ("right_elbow", "right_wrist"), ("left_ankle", "left_foot")]  # fmt: skip

    def unit(v):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    ours = np.concatenate([unit(joints[:, names.index(b)] - joints[:, names.index(a)]) for a, b in bones])
    theirs = np.concatenate([unit(positions[:, jmap[b]] - positions[:, jmap[a]]) for a, b in bones])
    axes, _ = Rotation.align_vectors(theirs, ours)
    error = np.degrees(np.arccos(np.clip((axes.apply(ours) * theirs).sum(-1), -1, 1)))
    assert np.median(error) < 1.5 and np.percentile(error, 99) < 5
    knees = motion.pose[:, [names.index("left_knee"), names.index("right_knee")]]
    assert np.abs(knees[..., 1]).mean() < 0.15 and np.abs(knees[..., 2]).mean() < 0.15  # flexion about x only
    assert np.abs(knees[..., 0]).mean() > 0.2  # and the knees do bend in a walk
    feet = out.keypoints.double().numpy()[..., 1].min(axis=1)
    half = len(feet) // 2
    assert np.median(feet) < 0.05  # on the ground
    # level: the path is not tilted by the standing frame's lean (it was: 17 cm of climb over a 4 m walk)
    assert abs(np.median(feet[:half]) - np.median(feet[half:])) < 0.03


def test_standing_frame_prefers_straight_limbs_and_an_upright_trunk():
    """The reference frame of a rig whose zero pose is not standing: limbs straight and the trunk upright
    (a lunge with straight limbs but a 50-degree lean loses to an upright frame with slightly bent elbows)."""
    from monocap.mocap.retarget import standing_frame, vertical_axis

    names = ["pelvis", "head", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
             "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist"]  # fmt: skip
    jmap = {n: i for i, n in enumerate(names)}

    def body(lean_deg=0.0, knee_deg=0.0, elbow_deg=0.0):
        x = np.zeros((len(names), 3))
        lean = np.radians(lean_deg)
        x[jmap["head"]] = [0, 0.6 * np.cos(lean), 0.6 * np.sin(lean)]
        for side, s in (("left", 1), ("right", -1)):
            x[jmap[f"{side}_hip"]] = [0.1 * s, 0, 0]
            x[jmap[f"{side}_knee"]] = [0.1 * s, -0.45, 0]
            k = np.radians(knee_deg)
            x[jmap[f"{side}_ankle"]] = x[jmap[f"{side}_knee"]] + [0, -0.45 * np.cos(k), -0.45 * np.sin(k)]
            top = x[jmap["head"]] * 0.8
            x[jmap[f"{side}_shoulder"]] = top + [0.2 * s, 0, 0]
            x[jmap[f"{side}_elbow"]] = x[jmap[f"{side}_shoulder"]] + [0, -0.3, 0]
            e = np.radians(elbow_deg)
            x[jmap[f"{side}_wrist"]] = x[jmap[f"{side}_elbow"]] + [0, -0.25 * np.cos(e), 0.25 * np.sin(e)]
        return x + [0, 1.0, 0]

    frames = np.stack([body(knee_deg=30), body(lean_deg=50), body(elbow_deg=10)] + [body(knee_deg=40)] * 4)
    np.testing.assert_array_equal(vertical_axis(frames, jmap), [0, 1.0, 0])
    assert standing_frame(frames, jmap) == 2
