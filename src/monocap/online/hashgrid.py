"""Multiresolution hash encoding (Mueller et al. 2022, instant-ngp), in plain PyTorch for the CPU.

Level ``l`` of ``L`` has resolution ``N_l = floor(base * scale**l)``; a point ``x`` in [0, 1]^3 falls in the
cell of corners ``floor(x N_l) + {0, 1}^3``; each corner's ``F`` features are looked up in the level's table of
``T`` rows and trilinearly interpolated. A corner's row is its dense index ``i + j (N_l + 1) + k (N_l + 1)^2``
when the level's grid, ``(N_l + 1)^3`` corners, fits in the table, else the spatial hash
``(i * 1) xor (j * 2654435761) xor (k * 805459861) mod T`` (instant-ngp's primes; ``T`` a power of two).
Tables start uniform in [-1e-4, 1e-4]. ``hash_encode_reference`` is the slow, per-point, per-corner version
the tests compare this with, forward and backward.
"""

import math
import warnings
from dataclasses import dataclass

import torch
from torch import nn

from monocap.errors import ShapeError, ValueRangeError

PRIMES = (1, 2654435761, 805459861)


def level_resolutions(levels: int, base: int, scale: float) -> list[int]:
    return [math.floor(base * scale**level) for level in range(levels)]


def _corner_rows(cells: torch.Tensor, res: int, table: int) -> torch.Tensor:
    """cells (..., 3) int64 corner coordinates -> (...) int64 table rows (dense or hashed, see module doc)."""
    if (res + 1) ** 3 <= table:
        return cells[..., 0] + cells[..., 1] * (res + 1) + cells[..., 2] * (res + 1) ** 2
    h = (cells[..., 0] * PRIMES[0]) ^ (cells[..., 1] * PRIMES[1]) ^ (cells[..., 2] * PRIMES[2])
    return h & (table - 1)


