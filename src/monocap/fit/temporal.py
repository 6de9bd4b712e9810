"""Temporal SMPLify-style fitting of a body model to 2D keypoints from a static camera.

Energy (per frame, summed): confidence-weighted Geman-McClure reprojection of the ``coco23`` keypoints +
lambda_pose * GMM pose prior + lambda_shape * |free shape|^2 (``BodyModel.shape_from_free``: Anny's phenotype
logits, SMPL's betas) + lambda_limits * joint limits, and in temporal mode + lambda_acc * joint acceleration
(root-relative) + lambda_vel * velocity friction (larger where a joint's 2D confidence is under a threshold) +
lambda_root * acceleration of the pelvis path, and the contact terms: feet found planted from their 2D
stationarity (``monocap.fit.contacts``) keep still in 3D from frame to frame and hold one point over each
stance (``stance_spread``), lie on a ground plane fitted with the motion, and carry the pelvis over them
(static balance), the plane's normal held near the camera's up; and where the person is not detected, a
velocity friction on the pelvis path that holds them still. When the detector gives 3D keypoints (MediaPipe's
world landmarks), both modes add lambda_depth * the limb bones' disagreement with them about which way, and how
steeply, each bone points along the camera's axis (``bone_depth``), and the lifting weighs the same cue. The
shape is shared by the whole clip (the limit of the paper's shape-consistency term).
With a learned motion prior (``monocap.priors.motion``, temporal mode), its energy joins from the second
stage: the distance of the motion's features from their denoised version, the denoiser run once at the start
of each stage with the joints the 2D keypoints see, so that an occluded span is pulled towards what the prior
fills in.
The metric terms (smoothness, friction, contacts, balance) are measured in units of the body's size
(``body_size``): in metres they would favour a smaller body nearer the camera, which moves less in metres
and looks the same, and the fit would shrink the body the longer it runs.

Schedule: an initialization from the torso, head and legs (``torso_init``: 24 orientations x 3 postures,
standing, squatting and sitting, scored in closed form under weak perspective; the torso's pixel size gives the
depth; the temporal mode takes a Viterbi path through them so the heading cannot flip between frames),
refined on the torso and head with only the global orientation and translation free; then the limbs are
lifted (``monocap.fit.lift``: each arm and leg put in the depth that fits its 2D keypoints, of the
candidates the pose prior and joint limits like best; smoothed over time in the temporal mode), a still
camera's body is moved along each frame's pelvis ray so that its planted feet keep their stance's depth (the
torso sizes a folded body too far: ``monocap.fit.ground.planted_depth_factors``), and four
stages follow with all parameters free, the prior weights relaxed coarse to fine and the smoothness terms
ramped up (the ground plane joins from the second stage). Long clips are solved in overlapping windows
(``window`` frames, ``overlap`` shared with the next): each window starts from the previous window's
solution (warm start), the first window fits the clip's one shape and the later ones keep it, and across each
overlap the solution cross-fades from the previous window's to the next one's (slerp of every joint's
rotation, linear in the translation), so there is no seam at the border. The per-frame baseline
(``temporal=False``) drops the temporal and contact terms and the warm start, picks each frame's best
hypothesis and lifted limbs, and fits a shape per frame.

Solver: L-BFGS (strong Wolfe line search) over all parameters of a window at once, on the body model's
mesh-free fast path.
"""

import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from tqdm import tqdm

from monocap.body.base import BodyModel
from monocap.errors import MonocapError, ValueRangeError
from monocap.fit import lift
from monocap.fit.contacts import foot_contacts_2d
from monocap.fit.energy import (
    acceleration,
    balance,
    body_size,
    bone_depth,
    contact_sliding,
    depth_cue_weights,
    ground_distance,
    joint_limits,
    reprojection,
    stance_ids,
    stance_spread,
    velocity_friction,
)
from monocap.fit.ground import depth_scale_on_ground, fit_ground_plane, planted_depth_factors
from monocap.fit.lbfgs import LbfgsConfig, lbfgs_minimize
from monocap.fit.limbs import hinges, limb_bones
from monocap.fit.scale import scale_from_still_points
from monocap.geometry import slerp_rotvecs
from monocap.layout import COCO23_NAMES, SOLE_NAMES
from monocap.priors.gmm import GMMPrior
from monocap.validate import check_shape

log = logging.getLogger(__name__)


class FitError(MonocapError):
    """The fit cannot run on this input (for example: no person detected)."""


#: Fitting joint -> coco23 keypoints whose confidence tells whether it is observed.
JOINT_EVIDENCE = {
    "pelvis": ("left_hip", "right_hip"),
    "left_hip": ("left_hip",),
    "right_hip": ("right_hip",),
    "spine1": ("left_hip", "right_hip", "left_shoulder", "right_shoulder"),
    "spine2": ("left_hip", "right_hip", "left_shoulder", "right_shoulder"),
    "spine3": ("left_shoulder", "right_shoulder"),
    "left_knee": ("left_knee",),
    "right_knee": ("right_knee",),
    "left_ankle": ("left_ankle",),
    "right_ankle": ("right_ankle",),
    "left_foot": ("left_big_toe", "left_heel"),
    "right_foot": ("right_big_toe", "right_heel"),
    "neck": ("left_shoulder", "right_shoulder", "nose"),
    "head": ("nose", "left_ear", "right_ear"),
    "left_collar": ("left_shoulder",),
    "right_collar": ("right_shoulder",),
    "left_shoulder": ("left_shoulder",),
    "right_shoulder": ("right_shoulder",),
    "left_elbow": ("left_elbow",),
    "right_elbow": ("right_elbow",),
    "left_wrist": ("left_wrist",),
    "right_wrist": ("right_wrist",),
}
TORSO = ("left_shoulder", "right_shoulder", "left_hip", "right_hip")
#: Frames evaluated at once where a step runs over the whole clip (the initialization's hypotheses, the final
#: body model pass), so that its memory does not grow with the clip.
CHUNK = 1024


