"""TUM-format camera trajectories (``timestamp tx ty tz qx qy qz qw``, one line per frame, camera-to-world),
the text format that evo and most SLAM tools read.

The pose of each frame is the camera's position in the world (``-R^T t`` for monocap's world-to-camera
``R, t``) and the camera-to-world rotation ``R^T`` as a unit quaternion, scalar last; timestamps are seconds
from the start of the source video. The camera's axes are OpenCV's (x right, y down, z forward).
"""

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from monocap.errors import FormatError, ShapeError
from monocap.types import Camera


def write_tum(camera: Camera, timestamps: np.ndarray, out: Path) -> Path:
    """Write ``camera``'s per-frame poses to ``out`` with (T,) ``timestamps`` (seconds); returns ``out``."""
    timestamps = np.asarray(timestamps, dtype=np.float64)
    if timestamps.shape != (camera.num_frames,):
        raise ShapeError(f"timestamps: expected ({camera.num_frames},), got {timestamps.shape}")
    cam_to_world = np.transpose(camera.rotation, (0, 2, 1))
    position = np.einsum("tij,tj->ti", cam_to_world, -camera.translation)
    quat = Rotation.from_matrix(cam_to_world).as_quat()  # x y z w
    lines = ["# monocap camera trajectory: timestamp tx ty tz qx qy qz qw (camera-to-world, metres, OpenCV axes)"]
    for t, p, q in zip(timestamps, position, quat, strict=True):
        lines.append(" ".join(f"{v:.9f}" for v in (t, *p, *q)))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(out)
    return out


def read_tum(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(timestamps (T,), world-to-camera rotations (T, 3, 3), translations (T, 3)) from a TUM file."""
    rows = []
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        values = line.split()
        if len(values) != 8:
            raise FormatError(f"{path}:{number}: expected 8 values (timestamp tx ty tz qx qy qz qw), got {len(values)}")
        rows.append([float(v) for v in values])
    if not rows:
        raise FormatError(f"{path}: no poses")
    data = np.array(rows)
    cam_to_world = Rotation.from_quat(data[:, 4:8]).as_matrix()
    rotation = np.transpose(cam_to_world, (0, 2, 1))
    return data[:, 0], rotation, -np.einsum("tij,tj->ti", rotation, data[:, 1:4])
