"""Every person: MoveNet, BlazePose's landmark model run directly, tracking, the main subject, the tracks record,
the tracking metrics and the multi-person run."""

import json

import numpy as np
import pytest

from monocap.detect.movenet import Candidate
from monocap.errors import ValueRangeError
from monocap.layout import COCO23_NAMES


def _sample_frame():
    from monocap.paths import sample_video
    from monocap.video import iter_frames, open_video

    video = open_video(sample_video(), stop=1)
    return video, next(iter_frames(video))


def test_region_affine_puts_the_centre_in_the_middle_and_up_upwards():
    from monocap.detect.landmark_model import INPUT, Region

    region = Region(np.array([300.0, 200.0]), 128.0, np.array([1.0, 0.0]))  # "up" points right in the frame
    a = region.affine()

    def to_input(p):
        return a[:, :2] @ p + a[:, 2]

    assert to_input(region.centre) == pytest.approx([(INPUT - 1) / 2] * 2)
    step = to_input(region.centre + region.up * 10) - to_input(region.centre)
    assert step == pytest.approx([0, -10 * INPUT / 128])  # up in the frame -> up (-y) in the input, scaled
    back = region.turned(180)
    assert back.up == pytest.approx([-1, 0]) and region.turned(90).up == pytest.approx([0, 1])


def test_heatmap_refinement_moves_a_landmark_to_the_heatmap_peak_only_when_confident():
    from monocap.detect.landmark_model import refine_from_heatmap

    heat = np.full((64, 64, 2), -10.0)
    heat[20, 30, 0] = 5.0  # landmark 0: a confident peak at column 30, row 20
    heat[40, 10, 1] = -1.0  # landmark 1: a weak one (sigmoid 0.27 < 0.5)
    landmarks = np.array([[31.5 / 64, 21.5 / 64], [10.5 / 64, 41.5 / 64]])
    out = refine_from_heatmap(landmarks, heat)
    assert out[0] == pytest.approx([30 / 64, 20 / 64], abs=1e-3)
    assert out[1] == pytest.approx(landmarks[1])


def test_one_euro_filter_passes_the_first_value_holds_a_still_one_and_follows_a_step():
    from monocap.detect.landmark_model import OneEuro

    f = OneEuro(0.1, 40.0)
    x = np.array([[100.0, 50.0]])
    assert f(x, 30.0, 0.01) == pytest.approx(x)
    for _ in range(5):
        assert f(x, 30.0, 0.01) == pytest.approx(x)
    y = x + 20.0
    first = f(y, 30.0, 0.01).copy()
    assert (x < first).all() and (first < y).all()  # smoothed, not jumped
    for _ in range(60):
        last = f(y, 30.0, 0.01)
    assert last == pytest.approx(y, abs=0.5)


def test_movenet_and_the_direct_landmark_model_agree_with_mediapipes_solution_on_the_sample():
    """The landmark model run directly on a region from MoveNet's keypoints gives the legacy solution's
    landmarks to within a few pixels (720p, the person 560 px tall)."""
    from monocap.detect.blazepose import blazepose_to_coco23
    from monocap.detect.landmark_model import LandmarkModel, LandmarkStream, region_from_keypoints
    from monocap.detect.mediapipe_pose import DetectConfig, detect_frames
    from monocap.detect.movenet import MoveNet

    video, frame = _sample_frame()
    (legacy, _, _), *_ = list(detect_frames([frame], video.image_size, DetectConfig(crop_small=False)))
    found = MoveNet(256)(frame)
    assert len(found) == 1 and found[0].score > 0.4
    x0, y0, x1, y1 = found[0].box
    seen = legacy[:, 2] > 0.5
    assert (legacy[seen, 0] > x0 - 20).all() and (legacy[seen, 0] < x1 + 20).all()
    assert (legacy[seen, 1] > y0 - 20).all() and (legacy[seen, 1] < y1 + 20).all()
    stream = LandmarkStream(LandmarkModel(), video.image_size)
    landmarks = stream.step(frame, region_from_keypoints(found[0].keypoints))
    ours = blazepose_to_coco23(landmarks.image, video.image_size)
    both = seen & (ours[:, 2] > 0.5)
    assert both.sum() > 15
    assert np.median(np.linalg.norm(ours[both, :2] - legacy[both, :2], axis=1)) < 6.0
    x0, y0, x1, y1 = landmarks.mask_box  # the mask covers the region the model saw, the person inside it
    assert landmarks.mask is not None and landmarks.mask.shape == (y1 - y0, x1 - x0)
    full = landmarks.full_mask(video.image_size)
    assert full.shape == (720, 1280) and (full > 0.5).sum() > 5000
    inside = full[int(legacy[seen, 1].mean()), int(legacy[seen, 0].mean())]  # the body's centre is in the mask
    assert inside > 0.5
    assert stream.region is not None  # the next frame's region, from the auxiliary landmarks


