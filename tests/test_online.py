"""The online reconstruction (001): hash encoding, avatar skinning, losses, keyframe rules, and a tiny run."""

import json

import numpy as np
import pytest
import torch

from monocap.online.avatar import Avatar, AvatarConfig, Rig, attention_map, rig_transforms, rotvec_to_quat
from monocap.online.hashgrid import HashEncoding, hash_encode_reference
from monocap.online.keyframes import Keyframe, KeyframeConfig, KeyframeWindow, covisibility
from monocap.online.losses import center_loss, deform_loss, lbs_label, lbs_loss


def test_hash_encoding_matches_its_reference_forward_and_backward():
    """Both paths (direct, planned sparse product) against the per-point loop, on dense and hashed levels."""
    enc = HashEncoding(levels=6, features=2, log2_table=9, base=2, scale=1.9).double()
    assert any((r + 1) ** 3 <= enc.table for r in enc.resolutions)
    assert any((r + 1) ** 3 > enc.table for r in enc.resolutions)
    with torch.no_grad():
        enc.embeddings.normal_()
    x = torch.rand(9, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    x[0] = torch.tensor([0.0, 1.0, 0.5], dtype=torch.float64)  # the faces of the cube
    ref = hash_encode_reference(enc, x)
    for out in (enc(x), enc.encode(enc.plan(x))):
        torch.testing.assert_close(out, ref)
        weight = torch.randn_like(out)
        g = torch.autograd.grad((out * weight).sum(), enc.embeddings)[0]
        g_ref = torch.autograd.grad((ref * weight).sum(), enc.embeddings, retain_graph=True)[0]
        torch.testing.assert_close(g, g_ref)
    xg = x[1:].clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda p: enc(p), (xg,))


def _toy_rig(dtype=torch.float64) -> Rig:
    """Three nodes in a chain along +y, the last turned by joint 1 (like a toe node), two vertices each."""
    rest = torch.tensor([[0.0, 0, 0], [0, 0.5, 0], [0, 1.0, 0]], dtype=dtype)
    verts = torch.tensor([[0.1, 0.1, 0], [0, 0.3, 0.1], [0.1, 0.6, 0], [0, 0.8, 0], [0, 1.1, 0], [0.1, 1.2, 0]],
                         dtype=dtype)  # fmt: skip
    w = torch.tensor([[1, 0, 0], [0.5, 0.5, 0], [0, 1, 0], [0, 0.6, 0.4], [0, 0, 1], [0, 0.2, 0.8]], dtype=dtype)
    return Rig((-1, 0, 1), rest, torch.tensor([0, 1, 1]), w, verts, np.array([[0, 1, 2]]), (-1, 0))


def test_rig_transforms_place_nodes_and_pass_gradcheck():
    rig = _toy_rig()
    pose = torch.zeros(1, 2, 3, dtype=torch.float64)
    pose[0, 1, 2] = np.pi / 2  # joint 1 turns 90 degrees about z: the chain above it now points along -x
    a = rig_transforms(rig, pose, torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64))[0]
    node2 = a[2, :, :3] @ rig.rest[2] + a[2, :, 3]
    torch.testing.assert_close(node2, torch.tensor([1.0 - 0.5, 2.5, 3.0], dtype=torch.float64))
    pose = torch.randn(2, 2, 3, dtype=torch.float64, requires_grad=True)
    tr = torch.randn(2, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p, t: rig_transforms(rig, p, t), (pose, tr))