@dataclass(frozen=True)
class FitConfig:
    """Weights and iteration counts. The four stage weights relax from coarse to fine (SMPLify's pattern)."""

    temporal: bool = True
    #: Scale of the robust (Geman-McClure) reprojection, pixels: residuals well past it cost about sigma^2
    #: each, so a keypoint that is plainly off (a guessed occluded limb, a swap) stops pulling. None: the
    #: clip's median torso length (shoulders' to hips' midpoint, in the image) x ``sigma_torso``.
    sigma: float | None = None
    sigma_torso: float = 0.3
    pose_prior: tuple[float, ...] = (40.0, 20.0, 6.0, 2.0)
    shape_prior: tuple[float, ...] = (50.0, 20.0, 8.0, 4.0)
    joint_limits: float = 300.0
    acceleration: float = 4.0e5
    root_acceleration: float = 2.0e5
    #: Per-stage factor on the smoothness terms (acceleration, friction, root acceleration): weak while the
    #: pose is still far off, so that each frame first moves towards its own evidence.
    temporal_ramp: tuple[float, ...] = (0.1, 0.3, 1.0, 1.0)
    friction_visible: float = 0.0
    friction_occluded: float = 2.0e4
    confidence_threshold: float = 0.3
    #: Velocity friction on the pelvis path in frames where the person is not detected (temporal mode).
    root_friction: float = 1.0e7
    #: Contact terms (temporal mode): planted feet (``monocap.fit.contacts``) keep still, and lie on a
    #: ground plane fitted with the motion from the second stage on.
    contact_sliding: float = 1.0e5
    #: Planted feet stay at one point over each stance (``monocap.fit.energy.stance_spread``).
    stance: float = 1.0e5
    ground: float = 1.0e5
    #: Scale (metres) of the robust ground distance: contacts farther from the plane are on another level.
    ground_sigma: float = 0.1
    #: Static balance (temporal mode, with the ground plane): the pelvis over the planted feet, and the
    #: ground's normal kept near the camera's up (-Y): cameras are seldom tilted far.
    balance: float = 1.0e5
    level: float = 1.0e3
    #: The detector's 3D keypoints as a depth cue (when the detections have them, ``keypoints3d``): the weight
    #: of the limb bones' depth shares (``monocap.fit.energy.bone_depth``) in every stage, their robust scale,
    #: and their weight in choosing the lifted limbs (``monocap.fit.lift``). Chosen on the seed-1 suite.
    depth_cue: float = 1.0e4
    depth_cue_sigma: float = 0.3
    lift_depth_cue: float = 3.0e4
    #: Lift the limbs (``monocap.fit.lift``) after the torso stage: each limb's pose from its 2D keypoints.
    lift_limbs: bool = True
    #: After the initialization (static camera, temporal mode), move each frame's body along its pelvis's ray
    #: so that planted feet keep one depth over each stance (``monocap.fit.ground.planted_depth_factors``).
    planted_depth: bool = True
    init_iterations: int = 20
    stage_iterations: int = 30
    #: Frames per window of a long clip: L-BFGS's cost per evaluation is mostly fixed, so longer windows are
    #: cheaper (450-frame walk, wave and crouch with simulated-noisy 2D: 600 against 300 frames, 25-30% less
    #: time, MPJPE 84 / 125 / 111 mm against 84 / 128 / 116).
    window: int = 600
    overlap: int = 30
    #: The learned motion prior's energy (``monocap.priors.motion``: the distance of the motion's features from
    #: their denoised version, recomputed at the start of each stage with the joints seen, so that occluded
    #: spans are pulled towards what the prior fills in), per stage; temporal mode, when a prior is given.
    motion_prior: tuple[float, ...] = (0.0, 1.0e4, 1.0e4, 1.0e4)
    #: Show a progress bar over the frames fitted (with the time left), when the output is a terminal.
    progress: bool = True


@dataclass(frozen=True)
class FitResult:
    """pose (T, J, 3): ``pose[:, 0]`` in the fit's frame (the camera's for a static camera, the tracked
    cameras' world for a moving one); shape (T, S); translation (T, 3) the pelvis in that frame (metres);
    seconds; losses: the final energy per stage of the last window; terms: its final energy term by term;
    camera_scale: with a moving camera, the metres per unit of its tracked path."""

    pose: np.ndarray
    shape: np.ndarray
    translation: np.ndarray
    seconds: float
    losses: list = field(default_factory=list)
    terms: dict = field(default_factory=dict)
    camera_scale: float | None = None


def _evidence_index(joint_names):
    return [[COCO23_NAMES.index(k) for k in JOINT_EVIDENCE.get(n, TORSO)] for n in joint_names]


#: Keypoints of the initialization: the torso, whose size gives the depth, and the head, whose offset in front
#: of the shoulders tells which way the person faces.
INIT_KEYPOINTS = TORSO + ("nose", "left_eye", "right_eye", "left_ear", "right_ear")
#: Orientation hypotheses of the initialization: headings about the body's vertical axis (radians) and
#: forward leans of the trunk.
INIT_YAWS = tuple(np.deg2rad(np.arange(0, 360, 30)))
INIT_LEANS = tuple(np.deg2rad((0.0, 35.0)))


def _hypotheses():
    """(H,) camera-frame orientations: a body upright in front of the camera (+Y up -> camera -Y, facing
    the camera), turned by each of ``INIT_YAWS`` and leaning by each of ``INIT_LEANS``."""
    from scipy.spatial.transform import Rotation

    facing = Rotation.from_rotvec([np.pi, 0, 0])  # canonical +Y up -> camera -Y (up), +Z facing -> camera -Z
    rots = [
        facing * Rotation.from_rotvec([0, yaw, 0]) * Rotation.from_rotvec([lean, 0, 0])
        for yaw in INIT_YAWS
        for lean in INIT_LEANS
    ]
    return Rotation.concatenate(rots)


