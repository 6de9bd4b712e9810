"""Camera tracking for a moving camera: corner tracks on the background, incremental bundle adjustment over
keyframes with the focal length refined, then every frame's pose.

Conventions: OpenCV camera; poses are world-to-camera, ``x_cam = R @ x_world + t``; the world frame is the
first tracked frame's camera (frame 0's unless the clip starts untracked, see **Breaks**); translations are in
the tracker's own unit (the median depth of the first keyframe's points is 1) until the person fixes the metric
scale (the moving-camera fit, :mod:`monocap.fit.pipeline`).

1. **Tracks** (:func:`track_features`): frames downscaled to at most ``width`` pixels, grey; corners away from the
   person (their mask and keypoint box, dilated: the person moves and would bias the camera) tracked frame to
   frame with pyramidal Lucas-Kanade, checked forward and backward and against a RANSAC fundamental matrix,
   and topped up with new corners where the tracks thin out.
2. **Keyframes** every ``keyframe_gap`` frames (and the last). Each point is anchored in the first keyframe
   that sees it, as the pixel there (its bearing ``b = K^-1 [u v 1]``) and an inverse depth ``rho``; keyframe
   ``j`` sees it at ``K (R_j R_a^T b + rho (t_j - R_j R_a^T t_a))`` (homogeneous), which stays finite for a
   point at infinity (``rho = 0``), so a camera that only rotates is tracked as well as one that moves.
3. **Incremental bundle adjustment**: each new keyframe starts at the constant-velocity prediction, its pose
   is solved against the points already known, new points start at the median inverse depth, and the last
   ``window`` keyframes and their points are adjusted together (robust soft-L1 loss, scale ``robust_px``).
   A global adjustment over every keyframe then refines the focal length too (shared fx = fy, principal point
   at the centre; a weak prior holds it at the initial guess where the motion cannot tell: a camera that
   barely rotates or moves). Weak priors on the inverse depths fix the scale's gauge.
4. **Every frame**: the poses between keyframes are solved against the fixed points, started from the
   keyframes' interpolation.

A camera whose path stays under ``rotation_only_share`` of the scene's median depth is reported as rotating
only, its translation set to zero (a tripod's pan: the path is then rotation, and no scale is needed).

**Breaks**: where under ``min_tracks`` tracks go on from one frame to the next (a blurred or blank stretch, the
person filling the frame), the points of the last frame before it are looked for again in each frame after it
(Lucas-Kanade over a deeper pyramid, then again from where a homography of those found puts the rest), and
those found go on under their own ids, so the bundle adjustment joins both sides in one world and one scale.
The frames of the break are not keyframes; their poses are interpolated between the keyframes on either side
and they are not registered. Where the points are not found again, the clip's tracked part is the longest run
of keyframes joined by shared points, and the frames outside it are held at its nearest pose, not registered
(:attr:`CameraTrack.untracked_spans` names them), never chained by a guess. Raises :class:`TrackingError`
when no such run spans ``min_tracked_frames`` (too few corners: a blank wall, strong blur, the person filling
the frame); the message names the frame.
"""

import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix
from scipy.spatial.transform import Rotation

from monocap.camera.motion import _person_mask
from monocap.errors import MonocapError
from monocap.geometry import slerp_rotvecs
from monocap.types import Detections, Record, Video

#: A focal length estimate whose standard deviation (of log f, from the data alone) exceeds this is flagged:
#: on the moving suite the four clips whose focal length was found had 0.07-0.27%, the two it was not 2.2% and
#: 7.3% (a camera that turns 0 degrees; one that slides sideways, where focal length and depth trade off).
FOCAL_LOOSE = 0.02


class TrackingError(MonocapError):
    """The camera cannot be tracked on this video (too little background texture, the tracks lost)."""


@dataclass(frozen=True)
class TrackConfig:
    """width: frames downscaled to at most this width (pixels) for tracking; corners: corners kept per frame;
    min_distance: least spacing between corners (pixels at ``width``); margin: person mask dilation (pixels at
    ``width``); keyframe_gap: frames between keyframes; window: keyframes adjusted together as each is added;
    min_tracks: background tracks a frame needs to be tracked; robust_px: scale of the robust loss (pixels);
    refine_focal: refine the focal length in the global adjustment; focal_prior: weight of ``log(f / f0)``
    (a residual in pixels: 3 means a 10% change costs as much as 0.3 px on one point); depth_prior: weight of
    each point's inverse depth against its start value (the scale gauge); rotation_only_share: a camera path
    under this share of the median scene depth counts as rotation only; local_iterations / global_iterations:
    the most residual evaluations of each windowed adjustment / of the final one; focal_rounds /
    focal_round_iterations / focal_settled: with the focal length refined, at most this many more rounds of
    the final adjustment of that many evaluations, until a round moves the focal length by less than this
    (in log f: 0.002 is 0.2%; the walk with the shaking camera took 200 evaluations to reach it, from +22%
    error after 60 to +2%); segment / overlap: a long clip's segments and the frames they share
    (:func:`track_camera`); reacquire_frames: after a break (under
    ``min_tracks`` tracks survive from one frame to the next: a blurred, blank or covered stretch), for how
    many frames the points of the last frame before it are looked for again; reacquire_share: the share of
    them that must be found again (and at least ``min_tracks``) for the tracks to go on across the break;
    link_points: points two keyframes must share to be solved in one world (fewer: the clip's tracked part
    is the longest run so joined, the other frames are not tracked); min_tracked_frames: the least frames
    that run must span, else :class:`TrackingError`."""

    width: int = 640
    corners: int = 400
    min_distance: int = 10
    margin: int = 12
    keyframe_gap: int = 3
    window: int = 8
    min_tracks: int = 20
    robust_px: float = 1.0
    refine_focal: bool = True
    focal_prior: float = 3.0
    depth_prior: float = 0.05
    rotation_only_share: float = 0.005
    local_iterations: int = 15
    global_iterations: int = 60
    focal_rounds: int = 7
    focal_round_iterations: int = 20
    focal_settled: float = 0.002
    segment: int = 600
    overlap: int = 30
    reacquire_frames: int = 150
    reacquire_share: float = 0.1
    link_points: int = 12
    min_tracked_frames: int = 10


