"""Anny as monocap's embedded body model, with a fitting skeleton and a fast joints-and-keypoints path.

Anny (Apache-2.0, data CC0) has 104 bones, 13,718 vertices and 6 phenotype shape parameters in [0, 1]
(gender, age, muscle, weight, height, proportions; 0.5 is average). Its own frame is Z up, -Y facing; this
module converts to monocap's canonical frame (+Y up, +Z facing, +X left) with the fixed rotation
``ANNY_TO_CANONICAL``.

Fitting skeleton: the 22 joints below, in SMPL's order and with SMPL's names and parents (SMPL's joints 0-21;
Anny has no single "hand" joint). Each fitting joint *drives* one or more Anny bones, whose local-ref deltas
(rotations in world-aligned rest axes, see ``anny.utils.kinematics.forward_kinematic``) are set to the
joint's rotation; every other Anny bone (the twist bones upperarm02/lowerarm02/upperleg02/lowerleg02,
spine05, spine03, neck02-03, pelvis.L/R, shoulder01, the eyes, the fingers and the toe tips) stays at rest.
A joint's *position* is the head of its position bone.

==  ===============  ====================  =========================================
#   joint            position bone         driven bones
==  ===============  ====================  =========================================
0   pelvis           root                  (global orientation, applied outside)
1   left_hip         upperleg01.L          upperleg01.L
2   right_hip        upperleg01.R          upperleg01.R
3   spine1           spine04               spine04
4   left_knee        lowerleg01.L          lowerleg01.L
5   right_knee       lowerleg01.R          lowerleg01.R
6   spine2           spine02               spine02
7   left_ankle       foot.L                foot.L
8   right_ankle      foot.R                foot.R
9   spine3           spine01               spine01
10  left_foot        toe3-1.L              toe1-1.L .. toe5-1.L (the ball of the foot)
11  right_foot       toe3-1.R              toe1-1.R .. toe5-1.R
12  neck             neck01                neck01
13  left_collar      clavicle.L            clavicle.L
14  right_collar     clavicle.R            clavicle.R
15  head             head                  head
16  left_shoulder    upperarm01.L          upperarm01.L
17  right_shoulder   upperarm01.R          upperarm01.R
18  left_elbow       lowerarm01.L          lowerarm01.L
19  right_elbow      lowerarm01.R          lowerarm01.R
20  left_wrist       wrist.L               wrist.L
21  right_wrist      wrist.R               wrist.R
==  ===============  ====================  =========================================

Fast path: Anny's COCO keypoints are a linear regression ``x_k = sum_v w_kv v_v`` of the skinned vertices, and
linear blend skinning is ``v_v = sum_b a_vb T_b [r_v; 1]`` with rest vertices ``r_v`` linear in the blendshape
coefficients. Hence ``x_k = sum_b T_b c_kb`` with ``c_kb = sum_v w_kv a_vb [r_v; 1]`` linear in the
coefficients: precomputed once, it gives the keypoints from the bone transforms alone, exactly (to round-off),
without skinning the mesh. The bone transforms themselves come from a chain over the driven bones only
(``_LeanChain``, 4x faster than Anny's chain over all 104 bones, which stays as the reference).
"""

import copy
import sys
import time
from dataclasses import dataclass

import numpy as np
import roma
import torch

from monocap.body.base import BodyModel, SkinRig
from monocap.errors import BodyModelError
from monocap.geometry import rigid_to_homogeneous
from monocap.layout import COCO23_NAMES
from monocap.paths import cache_dir
from monocap.validate import check_range

#: Rotation taking Anny's frame (X left, Z up, -Y facing) to the canonical frame (X left, Y up, Z facing).
ANNY_TO_CANONICAL = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]], dtype=torch.float64)


@dataclass(frozen=True)
class FittingJoint:
    """One joint of the fitting skeleton: its position bone and the Anny bones its rotation drives."""

    name: str
    parent: int
    position_bone: str
    driven_bones: tuple[str, ...]


def _toes(side: str) -> tuple[str, ...]:
    return tuple(f"toe{i}-1.{side}" for i in range(1, 6))


