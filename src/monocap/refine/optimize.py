"""002's refinement: a fitted motion corrected by its own video's pixels (joint differentiable rendering of
a Gaussian scene and Gaussians bound to the body), reconciled with the learned motion prior by
occlusion-aware gradient merging. Static cameras only.

``refine_motion(frames, detections, motion, camera, model, config)`` runs every step:

1. the static scene by semantic-perturbed mode estimation (:mod:`monocap.refine.background`);
2. its depth: given (``depth``, then calibrated by :mod:`monocap.refine.depth`'s polyline to the fitted
   motion) or built from the ground plane and the person's motion (the default);
3. the scene Gaussians fitted to the background (:mod:`monocap.refine.scene`);
4. the human Gaussians on the body's triangles (:mod:`monocap.refine.human`), coloured from the frames where
   each triangle is seen (the fitted mesh's z-buffer inside the person mask);
5. per step a chunk of consecutive frames: the body skinned, scene and human rendered together and
   ``L_RGB`` = mean squared error against the frames (eq. 6, a mean rather than 002's sum, so the rates do not
   depend on the image size); gradients to the motion (each frame's joint rotations and translation) and to
   the human Gaussians' scales, rotations and colours;
6. ``L_ref`` (eq. 7): the fitted motion denoised once by :func:`monocap.priors.motion.denoise` gives reference
   joints and velocities; L1 distances of the chunk's fitting joints (metres) and velocities (metres per frame)
   to them, times ``ref_weight``;
7. the two gradients of each joint's block (the root's block holds the translation too) merged by
   :func:`monocap.refine.merge.merge_gradients`: the appearance gradient dominates where the joint is visible.
   Visibility comes from the rendering: the human's share of the blended opacity in a 5x5 window at the joint's
   projection against the human rendered alone there (over half, with the human alone covering over 0.2),
   recomputed every ``visibility_every`` epochs;
8. the merged gradient updates the motion by a lazy Adam (only the chunk's frames' moments advance), the
   rate halved every ``halve_every`` epochs.

Ablations (the flags of ``monocap refine`` and ``bench refine``): ``prior`` False drops L_ref (and merging);
``merge`` False sums the gradients; ``scene`` False renders the human alone and scores it inside the person
mask (and its alpha against the mask), 002's "estimated mask instead of scene radiance"; ``calibrate`` False
uses given depth as it is; the mode's ``perturb`` False the plain mode.
"""

import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch

from monocap.errors import RefineError
from monocap.geometry import resized_intrinsics
from monocap.refine.background import Background, ModeConfig, dilate_masks, frame_subset, scene_mode
from monocap.refine.depth import DepthEvidence, GeometricDepthConfig, calibrate_polyline
from monocap.refine.human import HumanGaussians
from monocap.refine.merge import merge_gradients
from monocap.refine.scene import SceneConfig, fit_scene
from monocap.render.raster import rasterize
from monocap.splat.project import project_gaussians
from monocap.splat.raster import composite, gaussian_colors

#: The largest share of the image the background may leave unseen (the person always there) for a refinement.
MAX_UNSEEN = 0.5
#: Frames of a given per-frame depth used for its calibration and the scene's depth (evenly spaced).
DEPTH_FRAMES = 60


@dataclass(frozen=True)
class RefineConfig:
    """scale: working size relative to the video's. epochs: passes over the clip; chunk: consecutive frames
    per step. lr: the motion's Adam rate (radians for rotations, metres for translations), halved every
    ``halve_every`` epochs; lr_appearance: the human Gaussians' rate. ref_weight: L_ref's weight; cagrad_c:
    the merging neighbourhood's radius. prior, merge, scene, calibrate: see the module docstring (ablations).
    visibility_every: epochs between visibility updates."""

    scale: float = 1.0
    epochs: int = 8
    chunk: int = 4
    lr: float = 5e-3
    halve_every: int = 3
    lr_appearance: float = 1e-3
    ref_weight: float = 0.05
    cagrad_c: float = 0.5
    prior: bool = True
    merge: bool = True
    scene: bool = True
    calibrate: bool = True
    visibility_every: int = 2
    window: int = 300
    seed: int = 0
    mode: ModeConfig = field(default_factory=ModeConfig)
    scene_fit: SceneConfig = field(default_factory=SceneConfig)
    geometry: GeometricDepthConfig = field(default_factory=GeometricDepthConfig)


