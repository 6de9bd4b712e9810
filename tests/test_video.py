import av
import cv2
import numpy as np
import pytest

from monocap.errors import VideoError
from monocap.video import iter_frames, open_video, write_video


def _frames(n=12, h=48, w=64):
    """Frames whose mean brightness encodes their index, so decoding order can be checked after lossy coding."""
    return [np.full((h, w, 3), 10 + 20 * i, dtype=np.uint8) for i in range(n)]


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    path = tmp_path_factory.mktemp("v") / "clip.mp4"
    assert write_video(path, _frames(), fps=24.0) == 12
    return path


def test_write_then_read_h264(clip):
    with av.open(str(clip)) as c:
        assert c.streams.video[0].codec_context.name == "h264"
    v = open_video(clip)
    assert (v.kind, v.num_frames, v.width, v.height) == ("file", 12, 64, 48)
    assert v.fps == pytest.approx(24.0)
    means = [f.mean() for f in iter_frames(v)]
    np.testing.assert_allclose(means, [10 + 20 * i for i in range(12)], atol=3)


def test_frame_selection(clip):
    v = open_video(clip, start=2, stop=11, stride=3)
    assert v.frame_indices.tolist() == [2, 5, 8]
    assert v.fps == pytest.approx(8.0)
    np.testing.assert_allclose(v.timestamps, [2 / 24, 5 / 24, 8 / 24])
    means = [f.mean() for f in iter_frames(v)]
    np.testing.assert_allclose(means, [50, 110, 170], atol=3)
    assert open_video(clip, fps=12).stride == 2
    with pytest.raises(VideoError, match="exceeds"):
        open_video(clip, fps=60)
    with pytest.raises(VideoError, match="no frames selected"):
        open_video(clip, start=40)


def test_odd_sizes_are_padded(tmp_path):
    write_video(tmp_path / "odd.mp4", _frames(3, h=31, w=45), fps=10)
    v = open_video(tmp_path / "odd.mp4")
    assert (v.width, v.height) == (46, 32)


def test_image_folder_natural_order_and_single_image(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in (1, 2, 10):
        cv2.imwrite(str(folder / f"img{i}.png"), np.full((20, 30, 3), i * 20, np.uint8))
    (folder / "notes.txt").write_text("ignored")
    v = open_video(folder, fps=5)
    assert (v.kind, v.num_frames, v.fps, v.width, v.height) == ("images", 3, 5.0, 30, 20)
    assert [int(f[0, 0, 0]) for f in iter_frames(v)] == [20, 40, 200]
    one = open_video(folder / "img2.png")
    assert (one.kind, one.num_frames) == ("image", 1)
    assert next(iter_frames(one)).shape == (20, 30, 3)


def test_bad_videos_give_clear_errors(tmp_path):
    with pytest.raises(VideoError, match="no such file"):
        open_video(tmp_path / "missing.mp4")
    (tmp_path / "junk.mp4").write_bytes(b"\x00" * 1000)
    with pytest.raises(VideoError, match="junk.mp4: cannot decode"):
        open_video(tmp_path / "junk.mp4")
    (tmp_path / "empty").mkdir()
    with pytest.raises(VideoError, match="holds no images"):
        open_video(tmp_path / "empty")
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(VideoError, match="cannot read image"):
        open_video(tmp_path / "bad.png")
    with av.open(str(tmp_path / "zero.mp4"), mode="w") as c:
        s = c.add_stream("libx264", rate=24)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
    with pytest.raises(VideoError, match="zero.mp4"):
        open_video(tmp_path / "zero.mp4")
    with pytest.raises(VideoError, match="no frames to write"):
        write_video(tmp_path / "none.mp4", [], fps=24)
    assert not (tmp_path / "none.mp4").exists()


def test_truncated_video_fails_clearly(clip, tmp_path):
    data = clip.read_bytes()
    (tmp_path / "cut.mp4").write_bytes(data[: len(data) // 3])

    def decode_all():
        return list(iter_frames(open_video(tmp_path / "cut.mp4")))

    with pytest.raises(VideoError, match="cut.mp4"):
        decode_all()


def test_prefetched_keeps_order_raises_the_producers_error_and_stops_when_closed():
    import threading

    from monocap.video import prefetched

    assert list(prefetched(iter(range(50)), depth=3)) == list(range(50))

    def failing():
        yield 1
        raise ValueError("frame 2 is corrupt")

    it = prefetched(failing())
    assert next(it) == 1
    with pytest.raises(ValueError, match="frame 2 is corrupt"):
        next(it)
    produced = []

    def endless():
        while True:
            produced.append(1)
            yield len(produced)

    it = prefetched(endless(), depth=2)
    assert next(it) == 1
    it.close()
    count = len(produced)
    assert count <= 5 and not any(t.name == "monocap-prefetch" for t in threading.enumerate())


def test_beside_calls_in_order_bounds_the_backlog_and_raises_the_first_error():
    import threading
    import time

    from monocap.errors import ValueRangeError
    from monocap.video import Beside

    seen, waiting, worker = [], [], set()

    def slow(i):
        worker.add(threading.current_thread().name)
        time.sleep(0.002)
        seen.append(i)

    with Beside(slow, depth=3) as beside:
        for i in range(40):
            beside.submit(i)
            waiting.append(i + 1 - len(seen))  # submitted, not yet done
    assert seen == list(range(40)) and max(waiting) <= 3  # in order, at most depth calls unfinished
    assert worker and not worker & {threading.current_thread().name}

    def failing(i):
        if i == 2:
            raise ValueError("frame 2 is corrupt")
        seen.append(i)

    def feed(beside, count, then=None):
        for i in range(count):
            beside.submit(i)
        if then is not None:
            raise then

    seen.clear()
    with pytest.raises(ValueError, match="frame 2 is corrupt"), Beside(failing, depth=1) as beside:
        feed(beside, 20)
    assert seen == [0, 1]  # raised at a later submit: nothing after the failure ran
    # the block's own error wins, and calls not started are dropped
    seen.clear()
    with pytest.raises(KeyError), Beside(slow, depth=10) as beside:
        feed(beside, 10, KeyError("the detector failed"))
    assert len(seen) < 10
    with pytest.raises(ValueRangeError, match="depth"):
        Beside(slow, depth=0)


def test_encoding_is_bit_exact_whatever_the_heap_holds(tmp_path):
    """The same frames give the same file, even when freed memory holds garbage (x264's macroblock-tree rate
    control read uninitialised memory here, so identical renders decoded up to 40 grey levels apart)."""
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (120, 100, 3), dtype=np.uint8), (5, 5), 0)
    frames = []
    for i in range(20):  # a textured patch sliding over grey, with sensor noise, like the synthetic renders
        frame = np.full((240, 320, 3), 128.0)
        frame[60:180, 40 + 8 * i : 140 + 8 * i] = texture
        frames.append(np.clip(frame + rng.normal(0, 4, frame.shape), 0, 255).astype(np.uint8))
    files = []
    for k in range(5):
        # Freed blocks full of random bytes, which the encoder's next allocations reuse (one large block first
        # raises glibc's mmap threshold, so the smaller ones come from the heap and are not zeroed on reuse).
        big = rng.random(4 * 10**6)
        del big
        garbage = [rng.random(10**5 * (1 + i % 7)) for i in range(60)]
        del garbage
        path = tmp_path / f"clip{k}.mp4"
        write_video(path, iter(frames), fps=30.0, crf=23)
        files.append(path.read_bytes())
    assert all(f == files[0] for f in files[1:])
