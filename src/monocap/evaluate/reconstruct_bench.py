"""``monocap bench reconstruct``: the online reconstruction (001) on a synthetic moving-camera suite.

The suite's sequences are rendered at the working size (default 320x240) and length (default 40 frames) into
``synth_dir/SUITE_WxH_Nf`` (once per seed). Per sequence:

1. the moving-camera pipeline (``monocap run --camera moving``: detection, the camera tracker, the temporal
   fit in its world; ``pipeline`` below), with the mesh saved;
2. the reconstruction from that run (``reconstruct`` below, and one row per ablation);
3. pycolmap's trajectory of the same frames (every ``colmap_stride``-th, the person masked; similarity-aligned
   only: it has no metric scale).

Scored against the truth: the camera's ATE RMSE after a similarity alignment (``ate_sim``) and after a rigid
one with the method's own metric scale (``ate_metric``), metres; the motion's PA-MPJPE, MPJPE, MVE (mm),
jitter (10 m/s^3), W-MPJPE / WA-MPJPE (mm) (``monocap.evaluate.motion_eval``); the rendering's PSNR / SSIM
on the frames that were not keyframes, whole and human-only (``reconstruct.json``); seconds and the online
part's frames per second.
"""

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

MOTION_KEYS = ("pa_mpjpe_mm", "mpjpe_mm", "pve_mm", "jitter_10ms3", "w_mpjpe100_mm", "wa_mpjpe100_mm")
RENDER_KEYS = ("psnr", "ssim", "psnr_human", "ssim_human")


def ensure_sized_suite(suite: str, seed: int, synth_dir: Path, size: tuple[int, int], frames: int,
                       only: tuple[str, ...] = ()) -> tuple[Path, dict]:  # fmt: skip
    """The suite's sequences rendered at ``size`` and ``frames`` (cached by seed); (folder, suite.json)."""
    from monocap.synth.suites import render_suite, suite_specs

    name = f"{suite}_{size[0]}x{size[1]}_{frames}f"
    specs = [replace(s, width=size[0], height=size[1], frames=min(frames, s.frames)) for s in suite_specs(suite, seed)]
    if only:
        specs = [s for s in specs if s.name in only]
    summary = synth_dir / name / "suite.json"
    info = json.loads(summary.read_text()) if summary.is_file() else {}
    if info.get("seed") != seed or not {s.name for s in specs} <= set(info.get("sequences", {})):
        info = render_suite(name, seed, synth_dir, specs=specs, progress=False, jobs=2)
    return synth_dir / name, info


def _motion_row(motion_path: Path, seq: Path, body) -> dict:
    from monocap.evaluate.motion_eval import evaluate_motion
    from monocap.types import Motion

    m = evaluate_motion(Motion.load(motion_path), seq, body)
    return {k: m.get(k, float("nan")) for k in MOTION_KEYS}


def _camera_row(camera_path: Path, seq: Path) -> dict:
    from monocap.evaluate.camera_bench import camera_errors
    from monocap.types import Camera

    cam, true = Camera.load(camera_path), Camera.load(seq / "camera")
    e = camera_errors(cam.rotation, cam.translation, true.rotation, true.translation, metric=True)
    return {k: e[k] for k in ("ate_sim_rmse_m", "ate_metric_rmse_m", "path_m")}


