"""Every person in a video, each followed with a stable identity (``monocap detect --people``).

Sizes: a person's size is their box's longer side (:func:`box_size`), so that the gates hold whether they stand
or lie; "box heights" below are in these units.

Per frame:

1. **Find everyone**: MoveNet MultiPose (:mod:`monocap.detect.movenet`) gives every person's box and 17
   keypoints at an input of ``movenet_size`` pixels; every ``search_every`` frames, and every frame while a
   tracked person is small, also at ``search_size``, which finds smaller, farther people (each size loses
   people of the other's scale; the two are merged, the better scored of overlapping finds kept).
2. **Link to tracks**: the Hungarian assignment (``scipy.optimize.linear_sum_assignment``) of people to tracks,
   on a cost of box overlap with the track's predicted box (its last box moved by its velocity), the jump of the
   box centre in box heights and the clothes' similarity (the torso and leg colour histograms of
   :mod:`monocap.detect.identity`). A pair is allowed only within reach (``max_jump`` box heights, plus
   ``jump_per_lost_frame`` for every frame the track has missed its person, up to ``max_reach``), with a box
   height within ``max_growth`` of the track's (more after missed frames), and when the clothes do not clearly
   differ (similarity under ``different_clothes``; on the crowd suite the same person's frames score 0.75 or
   more in 95% of frames, other people 0.54 or less). A person left over is first offered to the tracks that lost theirs
   (re-identification by clothes, ``same_clothes``, at any distance), else starts a new track.
3. **Landmarks per track**: each track runs its own stream of BlazePose's landmark model
   (:mod:`monocap.detect.landmark_model`: MediaPipe's model and steps, run directly), so that every person gets
   the same 33 landmarks (as 23 keypoints), 3D keypoints and mask as the single-person detector. The stream's
   region follows the person through the model's own landmarks, as MediaPipe's does; it starts, and restarts,
   from MoveNet's keypoints of the person. Its result must agree with MoveNet's keypoints of that person (else
   it has latched onto someone next to them, and restarts from MoveNet's); when nothing agrees, MoveNet's 17
   keypoints stand in.
4. **Orientation**: when the model finds nobody where MoveNet sees a person (upside down, lying, a
   cartwheel), the region is retried turned by 90, 180 and 270 degrees; the region then follows the person's
   own orientation from the landmarks.

Once the clip is done, fragments of one person are joined (:func:`stitch`: a track that starts within
``stitch_seconds`` of another's end, within reach and not in other clothes).

MoveNet runs every ``find_every`` frames and whenever a stream has lost its person; in between (and for
``recover_frames`` frames after MoveNet last saw a person), each stream follows its person from its own last
landmarks, as long as the result stays within reach, its torso does not jump (``torso_shift``), it is not
someone another track has, and it does not wear other clothes. At
the end, tracks with fewer than ``min_track_frames`` detections are dropped, the rest numbered 0, 1, ... in
order of appearance, and the main subject chosen (:mod:`monocap.detect.subject`).
"""

import logging
from collections import deque
from collections.abc import Iterable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from monocap.detect.blazepose import blazepose_to_coco23, blazepose_world_to_coco23
from monocap.detect.identity import appearance, person_box, similarity
from monocap.detect.landmark_model import LandmarkModel, LandmarkStream, region_from_keypoints
from monocap.detect.mediapipe_pose import DetectionError
from monocap.detect.movenet import Candidate, MoveNet
from monocap.errors import ValueRangeError
from monocap.layout import COCO17_NAMES, COCO23_NAMES, LAYOUT_COCO23, flip_indices
from monocap.types import Detections, MaskFrames, MaskFramesBuilder, Tracks, Video

log = logging.getLogger(__name__)

#: Changes whenever the detections this module gives change (benchmarks keep detections under it).
DETECTOR_VERSION = "people-2"

_K = len(COCO23_NAMES)
_FLIP17 = list(flip_indices(COCO17_NAMES))
_NO_WORLD = np.full((_K, 3), np.nan, np.float32)
_NO_WORLD.setflags(write=False)
_BIG = 1e6


