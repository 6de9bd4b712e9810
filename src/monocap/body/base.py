"""The body-model interface shared by every backend (Anny, SMPL, SMPL-X).

A body model is stateless: it owns fixed model data and nothing else. ``forward(pose, shape, translation)``
returns fitting joints, the ``coco23`` keypoints and, on request, the skinned vertices.

Pose convention (all backends):
    ``pose[:, 0]`` is the global orientation: the rotation vector taking the body's canonical frame (+Y up,
    +Z facing, +X the person's left) to the output frame, about the root (pelvis) joint.
    ``pose[:, j]`` for ``j >= 1`` is joint ``j``'s rotation relative to its parent, as a rotation vector in the
    canonical axes of the rest pose (SMPL's convention: a joint's accumulated rotation is
    ``G_j = G_parent(j) @ R_j``).
Translation convention: ``translation`` is the position of the root (pelvis) joint in the output frame, for
any shape. (SMPL's own ``transl`` is an offset added to a shape-dependent pelvis; this one is not.)
"""

import abc
from dataclasses import dataclass

import numpy as np
import torch

from monocap.errors import BodyModelError, ShapeError
from monocap.geometry import rotvec_to_matrix
from monocap.layout import COCO23_NAMES
from monocap.validate import check_finite, check_shape


@dataclass(frozen=True)
class BodyOutput:
    """Result of a body-model forward pass; all positions in metres in the output frame.

    joints: (B, J, 3) the fitting joints, ordered as ``model.joint_names``.
    keypoints: (B, 23, 3) the ``coco23`` keypoints, ordered as ``monocap.layout.COCO23_NAMES``.
    vertices: (B, V, 3) the skinned mesh, or None when not requested.
    """

    joints: torch.Tensor
    keypoints: torch.Tensor
    vertices: torch.Tensor | None = None


