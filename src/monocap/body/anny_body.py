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
import os
import sys
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch

from monocap.body.base import BodyModel, SkinRig
from monocap.errors import BodyModelError
from monocap.geometry import rigid_to_homogeneous, special_procrustes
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


DATA_FORMAT = 2  # bump when AnnyData's contents or their meaning change: the cached file is then rebuilt
PHENOTYPE_FEATURES = ("age", "gender", "muscle", "weight", "height", "proportions", "cupsize", "firmness")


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


@dataclass(frozen=True)
class AnnyData:
    """What :class:`AnnyBody` needs of an ``anny.Anny`` model for joints, keypoints, mesh and rig, as plain
    tensors: built once from the model and cached (``<monocap cache>/anny/monocap_data_v{DATA_FORMAT}.pt``),
    so that a process loads it without importing Anny (nor roma, which imports ``torch._dynamo``, nor Warp:
    together about 1 s). Only the reference paths the tests compare with (``AnnyBody._forward_bones``) load
    Anny itself.

    N = 104 bones, S blendshapes, P phenotype blendshapes, K = 23 keypoints, V vertices; positions in Anny's
    frame (Z up), metres. ``kp_*``: the keypoints' bone terms (module docstring), float64."""

    template_bone_heads: torch.Tensor  # (N, 3)
    bone_heads_blendshapes: torch.Tensor  # (S, N, 3)
    bone_template_orientation_matrices: torch.Tensor  # (N, 3, 3)
    bone_orientation_blendshapes: torch.Tensor  # (S, N, 3, 3)
    reference_bone_orientations: torch.Tensor  # (N, 3, 3)
    chain_indices: torch.Tensor  # (4, N) int64: Anny's kinematic chain (local, order, inverse, parent)
    phenotype_mask: torch.Tensor  # (P, variations)
    phenotype_projection: torch.Tensor | None  # (P, S), None when the blendshapes are not compacted
    anchors: dict  # feature -> (n,) anchor values
    vertex_bone_indices: torch.Tensor  # (V, k) int64
    vertex_bone_weights: torch.Tensor  # (V, k)
    regressor: torch.Tensor  # (K, V) keypoints from vertices
    template_vertices: torch.Tensor  # (V, 3)
    blendshapes: torch.Tensor  # (S, V, 3)
    faces: torch.Tensor  # (F, 3) int64 triangles
    kp_bones: torch.Tensor  # (Nk,) int64
    kp_const: torch.Tensor  # (K, Nk, 3)
    kp_blend: torch.Tensor  # (S, K * Nk * 3)
    kp_wsum: torch.Tensor  # (K, Nk)
    chain_levels: tuple  # ((first, last), ...) per depth level
    bone_labels: tuple
    bone_parents: tuple
    phenotype_labels: tuple
    variations: tuple  # ((feature, (variation, ...)), ...), in the mask's column order
    extrapolate: bool
    root_identity_orientation: bool
    num_vertices: int

    @staticmethod
    def from_model(model) -> "AnnyData":
        """From an ``anny.Anny`` model (its default build, :func:`build_anny_model`)."""
        import anny
        from anny.models.phenotype import PHENOTYPE_VARIATIONS

        if model.bone_orientation != "cached" or model.rest_orientation_refiner is not None:
            raise BodyModelError("unsupported Anny build: expected cached bone orientations without refiner")
        if list(model.facial_action_labels) or list(model.local_change_labels):
            raise BodyModelError("unsupported Anny build: expected no facial actions and no local changes")
        regressor = anny.KeypointsRegressor.coco(model, labels=list(COCO23_NAMES)).regression_weights
        bones, const, blend, wsum = _keypoint_bone_terms(model, regressor)
        projection = model.phenotype_blendshape_projection
        return AnnyData(
            template_bone_heads=model.template_bone_heads.detach().clone(),
            bone_heads_blendshapes=model.bone_heads_blendshapes.detach().clone(),
            bone_template_orientation_matrices=model.bone_template_orientation_matrices.detach().clone(),
            bone_orientation_blendshapes=model.bone_orientation_blendshapes.detach().clone(),
            reference_bone_orientations=model.reference_bone_orientations.detach().clone(),
            chain_indices=model.kinematic_chain_indices.detach().clone(),
            phenotype_mask=model.stacked_phenotype_blend_shapes_mask.detach().clone(),
            phenotype_projection=None if projection is None else projection.detach().clone(),
            anchors={f: model.anchors[f].detach().clone() for f in PHENOTYPE_FEATURES},
            vertex_bone_indices=model.vertex_bone_indices.detach().clone().long(),
            vertex_bone_weights=model.vertex_bone_weights.detach().clone(),
            regressor=regressor.detach().clone(),
            template_vertices=model.template_vertices.detach().clone(),
            blendshapes=model.blendshapes.detach().clone(),
            faces=model.get_triangular_faces().detach().cpu().long(),
            kp_bones=bones,
            kp_const=const,
            # (S, K * N * 3), shape-major: the offsets are one (Bs, S) @ (S, K N 3) product; the (K, N, S, 3)
            # layout made einsum copy the whole table (S K N 3 values) on every forward and every backward
            kp_blend=blend.permute(2, 0, 1, 3).reshape(blend.shape[2], -1).contiguous(),
            kp_wsum=wsum,
            chain_levels=tuple((int(a), int(b)) for a, b in model.kinematic_chain_levels),
            bone_labels=tuple(model.bone_labels),
            bone_parents=tuple(int(b) for b in model.bone_parents),
            phenotype_labels=tuple(model.phenotype_labels),
            variations=tuple((f, tuple(v)) for f, v in PHENOTYPE_VARIATIONS.items()),
            extrapolate=bool(model.extrapolate_phenotypes),
            root_identity_orientation=bool(model.root_identity_orientation),
            num_vertices=int(model.template_vertices.shape[0]),
        )

    def to(self, dtype: torch.dtype) -> "AnnyData":
        """Floating tensors in ``dtype`` (as ``anny.Anny.to``); integer ones, and the float64 keypoint terms'
        precision, kept (they are cast where used)."""

        def cast(x):
            if isinstance(x, torch.Tensor) and x.is_floating_point():
                return x.to(dtype)
            if isinstance(x, dict):
                return {k: cast(v) for k, v in x.items()}
            return x

        keep = {"kp_const", "kp_blend", "kp_wsum"}
        return replace(self, **{f.name: cast(getattr(self, f.name)) for f in fields(self) if f.name not in keep})

    def save(self, path: Path) -> None:
        """Written to a temporary file and renamed: a reader never sees half a file."""
        record = {f.name: getattr(self, f.name) for f in fields(self)}
        record["format"] = DATA_FORMAT
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        torch.save(record, tmp)
        os.replace(tmp, path)

    @staticmethod
    def load(path: Path) -> "AnnyData | None":
        """The cached data, or None when missing, unreadable or of another format."""
        try:
            record = torch.load(path, weights_only=True)
        except Exception:  # a damaged file fails in many ways (struct, pickle, zip, OS): each means rebuild
            return None
        if not isinstance(record, dict) or record.pop("format", None) != DATA_FORMAT:
            return None
        try:
            return AnnyData(**record)
        except TypeError:
            return None


