"""Keeping the detector on one person: the main person of a video is the first one tracked.

A single-person tracker (MediaPipe's) jumps to whoever is most visible when its person is hidden or leaves,
and nothing in its output says so. Two cues tell the same person from another:

- **Where**: between consecutive frames a person's box moves by a fraction of its height (``box_jump``);
  after frames without the person, by about a box height per second more.
- **What they wear**: the colours of the torso and of the legs (``appearance``: hue-saturation-value
  histograms of the regions between the shoulder, hip and knee keypoints), compared by the Bhattacharyya
  coefficient (``similarity``, 1 for identical histograms).

:class:`IdentityGate` combines them: a detection within reach of the person's last box is the same person unless
its clothes clearly differ; a detection beyond it (a jump) is the same person only if its clothes match the
reference, the running mean of the person's accepted appearances. Until that reference is learnt (the first
``warmup`` frames), a jump starts the track afresh: an early false detection does not lock the identity. When in doubt
the frame gets no detection: a gap is filled by the fit, another person's pose is not.

Online, the gate cannot take back what it let through before it knew better: a false detection in the first
frames (a small "person" in the background, before the real one is found) is emitted. :func:`drop_blips`
runs once over the whole clip afterwards and drops such short detections that link to no track around them.
"""

from dataclasses import dataclass, field

import numpy as np

from monocap.layout import COCO23_NAMES

_SHOULDERS = [COCO23_NAMES.index(n) for n in ("left_shoulder", "right_shoulder")]
_HIPS = [COCO23_NAMES.index(n) for n in ("left_hip", "right_hip")]
_KNEES = [COCO23_NAMES.index(n) for n in ("left_knee", "right_knee")]
#: Histogram bins of hue, saturation and value.
BINS = (8, 4, 4)
_N = BINS[0] * BINS[1] * BINS[2]


def person_box(keypoints: np.ndarray, min_conf: float = 0.3) -> tuple[float, float, float, float] | None:
    """(23, 3) keypoints -> the box (x0, y0, x1, y1) of the confident ones, pixels; None with fewer than 4."""
    good = keypoints[keypoints[:, 2] > min_conf]
    if len(good) < 4:
        return None
    (x0, y0), (x1, y1) = good[:, :2].min(0), good[:, :2].max(0)
    return float(x0), float(y0), float(x1), float(y1)


def box_jump(previous: tuple[float, float, float, float], box: tuple[float, float, float, float]) -> float:
    """Distance between the boxes' centres over the previous box's height (at least 10 pixels)."""
    (a0, b0, a1, b1), (c0, d0, c1, d1) = previous, box
    shift = np.hypot((c0 + c1 - a0 - a1) / 2, (d0 + d1 - b0 - b1) / 2)
    return float(shift / max(b1 - b0, 10.0))


def _region_histogram(frame: np.ndarray, top: np.ndarray, bottom: np.ndarray) -> np.ndarray | None:
    """Hue-saturation-value histogram (prod(BINS),) of an RGB frame's box between two pairs of points (2, 2):
    from the top pair's mean height to the bottom pair's, centred on the four points' mean x, as wide as 0.4 x
    its height (on the body whether the person faces the camera or is seen in profile); None if it is under 4
    pixels. Only the box is converted to HSV."""
    import cv2

    pts = np.concatenate([top, bottom])
    y0, y1 = top[:, 1].mean(), bottom[:, 1].mean()
    if y1 < y0:
        y0, y1 = y1, y0
    half = 0.2 * (y1 - y0)
    cx = pts[:, 0].mean()
    h, w = frame.shape[:2]
    xa, xb = int(np.clip(cx - half, 0, w)), int(np.clip(cx + half, 0, w))
    ya, yb = int(np.clip(y0, 0, h)), int(np.clip(y1, 0, h))
    if (xb - xa) * (yb - ya) < 4:
        return None
    patch = cv2.cvtColor(np.ascontiguousarray(frame[ya:yb, xa:xb]), cv2.COLOR_RGB2HSV).reshape(-1, 3).astype(int)
    hue = patch[:, 0] * BINS[0] // 180  # OpenCV's hue is 0..179
    sat, val = patch[:, 1] * BINS[1] // 256, patch[:, 2] * BINS[2] // 256
    hist = np.bincount((hue * BINS[1] + sat) * BINS[2] + val, minlength=_N).astype(float)
    return hist / hist.sum()


def appearance(frame: np.ndarray, keypoints: np.ndarray, min_conf: float = 0.3) -> np.ndarray | None:
    """(H, W, 3) uint8 RGB frame and (23, 3) keypoints -> (2 * prod(BINS),) the torso's histogram
    (shoulders to hips) then the legs' (hips to knees); a region whose keypoints are not confident gets
    zeros. None when neither region is seen."""
    parts = []
    for top, bottom in ((_SHOULDERS, _HIPS), (_HIPS, _KNEES)):
        seen = (keypoints[top + bottom, 2] > min_conf).all()
        hist = _region_histogram(frame, keypoints[top, :2], keypoints[bottom, :2]) if seen else None
        parts.append(np.zeros(_N) if hist is None else hist)
    if not any(p.any() for p in parts):
        return None
    return np.concatenate(parts)


