import json

import numpy as np
import pytest

from monocap.detect.blazepose import BLAZEPOSE_TO_COCO23, blazepose_to_coco23
from monocap.detect.interop import BODY25_NAMES, COCO23_TO_BODY25, read_coco, read_openpose, write_openpose
from monocap.errors import FormatError
from monocap.evaluate.keypoints2d import compare_keypoints
from monocap.layout import COCO23_NAMES, LAYOUT_COCO23
from monocap.types import Detections


def _detections(t=5, seed=0):
    rng = np.random.default_rng(seed)
    kp = np.concatenate([rng.uniform(10, 300, (t, 23, 2)), rng.uniform(0.1, 1, (t, 23, 1))], -1).astype(np.float32)
    kp[2] = 0  # a frame with no person
    return Detections(kp, LAYOUT_COCO23, (320, 240), 30.0, np.arange(t))


def test_blazepose_mapping():
    lm = np.zeros((33, 3))
    lm[:, 0] = np.arange(33) * 5 + 1  # x encodes the landmark index
    lm[:, 1] = 10
    lm[:, 2] = 0.9
    out = blazepose_to_coco23(lm, (640, 480))
    for name, src in BLAZEPOSE_TO_COCO23.items():
        k = COCO23_NAMES.index(name)
        assert out[k, 0] == src * 5 + 1 and out[k, 2] == pytest.approx(0.9)
    for name in ("left_small_toe", "right_small_toe"):
        assert out[COCO23_NAMES.index(name), 2] == 0
    # left/right stay left/right (BlazePose's "left" is the person's left, as COCO's)
    assert BLAZEPOSE_TO_COCO23["left_shoulder"] == 11 and BLAZEPOSE_TO_COCO23["left_hip"] == 23
    lm[0, 0] = 700  # outside a 640-wide image
    assert blazepose_to_coco23(lm, (640, 480))[0, 2] == 0


def test_body25_table_is_consistent():
    for k, name in enumerate(COCO23_NAMES):
        body = BODY25_NAMES[COCO23_TO_BODY25[k]].lower()
        side = "l" if name.startswith("left") else "r" if name.startswith("right") else ""
        assert body.startswith(side) or name == "nose"
        assert name.split("_")[-1][:3] in body or (name.endswith("big_toe") and "bigtoe" in body)


def test_openpose_round_trip(tmp_path):
    det = _detections()
    files = write_openpose(det, tmp_path / "op")
    assert len(files) == 5 and files[0].name == "000000000000_keypoints.json"
    data = json.loads(files[0].read_text())
    neck = np.array(data["people"][0]["pose_keypoints_2d"]).reshape(25, 3)[1]
    shoulders = det.keypoints[0, [5, 6]]
    np.testing.assert_allclose(neck[:2], shoulders[:, :2].mean(0), atol=1e-3)
    assert json.loads(files[2].read_text())["people"] == []  # the empty frame
    back = read_openpose(tmp_path / "op", (320, 240), 30.0)
    np.testing.assert_allclose(back.keypoints, det.keypoints, atol=1e-3)


def test_openpose_multi_person_tracking(tmp_path):
    folder = tmp_path / "op"
    folder.mkdir()
    for t in range(4):
        people = []
        for offset, size in ((0, 50), (200, 120)):  # a small and a large person; the large one moves right
            kp = np.zeros((25, 3))
            kp[:, 0] = offset + t * 10 + np.linspace(0, size / 2, 25)
            kp[:, 1] = np.linspace(0, size, 25)
            kp[:, 2] = 0.8
            people.append({"pose_keypoints_2d": kp.reshape(-1).tolist()})
        (folder / f"clip_{t}_keypoints.json").write_text(
            json.dumps({"version": 1.3, "people": people[::-1] if t % 2 else people})
        )
    det = read_openpose(folder, (640, 480), 25.0)
    assert (det.keypoints[:, 0, 0] >= 200).all()  # always the large person


def test_openpose_import_drops_a_brief_false_detection(tmp_path):
    """Frame 0 holds only a small person far from where the person is seen for the next 11 frames: it is
    dropped, as MediaPipe's brief detections off the track are."""
    folder = tmp_path / "op"
    folder.mkdir()
    for t in range(12):
        kp = np.zeros((25, 3))
        x0, size = (560, 30) if t == 0 else (100 + 2 * t, 200)
        kp[:, 0] = x0 + np.linspace(0, size / 3, 25)
        kp[:, 1] = 100 + np.linspace(0, size, 25)
        kp[:, 2] = 0.8
        (folder / f"f_{t:02d}_keypoints.json").write_text(
            json.dumps({"version": 1.3, "people": [{"pose_keypoints_2d": kp.reshape(-1).tolist()}]})
        )
    seen = (read_openpose(folder, (640, 480), 30.0).keypoints[..., 2] > 0).any(axis=1)
    assert not seen[0] and seen[1:].all()