def test_the_avatar_starts_as_the_body_model(anny_body):
    """At initialisation the LBS weights are the body model's and, without noise, the posed Gaussians sit on
    the body model's posed vertices."""
    shape = anny_body.neutral_shape(1)[0].numpy()
    rig = Rig.from_model(anny_body, shape)
    avatar = Avatar(rig, AvatarConfig(replicas=2, noise=0.0, log2_table=12, levels=4))
    assert len(avatar) == 2 * len(rig.canonical)
    torch.testing.assert_close(avatar.lbs_weights(), rig.weights[avatar.vertex], atol=1e-5, rtol=0)
    g = torch.Generator().manual_seed(0)
    pose = torch.randn(anny_body.num_joints, 3, generator=g) * 0.3
    transl = torch.tensor([0.2, 0.9, 3.0])
    with torch.no_grad():
        posed = avatar.posed(pose, transl)
        ref = anny_body(pose[None], torch.as_tensor(shape[None]), transl[None], with_vertices=True).vertices[0]
    err = (posed.means - ref[avatar.vertex].float()).norm(dim=-1)
    assert float(err.median()) < 1e-4 and float(err.max()) < 5e-3
    with torch.no_grad():
        d = avatar.deformation(0.5, pose)
    assert d.d_mu.shape == (len(avatar), 3) and d.d_rot.shape == (len(avatar), 4)
    assert float(d.ao.min()) >= 0 and float(d.ao.max()) <= 2


def test_avatar_densification_clones_and_splits(anny_body):
    shape = anny_body.neutral_shape(1)[0].numpy()
    avatar = Avatar(Rig.from_model(anny_body, shape), AvatarConfig(replicas=1, log2_table=10, levels=3))
    n = len(avatar)
    clone = torch.zeros(n, dtype=torch.bool)
    split = torch.zeros(n, dtype=torch.bool)
    clone[:5] = True
    split[10:13] = True
    weights = avatar.lbs_weights().detach()
    start_scale = float(avatar.log_scales[10, 0].detach())
    avatar.densify(clone, split)
    assert len(avatar) == n + 5 + 3 and len(avatar.anchors) == len(avatar.vertex) == len(avatar)
    kids = avatar.lbs_weights()[n - 3 + 5 :].detach()  # the split ones' children come last, twice
    torch.testing.assert_close(kids, torch.cat([weights[10:13], weights[10:13]]))
    assert float(avatar.log_scales[-1, 0].detach()) == pytest.approx(start_scale - np.log(1.6), abs=1e-5)
    with torch.no_grad():
        d = avatar.deformation(0.1, torch.zeros(anny_body.num_joints, 3))
    assert d.d_mu.shape == (len(avatar), 3)


def test_attention_map_reaches_four_joints_along_the_tree():
    parents = (-1, 0, 1, 2, 3, 4, 5)  # a chain of 7 joints
    near = attention_map(parents, torch.arange(7), 4)
    assert near[0].tolist() == [1, 1, 1, 1, 1, 0, 0]
    assert near[6].tolist() == [0, 0, 1, 1, 1, 1, 1]


def test_rotvec_to_quat_by_hand():
    q = rotvec_to_quat(torch.tensor([[0.0, 0.0, np.pi / 2], [0.0, 0.0, 0.0]]))
    s = float(np.sqrt(0.5))
    torch.testing.assert_close(q, torch.tensor([[s, 0, 0, s], [1.0, 0, 0, 0]]))


def test_losses_by_hand_values():
    d_mu = torch.tensor([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])
    d_rot = torch.tensor([[1.0, 0, 0, 0], [0.0, 1.0, 0, 0]])
    ao = torch.tensor([1.5, 1.0])
    # (5 + 0 + 0.5) and (0 + 2 + 0): mean 3.75
    assert float(deform_loss(d_mu, d_rot, ao)) == pytest.approx(3.75)
    centres = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    init = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    nearest = torch.tensor([[0.0, 0.5, 0.0], [1.0, 0.0, 0.0]])
    assert float(center_loss(centres, init, nearest)) == pytest.approx((1.0 - 0.5) / 2)
    # isotropic Gaussians of scale s: ratios are a softmax of -d^2 / (2 s^2)
    verts = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0, 2.0, 0]])
    vw = torch.eye(3)
    quats = torch.tensor([[1.0, 0, 0, 0]])
    label = lbs_label(torch.zeros(1, 3), quats, torch.full((1, 3), 1.0), verts, vw, torch.tensor([[0, 1, 2]]))
    expect = torch.softmax(torch.tensor([0.0, -0.5, -2.0]), 0)
    torch.testing.assert_close(label[0], expect)
    assert float(lbs_loss(expect[None], label)) == pytest.approx(0.0, abs=1e-7)
    # an elongated Gaussian along x prefers the vertex along x
    label = lbs_label(torch.zeros(1, 3), quats, torch.tensor([[2.0, 0.1, 0.1]]), verts, vw, torch.tensor([[1, 2, 0]]))
    assert int(label[0].argmax()) in (0, 1) and float(label[0, 2]) < 1e-6


