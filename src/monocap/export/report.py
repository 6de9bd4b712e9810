"""``report.html``: one self-contained page (inline SVG plots, no external files or scripts) about a run.

Sections: the run's summary (video, frames, fit mode, the camera decision, outputs), the people found (a
thumbnail each, how long each was seen, the main-subject score, whether fitted), the world trajectory
(side and top, with a moving camera's path), a moving camera's tracking (points and reprojection error per
frame), the detector's confidence per keypoint over time, the reprojection error of the fitted body over time (pixels,
against detections with confidence > 0.3), the time of every stage, metrics when ground truth is given, and after
``monocap refine`` the refinement's before/after (the body's overlap with the person mask per frame, the sheet);
``monocap reconstruct`` the input beside the rendering (PSNR / SSIM per frame, a sheet).
"""

import base64
import html
import io
from pathlib import Path

import numpy as np

from monocap.export.overlay import trajectory_figure
from monocap.geometry import project_points
from monocap.layout import COCO23_NAMES
from monocap.types import Detections, Motion

MIN_CONF = 0.3


def reprojection_error_px(motion: Motion, detections: Detections) -> np.ndarray:
    """(T,) mean pixel distance between the fitted coco23 keypoints and the confident detections (NaN where a
    frame has none)."""
    n = len(COCO23_NAMES)
    fitted = project_points(motion.joints_cam[:, :n], motion.K)
    kp = detections.keypoints
    err = np.linalg.norm(fitted - kp[..., :2], axis=-1)
    use = kp[..., 2] > MIN_CONF
    with np.errstate(invalid="ignore"):
        return np.where(use.any(1), (err * use).sum(1) / np.maximum(use.sum(1), 1), np.nan)


def _svg(fig) -> str:
    import matplotlib.pyplot as plt

    buf = io.StringIO()
    fig.savefig(buf, format="svg")
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg") :]


def _png_img(path: Path, alt: str) -> str:
    """An ``<img>`` holding the PNG file ``path`` inline (base64), as wide as the page at most."""
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(alt)}" style="max-width:100%" src="data:image/png;base64,{data}">'


