"""SMPL through the ``smplx`` package, for users who supply the licence-restricted model files.

``load_smpl("smpl", path)`` takes a ``SMPL_{NEUTRAL,MALE,FEMALE}.pkl`` file, or a folder holding one. The file
must be chumpy-free (plain numpy/scipy arrays, as ``smplx``'s ``tools/clean_ch.py`` writes them); keys used:
``v_template`` (V,3), ``shapedirs`` (V,3,>=10), ``posedirs`` (V,3,207), ``J_regressor`` (24,V), ``weights``
(V,24), ``kintree_table`` (2,24), ``f`` (F,3).

Fitting joints: SMPL's 24, under their usual names. Shape: the first 10 betas (unbounded, 0 is average).
Keypoints ``coco23``: shoulders, elbows, wrists, hips, knees and ankles are SMPL joints; nose, eyes, ears, toes
and heels are the mesh vertices ``smplx`` uses for them (its ``vertex_ids['smplh']`` table).
SMPL's canonical frame is already monocap's (+Y up, +Z facing, +X left).
"""

import contextlib
import io
import logging
import pickle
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
SMPL_PARENTS: tuple[int, ...] = (
    -1,
    0,
    0,
    0,
    1,
    2,
    3,
    4,
    5,
    6,
    7,
    8,
    9,
    9,
    9,
    12,
    13,
    14,
    16,
    17,
    18,
    19,
    20,
    21,
)

#: coco23 keypoint -> ("joint", index) or ("vertex", smplx vertex-id name).
SMPL_KEYPOINT_SOURCES: dict[str, tuple[str, int | str]] = {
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

log = logging.getLogger(__name__)
_REQUIRED_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")
NUM_BETAS = 10


def _resolve_model_file(path: Path, gender: str) -> Path:
    if path.is_dir():
        candidate = path / f"SMPL_{gender.upper()}.pkl"
        if not candidate.is_file():
            raise BodyModelError(f"no SMPL_{gender.upper()}.pkl in {path}")
        return candidate
    if not path.is_file():
        raise BodyModelError(f"SMPL model file not found: {path}")
    return path


def read_smpl_file(path: Path) -> dict:
    """Read a chumpy-free SMPL ``.pkl`` and check its keys and shapes; raises :class:`BodyModelError`."""
    try:
        with path.open("rb") as f:
            data = pickle.load(f, encoding="latin1")
    except ModuleNotFoundError as err:
        raise BodyModelError(
            f"{path} needs module {err.name!r} to unpickle (official SMPL files hold chumpy objects); "
            "convert it with smplx's tools/clean_ch.py first"
        ) from err
    except (pickle.UnpicklingError, EOFError, OSError) as err:
        raise BodyModelError(f"cannot read SMPL model file {path}: {err}") from err
    if not isinstance(data, dict):
        raise BodyModelError(f"{path}: expected a dict of arrays, got {type(data).__name__}")
    missing = [k for k in _REQUIRED_KEYS if k not in data]
    if missing:
        raise BodyModelError(f"{path}: missing SMPL keys {missing}")
    n_vert = np.asarray(data["v_template"]).shape[0]
    checks = {
        "v_template": (n_vert, 3),
        "weights": (n_vert, 24),
        "J_regressor": (24, n_vert),
        "kintree_table": (2, 24),
    }
    for key, shape in checks.items():
        if tuple(data[key].shape) != shape:
            raise BodyModelError(f"{path}: {key} has shape {tuple(data[key].shape)}, expected {shape}")
    if data["shapedirs"].shape[:2] != (n_vert, 3) or data["shapedirs"].shape[2] < NUM_BETAS:
        raise BodyModelError(f"{path}: shapedirs has shape {data['shapedirs'].shape}, expected ({n_vert}, 3, >=10)")
    return data


class SMPLBody(BodyModel):
    """SMPL behind the :class:`BodyModel` interface. Shape: (B, 10) betas."""

    joint_names = SMPL_JOINT_NAMES
    joint_parents = SMPL_PARENTS
    shape_names = tuple(f"beta{i}" for i in range(NUM_BETAS))

    def __init__(self, data: dict, name: str = "smpl", dtype: torch.dtype = torch.float32) -> None:
        import smplx
        from smplx.utils import Struct
        from smplx.vertex_ids import vertex_ids

        self.name = name
        self._dtype = dtype
        chatter = io.StringIO()
        with contextlib.redirect_stdout(chatter):  # smplx prints notices on stdout
            self._smpl = smplx.SMPL(model_path="", data_struct=Struct(**data), num_betas=NUM_BETAS, dtype=dtype)
        if chatter.getvalue().strip():
            log.debug("smplx: %s", chatter.getvalue().strip())
        table = vertex_ids["smplh"]
        joint_rows, vertex_rows = [], []
        for k, kp in enumerate(COCO23_NAMES):
            kind, ref = SMPL_KEYPOINT_SOURCES[kp]
            (joint_rows if kind == "joint" else vertex_rows).append((k, ref if kind == "joint" else table[ref]))
        n_vert = self._smpl.v_template.shape[0]
        if max(v for _, v in vertex_rows) >= n_vert:
            raise BodyModelError(f"SMPL mesh has {n_vert} vertices; the keypoint vertex ids need 6890")
        # Keypoints are gathered from concat([joints (24), selected vertices]).
        selected = [v for _, v in vertex_rows]
        order = torch.empty(len(COCO23_NAMES), dtype=torch.long)
        for k, j in joint_rows:
            order[k] = j
        for i, (k, _) in enumerate(vertex_rows):
            order[k] = 24 + i
        self._kp_vertices = torch.tensor(selected)
        self._kp_order = order

    @property
    def faces(self) -> np.ndarray:
        return np.asarray(self._smpl.faces, dtype=np.int64)

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    def neutral_shape(self, batch: int = 1) -> torch.Tensor:
        return torch.zeros(batch, NUM_BETAS, dtype=self._dtype)

    def _forward_canonical(self, local_rotmats, shape, with_vertices):
        from smplx.lbs import lbs

        batch = local_rotmats.shape[0]
        m = self._smpl
        root = torch.eye(3, dtype=self._dtype).expand(batch, 1, 3, 3)
        full = torch.cat([root, local_rotmats], dim=1)
        vertices, joints = lbs(
            shape.expand(batch, -1),
            full,
            m.v_template,
            m.shapedirs,
            m.posedirs,
            m.J_regressor,
            m.parents,
            m.lbs_weights,
            pose2rot=False,
        )
        keypoints = torch.cat([joints, vertices[:, self._kp_vertices]], dim=1)[:, self._kp_order]
        return joints, keypoints, vertices if with_vertices else None


def load_smpl(name: str, path: Path, gender: str = "neutral", dtype: torch.dtype = torch.float32) -> SMPLBody:
    """Load SMPL from a user-supplied file or folder (see the module docstring)."""
    if gender not in ("neutral", "male", "female"):
        raise BodyModelError(f"gender must be neutral, male or female, got {gender!r}")
    return SMPLBody(read_smpl_file(_resolve_model_file(path, gender)), name=name, dtype=dtype)