@dataclass(frozen=True)
class PeopleConfig:
    """Options of :func:`detect_people` (see the module docstring).

    find_every: MoveNet runs every this many frames (and whenever a track's stream has lost its person); in
    between, the streams follow their people alone;
    alone_every, alone_after: once ``alone_after`` finds in a row have seen one person, the one tracked, and
    nobody else, MoveNet runs every ``alone_every`` frames until a find sees anyone else or the person is lost
    (one person's clip needs MoveNet only to notice someone coming; ``alone_every`` <= ``find_every`` turns
    it off);
    movenet_size, search_size, search_every, small_fraction: MoveNet's input sides, how often the larger
    runs, and the box height (over the image height, a running mean) of a tracked person under which it runs at
    every find;
    min_score: MoveNet's person score to consider a person; new_track_score: to start a track;
    recover_frames: frames a stream keeps following a person MoveNet misses; rotate: retry rotated regions;
    agree: the stream's keypoints must lie within this many box heights (median) of MoveNet's; torso_shift: in
    the frames a stream follows its person alone, their torso may move this many box heights from its last
    place (and the track's velocity);
    max_jump, jump_per_lost_frame, max_reach: the reach of a track (box heights); max_growth,
    growth_per_lost_frame: the box height ratio allowed from one frame to the next, and the more per frame
    the track has missed its person (up to 2.5; 2.5 when the clothes match); same_clothes: similarity at
    which a person beyond reach is re-identified; different_clothes: similarity under which a person within
    reach is someone else, unless the box overlaps the predicted one by ``sure_overlap`` (a person turning
    shows other clothes); learn: the clothes reference's update rate (for matches over ``different_clothes``);
    warmup: frames averaged into it first;
    min_track_frames: a track detected in fewer frames is dropped; stitch_seconds: the longest gap over which
    two tracks are joined afterwards, stitch_clothes the clothes' similarity they need (:func:`stitch`);
    masks, mask_threshold: the person masks (on the model's soft mask); min_presence: the landmark model's
    person flag; smooth_landmarks: MediaPipe's filters (:mod:`monocap.detect.landmark_model`).
    """

    movenet_size: int = 256
    search_size: int = 512
    find_every: int = 2
    alone_every: int = 6
    alone_after: int = 3
    search_every: int = 15
    small_fraction: float = 0.3
    min_score: float = 0.25
    new_track_score: float = 0.35
    recover_frames: int = 5
    rotate: bool = True
    agree: float = 0.1
    torso_shift: float = 0.08
    max_jump: float = 0.6
    jump_per_lost_frame: float = 0.05
    max_reach: float = 2.0
    max_growth: float = 1.4
    growth_per_lost_frame: float = 0.05
    same_clothes: float = 0.7
    sure_overlap: float = 0.5
    different_clothes: float = 0.6
    learn: float = 0.05
    warmup: int = 10
    min_track_frames: int = 8
    stitch_seconds: float = 3.0
    stitch_clothes: float = 0.3
    masks: bool = True
    mask_threshold: float = 0.5
    min_presence: float = 0.5
    smooth_landmarks: bool = True

    def __post_init__(self) -> None:
        if min(self.find_every, self.search_every, self.min_track_frames, self.alone_after) < 1:
            raise ValueError("find_every, search_every, min_track_frames and alone_after must be at least 1")
        if self.alone_every > self.find_every and self.alone_every % self.find_every:
            raise ValueError(f"alone_every ({self.alone_every}) must be a multiple of find_every ({self.find_every})")


@dataclass(frozen=True)
class Seen:
    """One track's detection in one frame: keypoints (23, 3), world (23, 3) (NaN where none), soft mask (h, w)
    float32 over the frame's pixels ``mask_box`` (x0 y0 x1 y1) or None."""

    keypoints: np.ndarray
    world: np.ndarray
    mask: np.ndarray | None
    mask_box: tuple[int, int, int, int] = (0, 0, 0, 0)


def box_size(box) -> float:
    """A box's (x0, y0, x1, y1) longer side, at least 10 pixels: the person's size whether they stand or lie
    (every "box heights" in this module is in these units)."""
    return max(float(box[2] - box[0]), float(box[3] - box[1]), 10.0)


def box_jump(previous, box) -> float:
    """The distance between two boxes' centres over the previous box's size (:func:`box_size`)."""
    shift = np.hypot(
        (box[0] + box[2] - previous[0] - previous[2]) / 2, (box[1] + box[3] - previous[1] - previous[3]) / 2
    )
    return float(shift / box_size(previous))


