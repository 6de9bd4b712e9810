from pathlib import Path

import pytest
import torch

from fake_smpl import write_fake_smpl

#: The clone's development data: the train clips of the written split (not part of the installed package).
TRAIN_CLIPS = Path(__file__).resolve().parents[1] / "data" / "mocap" / "train"
#: The CMU clips on Character Creator's rig beside the clone (development data, ../shared/data/README.md).
CMU_CC = Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap" / "cmu_cc"


@pytest.fixture(scope="session")
def train_clips():
    """The folder of the split's train clips in this clone."""
    return TRAIN_CLIPS


@pytest.fixture(scope="session")
def anny_body():
    """Anny (float32), built once per machine into the monocap cache and loaded once per test session."""
    from monocap.body import load_body_model

    return load_body_model("anny")


@pytest.fixture(scope="session")
def anny_body64(anny_body):
    return anny_body.to(torch.float64)


@pytest.fixture(scope="session")
def fake_smpl_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("smpl")
    write_fake_smpl(folder)
    return folder


@pytest.fixture(scope="session")
def fake_smplx_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("smplx")
    write_fake_smpl(folder, variant="smplx")
    return folder


@pytest.fixture(scope="session")
def smoke(tmp_path_factory):
    """The smoke suite, rendered once per test session: (suite folder, report)."""
    from monocap.synth.suites import render_suite

    out = tmp_path_factory.mktemp("synth")
    report = render_suite("smoke", 0, out, progress=False)
    return out / "smoke", report