def test_a_person_upside_down_is_found_by_the_turned_region():
    """On the sample frame turned upside down, the upright region gives confident nonsense (hence MoveNet's
    keypoints must agree); the region turned by 180 degrees gives the person's landmarks, mapped back."""
    from monocap.detect.blazepose import blazepose_to_coco23
    from monocap.detect.landmark_model import LandmarkModel, LandmarkStream, Region, region_from_keypoints
    from monocap.detect.movenet import MoveNet
    from monocap.detect.people import PeopleConfig, PeopleTracker

    video, frame = _sample_frame()
    w, h = video.image_size
    turned = np.ascontiguousarray(frame[::-1, ::-1])
    stream = LandmarkStream(LandmarkModel(), video.image_size)
    upright = stream.run(frame, region_from_keypoints(MoveNet(256)(frame)[0].keypoints))
    truth = blazepose_to_coco23(upright.image[:33], (w, h))
    truth[:, :2] = [w - 1, h - 1] - truth[:, :2]  # where the keypoints are in the turned frame
    base = region_from_keypoints(MoveNet(256)(frame)[0].keypoints)
    wrong = Region(np.array([w - 1, h - 1]) - base.centre, base.side, np.array([0.0, -1.0]))

    def error(found):
        kp = blazepose_to_coco23(found.image[:33], (w, h))
        return np.median(np.linalg.norm(kp[:, :2] - truth[:, :2], axis=1)[truth[:, 2] > 0.5])

    assert error(stream.run(turned, wrong)) > 40
    assert error(stream.run(turned, wrong.turned(180))) < 5
    # the tracker: a candidate whose keypoints are right but whose region starts upright is retried turned
    tracker = PeopleTracker(PeopleConfig(), w, h, 30.0, movenet=lambda f: [], search=lambda f: [])
    from monocap.detect.people import _Track

    track = _Track(0, np.array([0.0, 0, 10, 10]), stream=tracker._stream())
    keypoints = np.zeros((17, 3), np.float32)
    keypoints[:, :2] = truth[:17, :2]
    keypoints[:, 2] = truth[:17, 2]
    seen_kp = keypoints[keypoints[:, 2] > 0.5, :2]
    candidate = Candidate(np.r_[seen_kp.min(0), seen_kp.max(0)].astype(np.float32), keypoints, 0.8)
    keypoints_upright = candidate.keypoints.copy()
    keypoints_upright[[11, 12, 5, 6]] = keypoints_upright[[5, 6, 11, 12]]  # hips and shoulders swapped: "upright"
    seen = tracker._landmarks(track, turned, Candidate(candidate.box, keypoints_upright, 0.8))
    assert np.isfinite(seen.world).any()  # found by the landmark model, not MoveNet's stand-in
    both = (seen.keypoints[:17, 2] > 0.5) & (truth[:17, 2] > 0.5)
    assert np.median(np.linalg.norm(seen.keypoints[:17][both, :2] - truth[:17][both, :2], axis=1)) < 8


def _painted(frame: np.ndarray, box, torso, legs) -> None:
    """Paint a "person": the box's upper half in ``torso`` colour, the lower in ``legs``."""
    x0, y0, x1, y1 = (int(v) for v in box)
    mid = (y0 + y1) // 2
    frame[y0:mid, x0:x1] = torso
    frame[mid:y1, x0:x1] = legs


