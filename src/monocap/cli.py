"""The ``monocap`` command line. It only composes the stages; each command's options are typed function
arguments (parsed by tyro, documented by their docstrings).

Global options, accepted anywhere: ``-v`` / ``--verbose`` (log what happens), ``-h`` / ``--help``.
"""

import json
import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from monocap.errors import MonocapError
from monocap.mocap.split import TRAIN_DIRS

log = logging.getLogger("monocap")
Pos = tyro.conf.Positional


Suite = Literal["smoke", "static", "moving", "occlusion", "distant"]
SynthSuite = Literal["smoke", "static", "moving", "occlusion", "distant", "crowd"]


def _print_json(report: dict, out: Path | None = None) -> None:
    """Print ``report`` as JSON, and write it to ``out`` too when given."""
    text = json.dumps(report, indent=2)
    print(text)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")


def body_info(
    body_model: Literal["anny", "smpl", "smplx"] = "anny",
    model_path: Path | None = None,
    gender: Literal["neutral", "male", "female"] = "neutral",
    quiet: bool = False,
) -> None:
    """Build (first time only) and load a body model, then print what it is.

    Args:
        body_model: Which body model: the embedded Anny, or SMPL from user-supplied files.
        model_path: SMPL or SMPL-X model file or folder (required for smpl, smplx).
        gender: SMPL / SMPL-X model gender.
        quiet: Print one summary line only.
    """
    from monocap.body import load_body_model
    from monocap.paths import dir_size_bytes

    start = time.perf_counter()
    if body_model == "anny":
        from monocap.body.anny_body import AnnyBody, anny_cache_dir, build_anny_model, cache_anny_data

        raw, info = build_anny_model()
        model = AnnyBody(cache_anny_data(raw), model=raw)
        built = info.built_cache
        cache = anny_cache_dir()
    else:
        model = load_body_model(body_model, model_path, gender=gender)
        built, cache = False, None
    seconds = time.perf_counter() - start
    rest = model(model.zero_pose(1), with_vertices=True)
    verts = rest.vertices[0]
    height = float(verts[:, 1].max() - verts[:, 1].min())
    summary = {
        "body_model": model.name,
        "load_seconds": round(seconds, 2),
        "built_cache": built,
        "cache_dir": str(cache) if cache else None,
        "cache_mb": round(dir_size_bytes(cache) / 2**20, 1) if cache else None,
        "vertices": int(verts.shape[0]),
        "faces": int(model.faces.shape[0]),
        "fitting_joints": list(model.joint_names),
        "shape_parameters": list(model.shape_names),
        "rest_height_m": round(height, 3),
        "dtype": str(model.dtype),
    }
    if quiet:
        print(
            f"body model {model.name}: ready in {seconds:.1f} s"
            + (" (built its cache)" if built else "")
            + (f", cache {summary['cache_mb']} MB in {cache}" if cache else "")
            + f", {summary['vertices']} vertices, rest height {height:.2f} m"
        )
    else:
        print(json.dumps(summary, indent=2))


def video_info(
    video: Pos[Path],
    start: int = 0,
    stop: int | None = None,
    stride: int = 1,
    fps: float | None = None,
    out: Path | None = None,
) -> None:
    """Probe a video (file, image folder or image) and print its frame selection.

    Args:
        video: Video file, folder of images, or one image.
        start: First source frame to take.
        stop: Source frame to stop before (default: the end).
        stride: Take every stride-th frame.
        fps: Image folders: their frame rate (default 30). Video files: a target rate (sets the stride).
        out: Also save the selection as a Video record (OUT.npz + OUT.json).
    """
    from monocap.video import open_video

    v = open_video(video, start=start, stop=stop, stride=stride, fps=fps)
    print(
        f"{v.source}: {v.kind}, {v.width}x{v.height}, source {v.source_fps:.3f} fps; "
        f"selected {v.num_frames} frames [{v.start}:{v.stop}:{v.stride}] at {v.fps:.3f} fps "
        f"({v.num_frames / v.fps:.1f} s)"
    )
    if out is not None:
        print(f"wrote {v.save(out)}")


def transcode(
    video: Pos[Path],
    output: Pos[Path],
    start: int = 0,
    stop: int | None = None,
    stride: int = 1,
    fps: float | None = None,
    crf: int = 20,
) -> None:
    """Re-encode a selection of a video (file, image folder or image) as H.264 mp4.

    Args:
        video: Source video file, image folder or image.
        output: The mp4 to write.
        start: First source frame to take.
        stop: Source frame to stop before (default: the end).
        stride: Take every stride-th frame.
        fps: Image folders: their frame rate (default 30). Video files: a target rate (sets the stride).
        crf: x264 quality (lower is better; 18-28 is usual).
    """
    from tqdm import tqdm

    from monocap.video import iter_frames, open_video, write_video

    v = open_video(video, start=start, stop=stop, stride=stride, fps=fps)
    frames = tqdm(iter_frames(v), total=v.num_frames, desc="transcode", unit="frame", disable=None)
    n = write_video(output, frames, v.fps, crf=crf)
    print(f"wrote {output}: {n} frames at {v.fps:.3f} fps")


def bench_body(
    body_model: Literal["anny", "smpl", "smplx"] = "anny",
    model_path: Path | None = None,
    batches: tuple[int, ...] = (1, 256),
    repeats: int = 5,
) -> None:
    """Time body-model forward passes and print JSON: per batch size, fast path (joints + keypoints) and full
    mesh, without and with gradient (forward + backward w.r.t. pose and shape).

    Args:
        body_model: Which body model.
        model_path: SMPL or SMPL-X model file or folder (required for smpl, smplx).
        batches: Batch sizes to time.
        repeats: Timed repeats per case (the median is reported, after one warm-up run).
    """
    import dataclasses

    import torch

    from monocap.body import load_body_model
    from monocap.body.bench import benchmark_body

    model = load_body_model(body_model, model_path)
    rows = [dataclasses.asdict(t) for t in benchmark_body(model, tuple(batches), repeats)]
    for row in rows:
        row["milliseconds"] = round(row["milliseconds"], 2)
    print(json.dumps({"body_model": model.name, "threads": torch.get_num_threads(), "timings": rows}, indent=2))


