"""L-BFGS with a strong-Wolfe line search, over a list of tensors, for the fitter.

The algorithm is the textbook one (Nocedal & Wright, *Numerical Optimization*, 2nd ed.: the two-loop
recursion, Algorithm 7.4; the line search, Algorithms 3.5-3.6, with the cubic step of eq. 3.59), with the
same rules, defaults and arithmetic as ``torch.optim.LBFGS(lr=1, line_search_fn="strong_wolfe")``:
the first step ``min(1, 1 / |g|_1)``, a pair (s, y) kept only when ``y.s > 1e-10``, ``H0 = y.s / y.y``, and
the same stopping tests. Why not that class: constructing any ``torch.optim`` optimizer imports
``torch._dynamo`` (about 0.8 s on this machine, a sixth of a 150-frame ``monocap fit``), which nothing here
uses. ``tests/test_lbfgs.py`` checks that both take the same iterates on test functions.
"""

from collections.abc import Callable
from dataclasses import dataclass

import torch

__all__ = ["LbfgsConfig", "lbfgs_minimize"]


@dataclass(frozen=True)
class LbfgsConfig:
    """lr: the step's scale; max_iter: iterations; max_eval: closure calls (None: 1.25 max_iter);
    tolerance_grad: stop when max |g| is below it; tolerance_change: stop when the step or the loss's change is
    below it; history: (s, y) pairs kept; c1, c2: the Wolfe constants; max_ls: line-search evaluations."""

    lr: float = 1.0
    max_iter: int = 20
    max_eval: int | None = None
    tolerance_grad: float = 1e-7
    tolerance_change: float = 1e-9
    history: int = 100
    c1: float = 1e-4
    c2: float = 0.9
    max_ls: int = 25


def _flat_grad(params: list[torch.Tensor]) -> torch.Tensor:
    return torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1) for p in params])


def _add_step(params: list[torch.Tensor], step, direction: torch.Tensor) -> None:
    offset = 0
    for p in params:
        n = p.numel()
        p.add_(direction[offset : offset + n].view_as(p), alpha=step)
        offset += n


def _cubic_min(x1, f1, g1, x2, f2, g2, bounds=None):
    """The minimiser of the cubic through (x1, f1, g1) and (x2, f2, g2), clamped to ``bounds`` (default the
    interval); the bounds' midpoint when the cubic has no minimum (Nocedal & Wright eq. 3.59)."""
    lo, hi = bounds if bounds is not None else ((x1, x2) if x1 <= x2 else (x2, x1))
    d1 = g1 + g2 - 3 * (f1 - f2) / (x1 - x2)
    d2_square = d1**2 - g1 * g2
    if d2_square >= 0:
        d2 = d2_square.sqrt()
        if x1 <= x2:
            t = x2 - (x2 - x1) * ((g2 + d2 - d1) / (g2 - g1 + 2 * d2))
        else:
            t = x1 - (x1 - x2) * ((g1 + d2 - d1) / (g1 - g2 + 2 * d2))
        return min(max(t, lo), hi)
    return (lo + hi) / 2.0


def _strong_wolfe(evaluate, t, d, f, g, gtd, cfg: LbfgsConfig):
    """Step t along d meeting the strong Wolfe conditions: bracket, then zoom. ``evaluate(t)`` -> (loss float,
    flat gradient) at x + t d. Returns (loss, gradient, t, evaluations)."""
    c1, c2, max_ls = cfg.c1, cfg.c2, cfg.max_ls
    d_norm = d.abs().max()
    g = g.clone()
    f_new, g_new = evaluate(t)
    evals = 1
    gtd_new = g_new.dot(d)
    t_prev, f_prev, g_prev, gtd_prev = 0, f, g, gtd
    done = False
    ls_iter = 0
    while ls_iter < max_ls:
        if f_new > (f + c1 * t * gtd) or (ls_iter > 1 and f_new >= f_prev):
            bracket, bracket_f = [t_prev, t], [f_prev, f_new]
            bracket_g, bracket_gtd = [g_prev, g_new.clone()], [gtd_prev, gtd_new]
            break
        if abs(gtd_new) <= -c2 * gtd:
            bracket, bracket_f, bracket_g = [t], [f_new], [g_new]
            done = True
            break
        if gtd_new >= 0:
            bracket, bracket_f = [t_prev, t], [f_prev, f_new]
            bracket_g, bracket_gtd = [g_prev, g_new.clone()], [gtd_prev, gtd_new]
            break
        # extrapolate: a cubic step between 1.01 t and 10 t
        lo, hi = t + 0.01 * (t - t_prev), t * 10
        previous = t
        t = _cubic_min(t_prev, f_prev, gtd_prev, t, f_new, gtd_new, bounds=(lo, hi))
        t_prev, f_prev, g_prev, gtd_prev = previous, f_new, g_new.clone(), gtd_new
        f_new, g_new = evaluate(t)
        evals += 1
        gtd_new = g_new.dot(d)
        ls_iter += 1
    if ls_iter == max_ls:
        bracket, bracket_f, bracket_g = [0, t], [f, f_new], [g, g_new]

    # zoom into the bracket
    insufficient = False
    low, high = (0, 1) if bracket_f[0] <= bracket_f[-1] else (1, 0)
    while not done and ls_iter < max_ls:
        if abs(bracket[1] - bracket[0]) * d_norm < cfg.tolerance_change:
            break
        t = _cubic_min(bracket[0], bracket_f[0], bracket_gtd[0], bracket[1], bracket_f[1], bracket_gtd[1])
        # keep t off the bracket's ends: a step within 10% of an end, twice or outside, moves 10% in
        eps = 0.1 * (max(bracket) - min(bracket))
        if min(max(bracket) - t, t - min(bracket)) < eps:
            if insufficient or t >= max(bracket) or t <= min(bracket):
                t = max(bracket) - eps if abs(t - max(bracket)) < abs(t - min(bracket)) else min(bracket) + eps
                insufficient = False
            else:
                insufficient = True
        else:
            insufficient = False
        f_new, g_new = evaluate(t)
        evals += 1
        gtd_new = g_new.dot(d)
        ls_iter += 1
        if f_new > (f + c1 * t * gtd) or f_new >= bracket_f[low]:
            bracket[high], bracket_f[high], bracket_g[high], bracket_gtd[high] = t, f_new, g_new.clone(), gtd_new
            low, high = (0, 1) if bracket_f[0] <= bracket_f[1] else (1, 0)
        else:
            if abs(gtd_new) <= -c2 * gtd:
                done = True
            elif gtd_new * (bracket[high] - bracket[low]) >= 0:
                bracket[high], bracket_f[high] = bracket[low], bracket_f[low]
                bracket_g[high], bracket_gtd[high] = bracket_g[low], bracket_gtd[low]
            bracket[low], bracket_f[low], bracket_g[low], bracket_gtd[low] = t, f_new, g_new.clone(), gtd_new
    return bracket_f[low], bracket_g[low], bracket[low], evals


