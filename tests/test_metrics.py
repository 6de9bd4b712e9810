import numpy as np
import pytest

from monocap.errors import ShapeError, ValueRangeError
from monocap.evaluate.image import mask_iou, out_of_mask_rate, psnr_db, ssim
from monocap.evaluate.world import (
    accel_ms2,
    ate_m,
    foot_sliding_mm,
    jitter_10ms3,
    rte_percent,
    skating_ratio,
    toe_penetration_mm,
    umeyama,
    w_mpjpe,
)


def _rot(theta):
    return np.array([[np.cos(theta), 0, np.sin(theta)], [0, 1, 0], [-np.sin(theta), 0, np.cos(theta)]])


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(30, 3))
    s, r, t = umeyama(x, 2.5 * x @ _rot(0.4).T + [1, -2, 3])
    assert s == pytest.approx(2.5) and np.allclose(r, _rot(0.4)) and np.allclose(t, [1, -2, 3])


def test_jitter_of_a_known_cubic():
    fps = 30.0
    time = np.arange(20) / fps
    x = np.zeros((20, 1, 3))
    x[:, 0, 0] = time**3  # third derivative 6 m/s^3 everywhere
    assert jitter_10ms3(x, fps) == pytest.approx(0.6)


def test_acceleration_of_a_known_parabola():
    fps = 30.0
    time = np.arange(12) / fps
    x = np.zeros((12, 2, 3))
    x[:, :, 1] = 0.5 * 2.0 * time[:, None] ** 2  # 2 m/s^2 along y, both joints
    assert accel_ms2(x, fps) == pytest.approx(2.0)
    assert np.isnan(accel_ms2(x[:2], fps))


def test_skating_ratio_follows_rohm_rule():
    """002's Skat: a frame counts when both feet skate; a foot skates when its ankle and toe both move faster than
    0.1 m/s horizontally, the ankle under 15 cm and the toe under 10 cm."""
    fps, t = 10.0, 11
    ankles, toes = np.zeros((t, 2, 3)), np.zeros((t, 2, 3))
    ankles[..., 1], toes[..., 1] = 0.08, 0.03
    ankles[..., 0] = toes[..., 0] = np.linspace(0, 0.5, t)[:, None]  # 0.5 m/s: both feet skate in all 10 frames
    assert skating_ratio(ankles, toes, fps) == 1.0
    half = ankles.copy(), toes.copy()
    for x in half:
        x[6:, 1, 0] = x[5, 1, 0]  # the right foot stops after frame 5: frames 1-5 of 10 have both skating
    assert skating_ratio(*half, fps) == pytest.approx(0.5)
    high = ankles.copy()
    high[:, 0, 1] = 0.16  # the left ankle over 15 cm: that foot never skates, so no frame counts
    assert skating_ratio(high, toes, fps) == 0.0
    toe_high = toes.copy()
    toe_high[:, 1, 1] = 0.11  # a toe over 10 cm
    assert skating_ratio(ankles, toe_high, fps) == 0.0
    slow = ankles.copy()
    slow[..., 0] = np.linspace(0, 0.05, t)[:, None]  # ankles at 0.05 m/s: under the threshold
    assert skating_ratio(slow, toes, fps) == 0.0
    vertical = ankles.copy(), toes.copy()
    for x in vertical:
        x[..., 0] = 0.0
        x[1::2, :, 1] += 0.05  # up and down 5 cm a frame (0.5 m/s), under both heights: not horizontal, no skating
    assert skating_ratio(*vertical, fps) == 0.0


