"""What users take away from a run: BVH and glTF/GLB exports, overlay videos, trajectory plots, the report."""