@torch.no_grad()
def lbfgs_minimize(
    params: list[torch.Tensor], closure: Callable[[], torch.Tensor], config: LbfgsConfig | None = None
) -> float:
    """Minimise ``closure()`` over ``params`` (leaf tensors), in place; one without a gradient stays put.

    ``closure`` zeroes the parameters' gradients, evaluates the loss, calls ``backward()`` and returns it; it is
    called with gradients enabled. Returns the loss of the first evaluation (as ``torch.optim.LBFGS.step``)."""
    params = list(params)
    cfg = config if config is not None else LbfgsConfig()
    max_eval = cfg.max_eval if cfg.max_eval is not None else cfg.max_iter * 5 // 4

    def evaluate():
        with torch.enable_grad():
            loss = closure()
        return loss, _flat_grad(params)

    first, flat_grad = evaluate()
    loss = float(first)
    evals = 1
    if flat_grad.abs().max() <= cfg.tolerance_grad:
        return loss
    dirs: list[torch.Tensor] = []  # y_i
    steps: list[torch.Tensor] = []  # s_i
    rho: list[torch.Tensor] = []
    h_diag = 1
    d = t = prev_grad = None
    n_iter = 0
    while n_iter < cfg.max_iter:
        n_iter += 1
        if n_iter == 1:
            d = flat_grad.neg()
        else:
            y = flat_grad.sub(prev_grad)
            s = d.mul(t)
            ys = y.dot(s)
            if ys > 1e-10:
                if len(dirs) == cfg.history:
                    dirs.pop(0), steps.pop(0), rho.pop(0)
                dirs.append(y), steps.append(s), rho.append(1.0 / ys)
                h_diag = ys / y.dot(y)
            # two-loop recursion: d = -H g
            alpha = [None] * len(dirs)
            q = flat_grad.neg()
            for i in range(len(dirs) - 1, -1, -1):
                alpha[i] = steps[i].dot(q) * rho[i]
                q.add_(dirs[i], alpha=-alpha[i])
            d = r = torch.mul(q, h_diag)
            for i in range(len(dirs)):
                beta = dirs[i].dot(r) * rho[i]
                r.add_(steps[i], alpha=alpha[i] - beta)
        prev_grad = flat_grad.clone() if prev_grad is None else prev_grad.copy_(flat_grad)
        prev_loss = loss
        t = min(1.0, 1.0 / flat_grad.abs().sum()) * cfg.lr if n_iter == 1 else cfg.lr
        gtd = flat_grad.dot(d)
        if gtd > -cfg.tolerance_change:  # not a descent direction
            break
        start = [p.clone(memory_format=torch.contiguous_format) for p in params]

        def at(step, start=start, d=d):
            _add_step(params, step, d)
            value, grad = evaluate()
            for p, x in zip(params, start, strict=True):
                p.copy_(x)
            return float(value), grad

        loss, flat_grad, t, ls_evals = _strong_wolfe(at, t, d, loss, flat_grad, gtd, cfg)
        _add_step(params, t, d)
        evals += ls_evals
        if n_iter == cfg.max_iter or evals >= max_eval:
            break
        if flat_grad.abs().max() <= cfg.tolerance_grad:
            break
        if d.mul(t).abs().max() <= cfg.tolerance_change or abs(loss - prev_loss) < cfg.tolerance_change:
            break
    return float(first)
