"""Keeping the detector on one person (monocap.detect.identity), on drawn frames: no detector involved."""

import numpy as np
import pytest

from monocap.detect.identity import IdentityGate, appearance, box_jump, drop_blips, person_box, similarity
from monocap.layout import COCO23_NAMES

W, H = 640, 480


def _keypoints(cx: float, top: float = 100.0, height: float = 300.0) -> np.ndarray:
    """A standing person's (23, 3) keypoints centred at x = cx: shoulders, hips, knees, ankles and the head."""
    kp = np.zeros((len(COCO23_NAMES), 3))
    rows = {"nose": 0.05, "shoulder": 0.2, "hip": 0.5, "knee": 0.75, "ankle": 0.95}
    for name, frac in rows.items():
        for side, dx in (("left", 30.0), ("right", -30.0)):
            key = name if name == "nose" else f"{side}_{name}"
            kp[COCO23_NAMES.index(key)] = (cx + (0 if name == "nose" else dx), top + frac * height, 0.9)
    return kp


def _frame(people: list[tuple[float, tuple, tuple]]) -> np.ndarray:
    """A grey frame with each person (cx, shirt RGB, trousers RGB) drawn as a shirt and trousers."""
    frame = np.full((H, W, 3), 128, np.uint8)
    for cx, shirt, trousers in people:
        x0, x1 = int(cx - 40), int(cx + 40)
        frame[160:250, x0:x1] = shirt
        frame[250:400, x0:x1] = trousers
    return frame


RED, BLUE, GREEN, YELLOW = (200, 30, 30), (30, 40, 160), (40, 170, 60), (220, 210, 40)


