"""Breaks in a video, for testing camera tracking through them: a stretch of frames blanked or blurred.

A handheld clip's tracking breaks where the background cannot be followed for a while: a defocus or a fast
whip-pan blurs it, a lens cap or a plain wall blanks it. :func:`break_video` writes a copy of a video with the
frames ``start .. start + length - 1`` replaced by one of:

- ``blank``: uniform grey (128): nothing to track at all;
- ``blur``: a Gaussian blur of standard deviation 12 px at 640 px wide (scaled with the width): a defocus;
- ``motion``: a horizontal box blur 61 px long at 640 px wide: a whip-pan's smear.

Used by ``monocap bench camera --gap START LENGTH --gap-kind KIND`` and the tests.
"""

from pathlib import Path

import numpy as np

from monocap.errors import MonocapError
from monocap.types import Video

GAP_KINDS = ("blank", "blur", "motion")


def break_frame(frame: np.ndarray, kind: str) -> np.ndarray:
    """(H, W, 3) uint8 ``frame`` blanked or blurred (module docstring) as ``kind`` says."""
    import cv2

    w = frame.shape[1]
    if kind == "blank":
        return np.full_like(frame, 128)
    if kind == "blur":
        return cv2.GaussianBlur(frame, (0, 0), 12.0 * w / 640)
    if kind == "motion":
        n = 2 * round(30 * w / 640) + 1
        kernel = np.zeros((n, n), np.float32)
        kernel[n // 2, :] = 1.0 / n
        return cv2.filter2D(frame, -1, kernel)
    raise MonocapError(f"unknown break kind {kind!r}; choose one of {', '.join(GAP_KINDS)}")


def break_video(video: Video, out: Path, start: int, length: int, kind: str = "blur") -> Path:
    """Write ``video`` to ``out`` (H.264, near-lossless: CRF 10) with frames ``start .. start + length - 1`` (of
    its selected frames, numbered from 0) broken by ``kind``; returns ``out``."""
    from monocap.video import iter_frames, write_video

    if kind not in GAP_KINDS:
        raise MonocapError(f"unknown break kind {kind!r}; choose one of {', '.join(GAP_KINDS)}")
    if start < 0 or length < 1 or start + length > video.num_frames:
        raise MonocapError(
            f"a break of {length} frames from frame {start} does not fit the video's {video.num_frames} frames"
        )

    def frames():
        for t, frame in enumerate(iter_frames(video)):
            yield break_frame(frame, kind) if start <= t < start + length else frame

    write_video(out, frames(), video.fps, crf=10)
    return Path(out)