@dataclass(frozen=True)
class Tracks:
    """Corner tracks: observation m is track ``track[m]`` seen in frame ``frame[m]`` at ``uv[m]`` (full-size
    pixels). num_frames: frames tracked; corners: (T,) background tracks alive in each frame."""

    frame: np.ndarray
    track: np.ndarray
    uv: np.ndarray
    num_frames: int
    corners: np.ndarray


@dataclass(frozen=True)
class CameraTrack(Record):
    """A tracked camera. rotation (T, 3, 3), translation (T, 3): world-to-camera, world = the first tracked
    frame's camera, translation in the tracker's unit (median depth of the first keyframe's points = 1);
    K (3, 3): the intrinsics used (focal refined when ``focal_estimated``); focal_initial: the focal length it
    started from; keyframes (K,) frame indices; registered (T,) bool: frames with a pose from enough tracks
    (the others: :attr:`untracked_spans`); tracked (T,) int: background points seen per frame;
    reprojection_px (T,) median reprojection error per frame (NaN where not registered); rotation_only: the
    path counted as rotation only (translation zero); path_share: the camera path's extent over the median
    scene depth; points (P, 3): the finite points, world
    frame (for plots); seconds: the time it took; cost: the global adjustment's final robust cost per
    observation (half the squared pixels, soft-L1); focal_sigma: how well the camera's motion fixes the
    focal length, the standard deviation of log f from the data alone (NaN when it was given): over
    ``FOCAL_LOOSE`` the estimate is flagged (``focal_constrained``)."""

    rotation: np.ndarray
    translation: np.ndarray
    K: np.ndarray
    focal_initial: float
    focal_estimated: bool
    keyframes: np.ndarray
    registered: np.ndarray
    tracked: np.ndarray
    reprojection_px: np.ndarray
    rotation_only: bool
    path_share: float
    points: np.ndarray
    seconds: float
    cost: float = float("nan")
    focal_sigma: float = float("nan")

    #: Saved as ``NAME.npz`` + ``NAME.json`` (``monocap run`` keeps it as ``camera_tracker``, so that a resumed
    #: run need not track again).
    KIND: ClassVar[str] = "camera_tracker"
    ARRAYS: ClassVar[tuple[str, ...]] = (
        "rotation", "translation", "K", "keyframes", "registered", "tracked", "reprojection_px", "points",
    )  # fmt: skip

    @property
    def num_frames(self) -> int:
        return len(self.rotation)

    @property
    def untracked_spans(self) -> list[tuple[int, int]]:
        """The runs of frames not registered, as (first, last) frame indices: a break in the tracks (a blurred,
        blank or covered stretch; the camera interpolated between the tracked frames on either side) or, at the
        clip's start or end, frames the tracks never reached or that a break cut off (held at the nearest
        tracked pose)."""
        edges = np.diff(np.concatenate([[0], (~self.registered).astype(np.int8), [0]]))
        starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        return [(int(a), int(b) - 1) for a, b in zip(starts, stops, strict=True)]

    @property
    def focal_constrained(self) -> bool:
        """Whether the estimated focal length is fixed by the camera's motion (always True when it was given)."""
        return not self.focal_estimated or bool(self.focal_sigma < FOCAL_LOOSE)

    def as_dict(self) -> dict:
        """The tracking's figures as JSON-ready values (``camera_track.json``)."""
        finite = self.reprojection_px[np.isfinite(self.reprojection_px)]
        return {
            "frames": self.num_frames,
            "registered": int(self.registered.sum()),
            "keyframes": [int(k) for k in self.keyframes],
            "focal_px": round(float(self.K[0, 0]), 3),
            "focal_initial_px": round(self.focal_initial, 3),
            "focal_estimated": self.focal_estimated,
            "focal_sigma_percent": round(100 * self.focal_sigma, 3) if np.isfinite(self.focal_sigma) else None,
            "focal_constrained": self.focal_constrained,
            "rotation_only": self.rotation_only,
            "path_share_of_depth": round(self.path_share, 5),
            "median_reprojection_px": round(float(np.median(finite)), 4) if len(finite) else None,
            "untracked_frames": [list(span) for span in self.untracked_spans],
            "median_tracked_points": int(np.median(self.tracked)),
            "points": len(self.points),
            "seconds": round(self.seconds, 3),
        }

    def describe(self) -> str:
        """One line: what was tracked."""
        kind = "rotation only" if self.rotation_only else f"path {100 * self.path_share:.1f}% of the scene depth"
        focal = f"focal {self.K[0, 0]:.1f} px" + (
            f" (estimated +-{100 * self.focal_sigma:.1f}%, from {self.focal_initial:.1f})"
            if self.focal_estimated
            else " (given)"
        )
        line = (
            f"tracked {int(self.registered.sum())} of {self.num_frames} frames ({kind}, {focal}, "
            f"{len(self.keyframes)} keyframes, median {int(np.median(self.tracked))} background points a frame)"
        )
        return line + (f"; not tracked: {self.describe_untracked()}" if self.untracked_spans else "")

    def describe_untracked(self) -> str:
        """The untracked frames in words (empty when every frame was tracked)."""
        said = []
        for a, b in self.untracked_spans:
            frames = f"frame {a}" if a == b else f"frames {a}-{b}"
            inside = self.keyframes[0] < a and b < self.keyframes[-1]
            said.append(f"{frames} ({'interpolated' if inside else 'held at the nearest tracked pose'})")
        return ", ".join(said)


