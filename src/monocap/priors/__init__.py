"""Priors learned from motion capture (train clips of the written split (:mod:`monocap.mocap.split`) only)."""
