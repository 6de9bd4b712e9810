"""Synthetic camera intrinsics and trajectories (OpenCV camera, world +Y up).

Static cameras get a random height, a pitch that frames the person, and a 50-70 degree horizontal field of
view. Moving cameras: ``shake`` (handheld jitter around a static pose), ``pan`` (rotates to follow the person),
``orbit`` (circles the person's region) and ``walk`` (walks along beside the person).
"""

import numpy as np

UP = np.array([0.0, 1.0, 0.0])
MOVING_KINDS = ("shake", "pan", "orbit", "walk")


def intrinsics_from_fov(fov_deg: float, size: tuple[int, int]) -> np.ndarray:
    """(3, 3) K for a horizontal field of view in degrees, square pixels, centred principal point."""
    width, height = size
    f = (width / 2) / np.tan(np.deg2rad(fov_deg) / 2)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """(4, 4) world-to-camera transform of a camera at ``eye`` looking at ``target`` (OpenCV axes)."""
    f = target - eye
    f = f / np.linalg.norm(f)
    x = np.cross(f, UP)
    x /= np.linalg.norm(x)
    y = np.cross(f, x)
    if roll:
        c, s = np.cos(roll), np.sin(roll)
        x, y = c * x + s * y, -s * x + c * y
    rot = np.stack([x, y, f])
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = -rot @ eye
    return out


def _small_rotation(rng: np.random.Generator, sigma: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(sigma * rng.standard_normal(3)).as_matrix()


def camera_trajectory(
    kind: str, rng: np.random.Generator, path: np.ndarray, fps: float, distance_scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera transforms (T, 4, 4) and the camera's nominal position (3,) for a person whose pelvis
    follows ``path`` (T, 3). ``kind``: ``static`` or one of ``MOVING_KINDS``; ``distance_scale`` multiplies the
    camera's distance to the person (distant people)."""
    t = len(path)
    centre = path.mean(axis=0)
    extent = np.ptp(path[:, [0, 2]], axis=0).max() if t > 1 else 0.0
    dist = (rng.uniform(3.2, 4.5) + 0.6 * extent) * distance_scale
    azimuth = rng.uniform(-0.6, 0.6)
    height = rng.uniform(1.0, 2.0)
    eye0 = centre + dist * np.array([np.sin(azimuth), 0, -np.cos(azimuth)])
    eye0[1] = height
    aim_height = rng.uniform(0.7, 1.0)
    target0 = np.array([centre[0], aim_height, centre[2]])
    if kind == "static":
        return np.repeat(look_at(eye0, target0)[None], t, axis=0), eye0
    if kind == "shake":
        out, drift, wob = [], np.zeros(3), np.zeros(3)
        for _ in range(t):
            drift = 0.9 * drift + 0.004 * rng.standard_normal(3)
            wob = 0.85 * wob + 0.0025 * rng.standard_normal(3)
            m = look_at(eye0 + drift, target0)
            m[:3, :3] = _small_rotation(rng, np.full(3, 0.0015)) @ m[:3, :3]
            m[:3, :3] = _rot(wob) @ m[:3, :3]
            m[:3, 3] = -m[:3, :3] @ (eye0 + drift)
            out.append(m)
        return np.stack(out), eye0
    if kind == "pan":
        smooth = _smooth(path, fps, 0.5)
        return np.stack([look_at(eye0, np.array([p[0], aim_height, p[2]])) for p in smooth]), eye0
    if kind == "orbit":
        sweep = rng.uniform(0.6, 1.2) * rng.choice([-1, 1])
        angles = azimuth + np.linspace(0, sweep, t)
        eyes = centre + dist * np.stack([np.sin(angles), np.zeros(t), -np.cos(angles)], -1)
        eyes[:, 1] = height
        return np.stack([look_at(e, target0) for e in eyes]), eye0
    if kind == "walk":
        smooth = _smooth(path, fps, 0.8)
        offset = eye0 - centre
        offset[1] = 0
        eyes = smooth + offset
        eyes[:, 1] = height + 0.02 * np.sin(np.arange(t) * 2 * np.pi * 1.8 / fps)  # gait bob
        return np.stack(
            [look_at(e, np.array([p[0], aim_height, p[2]])) for e, p in zip(eyes, smooth, strict=True)]
        ), eye0
    raise ValueError(f"unknown camera kind {kind!r}")


def _rot(rotvec: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(rotvec).as_matrix()


def _smooth(path: np.ndarray, fps: float, seconds: float) -> np.ndarray:
    """Moving average of a (T, 3) path over a window of ``seconds`` (edges padded)."""
    n = max(1, int(seconds * fps)) | 1
    padded = np.concatenate([np.repeat(path[:1], n // 2, 0), path, np.repeat(path[-1:], n // 2, 0)])
    kernel = np.ones(n) / n
    return np.stack([np.convolve(padded[:, d], kernel, mode="valid") for d in range(3)], -1)