def test_foot_sliding_follows_wham():
    """Contact where the true point moves under 1 cm in a frame (in 3D, at any height); the predicted point's 3D
    displacement over those point-frames, mm."""
    t = 6
    gt = np.zeros((t, 4, 3))
    gt[..., 1] = 0.3  # no height test: a still point 30 cm up is in contact
    gt[:, 0, 0] = np.arange(t) * 0.02  # point 0 moves 2 cm per frame: never in contact
    pred = np.zeros((t, 4, 3))
    pred[:, :, 0] = np.arange(t)[:, None] * 0.003
    pred[:, :, 2] = np.arange(t)[:, None] * 0.004  # 5 mm per frame, in 3D
    pred[:, 0, 0] = np.arange(t) * 0.1  # point 0's 100 mm per frame does not count
    assert foot_sliding_mm(pred, gt) == pytest.approx(5.0)
    assert np.isnan(foot_sliding_mm(pred, gt + np.arange(t)[:, None, None] * [0.02, 0, 0]))  # no contact


def test_toe_penetration_follows_rohm():
    toes = np.array([[[0, 0.01, 0], [0, 0.0, 0]], [[0, -0.02, 0], [0, 0, 0]], [[0, -0.01, 0], [0, -0.03, 0]]])
    assert toe_penetration_mm(toes) == pytest.approx((0.02 + 0.01 + 0.03) / 6 * 1000)  # over every frame and toe
    assert toe_penetration_mm(np.abs(toes)) == 0.0


def test_world_mpjpe_alignments():
    rng = np.random.default_rng(1)
    gt = rng.normal(size=(200, 5, 3))
    moved = 2.0 * gt @ _rot(1.0).T + [3, 0, 1]  # one similarity for everything: both are zero
    assert w_mpjpe(moved, gt) == pytest.approx(0.0, abs=1e-6)
    assert w_mpjpe(moved, gt, whole_chunk=True) == pytest.approx(0.0, abs=1e-6)
    drift = gt + np.linspace(0, 1, 200)[:, None, None] * [1, 0, 0]  # drifts 1 m over the clip
    assert w_mpjpe(drift, gt) > w_mpjpe(drift, gt, whole_chunk=True) > 0


def test_rte_and_ate():
    """RTE aligns rigidly (no scale, as WHAM / GVHMR / TRAM): a rigid move costs nothing, a change of scale does."""
    x = np.linspace(0, 10, 50)
    path = np.c_[x, np.zeros(50), np.zeros(50)]
    assert rte_percent(path @ _rot(0.3).T + 7, path) == pytest.approx(0.0, abs=1e-9)
    # half the size: the best rigid fit centres it, leaving |0.5 (x - 5)| per frame, over a 10 m path
    assert rte_percent(0.5 * path @ _rot(0.3).T + 7, path) == pytest.approx(100 * np.abs(0.5 * (x - 5)).mean() / 10)
    bent = path.copy()
    bent[25:, 2] = 1.0
    assert rte_percent(bent, path) > 0
    ate = ate_m(path + np.array([0, 0, 1.0]), path, with_scale=False)
    assert ate["rmse"] == pytest.approx(0.0, abs=1e-9) and ate["mean"] == pytest.approx(0.0, abs=1e-9)


def test_ate_agrees_with_evo():
    from evo.core import metrics
    from evo.core.trajectory import PosePath3D

    rng = np.random.default_rng(0)
    gt = np.cumsum(rng.normal(0, 0.1, (50, 3)), 0)
    pred = 0.5 * gt @ _rot(0.7).T + [1, 2, 3] + rng.normal(0, 0.01, (50, 3))

    def evo_ate(with_scale):
        def path(p):
            poses = [np.eye(4) for _ in p]
            for m, x in zip(poses, p, strict=True):
                m[:3, 3] = x
            return PosePath3D(poses_se3=poses)

        a, b = path(gt), path(pred)
        b.align(a, correct_scale=with_scale)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((a, b))
        return {k: ape.get_statistic(getattr(metrics.StatisticsType, k)) for k in ("rmse", "mean")}

    for with_scale in (True, False):
        ours, evo = ate_m(pred, gt, with_scale), evo_ate(with_scale)
        assert ours["rmse"] == pytest.approx(evo["rmse"], rel=1e-9)
        assert ours["mean"] == pytest.approx(evo["mean"], rel=1e-9) and ours["mean"] < ours["rmse"]


