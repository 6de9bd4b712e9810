import pytest
import torch

from monocap.body.anny_body import ANNY_FITTING_SKELETON, ANNY_TO_CANONICAL
from monocap.errors import ShapeError, ValueRangeError
from monocap.geometry import rotvec_to_matrix
from monocap.layout import COCO23_NAMES


def _random_inputs(model, batch, seed=0, scale=0.4):
    gen = torch.Generator().manual_seed(seed)
    pose = (scale * torch.randn(batch, model.num_joints, 3, generator=gen)).to(model.dtype)
    # Phenotypes away from the interpolation anchors (0, 0.5, 1), where the blend weights have kinks.
    shape = (0.1 + 0.8 * torch.rand(batch, model.shape_dim, generator=gen)).to(model.dtype)
    transl = torch.randn(batch, 3, generator=gen).to(model.dtype)
    return pose, shape, transl


def test_fitting_skeleton_is_a_tree_in_topological_order(anny_body):
    parents = anny_body.joint_parents
    assert parents[0] == -1
    assert all(0 <= p < j for j, p in enumerate(parents) if j > 0)
    assert len(anny_body.joint_names) == 22 == len(ANNY_FITTING_SKELETON)
    assert torch.allclose(ANNY_TO_CANONICAL @ ANNY_TO_CANONICAL.T, torch.eye(3, dtype=torch.float64))


def test_fast_path_matches_full_mesh_regressor(anny_body):
    pose, shape, transl = _random_inputs(anny_body, 6)
    fast = anny_body(pose, shape, transl)
    full = anny_body(pose, shape, transl, with_vertices=True)
    assert fast.vertices is None and full.vertices.shape == (6, anny_body.num_vertices, 3)
    kp_err = (fast.keypoints - full.keypoints).norm(dim=-1).max().item()
    assert kp_err < 5e-3  # the bound; the derivation is exact, so it is in fact round-off
    assert kp_err < 1e-4
    assert (fast.joints - full.joints).norm(dim=-1).max().item() < 1e-5


