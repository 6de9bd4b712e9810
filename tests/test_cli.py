import json
import subprocess
import sys

import numpy as np
import pytest

from monocap.cli import COMMANDS, main
from monocap.types import Video
from monocap.video import write_video


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "clip.mp4"
    write_video(path, [np.full((48, 64, 3), 30 * i, np.uint8) for i in range(8)], fps=8.0)
    return path


def _commands(table=COMMANDS, prefix=()):
    for name, entry in table.items():
        if isinstance(entry, dict):
            yield from _commands(entry, (*prefix, name))
        else:
            yield (*prefix, name)


@pytest.mark.parametrize("command", list(_commands()))
def test_every_command_documents_its_options(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*command, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "usage" in text.lower() and "-h, --help" in text
    assert "(required)" in text or "--" in text


def test_top_level_usage_lists_commands(capsys):
    assert main([]) == 2
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


def test_unknown_command_fails(capsys):
    assert main(["fly"]) == 2
    assert "unknown command 'fly'" in capsys.readouterr().err


def test_video_info_and_transcode(clip, tmp_path, capsys):
    assert main(["video-info", str(clip), "--stride", "2", "--out", str(tmp_path / "v")]) == 0
    assert "selected 4 frames" in capsys.readouterr().out
    assert Video.load(tmp_path / "v").frame_indices.tolist() == [0, 2, 4, 6]
    assert main(["transcode", str(clip), str(tmp_path / "t.mp4"), "--start", "3"]) == 0
    assert "5 frames" in capsys.readouterr().out


def test_bad_input_exits_nonzero_with_message(tmp_path):
    (tmp_path / "junk.avi").write_bytes(b"junk")
    for args in (["video-info", str(tmp_path / "missing.mp4")], ["video-info", str(tmp_path / "junk.avi")]):
        proc = subprocess.run([sys.executable, "-m", "monocap.cli", *args], capture_output=True, text=True)
        assert proc.returncode == 1
        assert "error:" in proc.stderr and args[1].split("/")[-1] in proc.stderr
        assert "Traceback" not in proc.stderr


def test_demo_says_what_it_did(smoke, tmp_path, capsys):
    video = smoke[0] / "walk_static" / "frames.mp4"
    assert main(["demo", str(video), "--out", str(tmp_path / "demo")]) == 0
    out = capsys.readouterr().out
    for name in ("detect", "fit", "bvh", "glb", "overlay", "trajectory", "report"):
        assert f"  {name} " in out
    assert "not built yet" in out
    assert Video.load(tmp_path / "demo" / "video").num_frames == 30
    for name in ("motion.npz", "camera.npz", "detections.npz", "overlay.mp4", "motion.glb", "report.html"):
        assert (tmp_path / "demo" / name).is_file()


def test_body_info_and_bench_with_smpl(fake_smpl_dir, capsys):
    assert main(["body-info", "--body-model", "smpl", "--model-path", str(fake_smpl_dir)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["vertices"] == 6890 and len(info["fitting_joints"]) == 24
    args = ["bench", "body", "--body-model", "smpl", "--model-path", str(fake_smpl_dir)]
    assert main([*args, "--batches", "1", "4", "--repeats", "1"]) == 0
    timings = json.loads(capsys.readouterr().out)["timings"]
    assert len(timings) == 8 and all(t["milliseconds"] > 0 for t in timings)


def test_body_info_anny(anny_body, capsys):
    assert main(["body-info", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "body model anny" in out and "13718 vertices" in out
