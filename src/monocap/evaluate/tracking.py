"""Multi-person tracking metrics against ground truth (CLEAR-MOT and IDF1 counts, on keypoints).

A ground-truth person is **present** in a frame when at least ``min_visible`` of their keypoints are visible;
a track is present when it has a confident keypoint. Per frame, present people and tracks are matched by the
Hungarian assignment on the median distance of the track's confident keypoints to the person's true ones,
hidden or not, over the height of the person's whole (amodal) skeleton: identity is judged on the whole
person, as MOT benchmarks match amodal boxes (on a person mostly hidden behind another, their few visible
keypoints lie where the nearer person is, and a track on the nearer person would pass for them). A pair farther
than ``max_distance`` is no match. From the matches:

- ``misses`` (present people unmatched), ``false_positives`` (present tracks unmatched), ``id_switches`` (a
  person matched to another track than the one they were last matched to), MOTA ``1 - (misses + false
  positives + switches) / person-frames``;
- ``fragmentations``: the times a person's matched run is interrupted (tracked, then not, then tracked again);
- IDF1: tracks and people paired once for the whole clip (the assignment that maximises the frames they match
  in), ``2 IDTP / (person-frames + track-frames)``;
- person recall (matched person-frames / person-frames) and keypoint recall (visible keypoints of present
  people that their matched track reports within PCK@0.1 of the torso size, ``monocap.evaluate.keypoints2d``);
- the tracks' ids per person (the track each person matched most), for the main-subject check.
"""

from dataclasses import dataclass

import numpy as np

from monocap.errors import ShapeError
from monocap.evaluate.keypoints2d import torso_size


@dataclass(frozen=True)
class TrackingReport:
    """Counts and rates of one clip (see the module docstring). ``matched_track``: per person, the track
    (row of the predictions) they matched in most frames, -1 for none."""

    person_frames: int
    track_frames: int
    matches: int
    misses: int
    false_positives: int
    id_switches: int
    fragmentations: int
    mota: float
    idf1: float
    person_recall: float
    keypoint_recall: float
    matched_track: tuple[int, ...]


def _box_height(keypoints: np.ndarray) -> float:
    """The height of a (K, 3) true skeleton, every keypoint counted (hidden ones too), at least 10 px."""
    return max(float(np.ptp(keypoints[:, 1])), 10.0)


def match_frame(gt: np.ndarray, pred: np.ndarray, max_distance: float, min_visible: int, min_conf: float):
    """One frame: (N, K, 3) truth (every keypoint's position, visibility in the last column) and (M, K, 3)
    predictions -> list of (person, track) matches, the present people and the present tracks."""
    from scipy.optimize import linear_sum_assignment

    people = [i for i in range(len(gt)) if (gt[i, :, 2] > 0).sum() >= min_visible]
    tracks = [j for j in range(len(pred)) if (pred[j, :, 2] > 0).any()]
    if not people or not tracks:
        return [], people, tracks
    cost = np.full((len(people), len(tracks)), np.inf)
    for a, i in enumerate(people):
        h = _box_height(gt[i])
        for b, j in enumerate(tracks):
            both = pred[j, :, 2] > min_conf
            if both.sum() >= 2:
                cost[a, b] = float(np.median(np.linalg.norm(gt[i, both, :2] - pred[j, both, :2], axis=1))) / h
    finite = np.where(np.isfinite(cost), cost, 1e6)
    rows, cols = linear_sum_assignment(finite)
    pairs = [(people[a], tracks[b]) for a, b in zip(rows, cols, strict=True) if cost[a, b] <= max_distance]
    return pairs, people, tracks


def tracking_report(
    gt: np.ndarray, pred: np.ndarray, max_distance: float = 0.25, min_visible: int = 4, min_conf: float = 0.3
) -> TrackingReport:
    """(N, T, K, 3) ground-truth keypoints (x, y, visible) and (M, T, K, 3) tracks' keypoints (x, y,
    confidence) -> :class:`TrackingReport`."""
    if gt.ndim != 4 or pred.ndim != 4 or gt.shape[1:] != pred.shape[1:]:
        raise ShapeError(f"expected (N, T, K, 3) truth and (M, T, K, 3) tracks alike, got {gt.shape}, {pred.shape}")
    n, t = gt.shape[:2]
    m = len(pred)
    person_frames = track_frames = matches = misses = fps = switches = frags = 0
    last = np.full(n, -1)
    tracked_before = np.zeros(n, bool)
    gap = np.zeros(n, bool)
    together = np.zeros((n, m), int)
    kp_total = kp_hit = 0
    for f in range(t):
        pairs, people, tracks = match_frame(gt[:, f], pred[:, f], max_distance, min_visible, min_conf)
        person_frames += len(people)
        track_frames += len(tracks)
        matches += len(pairs)
        misses += len(people) - len(pairs)
        fps += len(tracks) - len(pairs)
        matched = dict(pairs)
        for i in people:
            vis = gt[i, f, :, 2] > 0
            kp_total += int(vis.sum())
            if i not in matched:
                if tracked_before[i]:
                    gap[i] = True
                continue
            j = matched[i]
            together[i, j] += 1
            if last[i] >= 0 and last[i] != j:
                switches += 1
            if gap[i]:
                frags += 1
                gap[i] = False
            last[i], tracked_before[i] = j, True
            torso = torso_size(gt[i, f][None])[0]
            d = np.linalg.norm(pred[j, f, :, :2] - gt[i, f, :, :2], axis=1)
            kp_hit += int((vis & (pred[j, f, :, 2] > min_conf) & (d <= 0.1 * torso)).sum())
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(-together) if m else ([], [])
    idtp = int(sum(together[r, c] for r, c in zip(rows, cols, strict=True)))
    most = tuple(int(np.argmax(together[i])) if together[i].any() else -1 for i in range(n))
    return TrackingReport(
        person_frames=person_frames,
        track_frames=track_frames,
        matches=matches,
        misses=misses,
        false_positives=fps,
        id_switches=switches,
        fragmentations=frags,
        mota=1 - (misses + fps + switches) / max(person_frames, 1),
        idf1=2 * idtp / max(person_frames + track_frames, 1),
        person_recall=matches / max(person_frames, 1),
        keypoint_recall=kp_hit / max(kp_total, 1),
        matched_track=most,
    )
