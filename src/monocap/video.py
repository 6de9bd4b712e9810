"""Video input and output.

A *video* is any of: a container file (mp4, avi, mov, mkv, webm, ...), a folder of images (png, jpg, jpeg,
bmp, tif, tiff; frames in natural filename order, so ``img2.png`` comes before ``img10.png``), or a single image
(a one-frame video). Frames are numpy arrays ``(H, W, 3)`` uint8 RGB.

``open_video`` probes the source and fixes the frame selection (start, stop, stride or a target fps) as a
:class:`monocap.types.Video`; ``iter_frames`` decodes exactly those frames; ``write_video`` encodes H.264 mp4.
"""

import re
from collections.abc import Iterable, Iterator
from fractions import Fraction
from pathlib import Path

import numpy as np

from monocap.errors import ValueRangeError, VideoError
from monocap.types import Video

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
DEFAULT_IMAGE_FPS = 30.0


def natural_key(path: Path) -> list:
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", path.name)]


def list_images(folder: Path) -> list[Path]:
    """The image files of ``folder`` in natural filename order."""
    return sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()), key=natural_key)


def _read_image(path: Path) -> np.ndarray:
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise VideoError(f"{path}: cannot read image (unsupported or corrupt file)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _probe_container(path: Path) -> tuple[float, int, int, int]:
    """(fps, width, height, frame count) of a container: frames are counted by demuxing packets (the header's
    count is often missing or wrong) and the first frame is decoded to prove the stream decodes.
    Raises :class:`VideoError` for unreadable files and files with no video stream."""
    import av

    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise VideoError(f"{path}: no video stream")
            stream = container.streams.video[0]
            rate = stream.average_rate or stream.guessed_rate
            fps = float(rate) if rate else 0.0
            width, height = stream.codec_context.width, stream.codec_context.height
            count, decoded = 0, False
            for packet in container.demux(stream):
                if packet.size == 0:
                    continue
                count += 1
                if not decoded:
                    decoded = bool(packet.decode())
    except av.error.FFmpegError as err:
        raise VideoError(f"{path}: cannot decode video: {err}") from err
    if count and not decoded:
        raise VideoError(f"{path}: no frame of the video could be decoded")
    if count == 0:
        raise VideoError(f"{path}: the video has no frames")
    if fps <= 0:
        raise VideoError(f"{path}: the video does not state its frame rate")
    return fps, width, height, count


def open_video(
    path: str | Path,
    start: int = 0,
    stop: int | None = None,
    stride: int = 1,
    fps: float | None = None,
) -> Video:
    """Probe a video and select its frames ``range(start, stop, stride)``.

    fps: for an image folder or image, the frame rate of its frames (default 30). For a container file, a
        target rate: the stride becomes ``round(source_fps / fps)`` (give either ``fps`` or ``stride``).
    Raises :class:`VideoError` naming the source if it is missing, unreadable, empty, or the selection is.
    """
    path = Path(path)
    if not path.exists():
        raise VideoError(f"{path}: no such file or folder")
    if start < 0 or stride < 1 or (stop is not None and stop <= start):
        raise VideoError(f"{path}: invalid frame selection start={start} stop={stop} stride={stride}")
    if fps is not None and fps <= 0:
        raise VideoError(f"{path}: fps must be positive, got {fps}")
    if path.is_dir():
        images = list_images(path)
        if not images:
            raise VideoError(f"{path}: the folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
        first = _read_image(images[0])
        kind, count, source_fps = "images", len(images), fps or DEFAULT_IMAGE_FPS
        height, width = first.shape[:2]
    elif path.suffix.lower() in IMAGE_SUFFIXES:
        first = _read_image(path)
        kind, count, source_fps = "image", 1, fps or DEFAULT_IMAGE_FPS
        height, width = first.shape[:2]
    else:
        source_fps, width, height, count = _probe_container(path)
        kind = "file"
        if fps is not None:
            if stride != 1:
                raise VideoError(f"{path}: give either fps or stride, not both")
            if fps > source_fps + 1e-6:
                raise VideoError(f"{path}: target fps {fps} exceeds the source's {source_fps:.3f}")
            stride = max(1, round(source_fps / fps))
    stop = count if stop is None else min(stop, count)
    indices = np.arange(start, stop, stride, dtype=np.int64)
    if len(indices) == 0:
        raise VideoError(f"{path}: no frames selected (the source has {count}, start={start})")
    return Video(
        source=str(path),
        kind=kind,
        fps=source_fps / stride,
        width=int(width),
        height=int(height),
        start=start,
        stop=int(stop),
        stride=stride,
        source_fps=float(source_fps),
        frame_indices=indices,
        timestamps=indices / source_fps,
    )


def iter_frames(video: Video) -> Iterator[np.ndarray]:
    """Decode the selected frames of ``video`` in order, as (H, W, 3) uint8 RGB arrays."""
    for _, frame in read_frames(video):
        yield frame


def read_frames(video: Video, wanted: set[int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """(t, frame) for the selected frames ``t`` of ``video`` in ``wanted`` (default all), in order, as (H, W, 3)
    uint8 RGB; a file is decoded (with FFmpeg's frame threads) only up to the last frame wanted, and only the
    wanted frames are converted to RGB."""
    path = Path(video.source)
    selected = [int(i) for i in video.frame_indices]
    rows = range(len(selected)) if wanted is None else sorted(t for t in wanted if 0 <= t < len(selected))
    if not rows:
        return
    if video.kind == "image":
        yield 0, _read_image(path)
        return
    if video.kind == "images":
        images = list_images(path)
        for t in rows:
            frame = _read_image(images[selected[t]])
            if frame.shape[:2] != (video.height, video.width):
                raise VideoError(
                    f"{images[selected[t]]}: size {frame.shape[1]}x{frame.shape[0]} differs from the first"
                )
            yield t, frame
        return
    import av

    row_of = {selected[t]: t for t in rows}  # source frame index -> row
    last = max(row_of)
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"  # frame threads: the decoded pixels are the same
            for index, frame in enumerate(container.decode(stream)):
                if index > last:
                    break
                if index in row_of:
                    yield row_of[index], frame.to_ndarray(format="rgb24")
    except av.error.FFmpegError as err:
        raise VideoError(f"{path}: decoding failed: {err}") from err


def prefetched(items: Iterable, depth: int = 4) -> Iterator:
    """``items`` produced in a background thread, at most ``depth`` ahead of the consumer, so that producing
    (decoding, drawing: numba, OpenCV and PyAV release the GIL) overlaps consuming (encoding) on two cores.
    The producer's exception is raised in the consumer; closing the iterator early stops the producer."""
    import queue
    import threading

    done = object()
    buffer: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def produce() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        buffer.put((item, None), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            buffer.put((done, None))
        except BaseException as err:  # handed to the consumer, which raises it
            buffer.put((done, err))

    worker = threading.Thread(target=produce, name="monocap-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            item, err = buffer.get()
            if item is done:
                if err is not None:
                    raise err
                return
            yield item
    finally:
        stop.set()
        while worker.is_alive():
            try:
                buffer.get_nowait()
            except queue.Empty:
                worker.join(timeout=0.05)


class Beside:
    """Calls ``fn(*args)`` in one background thread, in the order submitted, at most ``depth`` calls waiting
    (a caller that gets further ahead waits), so that work on each decoded frame (OpenCV lets go of the GIL)
    runs beside the stage that decodes them: prefetched's counterpart, for consumers.

    Use as a context manager. The first exception a call raises is raised in the caller, at a later
    :meth:`submit` or on leaving the block, and no later call runs; when the block itself raises, the calls
    not started are dropped and its exception is the one that propagates. ``depth`` bounds the memory: at most
    that many frames wait.
    """

    def __init__(self, fn, depth: int = 4, name: str = "monocap-beside") -> None:
        from collections import deque
        from concurrent.futures import ThreadPoolExecutor

        if depth < 1:
            raise ValueRangeError(f"depth must be at least 1, got {depth}")
        self._fn, self._depth = fn, depth
        self._pool = ThreadPoolExecutor(1, thread_name_prefix=name)
        self._pending: deque = deque()
        self._failed = False

    def _call(self, *args) -> None:
        if self._failed:  # after a failure the later calls are skipped (the caller gets the failure)
            return
        try:
            self._fn(*args)
        except BaseException:
            self._failed = True
            raise

    def submit(self, *args) -> None:
        self._pending.append(self._pool.submit(self._call, *args))
        while self._pending and (len(self._pending) > self._depth or self._pending[0].done()):
            self._pending.popleft().result()

    def __enter__(self) -> "Beside":
        return self

    def __exit__(self, kind, err, tb) -> None:
        try:
            if kind is None:
                while self._pending:
                    self._pending.popleft().result()
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)


def write_video(
    path: str | Path, frames: Iterable[np.ndarray], fps: float, crf: int = 20, preset: str = "veryfast",
    x264_params: str = "",
) -> int:  # fmt: skip
    """Encode (H, W, 3) uint8 RGB frames to an H.264 mp4 (yuv420p; odd sizes are padded by one pixel).
    Written atomically: the file appears only when complete. Returns the number of frames written.
    preset: x264's speed preset (``superfast`` encodes 720p in 9 ms a frame here against 14 ms, the file 1.6
    times larger at the same quality); x264_params: more of x264's options (``key=value:...``), after the
    preset's."""
    import av
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.part.mp4")
    count = 0
    rate = Fraction(fps).limit_denominator(1001)
    try:
        with av.open(str(tmp), mode="w") as container:
            stream = None
            for frame in frames:
                if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
                    raise VideoError(f"{path}: frames must be (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
                h, w = frame.shape[:2]
                if stream is None:
                    stream = container.add_stream("libx264", rate=rate)
                    stream.width, stream.height = w + w % 2, h + h % 2
                    stream.pix_fmt = "yuv420p"
                    # No macroblock-tree rate control: with it, x264 read uninitialised memory here, so the
                    # same frames gave different files (up to 40 grey levels apart) depending on what the
                    # heap held (tests/test_video.py). One encoder thread, to keep the file bit-exact.
                    stream.options = {
                        "crf": str(crf),
                        "preset": preset,
                        "x264-params": "threads=1:lookahead-threads=1:sliced-threads=0:mbtree=0"
                        + (f":{x264_params}" if x264_params else ""),
                    }
                    stream.codec_context.thread_count = 1
                    stream.codec_context.time_base = 1 / rate
                if (h + h % 2, w + w % 2) != (stream.height, stream.width):
                    raise VideoError(f"{path}: frame {count} is {w}x{h}, the first was {stream.width}x{stream.height}")
                if h % 2 or w % 2:
                    frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
                # Convert to I420 here (OpenCV, bit-exact) rather than in libswscale, whose output varied
                # between runs on identical input.
                yuv = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2YUV_I420)
                video_frame = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
                video_frame.pts = count  # explicit timestamps (in 1/fps units): the same input gives the same file
                video_frame.time_base = 1 / rate
                for packet in stream.encode(video_frame):
                    container.mux(packet)
                count += 1
            if stream is None:
                raise VideoError(f"{path}: no frames to write")
            for packet in stream.encode():
                container.mux(packet)
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return count
