"""Exports checked with independent readers: bvhio for BVH, pygltflib and the Khronos validator for GLB."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from monocap.types import Motion

ROOT = Path(__file__).resolve().parents[1]
VALIDATOR = ROOT / ".tools" / "node_modules" / "gltf-validator"


@pytest.fixture(scope="module")
def known_motion(anny_body):
    """A Motion made by the body model itself from random poses, shape and a path."""
    rng = np.random.default_rng(0)
    t = 6
    pose = 0.4 * rng.standard_normal((t, 22, 3))
    shape = np.tile(rng.uniform(0.2, 0.8, 6), (t, 1))
    tr = np.c_[np.linspace(0, 1, t), np.full(t, 0.9), np.linspace(0, -0.4, t)]
    with torch.no_grad():
        out = anny_body(torch.as_tensor(pose, dtype=torch.float32), torch.as_tensor(shape[:1], dtype=torch.float32),
                        torch.as_tensor(tr, dtype=torch.float32), with_vertices=True)  # fmt: skip
    names = tuple(f"{n}_joint" for n in anny_body.joint_names)
    motion = Motion("anny", 25.0, np.arange(t), pose, shape, tr, names, out.joints.double().numpy())
    return motion, out.vertices.double().numpy()


def test_bvh_export_read_back_by_bvhio(known_motion, anny_body, tmp_path):
    import bvhio

    from monocap.export.bvh import export_bvh

    motion, _ = known_motion
    path = export_bvh(motion, anny_body, tmp_path / "motion.bvh")
    root = bvhio.readAsHierarchy(str(path))
    joints = {j.Name: j for j, _, _ in root.layout()}
    assert set(anny_body.joint_names) <= set(joints)
    assert "Frame Time: 0.0400000" in path.read_text()
    for f in range(motion.num_frames):
        root.loadPose(f)
        theirs = np.array([list(joints[n].PositionWorld) for n in anny_body.joint_names]) / 100  # cm -> m
        np.testing.assert_allclose(theirs, motion.joints_world[f], atol=1e-5)


def _node_globals(gltf, blob, accessor, t):
    """World matrices of every node at keyframe ``t``, from the file's rest TRS and animation alone."""
    n = len(gltf.nodes)
    local = []
    anim = {(c.target.node, c.target.path): accessor(gltf.animations[0].samplers[c.sampler].output)[t]
            for c in gltf.animations[0].channels}  # fmt: skip
    from scipy.spatial.transform import Rotation

    for i, node in enumerate(gltf.nodes):
        m = np.eye(4)
        m[:3, 3] = anim.get((i, "translation"), node.translation or [0, 0, 0])
        q = anim.get((i, "rotation"), node.rotation or [0, 0, 0, 1])
        m[:3, :3] = Rotation.from_quat(q).as_matrix()
        local.append(m)
    parent = {c: i for i, node in enumerate(gltf.nodes) for c in (node.children or [])}
    world = [None] * n

    def get(i):
        if world[i] is None:
            world[i] = local[i] if i not in parent else get(parent[i]) @ local[i]
        return world[i]

    return np.array([get(i) for i in range(n)])