@dataclass
class RefineResult:
    """pose, translation: (T, J, 3), (T, 3) the refined motion (world frame). background: the recovered scene
    (full size). depth: (H, W) float32 the scene depth used, metres, at full size. scene, human: the Gaussians
    (scene in the world frame; human appearance per triangle). loss_rgb: per epoch, mean L_RGB. visible: (T, J)
    the last visibility. depth_summary: where the depth came from. seconds: per step name."""

    pose: np.ndarray
    translation: np.ndarray
    background: Background
    depth: np.ndarray
    scene: object
    human: HumanGaussians
    loss_rgb: list
    visible: np.ndarray
    depth_summary: dict
    seconds: dict


def _resize(img: np.ndarray, size: tuple[int, int], nearest: bool = False) -> np.ndarray:
    import cv2

    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA
    return cv2.resize(img, size, interpolation=interp)


def body_vertices(model, pose: torch.Tensor, shape: torch.Tensor, translation: torch.Tensor):
    """(vertices (B, V, 3), joints (B, J, 3)) world frame."""
    out = model(pose, shape, translation, with_vertices=True)
    return out.vertices, out.joints


class FaceColors:
    """Each triangle's mean colour in [0, 1] over the pixels where the fitted mesh shows it inside the person
    mask, gathered frame by frame (:meth:`add`); :meth:`mean` gives triangles never seen the mean of the
    seen ones."""

    def __init__(self, num_faces: int):
        self.total = np.zeros((num_faces, 3))
        self.count = np.zeros(num_faces)

    def add(self, frame: np.ndarray, face_ids: np.ndarray, mask: np.ndarray) -> None:
        sel = (face_ids >= 0) & mask
        ids = face_ids[sel]
        n = len(self.count)
        self.count += np.bincount(ids, minlength=n)
        for c in range(3):
            self.total[:, c] += np.bincount(ids, weights=frame[sel][:, c].astype(np.float64), minlength=n)

    def mean(self) -> np.ndarray:
        seen = self.count > 0
        colors = np.empty_like(self.total)
        colors[seen] = self.total[seen] / self.count[seen, None] / 255.0
        colors[~seen] = colors[seen].mean(axis=0) if seen.any() else 0.5
        return colors


class _LazyMomentum:
    """Momentum steps over the rows of a (T, ...) tensor (a frame's motion parameters) where only the rows of
    a step's chunk have a gradient: their momentum advances, the others are left as they are. The step is
    ``lr * m / sqrt(v)`` with one ``v`` for the whole clip: the mean square of the gradients of the first pass
    (``warmup`` updates), then held. Steps so stay proportional to each frame's gradient: a frame near its
    optimum moves little. (Adam's per-entry or per-frame normalisation, tried first, moves every frame by about
    the rate at every step whatever its gradient: from the true motion, 8 passes took the silhouette IoU from
    1.0 to 0.88 on the suite's walk.)"""

    def __init__(self, shape, warmup: int, beta: float = 0.9):
        self.m = torch.zeros(shape, dtype=torch.float64)
        self.sum_sq, self.count, self.warmup, self.beta = 0.0, 0, warmup, beta

    def step(self, rows: torch.Tensor, grad: torch.Tensor, lr: float) -> torch.Tensor:
        """The update (to subtract) for ``rows`` given their gradient (len(rows), ...)."""
        if self.count < self.warmup:
            self.sum_sq += float(grad.pow(2).flatten(1).mean(1).sum())
            self.count += len(rows)
        v = self.sum_sq / max(self.count, 1)
        self.m[rows] = self.beta * self.m[rows] + (1 - self.beta) * grad
        return lr * self.m[rows] / (np.sqrt(v) + 1e-30)