def synth(
    suite: SynthSuite = "smoke",
    seed: int = 0,
    out: Path = Path("out/synth"),
    only: tuple[str, ...] = (),
    frames: int | None = None,
    jobs: int = 2,
    motions: Path | None = None,
    bvh_scale: float | None = None,
    png: bool = False,
) -> None:
    """Render a synthetic suite with complete ground truth (see the README's "Synthetic benchmark").

    Writes OUT/SUITE/SEQUENCE/ for each sequence, OUT/SUITE/suite.json and OUT/SUITE/contact_sheet.png.

    Args:
        suite: smoke (2 tiny sequences), static, moving or occlusion (6 sequences of 150 frames, 640x480),
            distant (4 sequences with small, far people), crowd (4 sequences with 2-4 people).
        seed: Seed; the same seed gives the same suite.
        out: Output folder.
        only: Render only the sequences with these names.
        frames: Override the number of frames per sequence (shorter runs for a look).
        jobs: Sequences rendered at once, each in its own process (use the number of cores).
        motions: A folder of BVH clips: render each usable clip as a sequence laid out like --suite (static,
            moving or occlusion) instead of the built-in suite; unusable clips are skipped with the reason.
        bvh_scale: With --motions: metres per BVH unit (default: detected from the skeleton's leg length).
        png: Also save every frame as a PNG (frames/000000.png, ...), lossless beside frames.mp4.
    """
    import dataclasses

    from monocap.synth.suites import render_suite, specs_from_motions, suite_specs

    if motions is not None:
        try:
            specs = specs_from_motions(
                motions, suite, seed, bvh_scale=bvh_scale, report=lambda m: print(m, file=sys.stderr)
            )
        except ValueError as err:
            raise MonocapError(str(err)) from err
        if frames is not None:
            specs = [dataclasses.replace(s, frames=min(frames, s.frames)) for s in specs]
            frames = None
        suite_name = f"{suite}_{motions.name}"
    else:
        specs = suite_specs(suite, seed)
        suite_name = suite
    if only:
        unknown = set(only) - {s.name for s in specs}
        if unknown:
            raise MonocapError(f"no sequence {sorted(unknown)} in suite {suite}; it has {[s.name for s in specs]}")
        specs = [s for s in specs if s.name in only]
    if frames is not None:
        if frames < 2:
            raise MonocapError("--frames must be at least 2")
        specs = [dataclasses.replace(s, frames=frames) for s in specs]
    if jobs < 1:
        raise MonocapError("--jobs must be at least 1")
    if png:
        specs = [dataclasses.replace(s, save_png=True) for s in specs]
    report = render_suite(suite_name, seed, out, specs, jobs=jobs)
    print(
        f"wrote {len(report['sequences'])} sequences ({report['frames']} frames) to {out / suite_name} "
        f"in {report['seconds']:.1f} s ({report['frames_per_second']:.1f} frames/s); "
        f"contact sheet {out / suite_name / 'contact_sheet.png'}"
    )


def detect(
    video: Pos[Path],
    out: Path = Path("out/detect"),
    start: int = 0,
    stop: int | None = None,
    stride: int = 1,
    fps: float | None = None,
    people: str = "main",
    no_masks: bool = False,
    openpose: bool = False,
) -> None:
    """Detect every person's 2D keypoints (coco23) and mask per frame, each with a track id.

    Writes OUT/tracks.npz + OUT/tracks.json (every person) and OUT/detections.npz + OUT/detections.json (the
    chosen person: what `monocap fit` reads; see the README), and with --openpose also
    OUT/openpose/*_keypoints.json. Frames where a person is not seen keep confidence 0.

    Args:
        video: Video file, image folder or image.
        out: Output folder.
        start: First source frame to take.
        stop: Source frame to stop before (default: the end).
        stride: Take every stride-th frame.
        fps: Image folders: their frame rate (default 30). Video files: a target rate (sets the stride).
        people: Whose detections.npz to write: main (the main subject, see the README), all (every person in
            tracks.npz, the main subject in detections.npz) or a track id (`monocap tracks` lists them).
        no_masks: Do not keep person masks.
        openpose: Also write OpenPose BODY_25 JSON files (of the chosen person).
    """
    from monocap.detect.interop import write_openpose
    from monocap.detect.people import PeopleConfig, detect_people, person_id
    from monocap.video import open_video

    if people != "all":
        person_id_check(people)
    v = open_video(video, start=start, stop=stop, stride=stride, fps=fps)
    t0 = time.perf_counter()
    found_people = detect_people(v, PeopleConfig(masks=not no_masks))
    seconds = time.perf_counter() - t0
    chosen = person_id(found_people, "main" if people == "all" else people)
    found_people.save(out / "tracks")
    det = found_people.person(chosen)
    path = det.save(out / "detections")
    found = int((det.keypoints[..., 2] > 0).any(axis=1).sum())
    print(
        f"found {len(found_people.track_ids)} people in {det.num_frames} frames "
        f"({det.num_frames / seconds:.1f} frames/s)"
    )
    print(_tracks_table(found_people))
    print(f"wrote {out / 'tracks.npz'}; {path}: person {chosen} in {found} of {det.num_frames} frames")
    if openpose:
        files = write_openpose(det, out / "openpose")
        print(f"wrote {len(files)} OpenPose files to {out / 'openpose'}")


def person_id_check(person: str) -> None:
    """``main`` or a non-negative integer; else a MonocapError naming the choices."""
    if person != "main" and not person.isdigit():
        raise MonocapError(f"--people/--person must be main, all or a track id (a number), got {person!r}")


def _tracks_table(tracks) -> str:
    """The people found, one line each: id, frames seen, first and last frame, mean height, main score."""
    lines = [f"{'id':>4} {'frames':>7} {'seen':>11} {'height px':>10} {'main score':>11}"]
    for row in tracks.summary():
        seen = f"{row['first']}-{row['last']}" if row["frames"] else "-"
        mark = "  <- main subject" if row["main"] else ""
        lines.append(
            f"{row['id']:>4} {row['frames']:>7} {seen:>11} {row['mean_height_px']:>10.1f} "
            f"{row['main_score']:>11.4f}{mark}"
        )
    return "\n".join(lines)


def tracks(source: Pos[Path], fps: float | None = None) -> None:
    """List the people in a video, or in a folder `monocap detect` or `monocap run` wrote (its tracks.npz): id,
    frames seen, first and last frame, mean box height and the main-subject score; pick one with
    `--person ID` (run) or `--people ID` (detect).

    Args:
        source: A video file, image folder or image (detected now, nothing written), or an output folder.
        fps: Image folders: their frame rate (default 30).
    """
    from monocap.types import Tracks

    if source.is_dir() and (source / "tracks.npz").is_file():
        found = Tracks.load(source / "tracks")
    else:
        from monocap.detect.people import detect_people
        from monocap.video import open_video

        found = detect_people(open_video(source, fps=fps))
    print(f"{len(found.track_ids)} people in {found.num_frames} frames")
    print(_tracks_table(found))


def import_keypoints(
    source: Pos[Path],
    format: Literal["openpose", "coco"],
    out: Path = Path("out/detections"),
    fps: float = 30.0,
    image_size: tuple[int, int] | None = None,
    video: Path | None = None,
) -> None:
    """Read another detector's keypoints (an OpenPose BODY_25 JSON folder or a COCO keypoint JSON file) as a
    monocap Detections record (OUT.npz + OUT.json), following one person.

    Args:
        source: OpenPose folder of *_keypoints.json, or a COCO JSON file.
        format: openpose or coco.
        out: Output record path (without extension).
        fps: Frame rate of the frames.
        image_size: Width and height of the frames (else taken from --video, or from a COCO dataset file).
        video: The video the keypoints belong to (gives the image size and frame rate).
    """
    from monocap.detect.interop import read_coco, read_openpose
    from monocap.video import open_video

    if video is not None:
        v = open_video(video)
        image_size, fps = image_size or v.image_size, v.fps
    if format == "openpose":
        if image_size is None:
            raise MonocapError("--image-size W H (or --video) is required for OpenPose files")
        det = read_openpose(source, image_size, fps)
    else:
        det = read_coco(source, fps, image_size)
    print(f"wrote {det.save(out)}: {det.num_frames} frames")


def export_openpose(detections: Pos[Path], out: Path = Path("out/openpose")) -> None:
    """Write a Detections record as OpenPose BODY_25 JSON files (one per frame).

    Args:
        detections: A detections record (.npz with its .json sidecar).
        out: Output folder.
    """
    from monocap.detect.interop import write_openpose
    from monocap.types import Detections

    files = write_openpose(Detections.load(detections), out)
    print(f"wrote {len(files)} files to {out}")


