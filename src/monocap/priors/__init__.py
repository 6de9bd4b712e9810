"""Priors learned from motion capture (train clips of the written split (:mod:`monocap.mocap.split`) only):
the Gaussian-mixture pose prior (:mod:`monocap.priors.gmm`) and the learned motion prior
(:mod:`monocap.priors.motion`; ``denoise(motion, observed_mask) -> motion``)."""

from monocap.priors.motion import denoise

__all__ = ["denoise"]