def test_bad_json_gives_clear_errors(tmp_path):
    folder = tmp_path / "op"
    folder.mkdir()
    (folder / "a_keypoints.json").write_text('{"version": 1.3, "people": [{"pose_keypoints_2d": [1, 2')
    with pytest.raises(FormatError, match="a_keypoints.json: not valid JSON"):
        read_openpose(folder, (640, 480), 30.0)
    (folder / "a_keypoints.json").write_text('{"version": 1.3, "people": [{"pose_keypoints_2d": [1, 2, 3]}]}')
    with pytest.raises(FormatError, match="BODY_25 has 75"):
        read_openpose(folder, (640, 480), 30.0)
    (folder / "a_keypoints.json").write_text('{"nothing": 1}')
    with pytest.raises(FormatError, match="not an OpenPose file"):
        read_openpose(folder, (640, 480), 30.0)
    with pytest.raises(FormatError, match="no .json files"):
        read_openpose(tmp_path, (640, 480), 30.0)
    (tmp_path / "coco.json").write_text("[{")
    with pytest.raises(FormatError, match="not valid JSON"):
        read_coco(tmp_path / "coco.json", 30.0)


def test_coco_dataset_and_results(tmp_path):
    kp = np.zeros((17, 3))
    kp[:, 0], kp[:, 1], kp[:, 2] = np.arange(17) + 10, 20, 2
    kp[3, 2] = 1
    kp[4, 2] = 0
    dataset = {
        "images": [
            {"id": 7, "file_name": "b.jpg", "width": 640, "height": 480},
            {"id": 3, "file_name": "a.jpg", "width": 640, "height": 480},
        ],
        "annotations": [{"image_id": 3, "keypoints": kp.reshape(-1).tolist()}],
        "categories": [{"id": 1, "name": "person"}],
    }
    (tmp_path / "ds.json").write_text(json.dumps(dataset))
    det = read_coco(tmp_path / "ds.json", 30.0)
    assert det.image_size == (640, 480) and det.num_frames == 2
    assert det.keypoints[0, 0, 2] == 1.0 and det.keypoints[0, 3, 2] == 0.5 and det.keypoints[0, 4, 2] == 0
    assert (det.keypoints[1, :, 2] == 0).all() and (det.keypoints[:, 17:, 2] == 0).all()
    results = [{"image_id": 1, "category_id": 1, "keypoints": (kp * [1, 1, 0.4]).reshape(-1).tolist(), "score": 0.9}]
    (tmp_path / "res.json").write_text(json.dumps(results))
    with pytest.raises(FormatError, match="give the image size"):
        read_coco(tmp_path / "res.json", 30.0)
    det = read_coco(tmp_path / "res.json", 30.0, (640, 480))
    assert det.keypoints[0, 0, 2] == pytest.approx(0.8)


def test_metrics_on_known_cases():
    gt = np.zeros((2, 23, 3))
    gt[..., 0] = np.arange(23) * 10
    gt[..., 1] = 100
    gt[..., 2] = 1
    names = list(COCO23_NAMES)
    gt[:, names.index("left_shoulder"), :2] = [0, 0]
    gt[:, names.index("right_hip"), :2] = [0, 100]
    gt[:, names.index("right_shoulder"), :2] = [100, 0]
    gt[:, names.index("left_hip"), :2] = [100, 100]  # torso size 100 px -> threshold 10 px
    pred = gt.copy()
    pred[0, 0, 0] += 5  # within 10 px
    pred[1, 0, 0] += 15  # outside
    lk, rk = names.index("left_knee"), names.index("right_knee")
    pred[1, [lk, rk]] = gt[1, [rk, lk]]  # a swap in frame 1
    r = compare_keypoints(pred, gt)
    assert r.per_keypoint["nose"][1] == 0.5
    assert r.per_keypoint["nose"][0] == pytest.approx(10.0)
    assert r.swap_rate > 0
    masks = np.zeros((2, 4, 4), bool)
    masks[:, :2] = True
    pm = masks.copy()
    pm[:, 2] = True
    assert compare_keypoints(gt, gt, pm, masks).mask_iou == pytest.approx(8 / 12)
    assert compare_keypoints(gt, gt).pck == 1.0 and compare_keypoints(gt, gt).swap_rate == 0.0