def iter_corner_tracks(video: Video, detections: Detections | None, config: TrackConfig):
    """Background corner tracks over ``video`` (module docstring), frame by frame: yields (track ids (N,) int64,
    pixels (N, 2) float64 full size) of the corners alive in each frame; ``detections`` mask the person."""
    import cv2

    from monocap.video import iter_frames

    scale = min(1.0, config.width / video.width)
    size = (max(1, round(video.width * scale)), max(1, round(video.height * scale)))
    w, h = size
    prev = None
    pts = np.zeros((0, 2), np.float32)
    ids = np.zeros(0, np.int64)
    next_id = 0
    lost = None  # after a break: (frame, grey image, pixels, ids) of the last frame before it
    for t, frame in enumerate(iter_frames(video)):
        grey = cv2.cvtColor(cv2.resize(frame, size, interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY)
        allowed = _person_mask(detections, t, (h, w), scale, config.margin)
        if prev is not None and len(pts):
            good, fwd = _follow(prev, grey, pts, allowed, levels=3, window=21, back_px=0.5)
            if good.sum() < config.min_tracks and len(pts) >= config.min_tracks and lost is None:
                lost = (t - 1, prev, pts, ids)
            pts, ids = fwd[good].astype(np.float32), ids[good]
        if lost is not None and lost[0] < t - 1:
            # look for the points of the frame before the break again, over the frames since (wider search)
            good, fwd = _follow(lost[1], grey, lost[2], allowed, levels=5, window=31, back_px=1.0)
            if good.sum() >= 8:  # again from where a homography of those found puts every point
                hom, _ = cv2.findHomography(lost[2][good], fwd[good], cv2.RANSAC, 3.0)
                if hom is not None:
                    guess = cv2.perspectiveTransform(lost[2][:, None], hom)[:, 0].astype(np.float32)
                    again, fwd2 = _follow(lost[1], grey, lost[2], allowed, 3, 21, 1.0, guess)
                    if again.sum() > good.sum():
                        good, fwd = again, fwd2
            if good.sum() >= max(config.min_tracks, config.reacquire_share * len(lost[2])):
                # the points found again go on; the break's own corners end here, so that frames the break's
                # tracks joined are never tied into the world through the frames after it alone
                pts, ids = fwd[good].astype(np.float32), lost[3][good]
                lost = None
            elif t - lost[0] > config.reacquire_frames:
                lost = None
        if len(pts) < config.corners:
            mask = allowed.copy()
            for x, y in pts:
                cv2.circle(mask, (int(x), int(y)), config.min_distance, 0, -1)
            new = cv2.goodFeaturesToTrack(grey, config.corners - len(pts), 0.01, config.min_distance, mask=mask)
            if new is not None:
                new = new[:, 0].astype(np.float32)
                pts = np.concatenate([pts, new])
                ids = np.concatenate([ids, np.arange(next_id, next_id + len(new))])
                next_id += len(new)
        yield ids.copy(), (pts / scale).astype(np.float64)
        prev = grey


def _follow(prev, grey, pts, allowed, levels: int, window: int, back_px: float, guess=None):
    """Pyramidal Lucas-Kanade from ``prev`` to ``grey`` (uint8 images) of ``pts`` (N, 2) float32 (started from
    ``guess`` (N, 2) when given), checked forward and backward within ``back_px``, inside the image and the
    ``allowed`` mask, and against a RANSAC fundamental matrix (1.5 px): (good (N,) bool, the pixels in
    ``grey`` (N, 2))."""
    import cv2

    h, w = grey.shape
    lk = {
        "winSize": (window, window),
        "maxLevel": levels,
        "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
    }
    if guess is None:
        fwd, ok, _ = cv2.calcOpticalFlowPyrLK(prev, grey, pts[:, None], None, **lk)
    else:
        start = guess[:, None].copy()
        fwd, ok, _ = cv2.calcOpticalFlowPyrLK(prev, grey, pts[:, None], start, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    back, ok_back, _ = cv2.calcOpticalFlowPyrLK(grey, prev, fwd, None, **lk)
    fwd, back = fwd[:, 0], back[:, 0]
    inside = (fwd[:, 0] >= 0) & (fwd[:, 0] <= w - 1) & (fwd[:, 1] >= 0) & (fwd[:, 1] <= h - 1)
    good = (ok[:, 0] == 1) & (ok_back[:, 0] == 1) & inside & (np.linalg.norm(back - pts, axis=1) < back_px)
    xi = np.clip(np.round(fwd[:, 0]).astype(int), 0, w - 1)
    yi = np.clip(np.round(fwd[:, 1]).astype(int), 0, h - 1)
    good &= allowed[yi, xi] > 0
    if good.sum() >= 15:
        _, inliers = cv2.findFundamentalMat(pts[good], fwd[good], cv2.FM_RANSAC, 1.5, 0.999)
        if inliers is not None:
            idx = np.flatnonzero(good)
            good[idx[inliers[:, 0] == 0]] = False
    return good, fwd


def tracks_from_frames(frames: list[tuple[np.ndarray, np.ndarray]]) -> Tracks:
    """The :class:`Tracks` of a list of per-frame (track ids, pixels), frames numbered from 0."""
    if not frames:
        raise TrackingError("the video has no frames to track")
    return Tracks(
        frame=np.concatenate([np.full(len(ids), t) for t, (ids, _) in enumerate(frames)]),
        track=np.concatenate([ids for ids, _ in frames]),
        uv=np.concatenate([uv for _, uv in frames]).reshape(-1, 2),
        num_frames=len(frames),
        corners=np.array([len(ids) for ids, _ in frames]),
    )


def track_features(video: Video, detections: Detections | None, config: TrackConfig) -> Tracks:
    """Background corner tracks over the whole of ``video`` (:func:`iter_corner_tracks`), as :class:`Tracks`."""
    return tracks_from_frames(list(iter_corner_tracks(video, detections, config)))


# --- bundle adjustment --------------------------------------------------------------------------------------


def _rotations(rotvecs: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors -> (N, 3, 3) matrices."""
    return Rotation.from_rotvec(rotvecs.reshape(-1, 3)).as_matrix().reshape(-1, 3, 3)


def _skew(v: np.ndarray) -> np.ndarray:
    """(M, 3) vectors -> (M, 3, 3) cross-product matrices ``[v]x``."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


def _left_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """(M, 3) rotation vectors w -> (M, 3, 3) SO(3) left Jacobians: ``exp(w + d) = exp([J d]x) exp(w)`` to first
    order."""
    theta = np.linalg.norm(rotvec, axis=1)[:, None, None]
    k = _skew(rotvec)
    small = theta < 1e-5
    th = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24, (1 - np.cos(th)) / th**2)
    b = np.where(small, 1 / 6 - theta**2 / 120, (th - np.sin(th)) / th**3)
    return np.eye(3) + a * k + b * (k @ k)


def project_anchored(
    w_a: np.ndarray,
    t_a: np.ndarray,
    w_j: np.ndarray,
    t_j: np.ndarray,
    rho: np.ndarray,
    focal: np.ndarray,
    anchor_uv: np.ndarray,
    centre: np.ndarray,
    jacobian: bool = False,
):
    """(M, 2) pixels where camera j sees M inverse-depth points (module docstring), and with ``jacobian`` also
    their (M, 2, 14) derivatives by (w_a, t_a, w_j, t_j, rho, log focal).

    w_a, t_a / w_j, t_j: (M, 3) world-to-camera rotation vectors and translations of each point's anchor camera /
    of the observing camera; rho: (M,) inverse depths in the anchor camera; focal: (M,) or scalar focal length;
    anchor_uv: (M, 2) the anchor pixel; centre: (2,) principal point."""
    n = len(rho)
    focal = np.broadcast_to(np.asarray(focal, dtype=np.float64), (n,))[:, None]
    b = np.concatenate([(anchor_uv - centre) / focal, np.ones((n, 1))], axis=1)
    r_a, r_j = _rotations(w_a), _rotations(w_j)
    v = b - rho[:, None] * t_a
    q = np.einsum("mji,mj->mi", r_a, v)  # R_a^T (b - rho t_a)
    rq = np.einsum("mij,mj->mi", r_j, q)
    p = rq + rho[:, None] * t_j
    z = np.maximum(p[:, 2:], 1e-6)
    uv = focal * p[:, :2] / z + centre
    if not jacobian:
        return uv
    # d uv / d p
    d_pi = np.zeros((n, 2, 3))
    d_pi[:, 0, 0] = d_pi[:, 1, 1] = focal[:, 0] / z[:, 0]
    d_pi[:, :, 2] = -focal * p[:, :2] / z**2
    r_ja = r_j @ np.transpose(r_a, (0, 2, 1))
    d_p = np.zeros((n, 3, 14))
    d_p[:, :, 0:3] = r_ja @ _skew(v) @ _left_jacobian(w_a)
    d_p[:, :, 3:6] = -rho[:, None, None] * r_ja
    d_p[:, :, 6:9] = -_skew(rq) @ _left_jacobian(w_j)
    d_p[:, :, 9:12] = rho[:, None, None] * np.eye(3)
    d_p[:, :, 12] = t_j - np.einsum("mij,mj->mi", r_ja, t_a)
    d_p[:, :, 13] = -np.einsum("mij,mj->mi", r_ja, np.concatenate([b[:, :2], np.zeros((n, 1))], axis=1))
    jac = d_pi @ d_p
    jac[:, :, 13] += uv - centre  # the focal's own factor in f * p / z
    return uv, jac


@dataclass
class _Map:
    """The state of the adjustment: keyframe poses (K, 3) rotation vectors and translations, per point its
    anchor keyframe, anchor pixel and inverse depth, the focal length; observations (keyframe, point, uv)."""

    rotvec: np.ndarray
    transl: np.ndarray
    anchor: np.ndarray
    anchor_uv: np.ndarray
    rho: np.ndarray
    rho_prior: np.ndarray
    focal: float
    focal0: float
    centre: np.ndarray
    obs_kf: np.ndarray
    obs_point: np.ndarray
    obs_uv: np.ndarray
    focal_sigma: float = float("nan")


def _adjust(
    m: _Map,
    free_kf: np.ndarray,
    free_points: np.ndarray,
    use_obs: np.ndarray,
    config: TrackConfig,
    free_focal: bool,
    iterations: int,
) -> None:
    """Adjust the keyframes ``free_kf``, the points ``free_points`` (index arrays) and, if ``free_focal``, the
    focal length, over the observations ``use_obs`` (bool mask), in place; returns the final robust cost per
    observation."""
    nk, npts = len(free_kf), len(free_points)
    kf_col = np.full(len(m.rotvec), -1)
    kf_col[free_kf] = np.arange(nk)
    pt_col = np.full(len(m.rho), -1)
    pt_col[free_points] = np.arange(npts)
    obs = np.flatnonzero(use_obs)
    okf, opt, ouv = m.obs_kf[obs], m.obs_point[obs], m.obs_uv[obs]
    akf = m.anchor[opt]
    n_obs = len(obs)
    n_par = 6 * nk + npts + int(free_focal)
    prior_pts = free_points

    def unpack(x):
        rotvec, transl, rho = m.rotvec.copy(), m.transl.copy(), m.rho.copy()
        rotvec[free_kf] = x[: 3 * nk].reshape(-1, 3)
        transl[free_kf] = x[3 * nk : 6 * nk].reshape(-1, 3)
        rho[free_points] = x[6 * nk : 6 * nk + npts]
        focal = float(np.exp(x[-1])) * m.focal0 if free_focal else m.focal
        return rotvec, transl, rho, focal

    def block_args(rotvec, transl, rho, focal):
        return [rotvec[akf], transl[akf], rotvec[okf], transl[okf], rho[opt], np.full(n_obs, focal)]

    def residual(x):
        rotvec, transl, rho, focal = unpack(x)
        proj = project_anchored(*block_args(rotvec, transl, rho, focal), m.anchor_uv[opt], m.centre)
        parts = [(proj - ouv).ravel(), config.depth_prior * (rho[prior_pts] - m.rho_prior[prior_pts])]
        if free_focal:
            parts.append([config.focal_prior * np.log(focal / m.focal0)])
        return np.concatenate([np.asarray(p, dtype=np.float64) for p in parts])

    def jacobian(x):
        rotvec, transl, rho, focal = unpack(x)
        _, blocks = project_anchored(
            *block_args(rotvec, transl, rho, focal), m.anchor_uv[opt], m.centre, jacobian=True
        )  # (n_obs, 2, 14)
        # the parameter column of each of the 14 block columns (-1: held fixed)
        col = np.full((n_obs, 14), -1)
        for offset, kf in ((0, akf), (6, okf)):
            free = kf_col[kf] >= 0
            for d in range(3):
                col[free, offset + d] = 3 * kf_col[kf[free]] + d
                col[free, offset + 3 + d] = 3 * nk + 3 * kf_col[kf[free]] + d
        free = pt_col[opt] >= 0
        col[free, 12] = 6 * nk + pt_col[opt[free]]
        if free_focal:
            col[:, 13] = n_par - 1
        use = np.broadcast_to(col[:, None, :] >= 0, blocks.shape)
        rows = np.broadcast_to(2 * np.arange(n_obs)[:, None, None] + np.arange(2)[None, :, None], blocks.shape)
        cols = np.broadcast_to(col[:, None, :], blocks.shape)
        r0 = 2 * n_obs
        rows = [rows[use], r0 + np.arange(len(prior_pts))]
        cols = [cols[use], 6 * nk + pt_col[prior_pts]]
        vals = [blocks[use], np.full(len(prior_pts), config.depth_prior)]
        if free_focal:
            rows.append(np.array([r0 + len(prior_pts)]))
            cols.append(np.array([n_par - 1]))
            vals.append(np.array([config.focal_prior]))
        n_res = 2 * n_obs + len(prior_pts) + int(free_focal)
        return coo_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_res, n_par)
        ).tocsr()

    if n_par == 0 or n_obs == 0:
        return float("nan")
    x0 = np.concatenate(
        [
            m.rotvec[free_kf].ravel(),
            m.transl[free_kf].ravel(),
            m.rho[free_points],
            [np.log(m.focal / m.focal0)] if free_focal else [],
        ]
    )
    sol = least_squares(
        residual,
        x0,
        jac=jacobian,
        method="trf",
        loss="soft_l1",
        f_scale=config.robust_px,
        tr_solver="lsmr",
        x_scale="jac",
        max_nfev=iterations,
        ftol=1e-6,
        xtol=1e-9,
    )
    rotvec, transl, rho, focal = unpack(sol.x)
    m.rotvec[:], m.transl[:], m.rho[:] = rotvec, transl, rho
    m.focal = focal
    if free_focal:
        m.focal_sigma = _log_focal_sigma(sol, n_par)
    return float(sol.cost) / n_obs


