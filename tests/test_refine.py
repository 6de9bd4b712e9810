"""002's refinement: each step on small inputs with known answers, the gradients through the renderer, bad
inputs, and the command end to end on the smoke suite."""

import json
import math

import numpy as np
import pytest
import torch

from monocap.errors import FormatError, RefineError, ValueRangeError
from monocap.refine.background import ModeConfig, scene_mode
from monocap.refine.depth import (
    Polyline,
    _polyline,
    backproject,
    calibrate_polyline,
    depth_errors,
    floor_depth,
    kmeans_1d,
    load_depth,
)
from monocap.refine.human import HumanGaussians, face_frames, matrix_to_quat
from monocap.refine.merge import cagrad_pair, merge_gradients
from monocap.splat.project import quat_to_matrix


def _still_person_clip(t=40, still=30, seed=0):
    """A textured background; a flat-coloured 'person' standing at one place for ``still`` frames, then gone."""
    rng = np.random.default_rng(seed)
    bg = rng.integers(0, 256, size=(24, 32, 3), dtype=np.uint8)
    frames = np.repeat(bg[None], t, axis=0).copy()
    frames = np.clip(frames.astype(int) + rng.integers(-3, 4, size=frames.shape), 0, 255).astype(np.uint8)
    masks = np.zeros((t, 24, 32), dtype=bool)
    masks[:still, 6:18, 10:16] = True
    frames[masks] = [200, 30, 160]
    return frames, masks, bg


def test_plain_mode_keeps_a_still_person_and_perturbed_mode_removes_them():
    frames, masks, bg = _still_person_clip()
    plain = scene_mode(frames, None, ModeConfig(perturb=False, dilate_frac=0.0))
    perturbed = scene_mode(frames, masks, ModeConfig(perturb=True, dilate_frac=0.0))
    region = masks[0]
    assert np.abs(plain.image[region].astype(int) - [200, 30, 160]).max() <= 2  # the person won the plain mode
    err = np.abs(perturbed.image.astype(int) - bg).mean(axis=-1)
    assert err[region].max() < 4 and err.mean() < 2  # the scene, with its sensor noise averaged
    assert not perturbed.never_seen.any()


def test_mode_reports_and_fills_pixels_never_seen():
    frames, masks, _ = _still_person_clip(t=20, still=20)
    out = scene_mode(frames, masks, ModeConfig(perturb=True, dilate_frac=0.0))
    assert out.never_seen.sum() == masks[0].sum() and (out.never_seen == masks[0]).all()
    with pytest.raises(ValueRangeError, match="masks"):
        scene_mode(frames, None, ModeConfig(perturb=True))


def test_polyline_interpolates_and_extrapolates_linearly():
    line = Polyline(np.array([1.0, 2.0, 4.0]), np.array([10.0, 20.0, 30.0]))
    np.testing.assert_allclose(line(np.array([1.0, 1.5, 3.0, 4.0, 5.0, 0.0])), [10, 15, 25, 30, 35, 0])


def test_polyline_gradcheck():
    x = torch.tensor([0.5, 1.2, 2.7, 3.9, 6.0], dtype=torch.float64)
    knots = torch.tensor([1.0, 2.0, 3.5, 5.0], dtype=torch.float64)
    values = torch.tensor([1.1, 2.3, 3.0, 5.5], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: _polyline(x, knots, v), (values,))


def test_calibration_undoes_a_known_polyline_distortion():
    rng = np.random.default_rng(0)
    true = rng.uniform(2.0, 8.0, size=(4, 30, 40))
    given = 0.5 * true**1.3  # mis-scaled and non-linear, monotone
    person = rng.random(true.shape) < 0.2  # the motion's pixels: a fifth of the map, spread over the range
    line = calibrate_polyline(given, given[person], true[person], k=8)
    before = depth_errors(given, true)["abs_rel"]
    after = depth_errors(line(given), true)["abs_rel"]
    assert before > 0.15 and after < 0.01, (before, after)


def test_kmeans_centres_are_sorted_and_distinct():
    values = np.concatenate([np.full(50, 2.0), np.full(50, 5.0), np.full(50, 9.0)])
    np.testing.assert_allclose(kmeans_1d(values, 3), [2.0, 5.0, 9.0])


