"""The human radiance of 002 (eq. 4-5): Gaussians bound to the body model's mesh.

One Gaussian per mesh triangle. Its centre is the triangle's centroid and its frame the triangle's own
(edge, in-plane perpendicular, normal), both computed from the skinned mesh of each frame, so its world
position comes from linear blend skinning of the motion (pose, shape, translation) alone: the Gaussians
cannot float. Each carries only what 002 gives it: a scale (3,), a rotation relative to its triangle's
frame (quaternion, w x y z) and a colour; opacity is fixed (opaque). The canonical mesh is the body in its
rest pose with the motion's shape.
"""

from dataclasses import dataclass

import torch

from monocap.splat.project import quat_to_matrix


def face_frames(vertices: torch.Tensor, faces: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """vertices (B, V, 3), faces (F, 3) -> centroids (B, F, 3), frames (B, F, 3, 3) (columns: the first edge's
    direction, the in-plane perpendicular, the normal; a rotation) and areas (B, F)."""
    a, b, c = (vertices[:, faces[:, i]] for i in range(3))
    e1, e2 = b - a, c - a
    normal = torch.cross(e1, e2, dim=-1)
    area2 = normal.norm(dim=-1)
    n = normal / area2.clamp_min(1e-12)[..., None]
    u = e1 / e1.norm(dim=-1).clamp_min(1e-12)[..., None]
    v = torch.cross(n, u, dim=-1)
    return (a + b + c) / 3, torch.stack([u, v, n], dim=-1), area2 / 2


def matrix_to_quat(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions (w, x, y, z), w >= 0."""
    from monocap.geometry import matrix_to_quaternion_xyzw

    q = matrix_to_quaternion_xyzw(m)
    q = torch.cat([q[..., 3:], q[..., :3]], dim=-1)
    return q * torch.where(q[..., :1] < 0, -1.0, 1.0)


@dataclass
class HumanGaussians:
    """The learnable appearance of the body's Gaussians, per triangle (F = number of faces).

    log_scales: (F, 3) log standard deviations along the triangle frame's axes (after ``local``).
    local: (F, 4) quaternion (w, x, y, z) of each Gaussian in its triangle's frame (identity at start).
    colors: (F, 3) RGB in [0, 1] (clamped when rendered). opacity: the fixed opacity of every Gaussian.
    """

    log_scales: torch.Tensor
    local: torch.Tensor
    colors: torch.Tensor
    opacity: float = 0.99

    @classmethod
    def on_mesh(cls, canonical: torch.Tensor, faces: torch.Tensor, colors: torch.Tensor | None = None):
        """Initialise on the rest mesh ``canonical`` (V, 3): in-plane scales from the triangle's size (half
        the side of a square of its area, so neighbours overlap), a tenth of that along the normal."""
        _, _, area = face_frames(canonical[None].double(), faces)
        side = area[0].clamp_min(1e-10).sqrt()
        log_s = torch.log(torch.stack([0.6 * side, 0.6 * side, 0.06 * side], dim=-1)).float()
        f = len(faces)
        local = torch.zeros(f, 4)
        local[:, 0] = 1
        colors = torch.full((f, 3), 0.5) if colors is None else colors.float()
        return cls(log_s, local, colors)

    def parameters(self) -> list[torch.Tensor]:
        return [self.log_scales, self.local, self.colors]

    def posed(self, vertices: torch.Tensor, faces: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Means (B, F, 3) and world quaternions (B, F, 4) of the Gaussians on the skinned meshes
        ``vertices`` (B, V, 3)."""
        centroids, frames, _ = face_frames(vertices, faces)
        local = quat_to_matrix(self.local)
        return centroids, matrix_to_quat(frames @ local)