def _person(box, visible=True) -> Candidate:
    """MoveNet-like keypoints spread over a box (shoulders at a quarter, hips at the middle, knees at 3/4)."""
    x0, y0, x1, y1 = box
    kp = np.zeros((17, 3), np.float32)
    cx, w, h = (x0 + x1) / 2, x1 - x0, y1 - y0
    rows = {0: 0.05, 5: 0.2, 6: 0.2, 7: 0.35, 8: 0.35, 9: 0.5, 10: 0.5, 11: 0.5, 12: 0.5, 13: 0.75, 14: 0.75,
            15: 0.95, 16: 0.95}  # fmt: skip
    for k, r in rows.items():
        side = -1 if k in (5, 7, 9, 11, 13, 15) else (1 if k != 0 else 0)
        kp[k] = (cx + side * 0.3 * w, y0 + r * h, 0.9)
    return Candidate(np.asarray(box, np.float32), kp, 0.8)


def test_two_people_crossing_keep_their_identities(monkeypatch):
    """A scripted crossing: A walks right, B walks left, B hidden behind A for a few frames; each keeps their
    track (clothes and motion), with no stand-in from another person."""
    import monocap.detect.people as people

    class Absent:  # a landmark model that never finds anyone: MoveNet's keypoints stand in
        def __call__(self, patch):
            return np.zeros((39, 5)), 0.0, np.zeros((256, 256)), np.zeros((64, 64, 39)), np.zeros((39, 3))

    w, h, frames = 640, 480, 40
    script = []
    for t in range(frames):
        a = (40 + 12 * t, 150, 140 + 12 * t, 400)
        b = (500 - 12 * t, 160, 600 - 12 * t, 400)
        script.append((a, b, not 17 <= t <= 21))  # B is hidden while they overlap
    rendered = []
    for a, b, b_seen in script:
        frame = np.full((h, w, 3), 90, np.uint8)
        if b_seen:
            _painted(frame, b, (30, 30, 220), (230, 230, 40))
        _painted(frame, a, (220, 40, 40), (40, 160, 40))
        rendered.append(frame)
    calls = iter(range(10**6))

    def movenet(frame):
        a, b, b_seen = script[next(calls)]
        return [_person(a)] + ([_person(b)] if b_seen else [])

    config = people.PeopleConfig(find_every=1, rotate=False, masks=False)
    tracker = people.PeopleTracker(config, w, h, 30.0, movenet=movenet, search=lambda f: [], model=Absent())
    ids = {"a": [], "b": []}
    for frame, (a, b, b_seen) in zip(rendered, script, strict=True):
        found = tracker.step(frame)
        for name, box, visible in (("a", a, True), ("b", b, b_seen)):
            if not visible:
                continue
            centre = (box[0] + box[2]) / 2
            owner = [
                i
                for i, s in found.items()
                if abs(np.median(s.keypoints[:17, 0][s.keypoints[:17, 2] > 0]) - centre) < 20
            ]
            ids[name].append(owner[0] if owner else None)
    assert len(set(ids["a"])) == 1 and None not in ids["a"]
    assert len(set(ids["b"])) == 1 and None not in ids["b"] and ids["a"][0] != ids["b"][0]
    assert len(tracker.tracks) == 2  # B came back to their own track, not a new one


def test_main_subject_score_prefers_the_large_centred_active_person_seen_throughout():
    from monocap.detect.subject import main_scores

    t, size = 60, (640, 480)
    keypoints = np.zeros((3, t, 23, 3), np.float32)
    boxes = np.full((3, t, 4), np.nan, np.float32)
    rng = np.random.default_rng(0)
    for f in range(t):
        boxes[0, f] = (250, 100, 390, 420)  # the subject: centred, tall, moving their limbs
        keypoints[0, f, :, :2] = rng.uniform([250, 100], [390, 420], (23, 2))
        boxes[1, f] = (20, 300, 60, 400)  # a small bystander in a corner, standing still
        keypoints[1, f, :, :2] = np.linspace([20, 300], [60, 400], 23)
    boxes[2, :8] = (240, 60, 420, 470)  # someone tall and central, but only briefly
    keypoints[2, :8, :, :2] = rng.uniform([240, 60], [420, 470], (8, 23, 2))
    keypoints[..., 2] = np.isfinite(boxes[..., :1]).astype(np.float32)
    scores = main_scores(keypoints, boxes, size, 30.0)
    assert scores.argmax() == 0 and scores[1] < scores[0] / 4 and scores[2] < scores[0] / 2


