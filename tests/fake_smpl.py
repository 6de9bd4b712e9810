"""Synthetic body model files in SMPL's and SMPL-X's formats (the real files are licence-restricted and never
committed).

They have the real sizes (SMPL: 6,890 vertices, 24 joints, 207 pose blendshapes; SMPL-X: 10,475 vertices, 55
joints, 486 pose blendshapes, 300 shape + 100 expression directions, hand and landmark arrays) and a T-pose
skeleton of plausible proportions, with vertices scattered along the bones and skinned to them. They exercise
the loading and the interface, not the real models' anatomy.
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


def _smplx_skeleton() -> tuple[np.ndarray, np.ndarray]:
    """55 rest joints and parents: SMPL's first 22, jaw, eyes, then 5 three-joint fingers per hand."""
    joints = [*REST_JOINTS[:22], [0.0, 0.55, 0.05], [0.03, 0.65, 0.08], [-0.03, 0.65, 0.08]]
    parents = [*PARENTS[:22], 15, 15, 15]
    for side, wrist in ((1.0, 20), (-1.0, 21)):
        for finger in range(5):
            for k in range(3):
                base = REST_JOINTS[wrist] + [side * (0.08 + 0.03 * k), 0.0, 0.02 * (finger - 2)]
                joints.append(base)
                parents.append(wrist if k == 0 else len(joints) - 2)
    return np.array(joints), np.array(parents)


def make_fake_smpl(seed: int = 0, variant: str = "smpl") -> dict:
    rng = np.random.default_rng(seed)
    if variant == "smpl":
        rest, parents_all, n_vertices, n_shape = REST_JOINTS, PARENTS, 6890, 10
    else:
        (rest, parents_all), n_vertices, n_shape = _smplx_skeleton(), 10475, 400
    n_joints = len(rest)
    # Each vertex lies near the bone from a joint's parent to the joint, and is skinned to both ends.
    child = rng.integers(1, n_joints, size=n_vertices)
    u = rng.uniform(0, 1, size=n_vertices)
    parent = parents_all[child]
    centre = (1 - u)[:, None] * rest[parent] + u[:, None] * rest[child]
    v_template = centre + rng.normal(scale=0.03, size=(n_vertices, 3))
    weights = np.zeros((n_vertices, n_joints))
    weights[np.arange(n_vertices), parent] = 1 - 0.4 * u
    weights[np.arange(n_vertices), child] += 0.4 * u
    # Joint regressor: each joint is the mean of its 10 nearest vertices.
    regressor = np.zeros((n_joints, n_vertices))
    for j in range(n_joints):
        near = np.argsort(np.linalg.norm(v_template - rest[j], axis=1))[:10]
        regressor[j, near] = 0.1
    shapedirs = 0.01 * rng.normal(size=(n_vertices, 3, n_shape))
    shapedirs[:, :, 0] = 0.05 * v_template  # beta0 ~ overall size
    posedirs = 1e-3 * rng.normal(size=(n_vertices, 3, 9 * (n_joints - 1)))
    kintree = np.stack([np.where(parents_all < 0, 4294967295, parents_all), np.arange(n_joints)]).astype(np.int64)
    faces = rng.integers(0, n_vertices, size=(2 * n_vertices, 3)).astype(np.uint32)
    data = {
        "v_template": v_template,
        "shapedirs": shapedirs,
        "posedirs": posedirs,
        "J_regressor": scipy.sparse.csc_matrix(regressor),
        "weights": weights,
        "kintree_table": kintree,
        "f": faces,
    }
    if variant == "smplx":
        data["J_regressor"] = regressor
        data.update(
            hands_componentsl=np.eye(45),
            hands_componentsr=np.eye(45),
            hands_meanl=np.zeros(45),
            hands_meanr=np.zeros(45),
            lmk_faces_idx=rng.integers(0, len(faces), size=51),
            lmk_bary_coords=np.full((51, 3), 1 / 3),
            dynamic_lmk_faces_idx=rng.integers(0, len(faces), size=(79, 17)),
            dynamic_lmk_bary_coords=np.full((79, 17, 3), 1 / 3),
        )
    return data


def write_fake_smpl(folder: Path, gender: str = "neutral", seed: int = 0, variant: str = "smpl") -> Path:
    """Write ``SMPL_{GENDER}.pkl`` (as the official files, pickled) or ``SMPLX_{GENDER}.npz``."""
    folder.mkdir(parents=True, exist_ok=True)
    data = make_fake_smpl(seed, variant)
    if variant == "smplx":
        path = folder / f"SMPLX_{gender.upper()}.npz"
        np.savez(path, **data)
        return path
    path = folder / f"SMPL_{gender.upper()}.pkl"
    with path.open("wb") as f:
        pickle.dump(data, f, protocol=2)
    return path


def write_fake_smplify_gmm(path: Path, dim: int = 69, components: int = 8, seed: int = 0) -> Path:
    """A mixture file in SMPLify's format (a pickled dict of means, covars, weights), with made-up values."""
    rng = np.random.default_rng(seed)
    means = rng.normal(scale=0.05, size=(components, dim))
    covars = np.stack([np.diag(rng.uniform(0.05, 0.2, dim)) for _ in range(components)])
    weights = np.full(components, 1.0 / components)
    with open(path, "wb") as f:
        pickle.dump({"means": means, "covars": covars, "weights": weights}, f, protocol=2)
    return path
