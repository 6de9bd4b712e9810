"""001's Gaussian avatar (A, C, D.1): canonical human Gaussians, per-Gaussian LBS weights and the time-pose
deformation network.

- **Canonical Gaussians**: ``replicas`` copies of every vertex of the body's rest mesh (zero pose, the fitted
  shape, root at the origin, canonical axes), each moved by Gaussian noise of ``noise`` metres; anisotropic
  (3 scales, a quaternion), opacity 0.9, RGB colour. ``anchors`` are the initial centres: the fixed input of
  the hash grids (001: "fixed Gaussian centers as the input of the hash grid"); ``means`` are learnable.
- **LBS weights**: logits ``log(W_v + 1e-8) + offset`` with ``W_v`` the source vertex's skinning weights over
  the rig's nodes (:meth:`monocap.body.base.BodyModel.skin_rig`) and a learnable offset (zero at start);
  softmax makes them positive and sum to one, equal to the body model's at initialisation.
- **Skinning** (:func:`rig_transforms`, :meth:`Avatar.posed`): node transforms from the pose (rotation vectors,
  the body model's convention) down the rig's hierarchy; each Gaussian's transform is its weighted sum; the
  centre is transformed by it, the rotation by its orthonormalised linear part (Gram-Schmidt of its first two
  columns).
- **Deformation network** (:class:`DeformNet`): two parallel branches, each a hash encoding of the normalised
  anchors (Table 4: 16 levels, 2 features, 2^17 rows, coarsest 4, scale 1.5) and an MLP (width 128, 3 hidden
  layers, ReLU) over [hash features, time encoding, pose encoding]. Time: the normalised time t in [0, 1]
  with sin/cos(2^k pi t), k < 4. Pose (eq. 15): ``(V W) * theta`` with theta the joints' local rotations as
  quaternions (w, x, y, z; the root's global orientation left out, as identity) and V the attention map that
  lets a node see the joints within 4 steps of its own joint in the kinematic tree. The geometric branch
  gives ``d_mu`` (metres) and ``dR`` (a quaternion, normalised); the photometric branch the ambient
  occlusion ``2 sigmoid(.)`` in [0, 2], which multiplies the colour.
"""

import copy
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from monocap.errors import ShapeError
from monocap.geometry import rotvec_to_matrix
from monocap.online.hashgrid import HashEncoding, HashPlan
from monocap.splat.project import quat_to_matrix


@dataclass(frozen=True)
class AvatarConfig:
    """replicas: Gaussians per vertex (001: 5 on EMDB, 3 on NeuMan). noise: their offsets' std (metres).
    opacity: initial. Hash and MLP sizes: 001's Table 4. time_degree: the time encoding's maximum degree.
    neighbours: the attention map's reach in the kinematic tree (joints)."""

    replicas: int = 3
    noise: float = 0.004
    opacity: float = 0.9
    levels: int = 16
    features: int = 2
    log2_table: int = 17
    base_resolution: int = 4
    level_scale: float = 1.5
    width: int = 128
    hidden: int = 3
    time_degree: int = 4
    neighbours: int = 4
    seed: int = 0


@dataclass(frozen=True)
class Rig:
    """A body model's skinning rig as tensors. parents (N,) ints, topologically ordered; rest (N, 3) node
    positions; source (N,) the pose joint that turns each node; weights (V, N); canonical (V, 3) the rest
    mesh; faces (F, 3); joint_parents (J,) the pose joints' tree."""

    parents: tuple[int, ...]
    rest: torch.Tensor
    source: torch.Tensor
    weights: torch.Tensor
    canonical: torch.Tensor
    faces: np.ndarray
    joint_parents: tuple[int, ...]

    @classmethod
    def from_model(cls, model, shape: np.ndarray) -> "Rig":
        """The rig of ``model`` (a :class:`~monocap.body.base.BodyModel` with a skinning rig) for ``shape``."""
        rig = model.skin_rig(np.asarray(shape, dtype=np.float64))
        if any(p >= n for n, p in enumerate(rig.parents)):
            raise ShapeError("skinning rig: nodes must come after their parents")
        with torch.no_grad():
            rest = model(model.zero_pose(1), torch.as_tensor(np.asarray(shape)[None], dtype=model.dtype),
                         with_vertices=True).vertices[0]  # fmt: skip
        return cls(tuple(int(p) for p in rig.parents), torch.tensor(rig.rest, dtype=torch.float32),
                   torch.as_tensor(rig.rotation_source, dtype=torch.long),
                   torch.tensor(rig.weights, dtype=torch.float32), rest.float(), np.asarray(model.faces),
                   tuple(int(p) for p in model.joint_parents))  # fmt: skip