def _tracks(n=2, t=5, labels=True):
    from monocap.types import Tracks

    keypoints = np.zeros((n, t, 23, 3), np.float32)
    keypoints[0, :, :, :2] = 100
    keypoints[0, :, :, 2] = 0.9
    keypoints[1, 2:, :, :2] = 300
    keypoints[1, 2:, :, 2] = 0.8
    boxes = np.full((n, t, 4), np.nan, np.float32)
    boxes[0] = (90, 90, 110, 110)
    boxes[1, 2:] = (290, 290, 310, 310)
    lab = np.zeros((t, 48, 64), np.uint8)
    lab[:, :10, :10] = 1
    lab[2:, 20:30, 20:30] = 2
    return Tracks(np.arange(n), keypoints, boxes, np.array([0.5, 0.1]), 0, "coco23", (64, 48), 30.0,
                  np.arange(t), labels=lab if labels else None)  # fmt: skip


def test_tracks_record_round_trip_person_and_summary(tmp_path):
    from monocap.detect.people import person_id
    from monocap.types import Tracks

    tracks = _tracks()
    tracks.save(tmp_path / "tracks")
    back = Tracks.load(tmp_path / "tracks")
    meta = json.loads((tmp_path / "tracks.json").read_text())
    assert meta["format"] == "monocap.tracks" and meta["main"] == 0 and meta["keypoint_names"] == list(COCO23_NAMES)
    assert meta["arrays"]["keypoints"]["shape"] == [2, 5, 23, 3] and meta["arrays"]["boxes"]["shape"] == [2, 5, 4]
    assert meta["arrays"]["labels_data"]["dtype"] == "uint8" and meta["labels_dtype"] == "uint8"
    np.testing.assert_array_equal(np.asarray(back.labels), tracks.labels)  # stored compressed, read back exactly
    person = back.person(1)
    masks = np.asarray(person.masks)
    assert person.num_frames == 5 and masks.dtype == bool and masks.sum() == 3 * 100
    assert (person.keypoints[:2, :, 2] == 0).all()
    np.testing.assert_array_equal(np.asarray(back.everyone_masks()), tracks.labels > 0)
    rows = back.summary()
    assert [r["frames"] for r in rows] == [5, 3] and rows[1]["first"] == 2 and rows[0]["main"]
    assert person_id(back, "main") == 0 and person_id(back, "1") == 1
    with pytest.raises(ValueRangeError, match=r"no person with id 7; the ids found: \[0, 1\]"):
        person_id(back, "7")
    import dataclasses

    with pytest.raises(ValueRangeError, match="main"):
        dataclasses.replace(tracks, main=5)
    bad = tracks.labels.copy()
    bad[0, 0, 0] = 9
    with pytest.raises(ValueRangeError, match="labels"):
        dataclasses.replace(tracks, labels=bad)