def box_iou(a, b) -> float:
    """Intersection over union of two boxes (x0, y0, x1, y1)."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    inter = w * h
    return float(inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter))


def agrees(keypoints: np.ndarray, candidate: Candidate, threshold: float, min_conf: float = 0.3) -> bool:
    """Whether (23, 3) keypoints are of the person MoveNet found: their median distance to MoveNet's keypoints
    (those confident in both, at least 4), or to MoveNet's keypoints with left and right exchanged (MoveNet
    swaps sides more often than BlazePose: its swap must not reject a good stream), is under ``threshold`` x
    the box's size; with fewer shared keypoints, whether their box overlaps MoveNet's by half."""
    size = box_size(candidate.box)
    for theirs in (candidate.keypoints, candidate.keypoints[_FLIP17]):
        both = (keypoints[:17, 2] > min_conf) & (theirs[:, 2] > min_conf)
        if both.sum() < 4:
            box = person_box(keypoints)
            return box is not None and box_iou(box, candidate.box) > 0.5
        if float(np.median(np.linalg.norm(keypoints[:17][both, :2] - theirs[both, :2], axis=1))) < threshold * size:
            return True
    return False


def same_person(a: np.ndarray, b: np.ndarray, threshold: float, min_conf: float = 0.3) -> bool:
    """Whether two (23, 3) detections are of one person: the median distance of the keypoints confident in both
    (at least 4) is under ``threshold`` x the taller box's height."""
    both = (a[:, 2] > min_conf) & (b[:, 2] > min_conf)
    if both.sum() < 4:
        return False
    height = max([box_size(box) for box in (person_box(a), person_box(b)) if box is not None] + [10.0])
    return float(np.median(np.linalg.norm(a[both, :2] - b[both, :2], axis=1))) < threshold * height


def _padded(candidate: Candidate) -> np.ndarray:
    """MoveNet's (17, 3) keypoints as (23, 3) ``coco23`` (the feet unseen)."""
    out = np.zeros((_K, 3), np.float32)
    out[:17] = candidate.keypoints
    return out


@dataclass
class _Track:
    id: int
    box: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))
    lost: int = 0
    seen: int = 0
    reference: np.ndarray | None = None
    stream: LandmarkStream | None = None
    keypoints: np.ndarray | None = None  # (23, 3) the last detection
    height: float = 0.0  # running mean of the box size (a half-hidden person's box is short for a while)

    def predicted(self) -> np.ndarray:
        shift = self.velocity * (self.lost + 1)
        return self.box + np.r_[shift, shift]


