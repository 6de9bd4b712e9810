"""001's online reconstruction: tracking and mapping of a Gaussian scene and a Gaussian avatar, then the final
refinement over every keyframe (D.2, D.3, G.1).

Per frame t (after the first):

1. **Tracking**: the camera (a rotation-vector and translation offset on its initial pose) and the person's
   pose (root orientation and translation, local joint rotations) by Adam for ``track_iters`` steps with
   001's rates (3e-3, 1e-3, 1e-2, 1e-3) on ``w_rgb L1(rgb) + w_flow L1(flow) + w_sil L1(silhouette) +
   w_kp L_kp``. The rendering is the scene and the avatar together; the silhouette is the avatar's share of
   it (the occlusion-aware silhouette of 001's G.2: a second pass of the same Gaussians in the same order
   with feature 1 on the avatar, 0 on the scene) against the detector's mask; the flow is a third feature
   pair in that pass: each Gaussian's screen displacement from its place at t - 1 (the map's scene with the
   camera of t - 1, the avatar posed as tracked at t - 1), blended like colour, against OpenCV's DIS flow
   from frame t to t - 1 where the rendering covers the pixel; L_kp the confidence-weighted squared pixel
   error of the body model's keypoints. The camera starts from the last tracked pose moved by the initial
   camera path's step (the moving-camera pipeline's track), the pose from the initial fit. On the CPU the
   deformation network is evaluated once per frame at the initial pose and held fixed while the pose is
   tracked (its gradient with respect to the pose is not followed).
2. **Keyframes** (:mod:`monocap.online.keyframes`).
3. **Mapping** on a new keyframe: ``map_iters`` steps, each on one keyframe of the window drawn in turn, of
   ``m_rgb L1 + m_sil L1(silhouette) + m_depth L1(depth) + m_lbs L_LBS + m_center L_center + m_deform
   L_deform`` over the scene Gaussians, the avatar (Gaussians, LBS offsets, network) and the window's
   cameras and poses at the reduced rates (1.5e-3, 5e-4, 1e-4, 1e-5); the oldest keyframe's camera stays
   fixed (the gauge). Two stages (D.2): the first half without the deformation network, the second with it.
   The depth term's target is the initial depth of the keyframe (see ``seed``). The scene is densified and
   pruned as 3DGS (accumulated screen-space gradient, clone small / split large, prune transparent), the
   avatar is not (D.3). New scene Gaussians are seeded where a new keyframe's rendering leaves the
   background uncovered.
4. **Final refinement**: ``final_epochs`` passes over all keyframes, the Gaussians and the network only
   (G.1), in two stages.

Tracking and mapping run in one thread, interleaved (a new keyframe mapped before the next frame is tracked),
or with ``concurrency`` as 001 runs them: mapping beside tracking, which it hands a frozen copy of the map
(:class:`MapView`) every ``sync_every`` (20) of its iterations and after each keyframe's mapping; the first
keyframe is mapped before tracking starts. ``threads``: mapping in a second thread of this process (the two
share the interpreter's lock and PyTorch's thread pool). ``processes``: mapping in a second process (spawned,
so no OpenMP runtime is forked), each of the two with one PyTorch and one rasterizer thread; new keyframes go
to it and the map (scene, avatar, the keyframes' cameras and poses) comes back pickled through
``multiprocessing`` queues, and when tracking ends the mapping process hands back its whole state (the scene,
the avatar and its optimiser, every keyframe) for the final refinement here.

Depth (what replaces ODHSR's monocular depth network, which cannot be had here): a new keyframe's depth comes
from the moving-camera tracker's triangulated background points, put in the run's metric world (the scale the
fit gave the camera's path from the person's body: :func:`tracked_points_world`), interpolated over the image
(:func:`points_depth`); where the tracker counted the path as a rotation only (no metric depth) or fewer than
30 of its points are seen, from a floor and a wall: the world's ground plane (y = 0, from the fit's feet)
where a pixel's ray meets it nearer than ``far`` (the person's distance plus ``wall_margin``), else a wall
facing the camera at ``far``. It seeds the scene's new Gaussians and is the mapping's depth target (weight
0.001). Tracking's disparity term (``w_disp``, 0.001) compares the rendered disparity with the same depth
made for every tracked frame, seen from the frame's initial camera (the last tracked pose moved by the
moving-camera pipeline's step), on the background pixels the map covers.

Ablations (``ablate``): ``human_masked`` (no avatar: the person's pixels left out of every loss, as 001's
Table 5), ``no_ao``, ``no_deform``, ``no_pose``, ``no_time``, ``no_pretrain`` (Table 7), ``floor_depth``
(the floor-and-wall depth everywhere, not the triangulated points), ``no_disp`` (tracking without the
disparity term).
"""

import math
import pickle
import queue
import threading
import time as _time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from monocap.errors import MonocapError
from monocap.geometry import rotvec_to_matrix
from monocap.online.avatar import Avatar, AvatarConfig, Rig, pose_state
from monocap.online.keyframes import Keyframe, KeyframeConfig, KeyframeWindow
from monocap.online.losses import center_loss, deform_loss, disparity_loss, lbs_label, lbs_loss, nearest_vertices
from monocap.splat.project import project_gaussians, quat_to_matrix
from monocap.splat.raster import composite

CONCURRENCY = ("none", "threads", "processes")
ABLATIONS = ("human_masked", "no_ao", "no_deform", "no_pose", "no_time", "no_pretrain", "floor_depth", "no_disp")


class ReconstructError(MonocapError):
    """The online reconstruction cannot run on this input (static camera, too short, no person)."""


def _adam(params, **kwargs) -> torch.optim.Adam:
    """Adam with PyTorch's fused CPU kernel (one pass over each parameter per step): a pretraining step, whose
    Adam runs over the hash tables' 8.4M entries, 0.32 s against 0.40 s (one thread, the other core busy),
    the same losses to 6 digits over 7 steps. A lazy Adam over the rows a step looks up (``SparseAdam``) was
    slower: 0.62 s, most of it coalescing the sparse gradient."""
    return torch.optim.Adam(params, fused=True, **kwargs)