def _log_focal_sigma(sol, n_par: int) -> float:
    """How well the data fix the focal length: the standard deviation of log f (the last parameter) at a
    least-squares solution, from the Gauss-Newton covariance ``(J^T J)^-1`` of the data and the depth priors
    (the robust loss's modified Jacobian without the focal length's own prior, its last row) scaled by the
    residuals' variance ``2 cost / (m - n)``."""
    from scipy.sparse import identity
    from scipy.sparse.linalg import spsolve

    jac = sol.jac[:-1]
    m_res = jac.shape[0]
    normal = (jac.T @ jac).tocsc() + 1e-9 * identity(n_par, format="csc")
    unit = np.zeros(n_par)
    unit[-1] = 1.0
    variance = float(spsolve(normal, unit)[-1]) * 2 * float(sol.cost) / max(m_res - n_par, 1)
    return float(np.sqrt(max(variance, 0.0)))


def _inverse_depth_at(m: _Map, w: np.ndarray, t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) inverse depth of ``points`` (indices) in the camera of world-to-camera pose (w (3,), t (3,))."""
    a = m.anchor[points]
    n = len(points)
    b = np.concatenate([(m.anchor_uv[points] - m.centre) / m.focal, np.ones((n, 1))], axis=1)
    r_ja = _rotations(np.repeat(w[None], n, 0)) @ np.transpose(_rotations(m.rotvec[a]), (0, 2, 1))
    p = np.einsum("mij,mj->mi", r_ja, b) + m.rho[points, None] * (t - np.einsum("mij,mj->mi", r_ja, m.transl[a]))
    return m.rho[points] / np.maximum(p[:, 2], 1e-9)


def _inverse_depth_in(m: _Map, kf: int, points: np.ndarray) -> np.ndarray:
    """(N,) inverse depth of ``points`` (indices) in keyframe ``kf``'s camera."""
    return _inverse_depth_at(m, m.rotvec[kf], m.transl[kf], points)