def test_boxes_jumps_and_similarity():
    kp = _keypoints(200)
    box = person_box(kp)
    assert box == pytest.approx((170, 115, 230, 385))
    assert box_jump(box, box) == 0.0
    assert box_jump(box, person_box(_keypoints(200 + 135))) == pytest.approx(0.5)
    kp[:, 2] = 0.1
    assert person_box(kp) is None
    a = appearance(_frame([(200, RED, BLUE)]), _keypoints(200))
    b = appearance(_frame([(200, GREEN, YELLOW)]), _keypoints(200))
    assert similarity(a, a) == pytest.approx(1.0)
    assert similarity(a, b) < 0.1
    legs_only = a.copy()
    legs_only[: len(a) // 2] = 0  # torso not seen: only the legs compare
    assert similarity(legs_only, a) == pytest.approx(1.0)
    torso_only = a.copy()
    torso_only[len(a) // 2 :] = 0
    assert similarity(legs_only, torso_only) is None  # nothing shared: no evidence
    with pytest.raises(ValueError, match="appearances"):
        similarity(a, a[:10])


def test_gate_follows_the_first_person_and_refuses_another():
    gate = IdentityGate()
    keep = []

    def step(frame, kp):
        ok = gate.check(frame, kp)
        gate.commit() if ok else gate.miss()
        keep.append(ok)

    # the main person (red shirt, blue trousers) walks right, with a second person standing on the right
    for i in range(15):
        step(_frame([(150 + 4 * i, RED, BLUE), (500, GREEN, YELLOW)]), _keypoints(150 + 4 * i))
    assert all(keep)
    # the tracker jumps to the other person: refused, frame after frame
    for _ in range(5):
        step(_frame([(500, GREEN, YELLOW)]), _keypoints(500))
    assert not any(keep[15:])
    # the main person comes back elsewhere: the clothes match, accepted again
    step(_frame([(350, RED, BLUE), (500, GREEN, YELLOW)]), _keypoints(350))
    assert keep[-1] and gate.lost == 0
    # a different person where the main person stands: the clothes differ, refused
    step(_frame([(352, GREEN, YELLOW)]), _keypoints(352))
    assert not keep[-1]
    # the main person right after: accepted (close to the last box, clothes match)
    step(_frame([(354, RED, BLUE)]), _keypoints(354))
    assert keep[-1]


def test_a_jump_before_the_reference_is_learnt_restarts_the_track():
    """An early false detection must not lock the identity: until ``warmup`` frames are seen, a jump
    follows the new detection and forgets the old reference; after it, the same jump is refused."""
    gate = IdentityGate(warmup=3)
    assert gate.check(_frame([(150, RED, BLUE)]), _keypoints(150))
    gate.commit()
    assert gate.check(_frame([(450, GREEN, YELLOW)]), _keypoints(450))  # a jump on the second frame
    gate.commit()
    assert (
        gate.seen == 1
        and similarity(gate.reference, appearance(_frame([(450, GREEN, YELLOW)]), _keypoints(450))) > 0.99
    )
    for _ in range(3):
        assert gate.check(_frame([(450, GREEN, YELLOW)]), _keypoints(450))
        gate.commit()
    assert not gate.check(_frame([(150, RED, BLUE)]), _keypoints(150))  # now the identity holds
    gate.miss()
    with pytest.raises(ValueError, match="commit"):
        gate.commit()


def test_a_person_lost_for_a_while_is_found_again_nearby():
    """After frames without the person, a detection a little farther than one frame's jump (the person
    walked on while missed) is still within reach; far beyond it the clothes decide."""
    gate = IdentityGate()
    for i in range(12):
        assert gate.check(_frame([(150 + 2 * i, RED, BLUE)]), _keypoints(150 + 2 * i))
        gate.commit()
    for _ in range(10):
        gate.miss()
    near = 172 + 300 * 0.9  # 0.9 box heights: beyond one frame's 0.6, within 0.6 + 10 x 0.05
    assert gate.check(_frame([(near, GREEN, YELLOW)]), _keypoints(near)) is False  # different clothes
    assert gate.check(_frame([(near, RED, BLUE)]), _keypoints(near))
    # without the clothes to tell (no torso or thighs seen), reach alone decides
    gate.commit()
    for _ in range(10):
        gate.miss()
    x = gate.box[0] + 30
    faceless = _keypoints(x + 300 * 0.9)
    faceless[[COCO23_NAMES.index(n) for n in ("left_hip", "right_hip")], 2] = 0.0
    assert appearance(_frame([(x, RED, BLUE)]), faceless) is None
    assert gate.check(_frame([]), faceless)
    far = _keypoints(x + 300 * 3.0)
    far[[COCO23_NAMES.index(n) for n in ("left_hip", "right_hip")], 2] = 0.0
    assert not gate.check(_frame([]), far)


def _clip(tracks: dict[int, np.ndarray], frames: int = 40) -> np.ndarray:
    """(frames, 23, 3) keypoints: frame -> its (23, 3) keypoints, the other frames undetected."""
    kp = np.zeros((frames, len(COCO23_NAMES), 3))
    for i, k in tracks.items():
        kp[i] = k
    return kp


def test_drop_blips_drops_an_early_false_detection_and_keeps_the_track():
    """A small false 'person' in the first frames (as MediaPipe found in a synthetic clip), then the person
    walking: the false detections go, every frame of the person stays, and the input is not changed."""
    track = {i: _keypoints(200 + 3 * i) for i in range(12, 40)}
    clip = _clip({0: _keypoints(500, top=40, height=60), 10: _keypoints(505, top=42, height=60), **track})
    kept = drop_blips(clip)
    seen = (kept[..., 2] > 0).any(axis=1)
    assert not seen[[0, 10]].any() and seen[12:].all()
    np.testing.assert_array_equal(kept[12:], clip[12:])
    assert (clip[0, :, 2] > 0).any()  # a copy
    # a single frame of the person jumping by a fraction of their height stays on the track
    jumpy = clip.copy()
    jumpy[25] = _keypoints(200 + 75 + 100)
    assert (drop_blips(jumpy)[25, :, 2] > 0).any()
    # the same clip shifted far in one frame: that frame is off the track
    jumpy[25] = _keypoints(600)
    assert not (drop_blips(jumpy)[25, :, 2] > 0).any()


def test_drop_blips_keeps_long_runs_and_clips_without_one():
    # the person leaves and comes back elsewhere: both long runs stay
    both = _clip({**{i: _keypoints(150) for i in range(10)}, **{i: _keypoints(500) for i in range(20, 30)}})
    np.testing.assert_array_equal(drop_blips(both), both)
    # only brief detections: nothing to tell the person by, so nothing is dropped
    brief = _clip({0: _keypoints(150), 1: _keypoints(150), 20: _keypoints(500)})
    np.testing.assert_array_equal(drop_blips(brief), brief)
    with pytest.raises(ValueError, match="keypoints must be"):
        drop_blips(both[:, :17])
