import json

import numpy as np
import pytest

from monocap.errors import FormatError, ShapeError, ValueRangeError
from monocap.layout import COCO23_NAMES, flip_indices
from monocap.types import Camera, Detections, Motion, Video


def _video():
    idx = np.arange(0, 30, 3)
    return Video("clip.mp4", "file", 10.0, 64, 48, 0, 30, 3, 30.0, idx, idx / 30.0)


def _camera(t=5):
    angles = np.linspace(0, 0.5, t)
    rot = np.stack([[[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]] for a in angles])
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    return Camera(K, rot, np.random.default_rng(0).normal(size=(t, 3)), (640, 480), static=False)


def _detections(t=4, masks=True):
    rng = np.random.default_rng(1)
    kp = np.concatenate([rng.uniform(0, 60, (t, 23, 2)), rng.uniform(0, 1, (t, 23, 1))], -1).astype(np.float32)
    m = rng.uniform(size=(t, 48, 64)) > 0.5 if masks else None
    k3 = rng.normal(size=(t, 23, 3)).astype(np.float32)
    k3[0, 3] = np.nan  # a missing 3D keypoint
    return Detections(kp, "coco23", (64, 48), 25.0, np.arange(t), masks=m, keypoints3d=k3)


def _motion(t=3):
    rng = np.random.default_rng(2)
    names = ("pelvis", "left_hip")
    return Motion(
        "anny",
        30.0,
        np.arange(t) * 2,
        rng.normal(size=(t, 22, 3)),
        np.full((t, 6), 0.5),
        rng.normal(size=(t, 3)),
        names,
        rng.normal(size=(t, 2, 3)),
        rng.normal(size=(t, 2, 3)),
        np.eye(3),
        observed=np.arange(t) > 0,
    )


@pytest.mark.parametrize("make", [_video, _camera, _detections, _motion])
def test_round_trip(tmp_path, make):
    rec = make()
    npz = rec.save(tmp_path / "sub" / "rec")
    assert npz.name == "rec.npz" and (tmp_path / "sub" / "rec.json").is_file()
    assert not [p for p in (tmp_path / "sub").iterdir() if p.name.startswith(".")]  # no temporaries left
    back = type(rec).load(tmp_path / "sub" / "rec.npz")
    for name, value in vars(rec).items():
        other = getattr(back, name)
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(value, other)
        else:
            assert value == other, name


def test_sidecar_documents_format_version_and_shapes(tmp_path):
    _detections().save(tmp_path / "det")
    meta = json.loads((tmp_path / "det.json").read_text())
    assert meta["format"] == "monocap.detections" and meta["version"] == 1
    assert meta["arrays"]["keypoints"]["shape"] == [4, 23, 3]
    assert meta["keypoint_names"] == list(COCO23_NAMES)


def test_optional_arrays_may_be_absent(tmp_path):
    _detections(masks=False).save(tmp_path / "det")
    assert Detections.load(tmp_path / "det").masks is None


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(FormatError, match="det.npz: file not found"):
        Detections.load(tmp_path / "det")
    _detections().save(tmp_path / "det")
    with pytest.raises(FormatError, match="expected format monocap.motion"):
        Motion.load(tmp_path / "det")
    meta = json.loads((tmp_path / "det.json").read_text())
    meta["version"] = 99
    (tmp_path / "det.json").write_text(json.dumps(meta))
    with pytest.raises(FormatError, match="version 99"):
        Detections.load(tmp_path / "det")
    (tmp_path / "det.json").write_text("{not json")
    with pytest.raises(FormatError, match="not valid JSON"):
        Detections.load(tmp_path / "det")
    _detections().save(tmp_path / "det")
    (tmp_path / "det.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(FormatError, match="cannot read"):
        Detections.load(tmp_path / "det")


def test_validation_rejects_bad_shapes_and_values():
    d = _detections()
    with pytest.raises(ShapeError, match="keypoints"):
        Detections(d.keypoints[:, :17], "coco23", (64, 48), 25.0, np.arange(4))
    bad = d.keypoints.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueRangeError, match="NaN"):
        Detections(bad, "coco23", (64, 48), 25.0, np.arange(4))
    bad = d.keypoints.copy()
    bad[0, 0, 2] = 1.5
    with pytest.raises(ValueRangeError, match="confidence"):
        Detections(bad, "coco23", (64, 48), 25.0, np.arange(4))
    with pytest.raises(ValueRangeError, match="increasing"):
        Detections(d.keypoints, "coco23", (64, 48), 25.0, np.array([0, 2, 1, 3]))
    with pytest.raises(ShapeError, match="masks"):
        Detections(d.keypoints, "coco23", (64, 48), 25.0, np.arange(4), masks=np.zeros((4, 64, 48), bool))
    with pytest.raises(ShapeError, match="keypoints3d"):
        Detections(d.keypoints, "coco23", (64, 48), 25.0, np.arange(4), keypoints3d=np.zeros((4, 17, 3)))
    with pytest.raises(ValueRangeError, match="keypoints3d"):
        Detections(d.keypoints, "coco23", (64, 48), 25.0, np.arange(4), keypoints3d=np.full((4, 23, 3), np.inf))
    cam = _camera()
    with pytest.raises(ValueRangeError, match="proper rotation"):
        Camera(cam.K, cam.rotation * 2, cam.translation, (640, 480), False)
    with pytest.raises(ValueRangeError, match="static camera"):
        Camera(cam.K, cam.rotation, cam.translation, (640, 480), True)
    m = _motion()
    with pytest.raises(ShapeError, match="joints_world"):
        Motion("anny", 30.0, m.frame_indices, m.pose, m.shape, m.translation, ("pelvis",), m.joints_world)


