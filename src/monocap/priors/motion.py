"""A learned motion prior: a denoising autoencoder over 2-second windows of motion (``monocap train-prior
--motion``), trained on the split's train clips only.

Representation (per frame, 30 frames/s, Anny's 22 fitting joints; every part is unchanged by where the world's
origin and axes are, so the same prior reads a motion in a camera's frame, a tracked camera's world, or a
motion-capture clip's Y-up world):

- the 21 body joints' local rotations, 6D (the first two columns of each matrix): 126 numbers;
- the 21 body joints' positions relative to the pelvis, in the pelvis's frame, from a forward kinematics of
  those rotations on a fixed skeleton (Anny's at its neutral shape, kept in the prior's file): 63;
- the root's velocity (the pelvis path's forward difference, m/s) and angular velocity (the vee of the skew
  part of ``R_t^T R_{t+1}``, times the frame rate: rad/s for small turns), both in the pelvis's frame: 6.

Windows are ``WINDOW`` = 64 frames (2.1 s). Features are standardized with the training set's mean and spread.
A missing joint (not observed: occluded, dropped) has its rotation and position features set to 0 (the mean)
and its mask channel to 0; the root's velocities are missing when the root is missing in either frame.

Network (:class:`DenoiserNet`): a residual temporal convolution net: a 1x1 convolution of the features and the
22 mask channels to ``hidden`` channels, ``blocks`` residual blocks (GELU, a width-3 convolution dilated 1, 2,
4, 8, 1, 2, 4, 8, GELU, a 1x1 convolution; receptive field 61 frames), and a 1x1 convolution out, added to
the input (its weights start at zero, so the untrained net is the identity). 0.58 M parameters.

Training (:func:`train_motion_prior`): windows of the train clips retargeted to Anny at 30 frames/s, their
mirror images, and copies played at 0.8x and 1.25x the speed (augmentation only; every copy of a clip stays on
its side of the train / validation split, which holds out every ``val_every``-th train clip). Each window is
corrupted as a fit's output would be (:func:`corrupt`): rotation noise on every joint (white and slowly
varying), root orientation and path noise, spikes (a joint's rotation far off for 1-3 frames), dropped joints
and occluded spans of up to 1 s (a limb, the legs, the upper body or the whole body, root included), and a
share of windows left clean. The loss is the squared error of the standardized features against the clean
ones, plus the squared error (in units of 5 cm) of the joint positions that the output's rotations give by
forward kinematics, so that rotations and positions agree, plus the squared error (in units of 1 cm per
frame^2) of those positions' second differences, so that the output is as smooth as real motion. AdamW
(weight decay 0.01, dropout 0.1 in the blocks), a one-cycle learning rate, a fixed seed; the weights with the
best validation loss are kept (early stopping: with 11,000 distinct training frames the net starts to learn
the training clips by heart after a few thousand steps).

Use:

- :func:`denoise`: a motion and which joints were observed -> a plausible motion near it (rotations from
  the net; the root's orientation by a two-sided complementary filter of the input and the predicted angular
  velocity, which alone carries it over a missing span; the root's path by least squares between the observed
  path and the predicted velocities; then a Gaussian filter of 2 frames, ``SMOOTH_FRAMES``, since the net
  leaves frame-to-frame jitter);
- :meth:`MotionPrior.energy`: a differentiable negative-log-likelihood-like term: the squared distance of a
  motion's standardized features from their denoised version (held fixed: "regularization by denoising", the
  residual of a denoising autoencoder approximating the score of the data's density), usable inside the fit.
"""

import json
import logging
import pickle
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from monocap.errors import FormatError, MissingDataError
from monocap.geometry import matrix_to_rotvec, rotvec_to_matrix
from monocap.mocap.split import TRAIN_DIRS, clip_name
from monocap.paths import packaged
from monocap.validate import check_finite, check_shape

log = logging.getLogger(__name__)

FPS = 30.0
WINDOW = 64
#: Standard deviations below this are raised to it when standardizing (near-constant features).
MIN_STD = 0.02
#: Scale of the forward-kinematics position loss, metres, and of its acceleration loss, metres per frame^2.
POSITION_SCALE = 0.05
ACCELERATION_SCALE = 0.01


@dataclass(frozen=True)
class Skeleton:
    """joint_names (J,), parents (J,) (-1 for the root), offsets (J, 3): each joint's rest offset from its
    parent, metres (the root's is zero)."""

    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray


def skeleton_of(body, shape: np.ndarray | None = None) -> Skeleton:
    """The fitting skeleton of a body model at ``shape`` (default: its neutral shape), in its rest pose."""
    with torch.no_grad():
        s = body.neutral_shape(1) if shape is None else torch.as_tensor(shape[None], dtype=body.dtype)
        rest = body(body.zero_pose(1), s).joints[0].double().numpy()
    parents = tuple(int(p) for p in body.joint_parents)
    offsets = np.array([rest[j] - rest[p] if p >= 0 else np.zeros(3) for j, p in enumerate(parents)])
    return Skeleton(tuple(body.joint_names), parents, offsets)


def matrix_to_sixd(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 6): the first two columns, column after column."""
    return matrix[..., :2].transpose(-1, -2).reshape(*matrix.shape[:-2], 6)


def sixd_to_matrix(sixd: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) rotation matrices by Gram-Schmidt (Zhou et al.'s 6D representation)."""
    a, b = sixd[..., :3], sixd[..., 3:]
    x = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    b = b - (x * b).sum(-1, keepdim=True) * x
    y = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return torch.stack([x, y, torch.cross(x, y, dim=-1)], dim=-1)


def pelvis_frame_positions(local: torch.Tensor, skeleton: Skeleton) -> torch.Tensor:
    """(..., J, 3, 3) local rotations -> (..., J, 3) joint positions with the pelvis at the origin and its
    rotation ignored (the pelvis's frame): forward kinematics on the skeleton's offsets."""
    offsets = torch.as_tensor(skeleton.offsets, dtype=local.dtype)
    rots: list[torch.Tensor] = []
    pos: list[torch.Tensor] = []
    joints = local.unbind(-3)  # one unbind: a select per joint would fill a whole zero gradient per joint
    for j, p in enumerate(skeleton.parents):
        if p < 0:
            rots.append(torch.eye(3, dtype=local.dtype).expand_as(joints[0]))
            pos.append(torch.zeros_like(joints[0][..., 0]))
        else:
            pos.append(pos[p] + rots[p] @ offsets[j])
            rots.append(rots[p] @ joints[j])
    return torch.stack(pos, dim=-2)