class PeopleTracker:
    """The state that links frames: the detectors, the tracks and their streams."""

    def __init__(self, config: PeopleConfig, width: int, height: int, fps: float, movenet=None, search=None,
                 model=None) -> None:  # fmt: skip
        """``movenet``, ``search`` (callables: RGB frame -> list of :class:`Candidate`) and ``model`` (a
        :class:`LandmarkModel`) default to the real detectors; tests pass scripted ones."""
        self.config, self.width, self.height, self.fps = config, width, height, fps
        self.movenet = movenet or MoveNet(config.movenet_size, config.min_score)
        self.search = (
            search
            if search is not None
            else (MoveNet(config.search_size, config.min_score) if config.search_size else None)
        )
        self.model = model or LandmarkModel()
        self.tracks: list[_Track] = []
        self.frame = 0
        # MoveNet runs in a worker thread (both detectors release the GIL): every call goes through it, so its
        # interpreters are only ever used by that thread, and the next frame's scheduled finds start there while
        # this frame's landmarks run here (:meth:`prefetch`). Same calls, same results, in less time.
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="monocap-movenet")
        self._ahead: dict[tuple[str, int], Future] = {}
        self._alone = 0  # finds in a row that saw one person, the one tracked, and nobody else
        self.finds = 0  # MoveNet's finds so far (its runs at ``movenet_size``)

    def cadence(self) -> int:
        """Frames between MoveNet's scheduled finds now: ``alone_every`` while one person is followed alone
        (``alone_after`` finds in a row saw them and nobody else), else ``find_every``."""
        c = self.config
        return c.alone_every if c.alone_every > c.find_every and self._alone >= c.alone_after else c.find_every

    def close(self) -> None:
        """Stop the MoveNet worker (the tracker cannot step after this)."""
        self._worker.shutdown(wait=True, cancel_futures=True)
        self._ahead.clear()

    def prefetch(self, frame: np.ndarray, index: int) -> None:
        """Start MoveNet's finds on frame ``index`` (one :meth:`step` will get later; once per frame) when the
        schedule (``find_every``, ``search_every``) has them there; :meth:`step` takes them, or runs its own."""
        c = self.config
        every = self.cadence()
        if index % every or index < self.frame or ("movenet", index) in self._ahead:
            return
        self._ahead[("movenet", index)] = self._worker.submit(self.movenet, frame)
        if self.search is not None and index % c.search_every < every:
            self._ahead[("search", index)] = self._worker.submit(self.search, frame)

    def _run(self, name: str, detector, frame: np.ndarray) -> list[Candidate]:
        """``detector(frame)`` for this frame: the prefetched result, else run now (in the worker)."""
        future = self._ahead.pop((name, self.frame), None)
        if future is None:
            future = self._worker.submit(detector, frame)
        return future.result()

    def _stream(self) -> LandmarkStream:
        c = self.config
        return LandmarkStream(
            self.model, (self.width, self.height), self.fps, c.masks, c.smooth_landmarks, c.min_presence
        )

    # --- finding people ----------------------------------------------------------------------------------------
    def _candidates(self, frame: np.ndarray) -> list[Candidate]:
        """MoveNet's people; also at the larger input every ``search_every`` frames and whenever a tracked
        person is small (under ``small_fraction`` of the image height), where of two overlapping finds the
        better scored is kept."""
        c = self.config
        found = self._run("movenet", self.movenet, frame)
        self.finds += 1
        small = any(t.lost <= c.recover_frames and t.height < c.small_fraction * self.height for t in self.tracks)
        if self.search is not None and (small or self.frame % c.search_every < self.cadence()):
            for extra in self._run("search", self.search, frame):
                overlap = [i for i, cand in enumerate(found) if box_iou(extra.box, cand.box) >= 0.5]
                if not overlap:
                    found.append(extra)
                elif all(extra.score > found[i].score for i in overlap):
                    found = [cand for i, cand in enumerate(found) if i not in overlap] + [extra]
        return found

    def _cost(self, track: _Track, candidate: Candidate, look: np.ndarray | None) -> float:
        c = self.config
        predicted = track.predicted()
        reach = min(c.max_jump + c.jump_per_lost_frame * track.lost, c.max_reach)
        jump = box_jump(tuple(predicted), tuple(candidate.box))
        overlap = box_iou(predicted, candidate.box)
        match = similarity(look, track.reference) if look is not None and track.reference is not None else None
        # right where the person is, and nobody else's track near: the clothes may have changed (turning)
        where = overlap >= c.sure_overlap and jump <= c.max_jump and not self._crowded(track, candidate)
        if match is not None and match < c.different_clothes and not where:
            return _BIG
        ha, hb = box_size(predicted), box_size(candidate.box)
        growth = min(c.max_growth + c.growth_per_lost_frame * track.lost, 2.5)
        if match is not None and match >= c.same_clothes:
            growth = 2.5  # the clothes match: a box of partial keypoints (half hidden) may have been small
        if jump > reach or max(ha, hb) > growth * max(min(ha, hb), 1.0):
            return _BIG
        clothes = 0.25 if match is None else 0.5 * (1 - match)
        return (1 - overlap) + 0.5 * jump + clothes

    def _crowded(self, track: _Track, candidate: Candidate) -> bool:
        """Whether another live track's predicted box overlaps ``candidate``'s (by a fifth)."""
        return any(
            t is not track and t.lost <= self.config.recover_frames and box_iou(t.predicted(), candidate.box) > 0.2
            for t in self.tracks
        )

    def _assign(self, frame, candidates: list[Candidate]) -> dict[int, tuple[Candidate, np.ndarray | None]]:
        """{track id: (its person, their clothes)}, new tracks included."""
        from scipy.optimize import linear_sum_assignment

        c = self.config
        looks = [appearance(frame, _padded(cand)) for cand in candidates]
        live = [t for t in self.tracks if t.lost <= c.recover_frames + 60]
        pairs: dict[int, tuple[Candidate, np.ndarray | None]] = {}
        used: set[int] = set()
        if live and candidates:
            cost = np.array(
                [[self._cost(t, cand, look) for cand, look in zip(candidates, looks, strict=True)] for t in live]
            )
            for r, j in zip(*linear_sum_assignment(cost), strict=True):
                if cost[r, j] < _BIG:
                    pairs[live[r].id] = (candidates[j], looks[j])
                    used.add(j)
        for j, (cand, look) in enumerate(zip(candidates, looks, strict=True)):
            if j in used:
                continue
            best, best_match = None, c.same_clothes
            for track in self.tracks:  # re-identification: a track that lost its person, by clothes
                if track.id in pairs or track.lost == 0 or track.reference is None or look is None:
                    continue
                match = similarity(look, track.reference)
                if match is not None and match >= best_match:
                    best, best_match = track, match
            if best is None:
                if cand.score < c.new_track_score:
                    continue
                best = _Track(len(self.tracks), cand.box.astype(np.float64), stream=self._stream())
                self.tracks.append(best)
            else:
                log.debug("track %d re-identified in frame %d (clothes %.2f)", best.id, self.frame, best_match)
                best.stream.reset()
                best.velocity[:] = 0
            pairs[best.id] = (cand, look)
        return pairs

    # --- the streams -------------------------------------------------------------------------------------------
    def _seen(self, landmarks) -> Seen:
        size = (self.width, self.height)
        keypoints = blazepose_to_coco23(landmarks.image, size)
        world = blazepose_world_to_coco23(landmarks.world, keypoints)
        return Seen(keypoints, world, landmarks.mask, landmarks.mask_box)

    def _landmarks(self, track: _Track, frame: np.ndarray, candidate: Candidate) -> Seen:
        """The track's stream on its person (on the region its last landmarks give, else on one from MoveNet's
        keypoints); rotated retries when its result does not agree with MoveNet's; MoveNet's keypoints when nothing
        agrees."""
        c = self.config
        stream = track.stream
        if stream.region is not None:
            found = stream.step(frame)
            if found is not None and agrees(self._seen(found).keypoints, candidate, c.agree):
                return self._seen(found)
            stream.reset()  # lost, or latched onto someone next to them: start again from MoveNet's person
        region = region_from_keypoints(candidate.keypoints)
        if region is not None:
            turns = (0.0, 90.0, 180.0, 270.0) if c.rotate and candidate.score >= c.new_track_score else (0.0,)
            for turn in turns:
                found = stream.step(frame, region.turned(turn))
                if found is not None and agrees(self._seen(found).keypoints, candidate, c.agree):
                    if turn:
                        log.debug("track %d found turned by %g degrees in frame %d", track.id, turn, self.frame)
                    return self._seen(found)
                stream.reset()
        return Seen(_padded(candidate), _NO_WORLD, None)

    def _follow(self, track: _Track, frame: np.ndarray, taken: list[np.ndarray]) -> Seen | None:
        """The track's person followed by its stream alone (in the frames MoveNet does not run, and when MoveNet
        missed them): from the last landmarks, within reach, not someone already found (``taken`` boxes), and
        not in clothes that clearly differ."""
        if track.stream.region is None or track.lost >= self.config.recover_frames:
            return None
        found = track.stream.step(frame)
        if found is None:
            return None
        seen = self._seen(found)
        box = person_box(seen.keypoints)
        c = self.config
        reach = min(c.max_jump + c.jump_per_lost_frame * track.lost, c.max_reach)
        if (seen.keypoints[:, 2] > 0.3).sum() < 6 or box is None or box_jump(tuple(track.predicted()), box) > reach:
            track.stream.reset()
            return None
        if any(box_iou(box, other) > 0.5 for other in taken) or not self._steady(track, seen.keypoints):
            track.stream.reset()
            return None
        look = appearance(frame, seen.keypoints)
        match = similarity(look, track.reference) if look is not None and track.reference is not None else None
        return None if match is not None and match < c.different_clothes else seen

    def _steady(self, track: _Track, keypoints: np.ndarray) -> bool:
        """Whether the torso (shoulders and hips) of ``keypoints`` is where the track's last one was, moved by
        the track's velocity, to within ``torso_shift`` box heights per frame since (a stream that slid onto
        someone overlapping its person jumps)."""
        last = track.keypoints
        torso = [5, 6, 11, 12]
        if last is None or track.lost > 0:
            return True
        both = (last[torso, 2] > 0.3) & (keypoints[torso, 2] > 0.3)
        if both.sum() < 2:
            return True
        shift = keypoints[torso][both, :2].mean(0) - last[torso][both, :2].mean(0) - track.velocity
        return float(np.linalg.norm(shift)) <= self.config.torso_shift * box_size(track.box)

    def _update(self, track: _Track, seen: Seen, look: np.ndarray | None) -> None:
        box = person_box(seen.keypoints)
        if box is not None:
            box = np.asarray(box)
            shift = ((box[:2] + box[2:]) - (track.box[:2] + track.box[2:])) / 2 / (track.lost + 1)
            track.velocity = 0.5 * track.velocity + 0.5 * shift if track.seen else np.zeros(2)
            track.box = box
            h = box_size(box)
            track.height = h if track.seen == 0 else 0.9 * track.height + 0.1 * h
        track.lost = 0
        track.keypoints = seen.keypoints
        c = self.config
        if look is not None:
            match = similarity(look, track.reference) if track.reference is not None else None
            if track.reference is None:
                track.reference = look
            elif track.seen < c.warmup:
                track.reference = track.reference + (look - track.reference) / (track.seen + 1)
            elif match is not None and match >= c.different_clothes:  # only matches teach it: it cannot drift far
                track.reference = (1 - c.learn) * track.reference + c.learn * look
        track.seen += 1

    # --- one frame -----------------------------------------------------------------------------------------------
    def step(self, frame: np.ndarray) -> dict[int, Seen]:
        """One (H, W, 3) uint8 RGB frame -> {track id: its detection}."""
        c = self.config
        live = [t for t in self.tracks if t.lost < c.recover_frames]
        find = not live or self.frame % self.cadence() == 0 or any(t.stream.region is None for t in live)
        found: dict[int, Seen] = {}
        taken: list[np.ndarray] = []
        if find:
            candidates = self._candidates(frame)
            pairs = self._assign(frame, candidates)
            alone = len(live) == 1 and len(candidates) == 1 and list(pairs) == [live[0].id]
            self._alone = self._alone + 1 if alone else 0
            for track_id, (candidate, look) in pairs.items():
                track = self.tracks[track_id]
                found[track_id] = seen = self._landmarks(track, frame, candidate)
                self._update(track, seen, look)
            taken = [cand.box for cand, _ in pairs.values()]
        for track in self.tracks:
            if track.id in found:
                continue
            seen = self._follow(track, frame, taken)
            if seen is not None:
                found[track.id] = seen
                box = person_box(seen.keypoints)
                if box is not None:
                    taken.append(np.asarray(box))
                self._update(track, seen, appearance(frame, seen.keypoints))
            else:
                track.lost += 1
        self._drop_duplicates(found)
        for key in [k for k in self._ahead if k[1] <= self.frame]:  # scheduled finds this frame did not need
            self._ahead.pop(key).cancel()
        self.frame += 1
        return found

    def _drop_duplicates(self, found: dict[int, Seen]) -> None:
        """Two tracks on one person (their keypoints within ``agree`` box heights, median): the person stays
        with the track seen longest; the other misses this frame and its stream restarts."""
        ids = sorted(found, key=lambda i: -self.tracks[i].seen)
        for a_pos, a in enumerate(ids):
            if a not in found:
                continue
            for b in ids[a_pos + 1 :]:
                if b in found and same_person(found[a].keypoints, found[b].keypoints, self.config.agree):
                    del found[b]
                    self.tracks[b].stream.reset()
                    self.tracks[b].lost += 1


