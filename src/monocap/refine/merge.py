r"""Occlusion-aware gradient merging (002, eq. 8-9).

For each block of motion parameters (a joint's rotation in one frame; the root's block also holds the
frame's translation) there are two gradients: ``g_a`` of the appearance loss L_RGB and ``g_p`` of the prior's
L_ref. Eq. 8 picks the dominant one: ``g_0 = g_a`` where the joint is visible in that frame, else ``g_p``.
Eq. 9 then searches a neighbourhood of ``g_0`` for the step that lowers the larger of the two losses most.

Derivation (CAGrad's, Liu et al. 2021, with the dominant gradient as the centre). To first order a step
``-eta d`` changes loss i by ``-eta g_i . d``, so minimizing the larger loss after the step is

    max_d  min_i g_i . d      subject to  |d - g_0| <= c |g_0|   (the neighbourhood, c > 0).

With min_i g_i . d = min_{w in [0, 1]} g_w . d, g_w = w g_a + (1 - w) g_p, swapping min and max (the problem
is convex in w and concave in d) and maximizing over the ball, for fixed w the best d is
``g_0 + phi g_w / |g_w|`` (phi = c |g_0|), worth ``g_w . g_0 + phi |g_w|``. So w minimizes

    F(w) = g_w . g_0 + phi |g_w|,      a convex function of w on [0, 1].

Write a = g_a - g_p, b = g_p, g_w = b + w a, u = a . g_w = a . b + w |a|^2, and
Delta = |a|^2 |b|^2 - (a . b)^2 >= 0, so that |g_w|^2 = (u^2 + Delta) / |a|^2. F'(w) = a . g_0 +
phi u / |g_w| = 0 gives u |a| / sqrt(u^2 + Delta) = r with r = -(a . g_0) / (phi |a|). For |r| < 1 the
stationary point is u = r sqrt(Delta / (1 - r^2)), w* = (u - a . b) / |a|^2; F being convex, its minimum on
[0, 1] is w* clipped to [0, 1], and an end point when |r| >= 1 (F' of one sign) or a = 0 (g_a = g_p: any w).
The merged gradient is d = g_0 + phi g_w* / |g_w*| (d = g_0 where g_w* = 0: a point of no descent for one
loss, CAGrad's fallback). When the two gradients agree (g_a = g_p = g) d = (1 + c) g.
"""

import torch


def cagrad_pair(g0: torch.Tensor, ga: torch.Tensor, gp: torch.Tensor, c: float = 0.5) -> torch.Tensor:
    """The merged gradients d (N, D) of eq. 9 for N blocks: centres ``g0``, appearance ``ga`` and prior
    ``gp`` gradients, each (N, D); ``c`` the neighbourhood's radius relative to |g0| (see the module docstring)."""
    eps = 1e-20
    a = ga - gp
    b = gp
    aa = (a * a).sum(-1)
    ab = (a * b).sum(-1)
    bb = (b * b).sum(-1)
    phi = c * g0.norm(dim=-1)
    ag0 = (a * g0).sum(-1)
    a_norm = aa.clamp_min(eps).sqrt()
    r = -ag0 / (phi * a_norm).clamp_min(eps)
    delta = (aa * bb - ab * ab).clamp_min(0)
    inside = r.abs() < 1
    u = r * torch.sqrt(delta / (1 - r * r).clamp_min(eps))
    w_star = torch.where(inside, (u - ab) / aa.clamp_min(eps), torch.zeros_like(u))

    def value(w):
        gw = b + w[:, None] * a
        return (gw * g0).sum(-1) + phi * gw.norm(dim=-1)

    zero, one = torch.zeros_like(aa), torch.ones_like(aa)
    end = torch.where(value(zero) <= value(one), zero, one)
    w = torch.where(inside, w_star.clamp(0, 1), end)
    w = torch.where(aa > eps, w, zero)
    gw = b + w[:, None] * a
    gw_norm = gw.norm(dim=-1, keepdim=True)
    step = torch.where(gw_norm > 1e-12, phi[:, None] * gw / gw_norm.clamp_min(1e-30), torch.zeros_like(gw))
    return g0 + step


def merge_gradients(
    ga: torch.Tensor, gp: torch.Tensor, visible: torch.Tensor, c: float = 0.5, merge: bool = True
) -> torch.Tensor:
    """Eq. 8-9 over blocks: ``ga``, ``gp`` (..., D) the two gradients, ``visible`` (...) bool. With
    ``merge`` False (the ablation) the plain sum ga + gp."""
    if not merge:
        return ga + gp
    shape = ga.shape
    a, p = ga.reshape(-1, shape[-1]), gp.reshape(-1, shape[-1])
    g0 = torch.where(visible.reshape(-1, 1), a, p)
    return cagrad_pair(g0, a, p, c).reshape(shape)