def feature_dim(num_joints: int) -> int:
    return 9 * (num_joints - 1) + 6


def motion_features(pose: torch.Tensor, translation: torch.Tensor, skeleton: Skeleton, fps: float) -> torch.Tensor:
    """(..., T, J, 3) rotation vectors (``pose[..., 0, :]`` the root's orientation) and (..., T, 3) the pelvis
    path (metres), T >= 2 -> (..., T, 9 (J - 1) + 6) features (module docstring); differentiable."""
    rot = rotvec_to_matrix(pose)
    return features_from_matrices(rot, translation, skeleton, fps)


def features_from_matrices(rot: torch.Tensor, translation: torch.Tensor, skeleton: Skeleton, fps: float):
    """:func:`motion_features` from (..., T, J, 3, 3) rotation matrices."""
    j = rot.shape[-3]
    sixd = matrix_to_sixd(rot[..., 1:, :, :]).flatten(-2)
    pos = pelvis_frame_positions(rot, skeleton)[..., 1:, :].flatten(-2)
    root = rot[..., :, 0, :, :]  # (..., T, 3, 3)
    step = translation[..., 1:, :] - translation[..., :-1, :]
    vel = torch.einsum("...tji,...tj->...ti", root[..., :-1, :, :], step) * fps
    rel = root[..., :-1, :, :].transpose(-1, -2) @ root[..., 1:, :, :]
    ang = torch.stack(
        [rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]], -1
    )
    ang = ang * (0.5 * fps)
    vel = torch.cat([vel, vel[..., -1:, :]], dim=-2)
    ang = torch.cat([ang, ang[..., -1:, :]], dim=-2)
    out = torch.cat([sixd, pos, vel, ang], dim=-1)
    if out.shape[-1] != feature_dim(j):
        raise ValueError(f"features of {out.shape[-1]} numbers for {j} joints")
    return out


def feature_mask(observed: torch.Tensor) -> torch.Tensor:
    """(..., T, J) observed joints (bool or 0/1) -> (..., T, D) which features are observed."""
    m = observed.to(torch.float32)
    body = m[..., 1:]
    root = m[..., 0]
    root_pair = torch.cat([root[..., 1:] * root[..., :-1], root[..., -1:] * root[..., -2:-1]], dim=-1)
    return torch.cat(
        [
            body.repeat_interleave(6, dim=-1),
            body.repeat_interleave(3, dim=-1),
            root_pair[..., None].expand(*root.shape, 6),
        ],
        dim=-1,
    )


