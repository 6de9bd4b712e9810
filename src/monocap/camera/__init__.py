"""The camera: whether it moves (``monocap.camera.motion``); its path for moving cameras comes with issue 20."""