def _world_points(m: _Map, points: np.ndarray) -> np.ndarray:
    """(N, 3) world positions of ``points`` (indices) with inverse depth above zero."""
    a = m.anchor[points]
    b = np.concatenate([(m.anchor_uv[points] - m.centre) / m.focal, np.ones((len(points), 1))], axis=1)
    cam = b / m.rho[points, None]
    r_a = _rotations(m.rotvec[a])
    return np.einsum("mji,mj->mi", r_a, cam - m.transl[a])


def _compose_velocity(w1, t1, w0, t0, step: float = 1.0):
    """Constant-velocity prediction of the next world-to-camera pose from the last two (w0, t0 then w1, t1),
    ``step`` times as far on as they are apart (the relative motion's rotation scaled by its angle, its
    translation linearly)."""
    r0, r1 = _rotations(w0[None])[0], _rotations(w1[None])[0]
    r_rel = r1 @ r0.T
    t_rel = t1 - r_rel @ t0
    if step != 1.0:
        r_rel = _rotations(step * Rotation.from_matrix(r_rel).as_rotvec()[None])[0]
    r2 = r_rel @ r1
    return Rotation.from_matrix(r2).as_rotvec(), r_rel @ t1 + step * t_rel


def track_camera(
    video: Video,
    detections: Detections | None,
    K: np.ndarray,
    config: TrackConfig | None = None,
    refine_focal: bool | None = None,
    tracks: Tracks | None = None,
) -> CameraTrack:
    """Track the camera over ``video`` (module docstring), starting from intrinsics ``K`` (3, 3) (its focal
    length refined unless ``refine_focal`` is False, e.g. when the user gave it). ``tracks``: corner tracks
    already made (:func:`track_features`) for the whole clip, solved as one segment.

    A clip longer than ``config.segment`` frames is tracked in segments of that many frames, each sharing
    ``config.overlap`` frames with the one before, as the frames stream in (memory bounded by a segment):
    the focal length is refined on the first segment and held after it, and each segment is chained onto the
    one before at the first frame they share, its scale from the depths of the points both see there."""
    config = config or TrackConfig()
    refine = config.refine_focal if refine_focal is None else refine_focal
    start = time.perf_counter()
    if detections is not None and detections.num_frames != video.num_frames:
        raise MonocapError(f"detections have {detections.num_frames} frames, the video {video.num_frames}")
    if video.num_frames < 2:
        raise TrackingError("camera tracking needs at least 2 frames")
    if not 2 * config.keyframe_gap <= config.overlap <= config.segment // 2:
        raise MonocapError(f"overlap {config.overlap} must lie in [2 x keyframe_gap, segment / 2]")
    focal0 = float(K[0, 0])
    if tracks is not None or video.num_frames <= config.segment:
        tracks = tracks or track_features(video, detections, config)
        chain = _Chain(tracks.num_frames, config)
        chain.add(0, _solve_segment(tracks, K, focal0, refine, config, 0))
        return chain.result(K, focal0, refine, start)
    chain = _Chain(video.num_frames, config)
    buffer: list = []
    first = 0
    last = video.num_frames - 1
    for t, observed in enumerate(iter_corner_tracks(video, detections, config)):
        buffer.append(observed)
        if t == last or len(buffer) == config.segment:
            if t < last and last - t < config.overlap:  # too little left for a segment: the last one grows
                continue
            k = np.array(K, dtype=np.float64)
            if chain.prev is not None:
                k[0, 0] = k[1, 1] = chain.focal
            seg = _solve_segment(tracks_from_frames(buffer), k, focal0, refine and chain.prev is None, config, first)
            chain.add(first, seg)
            first = t + 1 - config.overlap
            buffer = buffer[-config.overlap :]
    return chain.result(K, focal0, refine, start)