def require_detector() -> None:
    """Raise :class:`~monocap.errors.DependencyError`, naming the one install command, when MediaPipe, MoveNet's
    package or LiteRT is missing (checked before a run writes anything)."""
    from monocap.deps import LITERT, require
    from monocap.detect.landmark_model import landmark_model_path
    from monocap.detect.movenet import movenet_bundle

    landmark_model_path()
    movenet_bundle()
    require(LITERT)


def detect_subject(
    video: Video, person: str | int = "main", config: PeopleConfig | None = None, progress: bool = True
) -> tuple[Tracks, Detections]:
    """Every person (:func:`detect_people`) and the :class:`Detections` of the one ``person`` names
    (:func:`person_id`): what ``monocap detect``, ``run`` and the benchmarks use."""
    tracks = detect_people(video, config, progress)
    chosen = person_id(tracks, person)
    log.info("person %d of %d chosen (%s)", chosen, len(tracks.track_ids), person)
    return tracks, tracks.person(chosen)


def detect_people(video: Video, config: PeopleConfig | None = None, progress: bool = True, observe=None) -> Tracks:
    """Every person in the selected frames of ``video`` (see the module docstring). Raises
    :class:`~monocap.detect.mediapipe_pose.DetectionError` if nobody is found in any frame. ``observe(t, frame,
    found)``, when given, is called after each frame is tracked (``found``: {track id: :class:`Seen`}), so that
    another stage can use the decoded frames (the run's camera check)."""
    from tqdm import tqdm

    from monocap.video import iter_frames

    config = config or PeopleConfig()
    frames = tqdm(
        iter_frames(video), total=video.num_frames, desc="detect", unit="frame", disable=None if progress else True
    )
    tracks = track_frames(frames, video.image_size, video.fps, video.num_frames, config, observe)
    if tracks is None:
        raise DetectionError(f"{video.source}: no person detected in any of its {video.num_frames} frames")
    return tracks_record(tracks, video.image_size, video.fps, video.frame_indices, config)


