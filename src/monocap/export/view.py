"""The 3D view inside ``report.html``: the animated body, the skeleton, the camera's path and frustum, the ground
and (after ``monocap refine``) the Gaussian scene, with the input video's frames, in one page that needs no
network and no server (``monocap view RUN_DIR`` writes or refreshes it).

Everything is inlined in the page (a page opened from the file system may not load scripts or data from
files): the viewer's JavaScript (``monocap/data/viewer/view.js``: three.js with its glTF loader and orbit
controls, and our ``viewer/src/view.js``; ``splats.js``, Spark's Gaussian-splat renderer, only when the run has
a scene), and the run's data as JSON: ``motion.glb`` (base64), every person's joints per frame (millimetres
rounded), the camera's pose per frame (the glTF camera node's: position, x y z w quaternion) and K, the
ground's size, the input frames kept (JPEG, base64) and the scene as an antimatter15 ``.splat`` (32 bytes a
Gaussian, base64).

What is kept for long clips: the animation and the joints every frame up to :data:`MAX_FRAMES` (then every
k-th frame, the GLB exported again from the subsampled motion); the input frames every frame up to
:data:`MAX_IMAGES` (then evenly spaced; the view shows the nearest kept one), at most :data:`IMAGE_WIDTH`
pixels wide; the scene's Gaussians up to :data:`MAX_SPLATS` (a seeded random subset of them beyond).
"""

import base64
import html
import json
from pathlib import Path

import numpy as np

from monocap.errors import MonocapError

BEGIN, END = "<!-- monocap-view -->", "<!-- /monocap-view -->"
_DATA_TAG = 'class="monocap-view-data">'  # the JSON script element holding the view's data
MAX_FRAMES = 3000
MAX_IMAGES = 300
IMAGE_WIDTH = 480
JPEG_QUALITY = 72
MAX_SPLATS = 150_000
#: The SH band-0 constant: RGB = 0.5 + C0 * f_dc.
_C0 = 0.28209479177387814


def viewer_script(name: str) -> str:
    """The built bundle ``view.js`` or ``splats.js`` (``make viewer`` rebuilds them from ``viewer/``)."""
    from monocap.paths import packaged

    path = packaged("viewer") / name
    if not path.is_file():
        raise MonocapError(f"{path}: the 3D viewer's script is missing from the package (`make viewer` builds it)")
    return path.read_text(encoding="utf-8")


def skeleton_parents(joint_names) -> list[int]:
    """Each joint's parent index among ``joint_names`` (SMPL's hierarchy, by name; -1 for a root or a joint
    whose parent is not among them)."""
    from monocap.body.smpl_body import SMPL_JOINT_NAMES, SMPL_PARENTS

    parent_of = {
        n: (SMPL_JOINT_NAMES[p] if p >= 0 else None) for n, p in zip(SMPL_JOINT_NAMES, SMPL_PARENTS, strict=True)
    }
    index = {n: i for i, n in enumerate(joint_names)}
    return [index.get(parent_of.get(n), -1) if parent_of.get(n) else -1 for n in joint_names]


def splat_bytes(gaussians, limit: int = MAX_SPLATS, seed: int = 0) -> tuple[bytes, int]:
    """The Gaussians as an antimatter15 ``.splat`` file (per Gaussian: position 3 float32, scale 3 float32,
    RGBA 4 uint8, rotation w x y z 4 uint8 as q * 128 + 128), a seeded random ``limit`` of them at most;
    returns (bytes, how many there were)."""
    means = gaussians.means.detach().cpu().numpy().astype(np.float32)
    n = len(means)
    keep = np.arange(n) if n <= limit else np.sort(np.random.default_rng(seed).choice(n, limit, replace=False))
    colors = gaussians.colors.detach().cpu().numpy()
    rgb = colors if colors.ndim == 2 else 0.5 + _C0 * colors[:, 0]
    quats = gaussians.quats.detach().cpu().numpy()[keep]
    quats = quats / np.maximum(np.linalg.norm(quats, axis=1, keepdims=True), 1e-12)
    record = np.zeros(len(keep), dtype=[("p", "<f4", 3), ("s", "<f4", 3), ("c", "u1", 4), ("q", "u1", 4)])
    record["p"] = means[keep]
    record["s"] = gaussians.scales.detach().cpu().numpy()[keep]
    rgba = np.concatenate([rgb[keep], gaussians.opacities.detach().cpu().numpy()[keep, None]], axis=1)
    record["c"] = np.clip(np.round(rgba * 255), 0, 255)
    record["q"] = np.clip(np.round(quats * 128 + 128), 0, 255)
    return record.tobytes(), n


