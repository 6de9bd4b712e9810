"""Pictures of a fit: the body drawn over the video, and the world trajectory seen from the side and above.

``overlay.mp4``: every frame with the fitted mesh (flat-shaded by its normals, blended at 60%) or the fitted
skeleton (the ``coco23`` limbs projected with the motion's ``K``; left limbs blue, right orange), and
optionally the detected keypoints (green dots). ``trajectory.png``: the pelvis path and stick figures every
second, seen from the side (x horizontal, y up) and from above (x, z), in the motion's world frame (metres).
"""

from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from monocap.body.base import BodyModel, posed_vertices
from monocap.geometry import project_points
from monocap.layout import COCO23_NAMES
from monocap.types import Camera, Detections, Motion, Video

LIMBS = (
    ("left_shoulder", "right_shoulder"), ("left_hip", "right_hip"), ("left_shoulder", "left_hip"),
    ("right_shoulder", "right_hip"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"), ("left_hip", "left_knee"),
    ("left_knee", "left_ankle"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
    ("left_ankle", "left_heel"), ("left_ankle", "left_big_toe"), ("right_ankle", "right_heel"),
    ("right_ankle", "right_big_toe"),
)  # fmt: skip
LEFT, RIGHT, POINT = (80, 160, 255), (255, 120, 80), (60, 255, 60)
#: One colour per person in a multi-person overlay (the first, the main subject's, is the single-person one).
PEOPLE_COLORS = ((170, 200, 255), (255, 190, 120), (150, 235, 150), (240, 150, 220), (255, 235, 120),
                 (140, 230, 230), (200, 170, 255), (230, 230, 230))  # fmt: skip


def draw_keypoints(frame: np.ndarray, keypoints: np.ndarray, min_conf: float = 0.3, points: bool = True,
                   limbs: bool = True) -> np.ndarray:  # fmt: skip
    """A copy of an RGB frame (H, W, 3) with (23, 3) coco23 keypoints (x, y, confidence) and/or limbs drawn."""
    import cv2

    img = frame.copy()
    idx = {n: i for i, n in enumerate(COCO23_NAMES)}
    thick = max(1, round(img.shape[0] / 300))
    for a, b in LIMBS if limbs else ():
        pa, pb = keypoints[idx[a]], keypoints[idx[b]]
        if pa[2] > min_conf and pb[2] > min_conf:
            color = LEFT if a.startswith("left") or b.startswith("left") else RIGHT
            cv2.line(img, (int(pa[0]), int(pa[1])), (int(pb[0]), int(pb[1])), color, thick, cv2.LINE_AA)
    for x, y, c in keypoints if points else ():
        if c > min_conf:
            cv2.circle(img, (int(x), int(y)), thick + 2, POINT, -1, cv2.LINE_AA)
    return img


def draw_mesh(frame: np.ndarray, vertices_cam: np.ndarray, faces: np.ndarray, K: np.ndarray,
              color=(170, 200, 255), opacity: float = 0.6) -> np.ndarray:  # fmt: skip
    """A copy of ``frame`` with the mesh (V, 3 camera-frame metres) blended over it, shaded by its normals
    facing the camera. ``color``: one RGB colour, or (F, 3) one per face (several people in one mesh, so that
    the nearer hides the farther)."""
    from monocap.render.raster import projected_window, rasterize
    from monocap.render.shade import blend_shaded

    h, w = frame.shape[:2]
    out = frame.copy()
    window = projected_window(vertices_cam, K, h, w)
    if window is None:
        return out
    x0, y0, x1, y1 = window
    _, face_id, _ = rasterize(vertices_cam, faces, K, h, w, window=window, barycentrics=False)
    patch = np.ascontiguousarray(out[y0:y1, x0:x1])
    blend_shaded(patch, face_id, vertices_cam, faces, color, opacity)
    out[y0:y1, x0:x1] = patch
    return out


def mesh_vertices_cam(
    motion: Motion, model: BodyModel, camera_R: np.ndarray, camera_t: np.ndarray
) -> Iterator[np.ndarray]:
    """Per frame, the motion's mesh in the camera frame (V, 3): stored ``vertices_cam`` or re-posed from the
    parameters (bounded memory). camera_R (T, 3, 3), camera_t (T, 3): world-to-camera."""
    if motion.vertices_cam is not None:
        yield from (v.astype(np.float64) for v in motion.vertices_cam)
        return
    for t, v in enumerate(posed_vertices(model, motion.pose, motion.shape[0], motion.translation)):
        yield v @ camera_R[t].T + camera_t[t]


def _greyed(frame: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> the same frame in grey (three equal channels)."""
    import cv2

    return np.repeat(cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    """``text`` written in red at the bottom left of a copy of ``img``."""
    import cv2

    img = img.copy()
    size = max(0.6, img.shape[0] / 600)
    cv2.putText(img, text, (10, img.shape[0] - int(15 * size)), cv2.FONT_HERSHEY_SIMPLEX, size, (255, 60, 60), 2)
    return img


def write_overlay(video: Video, motion: Motion | Sequence[Motion], camera, out: Path, model: BodyModel | None = None,
                  mode: str = "mesh", detections: Detections | Sequence[Detections] | None = None,
                  progress: bool = True, labels: Sequence[str] | None = None) -> int:  # fmt: skip
    """Write ``out`` (H.264): the fit drawn over every frame of ``video``; returns the frame count.

    mode: ``mesh`` (needs ``model`` or stored vertices) or ``skeleton``. camera: the fit's Camera record.
    Several people: ``motion`` (and ``detections``) a sequence, one per person, all in ``camera``'s world; each
    is drawn in its own colour (:data:`PEOPLE_COLORS`, in one raster so that the nearer hides the farther)
    with its label (``labels``, e.g. the track ids) above the head. Frames where nobody was detected
    (``observed`` False for everyone) show the fill-in over the frame in grey, with "not detected" written on
    them.
    """
    from tqdm import tqdm

    from monocap.errors import MonocapError
    from monocap.video import iter_frames, prefetched, write_video

    if mode not in ("mesh", "skeleton"):
        raise MonocapError(f"overlay mode must be mesh or skeleton, got {mode!r}")
    motions = [motion] if isinstance(motion, Motion) else list(motion)
    dets = [] if detections is None else [detections] if isinstance(detections, Detections) else list(detections)
    if labels is not None and len(labels) != len(motions):
        raise MonocapError(f"{len(labels)} labels for {len(motions)} people")
    K = motions[0].K if motions[0].K is not None else camera.K
    n_kp = len(COCO23_NAMES)
    for m in motions:
        if tuple(m.joint_names[:n_kp]) != tuple(COCO23_NAMES) or m.joints_cam is None:
            raise MonocapError("the overlay needs motions with coco23 joints in the camera frame (joints_cam)")
    frames_total = min(m.num_frames for m in motions)
    skeletons = [
        np.concatenate([project_points(m.joints_cam[:, :n_kp], K), np.ones((m.num_frames, n_kp, 1))], -1)
        for m in motions
    ]
    meshes = (
        [mesh_vertices_cam(m, model, camera.rotation, camera.translation) for m in motions] if mode == "mesh" else None
    )
    faces = [(m.faces if m.faces is not None else model.faces) for m in motions] if mode == "mesh" else None
    several = len(motions) > 1
    if mode == "mesh" and several:
        face_colors = np.concatenate(
            [np.tile(PEOPLE_COLORS[i % len(PEOPLE_COLORS)], (len(f), 1)) for i, f in enumerate(faces)]
        )

    def frames():
        bar = tqdm(total=frames_total, desc="overlay", unit="frame", disable=None if progress else True)
        for i, frame in enumerate(iter_frames(video)):
            if i >= frames_total:
                break
            unseen = all(m.observed is not None and not m.observed[i] for m in motions)
            frame = _greyed(frame) if unseen else frame
            if mode == "mesh" and several:
                verts = [next(g) for g in meshes]
                start = np.cumsum([0] + [len(v) for v in verts[:-1]])
                img = draw_mesh(
                    frame, np.concatenate(verts), np.concatenate([f + s for f, s in zip(faces, start, strict=True)]),
                    K, face_colors,
                )  # fmt: skip
            elif mode == "mesh":
                img = draw_mesh(frame, next(meshes[0]), faces[0], K)
            else:
                img = frame
                for sk in skeletons:
                    img = draw_keypoints(img, sk[i], points=False)
            if unseen:
                img = _label(img, "not detected")
            for d in dets:
                img = draw_keypoints(img, d.keypoints[i], limbs=False)
            if labels is not None:
                for k, (sk, text) in enumerate(zip(skeletons, labels, strict=True)):
                    if motions[k].observed is None or motions[k].observed[i]:
                        img = _tag(img, sk[i], text, PEOPLE_COLORS[k % len(PEOPLE_COLORS)])
            bar.update(1)
            yield img
        bar.close()

    # No adaptive quantisation, and B-frames placed without trying others: on the sample's overlay (200
    # frames) x264 takes 8.5-11 ms a frame instead of 13-14, for a 4% smaller file, 48.3 dB PSNR against 47.8
    # and SSIM 0.9917 against 0.9911 (the overlay's flat colours gain nothing from either).
    return write_video(out, prefetched(frames()), video.fps, preset="superfast", x264_params="aq-mode=0:b-adapt=0")


def _tag(img: np.ndarray, skeleton: np.ndarray, text: str, color) -> np.ndarray:
    """``text`` written in ``color`` above the head of a projected (23, 3) skeleton."""
    import cv2

    head = skeleton[:5, :2]
    x, y = head[:, 0].mean(), head[:, 1].min()
    h, w = img.shape[:2]
    if not (np.isfinite(x) and np.isfinite(y)) or not (0 <= x < w and 0 <= y < h + 50):
        return img
    size = max(0.5, h / 900)
    pos = (int(np.clip(x - 10 * size, 0, w - 30)), int(np.clip(y - 25 * size, 20, h - 5)))
    cv2.putText(img, text, pos, cv2.FONT_HERSHEY_SIMPLEX, size, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(img, text, pos, cv2.FONT_HERSHEY_SIMPLEX, size, tuple(int(c) for c in color), 2, cv2.LINE_AA)
    return img


def plot_trajectory(motion: Motion, out: Path, every_seconds: float = 1.0, camera: Camera | None = None) -> Path:
    """Write ``out`` (PNG): the world trajectory from the side and from above (and a moving ``camera``'s path,
    in the same world frame, beside it)."""
    fig = trajectory_figure(motion, every_seconds, camera)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return out


def trajectory_figure(motion: Motion, every_seconds: float = 1.0, camera: Camera | None = None):
    """A matplotlib figure: side view (x, y) and top view (x, z) of the pelvis path with stick figures, and the
    path of a ``camera`` that moves (its centre per frame, its viewing direction every ``every_seconds``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    idx = {n: i for i, n in enumerate(motion.joint_names)}
    root = motion.joints_world[:, idx["pelvis_joint"]] if "pelvis_joint" in idx else motion.translation
    limbs = [(idx[a], idx[b]) for a, b in LIMBS if a in idx and b in idx]
    step = max(1, round(every_seconds * motion.fps))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    for ax, (h, v, title) in zip(axes, ((0, 1, "side view (x, y up)"), (0, 2, "top view (x, z)")), strict=True):
        ax.plot(root[:, h], root[:, v], color="0.3", lw=1.5, label="pelvis path")
        segments, colors = [], []  # every stick figure's limbs, drawn as one collection
        for t in range(0, motion.num_frames, step):
            j = motion.joints_world[t]
            shade = plt.cm.viridis(t / max(1, motion.num_frames - 1))
            for a, b in limbs:
                segments.append([(j[a, h], j[a, v]), (j[b, h], j[b, v])])
                colors.append(shade)
        ax.add_collection(LineCollection(segments, colors=colors, linewidths=1))
        if camera is not None and not camera.static:
            centres = np.einsum("tji,tj->ti", camera.rotation, -camera.translation)
            ax.plot(centres[:, h], centres[:, v], color="tab:red", lw=1.5, label="camera path")
            ahead = centres + 0.4 * camera.rotation[:, 2]  # the optical axis (the camera's +z row of R)
            for t in range(0, camera.num_frames, step):
                ax.plot([centres[t, h], ahead[t, h]], [centres[t, v], ahead[t, v]], color="tab:red", lw=0.8)
        ax.set_title(title)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)" if v == 1 else "z (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].axhline(0, color="0.6", lw=1, ls="--", label="ground")
    axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"world trajectory: {motion.num_frames} frames, figures every {step} frames (colour = time)")
    fig.tight_layout()
    return fig