def test_glb_export_read_by_pygltflib_skins_to_the_model_mesh(known_motion, anny_body, tmp_path):
    import pygltflib

    from monocap.export.gltf import export_glb

    motion, vertices = known_motion
    path = export_glb(motion, anny_body, tmp_path / "motion.glb")
    gltf = pygltflib.GLTF2().load(str(path))
    blob = gltf.binary_blob()
    dtypes = {5126: np.float32, 5123: np.uint16, 5125: np.uint32}
    sizes = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}

    def accessor(i):
        a = gltf.accessors[i]
        v = gltf.bufferViews[a.bufferView]
        data = np.frombuffer(blob, dtype=dtypes[a.componentType], count=a.count * sizes[a.type],
                             offset=v.byteOffset + (a.byteOffset or 0))  # fmt: skip
        return data.reshape(a.count, sizes[a.type]) if sizes[a.type] > 1 else data

    prim = gltf.meshes[0].primitives[0]
    rest = accessor(prim.attributes.POSITION).astype(np.float64)
    joints = accessor(prim.attributes.JOINTS_0).astype(np.int64)
    weights = accessor(prim.attributes.WEIGHTS_0).astype(np.float64)
    skin = gltf.skins[0]
    ibm = accessor(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
    assert len(accessor(prim.indices)) == anny_body.faces.size
    times = accessor(gltf.animations[0].samplers[0].input)
    np.testing.assert_allclose(times, np.arange(motion.num_frames) / 25.0, atol=1e-6)
    errors = []
    for t in range(motion.num_frames):
        world = _node_globals(gltf, blob, accessor, t)
        mats = world[skin.joints] @ ibm  # (N, 4, 4)
        homo = np.c_[rest, np.ones(len(rest))]
        skinned = np.einsum("vk,vkij,vj->vi", weights, mats[joints], homo)[:, :3]
        errors.append(np.linalg.norm(skinned - vertices[t], axis=-1))
    errors = np.concatenate(errors)
    print(f"GLB skinning error mm: median {np.median(errors) * 1e3:.4f} mean {errors.mean() * 1e3:.3f} "
          f"p99 {np.percentile(errors, 99) * 1e3:.2f} max {errors.max() * 1e3:.2f}")  # fmt: skip
    assert np.median(errors) < 1e-4 and np.mean(errors) < 2e-3 and np.percentile(errors, 99) < 0.02


def test_glb_passes_the_khronos_validator(known_motion, anny_body, tmp_path):
    from monocap.export.gltf import export_glb

    node = shutil.which("node")
    assert node and VALIDATOR.is_dir(), "run `make tools` (npm install of gltf-validator into .tools/)"
    path = export_glb(known_motion[0], anny_body, tmp_path / "motion.glb")
    script = (
        "const v = require(process.argv[1]); const fs = require('fs');"
        "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])))"
        ".then(r => console.log(JSON.stringify(r.issues))).catch(e => { console.error(e); process.exit(2); });"
    )
    out = subprocess.run([node, "-e", script, str(VALIDATOR), str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    issues = json.loads(out.stdout)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]


def test_export_command(known_motion, tmp_path):
    from monocap.cli import main

    motion, _ = known_motion
    motion.save(tmp_path / "motion")
    for fmt in ("bvh", "glb", "npz"):
        assert main(["export", str(tmp_path / "motion.npz"), "--format", fmt, "--out", str(tmp_path / f"o.{fmt}")]) == 0
        assert (tmp_path / f"o.{fmt}").stat().st_size > 100
    assert Motion.load(tmp_path / "o.npz").num_frames == motion.num_frames
    assert main(["export", str(tmp_path / "missing.npz"), "--format", "bvh", "--out", str(tmp_path / "x.bvh")]) == 1
    assert not (tmp_path / "x.bvh").exists()


def test_run_writes_every_output_and_the_report_loads_in_chromium(smoke, tmp_path):
    import re

    from monocap.cli import main
    from monocap.video import open_video

    seq = smoke[0] / "walk_static"
    out = tmp_path / "run"
    args = ["run", str(seq / "frames.mp4"), "--out", str(out), "--gt", str(seq), "--overlay", "skeleton"]
    assert main(args) == 0
    overlay, source = open_video(out / "overlay.mp4"), open_video(seq / "frames.mp4")
    assert overlay.num_frames == 30 and (overlay.width, overlay.height) == (source.width, source.height)
    metrics = json.loads((out / "metrics.json").read_text())  # measured: 104 / 61 mm with the guessed focal length
    assert 30 < metrics["mpjpe_mm"] < 130 and metrics["pa_mpjpe_mm"] < 80, metrics
    page = (out / "report.html").read_text()
    # three plots drawn as SVG, the trajectory the run had drawn embedded as its PNG
    assert page.count("<svg") == 3 and page.count('src="data:image/png;base64,') == 1 and 'id="metrics"' in page
    from monocap.export.view import BEGIN, END

    # nothing outside the 3D view's block names the network (the view's bundle holds URLs as strings, e.g. XML
    # namespaces; tests/test_view.py checks that the page requests nothing but itself and data)
    assert BEGIN in page and "http" not in (page[: page.index(BEGIN)] + page[page.index(END) :]).split("<svg")[0]
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "run `make tools` (headless Chromium from Debian's packages)"
    from monocap.evaluate.browser import FLAGS  # WebGL on SwiftShader, for the 3D view

    base = [chromium, *FLAGS, "--enable-logging=stderr", "--v=0", f"--user-data-dir={tmp_path / 'profile'}"]
    url = (out / "report.html").as_uri()
    dom = subprocess.run([*base, "--dump-dom", url], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert 'data-plots="4"' in dom.stdout  # the page's script ran and found the four plots
    console = [line for line in dom.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line]
    assert not console, console
    shot = tmp_path / "report.png"
    subprocess.run([*base, f"--screenshot={shot}", "--window-size=1200,2400", url], capture_output=True, timeout=120)
    assert shot.stat().st_size > 20_000
    assert re.search(r"Metrics against ground truth", dom.stdout)


def test_frames_without_the_person_are_marked_in_the_overlay():
    from monocap.export.overlay import _greyed, _label

    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    grey = _greyed(frame)
    assert grey.shape == frame.shape and (grey == grey[..., :1]).all()
    labelled = _label(grey, "not detected")
    changed = (labelled != grey).any(axis=2)
    assert changed[40:].any() and not changed[:20].any()  # the text at the bottom only
    assert (labelled[changed][:, 0] > labelled[changed][:, 2]).all()  # in red
    assert (grey != _greyed(frame)).sum() == 0 and not np.shares_memory(labelled, grey)


def test_bench_run_times_the_whole_command_in_a_fresh_process(smoke, tmp_path):
    """`monocap bench run`: each run a child process, its wall time, peak memory and its own timings.json."""
    from monocap.errors import MonocapError
    from monocap.evaluate.run_bench import benchmark_run

    video = smoke[0] / "walk_static" / "frames.mp4"
    report = benchmark_run(video, tmp_path / "bench", repeat=1, args=("--skip", "overlay", "report"))
    this = report["this"]
    assert report["frames"] == 30 and this["runs"] == 1 and report["decode_s"] > 0
    sample = report["samples"][0]
    timings = sample["timings"]
    assert list(timings["stages_s"])[:3] == ["detect", "camera", "fit"] and "overlay" not in timings["stages_s"]
    assert 0 < timings["start_up_s"] < sample["wall_s"] and timings["total_s"] < sample["wall_s"]
    assert 200 < sample["peak_mib"] < 8000  # the child's peak resident memory, not this process's
    assert this["frames_per_s"] == pytest.approx(30 / this["wall_s_median"], abs=0.02)
    assert (tmp_path / "bench" / "this" / "motion.npz").is_file()
    with pytest.raises(MonocapError, match="not a monocap checkout"):
        benchmark_run(video, tmp_path / "bench", compare=tmp_path)
    with pytest.raises(MonocapError, match="failed"):  # a run that fails says so, with its error
        benchmark_run(video, tmp_path / "bench2", args=("--camera", "sideways"))
