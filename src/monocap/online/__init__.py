"""Online human-scene reconstruction (001, ODHSR) on the CPU: a Gaussian scene and a Gaussian avatar of the
person mapped while the camera and the body are tracked frame by frame, then refined over the keyframes.

``hashgrid`` (multiresolution hash encoding in PyTorch, with its slow reference), ``avatar`` (the canonical
human Gaussians, their LBS weights and the time-pose deformation network), ``losses`` (L_deform, L_LBS,
L_center), ``keyframes`` (001's keyframe rules and window), ``system`` (tracking, mapping, final refinement)
and ``run`` (``reconstruct_video``: the stage ``monocap reconstruct`` runs).
"""