@dataclass
class Accumulated:
    """What :func:`track_frames` gathered: per track (T, 23, 3) keypoints and 3D keypoints, and the label images
    (T, H, W) uint8 :class:`~monocap.types.MaskFrames` (0 nobody, ``track id + 1``; where masks overlap, the
    more confident one) or None."""

    keypoints: list[np.ndarray]
    keypoints3d: list[np.ndarray]
    labels: MaskFrames | None
    references: list[np.ndarray | None] = field(default_factory=list)  # each track's clothes at the end


def track_frames(
    frames: Iterable[np.ndarray], size: tuple[int, int], fps: float, num_frames: int, config: PeopleConfig,
    observe=None,
):  # fmt: skip
    """Run the tracker over ``frames`` (RGB uint8) -> :class:`Accumulated`, or None when nobody was found;
    ``observe`` as in :func:`detect_people`."""
    width, height = size
    tracker = PeopleTracker(config, width, height, fps)
    try:
        return _accumulate(tracker, frames, size, num_frames, config, observe)
    finally:
        tracker.close()


class _Gathered:
    """What the tracker found, frame by frame: per track (T, 23, 3) keypoints and 3D keypoints, and the label
    images, encoded as they come (only the masks' boxes of a frame are written and cleared)."""

    def __init__(self, size: tuple[int, int], num_frames: int, config: PeopleConfig) -> None:
        width, height = size
        self.num_frames, self.threshold = num_frames, config.mask_threshold
        self.keypoints: list[np.ndarray] = []
        self.world: list[np.ndarray] = []
        self.labels = MaskFramesBuilder(size, np.uint8) if config.masks else None
        self._label = np.zeros((height, width), np.uint8)  # this frame's label image
        self._best = np.full((height, width), config.mask_threshold, np.float32)  # its most confident mask value

    def add(self, t: int, found: dict[int, Seen], num_tracks: int) -> None:
        while len(self.keypoints) < num_tracks:
            self.keypoints.append(np.zeros((self.num_frames, _K, 3), np.float32))
            self.world.append(np.full((self.num_frames, _K, 3), np.nan, np.float32))
        boxes = []
        for track_id, seen in found.items():
            self.keypoints[track_id][t] = seen.keypoints
            self.world[track_id][t] = seen.world
            if self.labels is not None and seen.mask is not None and track_id < 255:
                x0, y0, x1, y1 = seen.mask_box
                window, top = self._label[y0:y1, x0:x1], self._best[y0:y1, x0:x1]
                # where this mask is the more confident: its label, and its value the one to beat (in place,
                # without boolean indexing: 2 ms a frame less for a person 600 pixels tall)
                np.copyto(window, track_id + 1, where=np.greater(seen.mask, top))
                np.fmax(top, seen.mask, out=top)
                boxes.append(seen.mask_box)
        if self.labels is not None:
            within = (0, 0, 0, 0) if not boxes else (*np.min(boxes, axis=0)[:2], *np.max(boxes, axis=0)[2:])
            self.labels.add(self._label, within)
            for x0, y0, x1, y1 in boxes:
                self._label[y0:y1, x0:x1] = 0
                self._best[y0:y1, x0:x1] = self.threshold


