"""Input checks for public boundaries: they raise typed errors that name the offending argument."""

from collections.abc import Sequence

import numpy as np
import torch

from monocap.errors import ShapeError, ValueRangeError

ArrayLike = np.ndarray | torch.Tensor


def check_shape(name: str, x: ArrayLike, shape: Sequence[int | None]) -> None:
    """Raise :class:`ShapeError` unless ``x`` has ``len(shape)`` dimensions and matches every size that is
    not ``None``. Example: ``check_shape("pose", pose, (None, 22, 3))``."""
    actual = tuple(x.shape)
    ok = len(actual) == len(shape) and all(e is None or e == a for e, a in zip(shape, actual, strict=True))
    if not ok:
        expected = "(" + ", ".join("N" if e is None else str(e) for e in shape) + ")"
        raise ShapeError(f"{name}: expected shape {expected}, got {actual}")


def check_finite(name: str, x: ArrayLike) -> None:
    """Raise :class:`ValueRangeError` if ``x`` holds NaN or infinite values."""
    finite = torch.isfinite(x).all().item() if isinstance(x, torch.Tensor) else np.isfinite(x).all()
    if not finite:
        raise ValueRangeError(f"{name}: contains NaN or infinite values")


def check_range(name: str, x: ArrayLike, low: float, high: float) -> None:
    """Raise :class:`ValueRangeError` unless every value of ``x`` lies in ``[low, high]``."""
    check_finite(name, x)
    size = x.numel() if isinstance(x, torch.Tensor) else x.size
    if size == 0:
        return
    if isinstance(x, torch.Tensor):
        x = x.detach()
    lo, hi = float(x.min()), float(x.max())
    if lo < low or hi > high:
        raise ValueRangeError(f"{name}: values must lie in [{low}, {high}], got [{lo:.4g}, {hi:.4g}]")
