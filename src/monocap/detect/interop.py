"""Other detectors' keypoint files as :class:`~monocap.types.Detections`, and OpenPose output.

OpenPose BODY_25 (a folder with one ``*_keypoints.json`` per frame, natural filename order):
``{"version": 1.3, "people": [{"pose_keypoints_2d": [x0, y0, c0, ..., x24, y24, c24], ...}]}``, joints
0 Nose, 1 Neck, 2 RShoulder, 3 RElbow, 4 RWrist, 5 LShoulder, 6 LElbow, 7 LWrist, 8 MidHip, 9 RHip, 10 RKnee,
11 RAnkle, 12 LHip, 13 LKnee, 14 LAnkle, 15 REye, 16 LEye, 17 REar, 18 LEar, 19 LBigToe, 20 LSmallToe,
21 LHeel, 22 RBigToe, 23 RSmallToe, 24 RHeel. Every ``coco23`` point has a BODY_25 joint; Neck and MidHip
are written as the midpoints of the shoulders and of the hips (confidence: the smaller of the two).

COCO keypoints (one JSON file): either a dataset file ``{"images": [...], "annotations": [...]}`` (visibility
flags v: 0 not labelled -> confidence 0, 1 labelled but hidden -> 0.5, 2 visible -> 1) or a results list
``[{"image_id", "keypoints", "score"}, ...]`` (the third value is the keypoint's score). Frames are the
images in ``image_id`` order (dataset files) or the distinct image ids in increasing order (results files).

When a frame holds several people, one is tracked: in the first frame the one with the largest box, then
the one whose box overlaps the previous choice most (else the nearest centre). Brief runs of detections off
that track are then dropped (``monocap.detect.identity.drop_blips``), as for MediaPipe's.
"""

import json
from pathlib import Path

import numpy as np

from monocap.detect.identity import drop_blips
from monocap.errors import FormatError
from monocap.layout import COCO17_NAMES, COCO23_NAMES, LAYOUT_COCO23
from monocap.types import Detections
from monocap.video import natural_key

BODY25_NAMES: tuple[str, ...] = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip", "RHip", "RKnee",
    "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar", "LBigToe", "LSmallToe", "LHeel",
    "RBigToe", "RSmallToe", "RHeel",
)  # fmt: skip
#: coco23 index -> BODY_25 index.
COCO23_TO_BODY25 = np.array([0, 16, 15, 18, 17, 5, 2, 6, 3, 7, 4, 12, 9, 13, 10, 14, 11, 19, 22, 20, 23, 21, 24])


def _box(kp: np.ndarray) -> np.ndarray | None:
    good = kp[kp[:, 2] > 0]
    if len(good) < 2:
        return None
    return np.r_[good[:, :2].min(0), good[:, :2].max(0)]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def track_one_person(people_per_frame: list[list[np.ndarray]], num_keypoints: int) -> np.ndarray:
    """(T, K, 3) keypoints of one person followed through frames with any number of people each."""
    out = np.zeros((len(people_per_frame), num_keypoints, 3), dtype=np.float32)
    previous = None
    for t, people in enumerate(people_per_frame):
        boxed = [(p, _box(p)) for p in people]
        boxed = [(p, b) for p, b in boxed if b is not None]
        if not boxed:
            continue
        if previous is None:
            choice = max(boxed, key=lambda pb: (pb[1][2] - pb[1][0]) * (pb[1][3] - pb[1][1]))
        else:
            overlaps = [_iou(previous, b) for _, b in boxed]
            if max(overlaps) > 0:
                choice = boxed[int(np.argmax(overlaps))]
            else:
                centre = (previous[:2] + previous[2:]) / 2
                choice = min(boxed, key=lambda pb: np.linalg.norm((pb[1][:2] + pb[1][2:]) / 2 - centre))
        out[t] = choice[0]
        previous = choice[1]
    return out


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(f"{path}: cannot read: {err}") from err
    except json.JSONDecodeError as err:
        raise FormatError(f"{path}: not valid JSON (truncated or corrupt): {err}") from err


