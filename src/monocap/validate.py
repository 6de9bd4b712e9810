"""Input checks for public boundaries: they raise typed errors that name the offending argument.

They take NumPy arrays and PyTorch tensors alike without importing PyTorch (1.4 s): a tensor can only exist
once the caller has imported it.
"""

import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from monocap.errors import ShapeError, ValueRangeError

if TYPE_CHECKING:
    import torch

    ArrayLike = np.ndarray | torch.Tensor
else:
    ArrayLike = Any


def _is_tensor(x) -> bool:
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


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
    finite = x.isfinite().all().item() if _is_tensor(x) else np.isfinite(x).all()
    if not finite:
        raise ValueRangeError(f"{name}: contains NaN or infinite values")


def check_range(name: str, x: ArrayLike, low: float, high: float) -> None:
    """Raise :class:`ValueRangeError` unless every value of ``x`` lies in ``[low, high]``."""
    check_finite(name, x)
    tensor = _is_tensor(x)
    size = x.numel() if tensor else x.size
    if size == 0:
        return
    if tensor:
        x = x.detach()
    lo, hi = float(x.min()), float(x.max())
    if lo < low or hi > high:
        raise ValueRangeError(f"{name}: values must lie in [{low}, {high}], got [{lo:.4g}, {hi:.4g}]")