def test_camera_world_to_cam_and_static_constructor():
    cam = _camera()
    w2c = cam.world_to_cam
    x = np.array([0.3, -0.2, 4.0])
    np.testing.assert_allclose(w2c[2, :3, :3] @ x + w2c[2, :3, 3], cam.rotation[2] @ x + cam.translation[2])
    static = Camera.static_from_intrinsics(cam.K, (640, 480), 7)
    assert static.static and static.num_frames == 7


def test_flip_indices_pairs_left_and_right():
    flip = flip_indices(COCO23_NAMES)
    assert flip[0] == 0  # nose
    assert COCO23_NAMES[flip[COCO23_NAMES.index("left_heel")]] == "right_heel"
    assert all(flip[flip[i]] == i for i in range(len(flip)))


def test_motion_observed_flags_are_checked():
    m = _motion()
    with pytest.raises(ShapeError, match="observed"):
        Motion("anny", 30.0, m.frame_indices, m.pose, m.shape, m.translation, m.joint_names, m.joints_world,
               observed=np.ones(m.num_frames + 1, bool))  # fmt: skip
    again = Motion("anny", 30.0, m.frame_indices, m.pose, m.shape, m.translation, m.joint_names, m.joints_world,
                   observed=np.array([0, 1, 1]))  # fmt: skip
    assert again.observed.dtype == bool and again.observed.tolist() == [False, True, True]


def test_mask_frames_hold_frames_exactly_and_index_like_an_array(tmp_path):
    from monocap.types import MaskFrames, MaskFramesBuilder

    rng = np.random.default_rng(3)
    labels = np.zeros((6, 30, 40), np.uint8)
    labels[1, 5:12, 7:20] = 1
    labels[2] = rng.integers(0, 4, (30, 40))  # a frame that is not zero anywhere near the border
    labels[4, 29, 39] = 3  # one pixel in the last corner
    frames = MaskFrames.from_array(labels)
    assert frames.shape == (6, 30, 40) and frames.dtype == np.uint8 and len(frames) == 6 and frames.lut.max() == 3
    np.testing.assert_array_equal(np.asarray(frames), labels)
    np.testing.assert_array_equal(frames[4], labels[4])
    np.testing.assert_array_equal(frames[-2], labels[-2])
    np.testing.assert_array_equal(frames[1:5:2], labels[1:5:2])
    np.testing.assert_array_equal(frames[[5, 2]], labels[[5, 2]])
    np.testing.assert_array_equal(frames[labels.any(axis=(1, 2))], labels[labels.any(axis=(1, 2))])
    assert list(frames.boxes[0]) == [0, 0, 0, 0] and list(frames.boxes[1]) == [7, 5, 20, 12]
    person = frames.equal_to(3)
    assert person.dtype == bool and person.data is frames.data  # a view: nothing copied or decoded
    np.testing.assert_array_equal(np.asarray(person), labels == 3)
    np.testing.assert_array_equal(np.asarray(frames.nonzero_masks()), labels > 0)
    swapped = frames.mapped(np.r_[0, 2, 1, 3, np.zeros(252)], np.uint8)
    np.testing.assert_array_equal(swapped[2], np.choose(labels[2], [0, 2, 1, 3]))
    with pytest.raises(IndexError, match="out of range"):
        frames[6]
    builder = MaskFramesBuilder((40, 30), np.uint8)
    builder.add(labels[1], within=(5, 3, 25, 15))  # the caller knows the frame is zero outside the box
    np.testing.assert_array_equal(builder.build()[0], labels[1])
    with pytest.raises(ShapeError, match="mask frame"):
        builder.add(np.zeros((30, 41), bool))
    with pytest.raises(ValueRangeError, match="masks index"):
        MaskFrames(frames.data, frames.index[::-1], frames.boxes, (40, 30))


def test_detections_store_masks_compressed_and_read_older_dense_records(tmp_path):
    from monocap.types import MaskFrames, save_record

    d = _detections()
    d.save(tmp_path / "det")
    meta = json.loads((tmp_path / "det.json").read_text())
    assert "masks" not in meta["arrays"] and meta["masks_dtype"] == "bool"
    assert set(meta["arrays"]) >= {"masks_data", "masks_index", "masks_boxes", "masks_lut"}
    back = Detections.load(tmp_path / "det")
    assert isinstance(back.masks, MaskFrames)
    np.testing.assert_array_equal(np.asarray(back.masks), d.masks)
    arrays = {"keypoints": d.keypoints, "frame_indices": d.frame_indices, "masks": d.masks}
    save_record(tmp_path / "old", "detections", arrays, {"layout": "coco23", "image_size": [64, 48], "fps": 25.0})
    old = Detections.load(tmp_path / "old")  # as monocap wrote masks before: one dense array
    np.testing.assert_array_equal(np.asarray(old.masks), d.masks)
    with pytest.raises(ValueRangeError, match="bool mask frames"):
        Detections(d.keypoints, "coco23", (64, 48), 25.0, np.arange(4), masks=MaskFrames.from_array(d.masks * 2))