def _viterbi(cost: np.ndarray, transition: np.ndarray) -> np.ndarray:
    """(T, H) per-frame costs and (H, H) transition costs -> (T,) the cheapest path of hypotheses."""
    t, h = cost.shape
    total = cost[0].copy()
    back = np.zeros((t, h), dtype=np.int64)
    for i in range(1, t):
        step = total[:, None] + transition  # from (rows) -> to (columns)
        back[i] = step.argmin(axis=0)
        total = step.min(axis=0) + cost[i]
    path = np.zeros(t, dtype=np.int64)
    path[-1] = int(total.argmin())
    for i in range(t - 1, 0, -1):
        path[i - 1] = back[i, path[i]]
    return path


def _weak_perspective(uv: np.ndarray, w: np.ndarray, points: np.ndarray):
    """Closed-form weak-perspective fits of model points to image points, per frame and hypothesis.

    uv: (N, P, 2) normalized image coordinates; w: (N, P) weights; points: (N or 1, H, P, 2) the
    hypotheses' camera-frame x, y (pelvis at the origin). Fits uv ~ s x + c (s > 0) by weighted least
    squares. Returns the scales s (N, H), the offsets c (N, H, 2) (where the origin projects) and the costs
    (N, H): the share of the keypoints' weighted spread left unexplained."""
    wsum = np.maximum(w.sum(axis=1), 1e-12)[:, None]
    u_mean = (w[..., None] * uv).sum(axis=1) / wsum  # (N, 2)
    x_mean = np.einsum("np,nhpk->nhk", w, np.broadcast_to(points, (len(uv), *points.shape[1:]))) / wsum[:, None]
    du = uv - u_mean[:, None]  # (N, P, 2)
    dx = points - x_mean[:, :, None]  # (N, H, P, 2)
    s = np.einsum("np,nhpk,npk->nh", w, dx, du) / np.maximum(np.einsum("np,nhpk->nh", w, dx**2), 1e-12)
    s = np.maximum(s, 1e-3)  # a hypothesis seen mirrored gets the smallest scale (and a large residual)
    resid = np.einsum("np,nhp->nh", w, ((du[:, None] - s[..., None, None] * dx) ** 2).sum(-1))
    cost = resid / np.maximum((w * (du**2).sum(-1)).sum(axis=1), 1e-12)[:, None]
    return s, u_mean[:, None] - s[..., None] * x_mean, cost


def torso_lengths(keypoints: np.ndarray, min_conf: float = 0.2) -> np.ndarray:
    """(T, 23, 3) keypoints -> (T,) the image distance (pixels) between the shoulders' and the hips' midpoints,
    NaN in frames without the four torso keypoints."""
    idx = [COCO23_NAMES.index(n) for n in TORSO]
    shoulders, hips = keypoints[:, idx[:2], :2].mean(axis=1), keypoints[:, idx[2:], :2].mean(axis=1)
    return np.where(observed_frames(keypoints, min_conf), np.linalg.norm(shoulders - hips, axis=-1), np.nan)


def torso_length(keypoints: np.ndarray, min_conf: float = 0.2) -> float:
    """(T, 23, 3) keypoints -> the median of :func:`torso_lengths` over the frames with the four torso keypoints."""
    lengths = torso_lengths(keypoints, min_conf)
    if not np.isfinite(lengths).any():
        raise FitError("cannot fit: no frame has the four torso keypoints (shoulders and hips) detected")
    return float(np.nanmedian(lengths))


def observed_frames(keypoints: np.ndarray, min_conf: float = 0.2) -> np.ndarray:
    """(T, 23, 3) keypoints -> (T,) bool: the frames whose four torso keypoints are detected."""
    torso = [COCO23_NAMES.index(n) for n in TORSO]
    return (keypoints[:, torso, 2] > min_conf).all(axis=1)


