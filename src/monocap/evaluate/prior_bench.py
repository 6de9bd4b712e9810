"""The motion prior's denoising benchmark behind ``monocap bench prior``.

Motions the prior never trained on: every score clip of the split (retargeted to Anny at 30 frames/s) and the
ground-truth motions of the synthetic suites (procedural motions and score clips), cut into windows of the
prior's length (a clip shorter than one is one window). Each window is corrupted once, from a fixed seed, at
the benchmark's fixed levels (:data:`BENCH_CORRUPTION`: rotation noise of 0.15 rad, root orientation 0.05 rad,
path 2 cm, spikes, 10% of the joints dropped, and up to two occluded spans of up to 1 s over a limb, the legs,
the upper body or everything), then restored three ways:

- ``input``: the corrupted motion with its missing joints filled in by interpolating each joint's rotation
  (slerp) and the root's path (linear) between the nearest frames where they were seen (held at the ends):
  what a fit has without any prior;
- ``smoothed``: that, smoothed by a Gaussian filter (sigma 2 frames) over the rotation matrices (projected
  back onto rotations) and the path: the strong classical baseline;
- ``prior``: :func:`monocap.priors.motion.denoise_pose` with the observed mask (the net, then the same
  Gaussian filter: the net leaves frame-to-frame jitter; ``net`` is its output without the filter).

Scored against the clean window on the prior's skeleton (forward kinematics with the root): MPJPE (mm, in the
world), MPJPE of the joints that were missing, root-relative MPJPE (the pelvis subtracted), acceleration error
(mm/frame^2 at 30 frames/s, as the peers report it), and foot skating: the mean horizontal speed (mm/frame) of
the ankles and toes in the frames where the clean motion has that foot planted (within 5 cm of its lowest
point over the window and moving under 1 cm/frame).
"""

from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

from monocap.priors.motion import CorruptionConfig, MotionPrior, corrupt, denoise_pose, limb_groups, smooth_motion

BENCH_CORRUPTION = CorruptionConfig(
    rotation_sigma=0.15, root_sigma=0.05, path_sigma=0.02, dropout=0.1, spans=2, span_frames=30, random_levels=False
)
FOOT_JOINTS = ("left_ankle", "right_ankle", "left_foot", "right_foot")