def bench_detect(
    suite: Suite = "static",
    seed: int = 0,
    synth_dir: Path = Path("out/synth"),
    crop_ablation: bool = False,
    speed_video: Path | None = None,
    speed_frames: int = 150,
    people: bool = False,
    no_fit: bool = False,
    true_intrinsics: bool = False,
    no_floor: bool = False,
    out: Path | None = None,
) -> None:
    """Measure 2D detection on a synthetic suite (rendered first if missing) and its speed on a video; prints
    JSON: mean pixel error, PCK@0.1 torso, detected fraction, left/right swap rate and mask IoU, for
    monocap's detector (every person tracked, the main subject scored), MediaPipe's single-person tracker
    alone, and the suite's simulated noisy detections. With --people: the multi-person figures on the crowd
    suite instead (identity switches, fragmentation, MOTA, IDF1, recall, the main-subject choice, speed at
    1280x720).

    Args:
        suite: Synthetic suite to score on.
        seed: Suite seed.
        synth_dir: Where suites are (or get) rendered.
        crop_ablation: Also score MediaPipe without the small-person crop.
        speed_video: Video for the speed figure (frames/s including decoding; default: the packaged sample).
        speed_frames: Frames of it to time (0: no speed figure).
        people: The multi-person benchmark on the crowd suite (--suite is not used), with each person's fit
            (MPJPE, PA-MPJPE against their ground truth).
        no_fit: With --people: leave the fits out (detection and tracking only).
        true_intrinsics: With --people: fit with each sequence's true intrinsics instead of guessing them.
        no_floor: With --people: fit each person alone, without the floor everyone shares (an ablation).
        out: Also write the JSON report to this file.
    """
    from monocap.evaluate.detect_bench import benchmark_detection, benchmark_people

    if people:
        report = benchmark_people(seed, synth_dir, fit=not no_fit, true_intrinsics=true_intrinsics, floor=not no_floor)
        _print_json(report, out)
        return
    report = benchmark_detection(suite, seed, synth_dir, crop_ablation, speed_video, speed_frames)
    _print_json(report, out)


def bench_fit(
    suite: Suite = "static",
    seed: int = 0,
    synth_dir: Path = Path("out/synth"),
    sources: tuple[Literal["gt", "noisy", "noisy_flat", "mediapipe", "gt_cue", "mediapipe_slow"], ...] = (
        "gt",
        "noisy",
    ),
    stage_iterations: int | None = None,
    no_lift: bool = False,
    no_depth_cue: bool = False,
    intrinsics: Literal["guessed", "true"] = "guessed",
    pose_prior: Path | None = None,
    no_motion_prior: bool = False,
    stride: int = 1,
    out: Path | None = None,
) -> None:
    """Score the fitter on a synthetic suite: per-frame baseline against temporal fitting, from the suite's
    exact (gt) or simulated-noisy 2D detections, or MediaPipe's; prints JSON with MPJPE, PA-MPJPE, PCK@150 mm,
    AUC (about the hips' midpoint), acceleration error (m/s^2) and frames/s, and each source's share of 2D error
    a temporal filter removes.

    Args:
        suite: Synthetic suite (rendered first if missing).
        seed: Suite seed.
        synth_dir: Where suites are (or get) rendered.
        sources: Which detections to fit: gt (exact), noisy (simulated), noisy_flat (simulated, every
            confidence the same: an ablation), mediapipe (MediaPipe on the rendered frames, detected once and
            kept beside the sequence); to split MediaPipe's error (diagnostics built
            from the ground truth): gt_cue (exact 2D with MediaPipe's 3D keypoints), mediapipe_slow
            (MediaPipe's 2D through an ideal 9-frame temporal filter: only its error constant over 9 frames).
        stage_iterations: L-BFGS iterations per stage, both modes (default: the fitter's own, 30).
        no_lift: Both modes start their limbs from the rest posture, without limb lifting (an ablation).
        no_depth_cue: Ignore MediaPipe's 3D keypoints (the fit's depth cue; an ablation).
        intrinsics: guessed (the default focal length a user's run takes without --intrinsics: the main
            figure) or true (the suite's camera).
        pose_prior: A GMM pose prior file (default: the shipped one; an older one to compare).
        no_motion_prior: The temporal fit without the learned motion prior (an ablation).
        stride: Fit and score every STRIDE-th frame only: the suite's 30 frames/s clips at 30/STRIDE (the motion
            prior then sees them resampled to its rate).
        out: Also write the JSON report to this file.
    """
    from monocap.evaluate.fit_bench import benchmark_fitting

    if stride < 1:
        raise MonocapError(f"--stride must be at least 1, got {stride}")
    report = benchmark_fitting(
        suite, seed, synth_dir, tuple(sources), stage_iterations, not no_lift, not no_depth_cue, intrinsics,
        pose_prior, not no_motion_prior, stride,
    )  # fmt: skip
    _print_json(report, out)


def bench_prior(
    suites: tuple[Suite, ...] = ("static", "occlusion"),
    seed: int = 0,
    synth_dir: Path = Path("out/synth"),
    prior: Path | None = None,
    out: Path | None = None,
) -> None:
    """Score the learned motion prior's denoising: windows of the split's score clips and of the synthetic
    suites' ground-truth motions, corrupted at fixed levels (noise, spikes, dropped joints, occluded spans of up
    to 1 s), restored by interpolation alone, by a Gaussian filter, and by the prior; prints JSON with MPJPE
    (all joints, and the missing ones), root-relative MPJPE, acceleration error, foot skating, and the
    denoiser's frames per second.

    Args:
        suites: Synthetic suites whose ground truth is scored (rendered first if missing).
        seed: Suite seed and corruption seed.
        synth_dir: Where suites are (or get) rendered.
        prior: A motion prior file (default: the shipped one).
        out: Also write the JSON report to this file.
    """
    from monocap.evaluate.prior_bench import benchmark_prior
    from monocap.priors.motion import load_motion_prior

    _print_json(benchmark_prior(load_motion_prior(prior), tuple(suites), seed, synth_dir), out)


def bench_suite(
    suite: Suite = "static",
    seed: int = 0,
    synth_dir: Path = Path("out/synth"),
    stages: tuple[Literal["detect", "fit"], ...] = ("detect", "fit"),
    source: Literal["noisy", "gt"] = "noisy",
    intrinsics: Literal["guessed", "true"] = "guessed",
    camera: Literal["auto", "static", "moving"] = "auto",
    out: Path = Path("out/bench"),
) -> None:
    """Run the pipeline on a synthetic suite (rendered first if missing) and score it: 2D figures for the
    detection stage, 3D and world figures for the fit, the time of each stage; writes OUT/report.md and
    OUT/report.json. Also reachable as `monocap bench --suite NAME`.

    Args:
        suite: Synthetic suite.
        seed: Suite seed.
        synth_dir: Where suites are (or get) rendered.
        stages: detect (MediaPipe on the rendered frames) and/or fit.
        source: Without the detect stage, which of the suite's detections the fit uses.
        intrinsics: guessed (the default focal length a user's run takes without --intrinsics, refined where
            the camera is tracked: the main figure) or true (the suite's camera).
        camera: As `monocap run --camera`: auto (check each clip, track a moving camera), static (assume
            a still camera: the baseline), moving (track every clip).
        out: Report folder.
    """
    from monocap.evaluate.pipeline_bench import benchmark_pipeline

    report = benchmark_pipeline(suite, seed, synth_dir, tuple(stages), source, out, intrinsics, camera)
    print((out / "report.md").read_text())
    print(f"wrote {out / 'report.json'} ({len(report['sequences'])} sequences)")


