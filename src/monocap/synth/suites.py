"""The built-in synthetic suites, deterministic by seed.

``smoke``: 2 tiny sequences (320x240, 30 frames) exercising both camera paths and an occluder, for tests.
``static``, ``moving``, ``occlusion``: 6 sequences each, 150 frames at 640x480, 30 fps; the static suite has 4
more (sitting, deep crouches, dance: 150 frames; a run: 43 frames) and the occlusion suite 3 more, from the
hard-pose score clips (``HARD_POSE_GROUP``).
``distant``: 4 sequences with the camera 2.5 times farther (people 80-120 pixels tall), for small-person tests.
``crowd``: 4 sequences of 2 to 4 people, 120 frames at 640x480 (``monocap.synth.crowd``), for the multi-person
detection and tracking.
BVH motions come only from the ``score`` clips of the written split (``monocap/data/mocap/split.json``, shipped
with the package); the rest are procedural.
"""

import json
import time
from pathlib import Path

import numpy as np

from monocap.mocap.split import clip_name, load_split
from monocap.synth.sequence import NOISE_VERSION, SequenceSpec, noisy_detections

SUITES = ("smoke", "static", "moving", "occlusion", "distant", "crowd")


def _seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


#: Sequences added to the static and occlusion suites from the score clips of hard poses (sitting, deep
#: crouches, dance, a run); figures are reported for them apart from the suites' first six (``suite_groups``).
HARD_POSE_GROUP = "hard_poses"


def suite_specs(name: str, seed: int = 0) -> list:
    """The sequence specs of a suite (:class:`SequenceSpec`, or :class:`~monocap.synth.crowd.CrowdSpec` for
    ``crowd``)."""
    if name == "crowd":
        from monocap.synth.crowd import crowd_specs

        return crowd_specs(seed)
    split = load_split()
    clips = {clip_name(p): str(p) for p in split.score_paths()}

    def bvh(clip: str, start: int) -> str:
        return f"bvh:{clips[clip]}@{start}"

    if name == "smoke":
        rows = [
            ("walk_static", "procedural:walk", "static", None),
            ("mocap_shake_pillar", bvh("131_02", 40), "shake", "pillar"),
        ]
        return [
            SequenceSpec(n, m, c, 30, 320, 240, seed=_seed(seed, i), occluder=o) for i, (n, m, c, o) in enumerate(rows)
        ]
    # (name, motion, camera, occluder[, frames, reground])
    if name == "static":
        rows = [
            ("walk", "procedural:walk", "static", None),
            ("wave", "procedural:wave", "static", None),
            ("squat", "procedural:squat", "static", None),
            ("jumping_jacks", "procedural:jumping_jacks", "static", None),
            ("crouch", "procedural:crouch", "static", None),
            ("mocap", bvh("131_02", 0), "static", None),
            ("sit", bvh("001_08", 330), "static", None, 150, True),
            ("bend", bvh("002_06", 0), "static", None),
            ("dance", bvh("005_04", 150), "static", None),
            ("run", bvh("002_03", 0), "static", None, 43),
        ]
    elif name == "moving":
        rows = [
            ("walk_shake", "procedural:walk", "shake", None),
            ("mocap_pan", bvh("131_02", 150), "pan", None),
            ("turn_orbit", "procedural:turn", "orbit", None),
            ("walk_walkalong", "procedural:walk", "walk", None),
            ("squat_shake", "procedural:squat", "shake", None),
            ("jacks_pan", "procedural:jumping_jacks", "pan", None),
        ]
    elif name == "occlusion":
        rows = [
            ("walk_table", "procedural:walk", "static", "table"),
            ("walk_pillar", "procedural:walk", "static", "pillar"),
            ("squat_pillar", "procedural:squat", "static", "pillar"),
            ("wave_table", "procedural:wave", "shake", "table"),
            ("mocap_pillar", bvh("131_02", 0), "static", "pillar"),
            ("crouch_pillar", "procedural:crouch", "shake", "pillar"),
            ("sit_table", bvh("001_08", 330), "static", "table", 150, True),
            ("bend_pillar", bvh("002_06", 300), "static", "pillar"),
            ("dance_pillar", bvh("005_04", 0), "shake", "pillar"),
        ]
    elif name == "distant":
        rows = [
            ("walk_far", "procedural:walk", "static", None),
            ("wave_far", "procedural:wave", "static", None),
            ("jacks_far", "procedural:jumping_jacks", "shake", None),
            ("mocap_far", bvh("131_02", 0), "static", None),
        ]
        return [
            SequenceSpec(f"{i:02d}_{n}", m, c, 150, seed=_seed(seed, 100 + i), occluder=o, distance_scale=2.5)
            for i, (n, m, c, o) in enumerate(rows)
        ]
    else:
        raise ValueError(f"unknown suite {name!r}; choose one of {', '.join(SUITES)}")
    specs = []
    for i, (n, m, c, o, *rest) in enumerate(rows):
        frames, reground = (list(rest) + [150, False][len(rest) :])[:2]
        specs.append(SequenceSpec(f"{i:02d}_{n}", m, c, frames, seed=_seed(seed, i), occluder=o, reground=reground))
    return specs