def test_mask_metrics_exclude_occluded_pixels():
    gt = np.zeros((1, 4, 4), bool)
    gt[0, :2] = True  # 8 pixels
    pred = np.zeros_like(gt)
    pred[0, 1:3] = True  # 4 inside, 4 outside
    assert mask_iou(pred, gt) == pytest.approx(4 / 12)
    assert out_of_mask_rate(pred, gt) == pytest.approx(4 / 8)
    occluded = np.zeros_like(gt)
    occluded[0, 2] = True  # the predicted pixels outside the mask are hidden by the scene: not counted
    assert out_of_mask_rate(pred, gt, occluded) == 0.0
    assert mask_iou(pred, gt, occluded) == pytest.approx(4 / 8)


def test_out_of_mask_rate_is_relative_to_the_mask_per_frame():
    """002's OMR: |P \\ G| / |G| in each frame, averaged over frames (not pooled, not over |P|)."""
    gt = np.zeros((3, 4, 4), bool)
    gt[0, :2] = True  # 8 pixels
    gt[1, 0] = True  # 4 pixels
    pred = np.zeros_like(gt)
    pred[0, 1, 0] = pred[0, 2, :3] = True  # 1 inside, 3 outside: 3 / 8
    pred[1, 3, :2] = True  # 2 outside: 2 / 4
    pred[2, 0, 0] = True  # no ground truth in frame 2: not counted
    assert out_of_mask_rate(pred, gt) == pytest.approx((3 / 8 + 2 / 4) / 2)


def test_psnr_and_ssim_agree_with_scikit_image():
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity

    rng = np.random.default_rng(0)
    a = rng.uniform(0, 1, (48, 64, 3))
    b = np.clip(a + rng.normal(0, 0.08, a.shape), 0, 1)
    assert psnr_db(a, b) == pytest.approx(peak_signal_noise_ratio(a, b, data_range=1.0), rel=1e-9)
    ref = structural_similarity(a, b, channel_axis=2, data_range=1.0, gaussian_weights=True, sigma=1.5,
                                use_sample_covariance=True)  # fmt: skip
    assert ssim(a, b) == pytest.approx(ref, rel=1e-9)
    assert ssim(a, a) == pytest.approx(1.0) and psnr_db(a, a) == float("inf")


def test_vertex_error_is_root_aligned():
    from monocap.evaluate.metrics3d import vertex_error

    rng = np.random.default_rng(0)
    v = rng.normal(size=(3, 50, 3))
    root = rng.normal(size=(3, 3))
    assert vertex_error(v + [1.0, 0, 0], v, root + [1.0, 0, 0], root) == pytest.approx(0.0, abs=1e-9)
    assert vertex_error(v + [0.01, 0, 0], v, root, root) == pytest.approx(10.0)


def test_eval_command_on_perfect_and_perturbed_motions(smoke, tmp_path, capsys):
    import json

    from monocap.cli import main
    from monocap.types import Motion

    seq = smoke[0] / "walk_static"
    gt = np.load(seq / "gt.npz")
    names = tuple(str(n) for n in gt["joint_names"])
    t = len(gt["pose"])

    def motion(joints_world, joints_cam):
        return Motion("anny", 30.0, np.arange(t), gt["pose"], np.tile(gt["shape"], (t, 1)), gt["translation"], names,
                      joints_world, joints_cam, gt["K"])  # fmt: skip

    motion(gt["joints_world"], gt["joints_cam"]).save(tmp_path / "perfect")
    assert main(["eval", str(tmp_path / "perfect.npz"), str(seq), "--out", str(tmp_path / "m.json")]) == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["mpjpe_mm"] == pytest.approx(0, abs=1e-6) and m["w_mpjpe100_mm"] == pytest.approx(0, abs=1e-4)
    assert m["pck150"] == 1.0 and m["rte_percent"] == pytest.approx(0, abs=1e-6)
    assert "mpjpe_mm" in capsys.readouterr().out
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 0.02, gt["joints_cam"].shape)
    motion(gt["joints_world"] + noise, gt["joints_cam"] + noise).save(tmp_path / "noisy")
    assert main(["eval", str(tmp_path / "noisy.npz"), str(seq), "--out", str(tmp_path / "n.json")]) == 0
    n = json.loads((tmp_path / "n.json").read_text())
    assert 20 < n["mpjpe_mm"] < 60 and n["accel_error_ms2"] > 10 and n["jitter_10ms3"] > m["jitter_10ms3"]
    assert main(["eval", str(tmp_path / "noisy.npz"), str(tmp_path)]) == 1  # no gt.npz there