def bench_raster(repeats: int = 7) -> None:
    """Time the Gaussian rasterizer: forward and forward+backward milliseconds (median of REPEATS after two
    warm-ups) for {20k, 100k} Gaussians x {320x240, 640x480}; prints JSON.

    Args:
        repeats: Timed runs per size.
    """
    from monocap.splat.bench import benchmark_raster

    _print_json(benchmark_raster(repeats=repeats))


def bench_run(
    video: Pos[Annotated[Path | None, tyro.conf.arg(metavar="[VIDEO]")]] = None,
    out: Path = Path("out/bench_run"),
    repeat: int = 3,
    compare: Path | None = None,
    run_args: tuple[str, ...] = (),
) -> None:
    """Time the whole `monocap run` command, each run a fresh process: wall time, every stage's (from its
    timings.json), frames per second, peak memory, start-up and one decoding pass; prints JSON and writes
    OUT/report.json.

    Args:
        video: Video file, image folder or image (default: the packaged sample).
        out: Output folder (the runs' outputs under OUT/this and OUT/compare, then report.json).
        repeat: Runs of each code, alternated.
        compare: Another monocap checkout (its src is run with this interpreter), e.g. an older commit
            checked out with `git worktree add`, timed run for run beside this one.
        run_args: Options passed to each `monocap run`, e.g. --run-args --skip overlay.
    """
    from monocap.evaluate.run_bench import benchmark_run

    if video is None:
        from monocap.paths import sample_video

        video = sample_video()
    _print_json(benchmark_run(video, out, repeat, run_args, compare), out / "report.json")


def bench_batch(
    clips: tuple[Path, ...] = (),
    synth_dir: Path = Path("out/synth"),
    count: int = 6,
    out: Path = Path("out/bench_batch"),
    no_ray: bool = False,
) -> None:
    """Throughput of `monocap batch` on the same clips with 1 and 2 local workers and a local Ray cluster of 2
    workers: frames per second, videos per hour, memory per worker, Ray's overhead; prints JSON and writes
    OUT/report.json. Ray starts servers: run it in a loopback-only network namespace (see the README).

    Args:
        clips: The videos (default: the first COUNT sequences of the synthetic static suite in SYNTH_DIR).
        synth_dir: Where the synthetic suites are (the static suite is rendered there when missing).
        count: How many of the suite's sequences.
        out: Output folder (each setup's batch under it, then report.json).
        no_ray: Leave the Ray setup out.
    """
    from monocap.evaluate.batch_bench import SETUPS, bench_clips, benchmark_batch

    videos = list(clips) or bench_clips(synth_dir, count)
    setups = [s for s in SETUPS if not (no_ray and s[0] == "ray")]
    _print_json(benchmark_batch(videos, out, setups=setups))


def bench_view(run_dir: Pos[Path], repeat: int = 3) -> None:
    """What the report's 3D view costs: the page's size part by part (scripts, body, frames, scene) and the time
    to open it until the view is ready, in headless Chromium (CPU WebGL); prints JSON.

    Args:
        run_dir: A run folder with a report.html (or view.html) holding the 3D view.
        repeat: Loads, each in a fresh browser (the median is reported).
    """
    from monocap.evaluate.view_bench import benchmark_view

    _print_json(benchmark_view(run_dir, repeat))


def bench_fit_speed(frames: int = 300, synth_dir: Path = Path("out/synth"), seed: int = 0) -> None:
    """Time the temporal fit (all stages, temporal terms, windows of 300 frames) of a clip of FRAMES frames,
    detection excluded; prints JSON with seconds, frames/s and peak resident memory.

    Args:
        frames: Length of the clip to fit.
        synth_dir: Where the static suite's first sequence is (or gets) rendered.
        seed: Suite seed.
    """
    from monocap.evaluate.fit_bench import benchmark_fit_speed

    _print_json(benchmark_fit_speed(frames, synth_dir, seed))


def evaluate(pred: Pos[Path], gt: Pos[Path], out: Path | None = None) -> None:
    """Score a motion (a Motion record: motion.npz + motion.json) against a synthetic sequence's ground truth
    (its folder or gt.npz); prints a table and writes JSON with --out. A motion saved with vertices
    (--save-vertices) also gets mask IoU, out-of-mask rate, PVE and PA-PVE. Metrics and units: see the README.

    Args:
        pred: The predicted Motion record.
        gt: A synthetic sequence folder (or its gt.npz).
        out: Also write the metrics as JSON here.
    """
    from monocap.evaluate.motion_eval import evaluate_motion
    from monocap.types import Motion

    motion = Motion.load(pred)
    body = None
    if motion.vertices_cam is not None and motion.body_model == "anny":  # PVE needs the ground truth's mesh
        from monocap.body import load_body_model

        body = load_body_model("anny")
    metrics = evaluate_motion(motion, gt, body)
    width = max(len(k) for k in metrics)
    for key, value in metrics.items():
        print(f"{key:<{width}}  {value:10.3f}")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(metrics, indent=2) + "\n")


def export(
    motion: Pos[Path],
    format: Literal["bvh", "glb", "npz"] = "bvh",
    out: Path | None = None,
    model_path: Path | None = None,
) -> None:
    """Export a Motion record (motion.npz + motion.json): BVH (skeleton animation, centimetres, Y up), GLB
    (skinned, animated mesh, metres, Y up; opens in Blender and three.js) or npz (a copy of the record).

    Args:
        motion: The Motion record (.npz).
        format: bvh, glb or npz.
        out: Output file (default: next to the record, with the format's extension).
        model_path: SMPL / SMPL-X model files, for motions of those models.
    """
    from monocap.body import load_body_model
    from monocap.types import Motion

    record = Motion.load(motion)
    out = out if out is not None else motion.with_suffix(f".{format}")
    if format == "npz":
        written = record.save(out.with_suffix(""))
    else:
        model = load_body_model(record.body_model, model_path)
        if format == "bvh":
            from monocap.export.bvh import export_bvh

            written = export_bvh(record, model, out)
        else:
            from monocap.export.gltf import export_glb

            written = export_glb(record, model, out)
    print(f"wrote {written} ({record.num_frames} frames)")


Output = Literal["overlay", "trajectory", "bvh", "glb", "report"]  # monocap.pipeline.OUTPUTS


BodyName = Literal["anny", "smpl", "smplx"]


def fit(
    detections: Pos[Path],
    out: Path = Path("out/fit"),
    per_frame: bool = False,
    intrinsics: tuple[float, float, float, float] | None = None,
    fov: float | None = None,
    save_vertices: bool = False,
    body_model: BodyName = "anny",
    model_path: Path | None = None,
    prior: Path | None = None,
    no_motion_prior: bool = False,
) -> None:
    """Fit the body model to 2D detections (static camera): writes OUT/motion.npz/.json and OUT/camera.npz/.json.

    Args:
        detections: A Detections record (coco23), e.g. from `monocap detect` or `monocap import-keypoints`.
        out: Output folder.
        per_frame: The per-frame baseline: no temporal terms, no warm start.
        intrinsics: FX FY CX CY in pixels.
        fov: Horizontal field of view in degrees (when --intrinsics is not given).
        save_vertices: Also store the mesh (vertices_cam, faces) in motion.npz.
        body_model: The embedded Anny, or SMPL / SMPL-X from user-supplied files.
        model_path: SMPL or SMPL-X model file or folder (required for smpl, smplx).
        prior: Pose prior: SMPLify's gmm_08.pkl (required for smpl, smplx) or a monocap .npz (default:
            Anny's, trained on the train clips).
        no_motion_prior: Leave the learned motion prior out of the temporal fit (an ablation).
    """
    from monocap.pipeline import BodyChoice, FitOptions, fit_detections_with, process_age
    from monocap.types import Detections

    start_up, t0 = process_age(), time.perf_counter()
    record = Detections.load(detections)
    model, pose_prior = BodyChoice(body_model, model_path, prior).load()
    t1 = time.perf_counter()
    options = FitOptions(per_frame, intrinsics, fov, save_vertices, not no_motion_prior)
    motion, camera = fit_detections_with(record, options, model, pose_prior)
    path = motion.save(out / "motion")
    camera.save(out / "camera")
    t2 = time.perf_counter()
    mode = "per-frame" if per_frame else "temporal"
    up = "" if start_up is None else f"start-up {start_up:.2f} s, "
    print(f"wrote {path} and {out / 'camera.npz'}: {motion.num_frames} frames, {mode} fit in {t2 - t1:.1f} s "
          f"({up}body model and priors {t1 - t0:.2f} s)")  # fmt: skip