def rig_transforms(rig: Rig, pose: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """pose (B, J, 3) rotation vectors, translation (B, 3) root positions -> (B, N, 3, 4) skinning transforms
    ``G_n [I | -rest_n]`` (a rest-pose point near node n maps to its posed place)."""
    rest = rig.rest.to(pose.dtype)
    rot = rotvec_to_matrix(pose)[:, rig.source]  # (B, N, 3, 3): node n turns by its source joint
    rot = torch.cat([rotvec_to_matrix(pose[:, :1]), rot[:, 1:]], dim=1)
    b = pose.shape[0]
    g_rot, g_pos = [], []
    for n, p in enumerate(rig.parents):
        if p < 0:
            g_rot.append(rot[:, n])
            g_pos.append(translation.expand(b, 3))  # the root node sits at the origin at rest
        else:
            g_rot.append(g_rot[p] @ rot[:, n])
            g_pos.append(g_pos[p] + torch.einsum("bij,j->bi", g_rot[p], rest[n] - rest[p]))
    g_rot = torch.stack(g_rot, 1)
    g_pos = torch.stack(g_pos, 1)
    offset = g_pos - torch.einsum("bnij,nj->bni", g_rot, rest)
    return torch.cat([g_rot, offset[..., None]], dim=-1).reshape(b, len(rig.parents), 3, 4)


def orthonormalise(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) near-rotations -> rotations by Gram-Schmidt of the first two columns (differentiable)."""
    a, b = m[..., 0], m[..., 1]
    x = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    b = b - (x * b).sum(-1, keepdim=True) * x
    y = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.stack([x, y, torch.cross(x, y, dim=-1)], dim=-1)


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of (..., 4) quaternions (w, x, y, z)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    return torch.stack([w, x, y, z], dim=-1)


def rotvec_to_quat(rotvec: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vectors -> (..., 4) quaternions (w, x, y, z)."""
    angle = rotvec.norm(dim=-1, keepdim=True)
    half = 0.5 * angle
    scale = torch.where(angle > 1e-8, torch.sin(half) / angle.clamp_min(1e-8), 0.5 - angle**2 / 48)
    return torch.cat([torch.cos(half), rotvec * scale], dim=-1)


def attention_map(joint_parents: tuple[int, ...], source: torch.Tensor, reach: int) -> torch.Tensor:
    """(N, J) 1 where pose joint j lies within ``reach`` steps of node n's source joint in the tree."""
    j = len(joint_parents)
    adj = [[k] for k in range(j)]
    for k, p in enumerate(joint_parents):
        if p >= 0:
            adj[k].append(p)
            adj[p].append(k)
    near = torch.zeros(j, j)
    for start in range(j):
        frontier, seen = {start}, {start}
        for _ in range(reach):
            frontier = {m for k in frontier for m in adj[k]} - seen
            seen |= frontier
        near[start, sorted(seen)] = 1
    return near[source]


def time_encoding(t: torch.Tensor, degree: int) -> torch.Tensor:
    """(B,) normalised times -> (B, 1 + 2 degree): t, sin(2^k pi t), cos(2^k pi t)."""
    freqs = (2.0 ** torch.arange(degree, dtype=t.dtype)) * math.pi
    ang = t[:, None] * freqs
    return torch.cat([t[:, None], torch.sin(ang), torch.cos(ang)], dim=-1)


def _mlp(inputs: int, width: int, hidden: int, outputs: int) -> nn.Sequential:
    layers, n = [], inputs
    for _ in range(hidden):
        layers += [nn.Linear(n, width), nn.ReLU()]
        n = width
    layers.append(nn.Linear(n, outputs))
    return nn.Sequential(*layers)


@dataclass
class Deformation:
    """The network's outputs for G Gaussians: d_mu (G, 3) metres, d_rot (G, 4) unit quaternions, ao (G,)."""

    d_mu: torch.Tensor
    d_rot: torch.Tensor
    ao: torch.Tensor


class DeformNet(nn.Module):
    """001's time-pose deformation and ambient-occlusion network (see the module docstring)."""

    def __init__(self, num_joints: int, config: AvatarConfig | None = None) -> None:
        super().__init__()
        c = config or AvatarConfig()
        self.config = c
        self.num_joints = num_joints
        hash_args = dict(levels=c.levels, features=c.features, log2_table=c.log2_table, base=c.base_resolution,
                         scale=c.level_scale)  # fmt: skip
        self.hash_geo = HashEncoding(**hash_args, seed=c.seed)
        self.hash_app = HashEncoding(**hash_args, seed=c.seed + 1)
        inputs = self.hash_geo.out_dim + 1 + 2 * c.time_degree + 4 * num_joints
        torch.manual_seed(c.seed)
        self.mlp_geo = _mlp(inputs, c.width, c.hidden, 7)
        self.mlp_app = _mlp(inputs, c.width, c.hidden, 1)

    def encode_pose(self, pose: torch.Tensor, attention: torch.Tensor) -> torch.Tensor:
        """pose (J, 3) rotation vectors, attention (G, J) = V W -> (G, 4 J) eq. 15's (V W) * theta."""
        quats = rotvec_to_quat(pose)
        quats = torch.cat([torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=quats.dtype), quats[1:]], dim=0)
        return (attention[:, :, None] * quats[None]).reshape(len(attention), -1)

    def forward(self, plans: tuple[HashPlan, HashPlan], time: float, pose: torch.Tensor,
                attention: torch.Tensor, use_pose: bool = True, use_time: bool = True) -> Deformation:  # fmt: skip
        """plans: the two hash grids' plans of the normalised anchors; time in [0, 1]; pose (J, 3);
        attention (G, J). ``use_pose`` / ``use_time`` False zero that input (the ablations)."""
        feats = (self.hash_geo.encode(plans[0]), self.hash_app.encode(plans[1]))
        return self.heads(feats, time, pose, attention, use_pose, use_time)

    def heads(self, feats: tuple[torch.Tensor, torch.Tensor], time: float, pose: torch.Tensor,
              attention: torch.Tensor, use_pose: bool = True, use_time: bool = True) -> Deformation:  # fmt: skip
        """The MLPs on given hash features (G, levels * features) of both branches."""
        g = attention.shape[0]
        te = time_encoding(torch.tensor([float(time)]), self.config.time_degree).expand(g, -1)
        pe = self.encode_pose(pose.float(), attention)
        if not use_time:
            te = torch.zeros_like(te)
        if not use_pose:
            pe = torch.zeros_like(pe)
        geo = self.mlp_geo(torch.cat([feats[0], te, pe], dim=-1))
        app = self.mlp_app(torch.cat([feats[1], te, pe], dim=-1))
        d_rot = geo[:, 3:] + torch.tensor([1.0, 0.0, 0.0, 0.0])
        return Deformation(geo[:, :3], d_rot / d_rot.norm(dim=-1, keepdim=True).clamp_min(1e-8),
                           2 * torch.sigmoid(app[:, 0]))  # fmt: skip


