"""The built-in synthetic suites, deterministic by seed.

``smoke``: 2 tiny sequences (320x240, 30 frames) exercising both camera paths and an occluder, for tests.
``static``, ``moving``, ``occlusion``: 6 sequences each, 150 frames at 640x480, 30 fps.
BVH motions come only from the ``score`` clips of ``data/mocap/split.json``; the rest are procedural.
"""

import json
import time
from pathlib import Path

import numpy as np

from monocap.mocap.split import load_split
from monocap.synth.sequence import SequenceSpec

SUITES = ("smoke", "static", "moving", "occlusion")


def _seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def suite_specs(name: str, seed: int = 0) -> list[SequenceSpec]:
    """The sequence specs of a suite."""
    split = load_split()
    clips = split.paths("score")
    bvh = [f"bvh:{clips[i % len(clips)]}@{start}" for i, start in enumerate((0, 150))]
    if name == "smoke":
        rows = [
            ("walk_static", "procedural:walk", "static", None),
            ("mocap_shake_pillar", bvh[0].rsplit("@", 1)[0] + "@40", "shake", "pillar"),
        ]
        return [
            SequenceSpec(n, m, c, 30, 320, 240, seed=_seed(seed, i), occluder=o) for i, (n, m, c, o) in enumerate(rows)
        ]
    if name == "static":
        rows = [
            ("walk", "procedural:walk", "static", None),
            ("wave", "procedural:wave", "static", None),
            ("squat", "procedural:squat", "static", None),
            ("jumping_jacks", "procedural:jumping_jacks", "static", None),
            ("crouch", "procedural:crouch", "static", None),
            ("mocap", bvh[0], "static", None),
        ]
    elif name == "moving":
        rows = [
            ("walk_shake", "procedural:walk", "shake", None),
            ("mocap_pan", bvh[1], "pan", None),
            ("turn_orbit", "procedural:turn", "orbit", None),
            ("walk_walkalong", "procedural:walk", "walk", None),
            ("squat_shake", "procedural:squat", "shake", None),
            ("jacks_pan", "procedural:jumping_jacks", "pan", None),
        ]
    elif name == "occlusion":
        rows = [
            ("walk_table", "procedural:walk", "static", "table"),
            ("walk_pillar", "procedural:walk", "static", "pillar"),
            ("squat_table", "procedural:squat", "static", "table"),
            ("wave_table", "procedural:wave", "shake", "table"),
            ("mocap_pillar", bvh[0], "static", "pillar"),
            ("crouch_table", "procedural:crouch", "static", "table"),
        ]
    else:
        raise ValueError(f"unknown suite {name!r}; choose one of {', '.join(SUITES)}")
    return [
        SequenceSpec(f"{i:02d}_{n}", m, c, 150, seed=_seed(seed, i), occluder=o) for i, (n, m, c, o) in enumerate(rows)
    ]


def render_suite(
    name: str, seed: int, out: Path, specs: list[SequenceSpec] | None = None, progress: bool = True
) -> dict:
    """Render a suite (or the given specs) into ``out/<name>``; writes ``suite.json`` and a contact sheet."""
    from tqdm import tqdm

    from monocap.body import load_body_model
    from monocap.synth.sequence import render_sequence

    specs = specs if specs is not None else suite_specs(name, seed)
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    body = load_body_model("anny")
    total = sum(s.frames for s in specs)
    start = time.perf_counter()
    summaries = {}
    with tqdm(total=total, desc=f"synth {name}", unit="frame", disable=None if progress else True) as bar:
        for spec in specs:
            summaries[spec.name] = render_sequence(spec, body, folder, progress=bar)
    seconds = time.perf_counter() - start
    report = {
        "suite": name,
        "seed": seed,
        "sequences": summaries,
        "frames": total,
        "seconds": round(seconds, 2),
        "frames_per_second": round(total / seconds, 2),
    }
    write_contact_sheet(folder, [s.name for s in specs], folder / "contact_sheet.png")
    (folder / "suite.json").write_text(json.dumps(report, indent=2) + "\n")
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