def torso_init(
    keypoints: np.ndarray,
    K: np.ndarray,
    model: BodyModel,
    temporal: bool = False,
    switch_cost: float = 0.5,
    posture_switch_cost: float = 0.05,
    postures: tuple[dict, ...] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame global orientation (T, 3) and pelvis translation (T, 3), camera frame, and body pose
    (T, J - 1, 3), from the torso, head and legs.

    Hypotheses: each of ``postures`` (default ``POSTURES``: standing, squatting, sitting and squatting deep)
    under each orientation of ``_hypotheses`` (12 headings x 2 trunk leans; a lean bends the body at the hips,
    ``leaning_body``, so the legs keep their posture). A weak-perspective fit in closed form (scale s and image offset,
    confidence-weighted) of the ``INIT_KEYPOINTS`` (and the knees and ankles, with several postures) scores
    each hypothesis by the share of the keypoints' spread it leaves unexplained; the same fit on the
    ``INIT_KEYPOINTS`` alone, for the chosen hypothesis, gives the depth f / s and the pelvis position (a
    folded body seen as standing looks small, hence far; and even a posture near the truth sizes the legs
    poorly). The per-frame mode keeps each frame's best hypothesis (SMPLify's "try the flip" widened); the
    temporal mode takes the cheapest path through the hypotheses (Viterbi), where changing
    orientation between frames costs ``switch_cost`` times the squared angle (radians) and changing posture
    ``posture_switch_cost``, so that the heading cannot flip from frame to frame. Frames without the four
    torso keypoints take the nearest frame's values."""
    postures = POSTURES if postures is None else postures
    names = INIT_KEYPOINTS + (LEG_KEYPOINTS if len(postures) > 1 else ())
    idx = [COCO23_NAMES.index(n) for n in names]
    ok = observed_frames(keypoints)
    if not ok.any():
        raise FitError("cannot fit: no frame has the four torso keypoints (shoulders and hips) detected")
    unleaned = np.stack([posture_body(p, model.joint_names) for p in postures])  # (P, J - 1, 3), no lean
    n_p, n_l, n_y = len(unleaned), len(INIT_LEANS), len(INIT_YAWS)
    bodies = np.stack([unleaned + leaning_body(np.full(n_p, lean), model.joint_names) for lean in INIT_LEANS])
    pose = np.concatenate([np.zeros((n_l * n_p, 1, 3)), bodies.reshape(n_l * n_p, -1, 3)], axis=1)
    with torch.no_grad():
        rest = model(torch.as_tensor(pose, dtype=model.dtype)).keypoints.double().numpy()[:, idx]
    rest = rest.reshape(n_l, n_p, len(idx), 3)  # pelvis at the origin
    hyps = _hypotheses()  # (Y * L,), the lean fastest
    mats = hyps.as_matrix().reshape(n_y, n_l, 3, 3)
    points = np.einsum("ylij,lpkj->ylpki", mats, rest).reshape(n_y * n_l * n_p, len(idx), 3)  # (H, K, 3)
    f = (K[0, 0] + K[1, 1]) / 2
    obs = keypoints[ok][:, idx]  # (N, P, 3)
    w = np.where(obs[..., 2] > 0.2, obs[..., 2], 0.0)  # (N, P)
    uv = (obs[..., :2] - K[:2, 2]) / f  # normalized image coordinates
    # (N, H), in chunks of frames: the fits' temporaries are 1.5 KB per frame and hypothesis
    cost = np.concatenate(
        [
            _weak_perspective(uv[a : a + CHUNK], w[a : a + CHUNK], points[None, ..., :2])[2]
            for a in range(0, len(uv), CHUNK)
        ]
    )
    orient_of = np.repeat(np.arange(n_y * n_l), n_p)
    posture_of = np.tile(np.arange(n_p), n_y * n_l)
    lean_of = orient_of % n_l
    if temporal:
        m = hyps.as_matrix()
        cos = np.clip((np.einsum("aij,bij->ab", m, m) - 1) / 2, -1, 1)
        turn = switch_cost * np.arccos(cos) ** 2
        change = posture_switch_cost * (posture_of[:, None] != posture_of[None])
        choice = _viterbi(cost, turn[orient_of][:, orient_of] + change)
    else:
        choice = cost.argmin(axis=1)
    # the depth from the torso and head alone: the legs pick the posture, but a posture near the truth
    # still sizes a folded body poorly
    torso_w = w * np.isin(idx, [COCO23_NAMES.index(n) for n in INIT_KEYPOINTS])[None]
    scale, centre, _ = _weak_perspective(uv, torso_w, points[choice][:, None, :, :2])
    # a torso seen mirrored by the chosen hypothesis (a heading kept through a flip) measures no depth: the
    # frame takes its values from the nearest frame that does, like a frame without a torso
    sized = scale[:, 0] > 1e-3
    if not sized.any():
        raise FitError("cannot fit: no frame's torso could be sized (every hypothesis sees it mirrored)")
    choice, scale, centre = choice[sized], scale[sized, 0], centre[sized, 0]  # centre: where the pelvis projects
    ok[np.nonzero(ok)[0][~sized]] = False
    z = 1.0 / scale  # weak perspective: s = 1 / z in normalized coordinates
    t = len(keypoints)
    orient = np.zeros((t, 3))
    transl = np.zeros((t, 3))
    body = np.zeros((t, *unleaned.shape[1:]))
    orient[ok] = hyps[orient_of[choice]].as_rotvec()
    body[ok] = bodies[lean_of[choice], posture_of[choice]]
    transl[ok] = np.concatenate([centre * z[:, None], z[:, None]], axis=1)
    good = np.nonzero(ok)[0]
    for i in np.nonzero(~ok)[0]:
        j = good[np.argmin(np.abs(good - i))]
        orient[i], transl[i], body[i] = orient[j], transl[j], body[j]
    return orient, transl, body


#: Postures of the initialization (leg joint -> rotation vector, radians): standing; squatting as in the
#: training clips (the mean of their 42 frames with both knees bent over 70 degrees, left and right averaged);
#: and sitting, by definition (thighs at right angles to an upright trunk, shins at right angles to the
#: thighs): the train clips hold almost no sitting (their frames with both knees bent over 70 degrees crouch,
#: the pelvis tilted 14-49 degrees), and without it a seated body was started as a standing or squatting one
#: far away (the static suite's `06_sit` from MediaPipe, PA-MPJPE 124 mm; 53 mm with it); and a deep squat, by
#: definition too (hips flexed 110 degrees, knees 140, ankles dorsiflexed 30: a full squat's textbook joint
#: angles; the train clips' 64 frames with both knees past 110 degrees are a few climbs and crawls, their pelvis
#: tilted 36-88 degrees), without which a crouched body was started seated.
POSTURES = (
    {},
    {
        "hip": (-0.79, 0.03, 0.07),
        "knee": (1.48, 0.0, 0.0),
        "ankle": (-0.44, 0.0, 0.0),
        "spine1": (0.37, 0, 0),
        "spine2": (0.37, 0, 0),
    },
    {"hip": (-np.pi / 2, 0.0, 0.0), "knee": (np.pi / 2, 0.0, 0.0)},
    {"hip": (-np.deg2rad(110), 0.0, 0.0), "knee": (np.deg2rad(140), 0.0, 0.0), "ankle": (-np.deg2rad(30), 0.0, 0.0)},
)
LEG_KEYPOINTS = ("left_knee", "right_knee", "left_ankle", "right_ankle")


def posture_body(posture: dict, joint_names: tuple[str, ...]) -> np.ndarray:
    """A posture (``POSTURES``) -> its (J - 1, 3) body pose: hip, knee and ankle both sides (the left's
    rotation mirrored on the right), other joints as named."""
    body = np.zeros((len(joint_names) - 1, 3))
    for name, rotvec in posture.items():
        if name in ("hip", "knee", "ankle"):
            body[joint_names.index(f"left_{name}") - 1] = rotvec
            body[joint_names.index(f"right_{name}") - 1] = np.array(rotvec) * [1, -1, -1]
        else:
            body[joint_names.index(name) - 1] = rotvec
    return body