@dataclass(frozen=True)
class RunFlags:
    """The options of a run (`monocap run`, `monocap batch`)."""

    per_frame: bool = False
    """The per-frame baseline: no temporal terms, no warm start."""
    intrinsics: tuple[float, float, float, float] | None = None
    """FX FY CX CY in pixels."""
    fov: float | None = None
    """Horizontal field of view in degrees (when --intrinsics is not given)."""
    save_vertices: bool = False
    """Also store the mesh (vertices_cam, faces) in motion.npz."""
    fps: float | None = None
    """Image folders: their frame rate (default 30). Video files: a target rate."""
    overlay: Literal["mesh", "skeleton"] = "mesh"
    """Draw the fitted mesh or the fitted skeleton in overlay.mp4."""
    no_keypoints: bool = False
    """Do not draw the detected keypoints in overlay.mp4."""
    skip: tuple[Output, ...] = ()
    """Outputs not to write (overlay, trajectory, bvh, glb, report)."""
    gt: Path | None = None
    """A synthetic sequence folder: score the motion against it (in the report and metrics.json)."""
    body_model: BodyName = "anny"
    """The embedded Anny, or SMPL / SMPL-X from user-supplied files (no motion.glb: their skinning rig is not
    exported)."""
    model_path: Path | None = None
    """SMPL or SMPL-X model file or folder (required for smpl, smplx)."""
    prior: Path | None = None
    """Pose prior: SMPLify's gmm_08.pkl (required for smpl, smplx) or a monocap .npz."""
    camera: Literal["auto", "static", "moving"] = "auto"
    """auto: check whether the camera stands still (the background, the person masked out), record the
    decision (camera_check.json) and track a moving camera (camera_track.json) so that the person's motion and
    the camera's path share one world frame; static: skip the check, fit a still camera; moving: skip the
    check, track the camera."""
    no_motion_prior: bool = False
    """Leave the learned motion prior out of the temporal fit (an ablation)."""
    refine: bool = False
    """Then refine the fit by the video's own pixels (002, `monocap refine` on OUT; static cameras)."""
    depth: Path | None = None
    """With --refine: a folder of depth maps for the scene (see `monocap refine --depth`)."""
    reconstruct: bool = False
    """Then reconstruct scene and avatar online (001, `monocap reconstruct` on OUT into OUT/reconstruct; moving
    cameras; 320x240, 001's settings)."""
    person: str = "main"
    """Whom to fit: main (the main subject: size, time in view, centrality, motion; see the README), a track id
    (`monocap tracks` lists them), or all (every person: OUT/people/ID/motion.npz, detections and motion.bvh
    each, all in the main subject's world; the overlay, motion.glb and the report show everyone; the
    top-level motion is the main subject's)."""

    def config(self):
        """The :class:`monocap.pipeline.RunConfig` these flags ask for."""
        from monocap.pipeline import BodyChoice, FitOptions, RunConfig

        refine_options = None
        if self.refine:
            from monocap.refine.run import RefineOptions

            refine_options = RefineOptions(depth=self.depth, save_vertices=self.save_vertices)
        elif self.depth is not None:
            raise MonocapError("--depth is used by the refinement: give --refine too")
        return RunConfig(
            fit=FitOptions(self.per_frame, self.intrinsics, self.fov, self.save_vertices, not self.no_motion_prior),
            body=BodyChoice(self.body_model, self.model_path, self.prior),
            fps=self.fps,
            overlay=self.overlay,
            draw_keypoints=not self.no_keypoints,
            skip=frozenset(self.skip),
            gt=self.gt,
            camera=self.camera,
            refine=refine_options,
            reconstruct=_reconstruct_options() if self.reconstruct else None,
            person=self.person,
        )


def _reconstruct_options():
    from monocap.online.run import ReconstructOptions

    return ReconstructOptions()


Flags = Annotated[RunFlags, tyro.conf.OmitArgPrefixes]
DEFAULT_FLAGS = RunFlags()


def run(video: Pos[Path], out: Path = Path("out/run"), resume: bool = False, run: Flags = DEFAULT_FLAGS) -> None:
    """Detect, fit and export: VIDEO (a file, image folder or one image) -> OUT/ detections, motion, camera
    (records; camera_tum.txt), overlay.mp4 (the fit drawn over the video), trajectory.png (world path from the
    side and above, with a moving camera's), motion.bvh, motion.glb (with the camera) and report.html (plots,
    time per stage; metrics with --gt).

    Args:
        video: Video file, folder of images, or one image.
        out: Output folder.
        resume: Take the stages that an earlier run of this input with these options finished in OUT, and
            whose outputs are whole (run_state.json), as done; redo the rest.
        run: The run's options.
    """
    from monocap.pipeline import run_video

    _print_stages(run_video(video, out, run.config(), resume=resume))


def batch(
    inputs: Pos[tuple[Path, ...]],
    out: Path = Path("out/batch"),
    workers: int = 1,
    engine: Literal["local", "ray"] = "local",
    address: str | None = None,
    retries: int = 1,
    threads: int | None = None,
    memory_gb: float = 2.0,
    force: bool = False,
    run: Flags = DEFAULT_FLAGS,
) -> None:
    """Run many inputs as `monocap run` would, each into OUT/NAME/, locally or on a Ray cluster: resumable
    (finished inputs are skipped, interrupted ones resumed), one failure never stops the rest; OUT/batch.json
    and OUT/batch.html say what became of each. Exits non-zero when any input failed.

    Args:
        inputs: Video files, image folders, folders of them (searched recursively) or text files listing paths.
        out: Output folder (one folder per input, named from its path; batch.json, batch.html).
        workers: Inputs run at a time (local worker processes; the size of a local Ray cluster).
        engine: local: a pool of processes on this machine; ray: Ray tasks (pip install 'monocap[ray]').
        address: A running Ray cluster to use (auto, HOST:PORT or ray://HOST:PORT); none starts a local one.
        retries: Attempts more for an input whose worker dies (killed, out of memory).
        threads: CPU threads per input (default: this machine's CPUs over the workers; Ray's CPU request).
        memory_gb: Memory requested per Ray task, in GB.
        force: Redo inputs that finished before, too.
        run: The options of every run (as `monocap run`'s).
    """
    from monocap.batch import BatchOptions, run_batch

    options = BatchOptions(engine, workers, retries, threads, address, memory_gb, force)
    result = run_batch(inputs, out, run.config(), options)
    summary = json.loads(result.record.read_text())["summary"]
    print(f"{summary['inputs']} inputs: {summary['done']} done, {summary['skipped']} skipped, "
          f"{summary['failed']} failed in {result.seconds:.1f} s -> {result.record}, {result.page}")  # fmt: skip
    if result.failed:
        names = ", ".join(r.name for r in result.failed)
        raise MonocapError(f"{len(result.failed)} of {len(result.results)} inputs failed ({names}): see {result.page}")


