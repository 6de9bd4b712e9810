"""The reference camera tracker: COLMAP's incremental structure from motion (pycolmap, CPU), default settings.

Used by ``monocap bench camera`` beside monocap's own tracker (:mod:`monocap.camera.track`), on the same frames
with the person masked out the same way (COLMAP's masks: features are not extracted where a mask is black).
Every frame is written as a PNG, SIFT features extracted with one shared camera (COLMAP's default model,
SIMPLE_RADIAL, its focal length refined from COLMAP's own prior guess), matched sequentially, and mapped
incrementally; the largest reconstruction is kept. pycolmap is optional (the ``[colmap]`` extra).
"""

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monocap.deps import PYCOLMAP, require
from monocap.types import Detections, Video


@dataclass(frozen=True)
class ColmapTrack:
    """rotation (T, 3, 3), translation (T, 3): world-to-camera poses (COLMAP's arbitrary world and scale; NaN
    where a frame was not registered); registered (T,) bool; focal: the refined focal length (pixels);
    seconds: the time it took (writing the frames included)."""

    rotation: np.ndarray
    translation: np.ndarray
    registered: np.ndarray
    focal: float
    seconds: float


def colmap_track(video: Video, detections: Detections | None, margin: int = 12, stride: int = 1) -> ColmapTrack:
    """Run pycolmap on ``video``'s frames (every ``stride``-th; the person masked out with ``detections``,
    dilated by ``margin`` pixels) and return its camera poses (frames not given to it: not registered)."""
    pycolmap = require(PYCOLMAP)
    start = time.perf_counter()
    quiet = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2  # errors only: COLMAP logs every image otherwise
    try:
        return _run(pycolmap, video, detections, margin, stride, start)
    finally:
        pycolmap.logging.minloglevel = quiet


def _run(pycolmap, video: Video, detections, margin: int, stride: int, start: float) -> ColmapTrack:
    import cv2

    from monocap.camera.motion import _person_mask
    from monocap.video import iter_frames

    with tempfile.TemporaryDirectory(prefix="monocap-colmap-") as tmp:
        root = Path(tmp)
        images, masks = root / "images", root / "masks"
        images.mkdir()
        masks.mkdir()
        names = []
        for t, frame in enumerate(iter_frames(video)):
            name = f"{t:06d}.png"
            names.append(name)
            if t % stride:
                continue
            cv2.imwrite(str(images / name), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
            allowed = _person_mask(detections, t, frame.shape[:2], 1.0, margin)
            cv2.imwrite(str(masks / f"{name}.png"), allowed)
        database = root / "database.db"
        reader = pycolmap.ImageReaderOptions()
        reader.mask_path = str(masks)
        pycolmap.extract_features(
            database, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader, device=pycolmap.Device.cpu
        )
        pycolmap.match_sequential(database, device=pycolmap.Device.cpu)
        maps = pycolmap.incremental_mapping(database, images, root / "sparse")
        t_frames = len(names)
        rotation = np.full((t_frames, 3, 3), np.nan)
        translation = np.full((t_frames, 3), np.nan)
        registered = np.zeros(t_frames, bool)
        focal = float("nan")
        if maps:
            rec = max(maps.values(), key=lambda r: r.num_reg_images())
            index = {n: i for i, n in enumerate(names)}
            for image in rec.images.values():
                if not image.has_pose:
                    continue
                pose = image.cam_from_world()
                i = index[image.name]
                rotation[i] = pose.rotation.matrix()
                translation[i] = pose.translation
                registered[i] = True
            camera = next(iter(rec.cameras.values()))
            focal = float(camera.params[0])
    return ColmapTrack(rotation, translation, registered, focal, time.perf_counter() - start)
