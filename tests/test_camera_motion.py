"""The camera-motion check's drift: measured against a keyframe, so that a long still clip does not drift."""

import cv2
import numpy as np
import pytest

from monocap.camera import motion
from monocap.camera.motion import CameraMotionCheck


def _scene(width=1400, height=360, seed=0):
    """A textured background (H, W, 3) uint8, wider than the frames cut from it."""
    rng = np.random.default_rng(seed)
    grey = cv2.GaussianBlur(rng.integers(0, 256, (height, width), dtype=np.uint8), (7, 7), 0)
    return np.repeat(cv2.normalize(grey, None, 0, 255, cv2.NORM_MINMAX)[..., None], 3, axis=2)


def _checked(offsets, scene, bias_px=0.0, monkeypatch=None):
    """The check fed 640x360 frames cut from ``scene`` at integer x ``offsets`` (the camera panning right by
    that many pixels); every registration the check makes biased by ``bias_px`` in x (an estimator's small
    systematic error, as real footage gives)."""
    if bias_px:
        real = motion._tracked_transform

        def biased(*args):
            transform = real(*args)
            if transform is not None:
                transform = transform.copy()
                transform[0, 2] += bias_px
            return transform

        monkeypatch.setattr(motion, "_tracked_transform", biased)
    check = CameraMotionCheck((640, 360), len(offsets), motion.CameraMotionConfig(gap=1))
    for t, x in enumerate(offsets):
        if check.wants(t):
            check.add(np.ascontiguousarray(scene[:, x : x + 640]))
    return check.result()


def test_a_still_cameras_drift_does_not_grow_with_the_clip(monkeypatch):
    """400 pairs, each registration 0.05 px off: chained pair by pair that adds up to 20 px (3.1% of the width,
    past the 3% that decides "moving"); measured against the keyframe it stays one registration's error."""
    result = _checked([0] * 401, _scene(), bias_px=0.05, monkeypatch=monkeypatch)
    assert result.static
    assert result.measured == 400
    assert result.drift_share * 640 == pytest.approx(0.05, abs=0.02)
    assert np.nanmedian(result.motion_px) < 0.01  # pair to pair, the bias cancels


def test_a_pan_drifts_by_its_path_across_keyframes(monkeypatch):
    """A pan of 4 px a frame over 150 frames (600 px, past several keyframes at 10% of the width each) drifts
    by its whole path, the estimator's bias added once per keyframe, not once per pair."""
    offsets = [4 * t for t in range(151)]
    result = _checked(offsets, _scene(), bias_px=0.05, monkeypatch=monkeypatch)
    assert not result.static
    assert result.drift_share * 640 == pytest.approx(600, abs=1.5)
    assert np.nanmedian(result.motion_px) == pytest.approx(4.0, abs=0.05)  # the bias cancels pair to pair
    unbiased = _checked(offsets, _scene())
    assert unbiased.drift_share * 640 == pytest.approx(600, abs=1.5)