@dataclass(frozen=True)
class ReconstructConfig:
    """Iterations, weights and rates (001's D.3 unless said). ``scene_stride``: pixels between seeded scene
    Gaussians at the working size. ``densify_every``, ``grad_threshold``, ``prune_opacity``: 3DGS's rules in
    pixels (mean screen-space gradient norm over the steps a Gaussian was seen); the avatar's densification
    (final refinement only) every ``densify_human_every`` steps over its first half, splitting Gaussians
    larger than ``avatar_split`` metres, up to ``max_avatar`` times the initial count. ``max_keyframes``: the
    keyframes whose images are kept for the final refinement (beyond it every other one outside the window is
    let go: memory bounded on long clips). ``pretrain_iters`` /
    ``pretrain_batch``: the deformation network's pretraining (D.2) steps and Gaussians per step."""

    track_iters: int = 100
    map_iters: int = 40
    final_epochs: int = 100
    pretrain_iters: int = 5000
    pretrain_batch: int = 4096
    pose_noise: float = 0.1
    w_rgb: float = 1.0
    w_flow: float = 1.0
    w_disp: float = 0.001
    w_sil: float = 0.1
    w_kp: float = 1e-4
    m_rgb: float = 1.0
    m_sil: float = 1.0
    m_depth: float = 0.001
    m_lbs: float = 100.0
    m_center: float = 10.0
    m_deform: float = 0.001
    lr_track: tuple[float, float, float, float] = (3e-3, 1e-3, 1e-2, 1e-3)
    lr_map: tuple[float, float, float, float] = (1.5e-3, 5e-4, 1e-4, 1e-5)
    lr_net: float = 1e-4
    lr_means: float = 1.6e-4  # 3DGS's position rate, times the scene's extent
    lr_scales: float = 5e-3
    lr_quats: float = 1e-3
    lr_opacity: float = 5e-2
    lr_colors: float = 2.5e-3 * 4
    lr_lbs: float = 1e-3
    scene_stride: int = 4
    wall_margin: float = 2.0
    densify_every: int = 20
    grad_threshold: float = 0.0002 * 320
    prune_opacity: float = 0.005
    max_scene: int = 60_000
    densify_human_every: int = 100
    avatar_split: float = 0.01
    max_avatar: float = 1.5
    max_keyframes: int = 300
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    avatar: AvatarConfig = field(default_factory=AvatarConfig)
    ablate: tuple[str, ...] = ()
    concurrency: str = "none"
    sync_every: int = 20
    seed: int = 0

    def __post_init__(self) -> None:
        if self.concurrency not in CONCURRENCY:
            raise ReconstructError(f"unknown concurrency {self.concurrency!r}; choose from {', '.join(CONCURRENCY)}")
        unknown = [a for a in self.ablate if a not in ABLATIONS]
        if unknown:
            raise ReconstructError(f"unknown ablation {unknown}; choose from {', '.join(ABLATIONS)}")


@dataclass
class Inputs:
    """What the reconstruction works on, at the working size. frames: (T, H, W, 3) uint8 (anything indexable by
    frame: an array, or frames decoded on demand); masks: (T, H, W) bool person masks, likewise; keypoints:
    (T, 23, 3) pixels + confidence; K (3, 3); world_to_cam: (T, 4, 4) the initial camera path; pose (T, J, 3),
    translation (T, 3): the initial fit in the same world (ground y = 0); shape (S,); fps; points: (P, 3)
    triangulated background points in that world, metres (:func:`tracked_points_world`), or None."""

    frames: object
    masks: object
    keypoints: np.ndarray
    K: np.ndarray
    world_to_cam: np.ndarray
    pose: np.ndarray
    translation: np.ndarray
    shape: np.ndarray
    fps: float
    points: np.ndarray | None = None


class Scene:
    """The scene's Gaussians as leaf tensors (means, log_scales, quats, colors, opacity logits) with ids."""

    def __init__(self) -> None:
        self.means = torch.zeros(0, 3)
        self.log_scales = torch.zeros(0, 3)
        self.quats = torch.zeros(0, 4)
        self.colors = torch.zeros(0, 3)
        self.logits = torch.zeros(0)
        self.ids = np.zeros(0, dtype=np.int64)
        self.next_id = 0
        self.grad_sum = torch.zeros(0)
        self.grad_count = torch.zeros(0)

    def __len__(self) -> int:
        return len(self.means)

    def tensors(self) -> list[torch.Tensor]:
        return [self.means, self.log_scales, self.quats, self.colors, self.logits]

    def set(self, tensors, ids) -> None:
        self.means, self.log_scales, self.quats, self.colors, self.logits = (
            t.detach().clone().requires_grad_(True) for t in tensors
        )
        self.ids = ids
        self.grad_sum = torch.zeros(len(ids))
        self.grad_count = torch.zeros(len(ids))

    def append(self, means: np.ndarray, sigma: np.ndarray, colors: np.ndarray) -> None:
        n = len(means)
        q = torch.zeros(n, 4)
        q[:, 0] = 1
        new = [torch.tensor(means, dtype=torch.float32), torch.log(torch.tensor(sigma, dtype=torch.float32)),
               q, torch.tensor(colors, dtype=torch.float32), torch.full((n,), math.log(0.9 / 0.1))]  # fmt: skip
        ids = np.concatenate([self.ids, np.arange(self.next_id, self.next_id + n)])
        self.next_id += n
        self.set([torch.cat([a.detach(), b]) for a, b in zip(self.tensors(), new, strict=True)], ids)


@dataclass
class MapView:
    """The map as tracking reads it: the scene and the avatar, either the live ones (one thread) or a copy the
    mapping thread or process publishes every ``sync_every`` of its iterations (``concurrency``)."""

    scene: "Scene"
    avatar: Avatar
    stage_two: bool


def snapshot_scene(scene: "Scene") -> "Scene":
    twin = Scene()
    twin.means, twin.log_scales, twin.quats, twin.colors, twin.logits = (t.detach().clone() for t in scene.tensors())
    twin.ids = scene.ids.copy()
    return twin