def view(run_dir: Pos[Path]) -> None:
    """Write or refresh the 3D view of a run folder (`monocap run`'s or `monocap refine`'s OUT) in its
    report.html (view.html when it has no report), and print the page's path: the animated body, skeleton,
    camera path and frustum, ground and Gaussian scene beside the video's frames; self-contained, offline.

    Args:
        run_dir: The run's output folder.
    """
    from monocap.export.view import refresh_view
    from monocap.types import Motion

    def body():  # only when motion.glb will not do (missing, older than the motion, or a long clip)
        from monocap.body import load_body_model

        name = Motion.load(run_dir / "motion").body_model
        return load_body_model(name) if name == "anny" else None

    print(refresh_view(run_dir, body))


def track_camera(
    video: Pos[Path],
    out: Path = Path("out/track"),
    intrinsics: tuple[float, float, float, float] | None = None,
    fov: float | None = None,
    detections: Path | None = None,
    fps: float | None = None,
) -> None:
    """Track a moving camera alone: VIDEO -> OUT/ camera.npz/.json and camera_tum.txt (a pose per frame, world =
    the first tracked frame's camera, translations in the tracker's unit: `monocap run` gives them metres from
    the person), camera_track.json (its figures, with the frames a break left untracked), and the detections it
    masked the person with.

    Args:
        video: Video file, folder of images, or one image.
        out: Output folder.
        intrinsics: FX FY CX CY in pixels (held; without it the focal length is estimated).
        fov: Horizontal field of view in degrees (held), when --intrinsics is not given.
        detections: A Detections record of the same frames (skips detection).
        fps: Image folders: their frame rate (default 30). Video files: a target rate.
    """
    from monocap.pipeline import FitOptions, track_video

    t0 = time.perf_counter()
    track = track_video(video, out, FitOptions(intrinsics=intrinsics, fov=fov), detections, fps)
    print(f"{track.describe()}; {time.perf_counter() - t0:.1f} s")
    print(f"wrote {out / 'camera.npz'}, {out / 'camera_tum.txt'} and {out / 'camera_track.json'}")


def bench_camera(
    suite: Suite = "moving",
    seed: int = 0,
    synth_dir: Path = Path("out/synth"),
    source: Literal["noisy", "gt", "mediapipe"] = "noisy",
    intrinsics: Literal["guessed", "true"] = "guessed",
    no_colmap: bool = False,
    colmap_stride: int = 3,
    gap: tuple[int, int] | None = None,
    gap_kind: Literal["blur", "blank", "motion"] = "blur",
    out: Path = Path("out/bench_camera"),
) -> None:
    """Score camera tracking on a synthetic suite (rendered first if missing): monocap's tracker (ATE with a
    similarity and with its own metric scale from the person, RPE, focal length error, frames registered,
    time) beside COLMAP's (pycolmap, default settings); writes OUT/report.md and OUT/report.json.

    Args:
        suite: Synthetic suite.
        seed: Suite seed.
        synth_dir: Where suites are (or get) rendered.
        source: The detections that mask the person (and that the fit, which gives the metric scale, uses).
        intrinsics: guessed (the default focal length, refined by the tracker: the main figure) or true (held).
        no_colmap: Skip COLMAP.
        colmap_stride: COLMAP gets every COLMAP_STRIDE-th frame (on every frame it takes over 15 minutes a clip).
        gap: START LENGTH: break those frames of every clip before tracking it (a copy under OUT/broken), to
            measure tracking through a break.
        gap_kind: How the gap's frames are broken: blur (a defocus), blank (uniform grey) or motion (a
            whip-pan's smear).
        out: Report folder.
    """
    from monocap.evaluate.camera_bench import benchmark_camera, write_camera_report

    report = benchmark_camera(
        suite, seed, synth_dir, source, intrinsics, not no_colmap, colmap_stride, gap, gap_kind, out
    )
    print(write_camera_report(report, out).read_text())
    print(f"wrote {out / 'report.json'}")


def refine(
    run_dir: Pos[Path],
    out: Path | None = None,
    depth: Path | None = None,
    steps: int | None = None,
    no_prior: bool = False,
    no_merge: bool = False,
    no_perturb: bool = False,
    no_calibrate: bool = False,
    no_scene: bool = False,
    save_vertices: bool = False,
) -> None:
    """Refine a static-camera run by its own pixels (002): RUN_DIR (what `monocap run` wrote) -> OUT/ motion
    (refined; the fit kept as motion_fit), background.png, scene_depth.npz, scene.ply, human.ply, refine.json,
    refine_sheet.png, overlay.mp4 and report.html with a before/after section.

    Args:
        run_dir: The output folder of `monocap run` (video, detections with masks, motion, camera).
        out: Output folder (default: RUN_DIR itself).
        depth: Folder of depth maps (16-bit PNG in millimetres, or .npy/.npz in metres; one for the clip or one
            per frame), calibrated to the motion; default: depth from the ground plane and the person's motion.
        steps: Updates per frame (passes over the clip; default 8).
        no_prior: Without the motion prior's guidance (L_ref).
        no_merge: Sum the appearance and prior gradients instead of merging them by occlusion.
        no_perturb: Plain mode estimation of the background (no semantic perturbation).
        no_calibrate: Use --depth as it is (no polyline calibration).
        no_scene: Without scene radiance: the body alone, scored inside the person mask.
        save_vertices: Store the meshes (vertices_cam, faces) in motion.npz and motion_fit.npz.
    """
    from dataclasses import replace

    from monocap.refine.optimize import RefineConfig
    from monocap.refine.run import RefineOptions, refine_run

    config = RefineConfig()
    config = replace(config, prior=not no_prior, merge=not no_merge, calibrate=not no_calibrate, scene=not no_scene,
                     mode=replace(config.mode, perturb=not no_perturb))  # fmt: skip
    if steps is not None:
        if steps < 1:
            raise MonocapError(f"--steps must be at least 1, got {steps}")
        config = replace(config, epochs=steps)
    record = refine_run(run_dir, out, RefineOptions(config, depth, save_vertices))
    where = out or run_dir
    print(f"refined {record['frames']} frames in {record['seconds']['total']:.1f} s; IoU with the person mask "
          f"{record['mask_iou_fit']} (fit) -> {record['mask_iou_refined']} (refined); wrote {where}")  # fmt: skip
    for note in record["notes"]:
        print(f"  {note}")