def _mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(..., n, n) @ (..., n, n) as a broadcast sum (the same arithmetic as Anny's chain, so the fast path's
    values match it bit for bit)."""
    return (a[..., :, :, None] * b[..., None, :, :]).sum(-2)


def _apply(r: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations applied to (..., 3) vectors, as a broadcast sum."""
    return (r * v[..., None, :]).sum(-1)


def forward_kinematics_local_ref(data: AnnyData, rest: torch.Tensor, delta: torch.Tensor, product=None):
    """Anny's forward kinematics in its ``local-ref`` parameterization (``anny.utils.kinematics``, the
    reference in the tests): rest poses P_c = [R_c | h_c] (..., N, 4, 4), deltas [D_c | d_c] (..., N, 4, 4) in
    world-aligned axes; U_c the reference orientations. W_c = W_p K_c with
    K_c = [U_p^T D_c U_c | U_p^T (d_c + A_p (h_c - h_p))], A_p = U_p R_p^T (the root's A = I), and
    W_0 = [U_0^T D_0 U_0 | U_0^T d_0]. Returns (T = W P^-1 (skinning transforms), W (posed poses)).

    ``product``: the chain's 4x4 product; by default a broadcast sum, Anny's own arithmetic (the fit's
    reference poses then equal Anny's to the bit); ``torch.matmul`` is 5-10x faster on large batches (the mesh)."""
    local, order, inverse, parent = data.chain_indices
    u = data.reference_bone_orientations
    r, h = rest[..., :3, :3], rest[..., :3, 3]
    d_rot, d_t = delta[..., :3, :3], delta[..., :3, 3]
    eye = torch.eye(3, dtype=r.dtype).expand_as(r[..., :1, :, :])
    a = torch.cat([eye, _mm(u[..., 1:, :, :], r[..., 1:, :, :].transpose(-1, -2))], -3)
    q_offsets = _apply(a[..., parent, :, :], h - h[..., parent, :])
    m = _mm(d_rot, u)
    u_pt = u[..., parent, :, :].transpose(-1, -2)
    k = rigid_to_homogeneous(_mm(u_pt, m), _apply(u_pt, d_t + q_offsets))
    u0_t = u[..., 0, :, :].transpose(-1, -2)
    w0 = rigid_to_homogeneous(_mm(u0_t, m[..., 0, :, :]), _apply(u0_t, d_t[..., 0, :]))
    k = k[..., order, :, :]
    w = [w0[..., None, :, :]]
    product = product if product is not None else _mm
    for first, last in data.chain_levels[1:]:
        w.append(product(w[-1][..., local[first:last], :, :], k[..., first:last, :, :]))
    poses = torch.cat(w, -3)[..., inverse, :, :]
    t_rot = _mm(poses[..., :3, :3], r.transpose(-1, -2))
    return rigid_to_homogeneous(t_rot, poses[..., :3, 3] - _apply(t_rot, h)), poses


