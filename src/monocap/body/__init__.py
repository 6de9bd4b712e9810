"""Body models behind one stateless interface (:class:`~monocap.body.base.BodyModel`).

``load_body_model("anny")`` gives the embedded default; ``load_body_model("smpl", model_path=...)`` loads
user-supplied SMPL files, and ``"smplx"`` SMPL-X files, through the ``smplx`` package.
"""

from pathlib import Path

import torch

from monocap.body.base import BodyModel, BodyOutput
from monocap.errors import BodyModelError

BODY_MODELS = ("anny", "smpl", "smplx")


def load_body_model(
    name: str = "anny",
    model_path: str | Path | None = None,
    *,
    gender: str = "neutral",
    dtype: torch.dtype = torch.float32,
) -> BodyModel:
    """Load a body model by name. ``model_path`` (a file or a folder of model files) is required for
    ``smpl`` and ``smplx`` and ignored for ``anny``."""
    if name == "anny":
        from monocap.body.anny_body import load_anny

        return load_anny(dtype)
    if name in ("smpl", "smplx"):
        from monocap.body.smpl_body import load_smpl
        from monocap.deps import SMPLX, require

        require(SMPLX)
        if model_path is None:
            raise BodyModelError(f"--model-path is required for the {name} body model (licensed files)")
        return load_smpl(name, Path(model_path), gender=gender, dtype=dtype)
    raise BodyModelError(f"unknown body model {name!r}; choose one of {', '.join(BODY_MODELS)}")


__all__ = ["BODY_MODELS", "BodyModel", "BodyOutput", "load_body_model"]