def world_joints(prior: MotionPrior, pose: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(T, J, 3) rotation vectors and (T, 3) pelvis path -> (T, J, 3) joints on the prior's skeleton."""
    from monocap.geometry import rotvec_to_matrix
    from monocap.priors.motion import pelvis_frame_positions

    rot = rotvec_to_matrix(torch.as_tensor(pose, dtype=torch.float64))
    local = pelvis_frame_positions(rot, prior.skeleton).numpy()
    return np.einsum("tij,tkj->tki", rot[:, 0].numpy(), local) + translation[:, None]


def interpolate_missing(pose: np.ndarray, translation: np.ndarray, observed: np.ndarray):
    """Fill each joint's unobserved frames by slerp between the nearest observed ones (held at the ends), and
    the root's path linearly; a joint never observed keeps what it has."""
    t, j, _ = pose.shape
    pose, translation = pose.copy(), translation.copy()
    frames = np.arange(t)
    for k in range(j):
        seen = np.nonzero(observed[:, k])[0]
        if len(seen) == 0 or len(seen) == t:
            continue
        if len(seen) == 1:
            pose[:, k] = pose[seen[0], k]
        else:
            slerp = Slerp(seen, Rotation.from_rotvec(pose[seen, k]))
            pose[:, k] = slerp(np.clip(frames, seen[0], seen[-1])).as_rotvec()
    seen = np.nonzero(observed[:, 0])[0]
    if 0 < len(seen) < t:
        translation = np.stack([np.interp(frames, seen, translation[seen, d]) for d in range(3)], -1)
    return pose, translation


def window_metrics(prior, pred, clean, missing, up, feet) -> dict[str, float]:
    """Metrics of predicted against clean (T, J, 3) joints (metres); ``missing`` (T, J) bool; ``up`` (3,)."""
    err = np.linalg.norm(pred - clean, axis=-1)
    rel = np.linalg.norm((pred - pred[:, :1]) - (clean - clean[:, :1]), axis=-1)
    out = {"mpjpe_mm": 1000 * err.mean(), "root_relative_mpjpe_mm": 1000 * rel[:, 1:].mean()}
    out["missing_mpjpe_mm"] = 1000 * err[missing].mean() if missing.any() else float("nan")
    if len(pred) >= 3:
        acc = np.linalg.norm(
            (pred[2:] - 2 * pred[1:-1] + pred[:-2]) - (clean[2:] - 2 * clean[1:-1] + clean[:-2]), axis=-1
        )
        out["accel_error_mm"] = 1000 * acc.mean()
    height = clean[:, feet] @ up
    step = np.linalg.norm(np.diff(clean[:, feet], axis=0), axis=-1)
    planted = (height[:-1] - height.min(axis=0) < 0.05) & (step < 0.01)
    flat = np.diff(pred[:, feet], axis=0)
    flat = flat - (flat @ up)[..., None] * up
    out["foot_skate_mm"] = 1000 * np.linalg.norm(flat, axis=-1)[planted].mean() if planted.any() else float("nan")
    return out


def _sources(prior: MotionPrior, suites: tuple[str, ...], seed: int, synth_dir: Path) -> dict[str, list]:
    """{source name: [(pose (T, J, 3), translation (T, 3), up (3,)), ...]} of the clean motions."""
    from monocap.body import load_body_model
    from monocap.mocap.bvh import read_bvh
    from monocap.mocap.retarget import retarget_bvh
    from monocap.mocap.split import clip_name, load_split
    from monocap.synth.suites import ensure_suite

    body = load_body_model("anny")
    out: dict[str, list] = {}
    for path in load_split().score_paths():
        m = retarget_bvh(read_bvh(path), body, np.full(body.shape_dim, 0.5), fps=prior.fps, name=clip_name(path))
        out[f"score/{clip_name(path)}"] = [(m.pose, m.translation, np.array([0.0, 1.0, 0.0]))]
    for suite in suites:
        info = ensure_suite(suite, seed, synth_dir)
        rows = []
        for name in info["sequences"]:
            gt = np.load(synth_dir / suite / name / "gt.npz")
            if abs(float(gt["fps"]) - prior.fps) > 0.01 * prior.fps:
                continue
            g = gt["gravity"] / np.linalg.norm(gt["gravity"])
            rows.append((gt["pose"].astype(np.float64), gt["translation"].astype(np.float64), -g))
        out[f"suite/{suite}"] = rows
    return out


def _cut(pose, translation, window):
    """Non-overlapping windows of a clip (a clip shorter than one window is one)."""
    if len(pose) <= window:
        return [(pose, translation)]
    return [(pose[s : s + window], translation[s : s + window]) for s in range(0, len(pose) - window + 1, window)]


def benchmark_prior(
    prior: MotionPrior | None = None,
    suites: tuple[str, ...] = ("static", "occlusion"),
    seed: int = 0,
    synth_dir: Path = Path("out/synth"),
) -> dict:
    """Denoising figures of the motion prior (module docstring), the mean per source and method."""
    import time

    from monocap.priors.motion import load_motion_prior

    prior = load_motion_prior() if prior is None else prior
    groups = limb_groups(prior.skeleton.joint_names)
    feet = [prior.skeleton.joint_names.index(n) for n in FOOT_JOINTS]
    gen = torch.Generator().manual_seed(seed)
    report: dict = {"corruption": BENCH_CORRUPTION.__dict__, "window": prior.window, "sources": {}}
    denoise_seconds, denoise_frames = 0.0, 0
    for source, motions in _sources(prior, suites, seed, synth_dir).items():
        rows: dict[str, list[dict]] = {"input": [], "smoothed": [], "net": [], "prior": []}
        windows = 0
        for pose, translation, up in motions:
            for p, tr in _cut(pose, translation, prior.window):
                tr = tr - tr[0]
                rot, noisy_tr, observed = corrupt(
                    torch.as_tensor(p[None]), torch.as_tensor(tr[None]), BENCH_CORRUPTION, groups, gen
                )
                noisy = Rotation.from_matrix(rot[0].reshape(-1, 3, 3).numpy()).as_rotvec().reshape(p.shape)
                noisy_tr, observed = noisy_tr[0].numpy(), observed[0].numpy()
                clean = world_joints(prior, p, tr)
                missing = ~observed
                filled = interpolate_missing(noisy, noisy_tr, observed)
                t0 = time.perf_counter()
                den = denoise_pose(prior, noisy, noisy_tr, observed)
                denoise_seconds += time.perf_counter() - t0
                denoise_frames += len(p)
                net = denoise_pose(prior, noisy, noisy_tr, observed, smooth_frames=0.0)
                methods = (("input", filled), ("smoothed", smooth_motion(*filled)), ("net", net), ("prior", den))
                for method, (mp, mt) in methods:
                    rows[method].append(window_metrics(prior, world_joints(prior, mp, mt), clean, missing, up, feet))
                windows += 1
        report["sources"][source] = {
            "windows": windows,
            **{m: {k: round(float(np.nanmean([r[k] for r in v])), 1) for k in v[0]} for m, v in rows.items() if v},
        }
    report["denoise_frames_per_second"] = round(denoise_frames / max(denoise_seconds, 1e-9), 1)
    return report
