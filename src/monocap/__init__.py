"""monocap: monocular capture of humans and scenes.

Conventions, stated once for the whole package:

- Camera: OpenCV pinhole, x right, y down, z forward; pixel (0, 0) is the centre of the top-left pixel.
- Units: metres, seconds, pixels; rotations in radians.
- Rotation representation is always in the function name (``rotvec_to_matrix``, ``matrix_to_rotvec``).
- Body canonical frame (rest pose, zero pose): +Y up, +Z the direction the person faces, +X the person's left.
- World frame created by monocap: right-handed, gravity along -Y, ground plane y = 0.
- ``world_to_cam`` maps world points to the camera frame: ``x_cam = R @ x_world + t``.
"""

__version__ = "0.1.0"
