"""The project's 2D/3D keypoint layout: COCO-17 followed by 6 foot points (``coco23``).

Index  Name              Index  Name
0      nose              12     right_hip
1      left_eye          13     left_knee
2      right_eye         14     right_knee
3      left_ear          15     left_ankle
4      right_ear         16     right_ankle
5      left_shoulder     17     left_big_toe
6      right_shoulder    18     right_big_toe
7      left_elbow        19     left_small_toe
8      right_elbow       20     right_small_toe
9      left_wrist        21     left_heel
10     right_wrist       22     right_heel
11     left_hip

The first 17 are COCO's keypoints under COCO's names; the foot points are those of COCO-WholeBody / OpenPose
BODY_25 (big toe, small toe, heel), ordered left/right pairs as Anny's regressor gives them.
"""

COCO17_NAMES: tuple[str, ...] = (
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
)

FOOT_NAMES: tuple[str, ...] = (
    "left_big_toe",
    "right_big_toe",
    "left_small_toe",
    "right_small_toe",
    "left_heel",
    "right_heel",
)

COCO23_NAMES: tuple[str, ...] = COCO17_NAMES + FOOT_NAMES
#: The sole's ``coco23`` keypoints (those that touch the ground), left foot then right.
SOLE_NAMES: tuple[tuple[str, ...], tuple[str, ...]] = (
    ("left_big_toe", "left_small_toe", "left_heel"),
    ("right_big_toe", "right_small_toe", "right_heel"),
)
LAYOUT_COCO23 = "coco23"
LAYOUTS: dict[str, tuple[str, ...]] = {LAYOUT_COCO23: COCO23_NAMES, "coco17": COCO17_NAMES}


def flip_indices(names: tuple[str, ...]) -> tuple[int, ...]:
    """For each name, the index of its mirror image (``left_x`` <-> ``right_x``; unpaired names map to
    themselves). Used to mirror keypoints and to detect left/right swaps."""
    index = {n: i for i, n in enumerate(names)}

    def mirror(n: str) -> str:
        if n.startswith("left_"):
            return "right_" + n[5:]
        if n.startswith("right_"):
            return "left_" + n[6:]
        return n

    return tuple(index.get(mirror(n), i) for i, n in enumerate(names))
