"""The scene's depth for 002's refinement: read from files, or built from geometry and the person's motion;
and 002's polyline depth calibration (eq. 2-3).

Depth maps are (H, W) float32 camera-frame Z in metres, NaN where invalid (OpenCV camera).

- :func:`load_depth`: ``--depth DIR``: 16-bit PNG in millimetres (0 = invalid), or ``.npy`` / ``.npz`` in
  metres (an ``.npz`` holds one array, or ``depth_m``, or ``depth``); one file for the clip or one per frame
  (files sorted by name). Wrong sizes, a wrong count, unreadable or all-invalid maps raise
  :class:`~monocap.errors.FormatError` naming the file.
- :func:`geometric_depth`: the default (no depth network can be installed here). The floor's depth where the
  pixel's ray meets the ground plane (world y = 0, the fit's ground) nearer than ``far``; elsewhere a wall
  facing the camera at ``far`` = the person's farthest distance + ``wall_margin`` (what it assumes where it
  knows nothing: the room ends a little behind the person). Then the person's motion: where the fitted body
  (eroded) is seen in the person mask, the scene there is behind the body (depth >= the nearest body depth
  seen there + ``margin``); where the fitted body should be seen in most of the frames that cover a pixel but
  the mask shows background, something stands in front (an occluder: depth = the body's median depth there
  - ``margin``). It is metric by construction (the fit's scale) and is not calibrated.
- :func:`calibrate_polyline`: K cluster centres of the input depth (1D k-means) are the polyline's knots; a
  learnable output value per knot, piecewise-linear between knots and linear beyond the ends; fitted by the
  L1 distance to the motion's depth on the motion's pixels (eq. 3), with a small penalty on the change of
  the output/input ratio between neighbouring knots so that knots with no motion pixels follow their
  neighbours' scale instead of staying uncalibrated.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from monocap.errors import FormatError

DEPTH_SUFFIXES = (".png", ".npy", ".npz")


def _read_one(path: Path, size: tuple[int, int]) -> np.ndarray:
    width, height = size
    try:
        if path.suffix == ".png":
            import cv2

            raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if raw is None:
                raise FormatError(f"{path}: cannot read the PNG")
            if raw.dtype != np.uint16 or raw.ndim != 2:
                raise FormatError(
                    f"{path}: a depth PNG must be 16-bit single-channel (millimetres), got {raw.dtype} {raw.shape}"
                )
            depth = np.where(raw > 0, raw.astype(np.float32) / 1000.0, np.nan)
        elif path.suffix == ".npy":
            depth = np.load(path, allow_pickle=False).astype(np.float32)
        else:
            with np.load(path, allow_pickle=False) as data:
                names = [k for k in ("depth_m", "depth") if k in data.files]
                if not names and len(data.files) != 1:
                    raise FormatError(f"{path}: expected one array, or one named depth_m or depth; found {data.files}")
                depth = data[names[0] if names else data.files[0]].astype(np.float32)
    except (OSError, ValueError) as err:
        raise FormatError(f"{path}: cannot read: {err}") from err
    depth = np.squeeze(depth)
    if depth.shape != (height, width):
        raise FormatError(f"{path}: depth of size {depth.shape[::-1]} (W, H), the video is {width}x{height}")
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)
    if np.isnan(depth).all():
        raise FormatError(f"{path}: every depth value is invalid (zero, negative or not finite)")
    return depth


def load_depth(folder: Path, num_frames: int, size: tuple[int, int]) -> np.ndarray:
    """(1 or T, H, W) float32 metres from ``folder`` (see the module docstring)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(f"{folder}: depth folder not found")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in DEPTH_SUFFIXES)
    if not files:
        raise FormatError(f"{folder}: no depth files ({', '.join(DEPTH_SUFFIXES)})")
    if len(files) not in (1, num_frames):
        raise FormatError(f"{folder}: {len(files)} depth files; expected 1 (the clip) or {num_frames} (one per frame)")
    return np.stack([_read_one(p, size) for p in files])


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 3) camera-frame ray directions with z = 1 through the pixel centres."""
    xs, ys = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    x = (xs - K[0, 2] - K[0, 1] * (ys - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (ys - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def floor_depth(K: np.ndarray, world_to_cam: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) depth of the ground plane (world y = 0, up +y) along each pixel's ray; inf where the ray does
    not meet it in front of the camera."""
    rot, t = world_to_cam[:3, :3], world_to_cam[:3, 3]
    centre = -rot.T @ t
    dirs = pixel_rays(K, width, height) @ rot  # world directions (z_cam = 1 per unit of depth)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = -centre[1] / dirs[..., 1]
    return np.where(np.isfinite(depth) & (depth > 0), depth, np.inf)