ANNY_FITTING_SKELETON: tuple[FittingJoint, ...] = (
    FittingJoint("pelvis", -1, "root", ()),
    FittingJoint("left_hip", 0, "upperleg01.L", ("upperleg01.L",)),
    FittingJoint("right_hip", 0, "upperleg01.R", ("upperleg01.R",)),
    FittingJoint("spine1", 0, "spine04", ("spine04",)),
    FittingJoint("left_knee", 1, "lowerleg01.L", ("lowerleg01.L",)),
    FittingJoint("right_knee", 2, "lowerleg01.R", ("lowerleg01.R",)),
    FittingJoint("spine2", 3, "spine02", ("spine02",)),
    FittingJoint("left_ankle", 4, "foot.L", ("foot.L",)),
    FittingJoint("right_ankle", 5, "foot.R", ("foot.R",)),
    FittingJoint("spine3", 6, "spine01", ("spine01",)),
    FittingJoint("left_foot", 7, "toe3-1.L", _toes("L")),
    FittingJoint("right_foot", 8, "toe3-1.R", _toes("R")),
    FittingJoint("neck", 9, "neck01", ("neck01",)),
    FittingJoint("left_collar", 9, "clavicle.L", ("clavicle.L",)),
    FittingJoint("right_collar", 9, "clavicle.R", ("clavicle.R",)),
    FittingJoint("head", 12, "head", ("head",)),
    FittingJoint("left_shoulder", 13, "upperarm01.L", ("upperarm01.L",)),
    FittingJoint("right_shoulder", 14, "upperarm01.R", ("upperarm01.R",)),
    FittingJoint("left_elbow", 16, "lowerarm01.L", ("lowerarm01.L",)),
    FittingJoint("right_elbow", 17, "lowerarm01.R", ("lowerarm01.R",)),
    FittingJoint("left_wrist", 18, "wrist.L", ("wrist.L",)),
    FittingJoint("right_wrist", 19, "wrist.R", ("wrist.R",)),
)


def anny_cache_dir():
    """Where Anny's built model data lives: ``<monocap cache>/anny``."""
    return cache_dir() / "anny"


@dataclass(frozen=True)
class AnnyBuildInfo:
    """What loading Anny cost: seconds, and whether its cache had to be built."""

    seconds: float
    built_cache: bool


def build_anny_model(dtype: torch.dtype = torch.float32):
    """Build (or load from the cache) the raw ``anny.Anny`` model: default rig and topology, the 6 default
    phenotypes, local-ref pose parameterization. The first build takes about a minute and writes ~800 MB.
    Returns ``(model, AnnyBuildInfo)``."""
    from monocap.deps import NativeNotices

    with NativeNotices():  # Warp's native notice that there is no CUDA driver
        import warp

        warp.config.log_level = warp.LOG_ERROR  # keep Warp's start-up banner off the terminal
        import anny
        import anny.paths

    target = anny_cache_dir()
    target.mkdir(parents=True, exist_ok=True)
    anny.paths.set_anny_cache_path(target)
    had_cache = any(target.iterdir())
    if not had_cache:
        print(
            f"building the Anny body-model cache in {target} (once per machine: about a minute, ~800 MB)",
            file=sys.stderr,
            flush=True,
        )
    start = time.perf_counter()
    try:
        with NativeNotices():
            model = anny.Anny(pose_parameterization="local-ref")
    except OSError as err:
        raise BodyModelError(f"cannot build the Anny model in {target}: {err}") from err
    model = model.to(dtype)
    return model, AnnyBuildInfo(seconds=time.perf_counter() - start, built_cache=not had_cache)


def _dense_skin_weights(model) -> torch.Tensor:
    """(V, 104) float64 linear-blend-skinning weights of an Anny model (its sparse per-vertex lists, densified)."""
    n_vert, n_bones = model.template_vertices.shape[0], len(model.bone_labels)
    dense = torch.zeros(n_vert, n_bones, dtype=torch.float64)
    return dense.scatter_add_(1, model.vertex_bone_indices.long(), model.vertex_bone_weights.to(torch.float64))


