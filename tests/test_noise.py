import numpy as np

from monocap.synth.noise import NoiseConfig, simulate_detections


def _truth(t=400, visible=True):
    rng = np.random.default_rng(0)
    base = rng.uniform(200, 400, (1, 23, 2))
    xy = np.repeat(base, t, axis=0)
    vis = np.full((t, 23, 1), 1.0 if visible else 0.0)
    return np.concatenate([xy, vis], -1)


def test_jitter_scales_with_person_size_and_is_seeded():
    truth = _truth()
    cfg = NoiseConfig(outlier_prob=0, swap_prob=0, dropout_visible=0, looks_hidden=0)
    a = simulate_detections(truth, (640, 480), np.random.default_rng(1), cfg)
    b = simulate_detections(truth, (640, 480), np.random.default_rng(1), cfg)
    np.testing.assert_array_equal(a, b)
    size = np.linalg.norm(truth[0, :, :2].max(0) - truth[0, :, :2].min(0))
    err = a[..., :2] - truth[..., :2]
    assert abs(err.std() / (cfg.sigma * size) - 1) < 0.15
    assert (a[..., 2] >= 0.55).all() and (a[..., 2] <= 0.98).all()


def test_dropouts_more_likely_when_occluded_and_never_outside():
    visible = simulate_detections(_truth(), (640, 480), np.random.default_rng(2))
    hidden = simulate_detections(_truth(visible=False), (640, 480), np.random.default_rng(2))
    assert (visible[..., 2] == 0).mean() < 0.05
    assert 0.4 < (hidden[..., 2] == 0).mean() < 0.6
    reported = hidden[..., 2][hidden[..., 2] > 0]
    assert np.median(reported) < 0.3 and 0.1 < (reported > 0.5).mean() < 0.2  # mostly low; 15% look visible
    assert 0.02 < (visible[..., 2][visible[..., 2] > 0] < 0.5).mean() < 0.04  # 3% of the visible look hidden
    outside = _truth()
    outside[:, 0, 0] = -50
    out = simulate_detections(outside, (640, 480), np.random.default_rng(3))
    assert (out[:, 0, 2] == 0).all()


def test_left_right_swaps_happen_at_the_configured_rate():
    truth = _truth(t=2000)
    cfg = NoiseConfig(sigma=0.0, outlier_prob=0, dropout_visible=0, swap_prob=0.02, swap_frames=(1, 1))
    out = simulate_detections(truth, (640, 480), np.random.default_rng(4), cfg)
    swapped = np.abs(out[:, 13, :2] - truth[:, 14, :2]).max(axis=1) < 1e-3  # left knee where the right is
    assert 0.01 < swapped.mean() < 0.03


def test_confidence_does_not_know_the_error():
    """A detector does not know which of its keypoints are off: far-off outliers and swapped keypoints get the
    same confidences as the rest."""
    truth = _truth(t=3000)
    cfg = NoiseConfig(outlier_prob=0.1, outlier_scale=0.5, swap_prob=0.05, dropout_visible=0)
    out = simulate_detections(truth, (640, 480), np.random.default_rng(5), cfg)
    error = np.linalg.norm(out[..., :2] - truth[..., :2], axis=-1)
    far, near = out[..., 2][error > 40], out[..., 2][error < 5]
    assert len(far) > 1000 and len(near) > 1000
    assert abs(far.mean() - near.mean()) < 0.01