def backproject(depth: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray) -> np.ndarray:
    """(H, W) depth -> (H, W, 3) world points."""
    h, w = depth.shape
    cam = pixel_rays(K, w, h) * depth[..., None]
    rot, t = world_to_cam[:3, :3], world_to_cam[:3, 3]
    return (cam - t) @ rot


@dataclass(frozen=True)
class GeometricDepthConfig:
    """wall_margin: metres behind the person's farthest distance where the unknown scene is put. margin:
    metres between the body and the scene behind or in front of it. erode_frac: the rendered body is eroded
    by this fraction of its image height before it is trusted. occluder_share: share of the covering frames
    in which the body must be hidden for a pixel to count as an occluder; occluder_frames: and at least this
    many frames."""

    wall_margin: float = 2.0
    margin: float = 0.25
    erode_frac: float = 0.01
    occluder_share: float = 0.6
    occluder_frames: int = 3


def _erode(mask: np.ndarray, radius: int) -> np.ndarray:
    import cv2

    if radius <= 0:
        return mask
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.erode(mask.astype(np.uint8), kernel) > 0


class DepthEvidence:
    """What the fitted body says about the scene's depth (the module docstring), gathered frame by frame so
    that a clip's rendered bodies are never held together: :meth:`add` each frame, then :meth:`depth`."""

    def __init__(self, height: int, width: int, config: GeometricDepthConfig | None = None):
        self.config = config or GeometricDepthConfig()
        self.nearest_seen = np.full((height, width), np.inf)
        self.covered = np.zeros((height, width), dtype=np.int64)
        self.hidden = np.zeros((height, width), dtype=np.int64)
        self.hidden_depth = np.zeros((height, width))
        self.farthest = -np.inf

    def add(self, body_depth: np.ndarray, person_mask: np.ndarray) -> None:
        """body_depth: (H, W) the fitted mesh's rendered depth (inf where it is not drawn); person_mask: (H, W)
        bool the detector's mask of the same frame."""
        drawn = np.isfinite(body_depth)
        if not drawn.any():
            return
        self.farthest = max(self.farthest, float(body_depth[drawn].max()))
        rows = np.flatnonzero(drawn.any(axis=1))
        core = _erode(drawn, max(1, round(self.config.erode_frac * (rows[-1] - rows[0] + 1))))
        seen = core & person_mask
        self.nearest_seen[seen] = np.minimum(self.nearest_seen[seen], body_depth[seen])
        gone = core & ~_dilate(person_mask, 2)
        self.covered += core
        self.hidden += gone
        self.hidden_depth[gone] += body_depth[gone]

    def depth(self, K: np.ndarray, world_to_cam: np.ndarray) -> tuple[np.ndarray, dict]:
        """(H, W) float32 scene depth and a summary (pixel shares of each source)."""
        config = self.config
        h, w = self.covered.shape
        far = self.farthest + config.wall_margin if np.isfinite(self.farthest) else 10.0
        depth = floor_depth(K, world_to_cam, w, h)
        floor = depth < far
        depth = np.where(floor, depth, far)
        behind = np.isfinite(self.nearest_seen)
        depth = np.where(behind, np.maximum(depth, self.nearest_seen + config.margin), depth)
        hidden = self.hidden
        occluder = (hidden >= config.occluder_frames) & (hidden >= config.occluder_share * np.maximum(self.covered, 1))
        occ_depth = np.where(occluder, self.hidden_depth / np.maximum(hidden, 1) - config.margin, np.inf)
        depth = np.where(occluder, np.maximum(np.minimum(depth, occ_depth), 0.1), depth)
        summary = {
            "floor_share": round(float(floor.mean()), 4),
            "wall_share": round(float((~floor).mean()), 4),
            "behind_person_share": round(float(behind.mean()), 4),
            "occluder_share": round(float(occluder.mean()), 4),
            "wall_depth_m": round(far, 3),
        }
        return depth.astype(np.float32), summary


def geometric_depth(
    K: np.ndarray,
    world_to_cam: np.ndarray,
    body_depth: np.ndarray,
    person_masks: np.ndarray,
    config: GeometricDepthConfig | None = None,
) -> tuple[np.ndarray, dict]:
    """:class:`DepthEvidence` of the frames ``body_depth`` (T, H, W) (inf where the body is not drawn) and
    ``person_masks`` (T, H, W) bool: (H, W) float32 scene depth and a summary."""
    evidence = DepthEvidence(*body_depth.shape[1:], config)
    for bd, mask in zip(body_depth, person_masks, strict=True):
        evidence.add(bd, mask)
    return evidence.depth(K, world_to_cam)


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    import cv2

    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel) > 0


