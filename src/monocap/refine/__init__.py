"""002 refinement: appearance as evidence for a static camera (see :mod:`monocap.refine.optimize`)."""
