"""2D evidence: keypoints and person masks of one tracked person per frame (MediaPipe Pose), and import /
export of other detectors' outputs (OpenPose BODY_25 JSON, COCO keypoint JSON)."""
