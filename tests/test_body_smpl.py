import pickle

import numpy as np
import pytest
import smplx
import torch

from fake_smpl import make_fake_smpl
from monocap.body import load_body_model
from monocap.body.smpl_body import SMPL_JOINT_NAMES
from monocap.errors import BodyModelError


@pytest.fixture(scope="module")
def smpl(fake_smpl_dir):
    return load_body_model("smpl", fake_smpl_dir)


def test_interface_sizes(smpl):
    out = smpl(smpl.zero_pose(3), with_vertices=True)
    assert smpl.joint_names == SMPL_JOINT_NAMES and smpl.num_joints == 24
    assert out.joints.shape == (3, 24, 3)
    assert out.keypoints.shape == (3, 23, 3)
    assert out.vertices.shape == (3, 6890, 3)
    assert smpl.faces.shape == (2 * 6890, 3)


def test_matches_smplx_own_forward(smpl, fake_smpl_dir):
    """Our conventions (translation = pelvis position, rotation about the pelvis) against smplx's forward."""
    gen = torch.Generator().manual_seed(1)
    pose = 0.4 * torch.randn(4, 24, 3, generator=gen)
    betas = torch.randn(4, 10, generator=gen)
    transl = torch.randn(4, 3, generator=gen)
    ours = smpl(pose, betas, transl, with_vertices=True)
    ref_model = smplx.SMPL(model_path=str(fake_smpl_dir), gender="neutral")
    rest = ref_model(betas=betas, body_pose=torch.zeros(4, 69), global_orient=torch.zeros(4, 3))
    pelvis = rest.joints[:, 0]
    ref = ref_model(betas=betas, body_pose=pose[:, 1:].reshape(4, 69), global_orient=pose[:, 0], transl=transl - pelvis)
    assert torch.allclose(ours.vertices, ref.vertices, atol=1e-5)
    assert torch.allclose(ours.joints, ref.joints[:, :24], atol=1e-5)
    # smplx appends nose, reye, leye, rear, lear after the 24 joints (vertex_ids['smplh']).
    assert torch.allclose(ours.keypoints[:, 0], ref.joints[:, 24], atol=1e-5)
    assert torch.allclose(ours.keypoints[:, 1], ref.joints[:, 26], atol=1e-5)
    assert torch.allclose(ours.keypoints[:, 5], ref.joints[:, 16], atol=1e-5)


def test_gradcheck_float64(fake_smpl_dir):
    model = load_body_model("smpl", fake_smpl_dir, dtype=torch.float64)
    gen = torch.Generator().manual_seed(2)
    pose = (0.3 * torch.randn(2, 24, 3, generator=gen, dtype=torch.float64)).requires_grad_(True)
    betas = torch.randn(2, 10, generator=gen, dtype=torch.float64).requires_grad_(True)

    def fn(p, b):
        out = model(p, b)
        return out.joints, out.keypoints

    assert torch.autograd.gradcheck(fn, (pose, betas), eps=1e-6, atol=1e-5)


def test_missing_and_bad_files_give_clear_errors(tmp_path):
    with pytest.raises(BodyModelError, match="model-path is required"):
        load_body_model("smpl")
    with pytest.raises(BodyModelError, match="no SMPL_NEUTRAL.pkl"):
        load_body_model("smpl", tmp_path)
    with pytest.raises(BodyModelError, match="not found"):
        load_body_model("smpl", tmp_path / "nope.pkl")
    data = make_fake_smpl()
    del data["weights"]
    (tmp_path / "SMPL_NEUTRAL.pkl").write_bytes(pickle.dumps(data))
    with pytest.raises(BodyModelError, match="missing keys"):
        load_body_model("smpl", tmp_path)
    data = make_fake_smpl()
    data["J_regressor"] = np.zeros((23, 6890))
    (tmp_path / "SMPL_NEUTRAL.pkl").write_bytes(pickle.dumps(data))
    with pytest.raises(BodyModelError, match="J_regressor has shape"):
        load_body_model("smpl", tmp_path)
    (tmp_path / "SMPL_MALE.pkl").write_bytes(b"not a pickle")
    with pytest.raises(BodyModelError, match="cannot read"):
        load_body_model("smpl", tmp_path, gender="male")
    # A pickle that references a module that is not installed (as chumpy-pickled official files do).
    (tmp_path / "SMPL_FEMALE.pkl").write_bytes(b"\x80\x02cchumpy_missing_mod\nCh\nq\x00.")
    with pytest.raises(BodyModelError, match="clean_ch"):
        load_body_model("smpl", tmp_path, gender="female")
    with pytest.raises(BodyModelError, match="unknown body model"):
        load_body_model("mano")


def test_smplx_matches_smplx_own_forward(fake_smplx_dir):
    model = load_body_model("smplx", fake_smplx_dir)
    assert model.num_joints == 22 and model.joint_names[21] == "right_wrist"
    gen = torch.Generator().manual_seed(4)
    pose = 0.4 * torch.randn(3, 22, 3, generator=gen)
    betas = torch.randn(3, 10, generator=gen)
    transl = torch.randn(3, 3, generator=gen)
    ours = model(pose, betas, transl, with_vertices=True)
    assert ours.vertices.shape == (3, 10475, 3) and ours.keypoints.shape == (3, 23, 3)
    ref_model = smplx.SMPLX(
        model_path=str(fake_smplx_dir / "SMPLX_NEUTRAL.npz"),
        ext="npz",
        use_pca=False,
        flat_hand_mean=True,
        use_face_contour=False,
        num_betas=10,
        batch_size=3,
    )
    zeros = torch.zeros(3, 63)
    pelvis = ref_model(betas=betas, body_pose=zeros, global_orient=torch.zeros(3, 3)).joints[:, 0]
    ref = ref_model(betas=betas, body_pose=pose[:, 1:].reshape(3, 63), global_orient=pose[:, 0], transl=transl - pelvis)
    assert torch.allclose(ours.vertices, ref.vertices, atol=1e-5)
    assert torch.allclose(ours.joints, ref.joints[:, :22], atol=1e-5)
    # smplx appends nose (vertex 9120 for SMPL-X) right after the 55 joints.
    assert torch.allclose(ours.keypoints[:, 0], ref.joints[:, 55], atol=1e-5)
    with pytest.raises(BodyModelError, match="SMPLX_MALE.npz or SMPLX_MALE.pkl"):
        load_body_model("smplx", fake_smplx_dir, gender="male")