class SceneView:
    """The static scene's Gaussians projected once into the static camera (no gradient), so that each frame
    renders only the human's projection and the scene Gaussians that touch its crop.

    scene: :class:`~monocap.splat.Gaussians` or None (no scene: the human alone on black). view (4, 4), K (3, 3),
    w x h: the working camera."""

    def __init__(self, scene, view: torch.Tensor, K: torch.Tensor, w: int, h: int):
        self.scene, self.view, self.K, self.w, self.h = scene, view, K, w, h
        if scene is not None:
            with torch.no_grad():
                self.proj = project_gaussians(scene.means, scene.quats, scene.scales, view, K, w, h, 0.05)
                self.rgb = gaussian_colors(scene.colors, scene.means, view)
                lo = self.proj.means2d - self.proj.extents
                hi = self.proj.means2d + self.proj.extents
                self.box = torch.cat([lo, hi], dim=-1)  # x0 y0 x1 y1

    def crop_camera(self, box: tuple[int, int, int, int]) -> torch.Tensor:
        x0, y0, _, _ = box
        K = self.K.clone()
        K[0, 2] -= x0
        K[1, 2] -= y0
        return K

    def render(self, means, quats, scales, colors, opacity: float, box, with_scene: bool = True, black_scene=False):
        """Render the crop ``box`` = (x0, y0, x1, y1) (exclusive ends) of the frame: human Gaussians (N, ...)
        with the scene's in front of and behind them. Returns the :class:`~monocap.splat.raster.SplatRender`
        of the crop."""
        x0, y0, x1, y1 = box
        cw, ch = x1 - x0, y1 - y0
        Kc = self.crop_camera(box)
        hp = project_gaussians(means, quats, scales, self.view, Kc, cw, ch, 0.05)
        h_opac = torch.full((len(means),), opacity)
        if self.scene is None or not with_scene:
            return composite(hp, h_opac, colors, cw, ch, torch.zeros(3))
        b = self.box
        sel = self.proj.valid & (b[:, 2] >= x0) & (b[:, 0] <= x1 - 1) & (b[:, 3] >= y0) & (b[:, 1] <= y1 - 1)
        shift = torch.tensor([x0, y0], dtype=self.proj.means2d.dtype)
        from monocap.splat.project import Projected

        proj = Projected(
            torch.cat([self.proj.means2d[sel] - shift, hp.means2d]),
            torch.cat([self.proj.conics[sel], hp.conics]),
            torch.cat([self.proj.depths[sel], hp.depths]),
            torch.cat([self.proj.extents[sel], hp.extents]),
            torch.cat([self.proj.valid[sel], hp.valid]),
        )
        opac = torch.cat([self.scene.opacities[sel], h_opac])
        scene_rgb = torch.zeros_like(self.rgb[sel]) if black_scene else self.rgb[sel]
        return composite(proj, opac, torch.cat([scene_rgb, colors]), cw, ch, torch.zeros(3))

    def person_box(self, points_cam: np.ndarray, mask: np.ndarray | None, pad: float = 0.15):
        """(x0, y0, x1, y1) around the projected ``points_cam`` (N, 3) and the person ``mask`` (H, W), padded
        by ``pad`` of its size, inside the image."""
        K = self.K.double().numpy()
        z = np.maximum(points_cam[:, 2], 1e-3)
        u = K[0, 0] * points_cam[:, 0] / z + K[0, 2]
        v = K[1, 1] * points_cam[:, 1] / z + K[1, 2]
        xs, ys = [u.min(), u.max()], [v.min(), v.max()]
        if mask is not None and mask.any():
            rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
            xs += [cols[0], cols[-1]]
            ys += [rows[0], rows[-1]]
        bw, bh = max(xs) - min(xs), max(ys) - min(ys)
        x0 = int(np.clip(np.floor(min(xs) - pad * bw - 4), 0, self.w - 1))
        x1 = int(np.clip(np.ceil(max(xs) + pad * bw + 5), x0 + 1, self.w))
        y0 = int(np.clip(np.floor(min(ys) - pad * bh - 4), 0, self.h - 1))
        y1 = int(np.clip(np.ceil(max(ys) + pad * bh + 5), y0 + 1, self.h))
        return x0, y0, x1, y1


