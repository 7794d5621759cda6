"""Software rendering: pinhole cameras and a numpy rasterizer (no GPU, no OpenGL)."""

from worker.render.camera import Camera, intrinsics, look_at, look_at_camera
from worker.render.raster import (
    Fragments,
    composite,
    face_normals,
    interpolate,
    interpolate_vertex,
    lambert,
    rasterize,
    sample_bilinear,
    shade_texture,
    shade_vertex_colors,
    silhouette,
    vertex_normals,
    world_positions,
)

__all__ = [
    "Camera",
    "Fragments",
    "composite",
    "face_normals",
    "interpolate",
    "interpolate_vertex",
    "intrinsics",
    "lambert",
    "look_at",
    "look_at_camera",
    "rasterize",
    "sample_bilinear",
    "shade_texture",
    "shade_vertex_colors",
    "silhouette",
    "vertex_normals",
    "world_positions",
]