def test_disparity_term_by_hand_and_through_the_renderer():
    """Tracking's disparity term on hand values, and through the rasterizer: a wall of Gaussians 3 m ahead seen
    from a camera pulled back 0.5 m, its depth estimate 3 m: descending the term alone brings the camera back."""
    from monocap.online.losses import disparity_loss
    from monocap.splat.project import project_gaussians
    from monocap.splat.raster import composite

    depth = torch.tensor([[2.0, 4.0], [1.0, 0.01]])
    target = torch.tensor([[4.0, 4.0], [2.0, 1.0]])
    cover = torch.tensor([[1.0, 1.0], [1.0, 0.0]])
    assert float(disparity_loss(depth, target, cover)) == pytest.approx((0.25 + 0 + 0.5 + 0) / 4)
    xs, ys = np.meshgrid(np.linspace(-1.5, 1.5, 31), np.linspace(-1.1, 1.1, 23))
    means = torch.tensor(np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 3.0)], 1), dtype=torch.float32)
    n = len(means)
    quats, scales = torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1), torch.full((n, 3), 0.06)
    K = torch.tensor([[60.0, 0, 40], [0, 60.0, 30], [0, 0, 1]])
    tz = torch.tensor(0.5, requires_grad=True)
    opt = torch.optim.Adam([tz], lr=0.05)
    for _ in range(60):
        view = torch.eye(4).index_put((torch.tensor(2), torch.tensor(3)), tz)
        out = composite(project_gaussians(means, quats, scales, view, K, 80, 60), torch.full((n,), 0.9),
                        torch.ones(n, 3), 80, 60)  # fmt: skip
        loss = disparity_loss(out.expected_depth(), torch.full((60, 80), 3.0), (out.alpha > 0.5).float())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert abs(float(tz.detach())) < 0.05


def _kf(frame, centre, joints=0.0, ids=(1, 2, 3)):
    return Keyframe(frame, frame / 30, np.asarray(centre, float), np.full((3, 3), joints), np.asarray(ids))


def test_keyframe_rules_on_scripted_paths():
    w = KeyframeWindow(KeyframeConfig())
    j0 = np.zeros((3, 3))
    ids = np.array([1, 2, 3])
    assert w.decide(0.0, np.zeros(3), j0, ids) == "first"
    w.add(_kf(0, [0, 0, 0]), "first")
    assert w.decide(1 / 30, np.array([1.0, 0, 0]), j0, ids) is None  # within tau_t = 0.1 s
    assert w.decide(0.2, np.array([0.06, 0, 0]), j0, ids) == "camera"  # 6 cm > tau_c
    assert w.decide(0.2, np.array([0.04, 0, 0]), j0, ids) is None
    assert w.decide(0.2, np.zeros(3), np.full((3, 3), 0.07), ids) == "joints"  # 0.12 m > tau_j
    assert w.decide(0.2, np.zeros(3), j0, np.array([1, 2, 3, 4])) == "covisibility"  # IoU 0.75 < 0.9
    assert covisibility(np.array([1, 2]), np.array([2, 3])) == pytest.approx(1 / 3)


def test_keyframe_window_drops_low_overlap_then_the_farthest():
    w = KeyframeWindow(KeyframeConfig(window=3))
    w.add(_kf(0, [0, 0, 0], ids=(1, 2, 3)), "first")
    w.add(_kf(3, [0.1, 0, 0], ids=(3, 4, 5)), "camera")
    w.add(_kf(6, [0.2, 0, 0], ids=(4, 5, 6)), "camera")
    left = w.add(_kf(9, [5.0, 0, 0], ids=(4, 5, 6, 7)), "camera")
    assert left is not None and left.frame == 0  # overlap with the newest 0 < tau_r
    left = w.add(_kf(12, [5.1, 0, 0], ids=(4, 5, 6, 7)), "camera")
    assert left.frame == 3  # every overlap is high: the camera farthest from the others
    assert [k.frame for k in w.window] == [6, 9, 12] and w.all == [0, 3, 6, 9, 12]