def test_tracking_metrics_count_switches_fragments_and_misses():
    from monocap.evaluate.tracking import tracking_report

    t = 20
    gt = np.zeros((2, t, 23, 3))
    gt[0, :, :, 0] = np.linspace(100, 120, 23)
    gt[0, :, :, 1] = np.linspace(100, 300, 23)
    gt[1] = gt[0]
    gt[1, :, :, 0] += 300
    gt[..., 2] = 1
    pred = gt.copy()
    pred[..., 2] = 0.9
    perfect = tracking_report(gt, pred)
    assert perfect.mota == 1 and perfect.idf1 == 1 and perfect.id_switches == 0 and perfect.keypoint_recall == 1
    swapped = pred.copy()
    swapped[:, 10:] = pred[::-1, 10:]  # the tracks swap people half-way
    r = tracking_report(gt, swapped)
    assert r.id_switches == 2 and r.misses == 0 and r.idf1 == pytest.approx(0.5)
    gap = pred.copy()
    gap[0, 5:8, :, 2] = 0  # person 0 missed for 3 frames
    r = tracking_report(gt, gap)
    assert r.misses == 3 and r.fragmentations == 1 and r.id_switches == 0 and r.person_recall == pytest.approx(37 / 40)
    assert r.matched_track == (0, 1)
    # person 1 steps behind person 0 (frames 10-19): only 5 of their keypoints are visible, and they fall where
    # person 0's track (20 px off person 0) has keypoints; the rest of person 1 is lower down, hidden. Person
    # 1's track is lost. Judged on the visible keypoints alone, the track would pass for person 1; on the whole
    # skeleton it stays person 0's: no switch, person 1 missed
    hidden = gt.copy()
    tracks = np.stack([pred[0], pred[1]])
    tracks[0, :, :, 0] += 20
    tracks[1, 10:, :, 2] = 0
    hidden[1, 10:, :5, :2] = tracks[0, 10:, :5, :2]
    hidden[1, 10:, 5:, :2] = tracks[0, 10:, 5:, :2] + [0.0, 150.0]
    hidden[1, 10:, 5:, 2] = 0
    r = tracking_report(hidden, tracks)
    assert r.id_switches == 0 and r.misses == 10 and r.matched_track == (0, 1)


def test_a_motion_reexpressed_in_another_cameras_world_is_posed_there(anny_body):
    """reexpress_motion is exact for Anny: the model posed with the new parameters gives the new joints."""
    import torch
    from scipy.spatial.transform import Rotation

    from monocap.fit.pipeline import reexpress_motion
    from monocap.types import Camera, Motion

    t = 3
    rng = np.random.default_rng(0)
    pose = rng.normal(0, 0.2, (t, len(anny_body.joint_names), 3))
    shape, trans = np.full((t, 6), 0.5), rng.normal(0, 1, (t, 3))

    def joints(p, tr):
        with torch.no_grad():
            out = anny_body(torch.as_tensor(p, dtype=torch.float32), torch.as_tensor(shape[:1], dtype=torch.float32),
                            torch.as_tensor(tr, dtype=torch.float32))  # fmt: skip
        return out.keypoints.double().numpy()

    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])

    def camera(rotvec, position):
        r = Rotation.from_rotvec(rotvec).as_matrix()
        return Camera(K, np.repeat(r[None], t, 0), np.tile(position, (t, 1)), (640, 480), True)

    kp = joints(pose, trans)
    names = tuple(f"k{i}" for i in range(kp.shape[1]))
    motion = Motion(body_model="anny", fps=30.0, frame_indices=np.arange(t), pose=pose, shape=shape,
                    translation=trans, joint_names=names, joints_world=kp, joints_cam=kp, K=K)  # fmt: skip
    moved = reexpress_motion(motion, camera([0.1, 0.5, -0.2], [0.3, 0.1, 4.0]), camera([-0.3, 0.1, 0.4], [0, 0, 3]))
    assert np.abs(joints(moved.pose, moved.translation) - moved.joints_world).max() < 1e-5
    assert np.abs(moved.joints_world - kp).max() > 0.5  # it did move


@pytest.fixture(scope="module")
def crossing(tmp_path_factory):
    """A small crowd sequence (2 people, 60 frames, 320x240): the subject waves, the other walks across."""
    from monocap.synth.crowd import CrowdSpec
    from monocap.synth.suites import render_suite

    out = tmp_path_factory.mktemp("crowd")
    spec = CrowdSpec("pair", 2, "procedural:wave", frames=60, width=320, height=240, seed=5)
    render_suite("crowd_test", 0, out, specs=[spec], progress=False)
    return out / "crowd_test" / "pair"