def joint_visibility(sv: SceneView, human, vertices, joints, faces, masks=None) -> np.ndarray:
    """(B, J) bool: joint j of frame b is visible (see the module docstring, step 7). vertices (B, V, 3),
    joints (B, J, 3) world."""
    vis = np.zeros(joints.shape[:2], dtype=bool)
    view = sv.view.double().numpy()
    with torch.no_grad():
        for b in range(len(vertices)):
            means, quats = human.posed(vertices[b : b + 1], faces)
            means, quats = means[0], quats[0]
            scales = human.log_scales.exp()
            ones = torch.zeros(len(means), 3)
            ones[:, 0] = 1
            cam_v = means.double().numpy() @ view[:3, :3].T + view[:3, 3]
            box = sv.person_box(cam_v, None if masks is None else masks[b])
            alone = sv.render(means, quats, scales, ones, human.opacity, box, with_scene=False)
            share = (
                alone
                if sv.scene is None
                else sv.render(means, quats, scales, ones, human.opacity, box, black_scene=True)
            )
            cam = joints[b].double().numpy() @ view[:3, :3].T + view[:3, 3]
            K = sv.crop_camera(box).double().numpy()
            uv = (cam[:, :2] / np.maximum(cam[:, 2:], 1e-6)) @ K[:2, :2].T + K[:2, 2]
            a = alone.rgb[..., 0].numpy()
            s = share.rgb[..., 0].numpy()
            for j, (u, v) in enumerate(uv):
                x, y = round(float(u)), round(float(v))
                if cam[j, 2] <= 0.05 or not (0 <= x < a.shape[1] and 0 <= y < a.shape[0]):
                    continue
                ys, xs = slice(max(y - 2, 0), y + 3), slice(max(x - 2, 0), x + 3)
                human_alone = float(a[ys, xs].mean())
                vis[b, j] = human_alone > 0.2 and float(s[ys, xs].mean()) > 0.5 * human_alone
    return vis


