"""Temporal body fitting to 2D keypoints (SMPLify-style with temporal terms and warm start)."""
