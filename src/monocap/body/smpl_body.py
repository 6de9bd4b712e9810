"""SMPL and SMPL-X through the ``smplx`` package, for users who supply the licence-restricted model files.

``load_smpl("smpl", path)`` takes ``SMPL_{NEUTRAL,MALE,FEMALE}.pkl``; ``load_smpl("smplx", path)`` takes
``SMPLX_{NEUTRAL,MALE,FEMALE}.npz`` (or ``.pkl``); ``path`` is the file or a folder holding it. A ``.pkl`` must be
chumpy-free (plain numpy/scipy arrays, as ``smplx``'s ``tools/clean_ch.py`` writes them). Keys used:
``v_template`` (V,3), ``shapedirs`` (V,3,>=10), ``posedirs`` (V,3,9(J-1)), ``J_regressor`` (J,V), ``weights``
(V,J), ``kintree_table`` (2,J), ``f`` (F,3), with J = 24 (SMPL) or 55 (SMPL-X).

Posing uses ``smplx.lbs.lbs`` on these arrays (shape and pose blendshapes, linear blend skinning).
Fitting joints: SMPL's 24 for SMPL; the 22 body joints for SMPL-X (jaw, eyes and fingers stay at rest: flat
hands, neutral face, no expression). Shape: the first 10 betas (unbounded, 0 is average).
Keypoints ``coco23``: shoulders, elbows, wrists, hips, knees and ankles are model joints; nose, eyes, ears, toes
and heels are the mesh vertices ``smplx`` uses for them (its ``vertex_ids`` tables).
The SMPL family's canonical frame is already monocap's (+Y up, +Z facing, +X left).
"""

import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from monocap.body.base import BodyModel
from monocap.errors import BodyModelError
from monocap.layout import COCO23_NAMES

SMPL_JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
)
SMPL_PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)

#: coco23 keypoint -> ("joint", index) or ("vertex", smplx vertex-id name).
KEYPOINT_SOURCES: dict[str, tuple[str, int | str]] = {
    "nose": ("vertex", "nose"),
    "left_eye": ("vertex", "leye"),
    "right_eye": ("vertex", "reye"),
    "left_ear": ("vertex", "lear"),
    "right_ear": ("vertex", "rear"),
    "left_shoulder": ("joint", 16),
    "right_shoulder": ("joint", 17),
    "left_elbow": ("joint", 18),
    "right_elbow": ("joint", 19),
    "left_wrist": ("joint", 20),
    "right_wrist": ("joint", 21),
    "left_hip": ("joint", 1),
    "right_hip": ("joint", 2),
    "left_knee": ("joint", 4),
    "right_knee": ("joint", 5),
    "left_ankle": ("joint", 7),
    "right_ankle": ("joint", 8),
    "left_big_toe": ("vertex", "LBigToe"),
    "right_big_toe": ("vertex", "RBigToe"),
    "left_small_toe": ("vertex", "LSmallToe"),
    "right_small_toe": ("vertex", "RSmallToe"),
    "left_heel": ("vertex", "LHeel"),
    "right_heel": ("vertex", "RHeel"),
}

NUM_BETAS = 10
_REQUIRED_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")


@dataclass(frozen=True)
class SmplVariant:
    """What distinguishes the members of the SMPL family for monocap."""

    name: str
    num_joints: int  # joints of the model's kinematic tree
    num_fitting_joints: int  # the first joints, driven by the pose; the rest stay at rest
    vertex_table: str  # key of smplx.vertex_ids.vertex_ids
    file_names: tuple[str, ...]  # in a folder, tried in order; {gender} is NEUTRAL, MALE or FEMALE


VARIANTS = {
    "smpl": SmplVariant("smpl", 24, 24, "smplh", ("SMPL_{gender}.pkl",)),
    "smplx": SmplVariant("smplx", 55, 22, "smplx", ("SMPLX_{gender}.npz", "SMPLX_{gender}.pkl")),
}


def _resolve_model_file(variant: SmplVariant, path: Path, gender: str) -> Path:
    if path.is_dir():
        names = [n.format(gender=gender.upper()) for n in variant.file_names]
        for name in names:
            if (path / name).is_file():
                return path / name
        raise BodyModelError(f"no {' or '.join(names)} in {path}")
    if not path.is_file():
        raise BodyModelError(f"{variant.name} model file not found: {path}")
    return path