class ArrayFrames:
    """Frames held in memory, (T, H, W, 3) uint8, served by index (the interface :func:`refine_motion` reads)."""

    def __init__(self, frames: np.ndarray):
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
            raise RefineError(f"frames: expected (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
        self.frames = frames

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def size(self) -> tuple[int, int]:
        return self.frames.shape[2], self.frames.shape[1]

    def get(self, indices: np.ndarray) -> np.ndarray:
        return self.frames[np.asarray(indices)]


class VideoFrames:
    """A video's selected frames decoded on demand (increasing indices in one pass; a request for earlier
    frames restarts the decoder), so a long clip is never held whole."""

    def __init__(self, video):
        from monocap.video import iter_frames

        self.video, self._iter_frames = video, iter_frames
        self._it, self._next = None, 0

    def __len__(self) -> int:
        return self.video.num_frames

    @property
    def size(self) -> tuple[int, int]:
        return self.video.width, self.video.height

    def get(self, indices: np.ndarray) -> np.ndarray:
        indices = np.asarray(indices)
        out = np.empty((len(indices), self.video.height, self.video.width, 3), dtype=np.uint8)
        order = np.argsort(indices, kind="stable")
        for k in order:
            i = int(indices[k])
            if self._it is None or i < self._next:
                self._it, self._next = self._iter_frames(self.video), 0
            while self._next <= i:
                frame = next(self._it)
                self._next += 1
            out[k] = frame
        return out


def refine_motion(
    frames,
    masks: np.ndarray,
    motion,
    camera,
    model,
    config: RefineConfig | None = None,
    depth: np.ndarray | None = None,
    motion_prior=None,
    progress=None,
) -> RefineResult:
    """Refine ``motion`` (a :class:`~monocap.types.Motion`, world frame) seen by the static ``camera`` in
    ``frames`` ((T, H, W, 3) uint8, or a :class:`VideoFrames`) with the detector's person ``masks`` (T, H, W)
    bool. ``depth``: (1 or T, H, W) metres, NaN invalid, or None for the geometric default. ``motion_prior``:
    a MotionPrior (None: no L_ref). ``progress``: called with (step name, done, total).

    Bounded memory: the scene is built from at most ``config.mode.max_frames`` evenly spaced frames, and the
    motion is refined in windows of ``config.window`` frames (the human's appearance carried across them), so a
    long clip is never decoded whole."""
    config = config or RefineConfig()
    if not camera.static:
        raise RefineError(
            "refinement (002) needs a static camera: this run's camera moves (its record is not static); "
            "the scene cannot be recovered as one background image"
        )
    if isinstance(frames, np.ndarray):
        frames = ArrayFrames(frames)
    t_len = len(frames)
    width, height = frames.size
    if masks is None:
        raise RefineError("refinement needs the person masks: the detections hold none (detect with masks)")
    if masks.shape != (t_len, height, width) or motion.num_frames != t_len:
        raise RefineError(
            f"frames ({t_len} of {width}x{height}), masks {masks.shape} and motion ({motion.num_frames} frames) "
            "disagree"
        )
    if depth is not None and (
        depth.ndim != 3 or depth.shape[0] not in (1, t_len) or depth.shape[1:] != (height, width)
    ):
        raise RefineError(f"depth: expected (1 or {t_len}, {height}, {width}), got {depth.shape}")
    seconds: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name):
        nonlocal clock
        now = time.perf_counter()
        seconds[name] = round(seconds.get(name, 0.0) + now - clock, 2)
        clock = now

    torch.manual_seed(config.seed)
    K = np.asarray(camera.K, dtype=np.float64)
    view_np = camera.world_to_cam[0]
    w, h = max(1, round(width * config.scale)), max(1, round(height * config.scale))
    Kw = resized_intrinsics(K, (width, height), (w, h))
    dtype = model.dtype
    shape_t = torch.as_tensor(motion.shape[:1], dtype=dtype)
    pose0 = torch.as_tensor(motion.pose, dtype=torch.float64)
    trans0 = torch.as_tensor(motion.translation, dtype=torch.float64)
    faces = torch.as_tensor(np.asarray(model.faces, dtype=np.int64))
    view = torch.as_tensor(view_np, dtype=torch.float32)
    Kt = torch.as_tensor(Kw, dtype=torch.float32)

    def small_frames(idx):
        f = frames.get(idx)
        return f if (w, h) == (width, height) else np.stack([_resize(x, (w, h)) for x in f])

    def small_masks(idx):
        m = masks[np.asarray(idx)]
        if (w, h) == (width, height):
            return m
        return np.stack([_resize(x.astype(np.uint8), (w, h), nearest=True) > 0 for x in m])

    def mesh_cam(idx):
        with torch.no_grad():
            verts = []
            for s in range(0, len(idx), 32):
                i = torch.as_tensor(idx[s : s + 32])
                v, _ = body_vertices(model, pose0[i].to(dtype), shape_t, trans0[i].to(dtype))
                verts.append(v.double().numpy() @ view_np[:3, :3].T + view_np[:3, 3])
        return np.concatenate(verts)

    # 1. the static scene, from a subset of the frames
    sub = frame_subset(t_len, config.mode.max_frames)
    f_sub = frames.get(sub)
    bg = scene_mode(f_sub, masks[sub], config.mode)
    if bg.never_seen.mean() > MAX_UNSEEN:
        raise RefineError(
            f"the background cannot be recovered: the person covers {100 * bg.never_seen.mean():.0f}% of the image "
            "in (nearly) every frame; refinement (002) needs the scene to show"
        )
    if (w, h) != (width, height):
        f_sub = np.stack([_resize(x, (w, h)) for x in f_sub])
    lap("background")
    # what the fitted body says, frame by frame: the scene's depth, the triangles' colours, calibration pairs
    evidence = DepthEvidence(h, w, config.geometry)
    colors = FaceColors(len(faces))
    calib = depth is not None and config.calibrate
    per_frame_depth = depth is not None and len(depth) == t_len
    depth_frames = sub[frame_subset(len(sub), DEPTH_FRAMES)] if per_frame_depth else sub[:0]
    pairs: list[tuple[np.ndarray, np.ndarray]] = []
    one_map = None if depth is None or per_frame_depth else _resize(depth[0], (w, h), nearest=True)
    cams = mesh_cam(sub)
    for k, t in enumerate(sub):
        bd, fid, _ = rasterize(cams[k], faces.numpy(), Kw, h, w)
        m = small_masks([t])[0]
        evidence.add(bd, m)
        colors.add(f_sub[k], fid, m)
        if calib:
            drawn = np.isfinite(bd) & m
            if per_frame_depth and t in depth_frames:
                d = _resize(depth[t], (w, h), nearest=True)
                pairs.append((d[drawn], bd[drawn]))
            elif one_map is not None:
                pairs.append(_contact_pairs(one_map, bd[None], drawn[None]))
    del cams, f_sub
    lap("fitted_mesh")
    # 2. depth
    summary: dict = {}
    if depth is None:
        scene_depth, summary = evidence.depth(Kw, view_np)
        summary["source"] = "geometry (ground plane and the person's motion)"
    else:
        maps = (
            np.stack([_resize(depth[t], (w, h), nearest=True) for t in depth_frames])
            if per_frame_depth
            else one_map[None]
        )
        line = None
        if calib:
            src = np.concatenate([p[0] for p in pairs])
            tgt = np.concatenate([p[1] for p in pairs])
            line = calibrate_polyline(maps, src, tgt)
            maps = line(maps).astype(np.float32)
            summary["polyline"] = {"knots": line.knots.round(4).tolist(), "values": line.values.round(4).tolist()}
        summary["source"] = "given" + (", calibrated" if calib else ", not calibrated")
        if per_frame_depth:
            away = ~dilate_masks(small_masks(depth_frames), 2)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # pixels the person covers in every frame
                scene_depth = np.nanmedian(np.where(away, maps, np.nan), axis=0)
                holes = ~np.isfinite(scene_depth)
                if holes.any():
                    scene_depth[holes] = np.nanmedian(maps, axis=0)[holes]
        else:
            scene_depth = maps[0]
        scene_depth = scene_depth.astype(np.float32)
        del maps
    lap("depth")
    # 3. scene radiance
    scene = None
    if config.scene:
        scene, _ = fit_scene(_resize(bg.image, (w, h)) / 255.0, scene_depth, Kw, view_np, config.scene_fit)
    lap("scene")
    # 4. human radiance
    with torch.no_grad():
        rest = model(model.zero_pose(1), shape_t, with_vertices=True).vertices[0]
    human = HumanGaussians.on_mesh(rest, faces, torch.as_tensor(colors.mean()))
    for p in human.parameters():
        p.requires_grad_(True)
    app_opt = torch.optim.Adam(
        [
            {"params": [human.colors, human.log_scales], "lr": config.lr_appearance},
            {"params": [human.local], "lr": config.lr_appearance * 0.1},
        ]
    )
    lap("human")
    # 6. the prior's reference
    j_ref = None
    if config.prior and motion_prior is not None:
        from monocap.priors.motion import denoise

        ref = denoise(motion, None, motion_prior, body=model)
        with torch.no_grad():
            j_ref = model(torch.as_tensor(ref.pose, dtype=dtype), shape_t,
                          torch.as_tensor(ref.translation, dtype=dtype)).joints.double()  # fmt: skip
    lap("prior")
    # 5-8. the motion, window by window
    d_pose = torch.zeros_like(pose0)
    d_trans = torch.zeros_like(trans0)
    step_pose = _LazyMomentum(tuple(pose0.shape), min(t_len, config.window))
    step_trans = _LazyMomentum(tuple(trans0.shape), min(t_len, config.window))
    sv = SceneView(scene, view, Kt, w, h)
    rng = np.random.default_rng(config.seed)
    visible = np.ones((t_len, model.num_joints), dtype=bool)
    losses = np.zeros(config.epochs)
    windows = [np.arange(s, min(s + config.window, t_len)) for s in range(0, t_len, config.window)]
    total_steps = config.epochs * sum(-(-len(win) // config.chunk) for win in windows)
    done = 0
    use_ref = j_ref is not None
    for win in windows:
        targets = small_frames(win)
        wmasks = small_masks(win)
        chunks = [win[s : s + config.chunk] for s in range(0, len(win), config.chunk)]
        for epoch in range(config.epochs):
            lr = config.lr * 0.5 ** (epoch // max(config.halve_every, 1))
            if use_ref and config.merge and epoch % max(config.visibility_every, 1) == 0:
                with torch.no_grad():
                    for s in range(0, len(win), 16):
                        idx = torch.as_tensor(win[s : s + 16])
                        v, j = body_vertices(
                            model, (pose0 + d_pose)[idx].to(dtype), shape_t, (trans0 + d_trans)[idx].to(dtype)
                        )
                        visible[idx.numpy()] = joint_visibility(sv, human, v, j, faces, wmasks[s : s + 16])
            for c in rng.permutation(len(chunks)):
                idx = torch.as_tensor(chunks[c])
                local = idx.numpy() - win[0]
                dp = d_pose[idx].clone().requires_grad_(True)
                dt = d_trans[idx].clone().requires_grad_(True)
                verts, joints = body_vertices(model, (pose0[idx] + dp).to(dtype), shape_t, (trans0[idx] + dt).to(dtype))
                loss_rgb = _appearance_loss(sv, human, verts, faces, targets[local], wmasks[local], view_np,
                                            config.scene, w * h)  # fmt: skip
                app_opt.zero_grad()
                if use_ref:
                    jr, jp = j_ref[idx], joints.double()
                    loss_ref = (jp - jr).abs().sum(-1).mean()
                    if len(idx) > 1:
                        loss_ref = loss_ref + (torch.diff(jp, dim=0) - torch.diff(jr, dim=0)).abs().sum(-1).mean()
                    gp_pose, gp_trans = torch.autograd.grad(config.ref_weight * loss_ref, [dp, dt], retain_graph=True)
                loss_rgb.backward()
                ga_pose, ga_trans = dp.grad, dt.grad
                app_opt.step()
                with torch.no_grad():
                    human.local /= human.local.norm(dim=-1, keepdim=True)
                if use_ref:
                    ga = torch.cat([ga_pose, torch.zeros_like(ga_pose)], dim=-1)
                    gp = torch.cat([gp_pose, torch.zeros_like(gp_pose)], dim=-1)
                    ga[:, 0, 3:] = ga_trans
                    gp[:, 0, 3:] = gp_trans
                    g = merge_gradients(ga, gp, torch.as_tensor(visible[idx.numpy()]), config.cagrad_c, config.merge)
                    g_pose, g_trans = g[..., :3], g[:, 0, 3:]
                else:
                    g_pose, g_trans = ga_pose, ga_trans
                with torch.no_grad():
                    d_pose[idx] -= step_pose.step(idx, g_pose.double(), lr)
                    d_trans[idx] -= step_trans.step(idx, g_trans.double(), lr)
                losses[epoch] += float(loss_rgb.detach()) * len(idx) / t_len
                done += 1
                if progress is not None:
                    progress("refine", done, total_steps)
        del targets, wmasks
    lap("optimize")
    full_depth = _resize(scene_depth, (width, height), nearest=True).astype(np.float32)
    return RefineResult(
        pose=(pose0 + d_pose).numpy(), translation=(trans0 + d_trans).numpy(), background=bg, depth=full_depth,
        scene=scene, human=human, loss_rgb=losses.tolist(), visible=visible, depth_summary=summary, seconds=seconds,
    )  # fmt: skip


def _appearance_loss(sv, human, verts, faces, targets, masks, view_np, with_scene, n_pixels):
    """L_RGB of a chunk (eq. 6): each frame's crop around the person rendered (scene and human together) and
    compared with the frame, summed over the crop's pixels and divided by the image's (so pixels outside the
    crop, where the human does not reach, count as their constant error: a mean over the image, up to a
    constant), averaged over the chunk's frames. Without the scene: the human alone, scored inside the person
    mask, plus its alpha against the mask (the ablation)."""
    scales = human.log_scales.exp()
    colors = human.colors.clamp(0, 1)
    loss = 0.0
    for b in range(len(verts)):
        means, quats = human.posed(verts[b : b + 1], faces)
        cam_v = means[0].detach().double().numpy() @ view_np[:3, :3].T + view_np[:3, 3]
        x0, y0, x1, y1 = box = sv.person_box(cam_v, masks[b])
        out = sv.render(means[0], quats[0], scales, colors, human.opacity, box)
        target = torch.as_tensor(targets[b, y0:y1, x0:x1], dtype=torch.float32) / 255.0
        if with_scene:
            loss = loss + (out.rgb - target).pow(2).sum() / (3 * n_pixels)
        else:
            m = torch.as_tensor(masks[b, y0:y1, x0:x1], dtype=torch.float32)
            err = (out.rgb - target).pow(2).mean(-1) * m + (out.alpha - m).pow(2)
            loss = loss + err.sum() / n_pixels
    return loss / len(verts)


def _contact_pairs(depth_map: np.ndarray, body_depth: np.ndarray, drawn: np.ndarray):
    """For one clip-level depth map (the scene without the person): the pixels just below the body's lowest
    drawn pixel in each frame (the floor where the feet stand) against the body's depth there."""
    src, tgt = [], []
    h = depth_map.shape[0]
    for t in range(len(body_depth)):
        rows = np.flatnonzero(drawn[t].any(axis=1))
        if len(rows) == 0:
            continue
        y = rows[-1]
        xs = np.flatnonzero(drawn[t, y])
        y2 = min(y + 1, h - 1)
        src.extend(depth_map[y2, xs].tolist())
        tgt.extend(body_depth[t, y, xs].tolist())
    return np.asarray(src), np.asarray(tgt)