def test_crowd_sequence_ground_truth_per_person(crossing):
    gt = np.load(crossing / "gt.npz")
    labels = np.load(crossing / "masks.npz")["labels"]
    assert gt["keypoints2d"].shape == (2, 60, 23, 3) and gt["pose"].shape[:2] == (2, 60) and int(gt["subject"]) == 0
    assert labels.shape == (60, 240, 320) and set(np.unique(labels)) <= {0, 1, 2} and (labels == 1).any()
    # a keypoint is visible only where its own person (not the other one, nearer) covers its pixel
    kp = gt["keypoints2d"]
    for n in range(2):
        vis = kp[n, ..., 2] > 0
        t, k = np.nonzero(vis)
        x = np.clip(np.round(kp[n, t, k, 0]).astype(int), 0, 319)
        y = np.clip(np.round(kp[n, t, k, 1]).astype(int), 0, 239)
        assert (labels[t, y, x] == 3 - (n + 1)).mean() < 0.05  # hardly ever on the other person's pixels


def test_detect_tracks_and_run_every_person(crossing, tmp_path, capsys):
    """`monocap detect --people all`, `monocap tracks` and `monocap run --person all` on the crowd sequence:
    both people found with the subject as main, each fitted into people/ID/, the overlay, GLB and report show
    both, on one floor; a --person that does not exist lists the ids found."""
    from monocap.cli import main
    from monocap.evaluate.tracking import tracking_report
    from monocap.types import Detections, Motion, Tracks

    video = crossing / "frames.mp4"
    assert main(["detect", str(video), "--people", "all", "--out", str(tmp_path / "det")]) == 0
    tracks = Tracks.load(tmp_path / "det" / "tracks")
    gt = np.load(crossing / "gt.npz")
    report = tracking_report(gt["keypoints2d"], tracks.keypoints)
    assert len(tracks.track_ids) == 2 and report.id_switches == 0 and report.person_recall > 0.8
    assert report.matched_track[0] == tracks.index(tracks.main)  # the subject is the main person
    det = Detections.load(tmp_path / "det" / "detections")
    assert np.array_equal(det.keypoints, tracks.keypoints[tracks.index(tracks.main)])
    capsys.readouterr()
    assert main(["tracks", str(tmp_path / "det")]) == 0
    listing = capsys.readouterr().out
    assert "2 people in 60 frames" in listing and "<- main subject" in listing

    out = tmp_path / "run"
    assert main(["run", str(video), "--person", "all", "--out", str(out), "--skip", "bvh"]) == 0
    said = capsys.readouterr().out
    assert "floor: one for all 2 people, fitted to their feet; the camera" in said
    for pid in tracks.track_ids:
        motion = Motion.load(out / "people" / str(pid) / "motion")
        assert motion.num_frames == 60 and np.isfinite(motion.joints_world).all()
        assert Detections.load(out / "people" / str(pid) / "detections").num_frames == 60
    main_motion = Motion.load(out / "motion")
    assert np.allclose(main_motion.joints_world, Motion.load(out / "people" / str(tracks.main) / "motion").joints_world)
    # one floor for everyone: its direction from every person's feet, each person's planted feet held on it
    for pid in tracks.track_ids:
        motion = Motion.load(out / "people" / str(pid) / "motion")
        lowest = motion.joints_world[motion.observed][:, 15:23, 1].min(axis=1)
        assert abs(np.median(lowest)) < 0.15  # the walker's: 7 cm below it; 25 cm with the main subject's plane
    glb = (out / "motion.glb").read_bytes()
    doc = json.loads(glb[20 : 20 + int.from_bytes(glb[12:16], "little")])
    assert (
        len(doc["meshes"]) == 2
        and len(doc["skins"]) == 2
        and {"person_0_body", "person_1_body"} <= {n["name"] for n in doc["nodes"]}
    )
    html = (out / "report.html").read_text()
    assert "People found" in html and html.count('alt="person ') == 2
    from monocap.video import open_video

    assert open_video(out / "overlay.mp4").num_frames == 60
    assert main(["run", str(video), "--person", "7", "--out", str(tmp_path / "bad")]) == 1
    assert "no person with id 7; the ids found: [0, 1]" in capsys.readouterr().err