def similarity(a: np.ndarray, b: np.ndarray) -> float | None:
    """Bhattacharyya coefficient of two appearances, averaged over the regions both have (0..1); None when
    they share none (no evidence either way)."""
    if a.shape != b.shape or len(a) % _N:
        raise ValueError(f"appearances must both be (k * {_N},), got {a.shape} and {b.shape}")
    scores = []
    for i in range(len(a) // _N):
        pa, pb = a[i * _N : (i + 1) * _N], b[i * _N : (i + 1) * _N]
        if pa.sum() > 0 and pb.sum() > 0:
            scores.append(float(np.sqrt(pa / pa.sum() * pb / pb.sum()).sum()))
    return float(np.mean(scores)) if scores else None


@dataclass
class IdentityGate:
    """Decides, frame by frame, whether a detection is the main person (see the module docstring).

    max_jump: box jump accepted from one frame to the next, in box heights, plus ``jump_per_lost_frame`` per
    frame the person has been lost, up to ``max_reach``; same_person: similarity above which clothes match
    (needed for a longer jump); different_person: similarity under which a detection within reach is someone
    else; learn: the reference's update rate; warmup: accepted frames averaged into the first reference
    (before that a jump starts the track afresh on the new detection)."""

    max_jump: float = 0.6
    jump_per_lost_frame: float = 0.05
    max_reach: float = 2.0
    same_person: float = 0.7
    different_person: float = 0.45
    learn: float = 0.05
    warmup: int = 10
    reference: np.ndarray | None = None
    box: tuple[float, float, float, float] | None = None
    lost: int = 0
    seen: int = 0
    _pending: tuple | None = field(default=None, repr=False)

    def check(self, frame: np.ndarray, keypoints: np.ndarray) -> bool:
        """Whether (23, 3) ``keypoints`` detected on ``frame`` are the main person; records the decision but
        changes no state (call :meth:`commit` with the detection kept, or :meth:`miss`)."""
        box = person_box(keypoints)
        if box is None:
            return False
        look = appearance(frame, keypoints)
        match = similarity(look, self.reference) if look is not None and self.reference is not None else None
        reach = min(self.max_jump + self.jump_per_lost_frame * self.lost, self.max_reach)
        if self.box is None or self.seen < self.warmup:
            ok, restart = True, self.box is not None and box_jump(self.box, box) > reach
        elif box_jump(self.box, box) <= reach:  # where the person was (or could have walked to since)
            ok, restart = match is None or match >= self.different_person, False
        else:  # a jump: the clothes must match
            ok, restart = match is not None and match >= self.same_person, False
        self._pending = (box, look, match, restart) if ok else None
        return ok

    def commit(self) -> None:
        """Keep the detection that :meth:`check` last accepted: it becomes the last box and updates the
        reference appearance."""
        if self._pending is None:
            raise ValueError("commit() without a detection accepted by check()")
        (box, look, match, restart), self._pending = self._pending, None
        if restart:  # a jump before the person's clothes are known: follow the new detection from scratch
            self.reference, self.seen = None, 0
        self.box, self.lost = box, 0
        learn = self.seen < self.warmup or (match is not None and match >= self.same_person)
        if look is not None and learn:  # only clear matches teach the reference, so that it cannot drift
            if self.reference is None:
                self.reference = look
            else:
                rate = 1.0 / (self.seen + 1) if self.seen < self.warmup else self.learn
                self.reference = (1 - rate) * self.reference + rate * look
            self.seen += 1

    def miss(self) -> None:
        """No detection of the main person in this frame."""
        self._pending = None
        self.lost += 1


def _links(a: tuple[float, float, float, float], b: tuple[float, float, float, float], gap: int, reach) -> bool:
    """Whether box ``b``, ``gap`` frames after box ``a``, can be the same person: within ``reach(gap)`` box
    heights (of the taller box) and of a height within a factor 2."""
    ha, hb = max(a[3] - a[1], 10.0), max(b[3] - b[1], 10.0)
    shift = np.hypot((b[0] + b[2] - a[0] - a[2]) / 2, (b[1] + b[3] - a[1] - a[3]) / 2)
    return bool(shift / max(ha, hb) <= reach(gap) and max(ha, hb) <= 2.0 * min(ha, hb))


def drop_blips(keypoints: np.ndarray, min_frames: int = 8, gate: IdentityGate | None = None) -> np.ndarray:
    """(T, 23, 3) keypoints of a clip -> a copy in which short runs of detections that belong to no track
    get confidence 0.

    Frames with a person box (:func:`person_box`) are split into runs: consecutive detections (gaps
    allowed) whose boxes link, within the gate's reach (``max_jump`` plus ``jump_per_lost_frame`` per frame
    between them, up to ``max_reach`` box heights) and of comparable height. When some run has at least
    ``min_frames`` detections, the runs shorter than that are dropped: they jumped from the person's track
    (or to it) and are seen only briefly, as false detections are. Runs of ``min_frames`` or more are kept
    wherever they are (someone who left and came back elsewhere), and a clip with no such run is kept whole."""
    if keypoints.ndim != 3 or keypoints.shape[1:] != (len(COCO23_NAMES), 3):
        raise ValueError(f"keypoints must be (T, {len(COCO23_NAMES)}, 3), got {keypoints.shape}")
    gate = gate or IdentityGate()

    def reach(gap: int) -> float:
        return min(gate.max_jump + gate.jump_per_lost_frame * (gap - 1), gate.max_reach)

    boxes = [person_box(k) for k in keypoints]
    runs: list[list[int]] = []
    for i, box in enumerate(boxes):
        if box is None:
            continue
        if runs and _links(boxes[runs[-1][-1]], box, i - runs[-1][-1], reach):
            runs[-1].append(i)
        else:
            runs.append([i])
    out = keypoints.copy()
    if any(len(run) >= min_frames for run in runs):
        for run in runs:
            if len(run) < min_frames:
                out[run] = 0
    return out