def test_mediapipe_on_a_synthetic_sequence_with_missing_frames(smoke, tmp_path):
    """MediaPipe finds the rendered person (a real accuracy floor), and blank frames stay, empty."""
    from monocap.cli import main
    from monocap.video import iter_frames, open_video, write_video

    folder, _ = smoke
    seq = folder / "walk_static"
    frames = list(iter_frames(open_video(seq / "frames.mp4")))
    blank = np.full_like(frames[0], 90)
    write_video(tmp_path / "gap.mp4", frames[:12] + [blank] * 3 + frames[12:], fps=30)
    assert main(["detect", str(tmp_path / "gap.mp4"), "--out", str(tmp_path / "det"), "--openpose"]) == 0
    det = Detections.load(tmp_path / "det" / "detections")
    assert det.num_frames == 33 and det.masks is not None
    assert (det.keypoints[12:15, :, 2] == 0).all() and not det.masks[12:15].any()
    assert len(list((tmp_path / "det" / "openpose").glob("*.json"))) == 33
    gt = np.load(seq / "gt.npz")
    masks = np.load(seq / "masks.npz")["visible"]
    keep = np.r_[0:12, 15:33]
    r = compare_keypoints(det.keypoints[keep], gt["keypoints2d"], det.masks[keep], masks)
    assert r.pck_coco17 > 0.6 and r.mask_iou > 0.6 and r.mean_error_px < 8
    # MediaPipe's 3D keypoints: metric, about the hips, in the camera's axes; NaN wherever 2D is missing
    k3 = det.keypoints3d
    assert k3 is not None and np.isnan(k3[12:15]).all()
    np.testing.assert_array_equal(np.isnan(k3).any(-1), det.keypoints[..., 2] == 0)
    idx = {n: COCO23_NAMES.index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")}
    names = list(gt["joint_names"])
    truth = gt["joints_cam"][:, [names.index(f"{n}_joint") for n in idx]]  # (T, 4, 3)
    got = k3[keep][:, list(idx.values())]
    assert np.abs(got[:, 2:].mean(1)).max() < 0.05  # origin between the hips
    width = np.linalg.norm(got[:, 0] - got[:, 1], axis=-1)
    assert 0.2 < np.median(width) < 0.5
    # the shoulders-to-hips and left-to-right directions point as the truth's do
    for i, j in ((0, 2), (1, 0)):
        d, g = got[:, j] - got[:, i], truth[:, j] - truth[:, i]
        cos = (d * g).sum(-1) / np.linalg.norm(d, axis=-1) / np.linalg.norm(g, axis=-1)
        assert np.median(cos) > 0.8, (i, j, np.median(cos))


def test_no_person_at_all_is_an_error(tmp_path):
    from monocap.cli import main
    from monocap.video import write_video

    write_video(tmp_path / "empty.mp4", [np.full((120, 160, 3), 128, np.uint8)] * 5, fps=10)
    assert main(["detect", str(tmp_path / "empty.mp4"), "--out", str(tmp_path / "d")]) == 1
    assert not (tmp_path / "d" / "detections.json").exists()


def test_import_and_export_commands(tmp_path):
    from monocap.cli import main

    write_openpose(_detections(), tmp_path / "op")
    assert main(["import-keypoints", str(tmp_path / "op"), "--format", "openpose", "--image-size", "320", "240",
                 "--fps", "25", "--out", str(tmp_path / "imp")]) == 0  # fmt: skip
    det = Detections.load(tmp_path / "imp")
    assert det.fps == 25 and det.image_size == (320, 240)
    assert main(["import-keypoints", str(tmp_path / "op"), "--format", "openpose", "--out", str(tmp_path / "x")]) == 1
    assert main(["export-openpose", str(tmp_path / "imp.npz"), "--out", str(tmp_path / "op2")]) == 0
    assert len(list((tmp_path / "op2").glob("*.json"))) == 5


def test_small_distant_person_is_found_by_the_tile_search_and_crop(tmp_path):
    """A person about a sixth of the image tall: the full-frame detector alone misses them."""
    from monocap.detect.mediapipe_pose import DetectConfig, DetectionError, detect_video
    from monocap.synth.sequence import SequenceSpec
    from monocap.synth.suites import render_suite
    from monocap.video import open_video

    spec = SequenceSpec("far", "procedural:wave", "static", 12, seed=3, distance_scale=2.5, sensor_noise=False)
    render_suite("far", 0, tmp_path, specs=[spec], progress=False)
    seq = tmp_path / "far" / "far"
    gt = np.load(seq / "gt.npz")["keypoints2d"]
    height = np.ptp(gt[..., 1], axis=1).mean()
    assert height < 0.3 * 480  # the person is small
    video = open_video(seq / "frames.mp4")
    det = detect_video(video, DetectConfig(search_every=4), progress=False)
    found = (det.keypoints[..., 2] > 0.3).sum(axis=1) >= 8
    assert found[4:].mean() >= 0.75
    r = compare_keypoints(det.keypoints[4:], gt[4:])
    assert r.pck_coco17 > 0.5
    try:
        plain = detect_video(video, DetectConfig(crop_small=False), progress=False)
        plain_found = ((plain.keypoints[..., 2] > 0.3).sum(axis=1) >= 8)[4:].mean()
    except DetectionError:
        plain_found = 0.0
    assert plain_found < found[4:].mean()