def test_fast_path_gradients_match_full_mesh(anny_body64):
    """The full mesh (skin, then regress) is the slow reference of the fast path, backward included."""
    pose, shape, transl = _random_inputs(anny_body64, 3, seed=7)
    weights = torch.randn(3, 23, 3, generator=torch.Generator().manual_seed(8), dtype=torch.float64)
    grads = []
    for with_vertices in (False, True):
        p, s = pose.clone().requires_grad_(True), shape.clone().requires_grad_(True)
        out = anny_body64(p, s, transl, with_vertices=with_vertices)
        ((out.keypoints * weights).sum() + out.joints.square().sum()).backward()
        grads.append((p.grad, s.grad))
    (gp_fast, gs_fast), (gp_full, gs_full) = grads
    assert torch.allclose(gp_fast, gp_full, rtol=1e-6, atol=1e-8)
    assert torch.allclose(gs_fast, gs_full, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("shared_shape", [True, False])
def test_lean_chain_matches_all_bones_forward_and_backward(anny_body64, shared_shape):
    """The fast path's chain over the driven bones against Anny's own kinematics over all 104 bones."""
    model = anny_body64
    pose, shape, _ = _random_inputs(model, 4, seed=11, scale=0.8)
    shape = shape[:1] if shared_shape else shape
    weights = torch.randn(4, 23, 3, generator=torch.Generator().manual_seed(12), dtype=torch.float64)
    results = []
    for path in (model._forward_lean, lambda r, s: model._forward_bones(r, s, with_vertices=False)):
        p, s = pose.clone().requires_grad_(True), shape.clone().requires_grad_(True)
        joints, keypoints, vertices = path(rotvec_to_matrix(p)[:, 1:], s)
        assert vertices is None
        ((keypoints * weights).sum() + joints.square().sum()).backward()
        results.append((joints, keypoints, p.grad, s.grad))
    for lean, bones in zip(*results, strict=True):
        assert torch.allclose(lean, bones, rtol=1e-9, atol=1e-11)


def test_rest_pose_is_upright_human_facing_plus_z(anny_body):
    out = anny_body(anny_body.zero_pose(1), with_vertices=True)
    v = out.vertices[0]
    height = (v[:, 1].max() - v[:, 1].min()).item()
    assert 1.5 < height < 1.85
    kp = dict(zip(COCO23_NAMES, out.keypoints[0], strict=True))
    assert kp["nose"][1] > kp["left_hip"][1] > kp["left_ankle"][1]  # +Y up
    assert kp["nose"][2] > out.joints[0, 0, 2]  # faces +Z
    assert kp["left_shoulder"][0] > 0 > kp["right_shoulder"][0]  # +X is the person's left
    assert torch.allclose(out.joints[0, 0], torch.zeros(3))


@pytest.mark.parametrize(("height", "low", "high"), [(0.0, 1.0, 1.6), (1.0, 1.8, 2.3)])
def test_height_phenotype_spans_human_statures(anny_body, height, low, high):
    shape = anny_body.neutral_shape(1)
    shape[0, anny_body.shape_names.index("height")] = height
    v = anny_body(anny_body.zero_pose(1), shape, with_vertices=True).vertices[0]
    assert low < (v[:, 1].max() - v[:, 1].min()).item() < high


def test_translation_is_root_position_and_global_orientation_rotates_about_it(anny_body):
    pose, shape, transl = _random_inputs(anny_body, 4)
    out = anny_body(pose, shape, transl)
    assert torch.allclose(out.joints[:, 0], transl, atol=1e-6)
    flat = pose.clone()
    flat[:, 0] = 0
    ref = anny_body(flat, shape, torch.zeros_like(transl))
    rot = rotvec_to_matrix(pose[:, 0])
    expected = torch.einsum("bij,bnj->bni", rot, ref.keypoints) + transl[:, None]
    assert torch.allclose(out.keypoints, expected, atol=1e-5)


def test_joint_rotation_moves_only_descendants_rigidly(anny_body):
    names = anny_body.joint_names
    elbow = names.index("left_elbow")
    pose = anny_body.zero_pose(1)
    pose[0, elbow] = torch.tensor([0.0, 1.2, 0.0])
    bent, rest = anny_body(pose).joints[0], anny_body(anny_body.zero_pose(1)).joints[0]
    moved = (bent - rest).norm(dim=-1) > 1e-6
    assert moved.nonzero().flatten().tolist() == [names.index("left_wrist")]
    wrist = names.index("left_wrist")
    assert torch.isclose((bent[wrist] - bent[elbow]).norm(), (rest[wrist] - rest[elbow]).norm(), atol=1e-6)
    # The rotation is about the canonical axis given: +Y here, so the wrist's height is unchanged.
    assert torch.isclose(bent[wrist, 1], rest[wrist, 1], atol=1e-6)


def test_batches_of_1_and_256_agree(anny_body):
    pose, shape, transl = _random_inputs(anny_body, 256, seed=3)
    big = anny_body(pose, shape[:1], transl)
    assert big.joints.shape == (256, 22, 3) and big.keypoints.shape == (256, 23, 3)
    for i in (0, 117, 255):
        one = anny_body(pose[i : i + 1], shape[:1], transl[i : i + 1])
        assert torch.allclose(one.keypoints[0], big.keypoints[i], atol=1e-5)
        assert torch.allclose(one.joints[0], big.joints[i], atol=1e-5)


def test_gradcheck_joints_and_keypoints_float64(anny_body64):
    model = anny_body64
    pose, shape, transl = _random_inputs(model, 2, seed=5)
    pose.requires_grad_(True)
    shape.requires_grad_(True)
    transl.requires_grad_(True)

    def fn(p, s, t):
        out = model(p, s, t)
        return out.joints, out.keypoints

    assert torch.autograd.gradcheck(fn, (pose, shape, transl), eps=1e-6, atol=1e-5)


def test_bad_inputs_raise_typed_errors(anny_body):
    with pytest.raises(ShapeError, match="pose"):
        anny_body(torch.zeros(2, 21, 3))
    bad = anny_body.zero_pose(2)
    bad[1, 3, 0] = float("nan")
    with pytest.raises(ValueRangeError, match="pose"):
        anny_body(bad)
    with pytest.raises(ValueRangeError, match="phenotypes"):
        anny_body(anny_body.zero_pose(1), torch.full((1, 6), 1.5))
    with pytest.raises(ShapeError, match="translation"):
        anny_body(anny_body.zero_pose(2), translation=torch.zeros(3, 3))
    with pytest.raises(ShapeError, match="shape"):
        anny_body(anny_body.zero_pose(2), torch.full((2, 5), 0.5))
    with pytest.raises(ShapeError, match="batch must be 1 or 2"):
        anny_body(anny_body.zero_pose(2), torch.full((3, 6), 0.5))
    with pytest.raises(ShapeError, match="empty"):
        anny_body(anny_body.zero_pose(0))


def test_data_layer_matches_anny_forward_and_backward(anny_body64):
    """AnnyData's phenotype coefficients and forward kinematics against Anny's own (the references)."""
    from anny.utils.kinematics import forward_kinematic

    from monocap.body.anny_body import forward_kinematics_local_ref, phenotype_coefficients

    model = anny_body64
    anny = model._anny_model()
    data = model._data
    pose, shape, _ = _random_inputs(model, 3, seed=21, scale=0.7)
    results = []
    for ours in (True, False):
        p, s = pose.clone().requires_grad_(True), shape.clone().requires_grad_(True)
        if ours:
            coeffs = phenotype_coefficients(data, s)
        else:
            empty = s.new_zeros(3, 0)
            coeffs = anny._get_phenotype_blendshape_coefficients(s, empty, empty)
        rest = model._rest_bone_poses(coeffs)
        delta = model._delta_transforms(rotvec_to_matrix(p)[:, 1:])
        delta = delta.clone()
        delta[:, 0, :3, 3] = p[:, 0]  # a root translation too
        if ours:
            transforms, poses = forward_kinematics_local_ref(data, rest, delta)
        else:
            chain = (list(data.chain_levels), data.chain_indices)
            transforms, poses = forward_kinematic(chain, rest, delta, "local-ref", data.reference_bone_orientations)
        w = torch.randn(*poses.shape, generator=torch.Generator().manual_seed(22), dtype=torch.float64)
        ((poses * w).sum() + (transforms * w).sum() + coeffs.square().sum()).backward()
        results.append((coeffs, transforms, poses, p.grad, s.grad))
    for ours, ref in zip(*results, strict=True):
        assert torch.allclose(ours, ref, rtol=1e-10, atol=1e-12)


def test_cached_data_round_trips_and_bad_files_are_rebuilt(anny_body, tmp_path):
    from monocap.body.anny_body import DATA_FORMAT, AnnyBody, AnnyData

    path = tmp_path / "data.pt"
    anny_body._data.save(path)
    loaded = AnnyData.load(path)
    body = AnnyBody(loaded)
    pose, shape, transl = _random_inputs(anny_body, 2, seed=5)
    assert torch.equal(body(pose, shape, transl).keypoints, anny_body(pose, shape, transl).keypoints)
    assert (body.faces == anny_body.faces).all() and body.num_vertices == anny_body.num_vertices
    for junk in (b"not a torch file", b"junk", b""):
        path.write_bytes(junk)
        assert AnnyData.load(path) is None
    record = {"format": DATA_FORMAT + 1}
    torch.save(record, path)
    assert AnnyData.load(path) is None  # another format: rebuilt by load_anny


def test_a_fit_imports_neither_anny_nor_torch_dynamo(smoke, tmp_path):
    """What makes a fit start 1 s sooner: its body model comes from the cached data, its L-BFGS is monocap's."""
    import subprocess
    import sys

    suite, _ = smoke
    seq = sorted(p for p in suite.iterdir() if (p / "detections_gt.npz").exists())[0]
    code = (
        "import sys\n"
        "from monocap.cli import main\n"
        f"rc = main(['fit', {str(seq / 'detections_gt.npz')!r}, '--out', {str(tmp_path)!r}])\n"
        "loaded = [m for m in ('anny', 'roma', 'torch._dynamo') if m in sys.modules]\n"
        "print('LOADED', loaded)\n"
        "sys.exit(rc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "motion.npz").exists()
    assert "LOADED []" in out.stdout, out.stdout[-500:]


def test_mesh_from_cached_data_matches_anny_forward_and_backward(anny_body64):
    """The mesh path (cached data, torch skinning) against Anny's own forward (its Warp skinning)."""
    model = anny_body64
    pose, shape, _ = _random_inputs(model, 3, seed=31, scale=0.7)
    weights = torch.randn(3, model.num_vertices, 3, generator=torch.Generator().manual_seed(32), dtype=torch.float64)
    results = []
    for path in (model._forward_mesh, lambda r, s: model._forward_bones(r, s, with_vertices=True)):
        p, s = pose.clone().requires_grad_(True), shape.clone().requires_grad_(True)
        joints, keypoints, vertices = path(rotvec_to_matrix(p)[:, 1:], s)
        ((vertices * weights).sum() + keypoints.square().sum() + joints.sum()).backward()
        results.append((joints, keypoints, vertices, p.grad, s.grad))
    for ours, ref in zip(*results, strict=True):
        # roma's nearest-rotation backward (Anny's) damps 1 / t to t / (t^2 + 1e-10): 1e-10 relative
        assert torch.allclose(ours, ref, rtol=1e-8, atol=1e-10)
    one_shape = model._forward_mesh(rotvec_to_matrix(pose)[:, 1:], shape[:1])[2]  # a shape shared by the batch
    assert one_shape.shape == (3, model.num_vertices, 3)


def test_skinning_from_the_bone_lists_is_the_dense_product(anny_body64):
    """The no-gradient skinning kernel (each vertex's own bones) against the dense product it replaces, and
    the mesh with and without a gradient asked for."""
    from monocap.body.anny_body import _dense_skin_weights, linear_blend_skinning
    from monocap.body.skinning import skin_from_lists

    model = anny_body64
    d = model._data
    gen = torch.Generator().manual_seed(5)
    bones = len(d.bone_labels)
    transforms = torch.eye(4, dtype=torch.float64).repeat(4, bones, 1, 1)
    transforms[:, :, :3, :] += 0.3 * torch.randn(4, bones, 3, 4, generator=gen, dtype=torch.float64)
    dense = _dense_skin_weights(d)
    moved = d.template_vertices[None] + 0.01 * torch.randn(4, model.num_vertices, 3, generator=gen, dtype=torch.float64)
    for rest in (d.template_vertices[None], moved):  # one rest mesh for the batch, and one per frame
        ours = skin_from_lists(rest, d.vertex_bone_indices, d.vertex_bone_weights, transforms)
        assert ours.shape == (4, model.num_vertices, 3) and ours.dtype == torch.float64
        assert torch.allclose(ours, linear_blend_skinning(rest, dense, transforms), rtol=0, atol=1e-12)
    with pytest.raises(ShapeError, match="rest meshes"):
        skin_from_lists(rest[:2], d.vertex_bone_indices, d.vertex_bone_weights, transforms)
    with pytest.raises(ShapeError, match="bone lists"):
        skin_from_lists(rest, d.vertex_bone_indices[:5], d.vertex_bone_weights, transforms)
    pose, shape, _ = _random_inputs(model, 3, seed=8, scale=0.7)
    with torch.no_grad():
        quick = model._forward_mesh(rotvec_to_matrix(pose)[:, 1:], shape)
    graded = model._forward_mesh(rotvec_to_matrix(pose)[:, 1:], shape.clone().requires_grad_(True))
    assert graded[2].requires_grad and not quick[2].requires_grad
    for a, b in zip(quick, graded, strict=True):
        assert torch.allclose(a, b.detach(), rtol=0, atol=1e-12)
