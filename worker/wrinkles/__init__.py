"""Seed 000's wrinkle stage (Sec. 3.3.4): the avatar on a finer mesh (`subdivide.py`) and
per-vertex displacements along its normals driven by the gradient of the loss between
the estimated normals (`worker.normals`) and the mesh's own (`solve.py`)."""