class AnnyBody(BodyModel):
    """Anny behind the :class:`BodyModel` interface. Shape: (B, 6) phenotypes in [0, 1], 0.5 average."""

    name = "anny"

    def __init__(self, model, dtype: torch.dtype = torch.float32) -> None:
        import anny

        if model.bone_orientation != "cached" or model.rest_orientation_refiner is not None:
            raise BodyModelError("unsupported Anny build: expected cached bone orientations without refiner")
        self._model = model.to(dtype)
        self._dtype = dtype
        self._faces: np.ndarray | None = None
        self.joint_names = tuple(j.name for j in ANNY_FITTING_SKELETON)
        self.joint_parents = tuple(j.parent for j in ANNY_FITTING_SKELETON)
        self.shape_names = tuple(model.phenotype_labels)
        labels = list(model.bone_labels)
        try:
            self._position_bones = torch.tensor([labels.index(j.position_bone) for j in ANNY_FITTING_SKELETON])
            driven = [(labels.index(b), j) for j, fj in enumerate(ANNY_FITTING_SKELETON) for b in fj.driven_bones]
        except ValueError as err:
            raise BodyModelError(f"Anny rig lacks a fitting-skeleton bone: {err}") from err
        self._driven_bones = torch.tensor([b for b, _ in driven])
        # Index into pose[:, 1:], i.e. joint j -> j - 1.
        self._driven_by = torch.tensor([j - 1 for _, j in driven])
        self._c = ANNY_TO_CANONICAL.to(dtype)
        self._chain = (model.kinematic_chain_levels, model.kinematic_chain_indices)
        regressor = anny.KeypointsRegressor.coco(model, labels=list(COCO23_NAMES))
        self._regressor = regressor.regression_weights.to(dtype)  # (K, V)
        bones, const, blend, wsum = self._keypoint_bone_terms(model, regressor.regression_weights)
        self._kp_bones = bones
        self._kp_const, self._kp_wsum = const.to(dtype), wsum.to(dtype)
        # (S, K * N * 3), shape-major: the offsets are one (Bs, S) @ (S, K N 3) product; the (K, N, S, 3) layout
        # made einsum copy the whole table (S K N 3 values) on every forward and every backward
        self._kp_blend = blend.permute(2, 0, 1, 3).reshape(blend.shape[2], -1).to(dtype).contiguous()
        self._lean = _LeanChain(model, self._driven_bones, self._driven_by, self._position_bones, bones, dtype)

    # ------------------------------------------------------------------ model data
    @staticmethod
    def _keypoint_bone_terms(model, regression: torch.Tensor):
        """Precompute, in float64, ``c_kb = c0_kb + sum_s coeff_s c_kbs`` and ``w_kb = sum_v w_kv a_vb``
        for the bones that influence some keypoint. Returns (bones (N,), c0 (K,N,3), c (K,N,S,3), w (K,N))."""
        reg = regression.to(torch.float64)
        n_bones = len(model.bone_labels)
        dense = _dense_skin_weights(model)
        template = model.template_vertices.to(torch.float64)
        blend = model.blendshapes.to(torch.float64)  # (S, V, 3)
        n_shapes = blend.shape[0]
        k = reg.shape[0]
        const = torch.zeros(k, n_bones, 3, dtype=torch.float64)
        lin = torch.zeros(k, n_bones, n_shapes, 3, dtype=torch.float64)
        wsum = torch.zeros(k, n_bones, dtype=torch.float64)
        for i in range(k):
            nz = torch.nonzero(reg[i]).squeeze(1)
            p = reg[i, nz, None] * dense[nz]  # (n, bones)
            wsum[i] = p.sum(0)
            const[i] = p.T @ template[nz]
            lin[i] = (p.T @ blend[:, nz].permute(1, 0, 2).reshape(len(nz), -1)).reshape(n_bones, n_shapes, 3)
        used = torch.nonzero(wsum.abs().sum(0) > 0).squeeze(1)
        return used, const[:, used], lin[:, used], wsum[:, used]

    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int64, a copy of the triangles built once: Anny splits its quads on every call (55 ms)."""
        if self._faces is None:
            self._faces = self._model.get_triangular_faces().cpu().numpy().astype(np.int64)
        return self._faces.copy()

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    @property
    def num_vertices(self) -> int:
        return int(self._model.template_vertices.shape[0])

    def to(self, dtype: torch.dtype) -> "AnnyBody":
        """A copy of this model in another floating dtype (e.g. float64 for gradcheck)."""
        return AnnyBody(copy.deepcopy(self._model), dtype)

    def vertex_bone_labels(self) -> np.ndarray:
        """(V,) name of the Anny bone with the largest skinning weight at each vertex (for body regions)."""
        m = self._model
        best = m.vertex_bone_indices[torch.arange(self.num_vertices), m.vertex_bone_weights.argmax(dim=1)]
        return np.asarray(m.bone_labels, dtype=object)[best.cpu().numpy()]

    has_skin_rig = True

    def skin_rig(self, shape: np.ndarray) -> SkinRig:
        """A linear-blend-skinning rig over the fitting joints that reproduces this model's mesh exactly.

        Each Anny bone's skinning weight goes to the node that moves it: the nearest driven bone among the bone
        and its ancestors (the root bone: the pelvis). A driven bone is its fitting joint's node when it is the
        joint's position bone; otherwise (the toes of a foot, each turning about its own head) it gets a node of
        its own, a child of the joint's parent, turned by the joint's rotation. Non-driven bones stay at rest
        relative to their driving bone, so skinning with these nodes' rigid transforms is exact.
        """
        m = self._model
        labels = list(m.bone_labels)
        bone_parents = [int(p) for p in m.bone_parents]
        names, parents, source = list(self.joint_names), list(self.joint_parents), list(range(self.num_joints))
        owner = {}
        for j, fj in enumerate(ANNY_FITTING_SKELETON):
            for b in fj.driven_bones:
                if b == fj.position_bone:
                    owner[labels.index(b)] = j
                else:
                    owner[labels.index(b)] = len(names)
                    names.append(f"{fj.name}_{b}")
                    parents.append(fj.parent)
                    source.append(j)
        bone_node = np.zeros(len(labels), dtype=np.int64)
        for b in range(len(labels)):
            a = b
            while a >= 0 and a not in owner:
                a = bone_parents[a]
            bone_node[b] = owner.get(a, 0)
        from anny.utils.kinematics import forward_kinematic

        with torch.no_grad():
            coeffs = self.blendshape_coefficients(torch.as_tensor(shape[None], dtype=self._dtype))
            delta = self._delta_transforms(torch.eye(3, dtype=self._dtype).repeat(1, self.num_joints - 1, 1, 1))
            _, bone_poses = forward_kinematic(
                self._chain, self._rest_bone_poses(coeffs), delta, "local-ref", m.reference_bone_orientations
            )
            heads = (bone_poses[0, :, :3, 3] @ self._c.T).double().numpy()
        rest = np.zeros((len(names), 3))
        for b, node in owner.items():
            rest[node] = heads[b] - heads[0]
        rest[0] = 0.0
        dense = _dense_skin_weights(m).numpy()
        weights = np.zeros((self.num_vertices, len(names)))
        for node in range(len(names)):
            weights[:, node] = dense[:, bone_node == node].sum(axis=1)
        return SkinRig(tuple(names), tuple(parents), rest, np.array(source), weights)

    def neutral_shape(self, batch: int = 1) -> torch.Tensor:
        return torch.full((batch, self.shape_dim), 0.5, dtype=self._dtype)

    def check_shape_values(self, shape: torch.Tensor) -> None:
        check_range("shape (Anny phenotypes)", shape, 0.0, 1.0)

    def shape_from_free(self, free: torch.Tensor) -> torch.Tensor:
        """Phenotypes in (0, 1) from unconstrained values: the logistic function (0 -> the average, 0.5)."""
        return torch.sigmoid(free)

    def free_from_shape(self, shape: np.ndarray) -> np.ndarray:
        """The logit of phenotypes clipped to [1e-6, 1 - 1e-6] (one saturated in float32 would give an
        infinite logit)."""
        p = np.clip(np.asarray(shape, dtype=np.float64), 1e-6, 1 - 1e-6)
        return np.log(p / (1 - p))

    # ------------------------------------------------------------------ forward
    def blendshape_coefficients(self, shape: torch.Tensor) -> torch.Tensor:
        """(B, 6) phenotypes -> (B, S) Anny blendshape coefficients."""
        empty = shape.new_zeros(shape.shape[0], 0)
        return self._model._get_phenotype_blendshape_coefficients(shape, empty, empty)

    def _keypoint_offsets(self, coeffs: torch.Tensor) -> torch.Tensor:
        """(Bs, S) coefficients -> (Bs, K, N, 3) ``c_kb``, each keypoint's term per keypoint bone."""
        return self._kp_const[None] + (coeffs @ self._kp_blend).reshape(-1, *self._kp_const.shape)

    def _rest_bone_poses(self, coeffs: torch.Tensor) -> torch.Tensor:
        """(B, S) coefficients -> (B, 104, 4, 4) rest bone poses, without touching the mesh."""
        m = self._model
        heads = m.template_bone_heads[None] + torch.einsum("bs,snd->bnd", coeffs, m.bone_heads_blendshapes)
        cross = m.bone_template_orientation_matrices[None] + torch.einsum(
            "bs,snij->bnij", coeffs, m.bone_orientation_blendshapes
        )
        poses = rigid_to_homogeneous(roma.special_procrustes(cross), heads)
        if m.root_identity_orientation:
            poses = poses.clone()
            poses[:, 0, :3, :3] = torch.eye(3, dtype=poses.dtype)
        return poses

    def _delta_transforms(self, local_rotmats: torch.Tensor) -> torch.Tensor:
        """(B, J-1, 3, 3) canonical-axes joint rotations -> (B, 104, 4, 4) Anny local-ref deltas."""
        b = local_rotmats.shape[0]
        anny_rot = self._c.T @ local_rotmats @ self._c  # same rotation, in Anny's axes
        delta = torch.eye(4, dtype=self._dtype).repeat(b, len(self._model.bone_labels), 1, 1)
        delta[:, self._driven_bones, :3, :3] = anny_rot[:, self._driven_by]
        return delta

    def _forward_canonical(self, local_rotmats, shape, with_vertices):
        if with_vertices:
            return self._forward_bones(local_rotmats, shape, with_vertices=True)
        return self._forward_lean(local_rotmats, shape)

    def _forward_lean(self, local_rotmats, shape):
        """Joints and keypoints through the driven bones only (``_LeanChain``): the fast path."""
        coeffs = self.blendshape_coefficients(shape)
        rest = self._rest_bone_poses(coeffs)
        from anny.utils.kinematics import forward_kinematic

        identity = torch.eye(4, dtype=self._dtype).expand(rest.shape[0], rest.shape[1], 4, 4)
        _, reference = forward_kinematic(
            self._chain, rest, identity, "local-ref", self._model.reference_bone_orientations
        )
        c = self._keypoint_offsets(coeffs)
        anny_rot = self._c.T @ local_rotmats @ self._c  # (B, J - 1, 3, 3), Anny's axes
        joints, keypoints = self._lean(anny_rot, rest, reference, c, self._kp_wsum)
        return joints @ self._c.T, keypoints @ self._c.T, None

    def _forward_bones(self, local_rotmats, shape, with_vertices):
        """The reference path: Anny's own forward kinematics over all 104 bones (and its mesh, if asked)."""
        from anny.utils.kinematics import forward_kinematic

        batch = local_rotmats.shape[0]
        delta = self._delta_transforms(local_rotmats)
        coeffs = self.blendshape_coefficients(shape)
        if with_vertices:
            out = self._model(pose_parameters=delta, phenotype_kwargs=shape)
            bone_poses, vertices = out["bone_poses"], out["vertices"]
            keypoints = torch.einsum("kv,bvd->bkd", self._regressor, vertices)
        else:
            rest = self._rest_bone_poses(coeffs).expand(batch, -1, -1, -1)
            transforms, bone_poses = forward_kinematic(
                self._chain, rest, delta, "local-ref", self._model.reference_bone_orientations
            )
            c = self._keypoint_offsets(coeffs)
            t = transforms[:, self._kp_bones]
            keypoints = torch.einsum("bnij,bknj->bki", t[..., :3, :3], c.expand(batch, -1, -1, -1))
            keypoints = keypoints + torch.einsum("bni,kn->bki", t[..., :3, 3], self._kp_wsum)
            vertices = None
        joints = bone_poses[:, self._position_bones, :3, 3]
        to_canon = self._c.T  # row vectors: x_canon = C x  <=>  x_canon^T = x^T C^T

        def canon(points):
            return points @ to_canon

        return canon(joints), canon(keypoints), canon(vertices) if vertices is not None else None