# -- polyline calibration (002 eq. 2-3) --------------------------------------------------------------------


@dataclass(frozen=True)
class Polyline:
    """A piecewise-linear map of depth: ``knots`` (K,) increasing input values, ``values`` (K,) outputs;
    linear between knots, and beyond the ends along the end segments."""

    knots: np.ndarray
    values: np.ndarray

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        return _polyline(torch.as_tensor(depth, dtype=torch.float64), torch.as_tensor(self.knots),
                         torch.as_tensor(self.values)).numpy()  # fmt: skip


def _polyline(x: torch.Tensor, knots: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """Eq. 2: D_i = d_k + (d_{k+1} - d_k) w_i, w_i the position of x_i between knots k and k+1 (may leave
    [0, 1] beyond the end knots: linear extrapolation). NaN stays NaN."""
    k = torch.clamp(torch.searchsorted(knots, x.contiguous()) - 1, 0, len(knots) - 2)
    x0, x1 = knots[k], knots[k + 1]
    wgt = (x - x0) / (x1 - x0)
    return values[k] + (values[k + 1] - values[k]) * wgt


def kmeans_1d(values: np.ndarray, k: int, iterations: int = 30) -> np.ndarray:
    """(k,) sorted distinct cluster centres of 1D ``values`` (quantile start, Lloyd iterations)."""
    v = np.sort(values[np.isfinite(values)].astype(np.float64))
    if len(v) == 0:
        raise FormatError("depth calibration: no valid depth values")
    centres = np.quantile(v, (np.arange(k) + 0.5) / k)
    for _ in range(iterations):
        edges = (centres[1:] + centres[:-1]) / 2
        label = np.searchsorted(edges, v)
        new = np.array([v[label == i].mean() if (label == i).any() else centres[i] for i in range(k)])
        if np.allclose(new, centres):
            break
        centres = new
    centres = np.unique(np.round(centres, 6))
    if len(centres) < 2:
        centres = np.array([v[0], v[0] + 1e-3]) if v[-1] <= v[0] else np.array([v[0], v[-1]])
    return centres


def calibrate_polyline(
    depth: np.ndarray, source: np.ndarray, target: np.ndarray, k: int = 8, smooth: float = 0.05, steps: int = 400
) -> Polyline:
    """Fit the polyline: knots from k-means of ``depth`` (any shape, the full map(s) to calibrate), outputs
    by minimizing mean |polyline(source) - target| (eq. 3; ``source``, ``target`` (N,) the input depth and the
    motion's depth on the motion's pixels) + ``smooth`` * sum of squared changes of log(output / knot)."""
    ok = np.isfinite(source) & np.isfinite(target) & (target > 0)
    if ok.sum() < 10:
        raise FormatError(f"depth calibration: only {int(ok.sum())} pixels where the person and the depth overlap")
    knots = torch.as_tensor(kmeans_1d(depth.ravel(), k))
    src = torch.as_tensor(source[ok], dtype=torch.float64)
    tgt = torch.as_tensor(target[ok], dtype=torch.float64)
    scale0 = float(torch.median(tgt / src.clamp_min(1e-6)))
    log_ratio = torch.full((len(knots),), np.log(max(scale0, 1e-6)), dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([log_ratio], lr=0.02)
    for step in range(steps):
        if step == steps // 2:
            for group in opt.param_groups:
                group["lr"] = 0.005
        opt.zero_grad()
        values = knots * torch.exp(log_ratio)
        loss = (_polyline(src, knots, values) - tgt).abs().mean() / tgt.mean()
        loss = loss + smooth * (log_ratio[1:] - log_ratio[:-1]).pow(2).sum()
        loss.backward()
        opt.step()
    with torch.no_grad():
        values = (knots * torch.exp(log_ratio)).numpy()
    return Polyline(knots.numpy(), values)


def depth_errors(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """AbsRel (mean |pred - gt| / gt) and RMSE (metres) on pixels valid in both."""
    ok = np.isfinite(pred) & np.isfinite(gt) & (gt > 0)
    if not ok.any():
        return {"abs_rel": float("nan"), "rmse_m": float("nan")}
    d = pred[ok].astype(np.float64) - gt[ok]
    return {"abs_rel": float(np.mean(np.abs(d) / gt[ok])), "rmse_m": float(np.sqrt(np.mean(d**2)))}