def test_bench_suite_runs_the_pipeline_and_reports(smoke, tmp_path, capsys):
    import json

    from monocap.cli import main

    synth_dir = smoke[0].parent
    args = ["bench", "--suite", "smoke", "--synth-dir", str(synth_dir), "--intrinsics", "true"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["intrinsics"] == "true" and set(report["focal_error_percent"].values()) == {0.0}
    # the smoke suite's mocap sequence comes from the score clip that shares subject and action with a train clip
    assert "train clip 131_01" in report["score_clip_notes"]["131_02"]
    assert "Note on the score clip 131_02" in (tmp_path / "report.md").read_text()
    assert report["input"] == "mediapipe" and set(report["sequences"]) == {"walk_static", "mocap_shake_pillar"}
    assert report["failed"] == {}
    # measured: MPJPE 98 / 215 mm, PA-MPJPE 57 / 165 mm (the 320x240 smoke clips; the second shaken and occluded)
    bounds = {"walk_static": (130, 75), "mocap_shake_pillar": (280, 215)}
    for name, row in report["sequences"].items():
        assert row["detect_seconds"] > 0 and row["fit_seconds"] > 0
        assert row["mpjpe_mm"] < bounds[name][0] and row["pa_mpjpe_mm"] < bounds[name][1], (name, row)
    assert "| **mean** (2 of 2 scored) |" in (tmp_path / "report.md").read_text()
    args = ["bench", "suite", "--suite", "smoke", "--synth-dir", str(synth_dir), "--stages", "fit", "--source", "gt"]
    assert main([*args, "--out", str(tmp_path / "gt")]) == 0
    gt_report = json.loads((tmp_path / "gt" / "report.json").read_text())
    assert gt_report["input"] == "gt" and gt_report["intrinsics"] == "guessed"
    walk = gt_report["sequences"]["walk_static"]  # exact 2D, guessed focal: measured 75 / 42 mm, mask IoU 0.92
    assert walk["mpjpe_mm"] < 95 and walk["pa_mpjpe_mm"] < 55 and walk["mask_iou"] > 0.88


def test_bench_suite_counts_a_failed_detection(smoke, tmp_path, monkeypatch, capsys):
    """A sequence where the detector finds nobody is reported as failed and counted as PCK 0, not left out."""
    import json

    import monocap.detect.people as people
    from monocap.cli import main
    from monocap.detect.mediapipe_pose import DetectionError

    real = people.detect_subject

    def nobody_in_the_walk(video, *args, **kwargs):
        if "walk_static" in str(video.source):
            raise DetectionError("no person detected in any frame")
        return real(video, *args, **kwargs)

    monkeypatch.setattr(people, "detect_subject", nobody_in_the_walk)
    synth_dir = smoke[0].parent
    args = ["bench", "--suite", "smoke", "--synth-dir", str(synth_dir), "--stages", "detect", "--out", str(tmp_path)]
    assert main(args) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert list(report["failed"]) == ["walk_static"] and "no person" in report["failed"]["walk_static"]
    pck = report["sequences"]["mocap_shake_pillar"]["pck_coco17"]
    assert report["sequences"]["walk_static"]["pck_coco17"] == 0.0 and pck > 0.3
    assert report["mean"]["pck_coco17"] == pytest.approx(pck / 2)
    text = (tmp_path / "report.md").read_text()
    assert "Failed: 1 of 2 sequences" in text and "(1 of 2 scored)" in text
    assert "Failed: 1 of 2 sequences" in capsys.readouterr().out


def test_mesh_metrics_of_the_true_mesh_and_of_a_shifted_one(smoke, anny_body):
    import torch

    from monocap.evaluate.motion_eval import evaluate_motion
    from monocap.types import Motion

    seq = smoke[0] / "walk_static"
    gt = np.load(seq / "gt.npz")
    names = tuple(str(n) for n in gt["joint_names"])
    t = 12  # a prefix of the sequence keeps the test quick
    gt_cut = {k: gt[k][:t] for k in ("pose", "translation", "joints_world", "joints_cam", "world_to_cam")}
    with torch.no_grad():
        v = (
            anny_body(
                torch.as_tensor(gt_cut["pose"], dtype=torch.float32),
                torch.as_tensor(gt["shape"][None], dtype=torch.float32),
                torch.as_tensor(gt_cut["translation"], dtype=torch.float32),
                with_vertices=True,
            )
            .vertices.double()
            .numpy()
        )
    w2c = gt_cut["world_to_cam"]
    v_cam = np.einsum("tij,tvj->tvi", w2c[:, :3, :3], v) + w2c[:, None, :3, 3]
    cut = seq.parent / "cut"
    cut.mkdir(exist_ok=True)
    np.savez(cut / "gt.npz", **{**{k: gt[k] for k in gt.files}, **gt_cut})
    masks = np.load(seq / "masks.npz")
    np.savez(cut / "masks.npz", **{k: masks[k][:t] for k in masks.files})

    def motion(vertices, joints_cam=gt_cut["joints_cam"]):
        return Motion("anny", 30.0, np.arange(t), gt_cut["pose"], np.tile(gt["shape"], (t, 1)), gt_cut["translation"],
                      names, gt_cut["joints_world"], joints_cam, gt["K"], vertices.astype(np.float32),
                      anny_body.faces)  # fmt: skip

    m = evaluate_motion(motion(v_cam), cut, anny_body)
    assert m["pve_mm"] < 0.1 and m["pa_pve_mm"] < 0.1
    assert m["mask_iou"] > 0.93 and m["out_of_mask_rate"] < 0.04  # the mask is drawn at 2x supersampling
    shifted = evaluate_motion(motion(v_cam + [0.1, 0, 0], gt_cut["joints_cam"] + [0.1, 0, 0]), cut, anny_body)
    assert shifted["pve_mm"] == pytest.approx(0.0, abs=0.1)  # root-aligned: a shift of the body is not a PVE error
    assert shifted["mask_iou"] < m["mask_iou"] - 0.1 and shifted["out_of_mask_rate"] > m["out_of_mask_rate"] + 0.1
    bigger = evaluate_motion(motion(v_cam * [1, 1.1, 1]), cut, anny_body)
    assert bigger["pve_mm"] > 10 and bigger["pa_pve_mm"] < bigger["pve_mm"]


def test_a_rigid_camera_motion_changes_mpjpe_but_not_pa_mpjpe_and_auc_known_value():
    from monocap.evaluate.metrics3d import joint_metrics

    rng = np.random.default_rng(1)
    gt = rng.normal(size=(5, 12, 3)) * 0.3 + [0, 0, 4]
    theta = 0.2  # the same skeleton seen by a camera turned 0.2 rad and moved
    rot = np.array([[1, 0, 0], [0, np.cos(theta), -np.sin(theta)], [0, np.sin(theta), np.cos(theta)]])
    moved = gt @ rot.T + [0.3, -0.1, 0.5]
    m = joint_metrics(moved, gt, (1, 2), 30.0)
    assert m["mpjpe_mm"] > 50 and m["pa_mpjpe_mm"] == pytest.approx(0.0, abs=1e-6)
    off = gt.copy()
    off[:, 3:] += [0.0, 0.0, 0.0725]  # 72.5 mm: counted at thresholds 75..150 mm, i.e. 16 of 31
    m = joint_metrics(off, gt, (1, 2), 30.0)
    assert m["auc"] == pytest.approx((3 / 12 * 31 + 9 / 12 * 16) / 31) and m["pck150"] == 1.0


def _keypoints(rng, t=40, k=5):
    kp = np.concatenate([rng.uniform(50, 400, size=(t, k, 2)), np.ones((t, k, 1))], axis=-1)
    return kp


def test_slow_error_keeps_a_constant_error_and_averages_alternating_noise_away():
    from monocap.evaluate.keypoints2d import fast_error_share, slow_error

    rng = np.random.default_rng(0)
    gt = _keypoints(rng)
    offset = np.array([3.0, -2.0])
    pred = gt.copy()
    pred[..., :2] += offset
    pred[7:10, 2, 2] = 0.0  # unreported: no error there, and not averaged in
    slow, ok = slow_error(pred, gt, window=9)
    assert not ok[7:10, 2].any() and ok.sum() == ok.size - 3
    assert np.allclose(slow[ok], offset) and np.all(slow[~ok] == 0)
    assert fast_error_share(pred, gt) == pytest.approx(0.0, abs=1e-12)
    sign = np.where(np.arange(len(gt)) % 2 == 0, 1.0, -1.0)[:, None, None]
    pred[..., :2] = gt[..., :2] + offset + 4.0 * sign
    slow, ok = slow_error(pred, gt, window=9)
    # nine alternating frames of +-4 px average to +-4/9 px (away from the ends and the gap, where fewer count)
    assert np.allclose(np.abs(slow[5:-5, [0, 1, 3, 4]] - offset), 4.0 / 9.0)
    white = gt.copy()
    white[..., :2] += rng.normal(scale=3.0, size=gt[..., :2].shape)
    assert fast_error_share(white, gt, window=9) == pytest.approx(1 - 1 / 9, abs=0.05)
    assert np.isnan(fast_error_share(gt, gt))
    with pytest.raises(ShapeError):
        slow_error(pred[:, :3], gt)
    with pytest.raises(ValueRangeError):
        slow_error(pred, gt, window=0)


def test_fit_bench_oracle_sources_split_mediapipe_from_the_truth(tmp_path):
    from monocap.detect.people import DETECTOR_VERSION
    from monocap.evaluate.fit_bench import suite_detections
    from monocap.layout import COCO23_NAMES
    from monocap.types import Detections

    rng = np.random.default_rng(1)
    t, k = 30, len(COCO23_NAMES)
    exact = _keypoints(rng, t, k).astype(np.float32)
    detected = exact.copy()
    detected[..., :2] += np.array([2.0, 1.0], dtype=np.float32)  # a constant error: all of it is slow
    detected[..., :2] += rng.normal(scale=2.0, size=(t, k, 2)).astype(np.float32)  # and a jitter
    detected[..., 2] = 0.8
    detected[3, 4, 2] = 0.0
    cue = rng.normal(size=(t, k, 3)).astype(np.float32)
    common = dict(layout="coco23", image_size=(640, 480), fps=30.0, frame_indices=np.arange(t))
    Detections(keypoints=exact, **common).save(tmp_path / "detections_gt")
    Detections(keypoints=detected, keypoints3d=cue, **common).save(tmp_path / "detections_mediapipe")
    (tmp_path / "detections_mediapipe.version").write_text(DETECTOR_VERSION)
    with_cue = suite_detections(tmp_path, "gt_cue")
    assert np.array_equal(with_cue.keypoints, exact) and np.array_equal(with_cue.keypoints3d, cue)
    slow = suite_detections(tmp_path, "mediapipe_slow")
    assert np.array_equal(slow.keypoints[..., 2], detected[..., 2]) and np.array_equal(slow.keypoints3d, cue)
    err_raw = np.abs(detected[..., :2] - exact[..., :2] - [2.0, 1.0]).mean()
    err_slow = np.abs(slow.keypoints[..., :2] - exact[..., :2] - [2.0, 1.0]).mean()
    assert err_slow < 0.45 * err_raw  # the jitter is mostly gone, the constant error stays
    assert np.array_equal(slow.keypoints[3, 4, :2], detected[3, 4, :2])  # unreported: left as detected


def test_bench_fit_on_the_smoke_suite_temporal_beats_per_frame_on_noisy_2d(smoke):
    """The fit benchmark end to end (the README's fit tables come from it), and the claim it measures: on
    simulated-noisy 2D the temporal fit beats the per-frame baseline in MPJPE, PA-MPJPE and acceleration."""
    from monocap.evaluate.fit_bench import benchmark_fitting

    report = benchmark_fitting("smoke", 0, smoke[0].parent, ("noisy",), stage_iterations=20)
    per_frame, temporal = report["mean"]["noisy/per_frame"], report["mean"]["noisy/temporal"]
    assert set(report["sequences"]) == {
        f"{n}/noisy/{m}" for n in smoke[1]["sequences"] for m in ("per_frame", "temporal")
    }
    assert temporal["mpjpe_mm"] < per_frame["mpjpe_mm"] and temporal["pa_mpjpe_mm"] < per_frame["pa_mpjpe_mm"]
    assert temporal["accel_error_ms2"] < per_frame["accel_error_ms2"] / 3
    assert 0 < report["fast_error_share"]["noisy"] <= 1
    # the main figure: the focal length a user's run guesses (sqrt(W^2 + H^2) = 400 px on these 320x240 clips)
    assert report["intrinsics"] == "guessed" and set(report["focal_error_percent"]) == set(smoke[1]["sequences"])
    assert list(report["score_clip_notes"]) == ["131_02"]
    for name, error in report["focal_error_percent"].items():
        true_f = np.load(smoke[0] / name / "gt.npz")["K"][0, 0]
        assert error == pytest.approx(100 * (400 / true_f - 1), abs=0.05)


def test_bench_detect_on_the_smoke_suite(smoke):
    from monocap.evaluate.detect_bench import benchmark_detection

    report = benchmark_detection("smoke", 0, smoke[0].parent, False, None, 10)
    simulated = report["results"]["simulated_noise"]["mean"]
    for detector in ("monocap", "mediapipe"):  # ours (every person, the main one scored) and MediaPipe's tracker
        mean = report["results"][detector]["mean"]
        assert set(report["results"][detector]["sequences"]) == set(smoke[1]["sequences"])
        assert mean["pck_coco17"] > 0.5 and mean["detected"] > 0.8
    assert simulated["pck"] > 0.8
    speed = report["speed_including_decode"]
    assert speed["frames"] == 10 and speed["video"].endswith("taiji.mp4")
    assert speed["monocap_frames_per_second"] > 1 and speed["mediapipe_frames_per_second"] > 1


def test_limb_pa_mpjpe_scores_the_limb_keypoints_after_alignment():
    """MediaPipe's world landmarks and the fit are scored side by side on the 12 limb keypoints: a similarity
    transform of the truth scores 0, an error on a non-limb keypoint (the nose) is not counted, one on a limb
    keypoint is."""
    from scipy.spatial.transform import Rotation

    from monocap.evaluate.fit_bench import LIMB_KEYPOINTS, limb_pa_mpjpe
    from monocap.layout import COCO23_NAMES

    rng = np.random.default_rng(0)
    gt = rng.normal(0, 0.4, (5, 23, 3))
    moved = 1.7 * Rotation.from_rotvec([0.3, 1.0, -0.2]).apply(gt.reshape(-1, 3)).reshape(gt.shape) + 2.0
    assert limb_pa_mpjpe(moved, gt) < 1e-6
    nose = moved.copy()
    nose[:, COCO23_NAMES.index("nose")] += 1.0
    assert limb_pa_mpjpe(nose, gt) < 1e-6
    knee = gt.copy()
    knee[:, COCO23_NAMES.index("left_knee"), 0] += 0.12
    assert (
        120 / len(LIMB_KEYPOINTS) / 2 < limb_pa_mpjpe(knee, gt) < 3 * 120 / len(LIMB_KEYPOINTS)
    )  # spread by the alignment
    assert np.isnan(limb_pa_mpjpe(gt, gt, np.zeros(5, bool)))