def leaning_body(lean: np.ndarray, joint_names: tuple[str, ...]) -> np.ndarray:
    """(T,) trunk leans (radians, forward) -> (T, J - 1, 3) body poses whose hips flex by the lean, so that a
    pelvis turned forward by it keeps its legs upright: a person bowing, not falling."""
    body = np.zeros((len(lean), len(joint_names) - 1, 3))
    for side in ("left", "right"):
        body[:, joint_names.index(f"{side}_hip") - 1, 0] = -lean  # negative about x flexes the hip
    return body


def _lbfgs(params, closure, iterations: int) -> None:
    lbfgs_minimize(params, closure, LbfgsConfig(max_iter=iterations, history=20))


def _fit_window(
    model,
    prior,
    observed,
    K,
    init_orient,
    init_transl,
    init_body,
    init_shape,
    config,
    contacts=None,
    lift_frames=None,
    cue=None,
    fit_shape: bool = True,
    cameras=None,
    log_scale: float = 0.0,
    fit_scale: bool = False,
    stages: int = 4,
    motion_prior=None,
    ground=None,
):
    """One window's staged fit. ``fit_shape`` False holds the shape at ``init_shape`` (a long clip's later
    windows keep the shape the first one fitted).

    Static camera (``cameras`` None): the fit is in the camera frame. Moving camera: ``cameras`` = (R (t, 3, 3),
    tr (t, 3)) world-to-camera poses of a tracked camera with translations in the tracker's unit; the
    orientation ``init_orient`` is in the world frame, ``init_transl`` is the pelvis in each frame's camera
    (so that the camera path's scale ``exp(log_scale)``, metres per tracker unit, does not move the body in
    the image), and the temporal and contact terms act in the world frame, where the pelvis is
    ``R^T (transl - scale tr)``. With ``fit_scale`` (temporal mode) the scale is found again after each of the
    first three stages from the feet that the fit plants (:mod:`monocap.fit.scale`): they must keep still in
    the world while the camera moves.

    ``ground`` (static camera, temporal mode): a known ground plane ``(normal (3,), offset)``, metres in the camera
    frame (a floor people share, :func:`monocap.fit.pipeline.shared_ground`): the planted feet are held on it
    instead of on a plane fitted with this motion, from the first stage on, and after the initialization the
    body is moved along the camera's rays to the depth where its planted feet meet it
    (:func:`monocap.fit.ground.depth_scale_on_ground`), so that the fit weighs the body's size in the image
    against the ground's depth rather than against a guessed size."""
    dtype = model.dtype
    t = observed.shape[0]
    kp_obs = torch.as_tensor(observed, dtype=dtype)
    k = torch.as_tensor(K, dtype=dtype)
    orient = torch.tensor(init_orient, dtype=dtype, requires_grad=True)
    transl = torch.tensor(init_transl, dtype=dtype, requires_grad=True)
    body = torch.tensor(init_body, dtype=dtype, requires_grad=True)
    shape_free = torch.tensor(init_shape, dtype=dtype, requires_grad=fit_shape)
    names = model.joint_names
    limits = hinges(model)
    evidence = _evidence_index(names)
    joint_conf = torch.stack([kp_obs[:, e, 2].mean(-1) for e in evidence], dim=1)  # (T, J)
    friction_w = torch.where(
        joint_conf > config.confidence_threshold, config.friction_visible, config.friction_occluded
    )
    unseen = torch.as_tensor(~observed_frames(observed), dtype=dtype)[:, None]  # (T, 1)
    torso = torch.zeros(len(COCO23_NAMES), dtype=dtype)
    torso[[COCO23_NAMES.index(n) for n in INIT_KEYPOINTS]] = 1
    n_obs = max(float((kp_obs[..., 2] > 0).sum()), 1.0)
    sole = [COCO23_NAMES.index(n) for side in SOLE_NAMES for n in side]
    planted = None
    if config.temporal and contacts is not None and contacts.any():
        planted = torch.as_tensor(np.repeat(contacts, len(SOLE_NAMES[0]), axis=1), dtype=dtype)  # (T, 6)
    stances = None
    if planted is not None and config.stance > 0:
        stances = torch.as_tensor(stance_ids(planted.numpy() > 0))
    plane: list[torch.Tensor] = []
    fixed = None  # a known ground (normal, offset in metres): used where planted feet are
    if ground is not None and planted is not None and config.ground > 0 and cameras is None:
        fixed = (torch.as_tensor(np.asarray(ground[0]), dtype=dtype), float(ground[1]))
    cued = cue is not None and config.depth_cue > 0
    if cued:
        bones = torch.as_tensor(limb_bones())
        cue_t = torch.as_tensor(cue, dtype=dtype)
        cue_w = depth_cue_weights(kp_obs[..., 2], cue_t, bones)  # (T, B)
    with torch.no_grad():
        neutral = body_size(model(model.zero_pose(1), model.neutral_shape(1)).joints, model.joint_parents)
    moving = cameras is not None
    if moving:
        cam_r = torch.as_tensor(cameras[0], dtype=dtype)
        cam_t = torch.as_tensor(cameras[1], dtype=dtype)
    scale_log = torch.tensor(float(log_scale), dtype=dtype)
    use_motion = motion_prior is not None and config.temporal and t >= 2
    seen_joints = joint_conf > config.confidence_threshold  # (T, J): what the motion prior takes as observed
    motion_target: list[torch.Tensor] = []

    def unit(joints):
        """Metres -> units of the body's size, as a factor: a smaller body moves less in metres, and measuring
        it in metres would favour a small body near the camera (scale is not seen)."""
        return neutral / body_size(joints, model.joint_parents)

    def forward():
        """(pose, body output in the fit's frame, keypoints in each frame's camera, pelvis path in the fit's
        frame)."""
        pose = torch.cat([orient[:, None], body], dim=1)
        shape = model.shape_from_free(shape_free)
        if not moving:
            out = model(pose, shape, transl)
            return pose, out, out.keypoints, transl
        scale = scale_log.exp()
        root = torch.einsum("tji,tj->ti", cam_r, transl - scale * cam_t)
        out = model(pose, shape, root)
        kp_cam = torch.einsum("tij,tkj->tki", cam_r, out.keypoints) + scale * cam_t[:, None]
        return pose, out, kp_cam, root

    losses, final_terms = [], {}

    def run(stage: int | None, params, iterations):
        def closure(report=False):
            if torch.is_grad_enabled():
                for p in params:
                    p.grad = None
            pose, out, kp_cam, root = forward()
            obs = kp_obs if stage is not None else torch.cat([kp_obs[..., :2], kp_obs[..., 2:] * torso[:, None]], -1)
            terms = {"reprojection": reprojection(kp_cam, obs, k, config.sigma).sum() / n_obs * 1000.0}
            if stage is not None:
                terms["pose_prior"] = config.pose_prior[stage] * prior.energy(body.reshape(t, -1)).mean()
                terms["shape_prior"] = config.shape_prior[stage] * shape_free.square().sum() / shape_free.shape[0]
                terms["joint_limits"] = config.joint_limits * joint_limits(pose, names, limits).mean()
                if cued:
                    depth = bone_depth(kp_cam, cue_t, bones, cue_w, config.depth_cue_sigma)
                    terms["depth_cue"] = config.depth_cue * depth.mean()
                if motion_target and config.motion_prior[stage] > 0:
                    energy = motion_prior.energy(pose, root, target=motion_target[0])
                    terms["motion_prior"] = config.motion_prior[stage] * energy
                if config.temporal:
                    u = unit(out.joints)
                    rel = (out.joints - out.joints[:, :1]) * u
                    transl_u = root * u
                    ramp = config.temporal_ramp[stage]
                    terms["acceleration"] = ramp * config.acceleration * acceleration(rel).sum() / t
                    terms["friction"] = ramp * velocity_friction(rel, friction_w).sum() / t
                    # a person not detected is held still, not carried on at their last velocity
                    root_friction = velocity_friction(transl_u[:, None], unseen).sum() / t
                    terms["root_friction"] = config.root_friction * root_friction
                    terms["root_acceleration"] = ramp * config.root_acceleration * acceleration(transl_u).sum() / t
                    if planted is not None:
                        feet = out.keypoints[:, sole] * u
                        terms["contact_sliding"] = config.contact_sliding * contact_sliding(feet, planted).sum() / t
                        if stances is not None:
                            terms["stance"] = config.stance * stance_spread(feet, stances) / t
                        # the plane in the body's units: a metric plane's offset scales like the feet
                        here = plane if fixed is None else [fixed[0], fixed[1] * u]
                        if here:
                            terms["ground"] = (
                                config.ground * ground_distance(feet, planted, *here, config.ground_sigma).sum() / t
                            )
                            terms["balance"] = (
                                config.balance * balance(out.joints[:, 0] * u, feet, planted, here[0]).sum() / t
                            )
                        if plane:
                            up = plane[0] / plane[0].norm()
                            terms["level"] = config.level * (1 + up[1]).square()
            if report:
                return {n: float(v) for n, v in terms.items()}
            e = sum(terms.values())
            if e.requires_grad:
                e.backward()
            return e

        motion_target.clear()
        if use_motion and stage is not None and config.motion_prior[stage] > 0:
            with torch.no_grad():
                pose_now, _, _, root_now = forward()
            motion_target.append(motion_prior.reference(pose_now, root_now, seen_joints))
        # leaves this stage holds still get no gradient: their share of the backward pass is skipped
        held = [
            x for x in (orient, transl, body, shape_free, *plane) if x.requires_grad and all(x is not p for p in params)
        ]
        for x in held:
            x.requires_grad_(False)
        try:
            _lbfgs(params, closure, iterations)
        finally:
            for x in held:
                x.requires_grad_(True)
        with torch.no_grad():
            final_terms.clear()
            final_terms.update(closure(report=True))
            losses.append(sum(final_terms.values()))

    def rescale() -> None:
        """The camera path's scale from the planted feet of the fit so far (:mod:`monocap.fit.scale`), the
        ground plane started again in the world it gives."""
        nonlocal plane
        with torch.no_grad():
            kp_cam = forward()[2]
        feet = kp_cam[:, sole].double().numpy()
        a = np.einsum("tji,tpj->tpi", cameras[0], feet)
        b = np.einsum("tji,tj->ti", cameras[0], cameras[1])
        w = (kp_obs[:, sole, 2] > config.confidence_threshold).double().numpy()
        if planted is not None:
            w = w * planted.double().numpy()
        found = scale_from_still_points(a, b, w[1:] * w[:-1])
        if found is not None:
            scale_log.fill_(float(np.log(found)))
        if plane:
            with torch.no_grad():
                out_now = forward()[1]
            plane = _initial_plane(out_now.keypoints[:, sole] * unit(out_now.joints), planted)

    run(None, [orient, transl], config.init_iterations)
    if lift_frames is not None and lift_frames.any():
        with torch.no_grad():
            orient_cam = orient.numpy()
            if moving:
                orient_cam = rotvec_in_camera(cameras[0], orient_cam)
            lifted = lift.lift_limbs(
                observed, K, model, prior, orient_cam, transl.numpy(), body.numpy(),
                model.shape_from_free(shape_free.detach()[0]).numpy(), temporal=config.temporal,
                cue=cue, cue_weight=config.lift_depth_cue, cue_sigma=config.depth_cue_sigma,
            )  # fmt: skip
            body[lift_frames] = torch.as_tensor(lifted[lift_frames], dtype=dtype)
    if planted is not None and not moving and config.planted_depth:
        with torch.no_grad():  # planted feet keep one depth (frames a foreshortened trunk sized too far come nearer)
            kp_now = forward()[2]
            upright = torso_lengths(kp_obs.double().numpy(), config.confidence_threshold)
            factors = planted_depth_factors(kp_now[:, sole].double().numpy(), (planted > 0).numpy(),
                                            transl.double().numpy(), upright)  # fmt: skip
            transl.mul_(torch.as_tensor(factors, dtype=dtype)[:, None])
    if fixed is not None:
        with torch.no_grad():
            kp_now = forward()[2]
            seen = (kp_obs[:, sole, 2] > config.confidence_threshold).double() * planted.double()
            found = depth_scale_on_ground(kp_now[:, sole].double().numpy(), seen.numpy(), fixed[0].double().numpy(),
                                          fixed[1])  # fmt: skip
            if found is not None:
                transl.mul_(found)
    for stage in range(stages):
        if stage == 1 and planted is not None and config.ground > 0 and fixed is None:
            with torch.no_grad():
                out_now = forward()[1]
            plane = _initial_plane(out_now.keypoints[:, sole] * unit(out_now.joints), planted)
        run(stage, [orient, transl, body, *([shape_free] if fit_shape else []), *plane], config.stage_iterations)
        if moving and fit_scale and config.temporal and stage < 3:
            rescale()
    with torch.no_grad():
        pose = forward()[0]
        shape = model.shape_from_free(shape_free.detach()).expand(t, -1)
    return (
        pose.numpy().astype(np.float64),
        shape.numpy().astype(np.float64),
        transl.detach().numpy().astype(np.float64),
        losses,
        dict(final_terms),
        float(scale_log.detach()),
    )


