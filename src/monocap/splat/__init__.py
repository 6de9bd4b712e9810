"""Differentiable 3D Gaussian splatting on the CPU (3DGS, Kerbl et al. 2023).

``render_gaussians`` (``raster.py``) is the fast path: per-Gaussian projection in vectorised PyTorch, tile
binning and front-to-back blending in numba kernels (forward and hand-written backward). ``reference.py``
is the slow, dense PyTorch reference the tests compare it with. ``ply.py`` reads and writes the standard
3DGS ``.ply`` layout.
"""

from monocap.splat.gaussians import Gaussians
from monocap.splat.raster import SplatRender, render_gaussians

__all__ = ["Gaussians", "SplatRender", "render_gaussians"]