def save_avatar_net(net: DeformNet, path) -> None:
    """Write the deformation network (its config, joint count and weights) to ``path`` (``avatar_net.pt``)."""
    from dataclasses import asdict

    torch.save({"config": asdict(net.config), "num_joints": net.num_joints, "state": net.state_dict()}, path)


def load_avatar_net(path) -> DeformNet:
    """The :class:`DeformNet` saved by :func:`save_avatar_net` (``avatar_net.pt``)."""
    data = torch.load(path, map_location="cpu", weights_only=True)
    net = DeformNet(int(data["num_joints"]), AvatarConfig(**data["config"]))
    net.load_state_dict(data["state"])
    return net


@dataclass
class Posed:
    """One frame's avatar Gaussians in the world: means (G, 3), rotations (G, 3, 3), scales (G, 3),
    opacities (G,), colors (G, 3)."""

    means: torch.Tensor
    rotations: torch.Tensor
    scales: torch.Tensor
    opacities: torch.Tensor
    colors: torch.Tensor


class Avatar(nn.Module):
    """The canonical human Gaussians with their LBS weights and the deformation network."""

    def __init__(self, rig: Rig, config: AvatarConfig | None = None, colors: torch.Tensor | None = None) -> None:
        super().__init__()
        c = config or AvatarConfig()
        self.config, self.rig = c, rig
        g = torch.Generator().manual_seed(c.seed)
        v = len(rig.canonical)
        vertex = torch.arange(v).repeat(c.replicas)
        anchors = rig.canonical[vertex] + torch.randn(len(vertex), 3, generator=g) * c.noise
        self.register_buffer("vertex", vertex, persistent=False)
        self.register_buffer("anchors", anchors, persistent=False)
        edge = _mean_edge(rig.canonical, rig.faces)
        self.means = nn.Parameter(anchors.clone())
        self.log_scales = nn.Parameter(torch.full((len(vertex), 3), math.log(0.5 * edge)))
        quats = torch.zeros(len(vertex), 4)
        quats[:, 0] = 1
        self.quats = nn.Parameter(quats)
        self.opacity_logits = nn.Parameter(torch.full((len(vertex),), math.log(c.opacity / (1 - c.opacity))))
        col = torch.full((len(vertex), 3), 0.5) if colors is None else colors[vertex].float()
        self.colors = nn.Parameter(col.clamp(0.02, 0.98))
        self.register_buffer("base_logits", torch.log(rig.weights[vertex] + 1e-8), persistent=False)
        self.lbs_offset = nn.Parameter(torch.zeros_like(self.base_logits))
        self.net = DeformNet(len(rig.joint_parents), c)
        lo, hi = rig.canonical.min(0).values, rig.canonical.max(0).values
        pad = 0.05 * (hi - lo)
        self._box = (lo - pad, hi + pad)
        self._plans: tuple[HashPlan, HashPlan] | None = None
        self.register_buffer("joint_near", attention_map(rig.joint_parents, rig.source, c.neighbours),
                             persistent=False)  # fmt: skip

    def __len__(self) -> int:
        return len(self.means)

    def __getstate__(self) -> dict:
        """Pickled (the mapping process's map) without the hash plans: rebuilt on first use."""
        state = self.__dict__.copy()
        state["_plans"] = None
        return state

    def snapshot(self) -> "Avatar":
        """A frozen copy (no gradients) sharing the hash plans: what the tracking thread reads while the mapping
        thread goes on optimising this one."""
        plans, self._plans = self._plans, None
        try:
            twin = copy.deepcopy(self)
        finally:
            self._plans = plans
        twin._plans = plans
        twin.requires_grad_(False)
        return twin

    def densify(self, clone: torch.Tensor, split: torch.Tensor, seed: int = 0) -> None:
        """3DGS's densification on the avatar (001 D.3: in the final refinement only): every Gaussian where
        ``clone`` (G,) is True gets a copy; every one where ``split`` is True is replaced by two, drawn from it
        (offsets ~ N(0, its scales) in its frame, scales / 1.6). A new Gaussian keeps its parent's vertex,
        LBS logits and colour; its anchor (the hash grid's input) moves with its centre. The hash plans are
        rebuilt; optimisers over the old parameters must be rebuilt by the caller."""
        g = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            keep = ~split
            rot = quat_to_matrix(self.quats[split])
            scales = self.log_scales[split].exp()
            offsets = [torch.einsum("gij,gj->gi", rot, torch.randn(len(rot), 3, generator=g) * scales)
                       for _ in range(2)]  # fmt: skip

            def grown(x: torch.Tensor, shift=None, kid=None) -> torch.Tensor:
                parts = [x[keep], x[clone & keep]]
                for k in range(2):
                    v = x[split]
                    if shift is not None:
                        v = v + offsets[k]
                    if kid is not None:
                        v = kid(v)
                    parts.append(v)
                return torch.cat(parts)

            self.means = nn.Parameter(grown(self.means, shift=True))
            self.log_scales = nn.Parameter(grown(self.log_scales, kid=lambda v: v - math.log(1.6)))
            self.quats = nn.Parameter(grown(self.quats))
            self.opacity_logits = nn.Parameter(grown(self.opacity_logits))
            self.colors = nn.Parameter(grown(self.colors))
            self.lbs_offset = nn.Parameter(grown(self.lbs_offset))
            self.vertex = grown(self.vertex)
            self.base_logits = grown(self.base_logits)
            self.anchors = grown(self.anchors, shift=True)
        self._plans = None

    def lbs_weights(self) -> torch.Tensor:
        """(G, N) the Gaussians' skinning weights over the rig's nodes (softmax of base + offset)."""
        return torch.softmax(self.base_logits + self.lbs_offset, dim=-1)

    def normalised_anchors(self) -> torch.Tensor:
        lo, hi = self._box
        return (self.anchors - lo) / (hi - lo)

    def plans(self) -> tuple[HashPlan, HashPlan]:
        if self._plans is None:
            x = self.normalised_anchors()
            self._plans = (self.net.hash_geo.plan(x), self.net.hash_app.plan(x))
        return self._plans

    def deformation(self, time: float, pose: torch.Tensor, use_pose: bool = True, use_time: bool = True):
        """:class:`Deformation` at normalised ``time`` and ``pose`` (J, 3)."""
        attention = self.lbs_weights() @ self.joint_near
        return self.net(self.plans(), time, pose, attention, use_pose, use_time)

    def canonical_state(self, deform: Deformation | None):
        """Canonical centres (G, 3), rotations (G, 4) and colour factor (G,) after the deformation."""
        q = self.quats / self.quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        if deform is None:
            return self.means, q, torch.ones(len(self.means))
        return self.means + deform.d_mu, quat_multiply(q, deform.d_rot), deform.ao

    def state(self, deform: Deformation | None = None) -> "AvatarState":
        """The canonical Gaussians after the deformation, with their LBS weights (what posing needs)."""
        mu, q, ao = self.canonical_state(deform)
        colors = (self.colors.clamp(0, 1) * ao[:, None]).clamp(0, 1)
        return AvatarState(mu, q, self.lbs_weights(), self.log_scales.exp(), torch.sigmoid(self.opacity_logits),
                           colors)  # fmt: skip

    def posed(self, pose: torch.Tensor, translation: torch.Tensor, deform: Deformation | None = None) -> Posed:
        """The Gaussians posed by ``pose`` (J, 3) and root ``translation`` (3,) (world frame)."""
        return pose_state(self.rig, self.state(deform), pose, translation)