def view_frames(num_frames: int) -> tuple[int, list[int], list[int]]:
    """(step, frames, kept) of a clip of ``num_frames``: the view shows every ``step``-th frame (``frames``) and
    the images of ``kept`` (indices into ``frames``; see the module docstring)."""
    step = max(1, -(-num_frames // MAX_FRAMES))
    frames = list(range(0, num_frames, step))
    kept = np.unique(np.linspace(0, len(frames) - 1, min(MAX_IMAGES, len(frames))).round().astype(int)).tolist()
    return step, frames, kept


class FrameImages:
    """The view's images of ``video``'s frames as another stage decodes them (the detector, through its
    ``observe``, beside it: :class:`monocap.video.Beside`), so that the report need not decode the video again:
    each wanted frame scaled to at most :data:`IMAGE_WIDTH` wide and JPEG-encoded as it is offered.
    ``result()``: {frame: base64 JPEG} when every wanted frame was offered, else None (the view then decodes
    them itself)."""

    def __init__(self, video) -> None:
        _, frames, kept = view_frames(video.num_frames)
        self.wanted = {frames[k] for k in kept}
        self._done: dict[int, str] = {}

    def offer(self, t: int, frame: np.ndarray) -> None:
        if t in self.wanted and t not in self._done:
            self._done[t] = _jpeg(_scaled(frame))

    def result(self) -> dict[int, str] | None:
        return dict(self._done) if set(self._done) == self.wanted else None


def _scaled(frame: np.ndarray) -> np.ndarray:
    """(H, W, 3) -> at most :data:`IMAGE_WIDTH` wide, the aspect kept.

    Averaged down by the largest whole factor k with W / k >= IMAGE_WIDTH (OpenCV's area average is 4 times
    faster at a whole factor; the last k - 1 rows and columns at most are left out to make one), then linearly
    to the width: 0.75 ms a 720p frame against 2.8 ms for one area average at 1280/480, the same image to
    51 dB."""
    import cv2

    h, w = frame.shape[:2]
    if w <= IMAGE_WIDTH:
        return frame
    size = (IMAGE_WIDTH, max(1, round(h * IMAGE_WIDTH / w)))
    k = min(w // IMAGE_WIDTH, h)
    if k >= 2:
        frame = cv2.resize(frame[: h - h % k, : w - w % k], ((w - w % k) // k, (h - h % k) // k),
                           interpolation=cv2.INTER_AREA)  # fmt: skip
        if frame.shape[1] == IMAGE_WIDTH and frame.shape[0] == size[1]:
            return frame
    return cv2.resize(frame, size, interpolation=cv2.INTER_LINEAR if k >= 2 else cv2.INTER_AREA)


def _jpeg(image: np.ndarray) -> str:
    import cv2

    _, jpeg = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    return base64.b64encode(jpeg.tobytes()).decode("ascii")


def _images(video, frames: list[int]) -> list[str]:
    """The ``frames`` of ``video`` as base64 JPEGs at most :data:`IMAGE_WIDTH` wide: decoded here, scaled and
    encoded in two threads beside (OpenCV lets go of the GIL)."""
    from concurrent.futures import ThreadPoolExecutor

    from monocap.video import read_frames

    with ThreadPoolExecutor(2) as pool:
        done = {t: pool.submit(lambda f: _jpeg(_scaled(f)), frame) for t, frame in read_frames(video, set(frames))}
        return [done[t].result() for t in frames if t in done]


def view_data(run_dir: Path, model=None, images: dict[int, str] | None = None) -> tuple[dict, list[str]]:
    """The view's data from a run folder's records and files, and notes on what was left out. ``model``: the
    body model (or a function that loads it), used only when ``motion.glb`` will not do: missing, older than
    the motion (a refined one), or the clip subsampled; without it the view has the skeleton only.
    ``images``: the kept frames' JPEGs already made (:class:`FrameImages`), else they are decoded here."""
    from monocap.export.gltf import gltf_camera_poses
    from monocap.types import Camera, Motion, Video

    run_dir = Path(run_dir)
    motion, camera = Motion.load(run_dir / "motion"), Camera.load(run_dir / "camera")
    people = {"main": motion}
    folder = run_dir / "people"
    if folder.is_dir():
        people = {p.name: Motion.load(p / "motion") for p in sorted(folder.iterdir()) if (p / "motion.json").is_file()}
    notes = []
    t = motion.num_frames
    step, frames, kept = view_frames(t)
    fps = motion.fps / step
    glb = run_dir / "motion.glb"
    fresh = glb.is_file() and glb.stat().st_mtime_ns >= (run_dir / "motion.npz").stat().st_mtime_ns
    glb_bytes = glb.read_bytes() if fresh and step == 1 else None
    if glb_bytes is None:
        body = model if model is None or hasattr(model, "has_skin_rig") else model()  # a model, or its loader
        if body is not None and body.has_skin_rig:
            import dataclasses

            from monocap.export.gltf import motion_to_glb

            def every(m):
                per_frame = {k: getattr(m, k)[::step] for k in _PER_FRAME if getattr(m, k) is not None}
                return dataclasses.replace(m, fps=m.fps / step, **per_frame)  # the GLB's times

            sub = [every(m) for m in people.values()]
            cam = dataclasses.replace(camera, rotation=camera.rotation[::step], translation=camera.translation[::step])
            several = len(sub) > 1
            glb_bytes = motion_to_glb(sub if several else sub[0], body, cam, list(people) if several else None)
        elif glb.is_file() and step == 1:
            glb_bytes = glb.read_bytes()
            notes.append("the body is motion.glb's, written before the motion changed (give the body model)")
        else:
            notes.append("the skeleton only: no body mesh (motion.glb missing or too long, and no body model)")
    if step > 1:
        notes.append(f"one frame in {step} of the {t} in the 3D view")
    positions, quats = gltf_camera_poses(camera)
    if camera.static:
        positions, quats = positions[:1], quats[:1]
    else:
        positions, quats = positions[::step], quats[::step]
    joints = {name: np.round(m.joints_world[::step] * 1000).astype(np.int64) / 1000 for name, m in people.items()}
    everything = np.concatenate([j.reshape(-1, 3) for j in joints.values()] + [positions])
    extent = np.ptp(everything[:, [0, 2]], axis=0).max() if len(everything) else 4.0
    data = {
        "frames": len(frames),
        "fps": fps,
        "size": list(camera.image_size),
        "K": np.round(camera.K, 4).tolist(),
        "parents": skeleton_parents(motion.joint_names),
        "people": [{"id": name, "joints": j.reshape(-1).tolist()} for name, j in joints.items()],
        "camera": {"positions": np.round(positions, 5).tolist(), "quaternions": np.round(quats, 6).tolist()},
        "ground_size": float(np.ceil(extent + 3.0)),
        "glb": None if glb_bytes is None else base64.b64encode(glb_bytes).decode("ascii"),
        "images": {"frames": [], "jpeg": []},
        "scene": None,
    }
    try:
        wanted = [frames[k] for k in kept]
        if images is not None and all(f in images for f in wanted):
            jpegs = [images[f] for f in wanted]
        else:
            video = Video.load(run_dir / "video")
            if not Path(video.source).exists():
                raise MonocapError(f"{video.source}: the input video is no longer there")
            jpegs = _images(video, wanted)
        data["images"] = {"frames": kept, "jpeg": jpegs}
    except MonocapError as err:
        notes.append(f"the input frames are left out: {err}")
    else:
        if len(kept) < len(frames):
            notes.append(f"{len(kept)} of the {len(frames)} frames' images kept (the nearest is shown)")
    ply = run_dir / "scene.ply"
    if ply.is_file():
        from monocap.splat.ply import load_ply

        raw, total = splat_bytes(load_ply(ply))
        data["scene"] = base64.b64encode(raw).decode("ascii")
        if total > MAX_SPLATS:
            notes.append(f"{MAX_SPLATS} of the scene's {total} Gaussians shown (a random subset)")
    return data, notes


_PER_FRAME = ("frame_indices", "pose", "shape", "translation", "joints_world", "joints_cam", "vertices_cam", "observed")

_STYLE = (
    ".monocap-view .v3-row{display:flex;gap:12px;align-items:flex-start;flex-wrap:wrap}"
    ".monocap-view canvas{border:1px solid #ccc;display:block}.monocap-view img.v3-frame{max-width:36%;"
    "border:1px solid #ccc}.monocap-view .v3-controls{margin:8px 0;display:flex;gap:14px;align-items:center;"
    "flex-wrap:wrap}.monocap-view input.v3-scrub{width:280px}"
)


def view_section(run_dir: Path, model=None, images: dict[int, str] | None = None) -> str:
    """The report's 3D view as one HTML block between :data:`BEGIN` and :data:`END` (see the module)."""
    data, notes = view_data(run_dir, model, images)
    has_body, has_scene = data["glb"] is not None, data["scene"] is not None
    layers = [
        ("body", "body", has_body),
        ("skeleton", "skeleton", not has_body),
        ("camera", "camera path", True),
        ("ground", "ground", True),
        ("scene", "scene", has_scene),
        ("frame", "video frame (camera view)", True),
    ]
    boxes = "".join(
        f'<label><input type="checkbox" data-layer="{key}"{" checked" if on else ""}'
        f"{' disabled' if key == 'scene' and data['scene'] is None else ''}> {text}</label>"
        for key, text, on in layers
    )
    # view.js first: it defines window.MONOCAP_THREE, which splats.js needs as it runs; the view starts once
    # the document is parsed, with both
    scripts = [viewer_script("view.js")] + ([viewer_script("splats.js")] if data["scene"] is not None else [])
    payload = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")  # read back by read_view_data
    note = f'<p class="v3-notes">{html.escape("; ".join(notes))}</p>' if notes else ""
    parts = [
        BEGIN,
        f'<section class="monocap-view" id="view3d"><h2>3D view</h2><style>{_STYLE}</style>',
        "<p>Drag to orbit, right-drag to pan, scroll to zoom; the camera view shows the body over the video frame "
        "as the camera saw it.</p>",
        '<div class="v3-controls"><button class="v3-play" type="button">play</button>'
        '<input class="v3-scrub" type="range" min="0" max="0" value="0"><span class="v3-time"></span>'
        f'{boxes}<label><input type="checkbox" class="v3-camview"> camera view</label></div>',
        '<div class="v3-row"><canvas class="v3-canvas"></canvas><img class="v3-frame" alt="input frame"></div>',
        note,
        f'<script type="application/json" {_DATA_TAG}{payload}</script>',
    ]
    parts += [f"<script>{s}</script>" for s in scripts]
    parts += ["</section>", END]
    return "\n".join(parts)


def read_view_data(page: str) -> dict:
    """The 3D view's data (:func:`view_data`'s dict) as a page written by :func:`view_section` holds it."""
    if _DATA_TAG not in page:
        raise MonocapError("the page holds no monocap 3D view")
    start = page.index(_DATA_TAG) + len(_DATA_TAG)
    return json.loads(page[start : page.index("</script>", start)].replace("<\\/", "</"))


def refresh_view(run_dir: Path, model=None) -> Path:
    """``monocap view``: put the 3D view of ``run_dir`` into its ``report.html`` (replacing the view there, or
    after the summary table), or, without a report, write ``view.html``; returns the page's path."""
    from monocap.types import atomic_write

    run_dir = Path(run_dir)
    for name in ("motion.json", "camera.json"):
        if not (run_dir / name).is_file():
            raise MonocapError(f"{run_dir}: not a monocap run folder (no {name}; `monocap run` writes one)")
    block = view_section(run_dir, model)
    report = run_dir / "report.html"
    if report.is_file():
        page = report.read_text(encoding="utf-8")
        if BEGIN in page and END in page:
            page = page[: page.index(BEGIN)] + block + page[page.index(END) + len(END) :]
        elif "</table>" in page:
            at = page.index("</table>") + len("</table>")
            page = page[:at] + "\n" + block + page[at:]
        else:
            raise MonocapError(f"{report}: not a monocap report (no summary table)")
        path = report
    else:
        head = '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>monocap 3D view</title></head>'
        page = f'{head}<body style="font-family:sans-serif;margin:2em"><h1>monocap 3D view</h1>{block}</body></html>'

        path = run_dir / "view.html"
    atomic_write(path, lambda tmp: tmp.write_text(page, encoding="utf-8"))
    return path
