"""A synthetic body model file in SMPL's format (the real files are licence-restricted and never committed).

It has SMPL's sizes (6,890 vertices, 24 joints, 10 betas, 207 pose blendshapes) and a T-pose skeleton of
plausible proportions, with vertices scattered along the bones and skinned to them. It exercises the loading
and the interface, not SMPL's anatomy.
"""

import pickle
from pathlib import Path

import numpy as np
import scipy.sparse

# Approximate SMPL rest joints (metres, +Y up, +Z facing, +X left), T-pose.
REST_JOINTS = np.array(
    [
        [0.0, 0.0, 0.0],
        [0.06, -0.09, 0.0],
        [-0.06, -0.09, 0.0],
        [0.0, 0.1, -0.02],
        [0.1, -0.47, 0.0],
        [-0.1, -0.47, 0.0],
        [0.0, 0.23, -0.01],
        [0.1, -0.87, -0.04],
        [-0.1, -0.87, -0.04],
        [0.0, 0.29, 0.0],
        [0.12, -0.93, 0.08],
        [-0.12, -0.93, 0.08],
        [0.0, 0.5, -0.02],
        [0.08, 0.42, -0.01],
        [-0.08, 0.42, -0.01],
        [0.0, 0.6, 0.03],
        [0.18, 0.43, -0.02],
        [-0.18, 0.43, -0.02],
        [0.43, 0.42, -0.03],
        [-0.43, 0.42, -0.03],
        [0.68, 0.42, -0.03],
        [-0.68, 0.42, -0.03],
        [0.77, 0.41, -0.03],
        [-0.77, 0.41, -0.03],
    ]
)
PARENTS = np.array([-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21])


def make_fake_smpl(seed: int = 0, n_vertices: int = 6890) -> dict:
    rng = np.random.default_rng(seed)
    # Each vertex lies near the bone from a joint's parent to the joint, and is skinned to both ends.
    child = rng.integers(1, 24, size=n_vertices)
    u = rng.uniform(0, 1, size=n_vertices)
    parent = PARENTS[child]
    centre = (1 - u)[:, None] * REST_JOINTS[parent] + u[:, None] * REST_JOINTS[child]
    v_template = centre + rng.normal(scale=0.03, size=(n_vertices, 3))
    weights = np.zeros((n_vertices, 24))
    weights[np.arange(n_vertices), parent] = 1 - 0.4 * u
    weights[np.arange(n_vertices), child] += 0.4 * u
    # Joint regressor: each joint is the mean of its 10 nearest vertices.
    regressor = np.zeros((24, n_vertices))
    for j in range(24):
        near = np.argsort(np.linalg.norm(v_template - REST_JOINTS[j], axis=1))[:10]
        regressor[j, near] = 0.1
    shapedirs = 0.01 * rng.normal(size=(n_vertices, 3, 10))
    shapedirs[:, :, 0] = 0.05 * v_template  # beta0 ~ overall size
    posedirs = 1e-3 * rng.normal(size=(n_vertices, 3, 207))
    kintree = np.stack([np.where(PARENTS < 0, 4294967295, PARENTS), np.arange(24)]).astype(np.int64)
    faces = rng.integers(0, n_vertices, size=(13776, 3)).astype(np.uint32)
    return {
        "v_template": v_template,
        "shapedirs": shapedirs,
        "posedirs": posedirs,
        "J_regressor": scipy.sparse.csc_matrix(regressor),
        "weights": weights,
        "kintree_table": kintree,
        "f": faces,
    }


def write_fake_smpl(folder: Path, gender: str = "neutral", seed: int = 0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"SMPL_{gender.upper()}.pkl"
    with path.open("wb") as f:
        pickle.dump(make_fake_smpl(seed), f, protocol=2)
    return path