def _size(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise MonocapError(f"--size must be WIDTHxHEIGHT (e.g. 320x240), got {text!r}")
    return int(parts[0]), int(parts[1])


@dataclass(frozen=True)
class ReconstructFlags:
    """The online reconstruction's settings (001's where left out)."""

    track_iters: int | None = None
    """Tracking steps per frame (001: 100)."""
    map_iters: int | None = None
    """Mapping steps per new keyframe (default 40)."""
    final_epochs: int | None = None
    """Passes over every keyframe in the final refinement (001: 100)."""
    pretrain_iters: int | None = None
    """Pretraining steps of the deformation network (001: 5000)."""
    replicas: int | None = None
    """Avatar Gaussians per body-model vertex (001: 3 to 5; default 3)."""
    concurrency: Literal["none", "threads", "processes"] = "none"
    """Mapping beside tracking (001's design), synchronised every 20 mapping steps: in a second thread, or in a
    second process (one PyTorch thread each); none: one thread, each keyframe mapped before the next frame is
    tracked."""

    def config(self, ablate: tuple[str, ...] = ()):
        """The :class:`monocap.online.system.ReconstructConfig` these flags ask for."""
        from dataclasses import replace

        from monocap.online.system import ReconstructConfig

        config = ReconstructConfig(ablate=tuple(ablate), concurrency=self.concurrency)
        for name in ("track_iters", "map_iters", "final_epochs", "pretrain_iters"):
            value = getattr(self, name)
            if value is not None:
                if value < 0:
                    raise MonocapError(f"--{name.replace('_', '-')} must be >= 0, got {value}")
                config = replace(config, **{name: value})
        if self.replicas is not None:
            if self.replicas < 1:
                raise MonocapError(f"--replicas must be at least 1, got {self.replicas}")
            config = replace(config, avatar=replace(config.avatar, replicas=self.replicas))
        return config


RecFlags = Annotated[ReconstructFlags, tyro.conf.OmitArgPrefixes]
DEFAULT_REC_FLAGS = ReconstructFlags()


def reconstruct(
    video: Pos[Path],
    out: Path = Path("out/reconstruct"),
    intrinsics: tuple[float, float, float, float] | None = None,
    fov: float | None = None,
    size: str | None = "320x240",
    no_final_refine: bool = False,
    ablate: tuple[str, ...] = (),
    settings: RecFlags = DEFAULT_REC_FLAGS,
) -> None:
    """Reconstruct scene and person online from a moving camera (001): VIDEO (or a `monocap run` folder) ->
    OUT/ camera.npz/.json, camera_tum.txt, motion.npz/.json (world frame), scene.ply, avatar.ply, avatar_net.pt,
    render.mp4, keyframes.json, reconstruct.json (PSNR/SSIM per frame; held-out means).

    Args:
        video: A video (file, image folder) run first through `monocap run --camera moving` into OUT/run, or
            the output folder of a `monocap run` with a moving camera.
        out: Output folder.
        intrinsics: FX FY CX CY in pixels of the video (when VIDEO is a video).
        fov: Horizontal field of view in degrees (when VIDEO is a video and --intrinsics is not given).
        size: Working size WIDTHxHEIGHT (the video's intrinsics scaled to it); "full" for the video's own.
        no_final_refine: Skip the final refinement over every keyframe.
        ablate: Ablations: human_masked, no_ao, no_deform, no_pose, no_time, no_pretrain, floor_depth, no_disp.
        settings: The reconstruction's settings.
    """
    from dataclasses import replace

    from monocap.online.run import ReconstructOptions, reconstruct_run

    config = settings.config(ablate)
    if no_final_refine:
        config = replace(config, final_epochs=0)
    options = ReconstructOptions(config, None if size == "full" else _size(size))
    run_dir = Path(video)
    if not (run_dir.is_dir() and (run_dir / "motion.json").is_file()):
        from monocap.pipeline import FitOptions, RunConfig, run_video

        if not run_dir.exists():
            raise MonocapError(f"{video}: no such file or folder")
        run_dir = Path(out) / "run"
        print(f"running monocap run --camera moving on {video} into {run_dir}")
        skip = frozenset({"overlay", "trajectory", "bvh", "glb", "report"})
        fit = FitOptions(intrinsics=intrinsics, fov=fov)
        run_video(Path(video), run_dir, RunConfig(fit, camera="moving", skip=skip))
    elif intrinsics is not None or fov is not None:
        raise MonocapError("--intrinsics / --fov apply to a video; a run folder keeps its own camera")
    record = reconstruct_run(run_dir, Path(out), options)
    s = record["seconds"]
    w, h = record["size"]
    print(f"reconstructed {record['frames']} frames at {w}x{h} in {s['total']:.0f} s (online "
          f"{record['online_frames_per_second']:.3f} frames/s); {len(record['keyframes'])} keyframes; held-out PSNR "
          f"{record['psnr']} dB (human {record['psnr_human']}), SSIM {record['ssim']}; wrote {out}")  # fmt: skip


def bench_reconstruct(
    suite: Literal["moving"] = "moving",
    seed: int = 0,
    synth_dir: Path = Path("out/synth"),
    out: Path = Path("out/bench_reconstruct"),
    size: str = "320x240",
    frames: int = 40,
    sequences: tuple[str, ...] = (),
    ablations: tuple[str, ...] = (),
    no_colmap: bool = False,
    colmap_stride: int = 1,
    settings: RecFlags = DEFAULT_REC_FLAGS,
) -> None:
    """Score the online reconstruction (001) on a synthetic moving-camera suite against the moving-camera pipeline
    and pycolmap: ATE, PA-MPJPE, MPJPE, MVE, jitter, W-/WA-MPJPE, held-out PSNR/SSIM; prints the table, writes
    OUT/report.json and report.md.

    Args:
        suite: The suite (rendered at --size and --frames into SYNTH_DIR/SUITE_WxH_Nf).
        seed: Suite seed.
        synth_dir: Where the suite is rendered.
        out: Output folder (every run and reconstruction kept).
        size: Working and rendering size WIDTHxHEIGHT.
        frames: Frames per sequence.
        sequences: Only these sequences (default: all).
        ablations: Also these ablations (human_masked, no_ao, no_deform, no_pose, no_time, no_pretrain,
            floor_depth, no_disp).
        no_colmap: Skip pycolmap.
        colmap_stride: Give pycolmap every N-th frame (1: all; short clips need them all).
        settings: The reconstruction's settings.
    """
    from monocap.evaluate.reconstruct_bench import benchmark_reconstruct, write_reconstruct_report
    from monocap.online.system import ABLATIONS

    bad = [a for a in ablations if a not in ABLATIONS]
    if bad:
        raise MonocapError(f"unknown ablations {bad}; choose from {', '.join(ABLATIONS)}")
    config = settings.config()
    report = benchmark_reconstruct(suite, seed, synth_dir, out, _size(size), frames, tuple(sequences),
                                   tuple(ablations), config, not no_colmap, colmap_stride)  # fmt: skip
    print(write_reconstruct_report(report, out).read_text())


def bench_refine(
    suite: Literal["occlusion", "static", "smoke"] = "occlusion",
    seed: int = 0,
    synth_dir: Path = Path("out/synth"),
    variants: tuple[str, ...] = ("full",),
    frames: int | None = None,
    intrinsics: Literal["guessed", "true"] = "guessed",
    steps: int | None = None,
    sequences: tuple[str, ...] | None = None,
    start: Literal["fit", "truth"] = "fit",
    out: Path = Path("out/bench_refine"),
) -> None:
    """Score the refinement (002) against the fit it starts from on a synthetic suite: IoU, OMR, MPJPE,
    PA-MPJPE, GMPJPE, Skat, Acc, Dist per sequence and mean, and the ablations; writes OUT/report.md/.json.

    Args:
        suite: Synthetic suite (its static-camera sequences).
        seed: Suite seed.
        synth_dir: Where suites are (or get) rendered.
        variants: full, no_scene, no_prior, no_merge, no_perturb, depth_calibrated, depth_uncalibrated.
        frames: Only each sequence's first FRAMES frames (default: all).
        intrinsics: guessed (a user's default focal length: the main figure) or true.
        steps: Updates per frame (default 8).
        sequences: Only these sequences (names).
        start: fit (the temporal fit, the benchmark) or truth (a diagnostic: start from the true motion in the
            true camera, to see how far the method's objective pulls a correct motion).
        out: Report folder.
    """
    from dataclasses import replace

    from monocap.evaluate.refine_bench import benchmark_refine, write_refine_report
    from monocap.refine.optimize import RefineConfig

    config = RefineConfig() if steps is None else replace(RefineConfig(), epochs=steps)
    report = benchmark_refine(suite, seed, synth_dir, variants, frames, intrinsics, config, sequences, start)
    print(write_refine_report(report, out).read_text())
    print(f"wrote {out / 'report.json'}")


def _print_stages(result) -> None:
    for note in result.notes:
        print(f"  {note}")
    for name, r in result.stages.items():
        done = "  (done before)" if r.reused else ""
        print(f"  {name:<12} {r.seconds:6.1f} s  -> {r.path}{done}")


def demo(
    video: Pos[Annotated[Path | None, tyro.conf.arg(metavar="[VIDEO]")]] = None, out: Path = Path("out/demo")
) -> None:
    """`monocap run` with every output on a video (default: the sample video shipped with monocap), then a
    summary of what was done and what else monocap does.

    Args:
        video: Video file, image folder or image (default: the packaged sample, a tai chi clip).
        out: Output folder.
    """
    if video is None:
        from monocap.paths import sample_video

        video = sample_video()
    from monocap.pipeline import run_video

    t0 = time.perf_counter()
    result = run_video(video, out)
    print(f"monocap demo on {video}: {time.perf_counter() - t0:.1f} s")
    _print_stages(result)
    print("  also: `monocap refine OUT` refines a still camera's fit by the video's pixels (002); "
          "`monocap reconstruct VIDEO` reconstructs a moving camera's scene and person online (001); "
          "`monocap run --person all` fits everyone")  # fmt: skip


def train_prior(
    components: int = 8,
    seed: int = 0,
    clips: tuple[Path, ...] = TRAIN_DIRS,
    out: Path | None = None,
    motion: bool = False,
    steps: int = 6000,
    minutes: float = 30.0,
    ridge: float | None = 0.03,
) -> None:
    """Train a prior on the train clips of the written split (never the score clips), retargeted to Anny's
    fitting skeleton at 30 fps: the Gaussian-mixture pose prior (with the clips' mirror images and the
    covariance ridge chosen by leaving out one CMU subject's train clips at a time), or with --motion the
    learned motion prior (monocap.priors.motion). Saved by default where the fitter loads it
    (monocap/data/priors/anny_gmm8.npz, anny_motion.pt). The train clips are development data: they are in a
    clone and beside it, not in the installed package.

    Args:
        components: Mixture components (the pose prior).
        seed: Seed (k-means++ initialisation; the motion prior's weights, windows and corruption).
        clips: Folders of the train clips, searched in order (default: a clone's data/mocap/train and
            ../shared/data/mocap/cmu_cc, relative to the current folder).
        out: Output file (default: the prior the fitter loads).
        motion: Train the motion prior instead of the pose prior.
        steps: Motion prior: optimisation steps.
        minutes: Motion prior: stop early when this much time is spent.
        ridge: Pose prior: the covariance ridge (the shipped prior's, 0.03: the better fits on the seed-1
            suites; held-out subjects' likelihood prefers 0.1); None chooses it by that likelihood.
    """
    print(f"train clips: the split's train list, looked for in {', '.join(str(c) for c in clips)}")
    if motion:
        from monocap.paths import packaged
        from monocap.priors.motion import MotionTrainConfig, train_motion_prior

        prior = train_motion_prior(MotionTrainConfig(seed=seed, steps=steps, minutes=minutes), tuple(clips))
        path = prior.save(out or packaged("priors") / "anny_motion.pt")
        last = prior.info["history"][-1]
        print(
            f"wrote {path}: {prior.info['parameters']} parameters, {prior.info['steps']} steps in "
            f"{prior.info['seconds']:.0f} s; train loss {last['train_loss']}, validation loss {last['val_loss']}"
        )
        return
    from monocap.priors.gmm import default_prior_path, train_pose_prior

    prior, n, scores = train_pose_prior(k=components, seed=seed, ridge=ridge, clips_dirs=tuple(clips))
    for ridge, score in scores.items():
        print(f"ridge {ridge:g}: held-out log-likelihood {score:.1f} per pose (leave one subject's clips out)")
    path = prior.save(out or default_prior_path("anny"))
    print(f"wrote {path}: {components} components over {prior.dim} dims from {n} poses ({prior.source})")


Command = Callable[..., None]
COMMANDS: dict[str, Command | dict[str, Command]] = {
    "demo": demo,
    "video-info": video_info,
    "transcode": transcode,
    "body-info": body_info,
    "synth": synth,
    "detect": detect,
    "tracks": tracks,
    "fit": fit,
    "run": run,
    "batch": batch,
    "view": view,
    "track-camera": track_camera,
    "refine": refine,
    "reconstruct": reconstruct,
    "import-keypoints": import_keypoints,
    "export-openpose": export_openpose,
    "train-prior": train_prior,
    "eval": evaluate,
    "export": export,
    "bench": {
        "suite": bench_suite,
        "camera": bench_camera,
        "body": bench_body,
        "raster": bench_raster,
        "detect": bench_detect,
        "fit": bench_fit,
        "fit-speed": bench_fit_speed,
        "run": bench_run,
        "batch": bench_batch,
        "view": bench_view,
        "prior": bench_prior,
        "refine": bench_refine,
        "reconstruct": bench_reconstruct,
    },
}


def _usage(table: dict, prefix: str) -> str:
    lines = [
        f"usage: {prefix} COMMAND [OPTIONS]   (-v for logs; COMMAND --help for its options; --version)",
        "",
        "commands:",
    ]
    for name, fn in table.items():
        if isinstance(fn, dict):
            lines.append(f"  {name:<12} {', '.join(f'{prefix.split()[0]} {name} {k}' for k in fn)}")
        else:
            lines.append(f"  {name:<12} {(fn.__doc__ or '').strip().splitlines()[0]}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] in (["--version"], ["-V"]):
        from monocap import __version__

        print(f"monocap {__version__}")
        return 0
    verbose = any(a in ("-v", "--verbose") for a in args)
    args = [a for a in args if a not in ("-v", "--verbose")]
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    table: dict = COMMANDS
    prog = "monocap"
    while True:
        if not args or args[0] in ("-h", "--help"):
            print(_usage(table, prog))
            return 0 if args else 2
        name, args = args[0], args[1:]
        if name not in table:
            print(f"{prog}: unknown command {name!r}\n\n{_usage(table, prog)}", file=sys.stderr)
            return 2
        entry = table[name]
        prog = f"{prog} {name}"
        if isinstance(entry, dict):
            table = entry
            if args and args[0].startswith("--") and args[0] not in ("-h", "--help") and "suite" in table:
                args = ["suite", *args]  # `monocap bench --suite NAME` runs `monocap bench suite --suite NAME`
            continue
        break
    try:
        tyro.cli(entry, args=args, prog=prog, config=(tyro.conf.FlagCreatePairsOff,))
    except MonocapError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    return 0


def entry() -> None:
    """The ``monocap`` command: :func:`main`, then, its output flushed, the process ends at once
    (``os._exit``): PyTorch's, Warp's and Numba's teardown at interpreter exit costs 0.4 to 0.9 s and writes
    nothing of ours (every output is written and closed, atomically, before ``main`` returns)."""
    import os

    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    logging.shutdown()
    os._exit(code)


if __name__ == "__main__":
    entry()