def test_floor_depth_and_backprojection_meet_the_ground():
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    pitch = math.radians(5)  # a camera 1.5 m up, looking down 5 degrees; world y up, camera y down
    sp, cp = math.sin(pitch), math.cos(pitch)
    rot = np.array([[1, 0, 0], [0, -cp, -sp], [0, -sp, cp]])  # rows: the camera's axes in the world
    centre = np.array([0.0, 1.5, 0.0])
    w2c = np.eye(4)
    w2c[:3, :3] = rot
    w2c[:3, 3] = -rot @ centre
    depth = floor_depth(K, w2c, 64, 48)
    hit = np.isfinite(depth)
    assert hit[-1].all() and not hit[0].all()  # the floor below, the sky above the horizon
    points = backproject(np.where(hit, depth, np.nan), K, w2c)
    np.testing.assert_allclose(points[hit][:, 1], 0.0, atol=1e-9)


def test_load_depth_reads_png_npy_npz_and_names_bad_files(tmp_path):
    import cv2

    size = (8, 6)
    good = tmp_path / "good"
    good.mkdir()
    cv2.imwrite(str(good / "a.png"), np.full((6, 8), 2500, dtype=np.uint16))
    d = load_depth(good, 3, size)
    assert d.shape == (1, 6, 8) and np.allclose(d, 2.5)
    per_frame = tmp_path / "frames"
    per_frame.mkdir()
    for i in range(3):
        np.save(per_frame / f"{i:03d}.npy", np.full((6, 8), 1.0 + i, dtype=np.float32))
    assert np.allclose(load_depth(per_frame, 3, size)[:, 0, 0], [1, 2, 3])
    npz = tmp_path / "npz"
    npz.mkdir()
    np.savez(npz / "d.npz", depth_m=np.ones((6, 8)))
    assert load_depth(npz, 3, size).shape == (1, 6, 8)
    cases = {
        "size": lambda f: np.save(f / "x.npy", np.ones((5, 8))),
        "invalid": lambda f: np.save(f / "x.npy", np.zeros((6, 8))),
        "broken": lambda f: (f / "x.png").write_bytes(b"not a png"),
    }
    for name, write in cases.items():
        folder = tmp_path / name
        folder.mkdir()
        write(folder)
        with pytest.raises(FormatError, match="x\\."):
            load_depth(folder, 3, size)
    two = tmp_path / "two"
    two.mkdir()
    for i in range(2):
        np.save(two / f"{i}.npy", np.ones((6, 8)))
    with pytest.raises(FormatError, match="2 depth files"):
        load_depth(two, 3, size)
    with pytest.raises(FormatError, match="not found"):
        load_depth(tmp_path / "missing", 3, size)


def test_human_gaussians_sit_on_the_skinned_mesh(anny_body):
    faces = torch.as_tensor(np.asarray(anny_body.faces, dtype=np.int64))
    g = torch.Generator().manual_seed(0)
    pose = torch.randn(2, anny_body.num_joints, 3, generator=g) * 0.3
    out = anny_body(pose, None, torch.tensor([[0.1, 0.9, 3.0], [0.0, 1.0, 4.0]]), with_vertices=True)
    rest = anny_body(anny_body.zero_pose(1), with_vertices=True).vertices[0]
    human = HumanGaussians.on_mesh(rest, faces)
    means, quats = human.posed(out.vertices, faces)
    v = out.vertices
    centroids = (v[:, faces[:, 0]] + v[:, faces[:, 1]] + v[:, faces[:, 2]]) / 3
    torch.testing.assert_close(means, centroids)
    _, frames, _ = face_frames(v, faces)
    rot = quat_to_matrix(quats.reshape(-1, 4)).reshape(frames.shape)
    torch.testing.assert_close(rot, frames, atol=2e-5, rtol=0)
    eye = frames @ frames.transpose(-1, -2)
    torch.testing.assert_close(eye, torch.eye(3).expand_as(eye), atol=1e-5, rtol=0)
    assert torch.allclose(torch.linalg.det(frames), torch.ones(()), atol=1e-5)
    # a Gaussian's normal axis is its triangle's normal
    e1 = v[:, faces[:, 1]] - v[:, faces[:, 0]]
    e2 = v[:, faces[:, 2]] - v[:, faces[:, 0]]
    n = torch.nn.functional.normalize(torch.cross(e1, e2, dim=-1), dim=-1)
    torch.testing.assert_close(rot[..., 2], n, atol=2e-5, rtol=0)