def _viewmat(rot: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
    top = torch.cat([rot, trans[:, None]], dim=1)
    return torch.cat([top, torch.tensor([[0.0, 0.0, 0.0, 1.0]])], dim=0)


class CameraParam:
    """A camera pose as a learnable offset on a base pose: R = exp(d_rot) R0, t = t0 + d_t."""

    def __init__(self, world_to_cam: np.ndarray) -> None:
        self.r0 = torch.tensor(world_to_cam[:3, :3], dtype=torch.float32)
        self.t0 = torch.tensor(world_to_cam[:3, 3], dtype=torch.float32)
        self.d_rot = torch.zeros(3, requires_grad=True)
        self.d_t = torch.zeros(3, requires_grad=True)

    def viewmat(self) -> torch.Tensor:
        return _viewmat(rotvec_to_matrix(self.d_rot[None])[0] @ self.r0, self.t0 + self.d_t)

    def matrix(self) -> np.ndarray:
        with torch.no_grad():
            return self.viewmat().double().numpy()

    def centre(self) -> np.ndarray:
        m = self.matrix()
        return -m[:3, :3].T @ m[:3, 3]


class PoseParam:
    """A person's pose as learnable root (orientation, translation) and local rotations."""

    def __init__(self, pose: np.ndarray, translation: np.ndarray) -> None:
        self.root = torch.tensor(pose[:1], dtype=torch.float32, requires_grad=True)
        self.local = torch.tensor(pose[1:], dtype=torch.float32, requires_grad=True)
        self.transl = torch.tensor(translation, dtype=torch.float32, requires_grad=True)

    def pose(self) -> torch.Tensor:
        return torch.cat([self.root, self.local], dim=0)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            return self.pose().double().numpy(), self.transl.double().numpy()


@dataclass
class NewKeyframe:
    """A frame tracking made a keyframe, handed to mapping: its images (uint8 and tensors), keypoints, the
    tracked camera (4, 4), pose (J, 3) and translation (3,), and the window's frames after it joined."""

    frame: int
    image: np.ndarray
    mask: np.ndarray
    image_t: torch.Tensor
    mask_t: torch.Tensor
    keypoints: torch.Tensor
    camera: np.ndarray
    pose: np.ndarray
    translation: np.ndarray
    window: list[int]


@dataclass
class KeyframeData:
    """A keyframe as mapping uses it: image (H, W, 3) uint8, mask (H, W) bool, keypoints (23, 3), depth (H, W)
    the initial depth (metres), its camera and pose (learnable)."""

    frame: int
    image: torch.Tensor
    mask: torch.Tensor
    keypoints: torch.Tensor
    depth: torch.Tensor
    camera: CameraParam
    pose: PoseParam


def floor_wall_depth(K: np.ndarray, world_to_cam: np.ndarray, width: int, height: int, far: float) -> np.ndarray:
    """(H, W) depth of the floor (world y = 0) where a pixel's ray meets it nearer than ``far``, else ``far``."""
    from monocap.refine.depth import floor_depth

    d = floor_depth(K, world_to_cam, width, height)
    return np.where(np.isfinite(d) & (d > 0) & (d < far), d, far).astype(np.float32)


def tracked_points_world(track, camera) -> np.ndarray | None:
    """The camera tracker's triangulated background points (its unit, the first camera's frame) in the run's
    metric world: the run's camera is ``[R_c R | R_c t + s c]`` per frame for the tracker's ``[R_c | c]``, so
    frame 0 (the tracker's identity) gives ``R, t`` and a least-squares fit over the other frames the scale
    ``s``; a tracker's point ``X`` is then ``R^T (s X - t)``. None when the tracker counted the path as a
    rotation only (its points have no metric depth) or holds no points."""
    if track is None or track.rotation_only or len(track.points) == 0:
        return None
    if not (np.allclose(track.rotation[0], np.eye(3), atol=1e-6) and np.allclose(track.translation[0], 0)):
        return None
    rot, t = camera.rotation[0], camera.translation[0]
    pred = camera.translation - np.einsum("tij,j->ti", track.rotation, t)  # = s c_t
    denom = float((track.translation**2).sum())
    if denom < 1e-12:
        return None
    s = float((pred * track.translation).sum() / denom)
    if not np.isfinite(s) or s <= 0:
        return None
    return (s * track.points - t) @ rot


def points_depth(points: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray, width: int, height: int,
                 mask: np.ndarray, far: float, min_points: int = 30) -> np.ndarray | None:  # fmt: skip
    """(H, W) depth interpolated (linear inside the points' hull, nearest outside) from the triangulated points
    seen in this view away from the person (``mask`` dilated); None with fewer than ``min_points``."""
    from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

    cam = points @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    z = cam[:, 2]
    ok = z > 0.1
    uv = cam[ok, :2] / z[ok, None] * np.diag(K)[:2] + K[:2, 2]
    z = z[ok]
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= height - 1)
    uv, z = uv[inside], z[inside]
    person = _dilate(mask, 5)
    away = ~person[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]
    uv, z = uv[away], np.minimum(z[away], 2 * far)
    if len(z) < min_points:
        return None
    ys, xs = np.mgrid[0:height, 0:width]
    grid = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)
    depth = LinearNDInterpolator(uv, z)(grid)
    hole = ~np.isfinite(depth)
    depth[hole] = NearestNDInterpolator(uv, z)(grid[hole])
    return depth.reshape(height, width).astype(np.float32)