def _interpolation_coefficients(value: torch.Tensor, anchors: torch.Tensor, extrapolate: bool) -> torch.Tensor:
    """(B,) values, (n,) increasing anchors -> (B, n) weights of piecewise-linear interpolation between the
    two anchors around each value (clamped to the anchors' range unless ``extrapolate``)."""
    n = len(anchors)
    weights = torch.zeros(len(value), n, dtype=anchors.dtype)
    if not extrapolate:  # torch.where keeps a one-sided gradient at the ends
        value = torch.where(value < anchors[0], anchors[0], value)
        value = torch.where(value > anchors[-1], anchors[-1], value)
    idx = torch.searchsorted(anchors, value.contiguous(), side="left").clamp(1, n - 1)
    lower, upper = anchors[idx - 1], anchors[idx]
    alpha = (value - lower) / (upper - lower)
    rows = torch.arange(len(value))
    weights[rows, idx - 1] = 1.0 - alpha
    weights[rows, idx] = alpha
    return weights


def phenotype_coefficients(data: AnnyData, shape: torch.Tensor) -> torch.Tensor:
    """(B, 6) phenotypes -> (B, S) Anny's blendshape coefficients (MakeHuman's macro targets): each feature's
    interpolation weights over its anchors, each phenotype blendshape the product of the variations it
    combines (``phenotype_mask``), projected on the compact basis. Features not exposed are 0.5; the three
    ancestries, not exposed, weigh 1/3 each. ``anny.Anny._get_phenotype_blendshape_coefficients`` is the
    reference."""
    batch = shape.shape[0]
    labels = data.phenotype_labels

    def value(label: str) -> torch.Tensor:
        return shape[:, labels.index(label)] if label in labels else shape.new_full((batch,), 0.5)

    variations = dict(data.variations)
    weights = {}
    for feature in PHENOTYPE_FEATURES:
        coeffs = _interpolation_coefficients(value(feature), data.anchors[feature], data.extrapolate)
        weights.update({key: coeffs[:, i] for i, key in enumerate(variations[feature])})
    race = torch.stack([value(key) for key in variations["race"]], dim=1)
    race = torch.nan_to_num(race / race.sum(dim=1, keepdim=True), 1 / 3, 1 / 3, 1 / 3)
    weights.update({key: race[:, i] for i, key in enumerate(variations["race"])})
    phens = torch.stack([weights[key] for _, keys in data.variations for key in keys], dim=1)
    mask = data.phenotype_mask[None]
    coeffs = torch.prod(phens[:, None] * mask + (1 - mask), dim=-1)
    return coeffs if data.phenotype_projection is None else coeffs @ data.phenotype_projection