def suite_groups(info: dict) -> dict[str, list[str]]:
    """A rendered suite's sequences (``info``: its ``suite.json``) by group: ``original`` (the first six of the
    static and occlusion suites, every sequence of the others) and ``hard_poses`` (the sequences added from the
    hard-pose score clips)."""
    names = list(info["sequences"])
    if info["suite"] in ("static", "occlusion"):
        return {"original": names[:6], HARD_POSE_GROUP: names[6:]}
    return {"original": names}


#: Per user-suite template: the camera kinds and occluders that the clips cycle through.
TEMPLATES = {
    "static": (("static",), (None,)),
    "moving": (("shake", "pan", "orbit", "walk"), (None,)),
    "occlusion": (("static", "static", "shake"), ("table", "pillar")),
}


def specs_from_motions(
    folder: Path,
    template: str,
    seed: int = 0,
    max_frames: int = 300,
    bvh_scale: float | None = None,
    report=print,
) -> list[SequenceSpec]:
    """One sequence per usable BVH clip of ``folder`` (``*.bvh``, sorted), laid out like suite ``template``.

    A clip that cannot be used (unreadable, truncated, broken hierarchy, too few known joints, shorter than
    2 frames) is skipped with a message naming the file and the reason. Raises ``ValueError`` if nothing
    can be used."""
    from monocap.errors import InputFileError
    from monocap.mocap.bvh import read_bvh
    from monocap.mocap.retarget import resolve_joint_map

    if template not in TEMPLATES:
        raise ValueError(f"--suite must be one of {', '.join(TEMPLATES)} with --motions, got {template!r}")
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder of BVH files")
    cameras, occluders = TEMPLATES[template]
    specs = []
    files = sorted(folder.glob("*.bvh")) + sorted(folder.glob("*.BVH"))
    for path in files:
        try:
            clip = read_bvh(path)
            resolve_joint_map(clip.names)
        except InputFileError as err:
            report(f"skipping {path}: {err}")
            continue
        frames = min(max_frames, int(clip.num_frames / clip.fps * 30.0))
        if frames < 2:
            report(f"skipping {path}: only {clip.num_frames} frames")
            continue
        i = len(specs)
        specs.append(
            SequenceSpec(
                f"{i:02d}_{path.stem}",
                f"bvh:{path}",
                cameras[i % len(cameras)],
                frames,
                seed=_seed(seed, 1000 + i),
                occluder=occluders[i % len(occluders)],
                bvh_scale=bvh_scale,
            )
        )
    if not specs:
        raise ValueError(f"{folder}: none of its {len(files)} BVH files could be used")
    return specs


def _worker_init() -> None:
    """Each worker process uses one thread, so that ``jobs`` processes share the cores without contention."""
    import numba
    import torch

    numba.set_num_threads(1)
    torch.set_num_threads(1)


def render_spec(spec, body, folder: Path, progress=None) -> dict:
    """Render one spec (a single-person or a crowd sequence) into ``folder``; its summary."""
    from monocap.synth.crowd import CrowdSpec, render_crowd
    from monocap.synth.sequence import render_sequence

    render = render_crowd if isinstance(spec, CrowdSpec) else render_sequence
    return render(spec, body, folder, progress=progress)


