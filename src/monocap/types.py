"""The small data types that flow between stages, each saved as ``NAME.npz`` (arrays) plus ``NAME.json``
(a sidecar with the format name, format version, scalar fields and the shape of every array).

Conventions: metres, seconds, pixels; OpenCV camera (x right, y down, z forward); rotations as matrices or
rotation vectors as the field name says; ``world_to_cam`` maps ``x_cam = R @ x_world + t``.
Frame ``t`` of every per-frame array is source frame ``frame_indices[t]`` of the video.

Saving is atomic: both files are written under temporary names and renamed, the sidecar last, so a folder
never holds a half-written record that looks complete. Every key is documented in the README.
"""

import dataclasses
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np

from monocap.errors import FormatError, ShapeError, ValueRangeError
from monocap.layout import LAYOUTS
from monocap.validate import check_finite, check_range, check_shape

FORMAT_VERSION = 1


def _paths(path: str | Path) -> tuple[Path, Path]:
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    return stem.with_suffix(".npz"), stem.with_suffix(".json")


def atomic_write(target: Path, write) -> None:
    """Write ``target`` whole or not at all: ``write(tmp)`` fills a temporary file beside it, which is then
    renamed over it (the records, the ledger, the batch's records and the 3D view's page use it)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(Path(tmp))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_npz(path: Path | str, arrays: dict[str, np.ndarray], compresslevel: int = 6) -> Path:
    """Write arrays to an ``.npz`` (zip of ``.npy``) with the given deflate level (1 fast ... 9 small),
    atomically. ``np.load`` reads it like any ``np.savez_compressed`` file."""
    path = Path(path)

    def write(tmp: Path) -> None:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=compresslevel) as zf:
            for name, value in arrays.items():
                with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                    np.lib.format.write_array(fh, np.asanyarray(value), allow_pickle=False)

    atomic_write(path, write)
    return path


def save_record(path: str | Path, kind: str, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> Path:
    """Write ``arrays`` to ``<path>.npz`` and ``meta`` (+ format, version, array shapes) to ``<path>.json``.
    Returns the ``.npz`` path."""
    npz, sidecar = _paths(path)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    header = {
        "format": f"monocap.{kind}",
        "version": FORMAT_VERSION,
        **meta,
        "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in arrays.items()},
    }

    def write_json(tmp: Path) -> None:
        tmp.write_text(json.dumps(header, indent=2) + "\n")

    write_npz(npz, arrays)
    atomic_write(sidecar, write_json)
    return npz


def load_record(path: str | Path, kind: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read a record written by :func:`save_record`; raises :class:`FormatError` naming the file on any
    mismatch (missing file, wrong format, newer version, array missing or of another shape)."""
    npz, sidecar = _paths(path)
    for p in (npz, sidecar):
        if not p.is_file():
            raise FormatError(f"{p}: file not found (a monocap {kind} record is a .npz with a .json sidecar)")
    try:
        meta = json.loads(sidecar.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise FormatError(f"{sidecar}: not valid JSON: {err}") from err
    if not isinstance(meta, dict) or meta.get("format") != f"monocap.{kind}":
        found = meta.get("format") if isinstance(meta, dict) else None
        raise FormatError(f"{sidecar}: expected format monocap.{kind}, found {found!r}")
    version = meta.get("version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise FormatError(f"{sidecar}: format version {version!r} is not readable (this monocap reads <= 1)")
    try:
        with np.load(npz, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise FormatError(f"{npz}: cannot read: {err}") from err
    for name, spec in meta.get("arrays", {}).items():
        if name not in arrays:
            raise FormatError(f"{npz}: array {name!r} listed in the sidecar is missing")
        if list(arrays[name].shape) != spec["shape"]:
            raise FormatError(f"{npz}: array {name!r} has shape {arrays[name].shape}, sidecar says {spec['shape']}")
    meta = {k: v for k, v in meta.items() if k not in ("format", "version", "arrays")}
    return arrays, meta


def verify_record(path: str | Path) -> str | None:
    """Whether the record at ``path`` (``.npz`` + ``.json``) is whole, without reading its arrays: None when
    the sidecar parses and names a monocap format, and the ``.npz`` holds every array it lists with the
    shape it lists (read from the ``.npy`` headers); else what is wrong, naming the file."""
    npz, sidecar = _paths(path)
    try:
        meta = json.loads(sidecar.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        return f"{sidecar}: unreadable sidecar ({err})"
    if not isinstance(meta, dict) or not str(meta.get("format", "")).startswith("monocap."):
        return f"{sidecar}: not a monocap record sidecar"
    try:
        with zipfile.ZipFile(npz) as zf:
            names = set(zf.namelist())
            for name, spec in meta.get("arrays", {}).items():
                if f"{name}.npy" not in names:
                    return f"{npz}: array {name!r} listed in the sidecar is missing"
                with zf.open(f"{name}.npy") as fh:
                    major, _ = np.lib.format.read_magic(fh)
                    read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
                    shape = read(fh)[0]
                if list(shape) != spec["shape"]:
                    return f"{npz}: array {name!r} has shape {list(shape)}, the sidecar says {spec['shape']}"
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as err:
        return f"{npz}: unreadable ({err})"
    return None


def _required(arrays: dict[str, np.ndarray], name: str, source: str) -> np.ndarray:
    if name not in arrays:
        raise FormatError(f"{source}: required array {name!r} is missing")
    return arrays[name]


def _check_frames(name: str, frame_indices: np.ndarray, length: int) -> None:
    check_shape(name, frame_indices, (length,))
    if length > 1 and np.any(np.diff(frame_indices) <= 0):
        raise ValueRangeError(f"{name}: frame indices must be strictly increasing")


def _layout_names(layout: str, keypoint_names: tuple[str, ...]) -> tuple[str, ...]:
    """The keypoint names of ``layout``; raises when it is unknown or ``keypoint_names`` (if given) differ."""
    if layout not in LAYOUTS:
        raise ValueRangeError(f"layout: unknown {layout!r}; known: {sorted(LAYOUTS)}")
    names = LAYOUTS[layout]
    if keypoint_names and tuple(keypoint_names) != names:
        raise ValueRangeError(f"keypoint_names do not match layout {layout}")
    return names


def _check_image_size(size: tuple[int, int]) -> tuple[int, int]:
    if len(size) != 2 or min(size) <= 0:
        raise ValueRangeError(f"image_size: expected (width, height) > 0, got {size}")
    return int(size[0]), int(size[1])


class MaskFrames:
    """Per-frame masks or label images, (T, H, W), held compressed and decoded a frame at a time, so that a
    long video's masks fit in memory and on disk (a 720p person mask: about 9 KB a frame, against 900 KB).

    Each frame is stored as the box ``boxes[t]`` = x0 y0 x1 y1 (pixels, end exclusive; empty where the frame
    is all zeros) of its non-zero pixels and the zlib-deflated (level 1) uint8 values of that box, row-major:
    the bytes ``data[index[t]:index[t + 1]]``. A frame reads as ``lut[values]`` (``lut`` (256,) uint8) cast to
    ``dtype`` (``bool`` masks, ``uint8`` label images); values that never occur map to 0, so ``lut.max()`` is
    the largest value a frame can read as. :meth:`mapped` gives another view of the same bytes
    through another table (one person's mask out of a label image), without copying or decoding anything.

    Indexing: ``m[t]`` one frame (H, W); ``m[slice]``, ``m[[t0, t1, ...]]`` or a bool (T,) array a stacked
    ndarray; ``np.asarray(m)`` every frame; ``len(m)``, ``m.shape``, ``m.dtype`` as an array's.
    """

    def __init__(self, data: np.ndarray, index: np.ndarray, boxes: np.ndarray, size: tuple[int, int],
                 dtype=bool, lut: np.ndarray | None = None) -> None:  # fmt: skip
        self.data = np.asarray(data, dtype=np.uint8)
        self.index = np.asarray(index, dtype=np.int64)
        self.boxes = np.asarray(boxes, dtype=np.int32)
        t = len(self.boxes)
        check_shape("masks index", self.index, (t + 1,))
        check_shape("masks boxes", self.boxes, (t, 4))
        if t and (self.index[0] != 0 or self.index[-1] != len(self.data) or np.any(np.diff(self.index) < 0)):
            raise ValueRangeError("masks index: expected offsets from 0 to the data's length, increasing")
        width, height = (int(v) for v in size)
        self.size = (width, height)
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.dtype(bool), np.dtype(np.uint8)):
            raise ValueRangeError(f"masks dtype: expected bool or uint8, got {self.dtype}")
        self.lut = np.arange(256, dtype=np.uint8) if lut is None else np.asarray(lut, dtype=np.uint8)
        check_shape("masks lut", self.lut, (256,))

    @classmethod
    def from_frames(cls, frames, size: tuple[int, int], dtype=bool) -> "MaskFrames":
        """Encode (H, W) frames (bool or uint8, H, W = size's height, width) from any iterable."""
        builder = MaskFramesBuilder(size, dtype)
        for frame in frames:
            builder.add(frame)
        return builder.build()

    @classmethod
    def from_array(cls, masks: np.ndarray) -> "MaskFrames":
        """Encode a (T, H, W) bool or uint8 array."""
        masks = np.asarray(masks)
        if masks.ndim != 3:
            raise ShapeError(f"masks: expected (T, H, W), got {masks.shape}")
        return cls.from_frames(masks, (masks.shape[2], masks.shape[1]), bool if masks.dtype == bool else np.uint8)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (len(self.boxes), self.size[1], self.size[0])

    @property
    def ndim(self) -> int:
        return 3

    def __len__(self) -> int:
        return len(self.boxes)

    def values(self, t: int) -> np.ndarray:
        """Frame ``t``'s stored values (H, W) uint8, before the table."""
        import zlib

        width, height = self.size
        out = np.zeros((height, width), np.uint8)
        x0, y0, x1, y1 = (int(v) for v in self.boxes[t])
        if x1 > x0 and y1 > y0:
            raw = zlib.decompress(self.data[self.index[t] : self.index[t + 1]].tobytes())
            out[y0:y1, x0:x1] = np.frombuffer(raw, np.uint8).reshape(y1 - y0, x1 - x0)
        return out

    def frame(self, t: int) -> np.ndarray:
        """Frame ``t`` (H, W) of ``dtype``, through the table."""
        t = int(t)
        if not -len(self) <= t < len(self):
            raise IndexError(f"mask frame {t} out of range for {len(self)} frames")
        values = self.values(t % len(self))
        return (self.lut[values] > 0) if self.dtype == bool else self.lut[values]

    def __getitem__(self, key):
        if isinstance(key, (int, np.integer)):
            return self.frame(int(key))
        if isinstance(key, slice):
            rows = range(*key.indices(len(self)))
        else:
            key = np.asarray(key)
            rows = np.nonzero(key)[0] if key.dtype == bool else key.reshape(-1)
        return self._stack(rows)

    def _stack(self, rows) -> np.ndarray:
        out = np.zeros((len(rows), self.size[1], self.size[0]), self.dtype)
        for k, t in enumerate(rows):
            out[k] = self.frame(int(t))
        return out

    def __iter__(self):
        return (self.frame(t) for t in range(len(self)))

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = self._stack(range(len(self)))
        return out if dtype is None else out.astype(dtype)

    def mapped(self, lut: np.ndarray, dtype=bool) -> "MaskFrames":
        """The same frames read through ``lut`` after this one's table (``lut[self.lut[values]]``)."""
        lut = np.asarray(lut, dtype=np.uint8)
        return MaskFrames(self.data, self.index, self.boxes, self.size, dtype, lut[self.lut])

    def equal_to(self, value: int) -> "MaskFrames":
        """Bool masks where a label image equals ``value`` (one person's mask)."""
        return self.mapped((np.arange(256) == value).astype(np.uint8), bool)

    def nonzero_masks(self) -> "MaskFrames":
        """Bool masks where a label image is not 0 (everyone's mask)."""
        return self.mapped((np.arange(256) > 0).astype(np.uint8), bool)

    def max_value(self) -> int:
        """The largest value any frame reads as (decodes every frame)."""
        return max((int(self.lut[self.values(t)].max()) for t in range(len(self))), default=0)

    def arrays(self, name: str) -> dict[str, np.ndarray]:
        """The arrays a record stores for this field ``name``: ``NAME_data``, ``NAME_index``, ``NAME_boxes``,
        ``NAME_lut``."""
        return {f"{name}_data": self.data, f"{name}_index": self.index, f"{name}_boxes": self.boxes,
                f"{name}_lut": self.lut}  # fmt: skip


class MaskFramesBuilder:
    """Encodes frames one at a time into a :class:`MaskFrames` (what the detector uses, so the video's masks
    are never held uncompressed)."""

    def __init__(self, size: tuple[int, int], dtype=bool) -> None:
        self.size = (int(size[0]), int(size[1]))
        self.dtype = dtype
        self._chunks: list[bytes] = []
        self._boxes: list[tuple[int, int, int, int]] = []
        self._max = 0

    def add(self, frame: np.ndarray, within: tuple[int, int, int, int] | None = None) -> None:
        """Append one (H, W) bool or uint8 frame. within: x0 y0 x1 y1, a box outside which the caller knows
        the frame is all zeros (only it is searched)."""
        import zlib

        frame = np.asarray(frame)
        if frame.shape != (self.size[1], self.size[0]):
            raise ShapeError(f"mask frame: expected {(self.size[1], self.size[0])}, got {frame.shape}")
        wx0, wy0, wx1, wy1 = (0, 0, self.size[0], self.size[1]) if within is None else (int(v) for v in within)
        region = frame[max(wy0, 0) : wy1, max(wx0, 0) : wx1]
        rows = np.flatnonzero(region.any(axis=1)) if region.size else np.zeros(0, int)
        if len(rows) == 0:
            self._boxes.append((0, 0, 0, 0))
            self._chunks.append(b"")
            return
        cols = np.flatnonzero(region[rows[0] : rows[-1] + 1].any(axis=0))
        ox, oy = max(wx0, 0), max(wy0, 0)
        x0, y0, x1, y1 = ox + int(cols[0]), oy + int(rows[0]), ox + int(cols[-1]) + 1, oy + int(rows[-1]) + 1
        crop = np.ascontiguousarray(frame[y0:y1, x0:x1], dtype=np.uint8)
        self._max = max(self._max, int(crop.max()))
        self._boxes.append((x0, y0, x1, y1))
        self._chunks.append(zlib.compress(crop.tobytes(), 1))

    def build(self) -> MaskFrames:
        index = np.zeros(len(self._chunks) + 1, np.int64)
        index[1:] = np.cumsum([len(c) for c in self._chunks])
        data = np.frombuffer(b"".join(self._chunks), np.uint8).copy()
        boxes = np.array(self._boxes, np.int32).reshape(-1, 4)
        values = np.arange(256)
        lut = np.where(values <= self._max, values, 0).astype(np.uint8)  # so lut.max() is the largest value
        return MaskFrames(data, index, boxes, self.size, self.dtype, lut)


class Record:
    """Shared save/load for the record types (here and in the stages' modules): subclasses list their array
    fields in ``ARRAYS``."""

    KIND: ClassVar[str]
    ARRAYS: ClassVar[tuple[str, ...]]
    #: Fields held as :class:`MaskFrames`, stored as their four arrays (``NAME_data`` ...).
    MASKS: ClassVar[tuple[str, ...]] = ()

    def save(self, path: str | Path) -> Path:
        """Write ``<path>.npz`` and ``<path>.json``; returns the ``.npz`` path."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        arrays = {k: values[k] for k in self.ARRAYS}
        meta = {k: _jsonable(v) for k, v in values.items() if k not in self.ARRAYS + self.MASKS}
        for name in self.MASKS:
            masks = values[name]
            if masks is not None:
                masks = masks if isinstance(masks, MaskFrames) else MaskFrames.from_array(masks)
                arrays.update(masks.arrays(name))
                meta[f"{name}_dtype"] = str(masks.dtype)
        return save_record(path, self.KIND, arrays, meta)

    @classmethod
    def load(cls, path: str | Path) -> Self:
        arrays, meta = load_record(path, cls.KIND)
        source = str(_paths(path)[0])
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name in cls.MASKS:
                kwargs[f.name] = _load_masks(arrays, meta, f.name, source)
            elif f.name in cls.ARRAYS:
                if f.default is None:
                    kwargs[f.name] = arrays.get(f.name)
                else:
                    kwargs[f.name] = _required(arrays, f.name, source)
            elif f.name in meta:
                kwargs[f.name] = _from_json(meta[f.name])
        try:
            return cls(**kwargs)
        except TypeError as err:
            raise FormatError(f"{source}: {err}") from err
        except (ShapeError, ValueRangeError) as err:
            raise FormatError(f"{source}: {err}") from err


def _load_masks(arrays: dict[str, np.ndarray], meta: dict[str, Any], name: str, source: str):
    """A record's :class:`MaskFrames` field ``name`` (None when absent); a dense (T, H, W) array as records
    before the compressed form stored it is read as it is."""
    if name in arrays:
        return arrays[name]
    if f"{name}_data" not in arrays:
        return None
    parts = [arrays.get(f"{name}_{k}") for k in ("data", "index", "boxes", "lut")]
    if any(p is None for p in parts):
        raise FormatError(f"{source}: {name}: expected arrays {name}_data, _index, _boxes and _lut")
    size = meta.get("image_size")
    try:
        return MaskFrames(*parts[:3], tuple(size), meta.get(f"{name}_dtype", "bool"), parts[3])
    except (ShapeError, ValueRangeError, TypeError) as err:
        raise FormatError(f"{source}: {name}: {err}") from err


def _jsonable(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def _from_json(v: Any) -> Any:
    return tuple(_from_json(x) for x in v) if isinstance(v, list) else v


@dataclass(frozen=True)
class Video(Record):
    """A video source and the frames taken from it.

    source: path of the video file, image folder or image.
    kind: ``"file"`` (a container such as mp4/avi/mov), ``"images"`` (a folder of images) or ``"image"``.
    fps: frame rate of the selected frames (source rate / stride), frames per second.
    width, height: frame size in pixels.
    start, stop, stride: the source frames taken are ``range(start, stop, stride)``.
    source_fps: frame rate of the source itself.
    frame_indices: (T,) int64 source frame index of each selected frame.
    timestamps: (T,) float64 seconds of each selected frame from the start of the source.
    """

    KIND: ClassVar[str] = "video"
    ARRAYS: ClassVar[tuple[str, ...]] = ("frame_indices", "timestamps")

    source: str
    kind: str
    fps: float
    width: int
    height: int
    start: int
    stop: int
    stride: int
    source_fps: float
    frame_indices: np.ndarray
    timestamps: np.ndarray

    def __post_init__(self) -> None:
        if self.kind not in ("file", "images", "image"):
            raise ValueRangeError(f"kind: expected file, images or image, got {self.kind!r}")
        if self.fps <= 0 or self.source_fps <= 0 or self.stride < 1:
            raise ValueRangeError("fps, source_fps and stride must be positive")
        _check_image_size((self.width, self.height))
        _check_frames("frame_indices", self.frame_indices, len(self.frame_indices))
        check_shape("timestamps", self.timestamps, (len(self.frame_indices),))

    @property
    def num_frames(self) -> int:
        return len(self.frame_indices)

    @property
    def image_size(self) -> tuple[int, int]:
        return self.width, self.height


@dataclass(frozen=True)
class Camera(Record):
    """Pinhole camera, OpenCV convention, with one world-to-camera pose per frame.

    K: (3, 3) intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
    rotation: (T, 3, 3) world-to-camera rotation ``R`` of each frame.
    translation: (T, 3) world-to-camera translation ``t`` (metres): ``x_cam = R @ x_world + t``.
    image_size: (width, height) in pixels.
    static: True when the camera does not move (every frame has the same pose).
    """

    KIND: ClassVar[str] = "camera"
    ARRAYS: ClassVar[tuple[str, ...]] = ("K", "rotation", "translation")

    K: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    image_size: tuple[int, int]
    static: bool

    def __post_init__(self) -> None:
        check_shape("K", self.K, (3, 3))
        check_finite("K", self.K)
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0 or not np.allclose(self.K[2], [0, 0, 1]) or self.K[1, 0] != 0:
            raise ValueRangeError(f"K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {self.K}")
        check_shape("rotation", self.rotation, (None, 3, 3))
        check_shape("translation", self.translation, (len(self.rotation), 3))
        check_finite("rotation", self.rotation)
        check_finite("translation", self.translation)
        eye = np.einsum("tij,tkj->tik", self.rotation, self.rotation)
        if not np.allclose(eye, np.eye(3), atol=1e-4) or np.any(np.linalg.det(self.rotation) < 0):
            raise ValueRangeError("rotation: every matrix must be a proper rotation (orthonormal, det +1)")
        object.__setattr__(self, "image_size", _check_image_size(tuple(self.image_size)))
        if self.static and not (
            np.allclose(self.rotation, self.rotation[:1]) and np.allclose(self.translation, self.translation[:1])
        ):
            raise ValueRangeError("static camera: every frame must have the same pose")

    @property
    def num_frames(self) -> int:
        return len(self.rotation)

    @property
    def world_to_cam(self) -> np.ndarray:
        """(T, 4, 4) homogeneous world-to-camera transforms."""
        out = np.tile(np.eye(4), (self.num_frames, 1, 1))
        out[:, :3, :3] = self.rotation
        out[:, :3, 3] = self.translation
        return out

    @classmethod
    def static_from_intrinsics(cls, K: np.ndarray, image_size: tuple[int, int], num_frames: int) -> "Camera":
        """A static camera at the world origin (world frame = camera frame)."""
        return cls(
            K=np.asarray(K, dtype=np.float64),
            rotation=np.tile(np.eye(3), (num_frames, 1, 1)),
            translation=np.zeros((num_frames, 3)),
            image_size=image_size,
            static=True,
        )


@dataclass(frozen=True)
class Detections(Record):
    """2D keypoints (and optionally person masks) of one tracked person per frame.

    keypoints: (T, K, 3) float32 ``(x, y, confidence)``: pixel coordinates and confidence in [0, 1]; a missing
        keypoint (or a frame with no person) has confidence 0.
    layout: keypoint layout name (``coco23`` or ``coco17``, see ``monocap.layout``); fixes K and the order.
    keypoint_names: the K names of the layout, stored for readers without monocap.
    image_size: (width, height) in pixels of the frames the keypoints refer to.
    fps: frame rate of the frames, frames per second.
    frame_indices: (T,) int64 source frame index of each row.
    masks: optional (T, H, W) bool person mask (H, W = image height, width): a :class:`MaskFrames` (how the
        detector gives them and a record stores and loads them: ``masks_data``, ``masks_index``,
        ``masks_boxes``, ``masks_lut`` and ``masks_dtype`` in the sidecar) or a bool array; absent when not
        computed.
    keypoints3d: optional (T, K, 3) float32 the detector's own 3D keypoints, metres, in axes of the camera
        (x right, y down, z forward) about an origin of the detector's (MediaPipe: between the hips); NaN
        where the keypoint is missing. The fit uses them as a depth cue; absent for 2D-only detectors.
    """

    KIND: ClassVar[str] = "detections"
    ARRAYS: ClassVar[tuple[str, ...]] = ("keypoints", "frame_indices", "keypoints3d")
    MASKS: ClassVar[tuple[str, ...]] = ("masks",)

    keypoints: np.ndarray
    layout: str
    image_size: tuple[int, int]
    fps: float
    frame_indices: np.ndarray
    keypoint_names: tuple[str, ...] = ()
    masks: "MaskFrames | np.ndarray | None" = None
    keypoints3d: np.ndarray | None = None

    def __post_init__(self) -> None:
        names = _layout_names(self.layout, self.keypoint_names)
        object.__setattr__(self, "keypoint_names", names)
        check_shape("keypoints", self.keypoints, (None, len(names), 3))
        check_finite("keypoints", self.keypoints)
        check_range("keypoints confidence", self.keypoints[..., 2], 0.0, 1.0)
        if self.fps <= 0:
            raise ValueRangeError(f"fps must be positive, got {self.fps}")
        size = _check_image_size(tuple(self.image_size))
        object.__setattr__(self, "image_size", size)
        _check_frames("frame_indices", self.frame_indices, len(self.keypoints))
        if self.masks is not None:
            check_shape("masks", self.masks, (len(self.keypoints), size[1], size[0]))
            if isinstance(self.masks, MaskFrames):
                if self.masks.dtype != bool:
                    raise ValueRangeError(f"masks: expected bool mask frames, got {self.masks.dtype}")
            else:
                object.__setattr__(self, "masks", np.asarray(self.masks).astype(bool))
        if self.keypoints3d is not None:
            check_shape("keypoints3d", self.keypoints3d, (len(self.keypoints), len(names), 3))
            if np.isinf(self.keypoints3d).any():
                raise ValueRangeError("keypoints3d: infinite values (missing keypoints are NaN)")
            object.__setattr__(self, "keypoints3d", self.keypoints3d.astype(np.float32))

    @property
    def num_frames(self) -> int:
        return len(self.keypoints)


def _person_masks(labels, value: int):
    """Bool masks where a label image (MaskFrames or array) equals ``value``."""
    return labels.equal_to(value) if isinstance(labels, MaskFrames) else labels == value


@dataclass(frozen=True)
class Tracks(Record):
    """Every person detected in a video, each with a track id (``tracks.npz/.json``).

    track_ids: (N,) int64 the people's ids, 0, 1, ... in order of first appearance.
    keypoints: (N, T, K, 3) float32 each person's keypoints as in :class:`Detections` (confidence 0 where that
        person is not seen).
    boxes: (N, T, 4) float32 ``x0 y0 x1 y1`` pixels, the box of each person's confident keypoints; NaN where
        not seen.
    main_score: (N,) float64 the main-subject score of each person (``monocap.detect.subject``).
    main: the id of the main subject (the highest score).
    layout, keypoint_names, image_size, fps, frame_indices: as :class:`Detections`.
    labels: optional (T, H, W) uint8 person masks as one label image: 0 nobody, ``i + 1`` the person of row
        ``i`` (where two people's masks overlap, the more confident one); a :class:`MaskFrames` (stored as
        ``labels_data`` ... like :class:`Detections`' masks) or a uint8 array.
    keypoints3d: optional (N, T, K, 3) float32 each person's 3D keypoints as in :class:`Detections`.
    """

    KIND: ClassVar[str] = "tracks"
    ARRAYS: ClassVar[tuple[str, ...]] = (
        "track_ids", "keypoints", "boxes", "main_score", "frame_indices", "keypoints3d",
    )  # fmt: skip
    MASKS: ClassVar[tuple[str, ...]] = ("labels",)

    track_ids: np.ndarray
    keypoints: np.ndarray
    boxes: np.ndarray
    main_score: np.ndarray
    main: int
    layout: str
    image_size: tuple[int, int]
    fps: float
    frame_indices: np.ndarray
    keypoint_names: tuple[str, ...] = ()
    labels: "MaskFrames | np.ndarray | None" = None
    keypoints3d: np.ndarray | None = None

    def __post_init__(self) -> None:
        names = _layout_names(self.layout, self.keypoint_names)
        object.__setattr__(self, "keypoint_names", names)
        check_shape("track_ids", self.track_ids, (None,))
        n = len(self.track_ids)
        if n == 0 or len(np.unique(self.track_ids)) != n:
            raise ValueRangeError("track_ids: expected at least one id, all different")
        object.__setattr__(self, "track_ids", np.asarray(self.track_ids, dtype=np.int64))
        check_shape("keypoints", self.keypoints, (n, None, len(names), 3))
        check_finite("keypoints", self.keypoints)
        check_range("keypoints confidence", self.keypoints[..., 2], 0.0, 1.0)
        t = self.keypoints.shape[1]
        check_shape("boxes", self.boxes, (n, t, 4))
        check_shape("main_score", self.main_score, (n,))
        check_finite("main_score", self.main_score)
        if int(self.main) not in set(self.track_ids.tolist()):
            raise ValueRangeError(f"main: {self.main} is not one of the track ids {self.track_ids.tolist()}")
        object.__setattr__(self, "main", int(self.main))
        if self.fps <= 0:
            raise ValueRangeError(f"fps must be positive, got {self.fps}")
        size = _check_image_size(tuple(self.image_size))
        object.__setattr__(self, "image_size", size)
        _check_frames("frame_indices", self.frame_indices, t)
        if self.labels is not None:
            check_shape("labels", self.labels, (t, size[1], size[0]))
            if isinstance(self.labels, MaskFrames):
                top = int(self.labels.lut.max())  # checked without decoding (see MaskFrames)
            else:
                top = int(self.labels.max(initial=0))
            if self.labels.dtype != np.uint8 or top > n:
                raise ValueRangeError(f"labels: expected uint8 values 0..{n}")
        if self.keypoints3d is not None:
            check_shape("keypoints3d", self.keypoints3d, (n, t, len(names), 3))
            object.__setattr__(self, "keypoints3d", self.keypoints3d.astype(np.float32))

    @property
    def num_frames(self) -> int:
        return self.keypoints.shape[1]

    def index(self, track_id: int) -> int:
        """The row of ``track_id``; raises :class:`ValueRangeError` listing the ids found."""
        rows = np.nonzero(self.track_ids == int(track_id))[0]
        if len(rows) == 0:
            raise ValueRangeError(f"no person with id {track_id}; the ids found: {self.track_ids.tolist()}")
        return int(rows[0])

    def person(self, track_id: int) -> "Detections":
        """The :class:`Detections` of one person (their keypoints, mask and 3D keypoints)."""
        i = self.index(track_id)
        return Detections(
            keypoints=self.keypoints[i],
            layout=self.layout,
            image_size=self.image_size,
            fps=self.fps,
            frame_indices=self.frame_indices,
            masks=None if self.labels is None else _person_masks(self.labels, i + 1),
            keypoints3d=None if self.keypoints3d is None else self.keypoints3d[i],
        )

    def everyone_masks(self):
        """(T, H, W) bool masks of every person (where ``labels`` is not 0), or None without labels."""
        if self.labels is None:
            return None
        return self.labels.nonzero_masks() if isinstance(self.labels, MaskFrames) else self.labels > 0

    def summary(self) -> list[dict[str, Any]]:
        """Per person: id, frames seen, first and last frame seen, mean box height (pixels), main score."""
        rows = []
        for i, tid in enumerate(self.track_ids.tolist()):
            seen = np.nonzero((self.keypoints[i, ..., 2] > 0).any(axis=1))[0]
            heights = self.boxes[i, seen, 3] - self.boxes[i, seen, 1]
            rows.append(
                {
                    "id": tid,
                    "frames": len(seen),
                    "first": int(seen[0]) if len(seen) else None,
                    "last": int(seen[-1]) if len(seen) else None,
                    "mean_height_px": round(float(np.nanmean(heights)), 1) if len(seen) else 0.0,
                    "main_score": round(float(self.main_score[i]), 4),
                    "main": tid == self.main,
                }
            )
        return rows


@dataclass(frozen=True)
class Motion(Record):
    """A body-model motion: per-frame parameters and the resulting 3D joints.

    body_model: ``anny``, ``smpl`` or ``smplx``; with ``joint_names`` it fixes J (the fitting joints) and S.
    fps: frames per second.
    frame_indices: (T,) int64 source frame index of each frame.
    pose: (T, J, 3) rotation vectors (radians): ``pose[:, 0]`` the global orientation in the world frame, the
        rest each fitting joint's rotation relative to its parent (``monocap.body.base``).
    shape: (T, S) shape parameters (Anny: 6 phenotypes in [0, 1]; SMPL / SMPL-X: 10 betas).
    translation: (T, 3) world position of the root (pelvis) joint, metres.
    joint_names: names of the N rows of ``joints_world`` / ``joints_cam``.
    joints_world: (T, N, 3) joints in the world frame, metres.
    joints_cam: optional (T, N, 3) the same joints in the camera frame, metres.
    K: optional (3, 3) intrinsics of the camera the motion was fitted in.
    vertices_cam: optional (T, V, 3) float32 body-model vertices in the camera frame, metres.
    faces: optional (F, 3) int64 triangles of the vertices.
    observed: optional (T,) bool, whether the person was detected in the frame (their torso keypoints); the
    fit fills the other frames from their neighbours (held still before the first and after the last).
    """

    KIND: ClassVar[str] = "motion"
    ARRAYS: ClassVar[tuple[str, ...]] = (
        "frame_indices",
        "pose",
        "shape",
        "translation",
        "joints_world",
        "joints_cam",
        "K",
        "vertices_cam",
        "faces",
        "observed",
    )

    body_model: str
    fps: float
    frame_indices: np.ndarray
    pose: np.ndarray
    shape: np.ndarray
    translation: np.ndarray
    joint_names: tuple[str, ...]
    joints_world: np.ndarray
    joints_cam: np.ndarray | None = None
    K: np.ndarray | None = None
    vertices_cam: np.ndarray | None = None
    faces: np.ndarray | None = None
    observed: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = len(self.pose)
        if self.observed is not None:
            check_shape("observed", self.observed, (t,))
            object.__setattr__(self, "observed", np.asarray(self.observed, dtype=bool))
        if self.vertices_cam is not None:
            check_shape("vertices_cam", self.vertices_cam, (t, None, 3))
            if self.faces is None:
                raise ShapeError("vertices_cam needs faces")
            check_shape("faces", self.faces, (None, 3))
        if self.fps <= 0:
            raise ValueRangeError(f"fps must be positive, got {self.fps}")
        check_shape("pose", self.pose, (t, None, 3))
        check_shape("shape", self.shape, (t, None))
        check_shape("translation", self.translation, (t, 3))
        n = len(self.joint_names)
        check_shape("joints_world", self.joints_world, (t, n, 3))
        if self.joints_cam is not None:
            check_shape("joints_cam", self.joints_cam, (t, n, 3))
        if self.K is not None:
            check_shape("K", self.K, (3, 3))
        _check_frames("frame_indices", self.frame_indices, t)
        for name in ("pose", "shape", "translation", "joints_world", "joints_cam", "K"):
            value = getattr(self, name)
            if value is not None:
                check_finite(name, value)
        object.__setattr__(self, "joint_names", tuple(self.joint_names))

    @property
    def num_frames(self) -> int:
        return len(self.pose)