def rotvec_in_camera(rotation: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """(T, 3) world orientations (rotation vectors) -> the same orientations seen by cameras with
    world-to-camera rotations (T, 3, 3): ``R_t @ rotvec_to_matrix(rotvec_t)``, as rotation vectors."""
    from scipy.spatial.transform import Rotation

    return (Rotation.from_matrix(rotation) * Rotation.from_rotvec(rotvec)).as_rotvec()


def _initial_plane(feet: torch.Tensor, planted: torch.Tensor) -> list[torch.Tensor]:
    """[normal (3,), offset ()] leaf tensors of the plane fitted to the planted (T, P, 3) foot points, or []
    when fewer than 3 are planted."""
    points = feet.detach().double().numpy()[planted.numpy() > 0]
    if len(points) < 3:
        return []
    n, d = fit_ground_plane(points)
    return [torch.tensor(v, dtype=feet.dtype, requires_grad=True) for v in (n, d)]


def crossfade(
    pose_a: np.ndarray, transl_a: np.ndarray, pose_b: np.ndarray, transl_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Two solutions of the same N frames, (N, J, 3) rotation vectors and (N, 3) translations, blended from a's
    (before the first frame) to b's (after the last): frame i takes (i + 1) / (N + 1) of b, by slerp for the
    rotations and linearly for the translation. Used across the overlap of two windows."""
    w = (np.arange(1, len(pose_a) + 1) / (len(pose_a) + 1))[:, None]
    return slerp_rotvecs(pose_a, pose_b, w), (1 - w) * transl_a + w * transl_b


def fit_sequence(
    keypoints: np.ndarray,
    K: np.ndarray,
    model: BodyModel,
    prior: GMMPrior,
    config: FitConfig | None = None,
    keypoints3d: np.ndarray | None = None,
    cameras: tuple[np.ndarray, np.ndarray] | None = None,
    motion_prior=None,
    fps: float | None = None,
    ground: tuple[np.ndarray, float] | None = None,
) -> FitResult:
    """Fit ``model`` to (T, 23, 3) ``coco23`` keypoints (pixels + confidence) seen by a camera with intrinsics K;
    ``keypoints3d``: (T, 23, 3) the detector's 3D keypoints, NaN where none (a depth cue, ``FitConfig``).

    ``cameras``: a moving camera's tracked world-to-camera poses, (R (T, 3, 3), t (T, 3)) with ``t`` up to
    scale: the fit is then in their world frame, and the scale of their path is fitted with the motion
    (temporal mode; the per-frame mode keeps its start): :mod:`monocap.fit.scale`, from the feet of the
    initialization, then of each stage's fit.

    ``motion_prior``: a :class:`~monocap.priors.motion.MotionPrior` whose energy joins the temporal fit
    (``FitConfig.motion_prior``); a clip at another frame rate ``fps`` than the prior's 30 frames/s is resampled
    to it inside the energy (:class:`~monocap.priors.motion.MotionPriorAtRate`, 10-240 frames/s); without
    ``fps``, or outside that range, the prior is left out with a warning.

    ``ground``: a known ground plane ``(normal (3,), offset)`` of a static camera (metres, camera frame; e.g. the
    floor that several people of a video share, :func:`monocap.fit.pipeline.shared_ground`): the temporal fit
    holds this body's planted feet on it (see ``_fit_window``); ignored with ``cameras`` and in the per-frame
    mode."""
    config = config or FitConfig()
    if ground is not None:
        normal = np.asarray(ground[0], dtype=np.float64)
        check_shape("ground normal", normal, (3,))
        if not np.isfinite(normal).all() or not np.isfinite(ground[1]) or abs(np.linalg.norm(normal) - 1) > 1e-6:
            raise ValueRangeError(f"ground: expected a unit normal and a finite offset, got {normal}, {ground[1]}")
    if motion_prior is not None:
        problem = motion_prior.rate_problem(fps, len(keypoints))
        if problem is None:
            motion_prior = motion_prior.at_rate(fps)
        else:
            log.warning("motion prior left out: %s", problem)
            motion_prior = None
    start = time.perf_counter()
    t = len(keypoints)
    if keypoints3d is not None:
        check_shape("keypoints3d", keypoints3d, (t, len(COCO23_NAMES), 3))
    if cameras is not None:
        check_shape("camera rotations", cameras[0], (t, 3, 3))
        check_shape("camera translations", cameras[1], (t, 3))
    if config.sigma is None:
        config = replace(config, sigma=config.sigma_torso * torso_length(keypoints))
    orient0, transl0, body0 = torso_init(keypoints, K, model, temporal=config.temporal)
    log_scale = 0.0
    if cameras is not None:
        log_scale = float(np.log(_initial_scale(cameras, K, transl0, keypoints)))
        orient0 = rotvec_in_camera(np.transpose(cameras[0], (0, 2, 1)), orient0)  # camera -> world
    contacts = None
    if config.temporal and cameras is not None:
        # a first look at the scale from a quick fit's feet, before the contacts that depend on it
        w = min(t, config.window)
        quick = _fit_window(
            model, prior, keypoints[:w], K, orient0[:w], transl0[:w], body0[:w], np.zeros((1, model.shape_dim)),
            replace(config, stage_iterations=max(5, config.stage_iterations // 3)),
            lift_frames=np.ones(w, bool) if config.lift_limbs else None,
            cue=None if keypoints3d is None else keypoints3d[:w],
            cameras=(cameras[0][:w], cameras[1][:w]), log_scale=log_scale, fit_scale=True, stages=2,
        )  # fmt: skip
        log_scale = quick[5]
    if config.temporal:
        moved = None if cameras is None else (K, cameras[0], np.exp(log_scale) * cameras[1], transl0[:, 2])
        contacts = foot_contacts_2d(keypoints, camera=moved)
    nj = model.num_joints
    if not config.temporal:
        pose, shape, transl, losses, terms, log_scale = _fit_window(
            model,
            prior,
            keypoints,
            K,
            orient0,
            transl0,
            body0,
            np.zeros((t, model.shape_dim)),
            config,
            lift_frames=np.ones(t, bool) if config.lift_limbs else None,
            cue=keypoints3d,
            cameras=cameras,
            log_scale=log_scale,
        )
        return _result(pose, shape, transl, start, losses, terms, cameras, log_scale)
    pose = np.zeros((t, nj, 3))
    shape = np.zeros((t, model.shape_dim))
    transl = np.zeros((t, 3))
    step = max(1, config.window - config.overlap)
    begin, losses = 0, []
    shape_free = np.zeros((1, model.shape_dim))
    bar = tqdm(total=t, desc="fit", unit="frame", disable=None if config.progress else True)
    while True:
        end = min(t, begin + config.window)
        n = end - begin
        init_orient, init_transl = orient0[begin:end].copy(), transl0[begin:end].copy()
        init_body = body0[begin:end].copy()
        ov = 0
        if begin > 0:  # warm start: overlapping frames from the previous window, the rest from its last frame
            ov = min(config.overlap, n)
            init_orient[:ov], init_transl[:ov] = pose[begin : begin + ov, 0], transl[begin : begin + ov]
            init_body[:ov] = pose[begin : begin + ov, 1:]
            init_body[ov:] = pose[begin + ov - 1, 1:]
        p, s, tr, losses, terms, log_scale = _fit_window(
            model,
            prior,
            keypoints[begin:end],
            K,
            init_orient,
            init_transl,
            init_body,
            shape_free,
            config,
            contacts[begin:end],
            np.arange(n) >= ov if config.lift_limbs else None,  # the overlap keeps the warm start
            None if keypoints3d is None else keypoints3d[begin:end],
            fit_shape=begin == 0,  # one shape for the clip: the first window fits it, the others keep it
            cameras=None if cameras is None else (cameras[0][begin:end], cameras[1][begin:end]),
            log_scale=log_scale,
            fit_scale=begin == 0,  # and one scale for the camera's path
            motion_prior=motion_prior,
            ground=ground,
        )
        p[:ov], tr[:ov] = crossfade(pose[begin : begin + ov], transl[begin : begin + ov], p[:ov], tr[:ov])
        pose[begin:end], shape[begin:end], transl[begin:end] = p, s, tr
        if begin == 0:
            shape_free = model.free_from_shape(s[:1])  # the clip's shape, kept by the later windows
        bar.update(end - max(begin, bar.n))
        if end == t:
            break
        begin += step
    bar.close()
    return _result(pose, shape, transl, start, losses, terms, cameras, log_scale)


def _result(pose, shape, transl, start, losses, terms, cameras, log_scale) -> FitResult:
    """The FitResult, the pelvis moved from each frame's camera into the world for a moving camera."""
    seconds = time.perf_counter() - start
    if cameras is None:
        return FitResult(pose, shape, transl, seconds, losses, terms)
    scale = float(np.exp(log_scale))
    world = np.einsum("tji,tj->ti", cameras[0], transl - scale * cameras[1])
    return FitResult(pose, shape, world, seconds, losses, terms, scale)


def _initial_scale(cameras, K, transl_cam, keypoints) -> float:
    """A tracked camera path's scale (:mod:`monocap.fit.scale`) from the detected feet (ankles, toes, heels)
    back-projected to the initialization's pelvis depth in each frame; 1 when the path does not move."""
    rot, tr = cameras
    feet = keypoints[:, 15:23]
    rays = np.concatenate([feet[..., :2], np.ones(feet.shape[:2] + (1,))], axis=-1) @ np.linalg.inv(K).T
    points = rays * transl_cam[:, 2, None, None]
    seen = feet[..., 2] > 0.3
    a = np.einsum("tji,tpj->tpi", rot, points)
    b = np.einsum("tji,tj->ti", rot, tr)
    s = scale_from_still_points(a, b, (seen[1:] & seen[:-1]).astype(float))
    return 1.0 if s is None else s