def _figures(
    motion: Motion, detections: Detections, timings: dict[str, float], camera=None, track=None,
    trajectory_png: Path | None = None,
) -> list[tuple[str, str]]:  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    moving = camera is not None and not camera.static
    title = "World trajectory: the person and the camera" if moving else "World trajectory"
    if trajectory_png is not None and Path(trajectory_png).is_file():  # the run drew it already: embedded
        out = [(title, _png_img(Path(trajectory_png), "world trajectory"))]
    else:
        out = [(title, _svg(trajectory_figure(motion, camera=camera)))]
    t = detections.frame_indices / detections.fps if detections.fps else np.arange(detections.num_frames)
    if track is not None:
        fig, ax = plt.subplots(figsize=(11, 3.4))
        ax.plot(t[: track.num_frames], track.tracked, lw=1, color="tab:blue", label="background points seen")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("points")
        ax.grid(alpha=0.3)
        right = ax.twinx()
        right.plot(t[: track.num_frames], track.reprojection_px, lw=1, color="tab:red", label="reprojection (px)")
        right.set_ylabel("median reprojection error (px)")
        fig.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        out.append((f"Camera tracking: {track.describe()}", _svg(fig)))
    fig, ax = plt.subplots(figsize=(11, 4.2))
    im = ax.imshow(detections.keypoints[..., 2].T, aspect="auto", cmap="magma", vmin=0, vmax=1, interpolation="nearest",
                   extent=(t[0], t[-1] if len(t) > 1 else t[0] + 1, len(COCO23_NAMES) - 0.5, -0.5))  # fmt: skip
    ax.set_yticks(range(len(COCO23_NAMES)), detections.keypoint_names, fontsize=7)
    ax.set_xlabel("time (s)")
    fig.colorbar(im, ax=ax, label="confidence")
    fig.tight_layout()
    out.append(("Detection confidence per keypoint", _svg(fig)))
    err = reprojection_error_px(motion, detections)
    fig, ax = plt.subplots(figsize=(11, 3.4))
    ax.plot(t[: len(err)], err, lw=1, color="tab:blue", label="per frame")
    if np.isfinite(err).any():
        ax.axhline(np.nanmedian(err), color="tab:red", ls="--", lw=1, label=f"median {np.nanmedian(err):.1f} px")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("pixels")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out.append(("Reprojection error of the fitted body", _svg(fig)))
    fig, ax = plt.subplots(figsize=(8, 0.5 + 0.45 * max(1, len(timings))))
    names = list(timings)
    ax.barh(names, [timings[n] for n in names], color="tab:green")
    for i, n in enumerate(names):
        ax.text(timings[n], i, f" {timings[n]:.1f} s", va="center", fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("seconds")
    fig.tight_layout()
    out.append(("Time per stage", _svg(fig)))
    return out


def _refine_section(refine: dict, detections: Detections) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    before, after = np.asarray(refine["iou_fit"]), np.asarray(refine["iou_refined"])
    t = np.arange(len(before)) / detections.fps
    fig, ax = plt.subplots(figsize=(11, 3.4))
    ax.plot(t, before, lw=1, color="tab:orange", label=f"fit (mean {np.nanmean(before):.3f})")
    ax.plot(t, after, lw=1, color="tab:blue", label=f"refined (mean {np.nanmean(after):.3f})")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("IoU with the person mask")
    ax.legend(loc="lower right")
    fig.tight_layout()
    title = "<h3>Overlap of the body with the person mask per frame</h3>"
    parts = ['<section id="refine"><h2>Refinement (002): before and after</h2>',
             f'<figure class="plot">{title}{_svg(fig)}</figure>']  # fmt: skip
    parts.extend(_sheet(refine.get("sheet"), "Fit (top, orange) and refined (bottom, blue)", "before and after"))
    parts.append("</section>")
    return parts


def _sheet(path, title: str, alt: str) -> list[str]:
    """A section's embedded PNG sheet, when there is one."""
    if path is None or not Path(path).is_file():
        return []
    return [f"<figure><h3>{html.escape(title)}</h3>{_png_img(Path(path), alt)}</figure>"]


def _reconstruct_section(rec: dict, fps: float) -> list[str]:
    """001's reconstruction: PSNR and SSIM per frame (whole image and human-only; keyframes marked, the means
    over the others) and the input beside the rendering."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = rec["per_frame"]
    t = np.array([r["frame"] for r in rows]) / fps
    key = np.array([r["keyframe"] for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
    for ax, metric, label in ((axes[0], "psnr", "PSNR (dB)"), (axes[1], "ssim", "SSIM")):
        for suffix, color, name in (("", "tab:blue", "whole"), ("_human", "tab:orange", "human only")):
            v = np.array([np.nan if r[metric + suffix] is None else r[metric + suffix] for r in rows], dtype=float)
            held = np.nanmean(v[~key]) if (~key).any() else np.nan
            ax.plot(t, v, lw=1, color=color, label=f"{name} (held-out mean {held:.3g})")
            ax.plot(t[key], v[key], "o", ms=3, color=color)
        ax.set_xlabel("time (s); dots: keyframes")
        ax.set_ylabel(label)
        ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    parts = ['<section id="reconstruct"><h2>Online reconstruction (001): the input and its rendering</h2>',
             f"<p>{len(rec['keyframes'])} keyframes of {rec['frames']} frames at {rec['size'][0]}x{rec['size'][1]}; "
             f"{rec['scene_gaussians']} scene and {rec['avatar_gaussians']} avatar Gaussians; online "
             f"{rec['online_frames_per_second']:.3f} frames/s.</p>",
             f'<figure class="plot"><h3>Rendering against the input per frame</h3>{_svg(fig)}</figure>']  # fmt: skip
    parts.extend(_sheet(rec.get("sheet"), "Input (left) and rendering from the tracked camera (right)",
                        "input and rendering"))  # fmt: skip
    parts.append("</section>")
    return parts


def people_summary(video, tracks, fitted: set[int], size: int = 96, crops: "TallestCrops | None" = None) -> list[dict]:
    """Per person found (a :class:`~monocap.types.Tracks`' rows): the :meth:`~monocap.types.Tracks.summary`
    row, whether they were ``fitted``, and ``thumbnail``, a JPEG (bytes) of their box in the frame where it is
    tallest, ``size`` pixels high: taken from ``crops`` (what the detector's frames gave, :class:`TallestCrops`)
    where it holds that frame and box, else from the video, decoded up to the last frame still wanted (only
    those frames converted)."""
    from monocap.video import read_frames

    rows = tracks.summary()
    heights = tracks.boxes[..., 3] - tracks.boxes[..., 1]
    best = {i: int(np.nanargmax(heights[i])) for i in range(len(rows)) if np.isfinite(heights[i]).any()}
    thumbs: dict[int, bytes] = {}
    if crops is not None and crops.size == size:
        for i, t in best.items():
            found = crops.get(t, tracks.boxes[i, t])
            if found is not None:
                thumbs[i] = found
    wanted: dict[int, list[int]] = {}
    for i, t in best.items():
        if i not in thumbs:
            wanted.setdefault(t, []).append(i)
    for t, frame in read_frames(video, set(wanted)) if wanted else ():
        for i in wanted[t]:
            jpeg = _thumbnail(frame, tracks.boxes[i, t], size)
            if jpeg is not None:
                thumbs[i] = jpeg
    return [{**row, "fitted": row["id"] in fitted, "thumbnail": thumbs.get(i)} for i, row in enumerate(rows)]


def _thumbnail(frame: np.ndarray, box: np.ndarray, size: int) -> bytes | None:
    """A JPEG of ``box`` (x0 y0 x1 y1) of an RGB frame, padded by a tenth of its height, ``size`` pixels high;
    None when the box holds no pixel of the frame."""
    import cv2

    x0, y0, x1, y1 = box
    pad = 0.1 * (y1 - y0)
    h, w = frame.shape[:2]
    xa, xb = int(max(x0 - pad, 0)), int(min(x1 + pad + 1, w))
    ya, yb = int(max(y0 - pad, 0)), int(min(y1 + pad + 1, h))
    crop = frame[ya:yb, xa:xb]
    if not crop.size:
        return None
    scale = size / crop.shape[0]
    crop = cv2.resize(crop, (max(1, round(crop.shape[1] * scale)), size), interpolation=cv2.INTER_AREA)
    return cv2.imencode(".jpg", cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))[1].tobytes()


class TallestCrops:
    """Each person's thumbnail (:func:`people_summary`'s), taken as another stage decodes the frames (the
    detector, through its ``observe``) so that the report need not decode the video again: per track as the
    detector numbers them, its box in the frame where it has been tallest so far (the first of equals), a JPEG
    ``size`` pixels high. :meth:`get` gives the one of a frame and box, if held: the final tracks join and
    renumber the detector's, but each keeps its keypoints, so the tallest box of a final track is one of
    these (the boxes from :func:`~monocap.detect.identity.person_box`, as the tracks' are)."""

    def __init__(self, size: int = 96) -> None:
        self.size = size
        self._best: dict[int, tuple[int, np.ndarray, bytes | None]] = {}  # track id -> frame, box, JPEG

    def offer(self, t: int, frame: np.ndarray, found: dict) -> None:
        """Frame ``t`` (H, W, 3) RGB and what the detector found there ({track id: Seen})."""
        from monocap.detect.identity import person_box

        for track_id, seen in found.items():
            box = person_box(np.asarray(seen.keypoints, np.float32))  # the tracks keep float32 keypoints
            if box is None:
                continue
            box = np.array(box, np.float32)  # as the tracks store it
            held = self._best.get(track_id)
            if held is None or box[3] - box[1] > held[1][3] - held[1][1]:
                self._best[track_id] = (t, box, _thumbnail(frame, box, self.size))

    def get(self, t: int, box: np.ndarray) -> bytes | None:
        for frame, held, jpeg in self._best.values():
            if frame == t and np.array_equal(held, np.asarray(box, np.float32)):
                return jpeg
        return None


def _people_section(people: list[dict], fps: float) -> list[str]:
    """The people found: a row each with a thumbnail, how long they were seen, their main-subject score."""
    rows = []
    for p in people:
        img = ""
        if p.get("thumbnail"):
            data = base64.b64encode(p["thumbnail"]).decode("ascii")
            img = f'<img alt="person {p["id"]}" src="data:image/jpeg;base64,{data}">'
        seen = f"frames {p['first']}-{p['last']}" if p["frames"] else "-"
        rows.append(
            f"<tr><td>{img}</td><td>{p['id']}{' (main subject)' if p['main'] else ''}</td>"
            f"<td>{p['frames']} ({p['frames'] / fps:.1f} s), {seen}</td><td>{p['mean_height_px']:.0f}</td>"
            f"<td>{p['main_score']:.4f}</td><td>{'yes' if p['fitted'] else 'no'}</td></tr>"
        )
    return [
        '<section id="people"><h2>People found</h2><table><tr><th></th><th>id</th><th>seen (frames, seconds)</th>'
        "<th>mean height (px)</th><th>main-subject score</th><th>fitted</th></tr>",
        *rows,
        "</table></section>",
    ]


def write_report(out: Path, motion: Motion, detections: Detections, timings: dict[str, float],
                 summary: dict[str, str], metrics: dict[str, float] | None = None, camera=None,
                 track=None, refine: dict | None = None, people: list[dict] | None = None,
                 trajectory_png: Path | None = None, view: str | None = None,
                 reconstruct: dict | None = None) -> Path:  # fmt: skip
    """Write the report to ``out`` (atomically). ``camera``: the fit's Camera record (a moving one's path is
    drawn beside the person's); ``track``: the camera tracking (:class:`monocap.camera.track.CameraTrack`), a
    figure of its points and errors per frame; ``refine``: the refinement's before/after (``iou_fit``,
    ``iou_refined`` (T,) the body's overlap with the person mask per frame, ``sheet`` the side-by-side PNG,
    embedded); ``people``: the people found (:func:`people_summary`), a table with a thumbnail each;
    ``trajectory_png``: the trajectory plot already drawn (``trajectory.png``), embedded rather than drawn
    again; ``view``: the 3D view's block (:func:`monocap.export.view.view_section`), after the summary;
    ``reconstruct``: the online reconstruction's record (``reconstruct.json``, with ``sheet`` a PNG path)."""
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(v))}</td></tr>" for k, v in summary.items())
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8"><title>monocap report</title>',
        "<style>body{font-family:sans-serif;margin:2em;max-width:1200px}table{border-collapse:collapse}"
        "th,td{border:1px solid #ccc;padding:3px 8px;text-align:left}figure{margin:1.5em 0}"
        "svg{max-width:100%;height:auto}</style></head><body>",
        "<h1>monocap report</h1>",
        f"<table>{rows}</table>",
    ]
    if view is not None:
        parts.append(view)
    if people:
        parts.extend(_people_section(people, motion.fps))
    for title, svg in _figures(motion, detections, timings, camera, track, trajectory_png):
        parts.append(f'<figure class="plot"><h2>{html.escape(title)}</h2>{svg}</figure>')
    if refine is not None:
        parts.extend(_refine_section(refine, detections))
    if reconstruct is not None:
        parts.extend(_reconstruct_section(reconstruct, motion.fps))
    if metrics:
        mrows = "".join(f"<tr><th>{html.escape(k)}</th><td>{v:.4g}</td></tr>" for k, v in metrics.items())
        parts.append(f'<h2>Metrics against ground truth</h2><table id="metrics">{mrows}</table>')
    parts.append(
        "<script>document.body.dataset.plots = "
        "String(document.querySelectorAll('figure.plot svg, figure.plot img').length);</script></body></html>"
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text("\n".join(parts), encoding="utf-8")
    tmp.replace(out)
    return out
