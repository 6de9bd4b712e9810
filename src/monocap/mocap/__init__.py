"""Motion-capture input: BVH reading, writing and forward kinematics."""