def test_matrix_to_quat_round_trip():
    q = torch.nn.functional.normalize(
        torch.randn(50, 4, generator=torch.Generator().manual_seed(1), dtype=torch.float64), dim=-1
    )
    back = matrix_to_quat(quat_to_matrix(q))
    assert torch.allclose(back, q * torch.sign(q[:, :1]), atol=1e-10)


def test_motion_gradient_through_the_renderer_matches_finite_differences():
    """d L_RGB / d translation of Gaussians bound to a mesh, rendered over a scene: autograd against central
    differences, float64."""
    from monocap.refine.optimize import SceneView
    from monocap.splat import Gaussians

    dt = torch.float64
    g = torch.Generator().manual_seed(3)
    K = torch.tensor([[60.0, 0, 23.5], [0, 60.0, 17.5], [0, 0, 1]], dtype=dt)
    view = torch.eye(4, dtype=dt)
    n = 60
    scene = Gaussians(
        torch.cat([torch.rand(n, 2, generator=g, dtype=dt) * 2 - 1, torch.full((n, 1), 4.0, dtype=dt)], 1),
        torch.tensor([[1.0, 0, 0, 0]], dtype=dt).repeat(n, 1), torch.full((n, 3), 0.12, dtype=dt),
        torch.full((n,), 0.8, dtype=dt), torch.rand(n, 3, generator=g, dtype=dt),
    )  # fmt: skip
    verts = torch.tensor([[-0.3, -0.3, 2.5], [0.3, -0.3, 2.5], [0.0, 0.3, 2.6], [0.2, 0.3, 2.4]], dtype=dt)
    faces = torch.tensor([[0, 1, 2], [1, 3, 2]])
    human = HumanGaussians(
        torch.log(torch.tensor([[0.15, 0.1, 0.02], [0.1, 0.12, 0.02]], dtype=dt)),
        torch.tensor([[1.0, 0, 0, 0], [0.9, 0.1, 0.0, 0.2]], dtype=dt),
        torch.tensor([[0.9, 0.2, 0.1], [0.1, 0.8, 0.3]], dtype=dt),
    )  # fmt: skip
    target = torch.rand(36, 48, 3, generator=g, dtype=dt)
    sv = SceneView(scene, view, K, 48, 36)

    def loss(shift):
        means, quats = human.posed((verts + shift)[None], faces)
        out = sv.render(means[0], quats[0], human.log_scales.exp(), human.colors, 0.9, (0, 0, 48, 36))
        return (out.rgb - target).pow(2).sum()

    shift = torch.tensor([0.02, -0.01, 0.03], dtype=dt, requires_grad=True)
    (grad,) = torch.autograd.grad(loss(shift), shift)
    eps = 1e-6
    fd = torch.stack([(loss(shift.detach() + eps * e) - loss(shift.detach() - eps * e)) / (2 * eps)
                      for e in torch.eye(3, dtype=dt)])  # fmt: skip
    assert grad.abs().max() > 1e-3
    torch.testing.assert_close(grad, fd, rtol=1e-4, atol=1e-6)