@pytest.fixture(scope="module")
def moving_run(tmp_path_factory, anny_body):
    """A 10-frame 320x240 shaking-camera clip run through `monocap run --camera moving`."""
    from monocap.pipeline import RunConfig, run_video
    from monocap.synth.sequence import SequenceSpec, render_sequence

    out = tmp_path_factory.mktemp("online")
    render_sequence(SequenceSpec("clip", "procedural:walk", "shake", 10, 320, 240, seed=5), anny_body, out)
    run_video(out / "clip" / "frames.mp4", out / "run", RunConfig(camera="moving",
              skip=frozenset({"overlay", "trajectory", "bvh", "glb", "report"})))  # fmt: skip
    return out


@pytest.mark.parametrize("mode", ["none", "threads", "processes"])
def test_reconstruct_writes_every_output(moving_run, tmp_path, mode):
    """Every output, in one thread and with mapping in a second thread or process (001's design)."""
    from monocap.cli import main
    from monocap.online.avatar import load_avatar_net
    from monocap.splat.ply import load_ply
    from monocap.types import Camera, Motion

    out = tmp_path / "rec"
    args = ["reconstruct", str(moving_run / "run"), "--out", str(out), "--size", "160x120", "--track-iters", "3",
            "--map-iters", "4", "--final-epochs", "1", "--pretrain-iters", "3", "--replicas", "1"]  # fmt: skip
    assert main(args + ["--concurrency", mode]) == 0
    record = json.loads((out / "reconstruct.json").read_text())
    assert record["settings"]["concurrency"] == mode
    assert (record["peak_rss_mb_mapping_process"] is not None) == (mode == "processes")
    assert len(record["keyframes"]) > 1 and record["keyframes_kept"] == len(record["keyframes"])  # mapped ones back
    assert record["frames"] == 10 and record["size"] == [160, 120]
    assert record["keyframes"][0] == 0 and json.loads((out / "keyframes.json").read_text())["keyframes"]
    assert np.isfinite(record["psnr"]) and record["psnr"] > 10 and 0 < record["ssim"] <= 1
    camera = Camera.load(out / "camera")
    assert camera.num_frames == 10 and not camera.static
    assert Motion.load(out / "motion").num_frames == 10
    assert len((out / "camera_tum.txt").read_text().splitlines()) == 11
    assert len(load_ply(out / "scene.ply")) == record["scene_gaussians"] > 0
    header = (out / "avatar.ply").read_bytes().split(b"end_header")[0].decode()
    assert f"element vertex {record['avatar_gaussians']}" in header and "property float lbs_0" in header
    assert load_avatar_net(out / "avatar_net.pt").num_joints > 0
    import av

    with av.open(str(out / "render.mp4")) as c:
        assert c.streams.video[0].frames == 10 and c.streams.video[0].width == 160
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())
    html = (out / "report.html").read_text()
    assert "Online reconstruction (001)" in html and "held-out mean" in html
    assert (out / "render_sheet.png").is_file()


