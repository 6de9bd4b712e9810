"""Fitting the SMPL family (user-supplied files, here the synthetic ones of ``fake_smpl``) with SMPLify's own
mixture file as the pose prior."""

import pickle

import numpy as np
import pytest
import torch

from fake_smpl import write_fake_smplify_gmm
from monocap.body import load_body_model
from monocap.cli import main
from monocap.errors import FormatError, MissingDataError
from monocap.fit.pipeline import intrinsics_for
from monocap.geometry import project_points
from monocap.layout import LAYOUT_COCO23
from monocap.priors.gmm import GMMPrior, default_prior_path, load_prior, load_smplify_gmm
from monocap.types import Detections, Motion


def test_smplify_mixture_file_loads_and_marginalizes(tmp_path, fake_smpl_dir):
    smpl = load_body_model("smpl", fake_smpl_dir)
    path = write_fake_smplify_gmm(tmp_path / "gmm_08.pkl")
    prior = load_prior(smpl, path)
    assert prior.dim == 69 and prior.joint_names == smpl.joint_names[1:]
    with open(path, "rb") as f:
        raw = pickle.load(f)
    # the closest-component energy at a component's mean: 0.5 log det + (-log w), relative to the minimum
    k = 3
    x = torch.as_tensor(raw["means"][k : k + 1])
    lognorm = -np.log(raw["weights"]) + 0.5 * np.linalg.slogdet(raw["covars"])[1]
    d = raw["means"][k] - raw["means"]  # (K, D)
    maha = np.einsum("ki,kij,kj->k", d, np.linalg.inv(raw["covars"]), d)
    expected = (0.5 * maha + lognorm).min() - lognorm.min()
    assert float(prior.energy(x)) == pytest.approx(expected, rel=1e-9)
    # a file over more joints than the model's fitting joints is marginalized: SMPL's 69 for 21 body joints
    names = smpl.joint_names[:22]
    small = load_smplify_gmm(path, names)
    assert small.dim == 63
    np.testing.assert_allclose(small.means, raw["means"][:, :63])
    np.testing.assert_allclose(np.linalg.inv(small.precisions), raw["covars"][:, :63, :63], atol=1e-9)
    with pytest.raises(FormatError, match="69 dimensions; the body model needs 72"):
        load_smplify_gmm(path, smpl.joint_names + ("extra",))
    (tmp_path / "bad.pkl").write_bytes(b"not a pickle")
    with pytest.raises(FormatError, match="not SMPLify's mixture file"):
        load_prior(smpl, tmp_path / "bad.pkl")
    with pytest.raises(MissingDataError, match="--prior"):
        load_prior(smpl)  # no prior ships for SMPL
    with pytest.raises(FormatError, match="body model smpl has 23 body joints"):
        load_prior(smpl, default_prior_path("anny"))  # Anny's prior does not fit SMPL
    assert isinstance(load_prior(load_body_model("anny")), GMMPrior)


def test_fit_smpl_from_its_own_keypoints(tmp_path, fake_smpl_dir, capsys):
    """`monocap fit --body-model smpl` fits the fake SMPL to exact 2D keypoints of its own moving arms:
    the fitted motion is an SMPL motion whose keypoints reproject onto the 2D within a few pixels."""
    smpl = load_body_model("smpl", fake_smpl_dir)
    t = 12
    pose = torch.zeros(t, smpl.num_joints, 3)
    pose[:, 0, 0] = np.pi  # upright, facing the camera
    swing = torch.linspace(0.0, 0.8, t)
    pose[:, smpl.joint_names.index("left_shoulder"), 2] = -swing  # the arms come down from the T-pose
    pose[:, smpl.joint_names.index("right_shoulder"), 2] = swing
    pose[:, smpl.joint_names.index("left_elbow"), 1] = -0.5 * swing  # and bend the SMPL way
    transl = torch.tensor([0.1, 0.2, 4.0]).expand(t, 3)
    with torch.no_grad():
        kp3 = smpl(pose, smpl.neutral_shape(t), transl).keypoints.double().numpy()
    K = intrinsics_for((640, 480))
    uv = project_points(kp3, K)
    conf = np.ones((t, kp3.shape[1], 1))
    conf[:, [19, 20]] = 0  # the small toes, as MediaPipe gives none
    det = Detections(np.concatenate([uv, conf], -1).astype(np.float32), LAYOUT_COCO23, (640, 480), 30.0, np.arange(t))
    det_path = det.save(tmp_path / "detections")
    gmm = write_fake_smplify_gmm(tmp_path / "gmm_08.pkl")
    args = ["fit", str(det_path), "--out", str(tmp_path / "fit"), "--body-model", "smpl"]
    assert main([*args, "--model-path", str(fake_smpl_dir)]) == 1  # SMPL needs a prior: a clear error
    assert "--prior" in capsys.readouterr().err
    assert main([*args, "--model-path", str(fake_smpl_dir), "--prior", str(gmm)]) == 0
    motion = Motion.load(tmp_path / "fit" / "motion")
    assert motion.body_model == "smpl" and motion.pose.shape == (t, smpl.num_joints, 3)
    coco = [motion.joint_names.index(n) for n in det.keypoint_names]  # the keypoints, in the camera frame
    fitted = project_points(motion.joints_cam[:, coco], K)
    err = np.linalg.norm(fitted - uv, axis=-1)[:, conf[0, :, 0] > 0]
    assert np.isfinite(err).all() and np.median(err) < 2.0, np.median(err)


def test_run_with_smpl_on_one_image(tmp_path, fake_smpl_dir, capsys):
    """`monocap run --body-model smpl` detects, fits and exports an SMPL motion (BVH, report); the skinned
    glTF is Anny's only, so it is left out rather than failing. A missing prior fails before detection."""
    import av
    import cv2

    from monocap.paths import sample_video

    with av.open(str(sample_video())) as container:
        image = next(iter(container.decode(video=0))).to_ndarray(format="bgr24")
    cv2.imwrite(str(tmp_path / "one.jpg"), image)
    args = ["run", str(tmp_path / "one.jpg"), "--out", str(tmp_path / "out"), "--skip", "overlay"]
    args += ["--body-model", "smpl", "--model-path", str(fake_smpl_dir)]
    assert main(args) == 1 and "--prior" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert main([*args, "--prior", str(write_fake_smplify_gmm(tmp_path / "gmm_08.pkl"))]) == 0
    assert Motion.load(tmp_path / "out" / "motion").body_model == "smpl"
    assert (tmp_path / "out" / "motion.bvh").is_file() and (tmp_path / "out" / "report.html").is_file()
    assert not (tmp_path / "out" / "motion.glb").exists()