class _LeanChain:
    """Forward kinematics over the driven bones alone, exact for Anny's local-ref rig.

    In ``forward_kinematic``'s notation, W_c = W_p K_c with K_c = K0_c E_c: K0_c the bone's rest-relative
    step (shape only) and E_c = [U_c^-1 D_c U_c | 0] its delta rotation about its head. A bone at rest (D = I)
    adds only K0; so, with W~ the poses at rest (every D = I), a driven bone's pose is
    W_c = W_a (W~_a^-1 W~_c) E_c, a its nearest driven ancestor (or the root), and any other bone's is
    W_b = W_n (W~_n^-1 W~_b), n its nearest driven ancestor or itself. The chain then runs over the 29 driven
    bones and the root (depth 7) instead of 104 (the shape-only factors are computed once per shape), and a keypoint,
    ``sum_b T_b c_kb`` with T_b = W_b P_b^-1, groups by node. ``AnnyBody._forward_bones`` is the reference.
    """

    def __init__(self, model, driven, driven_by, position_bones, kp_bones, dtype) -> None:
        parents = [int(p) for p in model.bone_parents]
        driven = [int(b) for b in driven]
        node_of_bone = {0: 0}  # node 0: the root bone, never driven (the global orientation acts outside)
        for i, b in enumerate(driven):
            node_of_bone[b] = i + 1

        def nearest(b):  # the bone itself if it is a node, else its nearest node ancestor
            while b not in node_of_bone:
                b = parents[b]
            return b

        self.bones = torch.tensor([0, *driven])  # node -> bone
        node_parent = [0] + [node_of_bone[nearest(parents[b])] for b in driven]
        depth = [0] * len(self.bones)
        for n in range(1, len(self.bones)):
            chain, m = 0, n
            while m != 0:
                m, chain = node_parent[m], chain + 1
            depth[n] = chain
        self.levels = [
            torch.tensor([n for n in range(1, len(self.bones)) if depth[n] == d]) for d in range(1, max(depth) + 1)
        ]
        self.level_parents = [torch.tensor([node_parent[int(n)] for n in lv]) for lv in self.levels]
        self.node_parent = torch.tensor(node_parent)
        self.driven_by = torch.cat([torch.zeros(1, dtype=torch.long), torch.as_tensor(driven_by) + 1])  # into [I, rot]
        frames = model.reference_bone_orientations[self.bones].to(torch.float64)  # U_c (N, 3, 3)
        # U_c^-1 rather than U_c^T: the stored frames are orthonormal only to float32 round-off, and K0_c E_c
        # must give Anny's U_p^T D_c U_c exactly
        self.frames, self.frames_inv = frames.to(dtype), torch.linalg.inv(frames).to(dtype)
        self.joint_nodes = torch.tensor([node_of_bone[int(b)] for b in position_bones])
        self.kp_bones = torch.as_tensor(kp_bones)
        self.kp_nodes = torch.tensor([node_of_bone[nearest(int(b))] for b in kp_bones])
        self.kp_node_bones = self.bones[self.kp_nodes]
        self.kp_onehot = torch.zeros(len(self.kp_bones), len(self.bones), dtype=dtype)  # keypoint bone -> node
        self.kp_onehot[torch.arange(len(self.kp_bones)), self.kp_nodes] = 1

    def __call__(self, anny_rot, rest, reference, c, wsum):
        """anny_rot (B, J - 1, 3, 3) joint rotations in Anny's axes; rest, reference (Bs, 104, 4, 4) the rest
        poses P and the poses at rest W~; c (Bs, K, N, 3), wsum (K, N) the keypoint terms of the ``kp_bones``.
        Returns joints (B, J, 3) and keypoints (B, K, 3), Anny's frame, root bone at rest."""
        batch = anny_rot.shape[0]
        ref_r, ref_t = reference[..., :3, :3], reference[..., :3, 3]
        # the step from each node's parent node: S_c = W~_a^-1 W~_c
        a = self.bones[self.node_parent]
        # inverses, not transposes: with frames orthonormal only to round-off, neither are the W~
        ref_inv = torch.linalg.inv(ref_r)
        ra_inv = ref_inv[:, a]
        step_r = ra_inv @ ref_r[:, self.bones]
        step_t = (ra_inv @ (ref_t[:, self.bones] - ref_t[:, a])[..., None])[..., 0]
        rot = torch.cat([torch.eye(3, dtype=anny_rot.dtype).expand(batch, 1, 3, 3), anny_rot], 1)[:, self.driven_by]
        e = self.frames_inv @ rot @ self.frames  # (B, N, 3, 3), E_c; the root's is I
        g_r = step_r @ e  # (B, N, 3, 3)
        g_t = step_t.expand(batch, -1, -1)
        w_r = [ref_r[:, :1].expand(batch, -1, -1, -1)]
        w_t = [ref_t[:, :1].expand(batch, -1, -1)]
        index = torch.zeros(len(self.bones), dtype=torch.long)
        for lv, par in zip(self.levels, self.level_parents, strict=True):
            pos = index[par]
            flat_r, flat_t = torch.cat(w_r, 1), torch.cat(w_t, 1)
            pr, pt = flat_r[:, pos], flat_t[:, pos]
            index[lv] = torch.arange(flat_r.shape[1], flat_r.shape[1] + len(lv))
            w_r.append(pr @ g_r[:, lv])
            w_t.append((pr @ g_t[:, lv][..., None])[..., 0] + pt)
        node_r, node_t = torch.cat(w_r, 1)[:, index], torch.cat(w_t, 1)[:, index]  # (B, N, 3, 3), (B, N, 3)
        joints = node_t[:, self.joint_nodes]
        # keypoints: T_b = W_n Q_b with Q_b = W~_n^-1 W~_b P_b^-1, per keypoint bone b of node n
        nb = self.kp_node_bones
        rn_inv = ref_inv[:, nb]
        m_r = rn_inv @ ref_r[:, self.kp_bones]  # W~_n^-1 W~_b
        m_t = (rn_inv @ (ref_t[:, self.kp_bones] - ref_t[:, nb])[..., None])[..., 0]
        p_r, p_t = rest[:, self.kp_bones, :3, :3], rest[:, self.kp_bones, :3, 3]
        q_r = m_r @ p_r.transpose(-1, -2)
        q_t = m_t - (q_r @ p_t[..., None])[..., 0]
        # a_kb = Q_b [c_kb; w_kb] (Bs, K, N, 3), then summed per node through the scatter
        a_vec = torch.einsum("bnij,bknj->bkni", q_r, c) + q_t[:, None] * wsum[None, ..., None]
        v = torch.einsum("bkni,nm->bkmi", a_vec, self.kp_onehot)  # (Bs, K, nodes, 3)
        omega = wsum @ self.kp_onehot  # (K, nodes)
        keypoints = torch.einsum("bmij,bkmj->bki", node_r, v.expand(batch, -1, -1, -1))
        keypoints = keypoints + torch.einsum("bmi,km->bki", node_t, omega)
        return joints, keypoints


def load_anny(dtype: torch.dtype = torch.float32) -> AnnyBody:
    """Build or load Anny (see :func:`build_anny_model`) and wrap it as a :class:`BodyModel`."""
    model, _ = build_anny_model(dtype)
    return AnnyBody(model, dtype)