class HashEncoding(nn.Module):
    """(N, 3) points in [0, 1]^3 -> (N, levels * features) features (level-major: level 0's F, then 1's...).

    Defaults are 001's Table 4: 16 levels, 2 features per level, a table of 2^17 rows, coarsest resolution 4,
    per-level scale 1.5."""

    def __init__(self, levels: int = 16, features: int = 2, log2_table: int = 17, base: int = 4,
                 scale: float = 1.5, seed: int = 0) -> None:  # fmt: skip
        super().__init__()
        if levels < 1 or features < 1 or not 4 <= log2_table <= 24 or base < 1 or scale < 1:
            raise ValueRangeError("hash encoding: levels, features >= 1, log2_table in [4, 24], base >= 1, scale >= 1")
        self.levels, self.features, self.table = levels, features, 2**log2_table
        self.resolutions = level_resolutions(levels, base, scale)
        g = torch.Generator().manual_seed(seed)
        self.embeddings = nn.Parameter((torch.rand(levels, self.table, features, generator=g) * 2 - 1) * 1e-4)
        corners = torch.tensor([[(c >> 0) & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)])
        self.register_buffer("corners", corners, persistent=False)

    @property
    def out_dim(self) -> int:
        return self.levels * self.features

    def _rows_weights(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(L, N, 8) flat rows into ``embeddings.view(-1, F)`` and (L, N, 8) trilinear weights."""
        rows, weights = [], []
        for level, res in enumerate(self.resolutions):
            pos = x.clamp(0.0, 1.0) * res
            cell = torch.floor(pos).clamp(0, res - 1)
            frac = pos - cell
            c = cell.long()[:, None, :] + self.corners[None]  # (N, 8, 3)
            rows.append(_corner_rows(c, res, self.table) + level * self.table)
            w = torch.where(self.corners[None].bool(), frac[:, None, :], 1 - frac[:, None, :])
            weights.append(w.prod(-1))
        return torch.stack(rows), torch.stack(weights)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (N, 3) in [0, 1] (clamped) -> (N, levels * features); differentiable in x and the tables."""
        if x.dim() != 2 or x.shape[1] != 3:
            raise ShapeError(f"hash encoding: points must be (N, 3), got {tuple(x.shape)}")
        rows, weights = self._rows_weights(x)
        table = self.embeddings.reshape(-1, self.features)
        feats = table[rows.reshape(-1)].reshape(*rows.shape, self.features)  # (L, N, 8, F)
        out = (feats * weights[..., None].to(feats.dtype)).sum(2)  # (L, N, F)
        return out.permute(1, 0, 2).reshape(len(x), -1)

    def plan(self, x: torch.Tensor) -> "HashPlan":
        """The encoding of fixed points ``x`` (N, 3) as a sparse matrix over the tables (built once: the
        avatar's canonical centres are fixed), so that :meth:`encode` is one sparse product each way."""
        with torch.no_grad():
            rows, weights = self._rows_weights(x.detach())
        n, levels = len(x), self.levels
        size = (n * levels, levels * self.table)
        cols = rows.permute(1, 0, 2).reshape(-1)  # rows of the output: point-major, then level; 8 corners each
        vals = weights.permute(1, 0, 2).reshape(-1).to(self.embeddings.dtype)
        order = torch.argsort(cols, stable=True)
        crow = torch.zeros(size[1] + 1, dtype=torch.long)
        crow[1:] = torch.cumsum(torch.bincount(cols, minlength=size[1]), 0)
        with warnings.catch_warnings():  # PyTorch's "sparse CSR support is in beta" notice
            warnings.simplefilter("ignore", UserWarning)
            a = torch.sparse_csr_tensor(torch.arange(0, 8 * size[0] + 1, 8), cols, vals, size)
            at = torch.sparse_csr_tensor(crow, order // 8, vals[order], size[::-1])
        return HashPlan(a, at, n)

    def encode(self, plan: "HashPlan") -> torch.Tensor:
        """(N, levels * features) of the planned points; differentiable in the tables (not in the points)."""
        out = _PlannedEncode.apply(self.embeddings.reshape(-1, self.features), plan.matrix, plan.transpose)
        return out.reshape(plan.num_points, -1)


@dataclass(frozen=True)
class HashPlan:
    """A fixed point set's encoding: ``matrix`` (N L, L T) CSR of trilinear weights, its ``transpose``."""

    matrix: torch.Tensor
    transpose: torch.Tensor
    num_points: int


class _PlannedEncode(torch.autograd.Function):
    @staticmethod
    def forward(ctx, table, matrix, transpose):
        ctx.transpose = transpose
        return matrix @ table

    @staticmethod
    def backward(ctx, grad):
        return ctx.transpose @ grad.contiguous(), None, None


def hash_encode_reference(enc: HashEncoding, x: torch.Tensor) -> torch.Tensor:
    """The slow reference: per point, per level, per corner, in Python (for tests on a few points)."""
    out = []
    for p in x.clamp(0.0, 1.0):
        per_level = []
        for level, res in enumerate(enc.resolutions):
            acc = torch.zeros(enc.features, dtype=enc.embeddings.dtype)
            base = [min(max(math.floor(float(p[d].detach()) * res), 0), res - 1) for d in range(3)]
            for dz in (0, 1):
                for dy in (0, 1):
                    for dx in (0, 1):
                        i, j, k = base[0] + dx, base[1] + dy, base[2] + dz
                        if (res + 1) ** 3 <= enc.table:
                            row = i + j * (res + 1) + k * (res + 1) ** 2
                        else:
                            row = ((i * PRIMES[0]) ^ (j * PRIMES[1]) ^ (k * PRIMES[2])) % enc.table
                        w = 1.0
                        for d, (c, corner) in enumerate(((base[0], dx), (base[1], dy), (base[2], dz))):
                            f = p[d] * res - c
                            w = w * (f if corner else 1 - f)
                        acc = acc + w * enc.embeddings[level, row]
            per_level.append(acc)
        out.append(torch.cat(per_level))
    return torch.stack(out)