def _accumulate(tracker: PeopleTracker, frames: Iterable[np.ndarray], size, num_frames: int, config: PeopleConfig,
                observe=None):  # fmt: skip
    """The tracker over ``frames`` (decoded in a thread; the ``find_every`` frames after each handed to
    :meth:`PeopleTracker.prefetch` before it is stepped, so that the next scheduled find is always among them
    and runs in MoveNet's worker while this frame's landmarks run) -> :class:`Accumulated`, or None."""
    from monocap.video import prefetched

    gathered = _Gathered(size, num_frames, config)
    upcoming: deque = deque()  # (index, frame) from the one to step on

    def step_first() -> None:
        t, frame = upcoming.popleft()
        for index, later in upcoming:
            tracker.prefetch(later, index)
        found = tracker.step(frame)
        gathered.add(t, found, len(tracker.tracks))
        if observe is not None:
            observe(t, frame, found)

    source = prefetched(frames, depth=3)
    try:
        for t, frame in enumerate(source):
            if t >= num_frames:
                raise DetectionError(f"more frames than the {num_frames} expected")
            upcoming.append((t, frame))
            if len(upcoming) > config.find_every:
                step_first()
        while upcoming:
            step_first()
    finally:
        source.close()
    if not gathered.keypoints:
        return None
    labels = None if gathered.labels is None else gathered.labels.build()
    return Accumulated(gathered.keypoints, gathered.world, labels, [t.reference for t in tracker.tracks])


def people_in_frame(found: dict[int, Seen], size: tuple[int, int], threshold: float = 0.5):
    """Everyone :meth:`PeopleTracker.step` found in a frame: their masks as one (H, W) bool (None when none has
    a mask) and their keypoints (P, 23, 3) (None when nobody was found)."""
    width, height = size
    mask = None
    for seen in found.values():
        if seen.mask is not None:
            mask = np.zeros((height, width), bool) if mask is None else mask
            x0, y0, x1, y1 = seen.mask_box
            mask[y0:y1, x0:x1] |= seen.mask > threshold
    keypoints = np.stack([seen.keypoints for seen in found.values()]) if found else None
    return mask, keypoints