@dataclass
class _Segment:
    """One segment's solution, in its own world (its first frame's camera) and unit: per-frame poses (n, 3, 3)
    and (n, 3), the focal length, the keyframes (local frame indices), per-frame registered / tracked /
    reprojection error, the global adjustment's cost, the map, the track-to-point index and, per frame, the
    track ids seen there that are points."""

    rotation: np.ndarray
    translation: np.ndarray
    focal: float
    keyframes: np.ndarray
    registered: np.ndarray
    tracked: np.ndarray
    reproj: np.ndarray
    cost: float
    m: "_Map"
    track_to_point: np.ndarray
    frame_tracks: list

    def inverse_depth(self, frame: int, track_ids: np.ndarray) -> np.ndarray:
        """(N,) inverse depth of the tracks ``track_ids`` (points of this segment) in local frame ``frame``'s
        camera; NaN for points at infinity or behind it."""
        points = self.track_to_point[track_ids]
        w = Rotation.from_matrix(self.rotation[frame]).as_rotvec()
        inv = _inverse_depth_at(self.m, w, self.translation[frame], points)
        return np.where((self.m.rho[points] > 1e-3) & (inv > 0), inv, np.nan)

    def points_seen(self, frame: int) -> np.ndarray:
        """The track ids seen in local ``frame`` that are points of this segment."""
        return self.frame_tracks[frame]


class _Chain:
    """The segments (:class:`_Segment`) chained, as they come, into one track in the first one's world and unit
    (see :func:`track_camera`); only the last segment is kept, so memory stays bounded by one segment."""

    def __init__(self, total: int, config: TrackConfig, max_points: int = 3000) -> None:
        self.config = config
        self.rotation, self.translation = np.zeros((total, 3, 3)), np.zeros((total, 3))
        self.registered, self.tracked = np.zeros(total, bool), np.zeros(total, int)
        self.reproj = np.full(total, np.nan)
        self.keyframes: list[np.ndarray] = []
        self.points: list[np.ndarray] = []
        self.costs: list[float] = []
        self.scale = 1.0
        self.prev: tuple[int, _Segment] | None = None
        self.focal = self.focal_sigma = float("nan")
        self.max_points = max_points

    def add(self, first: int, seg: _Segment) -> None:
        """Chain ``seg``, whose local frame 0 is the clip's frame ``first``: at that frame, or, when under
        ``min_tracks`` points both segments place are seen there (a break at the seam), at the frame of the
        overlap that has the most."""
        config = self.config
        r_s, t_s = np.eye(3), np.zeros(3)  # the new segment's own pose at the frame it is chained at
        if self.prev is None:
            r_c, t_c = np.eye(3), np.zeros(3)
            self.focal, self.focal_sigma = seg.focal, seg.m.focal_sigma
        else:
            p_first, p_seg = self.prev

            def depths(j: int) -> tuple[np.ndarray, np.ndarray]:
                ids = np.intersect1d(p_seg.points_seen(first + j - p_first), seg.points_seen(j))
                d_prev, d_new = 1 / p_seg.inverse_depth(first + j - p_first, ids), 1 / seg.inverse_depth(j, ids)
                ok = np.isfinite(d_prev) & np.isfinite(d_new)
                return d_prev[ok], d_new[ok]

            j = 0
            d_prev, d_new = depths(0)
            if len(d_prev) < config.min_tracks:
                counts = [len(depths(k)[0]) for k in range(config.overlap)]
                j = int(np.argmax(counts))
                d_prev, d_new = depths(j)
            r_c, t_c = self.rotation[first + j], self.translation[first + j]
            r_s, t_s = seg.rotation[j], seg.translation[j]
            if len(d_prev) >= 5:
                self.scale *= float(np.median(d_prev / d_new))
            elif np.linalg.norm(seg.translation, axis=1).max() > config.rotation_only_share:
                raise TrackingError(
                    f"the camera's tracks break at frame {first}: too few points seen on both sides to chain on"
                )  # (a camera that only turns needs no scale)
        n = len(seg.rotation)
        own = slice(0 if self.prev is None else config.overlap, n)  # the overlap keeps the previous poses
        frames = np.arange(first, first + n)[own]
        # the segment's world to the chain's: X_c = R_c^T (s (R_s X + t_s) - t_c)
        turn = r_s.T @ r_c
        shift = r_s.T @ (t_c - self.scale * t_s)
        self.rotation[frames] = (seg.rotation @ turn)[own]
        self.translation[frames] = (np.einsum("tij,j->ti", seg.rotation, shift) + self.scale * seg.translation)[own]
        self.registered[frames], self.tracked[frames] = seg.registered[own], seg.tracked[own]
        self.reproj[frames] = seg.reproj[own]
        self.keyframes.append(first + seg.keyframes[seg.keyframes >= own.start])
        finite = np.flatnonzero(seg.m.rho > 1e-3)[: self.max_points]
        world = _world_points(seg.m, finite) @ r_s.T + t_s  # in the new segment's camera at the chained frame
        self.points.append((self.scale * world - t_c) @ r_c)  # R_c^T (s x - t_c)
        self.costs.append(seg.cost)
        self.prev = (first, seg)

    def result(self, K: np.ndarray, focal0: float, refine: bool, start: float) -> CameraTrack:
        """The chained :class:`CameraTrack`."""
        rotation, translation = self.rotation, self.translation
        centres = np.einsum("tji,tj->ti", rotation, -translation)
        path_share = float(np.linalg.norm(centres - centres[0], axis=1).max())  # the unit is the scene depth
        rotation_only = path_share < self.config.rotation_only_share
        if rotation_only:
            translation[:] = 0.0
        K_out = np.array(K, dtype=np.float64).copy()
        K_out[0, 0] = K_out[1, 1] = self.focal
        return CameraTrack(
            rotation=rotation,
            translation=translation,
            K=K_out,
            focal_initial=focal0,
            focal_estimated=bool(refine),
            keyframes=np.concatenate(self.keyframes),
            registered=self.registered,
            tracked=self.tracked,
            reprojection_px=self.reproj,
            rotation_only=bool(rotation_only),
            path_share=path_share,
            points=np.concatenate(self.points),
            seconds=time.perf_counter() - start,
            cost=float(np.mean(self.costs)),
            focal_sigma=self.focal_sigma if refine else float("nan"),
        )