def read_openpose(folder: Path, image_size: tuple[int, int], fps: float) -> Detections:
    """Read an OpenPose BODY_25 JSON folder (one file per frame) as ``coco23`` Detections."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(f"{folder}: not a folder of OpenPose JSON files")
    files = sorted(folder.glob("*.json"), key=natural_key)
    if not files:
        raise FormatError(f"{folder}: no .json files")
    frames = []
    for path in files:
        data = _read_json(path)
        if not isinstance(data, dict) or not isinstance(data.get("people"), list):
            raise FormatError(f"{path}: not an OpenPose file (no 'people' list)")
        people = []
        for i, person in enumerate(data["people"]):
            flat = np.asarray(person.get("pose_keypoints_2d", []), dtype=np.float64)
            if flat.size != 75:
                raise FormatError(f"{path}: person {i} has {flat.size} pose values, BODY_25 has 75")
            people.append(flat.reshape(25, 3)[COCO23_TO_BODY25].astype(np.float32))
        frames.append(people)
    keypoints = drop_blips(track_one_person(frames, len(COCO23_NAMES)))
    keypoints[..., 2] = np.clip(keypoints[..., 2], 0, 1)
    return Detections(keypoints, LAYOUT_COCO23, image_size, fps, np.arange(len(files), dtype=np.int64))


def write_openpose(detections: Detections, folder: Path) -> list[Path]:
    """Write one ``{frame:012d}_keypoints.json`` per frame (BODY_25; a frame with no keypoint has no person)."""
    if detections.layout != LAYOUT_COCO23:
        raise FormatError(f"OpenPose export needs the coco23 layout, got {detections.layout}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    names = COCO23_NAMES
    paths = []
    for t, kp in enumerate(detections.keypoints):
        body = np.zeros((25, 3))
        body[COCO23_TO_BODY25] = kp
        for target, (a, b) in ((1, ("left_shoulder", "right_shoulder")), (8, ("left_hip", "right_hip"))):
            pa, pb = kp[names.index(a)], kp[names.index(b)]
            if pa[2] > 0 and pb[2] > 0:
                body[target] = [(pa[0] + pb[0]) / 2, (pa[1] + pb[1]) / 2, min(pa[2], pb[2])]
        people = []
        if (kp[:, 2] > 0).any():
            people.append({"person_id": [-1], "pose_keypoints_2d": [round(float(v), 3) for v in body.reshape(-1)]})
        path = folder / f"{int(detections.frame_indices[t]):012d}_keypoints.json"
        path.write_text(json.dumps({"version": 1.3, "people": people}))
        paths.append(path)
    return paths


def read_coco(path: Path, fps: float, image_size: tuple[int, int] | None = None) -> Detections:
    """Read a COCO keypoint JSON (dataset or results format) as ``coco23`` Detections (foot points missing)."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    data = _read_json(path)
    people: dict[int, list[np.ndarray]] = {}
    sizes = {}
    if isinstance(data, dict) and "annotations" in data:
        images = data.get("images", [])
        for im in images:
            sizes[im["id"]] = (int(im["width"]), int(im["height"]))
        ids = sorted(sizes) or sorted({a["image_id"] for a in data["annotations"]})
        anns = data["annotations"]
        flags = True
    elif isinstance(data, list):
        anns = data
        ids = sorted({a["image_id"] for a in anns if isinstance(a, dict) and "image_id" in a})
        flags = False
    else:
        raise FormatError(f"{path}: neither a COCO dataset file nor a results list")
    for a in anns:
        try:
            flat = np.asarray(a["keypoints"], dtype=np.float64)
            image_id = a["image_id"]
        except (KeyError, TypeError, ValueError) as err:
            raise FormatError(f"{path}: bad annotation {str(a)[:80]}: {err}") from err
        if flat.size != 51:
            raise FormatError(f"{path}: annotation for image {image_id} has {flat.size} keypoint values, COCO has 51")
        kp = flat.reshape(17, 3).copy()
        if flags:
            kp[:, 2] = np.select([kp[:, 2] >= 2, kp[:, 2] >= 1], [1.0, 0.5], 0.0)
        full = np.zeros((len(COCO23_NAMES), 3), dtype=np.float32)
        full[: len(COCO17_NAMES)] = np.clip(kp, [-np.inf, -np.inf, 0], [np.inf, np.inf, 1])
        people.setdefault(image_id, []).append(full)
    if not ids:
        raise FormatError(f"{path}: no images or annotations")
    if image_size is None:
        found = {sizes[i] for i in ids if i in sizes}
        if len(found) != 1:
            raise FormatError(f"{path}: give the image size (images have sizes {sorted(found) or 'unknown'})")
        image_size = found.pop()
    keypoints = drop_blips(track_one_person([people.get(i, []) for i in ids], len(COCO23_NAMES)))
    return Detections(keypoints, LAYOUT_COCO23, image_size, fps, np.arange(len(ids), dtype=np.int64))