@dataclass(frozen=True)
class SkinRig:
    """A body model's mesh as linear blend skinning over a node hierarchy (for glTF export).

    names: (N,) node names; the first J are the fitting joints, in order. parents: (N,) parent node, -1 root.
    rest: (N, 3) node positions in the rest pose (zero pose), root at the origin, canonical frame, metres.
    rotation_source: (N,) the fitting joint whose ``pose`` rotation each node takes (its own, for the first J).
    weights: (V, N) skinning weights of the rest mesh's vertices (rows sum to 1).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    rest: np.ndarray
    rotation_source: np.ndarray
    weights: np.ndarray


def posed_vertices(model: "BodyModel", pose: np.ndarray, shape: np.ndarray, translation: np.ndarray, chunk: int = 64):
    """Yield each frame's mesh (V, 3) float64 for pose (T, J, 3), one shape (S,) and translation (T, 3), posing
    ``chunk`` frames at a time (bounded memory on long clips)."""
    shape_t = torch.as_tensor(shape[None], dtype=model.dtype)
    for s in range(0, len(pose), chunk):
        with torch.no_grad():
            out = model(torch.as_tensor(pose[s : s + chunk], dtype=model.dtype), shape_t,
                        torch.as_tensor(translation[s : s + chunk], dtype=model.dtype), with_vertices=True)  # fmt: skip
        yield from out.vertices.double().numpy()


class BodyModel(abc.ABC):
    """A stateless parametric body model. Subclasses implement :meth:`_forward_canonical`."""

    name: str
    #: Fitting-joint names; index 0 is the root (pelvis).
    joint_names: tuple[str, ...]
    #: Parent index of each fitting joint (-1 for the root).
    joint_parents: tuple[int, ...]
    #: Names of the shape parameters (``shape[:, i]``).
    shape_names: tuple[str, ...]
    keypoint_names: tuple[str, ...] = COCO23_NAMES
    #: Whether :meth:`skin_rig` gives the mesh's skinning rig (for a skinned glTF export).
    has_skin_rig: bool = False

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def shape_dim(self) -> int:
        return len(self.shape_names)

    @property
    @abc.abstractmethod
    def faces(self) -> np.ndarray:
        """(F, 3) int triangle indices into the vertices."""

    @property
    @abc.abstractmethod
    def dtype(self) -> torch.dtype:
        """Floating dtype of the model data; inputs are cast to it."""

    def skin_rig(self, shape: np.ndarray) -> SkinRig:
        """The mesh's skinning rig for ``shape`` (S,); backends that can express one override this."""
        raise BodyModelError(f"{self.name}: no skinning rig for export")

    @abc.abstractmethod
    def neutral_shape(self, batch: int = 1) -> torch.Tensor:
        """(batch, S) the model's average shape."""

    def shape_from_free(self, free: torch.Tensor) -> torch.Tensor:
        """(..., S) unconstrained values -> shape parameters. The fitter optimizes the free values, and its
        shape prior is their squared norm, so free zeros are the average shape. The identity here (SMPL's
        betas, whose prior is SMPLify's L2); bounded backends map onto their range."""
        return free

    def free_from_shape(self, shape: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`shape_from_free`, (..., S) -> (..., S)."""
        return np.asarray(shape, dtype=np.float64)

    def check_shape_values(self, shape: torch.Tensor) -> None:  # noqa: B027 - optional hook
        """Backends with bounded shape parameters override this to validate their range."""

    @abc.abstractmethod
    def _forward_canonical(
        self, local_rotmats: torch.Tensor, shape: torch.Tensor, with_vertices: bool
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Pose the body with its root at rest orientation, in the canonical frame.

        local_rotmats: (B, J - 1, 3, 3) joint rotations 1..J-1 (canonical axes). shape: (B or 1, S).
        Returns joints (B, J, 3), keypoints (B, 23, 3), vertices (B, V, 3) or None, with the root joint at
        any position (the caller re-centres on it).
        """

    def forward(
        self,
        pose: torch.Tensor,
        shape: torch.Tensor | None = None,
        translation: torch.Tensor | None = None,
        *,
        with_vertices: bool = False,
    ) -> BodyOutput:
        """Pose the body.

        pose: (B, J, 3) rotation vectors (radians); see the module docstring for the convention.
        shape: (B, S) or (1, S) shape parameters (one row is shared by the batch); None for the neutral shape.
        translation: (B, 3) root-joint position in metres; None for the origin.
        with_vertices: also skin the full mesh (about 10x slower than joints and keypoints alone).
        """
        check_shape("pose", pose, (None, self.num_joints, 3))
        check_finite("pose", pose)
        batch = pose.shape[0]
        if batch == 0:
            raise ShapeError("pose: the batch is empty")
        pose = pose.to(self.dtype)
        if shape is None:
            shape = self.neutral_shape(1)
        check_shape("shape", shape, (None, self.shape_dim))
        if shape.shape[0] not in (1, batch):
            raise ShapeError(f"shape: batch must be 1 or {batch}, got {shape.shape[0]}")
        self.check_shape_values(shape)
        shape = shape.to(self.dtype)
        if translation is None:
            translation = torch.zeros(batch, 3, dtype=self.dtype)
        check_shape("translation", translation, (batch, 3))
        check_finite("translation", translation)
        translation = translation.to(self.dtype)

        rotmats = rotvec_to_matrix(pose)
        joints, keypoints, vertices = self._forward_canonical(rotmats[:, 1:], shape, with_vertices)
        root = joints[:, :1]
        global_rot = rotmats[:, 0]

        def place(points: torch.Tensor) -> torch.Tensor:
            return torch.einsum("bij,bnj->bni", global_rot, points - root) + translation[:, None]

        return BodyOutput(
            joints=place(joints),
            keypoints=place(keypoints),
            vertices=place(vertices) if vertices is not None else None,
        )

    __call__ = forward

    def zero_pose(self, batch: int = 1) -> torch.Tensor:
        """(batch, J, 3) zeros: the rest pose, upright, facing +Z."""
        return torch.zeros(batch, self.num_joints, 3, dtype=self.dtype)