def test_cagrad_pair_known_answers():
    g = torch.tensor([[1.0, 2.0, -0.5]])
    torch.testing.assert_close(cagrad_pair(g, g, g, 0.5), 1.5 * g)  # agreement: (1 + c) g
    # two orthogonal unit gradients, centred on the first: the best direction in the ball of radius c around
    # g0 maximizes min(g_a . d, g_p . d); by symmetry d = g0 + c (g_a + g_p)/sqrt(2) rotated towards g_p
    ga = torch.tensor([[1.0, 0.0]])
    gp = torch.tensor([[0.0, 1.0]])
    d = cagrad_pair(ga, ga, gp, 0.5)
    # brute force over the disk |d - g0| <= 0.5
    angles = torch.linspace(0, 2 * math.pi, 20001)[:-1]
    radii = torch.linspace(0, 0.5, 201)
    cand = ga + (radii[:, None, None] * torch.stack([angles.cos(), angles.sin()], -1)[None]).reshape(-1, 2)
    best = torch.minimum(cand[:, 0], cand[:, 1]).max()
    assert float(torch.minimum(d[0, 0], d[0, 1])) == pytest.approx(float(best), abs=1e-4)
    assert float((d - ga).norm()) == pytest.approx(0.5, abs=1e-6)


def test_cagrad_pair_matches_a_brute_force_search_on_random_pairs():
    g = torch.Generator().manual_seed(5)
    for _ in range(20):
        ga, gp = (
            torch.randn(1, 2, generator=g, dtype=torch.float64),
            torch.randn(1, 2, generator=g, dtype=torch.float64),
        )
        g0 = ga if torch.rand(1, generator=g) < 0.5 else gp
        c = 0.7
        d = cagrad_pair(g0, ga, gp, c)
        phi = c * float(g0.norm())
        angles = torch.linspace(0, 2 * math.pi, 4001, dtype=torch.float64)[:-1]
        radii = torch.linspace(0, phi, 101, dtype=torch.float64)
        cand = g0 + (radii[:, None, None] * torch.stack([angles.cos(), angles.sin()], -1)[None]).reshape(-1, 2)
        best = torch.minimum(cand @ ga[0], cand @ gp[0]).max()
        ours = torch.minimum(d[0] @ ga[0], d[0] @ gp[0])
        assert float((d - g0).norm()) <= phi + 1e-9
        assert float(ours) >= float(best) - 1e-3 * (1 + abs(float(best)))


def test_merge_picks_the_dominant_gradient_by_visibility():
    ga = torch.tensor([[[1.0, 0, 0], [1.0, 0, 0]]])
    gp = torch.tensor([[[0, 1.0, 0], [0, 1.0, 0]]])
    vis = torch.tensor([[True, False]])
    merged = merge_gradients(ga, gp, vis, c=1e-9)
    torch.testing.assert_close(merged, torch.tensor([[[1.0, 0, 0], [0, 1.0, 0]]]), atol=1e-6, rtol=0)
    torch.testing.assert_close(merge_gradients(ga, gp, vis, merge=False), ga + gp)


def _static_camera(n):
    from monocap.types import Camera

    return Camera(np.eye(3) * [100, 100, 1] + np.array([[0, 0, 15.5], [0, 0, 11.5], [0, 0, 0]]),
                  np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)), (32, 24), True)  # fmt: skip


def test_refine_motion_rejects_a_moving_camera_and_missing_masks(anny_body):
    from dataclasses import replace

    from monocap.refine.optimize import refine_motion
    from monocap.types import Motion

    n = 4
    motion = Motion("anny", 30.0, np.arange(n), np.zeros((n, anny_body.num_joints, 3)), np.full((n, 6), 0.5),
                    np.tile([0.0, 0, 3], (n, 1)), ("a",), np.zeros((n, 1, 3)))  # fmt: skip
    frames = np.zeros((n, 24, 32, 3), dtype=np.uint8)
    masks = np.zeros((n, 24, 32), dtype=bool)
    still = _static_camera(n)
    moving = replace(still, translation=np.arange(3 * n, dtype=float).reshape(n, 3) * 0.1, static=False)
    with pytest.raises(RefineError, match="static camera"):
        refine_motion(frames, masks, motion, moving, anny_body)
    with pytest.raises(RefineError, match="masks"):
        refine_motion(frames, None, motion, still, anny_body)
    with pytest.raises(RefineError, match="disagree"):
        refine_motion(frames[:3], masks[:3], motion, still, anny_body)
    with pytest.raises(RefineError, match="depth"):
        refine_motion(frames, masks, motion, still, anny_body, depth=np.ones((2, 24, 32), dtype=np.float32))
    with pytest.raises(RefineError, match="background cannot be recovered"):
        refine_motion(frames, np.ones_like(masks), motion, still, anny_body)


