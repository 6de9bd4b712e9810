"""Timing of body-model forward passes: batch sizes x (fast path, full mesh) x (no grad, forward+backward)."""

import time
from dataclasses import dataclass

import torch

from monocap.body.base import BodyModel


@dataclass(frozen=True)
class ForwardTiming:
    batch: int
    path: str  # "joints" (fast: joints + keypoints) or "mesh" (skinned vertices too)
    grad: bool  # True: forward + backward of a scalar loss w.r.t. pose and shape
    milliseconds: float  # median over repeats


def time_forward(model: BodyModel, batch: int, with_vertices: bool, grad: bool, repeats: int = 5) -> float:
    """Median milliseconds of one forward (and backward when ``grad``) pass on random poses."""
    gen = torch.Generator().manual_seed(0)
    pose = (0.3 * torch.randn(batch, model.num_joints, 3, generator=gen)).to(model.dtype)
    shape = model.neutral_shape(1)
    times = []
    for _ in range(repeats + 1):
        p = pose.clone().requires_grad_(grad)
        s = shape.clone().requires_grad_(grad)
        start = time.perf_counter()
        with torch.set_grad_enabled(grad):
            out = model(p, s, with_vertices=with_vertices)
            if grad:
                loss = out.keypoints.square().sum() + out.joints.square().sum()
                if out.vertices is not None:
                    loss = loss + out.vertices.square().sum()
                loss.backward()
        times.append(time.perf_counter() - start)
    times = sorted(times[1:])  # the first run warms up
    return 1000.0 * times[len(times) // 2]


def benchmark_body(model: BodyModel, batches: tuple[int, ...] = (1, 256), repeats: int = 5) -> list[ForwardTiming]:
    return [
        ForwardTiming(b, "mesh" if mesh else "joints", grad, time_forward(model, b, mesh, grad, repeats))
        for b in batches
        for mesh in (False, True)
        for grad in (False, True)
    ]