def linear_blend_skinning(vertices: torch.Tensor, weights: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """Rest vertices (B or 1, V, 3), dense skinning weights (V, N), bone transforms (B, N, 4, 4) -> (B, V, 3)
    the skinned vertices ``sum_b w_vb T_b [r_v; 1]``. The transforms are blended per vertex by one
    (V, N) @ (B, N, 12) product (each vertex has at most 9 bones, but a dense product is 10x faster on a CPU
    than gathering them in PyTorch), then applied once. Anny's Warp kernel is the reference. Without a
    gradient, :func:`monocap.body.skinning.skin_from_lists` gathers them in a numba kernel, faster still."""
    batch, n = transforms.shape[0], transforms.shape[1]
    blended = (weights @ transforms[..., :3, :].reshape(batch, n, 12)).unflatten(-1, (3, 4))  # (B, V, 3, 4)
    return (blended[..., :3] @ vertices[..., None])[..., 0] + blended[..., 3]


class AnnyBody(BodyModel):
    """Anny behind the :class:`BodyModel` interface. Shape: (B, 6) phenotypes in [0, 1], 0.5 average."""

    name = "anny"

    def __init__(self, data: AnnyData, dtype: torch.dtype = torch.float32, model=None) -> None:
        """``data`` from :meth:`AnnyData.from_model` (or its cache); ``model``, the ``anny.Anny`` it came from
        if at hand (else it is built when a reference path, ``_forward_bones``, first asks for it)."""
        self._data = data.to(dtype)
        self._anny = model.to(dtype) if model is not None else None
        self._dtype = dtype
        self.joint_names = tuple(j.name for j in ANNY_FITTING_SKELETON)
        self.joint_parents = tuple(j.parent for j in ANNY_FITTING_SKELETON)
        self.shape_names = tuple(data.phenotype_labels)
        labels = list(data.bone_labels)
        try:
            self._position_bones = torch.tensor([labels.index(j.position_bone) for j in ANNY_FITTING_SKELETON])
            driven = [(labels.index(b), j) for j, fj in enumerate(ANNY_FITTING_SKELETON) for b in fj.driven_bones]
        except ValueError as err:
            raise BodyModelError(f"Anny rig lacks a fitting-skeleton bone: {err}") from err
        self._driven_bones = torch.tensor([b for b, _ in driven])
        # Index into pose[:, 1:], i.e. joint j -> j - 1.
        self._driven_by = torch.tensor([j - 1 for _, j in driven])
        self._c = ANNY_TO_CANONICAL.to(dtype)
        self._regressor = self._data.regressor  # (K, V)
        self._kp_bones = data.kp_bones
        self._kp_const, self._kp_wsum = data.kp_const.to(dtype), data.kp_wsum.to(dtype)
        self._kp_blend = data.kp_blend.to(dtype)
        self._skin_weights = None  # (V, N) dense, built on the first mesh
        self._lean = _LeanChain(self._data, self._driven_bones, self._driven_by, self._position_bones,
                                data.kp_bones, dtype)  # fmt: skip

    def _anny_model(self):
        """The ``anny.Anny`` model itself, built (from Anny's cache) on first use: the reference paths need it."""
        if self._anny is None:  # built in float32 as the cached data was, then cast: the two agree
            self._anny = build_anny_model(torch.float32)[0].to(self._dtype)
        return self._anny

    # ------------------------------------------------------------------ model data
    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int64, a copy of the triangles (split from Anny's quads once, in :class:`AnnyData`)."""
        return self._data.faces.numpy().astype(np.int64)

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    @property
    def num_vertices(self) -> int:
        return self._data.num_vertices

    def to(self, dtype: torch.dtype) -> "AnnyBody":
        """A copy of this model in another floating dtype (e.g. float64 for gradcheck)."""
        return AnnyBody(self._data, dtype, copy.deepcopy(self._anny) if self._anny is not None else None)

    def vertex_bone_labels(self) -> np.ndarray:
        """(V,) name of the Anny bone with the largest skinning weight at each vertex (for body regions)."""
        m = self._data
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
        m = self._data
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
        with torch.no_grad():
            coeffs = self.blendshape_coefficients(torch.as_tensor(shape[None], dtype=self._dtype))
            delta = self._delta_transforms(torch.eye(3, dtype=self._dtype).repeat(1, self.num_joints - 1, 1, 1))
            _, bone_poses = forward_kinematics_local_ref(m, self._rest_bone_poses(coeffs), delta)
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
        return phenotype_coefficients(self._data, shape)

    def _keypoint_offsets(self, coeffs: torch.Tensor) -> torch.Tensor:
        """(Bs, S) coefficients -> (Bs, K, N, 3) ``c_kb``, each keypoint's term per keypoint bone."""
        return self._kp_const[None] + (coeffs @ self._kp_blend).reshape(-1, *self._kp_const.shape)

    def _rest_bone_poses(self, coeffs: torch.Tensor) -> torch.Tensor:
        """(B, S) coefficients -> (B, 104, 4, 4) rest bone poses, without touching the mesh."""
        m = self._data
        heads = m.template_bone_heads[None] + torch.einsum("bs,snd->bnd", coeffs, m.bone_heads_blendshapes)
        cross = m.bone_template_orientation_matrices[None] + torch.einsum(
            "bs,snij->bnij", coeffs, m.bone_orientation_blendshapes
        )
        poses = rigid_to_homogeneous(special_procrustes(cross), heads)
        if m.root_identity_orientation:
            poses = poses.clone()
            poses[:, 0, :3, :3] = torch.eye(3, dtype=poses.dtype)
        return poses

    def _delta_transforms(self, local_rotmats: torch.Tensor) -> torch.Tensor:
        """(B, J-1, 3, 3) canonical-axes joint rotations -> (B, 104, 4, 4) Anny local-ref deltas."""
        b = local_rotmats.shape[0]
        anny_rot = self._c.T @ local_rotmats @ self._c  # same rotation, in Anny's axes
        delta = torch.eye(4, dtype=self._dtype).repeat(b, len(self._data.bone_labels), 1, 1)
        delta[:, self._driven_bones, :3, :3] = anny_rot[:, self._driven_by]
        return delta

    def _forward_canonical(self, local_rotmats, shape, with_vertices):
        if with_vertices:
            return self._forward_mesh(local_rotmats, shape)
        return self._forward_lean(local_rotmats, shape)

    def _forward_mesh(self, local_rotmats, shape):
        """Joints, keypoints (regressed from the mesh, as Anny defines them) and the skinned mesh, from the
        cached data: Anny's forward over all 104 bones (``_forward_bones(..., with_vertices=True)`` is the
        reference)."""
        batch = local_rotmats.shape[0]
        coeffs = self.blendshape_coefficients(shape)
        rest = self._rest_bone_poses(coeffs)
        delta = self._delta_transforms(local_rotmats)
        if rest.shape[0] != batch:
            rest = rest.expand(batch, -1, -1, -1)
        transforms, bone_poses = forward_kinematics_local_ref(self._data, rest, delta, product=torch.matmul)
        d = self._data
        rest_vertices = d.template_vertices[None] + torch.einsum("cpd,bc->bpd", d.blendshapes, coeffs)
        if torch.is_grad_enabled() and (transforms.requires_grad or rest_vertices.requires_grad):
            if self._skin_weights is None:
                self._skin_weights = _dense_skin_weights(d).to(self._dtype)
            vertices = linear_blend_skinning(rest_vertices, self._skin_weights, transforms)
        else:  # no gradient asked for: each vertex's own bones (``linear_blend_skinning`` is the reference)
            from monocap.body.skinning import skin_from_lists

            vertices = skin_from_lists(rest_vertices, d.vertex_bone_indices, d.vertex_bone_weights, transforms)
        keypoints = torch.einsum("kv,bvd->bkd", self._regressor, vertices)
        joints = bone_poses[:, self._position_bones, :3, 3]
        return joints @ self._c.T, keypoints @ self._c.T, vertices @ self._c.T

    def _forward_lean(self, local_rotmats, shape):
        """Joints and keypoints through the driven bones only (``_LeanChain``): the fast path."""
        coeffs = self.blendshape_coefficients(shape)
        rest = self._rest_bone_poses(coeffs)
        identity = torch.eye(4, dtype=self._dtype).expand(rest.shape[0], rest.shape[1], 4, 4)
        _, reference = forward_kinematics_local_ref(self._data, rest, identity)
        c = self._keypoint_offsets(coeffs)
        anny_rot = self._c.T @ local_rotmats @ self._c  # (B, J - 1, 3, 3), Anny's axes
        joints, keypoints = self._lean(anny_rot, rest, reference, c, self._kp_wsum)
        return joints @ self._c.T, keypoints @ self._c.T, None

    def _forward_bones(self, local_rotmats, shape, with_vertices):
        """The reference path: Anny's own forward kinematics over all 104 bones (and its mesh, if asked)."""
        from anny.utils.kinematics import forward_kinematic

        chain = (list(self._data.chain_levels), self._data.chain_indices)

        batch = local_rotmats.shape[0]
        delta = self._delta_transforms(local_rotmats)
        coeffs = self.blendshape_coefficients(shape)
        if with_vertices:
            out = self._anny_model()(pose_parameters=delta, phenotype_kwargs=shape)
            bone_poses, vertices = out["bone_poses"], out["vertices"]
            keypoints = torch.einsum("kv,bvd->bkd", self._regressor, vertices)
        else:
            rest = self._rest_bone_poses(coeffs).expand(batch, -1, -1, -1)
            transforms, bone_poses = forward_kinematic(
                chain, rest, delta, "local-ref", self._data.reference_bone_orientations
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
        # sum over nodes m and axes j of node_r[b, m, i, j] v[k, m, j]: one (K, 3M) @ (3M, 3B) product for a
        # shared shape (einsum made it a batched product per frame, a tenth of a fit's evaluation)
        k, m = v.shape[1], v.shape[2]
        if v.shape[0] == 1:
            flat = node_r.permute(1, 3, 0, 2).reshape(m * 3, batch * 3)  # (m, j) x (b, i)
            keypoints = (v[0].reshape(k, m * 3) @ flat).reshape(k, batch, 3).transpose(0, 1)
        else:
            keypoints = v.reshape(batch, k, m * 3) @ node_r.transpose(-1, -2).reshape(batch, m * 3, 3)
        keypoints = keypoints + omega @ node_t
        return joints, keypoints


def anny_data_path() -> Path:
    """The cached :class:`AnnyData`: ``<monocap cache>/anny/monocap_data_v{DATA_FORMAT}.pt``."""
    return anny_cache_dir() / f"monocap_data_v{DATA_FORMAT}.pt"


def cache_anny_data(model) -> AnnyData:
    """:class:`AnnyData` from a built ``anny.Anny`` model, written to :func:`anny_data_path` (older formats'
    files removed); a cache that cannot be written is a warning, not an error."""
    data = AnnyData.from_model(model)
    path = anny_data_path()
    try:
        data.save(path)
        for stale in path.parent.glob("monocap_data_v*.pt"):
            if stale != path:
                stale.unlink(missing_ok=True)
    except OSError as err:
        print(f"warning: could not cache Anny's data in {path}: {err}", file=sys.stderr)
    return data


def load_anny(dtype: torch.dtype = torch.float32) -> AnnyBody:
    """Anny as a :class:`BodyModel`: from the cached :class:`AnnyData` when there is one (the ``anny`` package
    is then not imported), else built (see :func:`build_anny_model`) and cached."""
    data = AnnyData.load(anny_data_path())
    if data is not None:
        return AnnyBody(data, dtype)
    model, _ = build_anny_model(torch.float32)
    return AnnyBody(cache_anny_data(model), dtype, model)