def _linked(tracks: Tracks) -> np.ndarray:
    """(T,) per frame, the most of its tracks seen in an earlier frame or in a later one."""
    n = int(tracks.track.max()) + 1 if len(tracks.track) else 0
    first, last = np.full(n, tracks.num_frames), np.full(n, -1)
    np.minimum.at(first, tracks.track, tracks.frame)
    np.maximum.at(last, tracks.track, tracks.frame)
    before = np.bincount(tracks.frame[first[tracks.track] < tracks.frame], minlength=tracks.num_frames)
    after = np.bincount(tracks.frame[last[tracks.track] > tracks.frame], minlength=tracks.num_frames)
    return np.maximum(before, after)


def _keyframes(tracks: Tracks, config: TrackConfig, offset: int) -> np.ndarray:
    """The keyframes (frame indices) of a segment: every ``keyframe_gap``-th frame of those whose tracks go on
    from an earlier frame (a break, where under ``min_tracks`` do, starts a gap: its frames are not keyframes),
    with the last frame before and the first after each gap; then only the longest run of keyframes joined by
    shared points (at least ``link_points`` between two of them; :class:`TrackConfig`). Raises
    :class:`TrackingError` when that run spans under ``min_tracked_frames`` frames."""
    t_frames = tracks.num_frames
    good = _linked(tracks) >= config.min_tracks
    frames = np.flatnonzero(good)
    if len(frames) < 2:
        low = int(np.flatnonzero(~good)[0]) if (~good).any() else 0
        raise TrackingError(
            f"too few background corners to track the camera from frame {offset + low} on "
            f"({int(tracks.corners[low])} < {config.min_tracks}: a blank or blurred background, or the person "
            "fills the frame)"
        )
    # runs of consecutive good frames: every keyframe_gap-th of each, and its first and last
    cuts = np.flatnonzero(np.diff(frames) > 1) + 1
    picks = []
    for run in np.split(frames, cuts):
        picks += [run[:: config.keyframe_gap], run[-1:]]
    keyframes = np.unique(np.concatenate(picks))
    # keyframes joined by the points they share: a union over each track's consecutive keyframe sightings
    kf_of_frame = np.full(t_frames, -1)
    kf_of_frame[keyframes] = np.arange(len(keyframes))
    sel = kf_of_frame[tracks.frame] >= 0
    kf, trk = kf_of_frame[tracks.frame[sel]], tracks.track[sel]
    order = np.lexsort((kf, trk))
    kf, trk = kf[order], trk[order]
    same = trk[1:] == trk[:-1]
    pairs, counts = np.unique(np.stack([kf[:-1][same], kf[1:][same]], axis=1), axis=0, return_counts=True)
    parent = np.arange(len(keyframes))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for (a, b), c in zip(pairs, counts, strict=True):
        if c >= config.link_points:
            parent[root(int(a))] = root(int(b))
    roots = np.array([root(i) for i in range(len(keyframes))])
    spans = {r: keyframes[roots == r].max() - keyframes[roots == r].min() + 1 for r in np.unique(roots)}
    best = max(spans, key=lambda r: (spans[r], -keyframes[roots == r].min()))
    if spans[best] < config.min_tracked_frames:
        raise TrackingError(
            f"the camera's tracks break too often to track it: the longest stretch tracked as one spans "
            f"{spans[best]} frames (under {config.min_tracked_frames}; a blank or blurred background, or the person "
            "fills the frame)"
        )
    return keyframes[roots == best]