def read_smpl_file(path: Path, num_joints: int) -> dict:
    """Read a chumpy-free SMPL-family ``.pkl`` or an ``.npz`` and check its keys and shapes; raises
    :class:`BodyModelError` naming the file."""
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=True) as npz:  # a model file the user chose to load
                data = {k: npz[k] for k in npz.files}
        else:
            with path.open("rb") as f:
                data = pickle.load(f, encoding="latin1")  # a model file the user chose to load
    except ModuleNotFoundError as err:
        raise BodyModelError(
            f"{path} needs module {err.name!r} to unpickle (official SMPL files hold chumpy objects); "
            "convert it with smplx's tools/clean_ch.py first"
        ) from err
    except (pickle.UnpicklingError, EOFError, OSError, ValueError) as err:
        raise BodyModelError(f"cannot read model file {path}: {err}") from err
    if not isinstance(data, dict):
        raise BodyModelError(f"{path}: expected a dict of arrays, got {type(data).__name__}")
    missing = [k for k in _REQUIRED_KEYS if k not in data]
    if missing:
        raise BodyModelError(f"{path}: missing keys {missing}")
    n_vert = np.asarray(data["v_template"]).shape[0]
    checks = {
        "v_template": (n_vert, 3),
        "weights": (n_vert, num_joints),
        "J_regressor": (num_joints, n_vert),
        "kintree_table": (2, num_joints),
        "posedirs": (n_vert, 3, 9 * (num_joints - 1)),
    }
    for key, shape in checks.items():
        if tuple(data[key].shape) != shape:
            raise BodyModelError(f"{path}: {key} has shape {tuple(data[key].shape)}, expected {shape}")
    if data["shapedirs"].shape[:2] != (n_vert, 3) or data["shapedirs"].shape[2] < NUM_BETAS:
        raise BodyModelError(f"{path}: shapedirs has shape {data['shapedirs'].shape}, expected ({n_vert}, 3, >=10)")
    return data


def _dense(array) -> np.ndarray:
    return np.asarray(array.todense() if hasattr(array, "todense") else array, dtype=np.float64)


class SMPLBody(BodyModel):
    """An SMPL-family model behind the :class:`BodyModel` interface. Shape: (B, 10) betas."""

    shape_names = tuple(f"beta{i}" for i in range(NUM_BETAS))

    def __init__(self, data: dict, variant: SmplVariant, dtype: torch.dtype = torch.float32) -> None:
        from smplx.joint_names import JOINT_NAMES
        from smplx.vertex_ids import vertex_ids

        self.name = variant.name
        self._variant = variant
        self._dtype = dtype
        nj, nf = variant.num_joints, variant.num_fitting_joints
        names = SMPL_JOINT_NAMES if variant.name == "smpl" else tuple(JOINT_NAMES[:nj])
        self.joint_names = names[:nf]
        parents = np.asarray(data["kintree_table"][0], dtype=np.int64)
        parents[0] = -1
        self._parents = torch.as_tensor(parents)
        self.joint_parents = tuple(int(p) for p in parents[:nf])

        def tensor(array) -> torch.Tensor:
            return torch.as_tensor(_dense(array), dtype=dtype)

        self._v_template = tensor(data["v_template"])
        self._shapedirs = tensor(np.asarray(data["shapedirs"])[:, :, :NUM_BETAS])
        posedirs = _dense(data["posedirs"])
        self._posedirs = torch.as_tensor(posedirs.reshape(-1, posedirs.shape[-1]).T.copy(), dtype=dtype)
        self._j_regressor = tensor(data["J_regressor"])
        self._weights = tensor(data["weights"])
        self._faces = np.asarray(data["f"], dtype=np.int64)

        table = vertex_ids[variant.vertex_table]
        n_vert = self._v_template.shape[0]
        selected, order = [], torch.empty(len(COCO23_NAMES), dtype=torch.long)
        for k, kp in enumerate(COCO23_NAMES):
            kind, ref = KEYPOINT_SOURCES[kp]
            if kind == "joint":
                order[k] = int(ref)
            else:
                order[k] = nf + len(selected)
                selected.append(table[ref])
        if max(selected) >= n_vert:
            raise BodyModelError(f"{variant.name} mesh has {n_vert} vertices, too few for its keypoint vertex ids")
        self._kp_vertices = torch.tensor(selected)
        self._kp_order = order

    @property
    def faces(self) -> np.ndarray:
        return self._faces

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    def neutral_shape(self, batch: int = 1) -> torch.Tensor:
        return torch.zeros(batch, NUM_BETAS, dtype=self._dtype)

    def _forward_canonical(self, local_rotmats, shape, with_vertices):
        from smplx.lbs import lbs

        batch = local_rotmats.shape[0]
        eye = torch.eye(3, dtype=self._dtype)
        at_rest = self._variant.num_joints - self._variant.num_fitting_joints
        full = torch.cat([eye.expand(batch, 1, 3, 3), local_rotmats, eye.expand(batch, at_rest, 3, 3)], dim=1)
        vertices, joints = lbs(
            shape.expand(batch, -1),
            full,
            self._v_template,
            self._shapedirs,
            self._posedirs,
            self._j_regressor,
            self._parents,
            self._weights,
            pose2rot=False,
        )
        joints = joints[:, : self._variant.num_fitting_joints]
        keypoints = torch.cat([joints, vertices[:, self._kp_vertices]], dim=1)[:, self._kp_order]
        return joints, keypoints, vertices if with_vertices else None


def load_smpl(name: str, path: Path, gender: str = "neutral", dtype: torch.dtype = torch.float32) -> SMPLBody:
    """Load SMPL (``name="smpl"``) or SMPL-X (``"smplx"``) from a user-supplied file or folder."""
    if name not in VARIANTS:
        raise BodyModelError(f"unknown SMPL-family model {name!r}; choose one of {', '.join(VARIANTS)}")
    if gender not in ("neutral", "male", "female"):
        raise BodyModelError(f"gender must be neutral, male or female, got {gender!r}")
    variant = VARIANTS[name]
    return SMPLBody(read_smpl_file(_resolve_model_file(variant, path, gender), variant.num_joints), variant, dtype)
