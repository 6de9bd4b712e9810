"""Triangle rasterization shared by the product's outputs (the overlay, the GLB's normals, the refinement's
silhouettes, the evaluation's masks) and the synthetic ground-truth generator (:mod:`monocap.synth`), which
builds on it rather than the other way round. The Gaussian splatting renderer is :mod:`monocap.splat`."""
