"""monocap.fit.lbfgs against torch.optim.LBFGS (strong Wolfe), the reference: the same iterates."""

import pytest
import torch

from monocap.fit.lbfgs import LbfgsConfig, lbfgs_minimize


def _problems():
    def rosenbrock(x, y):
        return (1 - x).square().sum() + 100 * (y - x.square()).square().sum()

    g = torch.Generator().manual_seed(0)
    a = torch.randn(40, 12, generator=g)
    b = torch.randn(40, generator=g)

    def robust_least_squares(w, bias):  # float32, a Geman-McClure loss: non-convex
        r = a @ w + bias - b
        return (r.square() / (r.square() + 0.5)).sum() + 1e-3 * w.square().sum()

    yield rosenbrock, [torch.tensor([-1.2, 0.5], dtype=torch.float64), torch.tensor([1.0, 2.0], dtype=torch.float64)]
    yield robust_least_squares, [torch.zeros(12), torch.zeros(1)]


def _minimise_both(fn, start, iterations, history):
    """(ours, torch's) final parameters, first losses and closure calls from the same start."""
    out = []
    for which in ("ours", "torch"):
        params = [x.clone().requires_grad_(True) for x in start]
        calls = [0]

        def closure(params=params, calls=calls):
            calls[0] += 1
            for p in params:
                p.grad = None
            loss = fn(*params)
            loss.backward()
            return loss

        if which == "ours":
            first = lbfgs_minimize(params, closure, LbfgsConfig(max_iter=iterations, history=history))
        else:
            opt = torch.optim.LBFGS(params, lr=1.0, max_iter=iterations, line_search_fn="strong_wolfe",
                                    history_size=history)  # fmt: skip
            first = float(opt.step(closure).detach())
        out.append((params, first, calls[0]))
    return out


@pytest.mark.parametrize("history", [20, 3])
@pytest.mark.parametrize("iterations", [5, 60])
def test_same_iterates_as_torch_lbfgs(history, iterations):
    for fn, start in _problems():
        (ours, first, calls), (ref, ref_first, ref_calls) = _minimise_both(fn, start, iterations, history)
        assert first == ref_first
        assert calls == ref_calls
        for x, y in zip(ours, ref, strict=True):
            assert torch.equal(x, y), (fn.__name__, x, y)
        assert fn(*ours) < fn(*start)


def test_minimum_found_and_stationary_start_left_alone():
    x = torch.tensor([-1.2, 1.0], dtype=torch.float64, requires_grad=True)

    def closure():
        x.grad = None
        loss = (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2
        loss.backward()
        return loss

    lbfgs_minimize([x], closure, LbfgsConfig(max_iter=200, tolerance_grad=1e-10, tolerance_change=1e-14))
    assert torch.allclose(x, torch.ones(2, dtype=torch.float64), atol=1e-6)
    y = torch.zeros(3, requires_grad=True)

    def flat():
        y.grad = None
        loss = y.square().sum()
        loss.backward()
        return loss

    assert lbfgs_minimize([y], flat) == 0.0
    assert torch.equal(y, torch.zeros(3))