@pytest.fixture(scope="module")
def smoke_run(smoke, tmp_path_factory):
    """`monocap run --refine` (one pass) on the smoke suite's still-camera walk."""
    from monocap.pipeline import RunConfig, run_video
    from monocap.refine.optimize import RefineConfig
    from monocap.refine.run import RefineOptions

    out = tmp_path_factory.mktemp("run")
    refine = RefineOptions(RefineConfig(epochs=1), overlay=False)
    config = RunConfig(camera="static", skip=frozenset({"overlay"}), refine=refine)
    result = run_video(smoke[0] / "walk_static" / "frames.mp4", out, config)
    assert "refine" in result.stages and (out / "motion_fit.npz").is_file() and (out / "refine.json").is_file()
    return out


def test_run_depth_without_refine_is_an_error(tmp_path, capsys):
    from monocap.cli import main

    assert main(["run", str(tmp_path / "x.mp4"), "--depth", str(tmp_path)]) == 1
    assert "--refine" in capsys.readouterr().err


def test_refine_command_writes_every_output(smoke_run, anny_body, tmp_path, capsys):
    from monocap.cli import main
    from monocap.splat.ply import load_ply
    from monocap.types import Motion

    out = tmp_path / "refined"
    assert main(["refine", str(smoke_run), "--out", str(out), "--steps", "1", "--save-vertices"]) == 0
    printed = capsys.readouterr().out
    assert "IoU with the person mask" in printed
    refined, fitted = Motion.load(out / "motion"), Motion.load(out / "motion_fit")
    assert refined.num_frames == fitted.num_frames == 30
    assert refined.vertices_cam is not None and fitted.vertices_cam is not None
    assert not np.allclose(refined.pose, fitted.pose)  # it moved
    np.testing.assert_allclose(refined.shape, fitted.shape)
    import cv2

    assert cv2.imread(str(out / "background.png")).shape == (240, 320, 3)
    depth = np.load(out / "scene_depth.npz")["depth_m"]
    assert depth.shape == (240, 320) and depth.dtype == np.float32 and np.isfinite(depth).all() and (depth > 0).all()
    assert len(load_ply(out / "scene.ply")) > 1000
    assert len(load_ply(out / "human.ply")) == len(anny_body.faces)
    record = json.loads((out / "refine.json").read_text())
    assert len(record["mask_iou_refined_per_frame"]) == 30 and record["settings"]["epochs"] == 1
    assert 0 < record["mask_iou_fit"] <= 1 and 0 < record["mask_iou_refined"] <= 1
    html = (out / "report.html").read_text()
    assert 'id="refine"' in html and "data:image/png;base64," in html
    assert (out / "overlay.mp4").stat().st_size > 0 and (out / "refine_sheet.png").is_file()
    # refining the refined folder starts from the fit again
    assert main(["refine", str(out), "--steps", "1", "--no-prior", "--no-scene"]) == 0
    np.testing.assert_allclose(Motion.load(out / "motion_fit").pose, fitted.pose)


def test_refine_uses_the_motion_prior_at_the_clips_own_rate(smoke_run, tmp_path):
    """A clip at 24 frames/s (the sample's rate) is refined with L_ref, its reference denoised at the prior's
    30 frames/s; at 5 frames/s, outside the prior's range, without it, and refine.json says which."""
    import shutil
    from dataclasses import replace

    from monocap.refine.optimize import RefineConfig
    from monocap.refine.run import RefineOptions, refine_run
    from monocap.types import Motion

    for fps, used in ((24.0, True), (5.0, False)):
        run = tmp_path / f"run{fps:g}"
        shutil.copytree(smoke_run, run)
        for name in ("motion_fit.npz", "motion_fit.json"):
            (run / name).unlink(missing_ok=True)
        replace(Motion.load(smoke_run / "motion_fit"), fps=fps).save(run / "motion")
        options = RefineOptions(RefineConfig(epochs=1), overlay=False, report=False)
        record = refine_run(run, options=options, progress=False)
        assert record["motion_prior"] is used, record["notes"]
        assert any(("denoised at the prior's" if used else "without L_ref") in n for n in record["notes"])