def seed_points(image: np.ndarray, depth: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray, keep: np.ndarray,
                stride: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """World points, sigmas and colours of one Gaussian per ``stride`` block where ``keep`` (H, W) is True."""
    from monocap.refine.depth import backproject

    h, w = depth.shape
    ys = np.arange(stride // 2, h, stride)
    xs = np.arange(stride // 2, w, stride)
    grid = np.ix_(ys, xs)
    sel = keep[grid]
    pts = backproject(depth.astype(np.float64), K, world_to_cam)[grid][sel]
    sigma = 0.6 * stride * depth[grid][sel] / K[0, 0]
    return pts, np.repeat(sigma[:, None], 3, axis=1), image[grid][sel].astype(np.float64) / 255.0


def sample_prior_poses(prior, n: int, num_joints: int, rng: np.random.Generator) -> np.ndarray:
    """(n, J, 3) poses with zero root and local rotations drawn from the GMM pose prior (trained on the
    motion-capture training clips; 001 draws from AMASS's BMLmovi)."""
    comp = rng.choice(len(prior.weights), size=n, p=prior.weights / prior.weights.sum())
    cov = np.linalg.inv(prior.precisions)
    out = np.zeros((n, num_joints, 3))
    for k in np.unique(comp):
        rows = np.flatnonzero(comp == k)
        body = rng.multivariate_normal(prior.means[k], cov[k], size=len(rows))
        out[rows, 1:] = body.reshape(len(rows), num_joints - 1, 3)
    return out


class OnlineReconstruction:
    """The state and steps of one reconstruction (see the module docstring)."""

    def __init__(self, inputs: Inputs, model, config: ReconstructConfig, prior=None, progress=None) -> None:
        self.inputs, self.model, self.config = inputs, model, config
        self.progress = progress or (lambda *a, **k: None)
        self.height, self.width = inputs.frames[0].shape[:2]
        self.K = torch.tensor(inputs.K, dtype=torch.float32)
        self.num_frames = len(inputs.world_to_cam)
        torch.manual_seed(config.seed)
        self.rng = np.random.default_rng(config.seed)
        self.human = "human_masked" not in config.ablate
        rig = Rig.from_model(model, inputs.shape)
        first = inputs.frames[0]
        colors = self._vertex_colors(rig, first)
        self.avatar = Avatar(rig, config.avatar, colors)
        self.scene = Scene()
        self.shape_t = torch.as_tensor(inputs.shape[None], dtype=model.dtype)
        self.cameras = np.zeros((self.num_frames, 4, 4))
        self.poses = np.zeros_like(inputs.pose)
        self.translations = np.zeros_like(inputs.translation)
        self.keyframes = KeyframeWindow(config.keyframes)
        self.kf_data: dict[int, KeyframeData] = {}
        self.depth_sources: dict[int, str] = {}
        self.prior = prior
        self.stage_two = False  # the deformation network joins after the first mapping's first stage
        self._lock = threading.Lock()
        self._published: MapView | None = None
        self._sink = None  # in the mapping process (``processes``): sends the map to tracking
        self._view_avatar: Avatar | None = None
        self.seconds = {"pretrain": 0.0, "tracking": 0.0, "mapping": 0.0, "final": 0.0}
        self.losses: dict[str, list[float]] = {"tracking": [], "mapping": [], "final": []}
        self._prev_gray = None
        self.avatar_neighbours = None
        self._initial_avatar = len(self.avatar)
        self.avatar_grad = (torch.zeros(len(self.avatar)), torch.zeros(len(self.avatar)))
        self._opt_avatar = self._avatar_optimizer()
        far = float(np.median(np.linalg.norm(
            np.einsum("tij,tj->ti", inputs.world_to_cam[:, :3, :3], inputs.translation)
            + inputs.world_to_cam[:, :3, 3], axis=-1)))  # fmt: skip
        self.far = far + config.wall_margin

    # ---------------------------------------------------------------- set-up
    def _vertex_colors(self, rig: Rig, image: np.ndarray) -> torch.Tensor:
        """Each rest vertex's colour from the first frame (the fitted mesh's projection; grey where unseen)."""
        from monocap.body.base import posed_vertices

        verts = next(posed_vertices(self.model, self.inputs.pose[:1], self.inputs.shape, self.inputs.translation[:1]))
        w2c = self.inputs.world_to_cam[0]
        cam = verts @ w2c[:3, :3].T + w2c[:3, 3]
        uv = cam[:, :2] / cam[:, 2:] * np.diag(self.inputs.K)[:2] + self.inputs.K[:2, 2]
        x = np.clip(np.round(uv[:, 0]).astype(int), 0, self.width - 1)
        y = np.clip(np.round(uv[:, 1]).astype(int), 0, self.height - 1)
        col = image[y, x].astype(np.float32) / 255.0
        mask = np.asarray(self.inputs.masks[0])[y, x]
        col[~mask] = 0.5
        return torch.tensor(col)

    def _avatar_optimizer(self) -> torch.optim.Optimizer:
        c, a = self.config, self.avatar
        return _adam([
            {"params": [a.means], "lr": c.lr_means}, {"params": [a.log_scales], "lr": c.lr_scales},
            {"params": [a.quats], "lr": c.lr_quats}, {"params": [a.opacity_logits], "lr": c.lr_opacity},
            {"params": [a.colors], "lr": c.lr_colors}, {"params": [a.lbs_offset], "lr": c.lr_lbs},
            {"params": list(a.net.parameters()), "lr": c.lr_net},
        ])  # fmt: skip

    def pretrain(self) -> None:
        """D.2: the network's outputs pulled to identity (L_deform) on random times and poses (the first
        frame's and the pose prior's, noise 0.1), ``pretrain_batch`` random Gaussians a step."""
        c = self.config
        if "no_pretrain" in c.ablate or c.pretrain_iters <= 0 or not self.human:
            return
        start = _time.perf_counter()
        net, a = self.avatar.net, self.avatar
        opt = _adam(net.parameters(), lr=1e-4)
        j = self.model.num_joints
        pool = self.inputs.pose[:1]
        if self.prior is not None:
            pool = np.concatenate([pool, sample_prior_poses(self.prior, 511, j, self.rng)])
        x = a.normalised_anchors()
        near = a.lbs_weights().detach() @ a.joint_near
        for it in range(c.pretrain_iters):
            idx = torch.randint(0, len(x), (min(c.pretrain_batch, len(x)),))
            pose = torch.tensor(pool[self.rng.integers(len(pool))] + self.rng.normal(0, c.pose_noise, (j, 3)),
                                dtype=torch.float32)  # fmt: skip
            t = float(self.rng.uniform())
            d = net.heads((net.hash_geo(x[idx]), net.hash_app(x[idx])), t, pose, near[idx])
            loss = deform_loss(d.d_mu, d.d_rot, d.ao)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if it % 50 == 0:
                self.progress("pretrain", it, c.pretrain_iters, float(loss.detach()))
        self.seconds["pretrain"] += _time.perf_counter() - start

    # ---------------------------------------------------------------- rendering
    def _deform(self, frame: int, pose: torch.Tensor, stage_two: bool, avatar: Avatar | None = None):
        c = self.config
        if not stage_two or ("no_deform" in c.ablate and "no_ao" in c.ablate):
            return None
        t = frame / max(self.num_frames - 1, 1)
        d = (avatar or self.avatar).deformation(t, pose, "no_pose" not in c.ablate, "no_time" not in c.ablate)
        if "no_deform" in c.ablate:
            d.d_mu = torch.zeros_like(d.d_mu)
            d.d_rot = torch.zeros_like(d.d_rot) + torch.tensor([1.0, 0, 0, 0])
        if "no_ao" in c.ablate:
            d.ao = torch.ones_like(d.ao)
        return d

    def render(self, viewmat: torch.Tensor, posed, flow_from=None, scene=None):
        """Render the scene (the live one, or ``scene``) and the posed avatar. Returns (rgb (H, W, 3), depth
        (H, W) expected, alpha (H, W), silhouette (H, W) or None, flow (H, W, 2) or None, the render, the
        projection)."""
        s = self.scene if scene is None else scene
        parts = [(s.means, quat_to_matrix(s.quats), s.log_scales.exp(),
                  torch.sigmoid(s.logits), s.colors.clamp(0, 1))]  # fmt: skip
        human = posed is not None
        if human:
            parts.append((posed.means, posed.rotations, posed.scales, posed.opacities, posed.colors))
        means, rotations, scales, opac, colors = (torch.cat(x) for x in zip(*parts, strict=True))
        proj = project_gaussians(means, None, scales, viewmat, self.K, self.width, self.height, rotations=rotations)
        out = composite(proj, opac, colors, self.width, self.height)
        sil = flow = None
        if human or flow_from is not None:  # one more pass: the avatar's share and the screen displacement
            is_h = torch.zeros(len(means), 1)
            is_h[len(s) :] = 1
            disp = torch.zeros(len(means), 2) if flow_from is None else flow_from - proj.means2d
            aux = composite(proj, opac, torch.cat([is_h, disp], dim=-1), self.width, self.height)
            sil = aux.rgb[..., 0] if human else None
            flow = aux.rgb[..., 1:] if flow_from is not None else None
        return out.rgb, out.expected_depth(), out.alpha, sil, flow, out, proj

    def _posed(self, pose: torch.Tensor, transl: torch.Tensor, deform, avatar: Avatar | None = None):
        return (avatar or self.avatar).posed(pose, transl, deform) if self.human else None

    def map_view(self) -> MapView:
        """What tracking reads now (see :class:`MapView`)."""
        with self._lock:
            return self._published or MapView(self.scene, self.avatar, self.stage_two)

    def _publish(self) -> None:
        """Concurrent modes: copy the live map for the tracking thread, or send it to the tracking process."""
        if self._sink is not None:
            self._sink()
            return
        if self.config.concurrency != "threads":
            return
        view = MapView(snapshot_scene(self.scene), self.avatar.snapshot(), self.stage_two)
        with self._lock:
            self._published = view

    # ---------------------------------------------------------------- tracking
    def _keypoint_loss(self, pose: torch.Tensor, transl: torch.Tensor, viewmat: torch.Tensor,
                       kp: torch.Tensor) -> torch.Tensor:  # fmt: skip
        out = self.model(pose[None].to(self.model.dtype), self.shape_t, transl[None].to(self.model.dtype))
        cam = out.keypoints[0].float() @ viewmat[:3, :3].T + viewmat[:3, 3]
        uv = cam[:, :2] / cam[:, 2:].clamp_min(0.05) * torch.diagonal(self.K)[:2] + self.K[:2, 2]
        return (kp[:, 2] * ((uv - kp[:, :2]) ** 2).sum(-1)).sum() / kp[:, 2].sum().clamp_min(1.0)

    def _flow(self, gray: np.ndarray) -> np.ndarray | None:
        import cv2

        prev, self._prev_gray = self._prev_gray, gray
        if prev is None:
            return None
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        return dis.calc(gray, prev, None)  # at frame t's pixels, towards t - 1

    def _previous_means2d(self, t: int, m: MapView) -> torch.Tensor:
        """Screen positions at frame t - 1 of every Gaussian rendered at t (scene, then avatar)."""
        with torch.no_grad():
            view = torch.tensor(self.cameras[t - 1], dtype=torch.float32)
            pose = torch.tensor(self.poses[t - 1], dtype=torch.float32)
            posed = self._posed(pose, torch.tensor(self.translations[t - 1], dtype=torch.float32),
                                self._deform(t - 1, pose, m.stage_two, m.avatar), m.avatar)  # fmt: skip
            means = m.scene.means if posed is None else torch.cat([m.scene.means, posed.means])
            cam = means @ view[:3, :3].T + view[:3, 3]
            z = cam[:, 2:].clamp_min(1e-3)
            return cam[:, :2] / z * torch.diagonal(self.K)[:2] + self.K[:2, 2]

    def track(self, t: int, image: torch.Tensor, mask: torch.Tensor, kp: torch.Tensor, flow_cv) -> float:
        c = self.config
        init = self.inputs.world_to_cam
        step = init[t] @ np.linalg.inv(init[t - 1])
        cam = CameraParam(step @ self.cameras[t - 1])
        pp = PoseParam(self.inputs.pose[t], self.inputs.translation[t])
        opt = _adam([
            {"params": [cam.d_rot], "lr": c.lr_track[0]}, {"params": [cam.d_t], "lr": c.lr_track[1]},
            {"params": [pp.root, pp.transl], "lr": c.lr_track[2]}, {"params": [pp.local], "lr": c.lr_track[3]},
        ])  # fmt: skip
        m = self.map_view()
        with torch.no_grad():
            deform = self._deform(t, pp.pose(), m.stage_two, m.avatar) if self.human else None
            state = m.avatar.state(deform).detached() if self.human else None
        flow_from = self._previous_means2d(t, m) if flow_cv is not None else None
        flow_t = None if flow_cv is None else torch.tensor(flow_cv)
        keep = torch.ones_like(mask, dtype=torch.float32) if self.human else (~mask).float()
        target = None
        if c.w_disp > 0 and "no_disp" not in c.ablate:
            target = torch.from_numpy(self.depth_target(cam.matrix(), mask.numpy())[0])
        value = float("nan")
        for _ in range(c.track_iters):
            view = cam.viewmat()
            posed = pose_state(self.avatar.rig, state, pp.pose(), pp.transl) if self.human else None
            rgb, depth, alpha, sil, flow, _, _ = self.render(view, posed, flow_from, scene=m.scene)
            loss = c.w_rgb * ((rgb - image).abs().sum(-1) * keep).mean()
            if target is not None:  # the background the map covers
                loss = loss + c.w_disp * disparity_loss(depth, target, (alpha > 0.5).float() * (~mask).float())
            if self.human:
                loss = loss + c.w_sil * (sil - mask.float()).abs().mean()
                loss = loss + c.w_kp * self._keypoint_loss(pp.pose(), pp.transl, view, kp)
            if flow is not None:
                cover = ((alpha > 0.5).float() * keep)[..., None]
                loss = loss + c.w_flow * ((flow - alpha[..., None] * flow_t).abs() * cover).mean()
            value = float(loss.detach())
            opt.zero_grad()
            loss.backward()
            opt.step()
        self.cameras[t] = cam.matrix()
        self.poses[t], self.translations[t] = pp.arrays()
        return value

    # ---------------------------------------------------------------- mapping
    def _scene_optimizer(self, extent: float) -> torch.optim.Optimizer:
        c, s = self.config, self.scene
        return _adam([
            {"params": [s.means], "lr": c.lr_means * extent}, {"params": [s.log_scales], "lr": c.lr_scales},
            {"params": [s.quats], "lr": c.lr_quats}, {"params": [s.colors], "lr": c.lr_colors},
            {"params": [s.logits], "lr": c.lr_opacity},
        ])  # fmt: skip

    def _seed_scene(self, frame: int, image: np.ndarray, mask: np.ndarray, depth: np.ndarray, w2c: np.ndarray,
                    covered: np.ndarray | None) -> None:  # fmt: skip
        keep = ~_dilate(mask, 3)
        if covered is not None:
            keep &= ~covered
        pts, sig, col = seed_points(image, depth, self.inputs.K, w2c, keep, self.config.scene_stride)
        if len(pts):
            self.scene.append(pts, sig, col)

    def _regularisers(self, deform) -> torch.Tensor:
        c, a = self.config, self.avatar
        if deform is None:
            return torch.zeros(())
        mu, q, _ = a.canonical_state(deform)
        if self.avatar_neighbours is None:
            self.avatar_neighbours = nearest_vertices(a.means, a.rig.canonical, 3)
        nb = self.avatar_neighbours
        label = lbs_label(mu, q, a.log_scales.exp(), a.rig.canonical, a.rig.weights, nb)
        loss = c.m_lbs * lbs_loss(a.lbs_weights(), label)
        loss = loss + c.m_center * center_loss(mu, a.rig.canonical[a.vertex], a.rig.canonical[nb[:, 0]])
        return loss + c.m_deform * deform_loss(deform.d_mu, deform.d_rot, deform.ao)

    def _map_step(self, kf: KeyframeData, stage_two: bool, opts) -> float:
        c = self.config
        pose = kf.pose.pose()
        deform = self._deform(kf.frame, pose, stage_two) if self.human else None
        posed = self._posed(pose, kf.pose.transl, deform)
        rgb, depth, alpha, sil, _, out, proj = self.render(kf.camera.viewmat(), posed)
        proj.means2d.retain_grad()
        keep = 1.0 if self.human else (~kf.mask).float()
        image = kf.image.float() / 255.0
        loss = c.m_rgb * ((rgb - image).abs().sum(-1) * keep).mean()
        if self.human:
            loss = loss + c.m_sil * (sil - kf.mask.float()).abs().mean()
            loss = loss + self._regularisers(deform)
        bg = (~kf.mask).float() * (alpha > 0.5).float()
        loss = loss + c.m_depth * ((depth - kf.depth).abs() * bg).mean()
        for o in opts:
            o.zero_grad()
        loss.backward()
        for o in opts:
            o.step()
        n = len(self.scene)
        with torch.no_grad():
            g = proj.means2d.grad.norm(dim=-1)
            seen = out.pixels_touched > 0
            self.scene.grad_sum += torch.where(seen[:n], g[:n], 0.0)
            self.scene.grad_count += seen[:n].float()
            if self.human and len(g) > n:
                if len(self.avatar_grad[0]) != len(g) - n:
                    self.avatar_grad = (torch.zeros(len(g) - n), torch.zeros(len(g) - n))
                self.avatar_grad[0].add_(torch.where(seen[n:], g[n:], 0.0))
                self.avatar_grad[1].add_(seen[n:].float())
        return float(loss.detach())

    def _densify_prune(self) -> None:
        c, s = self.config, self.scene
        with torch.no_grad():
            mean_grad = s.grad_sum / s.grad_count.clamp_min(1)
            scales = s.log_scales.exp().max(-1).values
            cam_dist = torch.tensor(self.far)
            big = scales > 0.01 * cam_dist
            grow = mean_grad > c.grad_threshold / self.width
            tensors = [x.detach() for x in s.tensors()]
            clone = grow & ~big
            split = grow & big
            keep = (torch.sigmoid(s.logits) > c.prune_opacity) & ~split
            parts = [[x[keep] for x in tensors]]
            ids = [s.ids[keep.numpy()]]
            if len(s) + int(clone.sum()) + int(split.sum()) <= c.max_scene:
                parts.append([x[clone] for x in tensors])
                if split.any():
                    m, ls, q, col, lg = (x[split] for x in tensors)
                    off = torch.randn(2, len(m), 3) * ls.exp()
                    for k in range(2):
                        parts.append([m + off[k], ls - math.log(1.6), q, col, lg])
                fresh = int(clone.sum()) + 2 * int(split.sum())
                ids.append(np.arange(s.next_id, s.next_id + fresh))
                s.next_id += fresh
            s.set([torch.cat(x) for x in zip(*parts, strict=True)], np.concatenate(ids))

    def _densify_avatar(self) -> None:
        """The avatar's densification (final refinement): clone or split where the mean screen-space gradient
        exceeds 3DGS's threshold, split when larger than ``avatar_split`` metres, within ``max_avatar`` times
        the initial count."""
        c, a = self.config, self.avatar
        total, count = self.avatar_grad
        with torch.no_grad():
            grow = (total / count.clamp_min(1)) > c.grad_threshold / self.width
            big = a.log_scales.exp().max(-1).values > c.avatar_split
            clone, split = grow & ~big, grow & big
            room = int(c.max_avatar * self._initial_avatar) - len(a)
            if not grow.any() or int(clone.sum()) + int(split.sum()) > room:
                self.avatar_grad = (torch.zeros(len(a)), torch.zeros(len(a)))
                return
        a.densify(clone, split, seed=len(a))
        self.avatar_grad = (torch.zeros(len(a)), torch.zeros(len(a)))
        self.avatar_neighbours = None
        self._opt_avatar = self._avatar_optimizer()

    def map(self, iters: int, keyframes: list[KeyframeData], optimise_views: bool, label: str) -> None:
        c = self.config
        extent = self.far
        views = [kf for kf in keyframes[1:] if optimise_views]  # the window's oldest camera stays: the gauge
        view_opt = None
        if views:
            view_opt = _adam(
                [{"params": [kf.camera.d_rot for kf in views], "lr": c.lr_map[0]},
                 {"params": [kf.camera.d_t for kf in views], "lr": c.lr_map[1]},
                 {"params": [p for kf in views for p in (kf.pose.root, kf.pose.transl)], "lr": c.lr_map[2]},
                 {"params": [kf.pose.local for kf in views], "lr": c.lr_map[3]}])  # fmt: skip
        scene_opt = self._scene_optimizer(extent)
        for it in range(iters):
            stage_two = it >= iters // 2
            kf = keyframes[it % len(keyframes)] if len(keyframes) > 1 else keyframes[0]
            opts = [scene_opt, self._opt_avatar] + ([view_opt] if view_opt is not None else [])
            self.losses[label].append(self._map_step(kf, stage_two, opts))
            if (it + 1) % c.densify_every == 0 and it + 1 < iters:
                self._densify_prune()
                scene_opt = self._scene_optimizer(extent)
                self.avatar_neighbours = None  # the LBS label's neighbours follow the moving centres
            if label == "final" and self.human and (it + 1) % c.densify_human_every == 0 and it + 1 <= iters // 2:
                self._densify_avatar()
            if label == "mapping" and (it + 1) % c.sync_every == 0:
                self._publish()
            self.progress(label, it, iters, self.losses[label][-1])
        self.stage_two = True
        with self._lock:
            for kf in views:
                self.cameras[kf.frame] = kf.camera.matrix()
                self.poses[kf.frame], self.translations[kf.frame] = kf.pose.arrays()
        if label == "mapping":
            self._publish()

    # ---------------------------------------------------------------- the loop
    def visible_ids(self, t: int, m: MapView | None = None) -> np.ndarray:
        """Ids of the Gaussians that contribute to frame t's rendering (avatar Gaussians: -1 - index)."""
        m = m or MapView(self.scene, self.avatar, self.stage_two)
        with torch.no_grad():
            pose = torch.tensor(self.poses[t], dtype=torch.float32)
            posed = self._posed(pose, torch.tensor(self.translations[t], dtype=torch.float32), None, m.avatar)
            *_, out, _ = self.render(torch.tensor(self.cameras[t], dtype=torch.float32), posed, scene=m.scene)
            seen = (out.contribution > 1e-3).numpy()
        n = len(m.scene)
        ids = np.concatenate([m.scene.ids, -1 - np.arange(len(seen) - n)])
        return np.sort(ids[seen])

    def _tensors(self, t: int):
        image = self.inputs.frames[t]
        mask = np.asarray(self.inputs.masks[t]).astype(bool)
        return (image, mask, torch.tensor(image, dtype=torch.float32) / 255.0, torch.tensor(mask),
                torch.tensor(self.inputs.keypoints[t], dtype=torch.float32))  # fmt: skip

    def run(self) -> None:
        """Pretraining, then every frame tracked and every keyframe mapped: in one thread (a keyframe's mapping
        between two frames' tracking) or, with ``concurrency``, mapping in a second thread or process that
        publishes its map to tracking every ``sync_every`` iterations (001's design)."""
        self.pretrain()
        start = _time.perf_counter()
        if self.config.concurrency == "threads":
            self._run_threads()
        elif self.config.concurrency == "processes":
            self._run_processes()
        else:
            for t in range(self.num_frames):
                item = self._track_frame(t)
                if item is not None:
                    self._map_keyframe(item)
        self.seconds["online_wall"] = _time.perf_counter() - start

    def _track_frame(self, t: int) -> "NewKeyframe | None":
        """Track frame t against the map tracking reads; returns it as a new keyframe when the rules say so
        (the keyframe window is updated here, its mapping is left to the caller)."""
        import cv2

        image, mask, img_t, mask_t, kp_t = self._tensors(t)
        flow_cv = self._flow(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY))
        start = _time.perf_counter()
        if t == 0:
            self.cameras[0] = self.inputs.world_to_cam[0]
            self.poses[0], self.translations[0] = self.inputs.pose[0], self.inputs.translation[0]
            loss = 0.0
        else:
            loss = self.track(t, img_t, mask_t, kp_t, flow_cv)
        self.losses["tracking"].append(loss)
        with self._lock:
            camera = self.cameras[t].copy()
        centre = -camera[:3, :3].T @ camera[:3, 3]
        with torch.no_grad():
            dt = self.model.dtype
            pose_t = torch.tensor(self.poses[t][None], dtype=dt)
            joints = self.model(pose_t, self.shape_t, torch.tensor(self.translations[t][None], dtype=dt)).joints[0]
        joints = joints.double().numpy()
        m = self.map_view()
        visible = self.visible_ids(t, m) if t > 0 else np.zeros(0, dtype=np.int64)
        reason = self.keyframes.decide(t / self.inputs.fps, centre, joints, visible)
        self.seconds["tracking"] += _time.perf_counter() - start
        self.progress("track", t, self.num_frames, loss)
        if reason is None:
            return None
        self.keyframes.add(Keyframe(t, t / self.inputs.fps, centre, joints, visible), reason)
        return NewKeyframe(t, image, mask, img_t, mask_t, kp_t, camera, self.poses[t].copy(),
                           self.translations[t].copy(), [k.frame for k in self.keyframes.window])  # fmt: skip

    def depth_target(self, world_to_cam: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, str]:
        """The depth that stands in for 001's monocular depth network in a view (4, 4) world-to-camera with the
        person's (H, W) bool ``mask``: (H, W) float32 metres and its source, ``points`` (the tracker's
        triangulated points, :func:`points_depth`) or ``floor`` (too few of them, none, or the ``floor_depth``
        ablation: :func:`floor_wall_depth`). The mapping's depth target and seed of a new keyframe, and
        tracking's disparity target."""
        depth = None
        if self.inputs.points is not None and "floor_depth" not in self.config.ablate:
            depth = points_depth(self.inputs.points, self.inputs.K, world_to_cam, self.width, self.height, mask,
                                 self.far)  # fmt: skip
        if depth is not None:
            return depth, "points"
        return floor_wall_depth(self.inputs.K, world_to_cam, self.width, self.height, self.far), "floor"

    def _map_keyframe(self, item: "NewKeyframe") -> None:
        """Seed the scene where the new keyframe's view is uncovered, then map the window."""
        start = _time.perf_counter()
        t = item.frame
        depth, self.depth_sources[t] = self.depth_target(item.camera, item.mask)
        covered = None
        if self.kf_data:
            with torch.no_grad():
                _, _, alpha, *_ = self.render(torch.tensor(item.camera, dtype=torch.float32), None)
            covered = alpha.numpy() > 0.5
        self._seed_scene(t, item.image, item.mask, depth, item.camera, covered)
        pose = PoseParam(item.pose, item.translation)
        self.kf_data[t] = KeyframeData(t, torch.from_numpy(item.image.copy()), item.mask_t, item.keypoints,
                                       torch.tensor(depth),
                                       CameraParam(item.camera), pose)  # fmt: skip
        self.map(self.config.map_iters, [self.kf_data[k] for k in item.window], optimise_views=True, label="mapping")
        self._thin_keyframes(set(item.window))
        self.seconds["mapping"] += _time.perf_counter() - start

    def _thin_keyframes(self, window: set[int]) -> None:
        """Bounded memory on long clips: over ``max_keyframes`` kept for the final refinement, every other one
        outside the window is dropped (its images and depth; the frame stays a keyframe in ``keyframes.json``)."""
        kept = sorted(self.kf_data)
        if len(kept) <= self.config.max_keyframes:
            return
        for k in [k for k in kept if k not in window][::2]:
            del self.kf_data[k]

    def _run_threads(self) -> None:
        todo: queue.Queue = queue.Queue()
        errors: list[BaseException] = []

        def mapper() -> None:
            while (item := todo.get()) is not None:
                if errors:
                    continue
                try:
                    self._map_keyframe(item)
                except BaseException as err:  # re-raised in the tracking thread
                    errors.append(err)

        first = self._track_frame(0)  # the map exists before tracking starts
        self._map_keyframe(first)
        thread = threading.Thread(target=mapper, name="monocap-mapping", daemon=True)
        thread.start()
        try:
            for t in range(1, self.num_frames):
                if errors:
                    break
                item = self._track_frame(t)
                if item is not None:
                    todo.put(item)
        finally:
            todo.put(None)
            thread.join()
        if errors:
            raise errors[0]

    # ---------------------------------------------------------------- two processes
    def __getstate__(self) -> dict:
        """What the mapping process gets (pickled): everything but the body model, the frames and masks
        (decoded on demand here; a keyframe brings its own), the pose prior, the progress callback and the
        lock; the avatar drops its hash plans (rebuilt on first use)."""
        state = self.__dict__.copy()
        for name in ("model", "prior", "progress", "_lock", "_published", "_sink", "_prev_gray", "_view_avatar"):
            state[name] = None
        state["inputs"] = replace(self.inputs, frames=None, masks=None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()
        self.progress = lambda *a, **k: None

    def _view_state(self) -> dict:
        """The map as the mapping process sends it to tracking: the scene's tensors and ids, the avatar's
        parameters, the stage, every held keyframe's camera (4, 4), pose and translation as mapping left them."""
        return {
            "scene": [x.detach() for x in self.scene.tensors()], "ids": self.scene.ids,
            "avatar": self.avatar.state_dict(), "stage_two": self.stage_two, "views": self._keyframe_views(),
        }  # fmt: skip

    def _final_state(self) -> dict:
        """All the mapping process hands back when tracking ends (for the final refinement and the outputs)."""
        return {
            "scene": self.scene, "avatar": self.avatar, "optimizer": self._opt_avatar.state_dict(),
            "avatar_grad": self.avatar_grad, "kf_data": self.kf_data, "depth_sources": self.depth_sources,
            "losses": self.losses["mapping"], "seconds": self.seconds["mapping"], "stage_two": self.stage_two,
        }  # fmt: skip

    def _keyframe_views(self) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Every held keyframe's camera (4, 4), pose (J, 3) and translation (3,) as mapping left them."""
        return {f: (kf.camera.matrix(), *kf.pose.arrays()) for f, kf in self.kf_data.items()}

    def _adopt_views(self, views: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
        with self._lock:
            for f, (camera, pose, translation) in views.items():
                self.cameras[f], self.poses[f], self.translations[f] = camera, pose, translation

    def _adopt_map(self, state: dict) -> None:
        """Tracking's side: the map the mapping process sent (see :meth:`_view_state`) becomes what it reads."""
        scene = Scene()
        scene.means, scene.log_scales, scene.quats, scene.colors, scene.logits = state["scene"]
        scene.ids = state["ids"]
        if self._view_avatar is None:
            self._view_avatar = self.avatar.snapshot()
        self._view_avatar.load_state_dict(state["avatar"])
        self._adopt_views(state["views"])
        self.stage_two = state["stage_two"]
        with self._lock:
            self._published = MapView(scene, self._view_avatar, state["stage_two"])

    def _adopt_final(self, state: dict) -> None:
        self.scene, self.avatar, self.avatar_grad = state["scene"], state["avatar"], state["avatar_grad"]
        self._opt_avatar = self._avatar_optimizer()
        self._opt_avatar.load_state_dict(state["optimizer"])
        self.kf_data, self.stage_two = state["kf_data"], state["stage_two"]
        self.depth_sources.update(state["depth_sources"])
        self.losses["mapping"] = state["losses"]
        self.seconds["mapping"] = state["seconds"]
        self._adopt_views(self._keyframe_views())
        self.avatar_neighbours = None
        self._published = self._view_avatar = None

    def _receive(self, views, process, until_done: bool) -> None:
        """Read what the mapping process sent: adopt its latest map (and pass its progress on); with
        ``until_done``, wait for its final state and adopt that. A failure there, or its end without one, is
        raised here."""
        latest = None
        while True:
            try:
                kind, payload = views.get(timeout=1.0) if until_done else views.get_nowait()
            except queue.Empty:
                if not until_done:
                    break
                if not process.is_alive():
                    raise ReconstructError(f"the mapping process ended (exit code {process.exitcode}) without "
                                           "handing back the map") from None  # fmt: skip
                continue
            if kind == "error":
                raise ReconstructError(f"the mapping process failed:\n{payload}")
            if kind == "done":
                self._adopt_final(pickle.loads(payload))
                return
            latest = payload
        if latest is not None:
            state = pickle.loads(latest)
            self._adopt_map(state)
            if state["progress"] is not None:
                self.progress(*state["progress"])

    def _run_processes(self) -> None:
        """Mapping in a spawned process (see the module docstring); one PyTorch and one rasterizer thread each."""
        import multiprocessing

        import numba

        first = self._track_frame(0)  # the map exists before tracking starts
        self._map_keyframe(first)
        ctx = multiprocessing.get_context("spawn")
        todo, views = ctx.Queue(), ctx.Queue()
        process = ctx.Process(target=_mapping_process, args=(pickle.dumps(self, protocol=5), todo, views),
                              name="monocap-mapping", daemon=True)  # fmt: skip
        threads = torch.get_num_threads(), numba.get_num_threads()
        process.start()
        torch.set_num_threads(1)
        numba.set_num_threads(1)
        try:
            for t in range(1, self.num_frames):
                self._receive(views, process, until_done=False)
                item = self._track_frame(t)
                if item is not None:
                    todo.put(pickle.dumps(item, protocol=5))
            todo.put(None)
            self._receive(views, process, until_done=True)
            process.join()
        finally:
            torch.set_num_threads(threads[0])
            numba.set_num_threads(threads[1])
            if process.is_alive():
                process.terminate()
                process.join()

    def final_refine(self) -> None:
        """G.1: ``final_epochs`` passes over every keyframe, Gaussians and network only, two stages."""
        c = self.config
        if c.final_epochs <= 0:
            return
        start = _time.perf_counter()
        kfs = [self.kf_data[k] for k in sorted(self.kf_data)]
        self.map(c.final_epochs * len(kfs), kfs, optimise_views=False, label="final")
        self.seconds["final"] += _time.perf_counter() - start

    def render_frame(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame t rendered from its tracked camera with its tracked pose: (H, W, 3) uint8 and the avatar's
        silhouette (H, W) float (zeros without the avatar)."""
        with torch.no_grad():
            pose = torch.tensor(self.poses[t], dtype=torch.float32)
            posed = self._posed(pose, torch.tensor(self.translations[t], dtype=torch.float32),
                                self._deform(t, pose, True) if self.human else None)  # fmt: skip
            rgb, _, _, sil, *_ = self.render(torch.tensor(self.cameras[t], dtype=torch.float32), posed)
        img = (rgb.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)
        return img, (np.zeros(img.shape[:2]) if sil is None else sil.numpy())


def _mapping_process(state: bytes, todo, views) -> None:
    """The mapping process of ``concurrency="processes"``: the reconstruction as pickled after its first
    keyframe, then every new keyframe from ``todo`` (pickled :class:`NewKeyframe`, None at the end) mapped;
    ``views`` gets ("view", the map) at every publication, ("done", the final state) or ("error", the
    traceback)."""
    import traceback

    import numba

    torch.set_num_threads(1)
    numba.set_num_threads(1)
    try:
        recon: OnlineReconstruction = pickle.loads(state)
        last = [None]
        recon.progress = lambda *a, **k: last.__setitem__(0, a)

        def send() -> None:
            view = recon._view_state()
            view["progress"] = last[0]
            views.put(("view", pickle.dumps(view, protocol=5)))

        recon._sink = send
        while (item := todo.get()) is not None:
            recon._map_keyframe(pickle.loads(item))
        views.put(("done", pickle.dumps(recon._final_state(), protocol=5)))
    except Exception:  # handed to the tracking process, which raises it as a ReconstructError
        views.put(("error", traceback.format_exc()))


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    import cv2

    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), k) > 0