def test_heatmap_refinement_matches_its_reference_loop():
    from monocap.detect.landmark_model import refine_from_heatmap, refine_from_heatmap_reference

    rng = np.random.default_rng(1)
    heat = rng.normal(-2, 3, (64, 64, 39))
    landmarks = rng.uniform(-0.1, 1.1, (39, 2))  # some outside the heatmap, some at its edges
    landmarks[:3] = [[0.0, 0.0], [0.999, 0.5], [0.5, 0.01]]
    assert np.allclose(refine_from_heatmap(landmarks, heat), refine_from_heatmap_reference(landmarks, heat))


def test_a_video_with_nobody_in_it_is_a_clear_error(tmp_path, capsys):
    from monocap.cli import main
    from monocap.video import write_video

    write_video(tmp_path / "empty.mp4", (np.full((120, 160, 3), 90 + i, np.uint8) for i in range(12)), 30.0)
    assert main(["detect", str(tmp_path / "empty.mp4"), "--out", str(tmp_path / "det")]) == 1
    assert "no person detected in any of its 12 frames" in capsys.readouterr().err
    assert not (tmp_path / "det" / "tracks.npz").exists() and not (tmp_path / "det" / "detections.npz").exists()


def test_fragments_of_one_person_are_joined_but_not_two_people():
    """stitch: a track starting a second after another ended, where it ended, continues it; one starting far
    away, or in wholly other clothes, does not."""
    from monocap.detect.people import Accumulated, PeopleConfig, stitch

    t = 60
    config = PeopleConfig()

    def person(frames, x):
        kp = np.zeros((t, 23, 3), np.float32)
        kp[frames, :, 0] = np.linspace(x, x + 60, 23)
        kp[frames, :, 1] = np.linspace(100, 300, 23)
        kp[frames, :, 2] = 0.9
        return kp

    red, also_red, blue = np.zeros(256), np.zeros(256), np.zeros(256)
    red[3], also_red[3], also_red[4], blue[100] = 1.0, 0.6, 0.4, 1.0
    acc = Accumulated(
        [person(slice(0, 20), 100), person(slice(50, 60), 120), person(slice(25, 40), 500), person(slice(45, 55), 100)],
        [np.full((t, 23, 3), np.nan, np.float32) for _ in range(4)],
        None,
        [red, also_red, red, blue],
    )
    out = stitch(acc, config, 30.0)
    seen = [(k[..., 2] > 0).any(axis=1).sum() for k in out.keypoints]
    # track 1 (near track 0's end, similar clothes) continues track 0; track 2 is far; track 3 wears blue
    assert seen == [30, 0, 15, 10]


def test_movenet_ahead_in_its_worker_gives_the_same_tracks_as_stepping_alone(crossing):
    """`track_frames` starts MoveNet's scheduled finds on frames decoded ahead, in a worker thread; stepping the
    tracker frame by frame with no lookahead gives the same keypoints, masks and tracks."""
    from monocap.detect.people import PeopleConfig, PeopleTracker, _Gathered, track_frames
    from monocap.video import iter_frames, open_video

    video = open_video(crossing / "frames.mp4")
    frames = list(iter_frames(video))
    config = PeopleConfig()
    ahead = track_frames(iter(frames), video.image_size, video.fps, len(frames), config)
    tracker = PeopleTracker(config, *video.image_size, video.fps)
    alone = _Gathered(video.image_size, len(frames), config)
    try:
        for t, frame in enumerate(frames):
            alone.add(t, tracker.step(frame), len(tracker.tracks))
    finally:
        tracker.close()
    assert len(ahead.keypoints) == len(alone.keypoints) == 2
    for a, b in zip(ahead.keypoints, alone.keypoints, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.asarray(ahead.labels), np.asarray(alone.labels.build()))