def test_refine_command_errors(smoke_run, tmp_path, capsys):
    from monocap.cli import main

    assert main(["refine", str(tmp_path / "missing")]) == 1
    assert "not a folder" in capsys.readouterr().err
    assert main(["refine", str(smoke_run), "--out", str(tmp_path / "o"), "--steps", "0"]) == 1
    bad = tmp_path / "depth"
    bad.mkdir()
    np.save(bad / "d.npy", np.ones((10, 10)))
    assert main(["refine", str(smoke_run), "--out", str(tmp_path / "o2"), "--depth", str(bad)]) == 1
    assert "d.npy" in capsys.readouterr().err
    assert not (tmp_path / "o2" / "motion.npz").exists()


def test_bench_refine_end_to_end_on_the_smoke_suite(smoke):
    from monocap.evaluate.refine_bench import benchmark_refine
    from monocap.refine.optimize import RefineConfig

    report = benchmark_refine("smoke", 0, smoke[0].parent, ("full", "no_prior", "depth_calibrated"), frames=12,
                              config=RefineConfig(epochs=1))  # fmt: skip
    rows = report["sequences"]
    assert "skipped" in rows["mocap_shake_pillar"]  # a shaking camera: not applicable
    walk = rows["walk_static"]
    for name in ("fit", "full", "no_prior", "depth_calibrated"):
        assert 0 < walk[name]["mask_iou"] <= 1 and walk[name]["mpjpe_mm"] > 0
    assert walk["background_psnr_db"]["perturbed"] > 15
    assert walk["depth_calibrated"]["depth_source"] == "given, calibrated"
    assert report["mean"]["sequences"] == 1 and report["mean"]["not_applicable"] == 1 and report["mean"]["failed"] == 0


def test_bench_refine_from_the_truth_scores_the_truth_as_perfect(smoke):
    from monocap.evaluate.refine_bench import benchmark_refine
    from monocap.refine.optimize import RefineConfig

    report = benchmark_refine("smoke", 0, smoke[0].parent, ("full",), frames=8, intrinsics="true",
                              config=RefineConfig(epochs=1), sequences=("walk_static",), start="truth")  # fmt: skip
    truth = report["sequences"]["walk_static"]["fit"]
    assert truth["mask_iou"] > 0.97 and truth["mpjpe_mm"] < 1e-3 and truth["gmpjpe_mm"] < 1e-3
    assert report["sequences"]["walk_static"]["full"]["mask_iou"] > 0.8


def test_geometric_depth_puts_the_scene_behind_the_seen_body_and_an_occluder_in_front():
    from monocap.refine.depth import geometric_depth

    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    sp, cp = math.sin(math.radians(5)), math.cos(math.radians(5))
    rot = np.array([[1, 0, 0], [0, -cp, -sp], [0, -sp, cp]])
    w2c = np.eye(4)
    w2c[:3, :3] = rot
    w2c[:3, 3] = -rot @ np.array([0.0, 1.5, 0.0])
    t = 6
    body = np.full((t, 48, 64), np.inf)
    body[:, 10:40, 20:40] = 5.0  # the fitted body, 5 m away
    masks = np.zeros((t, 48, 64), dtype=bool)
    masks[:, 10:40, 20:30] = True  # its left half seen; the right half hidden in every frame: an occluder
    depth, summary = geometric_depth(K, w2c, body, masks)
    assert depth.shape == (48, 64) and np.isfinite(depth).all()
    assert (depth[15:35, 22:27] >= 5.0 + 0.25 - 1e-6).all()  # behind the seen body
    assert (depth[15:35, 33:38] <= 5.0 - 0.25 + 1e-6).all()  # the occluder in front
    floor = floor_depth(K, w2c, 64, 48)
    assert np.allclose(depth[-1], np.minimum(floor[-1], summary["wall_depth_m"]))
    assert summary["occluder_share"] > 0 and summary["wall_depth_m"] == pytest.approx(7.0)
