"""Priors learned from motion capture (train clips of ``data/mocap/split.json`` only)."""