def _solve_segment(tracks: Tracks, K: np.ndarray, focal0: float, refine: bool, config: TrackConfig, offset: int):
    """One segment's :class:`_Segment` from its corner tracks (frames numbered from 0; ``offset``: its first
    frame in the clip, for messages), starting from ``K``; ``focal0`` anchors the focal length's prior."""
    t_frames = tracks.num_frames
    keyframes = _keyframes(tracks, config, offset)
    kf_of_frame = np.full(t_frames, -1)
    kf_of_frame[keyframes] = np.arange(len(keyframes))
    in_kf = kf_of_frame[tracks.frame] >= 0
    obs_kf = kf_of_frame[tracks.frame[in_kf]]
    obs_track = tracks.track[in_kf]
    obs_uv = tracks.uv[in_kf]
    # points: tracks seen in at least two keyframes, anchored in the first
    uniq, counts = np.unique(obs_track, return_counts=True)
    order = np.argsort(obs_track, kind="stable")
    first_of = order[np.searchsorted(obs_track[order], uniq)]  # each track's first keyframe observation
    keep = counts >= 2
    track_to_point = np.full(int(tracks.track.max()) + 1, -1)
    track_to_point[uniq[keep]] = np.arange(int(keep.sum()))
    anchors = first_of[keep]
    pidx = track_to_point[obs_track]
    is_anchor = np.zeros(len(obs_track), bool)
    is_anchor[anchors] = True
    use = (pidx >= 0) & ~is_anchor
    centre = np.array([K[0, 2], K[1, 2]], dtype=np.float64)
    n_points = int(keep.sum())
    m = _Map(
        rotvec=np.zeros((len(keyframes), 3)),
        transl=np.zeros((len(keyframes), 3)),
        anchor=obs_kf[anchors],
        anchor_uv=obs_uv[anchors],
        rho=np.ones(n_points),
        rho_prior=np.ones(n_points),
        focal=float(K[0, 0]),
        focal0=focal0,
        centre=centre,
        obs_kf=obs_kf[use],
        obs_point=pidx[use],
        obs_uv=obs_uv[use],
    )
    for k in range(1, len(keyframes)):
        if k >= 2:
            step = (keyframes[k] - keyframes[k - 1]) / (keyframes[k - 1] - keyframes[k - 2])
            m.rotvec[k], m.transl[k] = _compose_velocity(
                m.rotvec[k - 1], m.transl[k - 1], m.rotvec[k - 2], m.transl[k - 2], float(step)
            )
        else:
            m.rotvec[k], m.transl[k] = m.rotvec[k - 1], m.transl[k - 1]
        known = np.flatnonzero(m.anchor < k - 1)
        fresh = np.flatnonzero(m.anchor == k - 1)
        if len(known) and k >= 2:
            seen = np.unique(m.obs_point[m.obs_kf == k - 1])
            ref = np.intersect1d(seen, known)
            if len(ref):
                rho0 = float(np.median(_inverse_depth_in(m, k - 1, ref)))
                m.rho[fresh] = m.rho_prior[fresh] = max(rho0, 1e-3)
        # this keyframe alone against the points already placed, then the window together
        obs_now = (m.obs_kf == k) & (m.anchor[m.obs_point] < k - 1) if k >= 2 else (m.obs_kf == k)
        if k >= 2 and obs_now.sum() >= 6:
            _adjust(m, np.array([k]), np.array([], int), obs_now, config, False, config.local_iterations)
        lo = max(1, k - config.window + 1)
        free_points = np.flatnonzero((m.anchor >= lo - 1) & (m.anchor <= k - 1))
        obs = (m.obs_kf <= k) & ((m.obs_kf >= lo) | np.isin(m.obs_point, free_points))
        obs &= m.anchor[m.obs_point] <= k - 1
        _adjust(m, np.arange(lo, k + 1), free_points, obs, config, False, config.local_iterations)
    all_kf = np.arange(1, len(keyframes))
    every = np.ones(len(m.obs_kf), bool)
    cost = _adjust(m, all_kf, np.arange(n_points), every, config, refine, config.global_iterations)
    for _ in range(config.focal_rounds if refine else 0):  # on while the focal length still moves
        before = m.focal
        cost = _adjust(m, all_kf, np.arange(n_points), every, config, True, config.focal_round_iterations)
        if abs(np.log(m.focal / before)) < config.focal_settled:
            break
    # the tracker's unit: the median depth of the first keyframe's points is 1
    first = np.flatnonzero(m.anchor == 0)
    if len(first):
        unit = 1.0 / float(np.median(_inverse_depth_in(m, 0, first)))
        m.transl /= unit
        m.rho *= unit
    # every frame: solve the frames between keyframes against the fixed points
    rot_kf = _rotations(m.rotvec)
    rotation = np.zeros((t_frames, 3, 3))
    translation = np.zeros((t_frames, 3))
    for i, f in enumerate(keyframes):
        rotation[f], translation[f] = rot_kf[i], m.transl[i]
    tracked = np.zeros(t_frames, int)
    reproj = np.full(t_frames, np.nan)
    registered = np.zeros(t_frames, bool)
    bounds = np.searchsorted(tracks.frame, np.arange(t_frames + 1))  # observations are in frame order
    for f in range(t_frames):
        sel = slice(bounds[f], bounds[f + 1])
        pts = track_to_point[tracks.track[sel]]
        ok = pts >= 0
        pts, uv = pts[ok], tracks.uv[sel][ok]
        tracked[f] = len(pts)
        if f < keyframes[0] or f > keyframes[-1]:  # outside the tracked stretch: held at its end, not tracked
            end = 0 if f < keyframes[0] else -1
            rotation[f], translation[f] = rot_kf[end], m.transl[end]
            continue
        if kf_of_frame[f] < 0:
            i = np.searchsorted(keyframes, f)
            a, b = keyframes[i - 1], keyframes[i]
            wgt = (f - a) / (b - a)
            w0 = slerp_rotvecs(m.rotvec[i - 1], m.rotvec[i], wgt)
            t0 = (1 - wgt) * m.transl[i - 1] + wgt * m.transl[i]
            w, t = _solve_pose(w0, t0, m, pts, uv, config)
            rotation[f], translation[f] = _rotations(w[None])[0], t
        if len(pts) >= config.min_tracks:
            err = _pose_residuals(Rotation.from_matrix(rotation[f]).as_rotvec(), translation[f], m, pts, uv)
            reproj[f] = float(np.median(err))
            registered[f] = reproj[f] < 5 * config.robust_px
    seen = [tracks.track[bounds[f] : bounds[f + 1]] for f in range(t_frames)]
    seen = [ids[track_to_point[ids] >= 0] for ids in seen]
    return _Segment(
        rotation, translation, m.focal, keyframes, registered, tracked, reproj, cost, m, track_to_point, seen
    )


def _project_posed(w, t, m: _Map, pts) -> np.ndarray:
    """(N, 2) pixels where the pose (rotation vector w (3,), translation t (3,)) sees ``pts`` (point indices)."""
    n = len(pts)
    return project_anchored(
        m.rotvec[m.anchor[pts]], m.transl[m.anchor[pts]], np.repeat(w[None], n, 0), np.repeat(t[None], n, 0),
        m.rho[pts], m.focal, m.anchor_uv[pts], m.centre,
    )  # fmt: skip


def _pose_residuals(w, t, m: _Map, pts, uv) -> np.ndarray:
    """(N,) reprojection errors (pixels) of ``pts`` (point indices) seen at ``uv`` by the pose (w, t)."""
    return np.linalg.norm(_project_posed(w, t, m, pts) - uv, axis=1)


def _solve_pose(w0, t0, m: _Map, pts, uv, config: TrackConfig):
    """One frame's world-to-camera pose (rotation vector, translation) against fixed points, from (w0, t0)."""
    if len(pts) < 6:
        return w0, t0

    def residual(x):
        return (_project_posed(x[:3], x[3:], m, pts) - uv).ravel()

    sol = least_squares(residual, np.concatenate([w0, t0]), loss="soft_l1", f_scale=config.robust_px, max_nfev=20)
    return sol.x[:3], sol.x[3:]