def _render_one(args: tuple[SequenceSpec, Path]) -> tuple[str, dict]:
    from monocap.body import load_body_model

    spec, folder = args
    return spec.name, render_spec(spec, load_body_model("anny"), folder)


def render_suite(
    name: str,
    seed: int,
    out: Path,
    specs: list[SequenceSpec] | None = None,
    progress: bool = True,
    jobs: int = 1,
) -> dict:
    """Render a suite (or the given specs) into ``out/<name>``; writes ``suite.json`` and a contact sheet.
    ``jobs`` > 1 renders that many sequences at once in worker processes (one thread each)."""
    from tqdm import tqdm

    specs = specs if specs is not None else suite_specs(name, seed)
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    total = sum(s.frames for s in specs)
    start = time.perf_counter()
    summaries = {}
    with tqdm(total=total, desc=f"synth {name}", unit="frame", disable=None if progress else True) as bar:
        if jobs > 1 and len(specs) > 1:
            import multiprocessing

            ctx = multiprocessing.get_context("spawn")
            frames = {s.name: s.frames for s in specs}
            with ctx.Pool(min(jobs, len(specs)), initializer=_worker_init) as pool:
                for seq_name, summary in pool.imap_unordered(_render_one, [(s, folder) for s in specs]):
                    summaries[seq_name] = summary
                    bar.update(frames[seq_name])
        else:
            from monocap.body import load_body_model

            body = load_body_model("anny")
            for spec in specs:
                summaries[spec.name] = render_spec(spec, body, folder, progress=bar)
    seconds = time.perf_counter() - start
    report = {
        "suite": name,
        "seed": seed,
        "noise_version": NOISE_VERSION,
        "sequences": {s.name: summaries[s.name] for s in specs},
        "frames": total,
        "jobs": jobs,
        "seconds": round(seconds, 2),
        "frames_per_second": round(total / seconds, 2),
    }
    write_contact_sheet(folder, [s.name for s in specs], folder / "contact_sheet.png")
    (folder / "suite.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


def score_clip_notes(info: dict) -> dict[str, str]:
    """The split's notes on the score clips a suite's sequences (``info``: its ``suite.json``) use, by clip."""
    notes = load_split().notes
    used = {clip_name(seq["spec"]["motion"][4:].rsplit("@", 1)[0]) for seq in info["sequences"].values()
            if seq["spec"]["motion"].startswith("bvh:")}  # fmt: skip
    return {clip: notes[clip] for clip in sorted(used) if clip in notes}


def ensure_suite(name: str, seed: int, synth_dir: Path) -> dict:
    """The ``suite.json`` summary of ``synth_dir/name``, rendering the suite first when it is missing or was
    rendered with another seed."""
    summary = synth_dir / name / "suite.json"
    if not summary.is_file() or json.loads(summary.read_text()).get("seed") != seed:
        render_suite(name, seed, synth_dir, jobs=2)
    report = json.loads(summary.read_text())
    if report.get("noise_version", 1) != NOISE_VERSION:  # the simulated detector changed: only it runs again
        from monocap.types import Detections

        for seq_name, seq in report["sequences"].items():
            folder = synth_dir / name / seq_name
            noisy_detections(Detections.load(folder / "detections_gt"), seq["spec"]["seed"]).save(
                folder / "detections_noisy"
            )
        report["noise_version"] = NOISE_VERSION
        summary.write_text(json.dumps(report, indent=2) + "\n")
    return report


def write_contact_sheet(folder: Path, names: list[str], path: Path, per_row: int = 4, tile: int = 240) -> Path:
    """One row per sequence: ``per_row`` frames spread over it, each ``tile`` pixels high."""
    import cv2

    from monocap.video import iter_frames, open_video

    rows = []
    for name in names:
        video = open_video(folder / name / "frames.mp4")
        picks = set(np.linspace(0, video.num_frames - 1, per_row).astype(int).tolist())
        tiles = []
        for i, frame in enumerate(iter_frames(video)):
            if i in picks:
                w = round(frame.shape[1] * tile / frame.shape[0])
                small = cv2.resize(frame, (w, tile), interpolation=cv2.INTER_AREA)
                cv2.putText(small, f"{name} #{i}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
                tiles.append(small)
        rows.append(np.concatenate(tiles, axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR))
    return path