@dataclass
class AvatarState:
    """Canonical centres (G, 3), rotations (G, 4), LBS weights (G, N), scales (G, 3), opacities (G,) and
    colours (G, 3) of the avatar at one time and pose (tracking holds it fixed while the pose moves)."""

    means: torch.Tensor
    quats: torch.Tensor
    weights: torch.Tensor
    scales: torch.Tensor
    opacities: torch.Tensor
    colors: torch.Tensor

    def detached(self) -> "AvatarState":
        return AvatarState(*(x.detach() for x in (self.means, self.quats, self.weights, self.scales,
                                                   self.opacities, self.colors)))  # fmt: skip


def pose_state(rig: Rig, state: AvatarState, pose: torch.Tensor, translation: torch.Tensor) -> Posed:
    """Skin ``state`` by ``pose`` (J, 3) and root ``translation`` (3,) (see the module docstring)."""
    a = rig_transforms(rig, pose[None].float(), translation[None].float())[0]  # (N, 3, 4)
    t = (state.weights @ a.reshape(len(a), 12)).reshape(-1, 3, 4)
    means = torch.einsum("gij,gj->gi", t[..., :3], state.means) + t[..., 3]
    rotations = orthonormalise(t[..., :3]) @ quat_to_matrix(state.quats)
    return Posed(means, rotations, state.scales, state.opacities, state.colors)


def _mean_edge(vertices: torch.Tensor, faces: np.ndarray) -> float:
    f = torch.as_tensor(faces, dtype=torch.long)
    e = vertices[f[:, [1, 2, 0]]] - vertices[f]
    return float(e.norm(dim=-1).mean())