def benchmark_reconstruct(
    suite: str = "moving",
    seed: int = 0,
    synth_dir: Path = Path("out/synth"),
    out: Path = Path("out/bench_reconstruct"),
    size: tuple[int, int] = (320, 240),
    frames: int = 40,
    sequences: tuple[str, ...] = (),
    ablations: tuple[str, ...] = (),
    config=None,
    colmap: bool = True,
    colmap_stride: int = 1,
) -> dict:
    """The report (module docstring): per sequence, per method (pipeline, reconstruct, reconstruct_ABLATION,
    colmap) and the means."""
    from monocap.body import load_body_model
    from monocap.online.run import ReconstructOptions, reconstruct_run
    from monocap.online.system import ReconstructConfig
    from monocap.pipeline import FitOptions, RunConfig, run_video

    config = config or ReconstructConfig()
    folder, info = ensure_sized_suite(suite, seed, synth_dir, size, frames, sequences)
    names = [n for n in info["sequences"] if not sequences or n in sequences]
    body = load_body_model("anny")
    rows: dict[str, dict] = {}
    skip = frozenset({"overlay", "trajectory", "bvh", "glb", "report"})
    for name in names:
        seq = folder / name
        work = out / name
        row: dict = {"camera": info["sequences"][name]["spec"]["camera"]}
        t0 = time.perf_counter()
        run_config = RunConfig(FitOptions(save_vertices=True), camera="moving", skip=skip)
        run_video(seq / "frames.mp4", work / "run", run_config)
        row["pipeline"] = {"seconds": time.perf_counter() - t0, **_camera_row(work / "run" / "camera", seq),
                           **_motion_row(work / "run" / "motion", seq, body)}  # fmt: skip
        for variant in ("", *ablations):
            key = "reconstruct" + (f"_{variant}" if variant else "")
            cfg = replace(config, ablate=(variant,) if variant else ())
            options = ReconstructOptions(cfg, size, save_vertices=True)
            rec = reconstruct_run(work / "run", work / key, options, progress=False)
            r = {"seconds": rec["seconds"]["total"], "online_fps": rec["online_frames_per_second"],
                 "keyframes": len(rec["keyframes"]), **{k: rec[k] for k in RENDER_KEYS}}  # fmt: skip
            r.update(_camera_row(work / key / "camera", seq))
            r.update(_motion_row(work / key / "motion", seq, body))
            row[key] = r
        if colmap:
            row["colmap"] = _colmap_row(seq, colmap_stride)
        rows[name] = row
        (out / "report.json").parent.mkdir(parents=True, exist_ok=True)
        (out / "report.json").write_text(json.dumps(_report(rows, locals()), indent=1) + "\n")
    return _report(rows, locals())


def _colmap_row(seq: Path, stride: int) -> dict:
    from monocap.camera.colmap import colmap_track
    from monocap.evaluate.camera_bench import camera_errors
    from monocap.types import Camera, Detections
    from monocap.video import open_video

    video = open_video(seq / "frames.mp4")
    ref = colmap_track(video, Detections.load(seq / "detections_noisy"), stride=stride)
    true = Camera.load(seq / "camera")
    ok = ref.registered
    row = {"registered": int(ok.sum()), "given": len(range(0, video.num_frames, stride)), "seconds": ref.seconds}
    if ok.sum() >= 3:
        e = camera_errors(ref.rotation[ok], ref.translation[ok], true.rotation[ok], true.translation[ok], False)
        row["ate_sim_rmse_m"] = e["ate_sim_rmse_m"]
    return row


def _report(rows: dict, env: dict) -> dict:
    methods = sorted({m for r in rows.values() for m, v in r.items() if isinstance(v, dict)})
    mean = {}
    for m in methods:
        keys = sorted({k for r in rows.values() for k, v in r.get(m, {}).items() if isinstance(v, (int, float))})
        mean[m] = {k: float(np.nanmean([float(r[m].get(k, np.nan)) for r in rows.values() if m in r])) for k in keys}
    cfg = env["config"]
    from dataclasses import asdict

    return {"suite": env["suite"], "seed": env["seed"], "size": list(env["size"]), "frames": env["frames"],
            "settings": {k: v for k, v in asdict(cfg).items() if k not in ("keyframes", "avatar")},
            "avatar": asdict(cfg.avatar), "mean": mean, "sequences": rows}  # fmt: skip


def write_reconstruct_report(report: dict, out: Path) -> Path:
    """``out/report.json`` and ``out/report.md`` (a table of the means per method)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    cols = ("ate_sim_rmse_m", "ate_metric_rmse_m", *MOTION_KEYS, *RENDER_KEYS, "online_fps", "seconds")
    lines = [f"# bench reconstruct: suite {report['suite']} (seed {report['seed']}), {report['size'][0]}x"
             f"{report['size'][1]}, {report['frames']} frames, {len(report['sequences'])} sequences", "",
             "| method | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]  # fmt: skip
    for m, vals in report["mean"].items():
        lines.append(f"| {m} | " + " | ".join(_fmt(vals.get(c)) for c in cols) + " |")
    (out / "report.md").write_text("\n".join(lines) + "\n")
    return out / "report.md"


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