def stitch(acc: Accumulated, config: PeopleConfig, fps: float) -> Accumulated:
    """Join the fragments of one person: a track that starts after another ended (within ``stitch_seconds``),
    its first box within reach of the other's last (``max_jump`` plus ``jump_per_lost_frame`` per frame between,
    up to ``max_reach`` box sizes) and its clothes not wholly different (``stitch_clothes``: after a long gap
    light and posture change the histograms more than between frames), continues that track (the best matching
    clothes first). The online tracker cannot wait: a person lost for long (a jump
    against the sun, a long occlusion) and found again in other light starts a track afresh."""
    seen = [(k[..., 2] > 0).any(axis=1) for k in acc.keypoints]
    alive = [s.any() for s in seen]
    first = [int(np.argmax(s)) if s.any() else -1 for s in seen]
    last = [int(len(s) - 1 - np.argmax(s[::-1])) if s.any() else -1 for s in seen]
    order = sorted((i for i in range(len(seen)) if alive[i]), key=lambda i: first[i])
    merged = list(range(len(seen)))  # merged[b] = the track b continues
    for b in order:
        best, best_match = None, config.stitch_clothes
        for a in order:
            if a == b or merged[a] != a or not alive[a] or last[a] >= first[b]:
                continue
            gap = first[b] - last[a]
            if gap > config.stitch_seconds * fps:
                continue
            box_a = person_box(acc.keypoints[a][last[a]])
            box_b = person_box(acc.keypoints[b][first[b]])
            if box_a is None or box_b is None:
                continue
            reach = min(config.max_jump + config.jump_per_lost_frame * gap, config.max_reach)
            ra, rb = (
                acc.references[a] if a < len(acc.references) else None,
                acc.references[b] if b < len(acc.references) else None,
            )
            match = similarity(ra, rb) if ra is not None and rb is not None else None
            if box_jump(box_a, box_b) > reach or (match is not None and match < config.stitch_clothes):
                continue
            score = 0.5 if match is None else match
            if score >= best_match or best is None:
                best, best_match = a, score
        if best is None:
            continue
        log.info("track %d continues track %d after %d frames", b, best, first[b] - last[best])
        acc.keypoints[best][seen[b]] = acc.keypoints[b][seen[b]]
        acc.keypoints3d[best][seen[b]] = acc.keypoints3d[b][seen[b]]
        acc.keypoints[b][:] = 0
        if acc.labels is not None and b < 255 and best < 255:
            relabel = np.arange(256)
            relabel[b + 1] = best + 1
            acc.labels = acc.labels.mapped(relabel, np.uint8)
        seen[best] |= seen[b]
        last[best], alive[b], merged[b] = last[b], False, best
        if acc.references[b] is not None:
            acc.references[best] = acc.references[b]
    return acc


def tracks_record(acc: Accumulated, size, fps: float, frame_indices: np.ndarray, config: PeopleConfig) -> Tracks:
    """Join fragments (:func:`stitch`), drop the short tracks, number the rest in order of appearance and score
    the main subject."""
    from monocap.detect.subject import main_scores

    acc = stitch(acc, config, fps)
    counts = [int((k[..., 2] > 0).any(axis=1).sum()) for k in acc.keypoints]
    keep = [i for i, c in enumerate(counts) if c >= config.min_track_frames] or [int(np.argmax(counts))]
    first = [int(np.argmax((acc.keypoints[i][..., 2] > 0).any(axis=1))) for i in keep]
    keep = [i for _, i in sorted(zip(first, keep, strict=True))][:255]
    if len(acc.keypoints) > len(keep):
        log.info("dropped %d brief tracks (under %d frames)", len(acc.keypoints) - len(keep), config.min_track_frames)
    keypoints = np.stack([acc.keypoints[i] for i in keep])
    keypoints3d = np.stack([acc.keypoints3d[i] for i in keep])
    labels = None
    if acc.labels is not None:
        lut = np.zeros(256, np.uint8)
        for new, old in enumerate(keep):
            if old < 255:
                lut[old + 1] = new + 1
        labels = acc.labels.mapped(lut, np.uint8)
    boxes = np.full(keypoints.shape[:2] + (4,), np.nan, np.float32)
    for n in range(len(keep)):
        for t in range(keypoints.shape[1]):
            box = person_box(keypoints[n, t])
            if box is not None:
                boxes[n, t] = box
    scores = main_scores(keypoints, boxes, size, fps)
    return Tracks(
        track_ids=np.arange(len(keep)),
        keypoints=keypoints,
        boxes=boxes,
        main_score=scores,
        main=int(np.argmax(scores)),
        layout=LAYOUT_COCO23,
        image_size=size,
        fps=fps,
        frame_indices=frame_indices,
        labels=labels,
        keypoints3d=keypoints3d,
    )


def person_id(tracks: Tracks, person: str | int) -> int:
    """The track id ``person`` names: ``"main"`` (the main subject) or an id; raises
    :class:`~monocap.errors.ValueRangeError` listing the ids found when there is no such person."""
    if person == "main":
        return tracks.main
    try:
        wanted = int(person)
    except (TypeError, ValueError) as err:
        raise ValueRangeError(f"person must be 'main' or a track id, got {person!r}") from err
    tracks.index(wanted)  # raises, listing the ids found
    return wanted