def test_reconstruct_refuses_a_still_camera_a_short_clip_and_a_missing_folder(moving_run, tmp_path, monkeypatch):
    import shutil

    import monocap.online.run as online_run
    from monocap.cli import main
    from monocap.types import Camera

    still = tmp_path / "still"
    shutil.copytree(moving_run / "run", still)
    cam = Camera.load(still / "camera")
    Camera.static_from_intrinsics(cam.K, cam.image_size, cam.num_frames).save(still / "camera")
    assert main(["reconstruct", str(still), "--out", str(tmp_path / "o")]) == 1
    assert main(["reconstruct", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 1
    with pytest.raises(online_run.ReconstructError, match="stands still.*monocap refine"):
        online_run.reconstruct_run(still, tmp_path / "o")
    monkeypatch.setattr(online_run, "MIN_FRAMES", 11)
    with pytest.raises(online_run.ReconstructError, match="10 frames; the reconstruction needs at least 11"):
        online_run.reconstruct_run(moving_run / "run", tmp_path / "o")
    assert not (tmp_path / "o" / "reconstruct.json").exists()


def test_tracked_points_come_to_the_metric_world_and_give_a_depth_map():
    """A tracker's points (first camera's frame, its own unit) put in the run's world by the run's camera,
    then interpolated to a depth map: on a wall 3 m in front of the camera, 3 m everywhere."""
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    from monocap.online.system import points_depth, tracked_points_world

    rng = np.random.default_rng(0)
    s, rot, t = 2.5, Rotation.from_rotvec([0.1, -0.3, 0.05]).as_matrix(), np.array([0.2, -1.0, 0.4])
    frames = 5
    c_rot = Rotation.from_rotvec(rng.normal(0, 0.05, (frames, 3))).as_matrix()
    c_rot[0] = np.eye(3)
    c_t = rng.normal(0, 0.1, (frames, 3))
    c_t[0] = 0
    cam_world = rng.uniform([-1.5, -1, 3], [1.5, 1, 3], (200, 3))  # a wall at z = 3 in camera 0
    world = (cam_world - t) @ rot  # camera 0 = [R | t]
    track = SimpleNamespace(rotation_only=False, points=cam_world / s, rotation=c_rot, translation=c_t)
    camera = SimpleNamespace(rotation=np.einsum("tij,jk->tik", c_rot, rot),
                             translation=np.einsum("tij,j->ti", c_rot, t) + s * c_t)  # fmt: skip
    out = tracked_points_world(track, camera)
    np.testing.assert_allclose(out, world, atol=1e-9)
    assert tracked_points_world(SimpleNamespace(**{**vars(track), "rotation_only": True}), camera) is None
    K = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = rot, t
    depth = points_depth(out, K, w2c, 160, 120, np.zeros((120, 160), bool), far=5.0)
    np.testing.assert_allclose(depth, 3.0, atol=1e-6)
    assert points_depth(out[:10], K, w2c, 160, 120, np.zeros((120, 160), bool), far=5.0) is None


def test_keyframes_kept_for_the_final_refinement_are_bounded():
    from types import SimpleNamespace

    from monocap.online.system import OnlineReconstruction

    stub = SimpleNamespace(config=SimpleNamespace(max_keyframes=4), kf_data={k: k for k in range(0, 30, 3)})
    OnlineReconstruction._thin_keyframes(stub, {24, 27})
    assert sorted(stub.kf_data) == [3, 9, 15, 21, 24, 27]  # every other one outside the window let go
    OnlineReconstruction._thin_keyframes(stub, {24, 27})
    assert sorted(stub.kf_data) == [9, 21, 24, 27]


def test_a_mapping_process_that_fails_or_dies_is_named():
    """``processes`` concurrency: tracking raises the mapping process's traceback, or its exit code when it ended
    without handing back the map; a published map is adopted only when it is the latest."""
    import pickle
    import queue
    from types import SimpleNamespace

    from monocap.online.system import OnlineReconstruction, ReconstructError

    views: queue.Queue = queue.Queue()
    views.put(("error", "Traceback ...\nValueError: the keyframe's depth is empty"))
    alive = SimpleNamespace(is_alive=lambda: True, exitcode=None)
    with pytest.raises(ReconstructError, match="(?s)mapping process failed.*depth is empty"):
        OnlineReconstruction._receive(SimpleNamespace(), views, alive, until_done=True)
    dead = SimpleNamespace(is_alive=lambda: False, exitcode=-9)
    with pytest.raises(ReconstructError, match=r"ended \(exit code -9\) without handing back the map"):
        OnlineReconstruction._receive(SimpleNamespace(), views, dead, until_done=True)
    adopted, ticks = [], []
    stub = SimpleNamespace(_adopt_map=adopted.append, progress=lambda *a: ticks.append(a))
    for k in range(3):
        views.put(("view", pickle.dumps({"k": k, "progress": ("mapping", k, 10, 0.5)})))
    OnlineReconstruction._receive(stub, views, alive, until_done=False)
    assert [a["k"] for a in adopted] == [2] and ticks == [("mapping", 2, 10, 0.5)] and views.empty()