class _Block(nn.Module):
    def __init__(self, hidden: int, dilation: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.conv = nn.Conv1d(hidden, hidden, 3, padding=dilation, dilation=dilation, padding_mode="replicate")
        self.mix = nn.Conv1d(hidden, hidden, 1)
        self.drop = nn.Dropout(dropout)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.mix(self.drop(nn.functional.gelu(self.conv(nn.functional.gelu(h)))))


class DenoiserNet(nn.Module):
    """(B, T, D) standardized features (0 where missing) and (B, T, J) mask -> (B, T, D) denoised features."""

    DILATIONS = (1, 2, 4, 8)

    def __init__(self, dim: int, joints: int, hidden: int = 128, blocks: int = 8, dropout: float = 0.0) -> None:
        super().__init__()
        self.dim, self.joints, self.hidden, self.num_blocks = dim, joints, hidden, blocks
        self.inp = nn.Conv1d(dim + joints, hidden, 1)
        self.blocks = nn.ModuleList(_Block(hidden, self.DILATIONS[i % 4], dropout) for i in range(blocks))
        self.out = nn.Conv1d(hidden, dim, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        h = self.inp(torch.cat([x, mask], dim=-1).transpose(1, 2))
        for block in self.blocks:
            h = block(h)
        return x + self.out(nn.functional.gelu(h)).transpose(1, 2)


def window_weights(window: int) -> np.ndarray:
    """(window,) blend weights of overlapping windows: a raised cosine that never reaches 0."""
    return 0.05 + np.sin(np.pi * (np.arange(window) + 0.5) / window) ** 2


@dataclass
class MotionPrior:
    """A trained denoiser with its standardization (mean, std: (D,)), skeleton, frame rate, window length and
    training record (``info``)."""

    net: DenoiserNet
    mean: np.ndarray
    std: np.ndarray
    skeleton: Skeleton
    fps: float = FPS
    window: int = WINDOW
    info: dict = field(default_factory=dict)

    @property
    def num_joints(self) -> int:
        return len(self.skeleton.joint_names)

    # -- files ------------------------------------------------------------------------------------------
    def save(self, path: Path) -> Path:
        """Write the prior (weights, standardization, skeleton, training record) as one ``.pt`` file."""
        path = Path(path)
        net = {"dim": self.net.dim, "joints": self.net.joints, "hidden": self.net.hidden, "blocks": self.net.num_blocks}
        skeleton = {
            "joint_names": list(self.skeleton.joint_names),
            "parents": list(self.skeleton.parents),
            "offsets": torch.as_tensor(self.skeleton.offsets),
        }
        record = {
            "format": "monocap-motion-prior-1",
            "state_dict": self.net.state_dict(),
            "net": net,
            "mean": torch.as_tensor(self.mean),
            "std": torch.as_tensor(self.std),
            "skeleton": skeleton,
            "fps": self.fps,
            "window": self.window,
            "info": json.dumps(self.info),
        }
        torch.save(record, path)
        return path

    @classmethod
    def load(cls, path: Path) -> "MotionPrior":
        try:
            d = torch.load(path, map_location="cpu", weights_only=True)
            if d.get("format") != "monocap-motion-prior-1":
                raise KeyError("format")
            net = DenoiserNet(**d["net"])
            net.load_state_dict(d["state_dict"])
            sk = d["skeleton"]
            skeleton = Skeleton(tuple(sk["joint_names"]), tuple(int(p) for p in sk["parents"]), sk["offsets"].numpy())
            prior = cls(net.eval(), d["mean"].numpy(), d["std"].numpy(), skeleton, float(d["fps"]), int(d["window"]),
                        json.loads(d["info"]))  # fmt: skip
        except (OSError, RuntimeError, KeyError, TypeError, ValueError, EOFError, pickle.UnpicklingError) as err:
            raise FormatError(f"{path}: not a monocap motion prior: {err}") from err
        for p in prior.net.parameters():
            p.requires_grad_(False)
        return prior

    # -- features ---------------------------------------------------------------------------------------
    def standardize(self, features: torch.Tensor) -> torch.Tensor:
        return (features - torch.as_tensor(self.mean, dtype=features.dtype)) / torch.as_tensor(
            self.std, dtype=features.dtype
        )

    def unstandardize(self, z: torch.Tensor) -> torch.Tensor:
        return z * torch.as_tensor(self.std, dtype=z.dtype) + torch.as_tensor(self.mean, dtype=z.dtype)

    def features(self, pose: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
        """(T, J, 3), (T, 3) -> (T, D) standardized features."""
        return self.standardize(motion_features(pose, translation, self.skeleton, self.fps))

    def at_rate(self, fps: float):
        """This prior for a clip at ``fps`` frames/s: itself at its own rate, else :class:`MotionPriorAtRate`."""
        return self if abs(fps / self.fps - 1) <= 0.01 else MotionPriorAtRate(self, fps)

    def rate_problem(self, fps: float | None, frames: int | None = None) -> str | None:
        """Why this prior cannot take a clip at ``fps`` frames/s (of ``frames`` frames, when given), or None when
        it can: the rate must be known and within :attr:`MotionPriorAtRate.MIN_FPS`-``MAX_FPS``, and the clip
        last at least one of the prior's frame steps. The one check that the fit, the denoiser and the
        refinement share."""
        low, high = MotionPriorAtRate.MIN_FPS, MotionPriorAtRate.MAX_FPS
        rule = f"the motion prior takes clips of {low:g}-{high:g} frames/s"
        if fps is None or not low <= float(fps) <= high:  # NaN fails this too
            rate = "an unknown rate" if fps is None else f"{float(fps):g} frames/s"
            return f"{rule}, the clip is at {rate}"
        if frames is not None and (frames - 1) * self.fps / float(fps) < 1:
            return f"{rule} lasting 2 of its frames, the clip has {frames} frames at {float(fps):g} frames/s"
        return None

    @torch.no_grad()
    def denoise_standardized(self, z: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(T, D) standardized features and (T, J) observed joints -> (T, D) denoised standardized features, by
        overlapping windows (half a window apart) blended with :func:`window_weights`; a clip shorter than a
        window is padded with missing frames."""
        t = z.shape[0]
        w = self.window
        dtype = next(self.net.parameters()).dtype
        fmask = feature_mask(mask)
        x = (z * fmask).to(dtype)
        m = mask.to(dtype)
        if t < w:
            pad = w - t
            x = torch.cat([x, torch.zeros(pad, x.shape[1], dtype=dtype)])
            m = torch.cat([m, torch.zeros(pad, m.shape[1], dtype=dtype)])
        n = x.shape[0]
        starts = list(range(0, n - w + 1, w // 2))
        if starts[-1] != n - w:
            starts.append(n - w)
        out = self.net(torch.stack([x[s : s + w] for s in starts]), torch.stack([m[s : s + w] for s in starts]))
        weight = torch.as_tensor(window_weights(w), dtype=dtype)
        total = torch.zeros_like(x)
        norm = torch.zeros(n, 1, dtype=dtype)
        for s, o in zip(starts, out, strict=True):
            total[s : s + w] += weight[:, None] * o
            norm[s : s + w] += weight[:, None]
        return (total / norm)[:t].to(z.dtype)

    def reference(self, pose: torch.Tensor, translation: torch.Tensor, observed: torch.Tensor | None = None):
        """The denoised standardized features (T, D) of a motion (held fixed: no gradient); ``observed`` (T, J)
        marks the joints seen (default: all)."""
        with torch.no_grad():
            z = self.features(pose.detach(), translation.detach())
            mask = torch.ones(z.shape[0], self.num_joints) if observed is None else torch.as_tensor(observed)
            return self.denoise_standardized(z, mask)

    def energy(
        self,
        pose: torch.Tensor,
        translation: torch.Tensor,
        observed: torch.Tensor | None = None,
        target: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The prior's energy of a motion ((T, J, 3) rotation vectors, (T, 3) pelvis path, T >= 2, at the
        prior's frame rate): the mean squared distance of its standardized features from ``target`` (default:
        their denoised version, :meth:`reference`, computed here and held fixed), differentiable in the
        motion. 0 for a motion the denoiser leaves as it is; it grows with what the denoiser would change."""
        z = self.features(pose, translation)
        if target is None:
            target = self.reference(pose, translation, observed)
        return (z - target.to(z.dtype)).square().mean()


def resampling_taps(frames: int, fps: float, to_fps: float, count: int | None = None):
    """Linear interpolation in time, as two taps per output frame: (low, high, weight), each (T',), output
    frame k being ``(1 - weight_k) x[low_k] + weight_k x[high_k]``, at time k / ``to_fps`` of a ``frames``-frame
    clip at ``fps``, over the clip's duration (T' = floor((T - 1) to_fps / fps) + 1), or ``count`` frames,
    those past the clip's end holding its last frame."""
    if frames < 1 or fps <= 0 or to_fps <= 0 or (count is not None and count < 1):
        raise ValueError(f"resampling needs frames >= 1 and positive rates, got {frames}, {fps}, {to_fps}")
    if count is None:
        count = int(np.floor((frames - 1) * to_fps / fps + 1e-9)) + 1
    position = np.minimum(np.arange(count) * fps / to_fps, frames - 1)
    low = np.minimum(np.floor(position).astype(int), frames - 1)
    high = np.minimum(low + 1, frames - 1)
    return low, high, position - low


def resampling_matrix(frames: int, fps: float, to_fps: float, count: int | None = None) -> np.ndarray:
    """(T', T) the interpolation of :func:`resampling_taps` as a matrix: row k blends the two frames around
    time k / ``to_fps``."""
    low, high, weight = resampling_taps(frames, fps, to_fps, count)
    out = np.zeros((len(low), frames))
    np.add.at(out, (np.arange(len(low)), low), 1 - weight)
    np.add.at(out, (np.arange(len(low)), high), weight)
    return out


def interpolate_frames(x: torch.Tensor, taps) -> torch.Tensor:
    """(T, ...) per-frame values and :func:`resampling_taps` -> (T', ...) their linear interpolation: the
    matrix product by :func:`resampling_matrix` with its two non-zeros a row (a dense product costs T' x T
    per value, forward and backward)."""
    low, high, weight = (torch.as_tensor(a) for a in taps)
    w = weight.to(x.dtype).reshape(-1, *([1] * (x.dim() - 1)))
    # index_select, not x[low]: its backward is index_add, several times faster than indexing's index_put
    return x.index_select(0, low) * (1 - w) + x.index_select(0, high) * w


def onto_rotations(matrices: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) blended rotation matrices -> the rotations Gram-Schmidt gives from their first two
    columns (differentiable)."""
    return sixd_to_matrix(matrix_to_sixd(matrices))


def blend_rotations(weights: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
    """(T', T) weights (rows summing to 1) and (T, J, 3, 3) rotation matrices -> (T', J, 3, 3): each output
    frame's blend of the input's matrices brought back onto SO(3) by Gram-Schmidt (differentiable)."""
    return onto_rotations(torch.einsum("st,tjab->sjab", weights, rotations))


class MotionPriorAtRate:
    """A motion prior for a clip at another frame rate ``fps`` (e.g. 24 or 25 frames/s against the prior's 30):
    the clip's motion resampled in time to the prior's rate (rotation matrices and pelvis path blended linearly
    between neighbouring frames, the rotations brought back onto SO(3) by Gram-Schmidt), differentiably, so
    that the energy's gradient reaches the clip's own frames. A resampled frame is observed where both frames
    it blends are. Same ``reference`` / ``energy`` as :class:`MotionPrior`."""

    #: The rates it accepts: below, a body moves too far between frames for a linear blend of rotations.
    MIN_FPS, MAX_FPS = 10.0, 240.0

    def __init__(self, prior: "MotionPrior", fps: float) -> None:
        problem = prior.rate_problem(fps)
        if problem is not None:
            raise ValueError(problem)
        self.prior, self.fps = prior, float(fps)

    def features(self, pose: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
        """(T, J, 3), (T, 3) at ``fps`` -> (T', D) standardized features at the prior's rate."""
        taps = resampling_taps(len(pose), self.fps, self.prior.fps)
        rot = onto_rotations(interpolate_frames(rotvec_to_matrix(pose), taps))
        feats = features_from_matrices(rot, interpolate_frames(translation, taps), self.prior.skeleton, self.prior.fps)
        return self.prior.standardize(feats)

    def reference(self, pose: torch.Tensor, translation: torch.Tensor, observed: torch.Tensor | None = None):
        with torch.no_grad():
            z = self.features(pose.detach(), translation.detach())
            if observed is None:
                mask = torch.ones(z.shape[0], self.prior.num_joints)
            else:
                unseen = (~torch.as_tensor(observed, dtype=torch.bool)).to(torch.float64)
                touches = torch.as_tensor(
                    resampling_matrix(len(pose), self.fps, self.prior.fps) > 0, dtype=torch.float64
                )
                mask = (touches @ unseen) == 0
            return self.prior.denoise_standardized(z, mask)

    def energy(self, pose, translation, observed=None, target=None) -> torch.Tensor:
        z = self.features(pose, translation)
        if target is None:
            target = self.reference(pose, translation, observed)
        return (z - target.to(z.dtype)).square().mean()


def default_motion_prior_path(body_model: str = "anny") -> Path:
    """The motion prior shipped for ``body_model`` (``monocap/data/priors/NAME_motion.pt``)."""
    try:
        return packaged("priors", f"{body_model}_motion.pt")
    except MissingDataError as err:
        raise MissingDataError(
            f"no motion prior shipped for body model {body_model} (train one with `monocap train-prior --motion`)"
        ) from err


def load_motion_prior(path: Path | None = None, body_model: str = "anny") -> MotionPrior:
    return MotionPrior.load(default_motion_prior_path(body_model) if path is None else Path(path))


# -- denoising a motion -----------------------------------------------------------------------------------


def _exp(v: np.ndarray) -> np.ndarray:
    """(3,) rotation vector -> (3, 3) matrix (Rodrigues)."""
    theta = float(np.linalg.norm(v))
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    if theta < 1e-9:
        return np.eye(3) + k
    return np.eye(3) + np.sin(theta) / theta * k + (1 - np.cos(theta)) / theta**2 * (k @ k)


def _log(r: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> (3,) rotation vector (closed form; scipy's near a half turn)."""
    cos = (r[0, 0] + r[1, 1] + r[2, 2] - 1) / 2
    if cos < -0.99:
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(r).as_rotvec()
    theta = np.arccos(min(1.0, cos))
    vee = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2
    return vee if theta < 1e-9 else vee * (theta / np.sin(theta))


def _towards(a: np.ndarray, b: np.ndarray, share: float) -> np.ndarray:
    """The rotation ``share`` of the way from a to b (slerp), (3, 3) matrices."""
    return a if share <= 0 else a @ _exp(share * _log(a.T @ b))


def _root_orientation(
    root_in: np.ndarray, ang: np.ndarray, observed: np.ndarray, fps: float, gain: float = 0.15
) -> np.ndarray:
    """(T, 3, 3) input root rotations, (T, 3) predicted angular velocities (pelvis frame), (T,) observed ->
    (T, 3, 3): a two-sided complementary filter. Forward, each frame is the previous one turned by the predicted
    turn, then pulled ``gain`` of the way towards the input where that is observed; backward likewise; the two
    are averaged (slerp) where the input is observed, and over a missing span weighted by the distance to its
    ends, so the turn comes from the net frame to frame and the heading from the input over time."""
    t = len(root_in)
    step = ang / fps  # sin(angle) * axis per frame
    s = np.linalg.norm(step, axis=-1, keepdims=True)
    rotvec = np.where(s > 1e-12, step / np.maximum(s, 1e-12) * np.arcsin(np.clip(s, 0, 1)), step)
    rel = [_exp(v) for v in rotvec]  # R_t^T R_{t+1}
    seen = np.nonzero(observed)[0]
    if len(seen) == 0:  # nothing to anchor: integrate from the first frame's input
        out = [root_in[0]]
        for i in range(1, t):
            out.append(out[-1] @ rel[i - 1])
        return np.stack(out)
    fwd: list = [None] * t
    bwd: list = [None] * t
    for i in range(seen[0], t):
        fwd[i] = root_in[i] if i == seen[0] else _towards(fwd[i - 1] @ rel[i - 1], root_in[i], gain * observed[i])
    for i in range(seen[-1], -1, -1):
        bwd[i] = root_in[i] if i == seen[-1] else _towards(bwd[i + 1] @ rel[i].T, root_in[i], gain * observed[i])
    # the forward estimate's weight: 1/2 where observed, falling across a missing span, 0 before the first
    # observed frame and 1 after the last
    prev = np.maximum.accumulate(np.where(observed, np.arange(t), -1))
    nxt = np.minimum.accumulate(np.where(observed, np.arange(t), t)[::-1])[::-1]
    w = np.where(observed, 0.5, (nxt - np.arange(t)) / np.maximum(nxt - prev, 1))
    w = np.where(prev < 0, 0.0, np.where(nxt >= t, 1.0, w))
    out = np.empty_like(root_in)
    for i in range(t):
        if fwd[i] is None:
            out[i] = bwd[i]
        elif bwd[i] is None:
            out[i] = fwd[i]
        else:
            out[i] = _towards(bwd[i], fwd[i], float(w[i]))
    return out


def _root_path(path_in: np.ndarray, root: np.ndarray, vel: np.ndarray, observed: np.ndarray, fps: float,
               weight_velocity: float = 16.0) -> np.ndarray:  # fmt: skip
    """(T, 3) input pelvis path, (T, 3, 3) root rotations, (T, 3) predicted velocities (pelvis frame, m/s),
    (T,) observed -> (T, 3): the least-squares path that keeps near the observed positions and steps as the
    velocities say (``weight_velocity`` times as much)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    t = len(path_in)
    step = np.einsum("tij,tj->ti", root[:-1], vel[:-1]) / fps  # world steps x_{t+1} - x_t
    d = sp.diags([-np.ones(t - 1), np.ones(t - 1)], [0, 1], shape=(t - 1, t))
    obs = observed.astype(float)
    if obs.sum() == 0:
        obs[0] = 1.0  # anchor the first frame
    a = sp.diags(obs) + weight_velocity * (d.T @ d)
    rhs = obs[:, None] * path_in + weight_velocity * (d.T @ step)
    return np.stack([spsolve(a.tocsc(), rhs[:, k]) for k in range(3)], axis=-1)


def smooth_motion(pose: np.ndarray, translation: np.ndarray, sigma: float = 2.0):
    """A Gaussian filter over time (``sigma`` frames) of (T, J, 3) rotation vectors, as rotation matrices each
    projected back onto a rotation, and of the (T, 3) path."""
    from scipy.ndimage import gaussian_filter1d
    from scipy.spatial.transform import Rotation

    t, j, _ = pose.shape
    mats = Rotation.from_rotvec(pose.reshape(-1, 3)).as_matrix().reshape(t, j, 3, 3)
    mats = gaussian_filter1d(mats, sigma, axis=0, mode="nearest")
    u, _, vt = np.linalg.svd(mats)
    u[..., -1] *= np.sign(np.linalg.det(u @ vt))[..., None]
    rot = Rotation.from_matrix((u @ vt).reshape(-1, 3, 3)).as_rotvec().reshape(t, j, 3)
    return rot, gaussian_filter1d(translation, sigma, axis=0, mode="nearest")


#: The Gaussian filter (frames) after the net in :func:`denoise_pose`: the net removes spikes, fills missing
#: joints and pulls poses towards real ones, but leaves frame-to-frame jitter (its output's acceleration error
#: was 4x the filter's on the benchmark).
SMOOTH_FRAMES = 2.0


def denoise_pose(
    prior: MotionPrior,
    pose: np.ndarray,
    translation: np.ndarray,
    observed: np.ndarray | None = None,
    smooth_frames: float = SMOOTH_FRAMES,
) -> tuple[np.ndarray, np.ndarray]:
    """(T, J, 3) rotation vectors, (T, 3) pelvis path (metres, any world frame) at the prior's frame rate and
    (T, J) observed joints (default: all) -> the denoised (pose, translation) (see :func:`denoise`): the net's
    rotations, the root from :func:`_root_orientation` and :func:`_root_path`, then :func:`smooth_motion` over
    ``smooth_frames`` (0: none)."""
    t = len(pose)
    check_shape("pose", pose, (None, prior.num_joints, 3))
    check_shape("translation", translation, (t, 3))
    if t < 2:
        raise ValueError(f"denoising needs at least 2 frames, got {t}")
    observed = np.ones((t, prior.num_joints), bool) if observed is None else np.asarray(observed, bool)
    check_shape("observed_mask", observed, (t, prior.num_joints))
    check_finite("pose", pose)  # a missing joint is marked in observed_mask, not with NaN
    check_finite("translation", translation)
    p = torch.as_tensor(pose, dtype=torch.float64)
    tr = torch.as_tensor(translation, dtype=torch.float64)
    z = prior.features(p, tr)
    den = prior.unstandardize(prior.denoise_standardized(z, torch.as_tensor(observed)))
    j = prior.num_joints
    local = sixd_to_matrix(den[:, : 6 * (j - 1)].reshape(t, j - 1, 6))
    body = matrix_to_rotvec(local).numpy()
    vel = den[:, 9 * (j - 1) : 9 * (j - 1) + 3].numpy()
    ang = den[:, 9 * (j - 1) + 3 :].numpy()
    root_in = rotvec_to_matrix(p[:, 0]).numpy()
    root = _root_orientation(root_in, ang, observed[:, 0], prior.fps)
    path = _root_path(translation.astype(np.float64), root, vel, observed[:, 0], prior.fps)
    out = np.concatenate([matrix_to_rotvec(torch.as_tensor(root))[:, None].numpy(), body], axis=1)
    if smooth_frames > 0:
        out, path = smooth_motion(out, path, smooth_frames)
    return out, path


def resample_motion(pose: np.ndarray, translation: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, J, 3) rotation vectors and (T, 3) path blended in time by ``weights`` (T', T) (rows summing to 1,
    :func:`resampling_matrix`) -> (T', J, 3), (T', 3): the rotation matrices blended and brought back onto
    SO(3) by Gram-Schmidt, as :class:`MotionPriorAtRate` does, the path blended linearly."""
    a = torch.as_tensor(weights, dtype=torch.float64)
    rot = blend_rotations(a, rotvec_to_matrix(torch.as_tensor(pose, dtype=torch.float64)))
    return matrix_to_rotvec(rot).numpy(), (a @ torch.as_tensor(translation, dtype=torch.float64)).numpy()


def denoise_pose_at_rate(
    prior: MotionPrior,
    pose: np.ndarray,
    translation: np.ndarray,
    fps: float,
    observed: np.ndarray | None = None,
    smooth_frames: float = SMOOTH_FRAMES,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`denoise_pose` for a clip at ``fps`` (:attr:`MotionPriorAtRate.MIN_FPS`-``MAX_FPS``): resampled to
    the prior's rate (:func:`resample_motion`; a resampled frame observed where every frame it blends is),
    denoised there (``smooth_frames`` in the prior's frames), and resampled back to the clip's frames. The
    resampled clip reaches to or just past the clip's last frame (its last frame then holds the clip's: under
    one prior frame). At the prior's own rate it is :func:`denoise_pose`."""
    if abs(float(fps) / prior.fps - 1) <= 0.01:
        return denoise_pose(prior, pose, translation, observed, smooth_frames)
    problem = prior.rate_problem(fps)
    if problem is not None:
        raise ValueError(problem)
    t = len(pose)
    check_shape("pose", pose, (None, prior.num_joints, 3))
    check_shape("translation", translation, (t, 3))
    observed = np.ones((t, prior.num_joints), bool) if observed is None else np.asarray(observed, bool)
    check_shape("observed_mask", observed, (t, prior.num_joints))
    there = resampling_matrix(t, fps, prior.fps, count=int(np.ceil((t - 1) * prior.fps / fps - 1e-9)) + 1)
    p, tr = resample_motion(pose, translation, there)
    seen = ((there > 0).astype(np.float64) @ (~observed).astype(np.float64)) == 0
    p, tr = denoise_pose(prior, p, tr, seen, smooth_frames)
    return resample_motion(p, tr, resampling_matrix(len(p), prior.fps, fps, count=t))


def denoise(motion, observed_mask: np.ndarray | None = None, prior: MotionPrior | None = None, body=None):
    """A noisy, partly missing motion -> a plausible motion near it, of the same type.

    motion: anything with ``pose`` (T, J, 3), ``translation`` (T, 3) and ``fps`` (a
    :class:`~monocap.types.Motion`, a :class:`~monocap.mocap.retarget.RetargetedMotion`) on Anny's fitting
    skeleton, at 10-240 frames/s (at another rate than the prior's 30, resampled there and back:
    :func:`denoise_pose_at_rate`). observed_mask: (T, J) bool, the joints observed (default: all).
    prior: default the shipped one. For a :class:`~monocap.types.Motion`, ``body`` (its body model) recomputes
    ``joints_world``; its camera-frame joints and vertices, which would be stale, are dropped.
    """
    from dataclasses import replace

    from monocap.types import Motion

    prior = load_motion_prior() if prior is None else prior
    pose, translation = denoise_pose_at_rate(
        prior, np.asarray(motion.pose), np.asarray(motion.translation), float(motion.fps), observed_mask
    )
    if not isinstance(motion, Motion):
        return replace(motion, pose=pose, translation=translation)
    if body is None:
        raise ValueError("denoising a Motion needs its body model (body=) to recompute its joints")
    with torch.no_grad():
        out = body(
            torch.as_tensor(pose, dtype=body.dtype),
            torch.as_tensor(motion.shape, dtype=body.dtype),
            torch.as_tensor(translation, dtype=body.dtype),
        )
    from monocap.layout import COCO23_NAMES

    names = tuple(COCO23_NAMES) + tuple(f"{n}_joint" for n in body.joint_names)  # as the fit writes them
    if tuple(motion.joint_names) != names:
        raise ValueError("the motion's joints are not the coco23 keypoints and fitting joints of its body model")
    joints = np.concatenate([out.keypoints.double().numpy(), out.joints.double().numpy()], axis=1)
    return replace(
        motion, pose=pose, translation=translation, joints_world=joints, joints_cam=None, vertices_cam=None,
        faces=None,
    )  # fmt: skip


# -- corruption and training ------------------------------------------------------------------------------


@dataclass(frozen=True)
class CorruptionConfig:
    """How training (and ``monocap bench prior``) corrupts a clean window. Per window: a rotation noise level
    drawn up to ``rotation_sigma`` radians (half white, half smoothed over 9 frames), root orientation noise up
    to ``root_sigma`` radians, path noise up to ``path_sigma`` metres; spikes with probability ``spike_prob``
    (a joint's rotation ``spike_angle`` radians off for 1-3 frames); each joint-frame dropped with a probability
    up to ``dropout``; up to ``spans`` occluded spans of up to ``span_frames`` frames, each hiding a limb, the
    legs, the upper body or (``whole_body_share`` of them) everything, root included; ``clean_share`` of the
    windows left clean."""

    rotation_sigma: float = 0.25
    root_sigma: float = 0.08
    path_sigma: float = 0.03
    spike_prob: float = 0.3
    spike_angle: tuple[float, float] = (0.6, 1.6)
    dropout: float = 0.15
    spans: int = 2
    span_frames: int = 30
    whole_body_share: float = 0.2
    clean_share: float = 0.15
    #: Draw the levels up to the maxima (training) or use the maxima themselves (a fixed benchmark).
    random_levels: bool = True


def limb_groups(joint_names: tuple[str, ...]) -> list[list[int]]:
    """Joint sets an occluder hides together: each arm, each leg, both legs, the upper body, everything."""
    idx = {n: i for i, n in enumerate(joint_names)}

    def pick(*names):
        return [idx[n] for n in names if n in idx]

    legs = {s: pick(f"{s}_knee", f"{s}_ankle", f"{s}_foot") for s in ("left", "right")}
    arms = {s: pick(f"{s}_elbow", f"{s}_wrist") for s in ("left", "right")}
    upper = pick("spine3", "neck", "head", "left_collar", "right_collar", "left_shoulder", "right_shoulder")
    upper += arms["left"] + arms["right"]
    return [arms["left"], arms["right"], legs["left"], legs["right"], legs["left"] + legs["right"], upper,
            list(range(len(joint_names)))]  # fmt: skip


def corrupt(
    pose: torch.Tensor, translation: torch.Tensor, config: CorruptionConfig, groups: list[list[int]],
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:  # fmt: skip
    """(B, T, J, 3) rotation vectors and (B, T, 3) paths -> (noisy rotation matrices (B, T, J, 3, 3), noisy
    paths (B, T, 3), observed (B, T, J) bool), drawn from ``generator`` (see :class:`CorruptionConfig`)."""
    b, t, j, _ = pose.shape
    dtype = pose.dtype

    def rand(*shape):
        return torch.rand(*shape, generator=generator, dtype=dtype)

    def randn(*shape):
        return torch.randn(*shape, generator=generator, dtype=dtype)

    def level(maximum):
        return rand(b) * maximum if config.random_levels else torch.full((b,), float(maximum), dtype=dtype)

    clean = rand(b) < config.clean_share if config.random_levels else torch.zeros(b, dtype=torch.bool)
    keep = (~clean).to(dtype)
    sigma = level(config.rotation_sigma) * keep
    white = randn(b, t, j, 3)
    slow = (
        torch.nn.functional.avg_pool1d(randn(b * j * 3, 1, t + 8), 9, stride=1).reshape(b, j, 3, t).permute(0, 3, 1, 2)
        * 3.0
    )  # about unit variance
    noise = (0.7 * white + 0.7 * slow) * sigma[:, None, None, None]
    noise[:, :, 0] *= (level(config.root_sigma) * keep / sigma.clamp_min(1e-6))[:, None, None]
    spikes = (rand(b) < config.spike_prob) & ~clean
    for i in torch.nonzero(spikes)[:, 0].tolist():
        start = int(rand(1) * (t - 3))
        length = 1 + int(rand(1) * 3)
        joint = 1 + int(rand(1) * (j - 1))
        axis = randn(3)
        angle = config.spike_angle[0] + rand(1) * (config.spike_angle[1] - config.spike_angle[0])
        noise[i, start : start + length, joint] += axis / axis.norm() * angle
    rot = rotvec_to_matrix(pose) @ rotvec_to_matrix(noise)
    path = translation + randn(b, t, 3) * (level(config.path_sigma) * keep)[:, None, None]
    observed = rand(b, t, j) >= (level(config.dropout) * keep)[:, None, None]
    for i in range(b):
        if clean[i]:
            continue
        for _ in range(int(rand(1) * (config.spans + 1))):
            length = 1 + int(rand(1) * config.span_frames)
            start = int(rand(1) * max(t - length, 1))
            whole = rand(1) < config.whole_body_share
            joints = groups[-1] if whole else groups[int(rand(1) * (len(groups) - 1))]
            observed[i, start : start + length, joints] = False
    return rot, path, observed


@dataclass(frozen=True)
class MotionTrainConfig:
    """Training of the motion prior (``monocap train-prior --motion``)."""

    seed: int = 0
    steps: int = 6000
    minutes: float = 30.0  # stop early when this is spent (the budget on this CPU)
    batch: int = 32
    lr: float = 1e-3
    hidden: int = 128
    blocks: int = 8
    window: int = WINDOW
    speeds: tuple[float, ...] = (0.8, 1.0, 1.25)
    val_every: int = 10  # every n-th train clip (sorted by name) is held out for the validation loss
    val_windows: int = 256
    log_every: int = 250
    position_weight: float = 0.5
    acceleration_weight: float = 0.5
    dropout: float = 0.1
    weight_decay: float = 1e-2


def _clip_sequences(paths: list[Path], body, speeds: tuple[float, ...]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each clip retargeted to Anny at each speed (played at 30 frames/s), and its mirror image."""
    from monocap.mocap.bvh import read_bvh
    from monocap.mocap.retarget import retarget_bvh
    from monocap.priors.gmm import mirror_body_pose

    names = tuple(body.joint_names)
    shape = np.full(body.shape_dim, 0.5)
    out = []
    for path in paths:
        clip = read_bvh(path)
        for speed in speeds:
            m = retarget_bvh(clip, body, shape, fps=FPS / speed, name=clip_name(path))
            if len(m.pose) < 8:
                continue
            out.append((m.pose, m.translation))
            out.append((mirror_body_pose(m.pose, names), m.translation * np.array([-1.0, 1.0, 1.0])))
    return out


def _windows(seqs, window: int, rng: np.random.Generator, n: int):
    """n random windows (pose (n, W, J, 3), path (n, W, 3)) from the sequences, each drawn in proportion to
    its length; a sequence shorter than a window is repeated at its ends (held still)."""
    lengths = np.array([len(p) for p, _ in seqs], float)
    picks = rng.choice(len(seqs), size=n, p=lengths / lengths.sum())
    poses, paths = [], []
    for k in picks:
        p, tr = seqs[k]
        if len(p) < window:
            idx = np.clip(np.arange(window) - rng.integers(0, window - len(p) + 1), 0, len(p) - 1)
        else:
            s = rng.integers(0, len(p) - window + 1)
            idx = np.arange(s, s + window)
        poses.append(p[idx])
        paths.append(tr[idx] - tr[idx[0]])
    return torch.as_tensor(np.stack(poses)), torch.as_tensor(np.stack(paths))


def _loss(net, prior_stats, skeleton, clean_pose, clean_path, noisy_rot, noisy_path, observed, position_weight,
          acceleration_weight=0.0):  # fmt: skip
    mean, std = prior_stats
    clean_rot = rotvec_to_matrix(clean_pose)
    target = (features_from_matrices(clean_rot, clean_path, skeleton, FPS) - mean) / std
    noisy = (features_from_matrices(noisy_rot, noisy_path, skeleton, FPS) - mean) / std
    x = noisy * feature_mask(observed).to(noisy.dtype)
    pred = net(x.float(), observed.float()).double()
    j = len(skeleton.joint_names)
    feat = (pred - target).square().mean()
    rot = sixd_to_matrix(
        (pred[..., : 6 * (j - 1)] * std[: 6 * (j - 1)] + mean[: 6 * (j - 1)]).unflatten(-1, (j - 1, 6))
    )
    eye = torch.eye(3, dtype=rot.dtype).expand(*rot.shape[:-3], 1, 3, 3)
    fk = pelvis_frame_positions(torch.cat([eye, rot], dim=-3), skeleton)
    ref = pelvis_frame_positions(clean_rot, skeleton)
    pos = ((fk - ref) / POSITION_SCALE).square().sum(-1).mean()
    total = feat + position_weight * pos
    if acceleration_weight > 0:

        def second_difference(x):
            return x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]

        acc = ((second_difference(fk) - second_difference(ref)) / ACCELERATION_SCALE).square().sum(-1).mean()
        total = total + acceleration_weight * acc
    return total, feat, pos


def train_motion_prior(config: MotionTrainConfig | None = None, clips_dirs=TRAIN_DIRS, report=print):
    """Train the motion prior on the split's train clips (found in ``clips_dirs``). Returns the
    :class:`MotionPrior`, with its training record (losses, data, seconds) in ``info``."""
    from monocap.body import load_body_model
    from monocap.mocap.split import load_split

    config = config or MotionTrainConfig()
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    split = load_split()
    paths = split.train_paths(clips_dirs)  # fails at once, naming the folders, when the clips are not there
    paths = sorted(paths, key=clip_name)
    val_paths = paths[:: config.val_every]
    train_paths = [p for p in paths if p not in val_paths]
    body = load_body_model("anny")
    skeleton = skeleton_of(body)
    t0 = time.perf_counter()
    train = _clip_sequences(train_paths, body, config.speeds)
    val = _clip_sequences(val_paths, body, (1.0,))
    frames = sum(len(p) for p, _ in train)
    report(f"{len(train_paths)} train clips, {len(val_paths)} validation clips; {frames} training frames with "
           f"mirror and speed copies ({time.perf_counter() - t0:.0f} s to retarget)")  # fmt: skip
    with torch.no_grad():
        sample_pose, sample_path = _windows(train, config.window, rng, 512)
        f = motion_features(sample_pose, sample_path, skeleton, FPS).reshape(-1, feature_dim(len(skeleton.parents)))
        mean, std = f.mean(0), f.std(0).clamp_min(MIN_STD)
    stats = (mean, std)
    dim = feature_dim(len(skeleton.parents))
    net = DenoiserNet(dim, len(skeleton.parents), config.hidden, config.blocks, config.dropout)
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr, total_steps=config.steps, pct_start=0.05)
    groups = limb_groups(skeleton.joint_names)
    corruption = CorruptionConfig()
    gen = torch.Generator().manual_seed(config.seed)
    val_gen = torch.Generator().manual_seed(config.seed + 1)
    val_rng = np.random.default_rng(config.seed + 1)
    val_pose, val_path = _windows(val, config.window, val_rng, config.val_windows)
    val_noisy = corrupt(val_pose, val_path, corruption, groups, val_gen)
    with torch.no_grad():  # the validation loss of returning the corrupted input as it is, for reference
        identity = DenoiserNet(dim, len(skeleton.parents), 8, 1)
        input_loss = float(
            _loss(identity, stats, skeleton, val_pose, val_path, *val_noisy, config.position_weight,
                  config.acceleration_weight)[0]
        )  # fmt: skip
    report(f"validation loss of the corrupted input itself: {input_loss:.4f}")
    best = (float("inf"), 0, None)
    history, running = [], []
    start = time.perf_counter()
    step = 0
    for step in range(1, config.steps + 1):
        pose, path = _windows(train, config.window, rng, config.batch)
        with torch.no_grad():
            noisy_rot, noisy_path, observed = corrupt(pose, path, corruption, groups, gen)
        loss, _, _ = _loss(
            net, stats, skeleton, pose, path, noisy_rot, noisy_path, observed, config.position_weight,
            config.acceleration_weight,
        )  # fmt: skip
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        sched.step()
        running.append(loss.item())
        out_of_time = time.perf_counter() - start > 60 * config.minutes
        if step % config.log_every == 0 or step == config.steps or out_of_time:
            net.eval()
            with torch.no_grad():
                v, vf, vp = _loss(
                    net, stats, skeleton, val_pose, val_path, *val_noisy, config.position_weight,
                    config.acceleration_weight,
                )  # fmt: skip
            net.train()
            row = {"step": step, "train_loss": round(float(np.mean(running)), 4), "val_loss": round(float(v), 4),
                   "val_feature": round(float(vf), 4), "val_position": round(float(vp), 4),
                   "seconds": round(time.perf_counter() - start, 1)}  # fmt: skip
            history.append(row)
            running = []
            report(json.dumps(row))
            if row["val_loss"] < best[0]:  # early stopping: the weights of the best validation loss are kept
                best = (row["val_loss"], step, {k: v.clone() for k, v in net.state_dict().items()})
        if out_of_time:
            report(f"stopping at step {step}: the {config.minutes:g}-minute budget is spent")
            break
    if best[2] is not None:
        net.load_state_dict(best[2])
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    info = {
        "best_step": best[1],
        "best_val_loss": best[0],
        "val_loss_of_input": round(input_loss, 4),
        "config": asdict(config),
        "corruption": asdict(corruption),
        "train_clips": [clip_name(p) for p in train_paths],
        "validation_clips": [clip_name(p) for p in val_paths],
        "training_frames": frames,
        "steps": step,
        "seconds": round(time.perf_counter() - start, 1),
        "history": history,
        "parameters": sum(p.numel() for p in net.parameters()),
    }
    return MotionPrior(net, mean.numpy(), std.numpy(), skeleton, FPS, config.window, info)