def test_one_person_followed_alone_finds_less_often_and_a_newcomer_is_still_found(crossing):
    """The crossing with its walker painted out of the first 31 frames: while the subject is alone MoveNet runs
    every ``alone_every`` frames (fewer finds than every ``find_every``), the walker is found within
    ``alone_every`` frames of stepping in, and from then on both are found every ``find_every`` frames."""
    from monocap.detect.people import PeopleConfig, PeopleTracker, _Gathered
    from monocap.video import iter_frames, open_video

    labels = np.load(crossing / "masks.npz")["labels"]
    video = open_video(crossing / "frames.mp4")
    frames = np.stack(list(iter_frames(video)))
    background = (labels == 0)[..., None]
    scene = ((frames * background).sum(0) / np.maximum(background.sum(0), 1)).astype(np.uint8)
    enter = 31
    for t in range(enter):
        frames[t][labels[t] == 2] = scene[labels[t] == 2]

    def run(config):
        tracker = PeopleTracker(config, *video.image_size, video.fps)
        gathered, cadence = _Gathered(video.image_size, len(frames), config), []
        try:
            for t, frame in enumerate(frames):
                gathered.add(t, tracker.step(frame), len(tracker.tracks))
                cadence.append(tracker.cadence())
        finally:
            tracker.close()
        first = [int(np.argmax((k[..., 2] > 0).any(-1))) for k in gathered.keypoints]
        return tracker.finds, first, np.array(cadence)

    config = PeopleConfig()
    finds, first, cadence = run(config)
    finds_off, first_off, cadence_off = run(PeopleConfig(alone_every=config.find_every))
    assert (cadence_off == config.find_every).all() and first_off[0] == 0
    assert enter <= first_off[1] < enter + config.find_every
    assert (cadence[config.find_every * config.alone_after : enter] == config.alone_every).all()
    assert (cadence[enter + config.alone_every :] == config.find_every).all()
    assert first[0] == 0 and enter <= first[1] < enter + config.alone_every
    assert finds < finds_off - 5


def test_people_config_rejects_an_alone_cadence_off_the_find_cadence():
    from monocap.detect.people import PeopleConfig

    with pytest.raises(ValueError, match="multiple of find_every"):
        PeopleConfig(find_every=2, alone_every=5)
    with pytest.raises(ValueError, match="at least 1"):
        PeopleConfig(alone_after=0)


def test_the_reports_thumbnails_taken_from_the_detectors_frames_are_the_decoded_ones(crossing, monkeypatch):
    """Each person's thumbnail (their tallest box) kept as the detector goes equals the one decoded from the
    video afterwards, and then no frame is decoded again; without them the video is decoded."""
    import monocap.video
    from monocap.detect.people import detect_people
    from monocap.export.report import TallestCrops, people_summary
    from monocap.video import open_video

    video = open_video(crossing / "frames.mp4")
    crops = TallestCrops()
    tracks = detect_people(video, progress=False, observe=crops.offer)
    decoded = people_summary(video, tracks, {0})
    assert len(decoded) == 2 and all(row["thumbnail"] for row in decoded)
    real = monocap.video.read_frames
    asked: list[set] = []

    def counted(v, wanted):
        asked.append(set(wanted))
        return real(v, wanted)

    monkeypatch.setattr(monocap.video, "read_frames", counted)
    assert people_summary(video, tracks, {0}, crops=crops) == decoded and asked == []
    assert people_summary(video, tracks, {0}, crops=TallestCrops()) == decoded and len(asked) == 1


def test_synth_command_renders_the_crowd_suite(tmp_path):
    """`monocap synth --suite crowd` (the README's command; the option once refused it): one sequence, 3
    frames, with every person's ground truth."""
    from monocap.cli import main

    out = tmp_path / "synth"
    args = ["synth", "--suite", "crowd", "--only", "00_2people_wave", "--frames", "3", "--jobs", "1"]
    assert main([*args, "--out", str(out)]) == 0
    gt = np.load(out / "crowd" / "00_2people_wave" / "gt.npz")
    assert gt["keypoints2d"].shape[:2] == (2, 3) and (out / "crowd" / "suite.json").is_file()
